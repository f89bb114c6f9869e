"""A soak: the gateway, a router and 10 subscribers for a long stretch of simulated time, with
the gateway's and the router's RSS and CPU sampled every few seconds.

The stream is the simulator's (``ifi-gateway simulate``, written once to a capture) replayed
by ``ifi-gateway serve --replay --speed X``, so 30 minutes of a robot pass in 30/X minutes;
the gateway is a client of an ``ifi-gateway router``, and the subscribers (plain Zenoh
sessions on ``ifi/**``, each counting what it receives) are the router's clients too. Written:
a CSV (one row a sample) and, where matplotlib is installed, a PNG of both curves against
simulated time. Printed: each process's RSS after warm-up (its range, against the 5 MB a soak
may drift), its CPU, what the subscribers received of what was published, and the load
average beside them. Every session: multicast scouting off, ``tcp/127.0.0.1`` endpoints on
ports picked free at run time; every wait is bounded.

    python bench/soak.py                   # 3 simulated minutes at --speed 10 (18 s)
    python bench/soak.py --long            # 30 simulated minutes (3 minutes at --speed 10)
    python bench/soak.py --minutes M --speed X --every S --csv FILE --png FILE
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from venue import ENV, cpu_ns, ep, free_port, read_line, rss_mb, wait_port

from ifi_client.protocol.layout import PACKET_SIZE
from ifi_client.simulator import PACKET_RATE_HZ

WARMUP_SHARE = 0.2  # the first fifth of the run is warm-up: caches, allocator pools, JIT-free
RSS_FLAT_MB = 5.0

SUBSCRIBER = """
import json, sys, time, msgpack, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("transport/shared_memory/enabled", "false")
got = {"n": 0, "first": None, "last": None}

def on_raw(s):
    seq = msgpack.unpackb(s.payload.to_bytes())["seq"]
    got["n"] += 1
    if got["first"] is None:
        got["first"] = seq
    got["last"] = seq

deadline = time.monotonic() + 60
while True:
    try:
        z = zenoh.open(c)
        break
    except zenoh.ZError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.2)
with z:
    z.declare_subscriber("ifi/*/raw", on_raw)
    print("ready", flush=True)
    sys.stdin.readline()
print(json.dumps(got), flush=True)
"""


def start(args: list[str], log: Path, pipe: bool = False) -> subprocess.Popen:
    with open(log, "wb") as fh:
        return subprocess.Popen(args, stdin=subprocess.PIPE if pipe else subprocess.DEVNULL,
                                stdout=subprocess.PIPE if pipe else fh, stderr=fh, env=ENV,
                                text=pipe)


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def plot(rows: list[dict[str, float]], path: str, title: str) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    t = [r["sim_min"] for r in rows]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(t, [r["gateway_rss_mb"] for r in rows], label="gateway")
    top.plot(t, [r["router_rss_mb"] for r in rows], label="router")
    top.set_ylabel("RSS (MB)")
    top.set_ylim(0, 1.25 * max(max(r["gateway_rss_mb"], r["router_rss_mb"]) for r in rows))
    top.legend(loc="lower right")
    top.grid(alpha=0.3)
    bottom.plot(t, [r["gateway_cpu_pct"] for r in rows], label="gateway")
    bottom.plot(t, [r["router_cpu_pct"] for r in rows], label="router")
    bottom.set_ylabel("CPU (% of one core)")
    bottom.set_xlabel("simulated minutes")
    bottom.set_ylim(bottom=0)
    bottom.legend(loc="upper right")
    bottom.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=3.0, help="simulated minutes (3)")
    ap.add_argument("--long", action="store_true", help="30 simulated minutes")
    ap.add_argument("--speed", type=float, default=10.0, help="replay speed factor (10)")
    ap.add_argument("--subscribers", type=int, default=10)
    ap.add_argument("--every", type=float, default=2.0, help="seconds between samples (2)")
    ap.add_argument("--csv", default="soak.csv", help="where to write the samples")
    ap.add_argument("--png", default="soak.png", help="where to draw them (needs matplotlib)")
    args = ap.parse_args()
    minutes = 30.0 if args.long else args.minutes
    real_s = minutes * 60 / args.speed
    procs: list[subprocess.Popen] = []
    rows: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="ifi-soak-") as tmp:
        folder = Path(tmp)
        capture = folder / "robot.bin"
        subprocess.run([sys.executable, "-m", "gateway", "simulate", "--seconds",
                        str(minutes * 60), "--out", str(capture)], check=True, env=ENV,
                       timeout=300)
        size = capture.stat().st_size
        port = free_port()
        try:
            router = start([sys.executable, "-m", "gateway", "router", "--no-multicast",
                            "--listen", ep(port), "--log-level", "warning"],
                           folder / "router.log")
            procs.append(router)
            wait_port(port, 30)
            subs = [start([sys.executable, "-c", SUBSCRIBER, ep(port)],
                          folder / f"sub{i}.log", pipe=True) for i in range(args.subscribers)]
            procs += subs
            ready_by = time.monotonic() + 90
            for s in subs:
                if read_line(s, ready_by - time.monotonic()).strip() != "ready":
                    raise RuntimeError("a subscriber did not start")
            gateway = start([sys.executable, "-m", "gateway", "serve", "--replay", str(capture),
                             "--speed", str(args.speed), "--exit-at-end", "--mode", "client",
                             "--connect", ep(port), "--no-multicast", "--name", "soak"],
                            folder / "gateway.log")
            procs.append(gateway)
            t0 = time.monotonic()
            last = {p.pid: (t0, cpu_ns(p.pid)) for p in (gateway, router)}
            deadline = t0 + real_s * 3 + 60  # a replay slowed by a busy machine still ends
            while gateway.poll() is None and time.monotonic() < deadline:
                time.sleep(args.every)
                now = time.monotonic()
                row = {"real_s": round(now - t0, 2),
                       "sim_min": round((now - t0) * args.speed / 60, 3)}
                for name, p in (("gateway", gateway), ("router", router)):
                    t_prev, c_prev = last[p.pid]
                    c = cpu_ns(p.pid)
                    rss = rss_mb(p.pid)
                    if not rss:  # it has just exited
                        continue
                    row[f"{name}_rss_mb"] = round(rss, 2)
                    row[f"{name}_cpu_pct"] = round((c - c_prev) / (now - t_prev) / 1e7, 3)
                    last[p.pid] = (now, c)
                if len(row) == 6:
                    row["load1"] = os.getloadavg()[0]
                    rows.append(row)
            elapsed = time.monotonic() - t0
            received = []
            answer_by = time.monotonic() + 30
            for s in subs:
                assert s.stdin is not None
                s.stdin.write("\n")
                s.stdin.flush()
                line = read_line(s, answer_by - time.monotonic()).strip()
                received.append(json.loads(line) if line else {"n": 0, "first": None,
                                                                "last": None})
        finally:
            stop(procs)
    packets = size // PACKET_SIZE
    if not rows:
        print("no samples: the gateway ended before the first", file=sys.stderr)
        return 1
    with open(args.csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    warm = rows[int(len(rows) * WARMUP_SHARE):] or rows
    load = statistics.mean(r["load1"] for r in rows)
    print(f"{minutes:g} simulated minutes at --speed {args.speed:g} ({packets} packets) in "
          f"{elapsed:.0f} s, {len(rows)} samples every {args.every:g} s; load average "
          f"{load:.1f} (mean of the samples' 1-minute figures; "
          f"{os.cpu_count()} cores)")
    for name in ("gateway", "router"):
        rss = [r[f"{name}_rss_mb"] for r in warm]
        cpu = [r[f"{name}_cpu_pct"] for r in warm]
        drift = max(rss) - min(rss)
        print(f"{name:8s} RSS after warm-up {min(rss):.1f}-{max(rss):.1f} MB (range "
              f"{drift:.1f} MB; {'flat' if drift <= RSS_FLAT_MB else 'NOT flat'} within "
              f"{RSS_FLAT_MB:g} MB), first to last {rss[-1] - rss[0]:+.1f} MB; CPU median "
              f"{statistics.median(cpu):.1f}% of a core ({min(cpu):.1f}-{max(cpu):.1f}), at "
              f"{PACKET_RATE_HZ * args.speed:.0f} packets a second")
    counts = [r["n"] for r in received]
    firsts = sorted({r["first"] for r in received if r["first"] is not None})
    lasts = sorted({r["last"] for r in received if r["last"] is not None})
    print(f"subscribers: raw packets received {min(counts)}-{max(counts)} of {packets} "
          f"published ({100 * min(counts) / packets:.2f}% at the least); first seq "
          f"{firsts}, last {lasts} (the replay numbers them 0-{packets - 1})")
    print(f"wrote {args.csv}")
    title = (f"soak: {minutes:g} simulated minutes at {args.speed:g}x, router + "
             f"{args.subscribers} subscribers, load average {load:.1f}")
    if plot(rows, args.png, title):
        print(f"wrote {args.png}")
    else:
        print("no plot: matplotlib is not installed (pip install matplotlib)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
