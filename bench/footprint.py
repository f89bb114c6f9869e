"""The gateway's footprint at the real packet rate: CPU time per 1,000 packets at 40 Hz and
peak RSS, read from /proc for a gateway subprocess on a pseudo-terminal with one subscriber.

Baselines from the same run: the same gateway idle (no packets) for the same wall time, and
the peak RSS of a bare Python process holding one Zenoh session. Aim: under 1% of one core,
under 80 MB.

    python bench/footprint.py [--packets N]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)  # the installed packages (scripts/dev bench, or a venv with both)
TICK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


BARE = """
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
with zenoh.open(c):
    print("up", flush=True)
    sys.stdin.readline()
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=40.0)
    args = ap.parse_args()
    from ifi_client.protocol.simulator import Simulator

    sim = Simulator()
    master, slave = os.openpty()
    tty.setraw(slave)
    port = free_port()
    gw = subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--serial",
                           os.ttyname(slave), "--listen", f"tcp/127.0.0.1:{port}",
                           "--no-multicast", "--name", "bench", "--log-level", "warning"],
                          env=ENV)
    time.sleep(1.5)
    sub = subprocess.Popen([sys.executable, str(ROOT / "bench" / "latency.py"), "sub-gateway",
                            str(port), str(args.packets)], stdout=subprocess.PIPE, text=True,
                           env=ENV)
    try:
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        wall = args.packets / args.rate
        c0 = cpu_seconds(gw.pid)
        time.sleep(wall)
        idle = cpu_seconds(gw.pid) - c0
        c1 = cpu_seconds(gw.pid)
        t = time.monotonic()
        for i in range(args.packets):
            os.write(master, sim.packet(i))
            t += 1 / args.rate
            time.sleep(max(0.0, t - time.monotonic()))
        busy = cpu_seconds(gw.pid) - c1
        rss = peak_rss_mb(gw.pid)
    finally:
        gw.terminate()
        gw.wait(timeout=10)
        sub.kill()
        os.close(master)
        os.close(slave)
    bare = subprocess.Popen([sys.executable, "-c", BARE], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=ENV)
    assert bare.stdout is not None and bare.stdout.readline().strip() == "up"
    time.sleep(1.0)
    bare_rss = peak_rss_mb(bare.pid)
    assert bare.stdin is not None
    bare.stdin.write("\n")
    bare.stdin.flush()
    bare.wait(timeout=10)
    per_1000 = busy / args.packets * 1000
    print(f"{args.packets} packets at {args.rate:.0f} Hz over {wall:.1f} s")
    print(f"gateway CPU, streaming : {busy:.3f} s = {per_1000:.3f} s per 1000 packets = "
          f"{busy / wall * 100:.2f}% of one core")
    print(f"gateway CPU, idle      : {idle:.3f} s over the same time = "
          f"{idle / wall * 100:.2f}% of one core")
    print(f"ratio streaming/idle   : {busy / idle:.2f}x" if idle > 0 else
          "ratio streaming/idle   : idle used no measurable CPU")
    print(f"peak RSS: gateway {rss:.1f} MB, bare Python + Zenoh session {bare_rss:.1f} MB, "
          f"ratio {rss / bare_rss:.2f}x")


if __name__ == "__main__":
    main()
