"""A whole event on the router network: N simulated gateways (separate ``ifi-gateway serve
--simulate`` processes, each its own team, 40 Hz, clients of a router) -> one or two routers
(``ifi-gateway router`` processes, the second meshed with the first) -> M subscriber processes,
some on ``ifi/**`` (a tool that takes every team) and the rest on one team each (a laptop
following one robot).

For each (N, M) it prints every subscriber's loss (gaps in each team's frame sequence numbers,
and a team never heard counts as a whole window lost), one-way latency median and p99 (each
frame's ``rx_time_ns``, the gateway's wall clock at the read, to the subscriber's wall clock
in its callback: all on one machine), router CPU and RSS, gateway CPU; then a table of every
run beside the one with one gateway and one subscriber, so the growth is visible. CPU is every
thread's time on CPU (``/proc/<pid>/task/*/schedstat``) over the measured window, in percent of
one core; the machine's own busy time (``/proc/stat``, every process, ours and others') and
the load average are printed beside it, and a row whose machine was busy near both cores says
the machine, not the software, is its limit.

Knobs: ``--router-set KEY=JSON`` and ``--gateway-set KEY=JSON`` (repeatable) put Zenoh config
values into the routers' and gateways' configs (``transport/link/tx/queue/batching/enabled=
false``, ...). ``--stuck K`` adds K subscribers on ``ifi/**`` that stop reading from the
warm-up on (the process is stopped, as a laptop whose lid closed; give a warm-up long enough
to fill the router's socket to it), to show what congestion control and queue sizes do to
everyone else.

Every session: multicast scouting off, ``tcp/127.0.0.1`` endpoints on ports picked free at run
time. Every wait is bounded; every process started is stopped on the way out.

    python bench/venue.py [--gateways 1,8,24] [--subscribers 1,10,40] [--routers 1]
                          [--seconds 10] [--all-share 0.2] [--stuck K]
                          [--router-set KEY=JSON ...] [--gateway-set KEY=JSON ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ifi_client.simulator import PACKET_RATE_HZ

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
FIRST_TEAM = 1001
RATE_HZ = PACKET_RATE_HZ  # the simulator's: one packet per controller loop, 38.2 Hz
SYNC_WAIT_S = 90.0  # longest for every gateway to be in sync, on a busy machine
STUCK_RCVBUF = 16384  # bytes: a stuck subscriber's socket fills in seconds, not minutes
MACHINE_BUSY = 180.0  # percent of one core: both cores near full


# -- the subscriber role (a process of its own) -----------------------------------------------

def role_sub(endpoint: str, key: str, rcvbuf: int = 0) -> None:
    """Count every sample; for frames, keep (team, seq, latency). Between ``go`` and ``stop``
    on stdin; prints one JSON line with the figures. ``rcvbuf``: the socket's receive buffer
    (a stuck subscriber's small one fills in seconds, where the kernel's default takes
    minutes)."""
    import msgpack
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("transport/shared_memory/enabled", "false")
    if rcvbuf:
        c.insert_json5("transport/link/tcp/so_rcvbuf", str(rcvbuf))
    state = {"on": False, "samples": 0}
    frames: list[tuple[int, int, int]] = []
    unpack = msgpack.unpackb

    def on_sample(s: Any) -> None:
        if not state["on"]:
            return
        now = time.time_ns()
        state["samples"] += 1
        k = str(s.key_expr)
        if k.endswith(("/status", "/legacy", "/extended", "/oi")):
            m = unpack(s.payload.to_bytes())
            frames.append((m["team"], m["seq"], now - m["rx_time_ns"]))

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
        z.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        for line in sys.stdin:
            if line.strip() == "go":
                state["on"] = True
            elif line.strip() == "stop":
                state["on"] = False
                break
    teams: dict[int, list[int]] = {}
    lat = []
    for team, seq, dt in frames:
        teams.setdefault(team, []).append(seq)
        lat.append(dt)
    print(json.dumps({"samples": state["samples"], "frames": len(frames),
                      "teams": {t: [len(set(s)), min(s), max(s)] for t, s in teams.items()},
                      "latency_ns": quantiles(lat)}), flush=True)


def quantiles(values: list[int]) -> list[float]:
    """[median, p99] or [] for nothing."""
    if not values:
        return []
    values = sorted(values)
    p99 = values[min(len(values) - 1, math.ceil(0.99 * len(values)) - 1)]
    return [statistics.median(values), p99]


# -- measuring processes ----------------------------------------------------------------------

def cpu_ns(pid: int) -> int:
    """Time on CPU of every thread of ``pid`` so far, in nanoseconds."""
    total = 0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/schedstat") as fh:
                    total += int(fh.read().split()[0])
            except (OSError, ValueError, IndexError):
                pass
    except OSError:
        pass
    return total


def rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def machine_busy() -> tuple[int, int]:
    """(busy, total) jiffies of every CPU so far, from /proc/stat."""
    with open("/proc/stat") as fh:
        parts = [int(x) for x in fh.readline().split()[1:]]
    idle = parts[3] + parts[4]  # idle, iowait
    total = sum(parts[:8])  # guest time is already inside user
    return total - idle, total


def read_line(popen: subprocess.Popen, timeout: float) -> str:
    """The next line a child prints, or "" if it prints none within ``timeout`` (or died)."""
    assert popen.stdout is not None
    ready, _, _ = select.select([popen.stdout], [], [], max(0.0, timeout))
    return popen.stdout.readline() if ready else ""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_port(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listening on port {port} after {timeout} s")


def config_file(sets: list[str], folder: Path, name: str) -> str | None:
    """A JSON (so JSON5) Zenoh config holding ``KEY=JSON`` values, or None without any."""
    if not sets:
        return None
    conf: dict[str, Any] = {}
    for item in sets:
        key, _, value = item.partition("=")
        node = conf
        parts = key.strip("/").split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = json.loads(value)
    path = folder / f"{name}.json5"
    path.write_text(json.dumps(conf))
    return str(path)


@dataclass
class Proc:
    kind: str  # router, gateway, sub, stuck
    popen: subprocess.Popen
    key: str = ""
    log: Path | None = None
    cpu0: int = 0
    cpu: float = 0.0  # percent of one core over the window
    rss: float = 0.0
    result: dict[str, Any] = field(default_factory=dict)


class Venue:
    """The processes of one run, all stopped by ``close``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: list[Proc] = []

    def start(self, kind: str, args: list[str], key: str = "", pipe: bool = False) -> Proc:
        log = self.folder / f"{kind}{len(self.procs)}.log"
        with open(log, "wb") as fh:
            p = subprocess.Popen(args, stdin=subprocess.PIPE if pipe else subprocess.DEVNULL,
                                 stdout=subprocess.PIPE if pipe else fh, stderr=fh, env=ENV,
                                 text=pipe)
        proc = Proc(kind, p, key, log)
        self.procs.append(proc)
        return proc

    def of(self, *kinds: str) -> list[Proc]:
        return [p for p in self.procs if p.kind in kinds]

    def stop(self, procs: list[Proc]) -> None:
        for p in procs:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGCONT)
                p.popen.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait(timeout=5)
            self.procs.remove(p)

    def close(self) -> None:
        self.stop(list(self.procs))


def start_routers(v: Venue, count: int, config: str | None) -> list[str]:
    """``count`` routers, each after the first connecting to the first; their endpoints."""
    ports = [free_port() for _ in range(count)]
    for i, port in enumerate(ports):
        args = [sys.executable, "-m", "gateway", "router", "--no-multicast", "--listen",
                ep(port), "--log-level", "warning"]
        if i:
            args += ["--connect", ep(ports[0])]
        if config:
            args += ["--zenoh-config", config]
        v.start("router", args)
    for port, r in zip(ports, v.of("router")):
        try:
            wait_port(port, 30)
        except RuntimeError:
            log = r.log.read_text(errors="replace")[-500:] if r.log else ""
            raise RuntimeError(f"a router did not start: {log}") from None
    return [ep(p) for p in ports]


def start_gateways(v: Venue, n: int, routers: list[str], config: str | None) -> None:
    for i in range(n):
        team = FIRST_TEAM + i
        args = [sys.executable, "-m", "gateway", "serve", "--simulate", "--team", str(team),
                "--name", f"gw-{team}", "--mode", "client", "--connect",
                routers[i % len(routers)], "--no-multicast"]
        if config:
            args += ["--zenoh-config", config]
        v.start("gateway", args)
    deadline = time.monotonic() + SYNC_WAIT_S
    for g in v.of("gateway"):
        assert g.log is not None
        while "in sync" not in g.log.read_text(errors="replace"):
            if g.popen.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"a gateway did not start: {g.log.read_text()[-500:]}")
            time.sleep(0.1)


def start_subs(v: Venue, m: int, n: int, share: float, stuck: int,
               routers: list[str]) -> None:
    n_all = max(1, round(m * share)) if m else 0
    script = str(Path(__file__).resolve())
    for i in range(m + stuck):
        if i < n_all or i >= m:
            key = "ifi/**"
        else:
            key = f"ifi/{FIRST_TEAM + (i - n_all) % n}/**"
        kind = "stuck" if i >= m else "sub"
        rcvbuf = str(STUCK_RCVBUF if kind == "stuck" else 0)
        v.start(kind, [sys.executable, script, "--role", "sub", routers[i % len(routers)], key,
                       rcvbuf], key=key, pipe=True)
    deadline = time.monotonic() + 90
    for s in v.of("sub", "stuck"):
        line = read_line(s.popen, deadline - time.monotonic())  # "ready", or ""
        if line.strip() != "ready":
            raise RuntimeError(f"a subscriber did not start ({line!r}): "
                               f"{s.log.read_text()[-500:] if s.log else ''}")
    for s in v.of("stuck"):
        # It stops reading from here on: its socket buffers fill during the warm-up, and then
        # the router's queue to it.
        s.popen.send_signal(signal.SIGSTOP)


@dataclass
class Run:
    n: int
    m: int
    routers: int
    window_s: float
    load: tuple[float, float, float]
    machine_pct: float
    ours_pct: float
    router_cpu: list[float]
    router_rss: list[float]
    gateway_cpu: list[float]
    subs: list[dict[str, Any]]
    sub_cpu: float

    def group(self, kind: str) -> dict[str, float] | None:
        """Over the subscribers of one kind (``all`` or ``team``): worst loss, median of their
        medians, worst p99."""
        rows = [s for s in self.subs if s["kind"] == kind]
        if not rows:
            return None
        with_lat = [s for s in rows if s["p50_ms"] is not None]
        return {"count": len(rows), "loss": max(s["loss"] for s in rows),
                "p50": statistics.median(s["p50_ms"] for s in with_lat) if with_lat else math.nan,
                "p99": max(s["p99_ms"] for s in with_lat) if with_lat else math.nan,
                "rate": statistics.median(s["samples_s"] for s in rows)}

    @property
    def machine_limited(self) -> bool:
        return self.machine_pct >= MACHINE_BUSY


def loss_of(result: dict[str, Any], expected_teams: list[int], window_s: float) -> float:
    """Frames missing from each team's sequence over the window, a team never heard as a whole
    window's worth (a packet per controller loop), as a fraction of what should have arrived."""
    missing, should = 0, 0
    teams = {int(t): v for t, v in result["teams"].items()}
    for team in expected_teams:
        if team in teams:
            distinct, lo, hi = teams[team]
            span = hi - lo + 1
            missing += span - distinct
            should += span
        else:
            missing += round(window_s * RATE_HZ)
            should += round(window_s * RATE_HZ)
    return missing / should if should else 0.0


def measure(v: Venue, n: int, m: int, routers: int, seconds: float) -> Run:
    subs = v.of("sub")
    for s in subs:
        assert s.popen.stdin is not None
        s.popen.stdin.write("go\n")
        s.popen.stdin.flush()
    busy0, total0 = machine_busy()
    t0 = time.monotonic()
    for p in v.procs:
        p.cpu0 = cpu_ns(p.popen.pid)
    time.sleep(seconds)
    dt = time.monotonic() - t0
    for p in v.procs:
        p.cpu = (cpu_ns(p.popen.pid) - p.cpu0) / dt / 1e7
        p.rss = rss_mb(p.popen.pid)
    busy1, total1 = machine_busy()
    load = os.getloadavg()
    for s in subs:
        assert s.popen.stdin is not None
        s.popen.stdin.write("stop\n")
        s.popen.stdin.flush()
    cores = os.cpu_count() or 1
    machine = (busy1 - busy0) / max(1, total1 - total0) * 100 * cores
    rows = []
    teams = [FIRST_TEAM + i for i in range(n)]
    deadline = time.monotonic() + 30
    for s in subs:
        line = read_line(s.popen, deadline - time.monotonic())
        r = json.loads(line) if line.strip() else {"samples": 0, "frames": 0, "teams": {},
                                                    "latency_ns": []}
        expected = teams if s.key == "ifi/**" else [int(s.key.split("/")[1])]
        lat = r["latency_ns"]
        rows.append({"kind": "all" if s.key == "ifi/**" else "team", "key": s.key,
                     "samples_s": r["samples"] / dt, "frames": r["frames"],
                     "loss": loss_of(r, expected, dt),
                     "p50_ms": lat[0] / 1e6 if lat else None,
                     "p99_ms": lat[1] / 1e6 if lat else None, "cpu": s.cpu})
    return Run(n, m, routers, dt, load, machine, sum(p.cpu for p in v.procs),
               [p.cpu for p in v.of("router")], [p.rss for p in v.of("router")],
               [p.cpu for p in v.of("gateway")], rows, sum(s.cpu for s in subs))


def ms(x: float | None) -> str:
    return "-" if x is None or math.isnan(x) else f"{x:.2f}"


def print_run(r: Run, stuck: int) -> None:
    la = "/".join(f"{x:.1f}" for x in r.load)
    print(f"\n== {r.n} gateways x {r.m} subscribers, {r.routers} router(s)"
          + (f", {stuck} stuck" if stuck else "")
          + f": {r.window_s:.1f} s window, load average {la}")
    print(f"   router CPU {' + '.join(f'{c:.1f}%' for c in r.router_cpu)}, RSS "
          f"{' + '.join(f'{x:.1f}' for x in r.router_rss)} MB; gateway CPU "
          f"{statistics.mean(r.gateway_cpu):.2f}% each, {sum(r.gateway_cpu):.1f}% in all; "
          f"subscribers {r.sub_cpu:.1f}%; ours {r.ours_pct:.0f}%, the machine {r.machine_pct:.0f}%"
          f" of {100 * (os.cpu_count() or 1)}%"
          + ("  <- the machine is the limit" if r.machine_limited else ""))
    for i, s in enumerate(r.subs):
        print(f"   sub {i:2d} {s['key']:<12} {s['samples_s']:7.0f} samples/s  loss "
              f"{100 * s['loss']:6.2f}%  p50 {ms(s['p50_ms']):>6} ms  p99 {ms(s['p99_ms']):>7} ms"
              f"  cpu {s['cpu']:5.1f}%")


def print_table(runs: list[Run], base: Run | None) -> None:
    print("\n| gateways x subscribers (on ifi/** + one team) | routers | loss, worst | "
          "p50 / p99 ms, ifi/** | p50 / p99 ms, one team | router CPU | router RSS MB | "
          "gateway CPU each | all of this run | machine busy | load avg | limit |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        a, t = r.group("all"), r.group("team")
        loss = max((g["loss"] for g in (a, t) if g), default=0.0)
        cpu = sum(r.router_cpu)
        growth = ""
        if base is not None and r is not base and sum(base.router_cpu) > 0:
            growth = f" ({cpu / sum(base.router_cpu):.1f}x)"
        if not r.machine_limited:
            limit = "loss with cores to spare" if loss > 0.005 else "none reached"
        elif r.ours_pct >= MACHINE_BUSY * 0.75:
            limit = "the machine: both cores busy, mostly with this run"
        else:
            limit = "the machine: both cores busy, mostly with other work"
        print(f"| {r.n} x {r.m} ({a['count'] if a else 0} + {t['count'] if t else 0}) | "
              f"{r.routers} | {100 * loss:.2f}% | "
              f"{ms(a['p50']) if a else '-'} / {ms(a['p99']) if a else '-'} | "
              f"{ms(t['p50']) if t else '-'} / {ms(t['p99']) if t else '-'} | "
              f"{cpu:.1f}%{growth} | {sum(r.router_rss):.0f} | "
              f"{statistics.mean(r.gateway_cpu):.2f}% | {r.ours_pct:.0f}% | "
              f"{r.machine_pct:.0f}% | "
              f"{r.load[0]:.1f} | {limit} |")


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", nargs=4, metavar=("ROLE", "ENDPOINT", "KEY", "RCVBUF"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--gateways", type=ints, default=[1, 8, 24], metavar="N,N,...")
    ap.add_argument("--subscribers", type=ints, default=[1, 10, 40], metavar="M,M,...")
    ap.add_argument("--routers", type=int, choices=(1, 2), default=1)
    ap.add_argument("--seconds", type=float, default=10.0, help="measured window per run")
    ap.add_argument("--warmup", type=float, default=2.0,
                    help="seconds between the subscribers' start and the window")
    ap.add_argument("--all-share", type=float, default=0.2,
                    help="share of the subscribers on ifi/** (at least one); the rest follow "
                         "one team each")
    ap.add_argument("--stuck", type=int, default=0,
                    help="subscribers on ifi/** that stop reading from the warm-up on")
    ap.add_argument("--router-set", action="append", default=[], metavar="KEY=JSON")
    ap.add_argument("--gateway-set", action="append", default=[], metavar="KEY=JSON")
    args = ap.parse_args()
    if args.role:
        role_sub(args.role[1], args.role[2], int(args.role[3]))
        return 0
    runs: list[Run] = []
    base: Run | None = None
    with tempfile.TemporaryDirectory(prefix="ifi-venue-") as tmp:
        folder = Path(tmp)
        rconf = config_file(args.router_set, folder, "router")
        gconf = config_file(args.gateway_set, folder, "gateway")
        print(f"{os.cpu_count()} cores; load average at start "
              f"{'/'.join(f'{x:.1f}' for x in os.getloadavg())}; routers "
              f"{args.router_set or 'as ifi-gateway router sets them'}; gateways "
              f"{args.gateway_set or 'as serve sets them'}", flush=True)
        cells = [(1, 1)] + [(n, m) for n in args.gateways for m in args.subscribers
                            if (n, m) != (1, 1)]
        by_n: dict[int, list[int]] = {}
        for n, m in cells:
            by_n.setdefault(n, []).append(m)
        for n, ms_ in by_n.items():
            v = Venue(folder)
            try:
                endpoints = start_routers(v, args.routers, rconf)
                start_gateways(v, n, endpoints, gconf)
                for m in ms_:
                    start_subs(v, m, n, args.all_share, args.stuck, endpoints)
                    time.sleep(args.warmup)
                    r = measure(v, n, m, args.routers, args.seconds)
                    v.stop(v.of("sub", "stuck"))
                    print_run(r, args.stuck)
                    sys.stdout.flush()
                    runs.append(r)
                    if (n, m) == (1, 1):
                        base = r
            finally:
                v.close()
    print_table(runs, base)
    return 0


if __name__ == "__main__":
    sys.exit(main())
