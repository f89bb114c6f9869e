"""The gateway's footprint at the real packet rate: CPU per packet at 40 Hz and peak RSS, for a
gateway subprocess on a pseudo-terminal with one subscriber on every key (``ifi/**``: frames,
raw packets and health).

The baseline, run in the same script on a pty and subscriber of its own: a bare loop that
selects on the pty, reads, and puts each read once on a plain Zenoh publisher (one sample a
read, no decoding). The gateway publishes two samples a packet (the frame and the raw packet),
so the same loop putting each read twice is printed too: the floor for that contract. Both
loops open their session as the gateway does (shared memory off). Also printed: the gateway
idle (no packets) over the same wall time, and the peak RSS of a bare Python process holding
one Zenoh session.
CPU is every thread's time on CPU from /proc/<pid>/task/*/schedstat (nanoseconds, where
/proc/<pid>/stat counts 10 ms ticks); voluntary context switches count the wake-ups. Runs
alternate gateway and baseline; medians and the spread are printed. Aim: 1% of one core
streaming, 0.2% idle, 80 MB.

With ``--compiled``, the same is measured for a compiled floor (clients/rust/examples/
live_floor.rs, built in release mode, a benchmark only): it reads the pty, decodes with the Rust
crate's StreamDecoder and puts the frame and the raw packet on the gateway's keys with the
gateway's publisher settings. It shows how much of the floor is Python and how much is the
wake-up and Zenoh's own put, which any implementation pays.

With ``--trickle``, each packet is written two bytes a millisecond, as a USB adapter with its
latency timer at 1 ms hands a 19200-baud packet over (thirteen reads a packet), where the
default writes each packet whole as a pty passes it on.

    python bench/footprint.py [--packets N] [--runs N] [--trickle] [--compiled]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import time
import tty
from pathlib import Path

from latency import build_rust  # the sibling bench's release builds of the Rust targets

ENV = dict(os.environ)  # the installed packages (scripts/dev bench, or a venv with both)
ROOT = Path(__file__).resolve().parent.parent
COMPILED = ROOT / "clients/rust/target/release/examples/live_floor"

SUBSCRIBER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
n = [0]
deadline = time.monotonic() + 60
while True:
    try:
        z = zenoh.open(c)
        break
    except zenoh.ZError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.1)
with z:
    z.declare_subscriber("ifi/**", lambda s: n.__setitem__(0, n[0] + 1))
    print("ready", flush=True)
    sys.stdin.readline()
print(n[0], flush=True)
"""

BARE_LOOP = """
import json, os, select, sys, zenoh
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([sys.argv[2]]))
c.insert_json5("transport/shared_memory/enabled", "false")
fd = os.open(sys.argv[1], os.O_RDONLY | os.O_NOCTTY)
with zenoh.open(c) as z:
    pub = z.declare_publisher("ifi/bare/raw", congestion_control=zenoh.CongestionControl.DROP)
    pub2 = z.declare_publisher("ifi/bare/two", congestion_control=zenoh.CongestionControl.DROP)
    twice = sys.argv[3] == "2"
    print("ready", flush=True)
    while True:
        select.select([fd], [], [])
        data = os.read(fd, 4096)
        if not data:
            break
        pub.put(data)
        if twice:
            pub2.put(data)
"""

BARE_SESSION = """
import sys, zenoh
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
with zenoh.open(c):
    print("up", flush=True)
    sys.stdin.readline()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def threads(pid: int) -> tuple[float, int]:
    """(seconds on CPU, voluntary context switches) summed over the process's threads and
    its children's."""
    cpu, wakes = 0, 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            children = Path(f"/proc/{pid}/task/{tid}/children").read_text().split()
        except OSError:
            children = []
        for child in children:
            c, w = threads(int(child))
            cpu, wakes = cpu + c * 1e9, wakes + w
        try:
            cpu += int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except OSError:
            continue  # a thread that ended meanwhile
        wakes += int(status.split("voluntary_ctxt_switches:")[1].split()[0])
    return cpu / 1e9, wakes


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def wait_line(p: subprocess.Popen, want: str, what: str) -> None:
    assert p.stdout is not None
    line = p.stdout.readline().strip()
    if line != want:
        raise SystemExit(f"{what} failed to start: {line!r}")


def write_packet(fd: int, packet: bytes, trickle: bool) -> None:
    if not trickle:
        os.write(fd, packet)
        return
    t = time.monotonic()
    for i in range(0, len(packet), 2):
        os.write(fd, packet[i:i + 2])
        t += 0.001
        time.sleep(max(0.0, t - time.monotonic()))


def run_one(kind: str, packets: int, rate: float, idle_too: bool,
            trickle: bool = False) -> dict[str, float]:
    from ifi_client.simulator import Simulator

    sim = Simulator()
    master, slave = os.openpty()
    tty.setraw(slave)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    if kind == "gateway":
        proc = subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--serial",
                                 os.ttyname(slave), "--listen", ep, "--no-multicast", "--name",
                                 "bench", "--log-level", "warning"], env=ENV)
    elif kind == "compiled":
        proc = subprocess.Popen([str(COMPILED), os.ttyname(slave), ep], stdout=subprocess.PIPE,
                                text=True)
        wait_line(proc, "ready", "the compiled loop")
    else:
        puts = "2" if kind == "bare2" else "1"
        proc = subprocess.Popen([sys.executable, "-c", BARE_LOOP, os.ttyname(slave), ep, puts],
                                stdout=subprocess.PIPE, text=True, env=ENV)
        wait_line(proc, "ready", "the bare loop")
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, ep], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, env=ENV)
    out: dict[str, float] = {}
    try:
        wait_line(sub, "ready", "the subscriber")
        wall = packets / rate
        if idle_too:
            c0, w0 = threads(proc.pid)
            time.sleep(wall)
            c1, w1 = threads(proc.pid)
            out["idle_pct"] = (c1 - c0) / wall * 100
            out["idle_wakes_s"] = (w1 - w0) / wall
        c0, w0 = threads(proc.pid)
        t = time.monotonic()
        for i in range(packets):
            write_packet(master, sim.packet(i), trickle)
            t += 1 / rate
            time.sleep(max(0.0, t - time.monotonic()))
        c1, w1 = threads(proc.pid)
        out["pct"] = (c1 - c0) / wall * 100
        out["us_per_packet"] = (c1 - c0) / packets * 1e6
        out["wakes_per_packet"] = (w1 - w0) / packets
        out["rss_mb"] = peak_rss_mb(proc.pid)
        assert sub.stdin is not None
        sub.stdin.write("\n")
        sub.stdin.flush()
        got, _ = sub.communicate(timeout=30)
        out["samples_per_packet"] = int(got.strip().splitlines()[-1]) / packets
    finally:
        if sub.poll() is None:
            sub.kill()
        proc.terminate()
        proc.wait(timeout=10)
        os.close(master)
        os.close(slave)
    return out


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):6.2f} (range {min(values):.2f}-{max(values):.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=400)
    ap.add_argument("--rate", type=float, default=40.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--trickle", action="store_true",
                    help="write each packet two bytes a millisecond (a USB adapter at 1 ms)")
    ap.add_argument("--compiled", action="store_true",
                    help="also the compiled read-decode-put floor (builds it with cargo)")
    args = ap.parse_args()
    if args.compiled:
        build_rust("--compiled", "example:live_floor")
    compiled: list[dict[str, float]] = []
    gw: list[dict[str, float]] = []
    bare: list[dict[str, float]] = []
    bare2: list[dict[str, float]] = []
    for _ in range(args.runs):
        gw.append(run_one("gateway", args.packets, args.rate, True, args.trickle))
        bare.append(run_one("bare", args.packets, args.rate, False, args.trickle))
        bare2.append(run_one("bare2", args.packets, args.rate, False, args.trickle))
        if args.compiled:
            compiled.append(run_one("compiled", args.packets, args.rate, False, args.trickle))
    session = subprocess.Popen([sys.executable, "-c", BARE_SESSION], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env=ENV)
    wait_line(session, "up", "the bare session")
    time.sleep(1.0)
    session_rss = peak_rss_mb(session.pid)
    assert session.stdin is not None
    session.stdin.write("\n")
    session.stdin.flush()
    session.wait(timeout=10)

    def col(rows: list[dict[str, float]], key: str) -> list[float]:
        return [r[key] for r in rows]

    how = "two bytes a millisecond" if args.trickle else "each whole"
    print(f"{args.packets} packets at {args.rate:.0f} Hz ({how}), {args.runs} runs each, one "
          f"subscriber on ifi/**; median (range)")
    print(f"gateway   CPU % of a core {spread(col(gw, 'pct'))}   "
          f"us/packet {spread(col(gw, 'us_per_packet'))}")
    print(f"          wake-ups/packet {spread(col(gw, 'wakes_per_packet'))}   "
          f"samples delivered/packet {spread(col(gw, 'samples_per_packet'))}")
    print(f"bare loop CPU % of a core {spread(col(bare, 'pct'))}   "
          f"us/packet {spread(col(bare, 'us_per_packet'))}")
    print(f"          wake-ups/packet {spread(col(bare, 'wakes_per_packet'))}   "
          f"samples delivered/packet {spread(col(bare, 'samples_per_packet'))}")
    print(f"bare loop, two puts a read: CPU % of a core {spread(col(bare2, 'pct'))}   "
          f"wake-ups/packet {spread(col(bare2, 'wakes_per_packet'))}")
    if compiled:
        print(f"compiled floor (Rust: read, decode, put frame and raw): CPU % of a core "
              f"{spread(col(compiled, 'pct'))}   wake-ups/packet "
              f"{spread(col(compiled, 'wakes_per_packet'))}")
        print(f"ratio compiled floor/bare loop putting twice: "
              f"{spread([c['pct'] / b['pct'] for c, b in zip(compiled, bare2)])}")
    ratios = [g["pct"] / b["pct"] for g, b in zip(gw, bare)]
    print(f"ratio gateway/bare loop: {spread(ratios)}")
    ratios2 = [g["pct"] / b["pct"] for g, b in zip(gw, bare2)]
    print(f"ratio gateway/bare loop putting twice: {spread(ratios2)}")
    print(f"gateway idle: CPU % of a core {spread(col(gw, 'idle_pct'))}   "
          f"wake-ups/s {spread(col(gw, 'idle_wakes_s'))}")
    rss = statistics.median(col(gw, "rss_mb"))
    print(f"peak RSS: gateway {rss:.1f} MB, bare Python + Zenoh session {session_rss:.1f} MB, "
          f"ratio {rss / session_rss:.2f}x")


if __name__ == "__main__":
    main()
