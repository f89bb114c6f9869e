"""The gateway's footprint at the real packet rate: CPU per packet at 40 Hz and peak RSS, for a
gateway subprocess on a pseudo-terminal with one subscriber on every key (``ifi/**``: frames,
raw packets and health).

The baseline, run in the same script on a pty and subscriber of its own: the bare loop of
``bench/latency.py`` (``role_pub_bare``), which selects on the pty, reads, and puts what the
gateway puts for each packet (its frame and raw message on the same keys, the same sizes, made
ahead) and a health message once a second, with the gateway's session settings and publishers
(zenoh-ext's AdvancedPublisher, whose one-sample cache gives late joiners the latest value;
the compiled floor puts through the same), nothing decoded or encoded. The subscriber counts
the samples and bytes each delivers, so the two are seen to put the same. Beside it, the same
loop with Zenoh's plain publishers, which shows what that cache costs. Between them, to tell
where the gateway's extra time goes: the bare loop with the gateway's decoder and encoders in
it, putting what they make. Also printed: each idle (no packets) over the same wall time, the
peak RSS of a bare Python process holding one Zenoh session, and with ``--threads`` the CPU by
thread (the reader, Zenoh's own threads).
CPU is every thread's time on CPU from /proc/<pid>/task/*/schedstat (nanoseconds, where
/proc/<pid>/stat counts 10 ms ticks); voluntary context switches count the wake-ups. Runs
alternate gateway and baseline; medians, the spread and the load average are printed. Aims:
CPU within 1.25x of the bare loop, idle at most 0.2% of a core, 80 MB.

With ``--compiled``, the same is measured for a compiled floor (clients/rust/examples/
live_floor.rs, built in release mode, a benchmark only): it reads the pty, decodes with the Rust
crate's StreamDecoder and puts the frame and the raw packet on the gateway's keys with the
gateway's publisher settings (no health). It shows how much of the floor is Python and how much
is the wake-up and Zenoh's own put, which any implementation pays.

With ``--trickle``, each packet is written two bytes a millisecond, as a USB adapter with its
latency timer at 1 ms hands a 19200-baud packet over (thirteen reads a packet), where the
default writes each packet whole as a pty passes it on.

    python bench/footprint.py [--packets N] [--runs N] [--trickle] [--compiled] [--threads]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
import tty
from pathlib import Path
from typing import Any

# The sibling bench's release builds of the Rust targets, and its bare loop.
from latency import build_rust

LATENCY = Path(__file__).resolve().parent / "latency.py"

ENV = dict(os.environ)  # the installed packages (scripts/dev bench, or a venv with both)
ROOT = Path(__file__).resolve().parent.parent
COMPILED = ROOT / "clients/rust/target/release/examples/live_floor"

SUBSCRIBER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
got = {}  # key: [samples, bytes]
def on_sample(s):
    k = str(s.key_expr)
    n = got.get(k)
    if n is None:
        n = got[k] = [0, 0]
    n[0] += 1
    n[1] += len(s.payload)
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
    z.declare_subscriber("ifi/**", on_sample)
    print("ready", flush=True)
    sys.stdin.readline()
    counts = dict(got)
print(json.dumps(counts), flush=True)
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


def by_thread(pid: int) -> dict[str, float]:
    """Seconds on CPU of each thread of ``pid``, by its name and id."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            ns = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
        except OSError:
            continue
        out[f"{name}[{tid}]"] = ns / 1e9
    return out


def run_one(kind: str, packets: int, rate: float, trickle: bool = False,
            per_thread: bool = False) -> dict[str, Any]:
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
        extra = {"decoding": ["decoding"], "plain": ["plain"]}.get(kind, [])
        proc = subprocess.Popen([sys.executable, str(LATENCY), "pub-bare", os.ttyname(slave),
                                 str(port), str(packets), *extra], stdout=subprocess.PIPE,
                                text=True, env=ENV)
        wait_line(proc, "ready", "the bare loop")
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, ep], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, env=ENV)
    out: dict[str, Any] = {}
    try:
        wait_line(sub, "ready", "the subscriber")
        wall = packets / rate
        time.sleep(1.0)  # health has gone out at least once; start-up is over
        c0, w0 = threads(proc.pid)
        time.sleep(wall)
        c1, w1 = threads(proc.pid)
        out["idle_pct"] = (c1 - c0) / wall * 100
        out["idle_wakes_s"] = (w1 - w0) / wall
        t0 = by_thread(proc.pid) if per_thread else {}
        c0, w0 = threads(proc.pid)
        t = time.monotonic()
        for i in range(packets):
            write_packet(master, sim.packet(i), trickle)
            t += 1 / rate
            time.sleep(max(0.0, t - time.monotonic()))
        c1, w1 = threads(proc.pid)
        if per_thread:
            t1 = by_thread(proc.pid)
            out["threads"] = {k: (v - t0.get(k, 0.0)) / wall * 100 for k, v in t1.items()}
        out["pct"] = (c1 - c0) / wall * 100
        out["us_per_packet"] = (c1 - c0) / packets * 1e6
        out["wakes_per_packet"] = (w1 - w0) / packets
        out["rss_mb"] = peak_rss_mb(proc.pid)
        assert sub.stdin is not None
        sub.stdin.write("\n")
        sub.stdin.flush()
        got, _ = sub.communicate(timeout=30)
        counts = json.loads(got.strip().splitlines()[-1])
        live = {k: v for k, v in counts.items() if not k.endswith("/health")}
        out["samples_per_packet"] = sum(v[0] for v in live.values()) / packets
        out["bytes_per_packet"] = sum(v[1] for v in live.values()) / packets
        out["keys"] = len(counts)
        health = [v for k, v in counts.items() if k.endswith("/health")]
        out["health_bytes"] = health[0][1] / health[0][0] if health else 0.0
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
    ap.add_argument("--threads", action="store_true",
                    help="also the gateway's CPU by thread")
    args = ap.parse_args()
    if args.compiled:
        build_rust("--compiled", "example:live_floor")
    load = os.getloadavg()
    compiled: list[dict[str, Any]] = []
    gw: list[dict[str, Any]] = []
    bare: list[dict[str, Any]] = []
    plain: list[dict[str, Any]] = []
    decoding: list[dict[str, Any]] = []
    for _ in range(args.runs):
        gw.append(run_one("gateway", args.packets, args.rate, args.trickle, args.threads))
        bare.append(run_one("bare", args.packets, args.rate, args.trickle, args.threads))
        plain.append(run_one("plain", args.packets, args.rate, args.trickle))
        decoding.append(run_one("decoding", args.packets, args.rate, args.trickle))
        if args.compiled:
            compiled.append(run_one("compiled", args.packets, args.rate, args.trickle))
    load_end = os.getloadavg()
    session = subprocess.Popen([sys.executable, "-c", BARE_SESSION], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env=ENV)
    wait_line(session, "up", "the bare session")
    time.sleep(1.0)
    session_rss = peak_rss_mb(session.pid)
    assert session.stdin is not None
    session.stdin.write("\n")
    session.stdin.flush()
    session.wait(timeout=10)

    def col(rows: list[dict[str, Any]], key: str) -> list[float]:
        return [r[key] for r in rows]

    def row(name: str, rows: list[dict[str, Any]]) -> None:
        print(f"{name}: CPU % of a core {spread(col(rows, 'pct'))}   "
              f"us/packet {spread(col(rows, 'us_per_packet'))}")
        print(f"    wake-ups/packet {spread(col(rows, 'wakes_per_packet'))}   delivered a "
              f"packet: samples {spread(col(rows, 'samples_per_packet'))}, bytes "
              f"{spread(col(rows, 'bytes_per_packet'))}; keys {min(col(rows, 'keys')):.0f}, "
              f"health {spread(col(rows, 'health_bytes'))} bytes")
        print(f"    idle: CPU % of a core {spread(col(rows, 'idle_pct'))}   "
              f"wake-ups/s {spread(col(rows, 'idle_wakes_s'))}")

    how = "two bytes a millisecond" if args.trickle else "each whole"
    print(f"{args.packets} packets at {args.rate:.0f} Hz ({how}), {args.runs} runs each, one "
          f"subscriber on ifi/**; median (range); load average {load[0]:.1f} at the start, "
          f"{load_end[0]:.1f} at the end (2 cores here)")
    row("gateway", gw)
    row("bare loop, the same samples through the same publishers", bare)
    row("bare loop with plain publishers (no late joiners' cache)", plain)
    row("bare loop with the gateway's decoder and encoders in it", decoding)
    if compiled:
        row("compiled floor (Rust: read, decode, put frame and raw; no health)", compiled)
    ratios = [g["pct"] / b["pct"] for g, b in zip(gw, bare)]
    print(f"ratio gateway/bare loop, run by run: {spread(ratios)}")
    print(f"ratio gateway/bare loop with plain publishers, run by run: "
          f"{spread([g['pct'] / b['pct'] for g, b in zip(gw, plain)])}")
    print(f"ratio bare loop/bare loop with plain publishers (the cache), run by run: "
          f"{spread([b['pct'] / q['pct'] for b, q in zip(bare, plain)])}")
    print(f"ratio bare loop with the decoder and encoders/bare loop, run by run: "
          f"{spread([d['pct'] / b['pct'] for d, b in zip(decoding, bare)])}")
    idle = [g["idle_pct"] / b["idle_pct"] for g, b in zip(gw, bare)]
    print(f"ratio gateway/bare loop idle, run by run: {spread(idle)}")
    if compiled:
        print(f"ratio compiled floor/bare loop, run by run: "
              f"{spread([c['pct'] / b['pct'] for c, b in zip(compiled, bare)])}")
    if args.threads:
        for name, rows in (("gateway", gw), ("bare loop", bare)):
            print(f"{name} by thread, % of a core, each run's busiest first (a Python thread "
                  f"is named python; Zenoh's tx-N send, rx-N receive):")
            ranked = [sorted(r["threads"].items(), key=lambda kv: -kv[1]) for r in rows]
            for i in range(3):
                parts = [f"{r[i][0].split('[')[0]} {r[i][1]:.2f}" for r in ranked if i < len(r)]
                print(f"    #{i + 1}: " + ", ".join(parts))
    rss = statistics.median(col(gw, "rss_mb"))
    print(f"peak RSS: gateway {rss:.1f} MB, bare Python + Zenoh session {session_rss:.1f} MB, "
          f"ratio {rss / session_rss:.2f}x")


if __name__ == "__main__":
    main()
