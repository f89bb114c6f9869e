"""One-way latency: the last byte of a packet written to a pseudo-terminal -> the typed message
in a subscriber callback in another process, through a gateway subprocess. In the same run, the
baseline: raw Zenoh one-way latency of a same-sized message between two processes.

Both are measured at 40 Hz over --packets packets (default 400) with CLOCK_MONOTONIC, which
all processes on one Linux machine share. Printed: median and p99 of each, and their ratio.
Also the engine's floor: a bare Python loop in the gateway's place that selects on the pty,
reads, and puts what the gateway puts for each packet (its frame and raw message on the same
keys, the same sizes, made ahead; health once a second), with the gateway's session settings
and publishers and nothing decoded or encoded, to a plain Python subscriber on the frame keys
whose callback keeps the payload; the same loop with Zenoh's plain publishers (what the
AdvancedPublisher's cache for late joiners costs); and the gateway to the same subscriber,
with its ratio to each bare loop (aim: 1.2x the first). The pty hop and a publisher woken from
idle are what the bare loop adds to raw Zenoh. Aim for the typed path: gateway median within
1.3x of raw Zenoh, p99 under 3 ms.

``--rust`` also times the path to the Rust client's typed callback (examples/latency_sub.rs);
``--compiled`` also runs the compiled read-decode-put floor (examples/live_floor.rs: the Rust
crate's decoder and the gateway's publisher settings, nothing else; a benchmark only) in the
gateway's place, to each client.

Each of ``--runs`` runs (default 3) measures every path once, raw Zenoh first; printed are the
medians over runs with their range, and each path's ratio to raw Zenoh: of the medians over
runs (the baseline itself swings from run to run here), with the range of the run-by-run
ratios.

``--orders`` measures instead how the gateway's live path fares whatever order a robot sends
its RC frames in: for each order (the simulator's status, extended, legacy; legacy, extended,
legacy, status; the same with one frame in ten out of pattern; legacy, legacy, extended,
status), in ``auto`` and with ``--source rc``, packets written to a pty at 40 Hz and an
independent subscriber on ``ifi/**`` stamping each raw message: median and p99 one-way
latency, the ratio of the median to the simulator's order in auto in the same run, packets
published of packets fed, the share published on their 26th byte (within half a packet period
of the write: a packet held for the next one arrives a whole period late), and how long after
its write the last packet was published.

    python bench/latency.py [--packets N] [--rate HZ] [--runs N] [--rust] [--compiled]
    python bench/latency.py --orders [--packets N] [--runs N]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator, Sized
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)  # the installed packages (scripts/dev bench, or a venv with both)
WARMUP = 12  # packets before the decoder is locked and the mode detected are not timed


def now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconfig(mode: str, connect: str | None = None, listen: str | None = None):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", f'"{mode}"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    c.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    return c


# -- roles run as subprocesses -----------------------------------------------------------------

def receive(got: Sized, count: int) -> None:
    """Say ready, then wait (bounded) until the callback has collected ``count``."""
    print("ready", flush=True)
    deadline = time.monotonic() + count / 10 + 30
    while len(got) < count and time.monotonic() < deadline:
        time.sleep(0.05)


def role_sub_gateway(port: int, count: int) -> None:
    from ifi_client import Client

    times: dict[int, tuple[int, int]] = {}

    def on_msg(msg) -> None:
        times[msg.seq] = (now_ns(), time.time_ns() - msg.rx_time_ns)

    with Client(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast=False) as c:
        c.subscribe("*", callback=on_msg, history=False)
        receive(times, count)
    print(json.dumps(times), flush=True)


def role_sub_plain(port: int, count: int) -> None:
    """A plain Zenoh subscriber on the gateway's frame keys: its callback stamps the time and
    keeps the payload, as the raw baseline's does; no check, no typed message (seq is read
    from the payloads afterwards)."""
    import msgpack
    import zenoh

    got: list[tuple[int, bytes]] = []

    def on_sample(s) -> None:
        t = now_ns()
        if not str(s.key_expr).endswith("/raw"):
            got.append((t, s.payload.to_bytes()))

    with zenoh.open(zconfig("client", connect=f"tcp/127.0.0.1:{port}")) as z:
        z.declare_subscriber("ifi/*/*", on_sample)
        receive(got, count)
    times = {msgpack.unpackb(p)["seq"]: t for t, p in got}
    print(json.dumps(times), flush=True)


def role_sub_all(port: int) -> None:
    """An independent subscriber on ``ifi/**``: stamps every raw message (one a packet, the
    last included) until told on stdin to stop, then prints {seq: time}."""
    import msgpack
    import zenoh

    got: list[tuple[int, bytes]] = []

    def on_sample(s) -> None:
        t = now_ns()
        if str(s.key_expr).endswith("/raw"):
            got.append((t, s.payload.to_bytes()))

    with zenoh.open(zconfig("client", connect=f"tcp/127.0.0.1:{port}")) as z:
        z.declare_subscriber("ifi/**", on_sample)
        print("ready", flush=True)
        sys.stdin.readline()
    times = {msgpack.unpackb(p)["seq"]: t for t, p in got}
    print(json.dumps(times), flush=True)


def role_sub_raw(port: int, count: int) -> None:
    import zenoh

    times: dict[int, int] = {}

    def on_sample(s) -> None:
        t = now_ns()
        times[int.from_bytes(s.payload.to_bytes()[:8], "little")] = t

    with zenoh.open(zconfig("client", connect=f"tcp/127.0.0.1:{port}")) as z:
        z.declare_subscriber("bench/raw", on_sample)
        receive(times, count)
    print(json.dumps(times), flush=True)


def role_pub_raw(port: int, count: int, rate: float, size: int) -> None:
    import zenoh

    with zenoh.open(zconfig("peer", listen=f"tcp/127.0.0.1:{port}")) as z:
        pub = z.declare_publisher("bench/raw", encoding="application/msgpack",
                                  congestion_control=zenoh.CongestionControl.DROP, express=True)
        print("ready", flush=True)
        sys.stdin.readline()  # the subscriber is up
        sent: dict[int, int] = {}
        t = time.monotonic()
        for i in range(count):
            payload = i.to_bytes(8, "little") + bytes(size - 8)
            sent[i] = now_ns()
            pub.put(payload)
            t += 1 / rate
            time.sleep(max(0.0, t - time.monotonic()))
        time.sleep(0.5)
    print(json.dumps(sent), flush=True)


def bare_samples(count: int) -> list[tuple[str, bytes, bytes]]:
    """What the gateway puts for packet ``i`` of the bench's stream (``Simulator().packet(i)``):
    its frame key's kind, the frame and the raw message, made ahead so the bare loop encodes
    nothing (the same sizes as the gateway's)."""
    from ifi_client.protocol import wire
    from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE, frame_kind
    from ifi_client.simulator import Simulator

    sim = Simulator()
    t = time.time_ns()  # as many bytes as a receive time has
    out = []
    for i in range(count):
        packet = sim.packet(i)
        kind = frame_kind(packet, False)
        out.append((kind, wire.msgpack_encoder(kind, DEFAULT_BATTERY_SCALE)(packet, i, t),
                    wire.raw_encoder(kind)(packet, i, t)))
    return out


def bare_health() -> bytes:
    """A health message as large as the bench gateway's."""
    from ifi_client.protocol.messages import Health

    counts = {"oi": 0, "legacy": 10_000, "extended": 10_000, "status": 10_000, "undefined": 0}
    rates = {"oi": 0.0, "legacy": 12.5, "extended": 12.5, "status": 12.5}
    return Health(
        name="bench", version="0.0.0", time_ns=time.time_ns(), uptime_s=1000.123,
        source="/dev/pts/10", source_state="open", source_error="", detected_mode="rc",
        locked=True, team=1234, teams_seen=(1234,), bytes_read=780_000, bytes_discarded=0,
        packets=counts, rates_hz=rates, expected_rates_hz=rates, resyncs=0,
        candidates_rejected=0, team_changes=0, undefined_frames=0, reconnects=0,
        published=60_000, extra={"zenoh_state": "open", "zenoh_error": "",
                                 "teams_forgotten": 0},
        serial_low_latency=False, latency_timer_ms=None).to_msgpack()


def role_pub_bare(tty_path: str, port: int, count: int, decoding: bool = False,
                  plain: bool = False) -> None:
    """The bare loop: select on the pty, read, and put what the gateway puts for each packet
    (its frame and raw message, made ahead by ``bare_samples``: the same keys and sizes), and a
    health message once a second; the same session settings and publishers as the gateway
    (``gateway.publisher.declare_publisher``: zenoh-ext's AdvancedPublisher with its one-sample
    cache, as the compiled floor has too), nothing decoded or encoded. Packets are counted as
    they arrive whole.

    ``decoding``: the same loop with the gateway's decoder and encoders in it (a
    ``StreamDecoder`` with ``serve``'s builder; each packet it makes put as made), to tell
    what decoding costs from what the rest of the gateway does. ``plain``: Zenoh's plain
    publishers instead (no cache for late joiners), to show what the cache costs."""
    import select

    import zenoh

    from gateway.publisher import _tune_for_telemetry, declare_publisher, priority_of
    from ifi_client.client.session import SessionOptions
    from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
    from ifi_client.protocol.messages import MSGPACK_ENCODING

    samples = bare_samples(count)
    health = bare_health()
    fd = os.open(tty_path, os.O_RDONLY | os.O_NOCTTY)
    config = SessionOptions(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], multicast=False,
                            timestamping=True).to_config()
    _tune_for_telemetry(config)
    with zenoh.open(config) as z:
        def publisher(key: str):
            if not plain:
                return declare_publisher(z, key)
            return z.declare_publisher(key, encoding=MSGPACK_ENCODING,
                                       congestion_control=zenoh.CongestionControl.DROP,
                                       priority=priority_of(key))

        pubs = {k: publisher(f"ifi/1234/{k}") for k in ("legacy", "extended", "status", "raw")}
        frame_pubs = [(pubs[kind], frame, raw) for kind, frame, raw in samples]
        raw_pub = pubs["raw"]
        health_pub = publisher("ifi/gateway/bench/health")
        decoder = None
        if decoding:
            import gc

            from gateway.serve import Encoded, encoded_builder
            from ifi_client.protocol.stream import StreamDecoder

            decoder = StreamDecoder(build=encoded_builder(DEFAULT_BATTERY_SCALE))
            gc.freeze()  # as serve does
        print("ready", flush=True)
        n, pending = 0, 0
        next_health = time.monotonic() + 1.0
        while True:
            wait = next_health - time.monotonic()
            if wait <= 0:
                health_pub.put(health)
                next_health += 1.0
                continue
            ready_fds, _, _ = select.select([fd], [], [], wait)
            if not ready_fds:
                continue
            try:
                data = os.read(fd, 4096)
            except OSError:  # the bench closed the pty
                break
            if not data:
                break
            if decoder is not None:  # as serve's reader: the short path, else the general
                t = time.time_ns()
                one = decoder.next_packet(data, t)
                for item in [one] if one is not None else decoder.receive_data(data, t):
                    if type(item) is Encoded:
                        pubs[item.kind].put(item.frame)
                        raw_pub.put(item.raw)
                continue
            pending += len(data)
            while pending >= 26:  # whole packets, as written
                pending -= 26
                pub, frame, raw = frame_pubs[n % count]
                pub.put(frame)
                raw_pub.put(raw)
                n += 1


# -- the measurement ---------------------------------------------------------------------------

def spawn(*args: str, stdin: bool = False) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE if stdin else None, text=True, env=ENV)


def ready(p: subprocess.Popen) -> None:
    assert p.stdout is not None
    line = p.stdout.readline().strip()
    if line != "ready":
        raise SystemExit(f"helper process failed to start: {line!r}")


def summary(lat_ns: list[int]) -> tuple[float, float]:
    ms = sorted(x / 1e6 for x in lat_ns)
    return statistics.median(ms), ms[min(len(ms) - 1, int(len(ms) * 0.99))]


def write_paced(fd: int, packets: list[bytes], rate: float,
                clock: Callable[[], int] = now_ns) -> dict[int, int]:
    """Write each packet whole at ``rate`` a second; returns when each one's write returned."""
    sent: dict[int, int] = {}
    t = time.monotonic()
    for i, packet in enumerate(packets):
        os.write(fd, packet)
        sent[i] = clock()
        t += 1 / rate
        time.sleep(max(0.0, t - time.monotonic()))
    return sent


RUST_SUB = ROOT / "clients/rust/target/release/examples/latency_sub"
COMPILED = ROOT / "clients/rust/target/release/examples/live_floor"


def build_rust(flag: str, *targets: str) -> None:
    """Release builds of the Rust targets a flag needs (minutes the first time), each
    ``example:NAME`` or ``bin:NAME``: the example ``latency_sub`` is the Rust client's typed
    subscriber, ``live_floor`` the compiled read-decode-put floor."""
    for target in targets:
        kind, name = target.split(":")
        try:
            subprocess.run(["cargo", "build", "--release", "--quiet", f"--{kind}", name],
                           cwd=ROOT / "clients/rust", check=True)
        except (OSError, subprocess.CalledProcessError) as e:
            raise SystemExit(f"{flag}: cannot build the Rust {kind} {name}: {e}") from None


@contextlib.contextmanager
def gateway_on_pty(compiled: bool = False) -> Iterator[tuple[int, int]]:
    """A gateway subprocess (``compiled``: the compiled floor instead) reading a fresh pty:
    yields (the pty's writing end, its port)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    if compiled:
        gw = subprocess.Popen([str(COMPILED), os.ttyname(slave), endpoint],
                              stdout=subprocess.PIPE, text=True)
    else:
        gw = subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--serial",
                               os.ttyname(slave), "--listen", endpoint, "--no-multicast",
                               "--name", "bench", "--source", "rc", "--log-level", "warning"],
                              env=ENV)
    try:
        if compiled:
            ready(gw)
        time.sleep(1.5)
        yield master, port
    finally:
        gw.terminate()
        gw.wait(timeout=10)
        os.close(master)
        os.close(slave)


def through_gateway(sub_argv: Callable[[int, int], list[str]], count: int, rate: float,
                    clock: Callable[[], int], compiled: bool = False,
                    ) -> tuple[dict[int, int], dict[int, Any]]:
    """Packets through a gateway (or the compiled loop) to the subscriber
    ``sub_argv(port, count)`` starts: (write times, what the subscriber printed for each
    seq)."""
    from ifi_client.simulator import Simulator

    sim = Simulator()
    with gateway_on_pty(compiled) as (master, port):
        sub = subprocess.Popen(sub_argv(port, count + WARMUP), stdout=subprocess.PIPE,
                               text=True, env=ENV)
        ready(sub)
        time.sleep(0.5)
        sent = write_paced(master, [sim.packet(i) for i in range(count + WARMUP)], rate, clock)
        out, _ = sub.communicate(timeout=60)
    got = {int(k): v for k, v in json.loads(out.strip().splitlines()[-1]).items()}
    return sent, got


def measure_rust(count: int, rate: float, compiled: bool = False) -> list[int]:
    """Through the gateway to the Rust client's typed callback (wall-clock stamps both
    sides: Rust's monotonic clock cannot be read as a number)."""
    sent, got = through_gateway(
        lambda port, n: [str(RUST_SUB), f"tcp/127.0.0.1:{port}", str(n)], count, rate,
        time.time_ns, compiled)
    return [got[i] - sent[i] for i in range(WARMUP, count + WARMUP) if i in got]


def measure_gateway(count: int, rate: float,
                    compiled: bool = False) -> tuple[list[int], list[int]]:
    sent, got = through_gateway(
        lambda port, n: [sys.executable, __file__, "sub-gateway", str(port), str(n)], count,
        rate, now_ns, compiled)
    timed = [i for i in range(WARMUP, count + WARMUP) if i in got]
    lat = [got[i][0] - sent[i] for i in timed]
    after_read = [got[i][1] for i in timed]  # from the gateway's read returning to the callback
    return lat, after_read


def measure_plain(count: int, rate: float) -> list[int]:
    """Through the gateway to a plain Zenoh subscriber (role_sub_plain)."""
    sent, got = through_gateway(
        lambda port, n: [sys.executable, __file__, "sub-plain", str(port), str(n)], count,
        rate, now_ns)
    return [got[i] - sent[i] for i in range(WARMUP, count + WARMUP) if i in got]


def measure_raw(count: int, rate: float, size: int) -> list[int]:
    port = free_port()
    pub = spawn("pub-raw", str(port), str(count), str(rate), str(size), stdin=True)
    ready(pub)
    sub = spawn("sub-raw", str(port), str(count))
    ready(sub)
    time.sleep(0.5)
    assert pub.stdin is not None
    pub.stdin.write("go\n")
    pub.stdin.flush()
    out_pub, _ = pub.communicate(timeout=count / rate + 60)
    out_sub, _ = sub.communicate(timeout=60)
    sent = {int(k): v for k, v in json.loads(out_pub.strip().splitlines()[-1]).items()}
    got = {int(k): v for k, v in json.loads(out_sub.strip().splitlines()[-1]).items()}
    return [got[i] - sent[i] for i in sent if i in got]


def measure_bare(count: int, rate: float, plain: bool = False) -> list[int]:
    """Through the bare loop (role_pub_bare; ``plain``: with plain publishers) in the
    gateway's place to the same plain subscriber as ``measure_plain``'s."""
    from ifi_client.simulator import Simulator

    sim = Simulator()
    master, slave = os.openpty()
    tty.setraw(slave)
    port = free_port()
    pub = spawn("pub-bare", os.ttyname(slave), str(port), str(count + WARMUP),
                *(["plain"] if plain else []))
    try:
        ready(pub)
        sub = subprocess.Popen([sys.executable, __file__, "sub-plain", str(port),
                                str(count + WARMUP)], stdout=subprocess.PIPE, text=True,
                               env=ENV)
        ready(sub)
        time.sleep(0.5)
        sent = write_paced(master, [sim.packet(i) for i in range(count + WARMUP)], rate)
        out, _ = sub.communicate(timeout=60)
        got = {int(k): v for k, v in json.loads(out.strip().splitlines()[-1]).items()}
    finally:
        pub.kill()
        pub.wait(timeout=10)
        os.close(master)
        os.close(slave)
    return [got[i] - sent[i] for i in range(WARMUP, count + WARMUP) if i in got]


#: RC frame orders a robot might send (``--orders``); the first is the simulator's own.
ORDERS: list[tuple[str, tuple[str, ...], float]] = [
    ("status, extended, legacy (the simulator's)", ("status", "extended", "legacy"), 0.0),
    ("legacy, extended, legacy, status", ("legacy", "extended", "legacy", "status"), 0.0),
    ("the same, one frame in ten out of pattern", ("legacy", "extended", "legacy", "status"),
     0.1),
    ("legacy, legacy, extended, status", ("legacy", "legacy", "extended", "status"), 0.0),
]


def ordered_packets(order: tuple[str, ...], count: int, irregular: float,
                    seed: int = 7) -> list[bytes]:
    """``count`` RC packets whose types follow ``order``, repeating, with a fraction
    ``irregular`` of them replaced by a frame of another type (seeded, so every run and
    every source sees the same stream)."""
    import random

    from ifi_client.simulator import Simulator

    rng = random.Random(seed)
    sims = {k: Simulator(order=(k,)) for k in ("status", "extended", "legacy")}
    out = []
    for i in range(count):
        kind = order[i % len(order)]
        if irregular and i >= WARMUP and rng.random() < irregular:
            kind = rng.choice([k for k in sims if k != kind])
        out.append(sims[kind].packet(i))
    return out


def measure_order(packets: list[bytes], rate: float, source: str) -> tuple[list[int], int, int]:
    """Through a gateway in ``source`` mode to ``role_sub_all``: (latencies of the packets
    after the warm-up, packets published, ns from the last packet's write to its arrival or
    -1 if it never arrived)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    port = free_port()
    gw = subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--serial",
                           os.ttyname(slave), "--listen", f"tcp/127.0.0.1:{port}",
                           "--no-multicast", "--name", "bench", "--source", source,
                           "--log-level", "warning"], env=ENV)
    try:
        time.sleep(1.5)
        sub = spawn("sub-all", str(port), stdin=True)
        ready(sub)
        time.sleep(0.5)
        sent = write_paced(master, packets, rate)
        time.sleep(0.5)  # far past the 100 ms the last packet is allowed
        assert sub.stdin is not None
        out, _ = sub.communicate("stop\n", timeout=60)
    finally:
        gw.terminate()
        gw.wait(timeout=10)
        os.close(master)
        os.close(slave)
    got = {int(k): v for k, v in json.loads(out.strip().splitlines()[-1]).items()}
    last = len(packets) - 1
    lat = [got[i] - sent[i] for i in range(WARMUP, len(packets)) if i in got]
    return lat, len(got), got[last] - sent[last] if last in got else -1


def run_orders(count: int, rate: float, runs: int) -> None:
    rows = [(name, order, irregular, source) for name, order, irregular in ORDERS
            for source in ("auto", "rc")]
    medians: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    p99s: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    published: dict[int, list[int]] = {i: [] for i in range(len(rows))}
    last_ms: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    on_time: dict[int, list[float]] = {i: [] for i in range(len(rows))}
    half_period_ns = 0.5e9 / rate
    for _ in range(runs):  # each run measures every row, the simulator's order first
        for i, (_, order, irregular, source) in enumerate(rows):
            lat, n, last = measure_order(ordered_packets(order, count, irregular), rate, source)
            if lat:
                m, p = summary(lat)
                medians[i].append(m)
                p99s[i].append(p)
            published[i].append(n)
            last_ms[i].append(last / 1e6 if last >= 0 else float("inf"))
            sent = count - WARMUP  # the packets ``lat`` may hold, published or not
            on_time[i].append(sum(x < half_period_ns for x in lat) / sent if sent else 0.0)
    print(f"{count} packets at {rate:.0f} Hz per row, {runs} run(s); median over runs (range); "
          f"ratio: this row's median to the simulator's order in auto")
    base = statistics.median(medians[0]) if medians[0] else float("nan")
    for i, (name, _, _, source) in enumerate(rows):
        ms = medians[i]
        ratio = statistics.median(ms) / base if ms else float("nan")
        last = max(last_ms[i])
        print(f"{name}, --source {source}:\n    median {spread(ms) if ms else '-'} ms  p99 "
              f"{spread(p99s[i]) if ms else '-'} ms  ratio {ratio:.2f}x  published "
              f"{min(published[i])}/{count}  on the 26th byte {min(on_time[i]):.1%}  "
              f"last packet "
              f"{'never' if last == float('inf') else f'{last:.1f} ms'} after its write "
              f"(worst run)")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in ("sub-gateway", "sub-raw", "sub-plain", "pub-raw",
                                             "pub-bare", "sub-all"):
        role, *rest = sys.argv[1:]
        if role == "sub-all":
            role_sub_all(int(rest[0]))
        elif role == "sub-plain":
            role_sub_plain(int(rest[0]), int(rest[1]))
        elif role == "pub-bare":
            role_pub_bare(rest[0], int(rest[1]), int(rest[2]), "decoding" in rest[3:],
                          "plain" in rest[3:])
        elif role == "sub-gateway":
            role_sub_gateway(int(rest[0]), int(rest[1]))
        elif role == "sub-raw":
            role_sub_raw(int(rest[0]), int(rest[1]))
        else:
            role_pub_raw(int(rest[0]), int(rest[1]), float(rest[2]), int(rest[3]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=400)
    ap.add_argument("--rate", type=float, default=40.0)
    ap.add_argument("--runs", type=int, default=3,
                    help="runs of every path, each with its own raw-Zenoh baseline (default 3)")
    ap.add_argument("--rust", action="store_true",
                    help="also through the gateway to the Rust client (builds it with cargo)")
    ap.add_argument("--orders", action="store_true",
                    help="the gateway under other RC frame orders instead (see above)")
    ap.add_argument("--compiled", action="store_true",
                    help="also the compiled read-decode-put floor in the gateway's place "
                         "(builds it with cargo)")
    args = ap.parse_args()
    if args.runs < 1 or args.packets < 1:
        ap.error("--runs and --packets must be at least 1")
    if args.orders:
        run_orders(args.packets, args.rate, args.runs)
        return
    if args.rust:
        build_rust("--rust", "example:latency_sub")
    if args.compiled:
        build_rust("--compiled", "example:live_floor")
    from ifi_client.protocol.packet import decode_packet
    from ifi_client.simulator import Simulator

    frame = decode_packet(Simulator().packet(0))
    assert frame is not None
    size = len(frame.to_msgpack())
    n, rate = args.packets, args.rate
    after_read: list[float] = []  # the gateway's read returning -> the callback, per run

    def gateway() -> list[int]:
        lat, after = measure_gateway(n, rate)
        after_read.append(summary(after)[0])
        return lat

    paths: list[tuple[str, Callable[[], list[int]]]] = [
        (RAW, lambda: measure_raw(n, rate, size)),
        (BARE, lambda: measure_bare(n, rate)),
        (BARE_PLAIN, lambda: measure_bare(n, rate, plain=True)),
        (PLAIN, lambda: measure_plain(n, rate)),
        ("gateway to the Python client's typed callback", gateway),
    ]
    if args.rust:
        paths.append(("gateway to the Rust client's typed callback",
                      lambda: measure_rust(n, rate)))
    if args.compiled:
        paths.append(("compiled floor to the Python client's typed callback",
                      lambda: measure_gateway(n, rate, compiled=True)[0]))
        if args.rust:
            paths.append(("compiled floor to the Rust client's typed callback",
                          lambda: measure_rust(n, rate, compiled=True)))
    medians: dict[str, list[float]] = {name: [] for name, _ in paths}
    p99s: dict[str, list[float]] = {name: [] for name, _ in paths}
    lost: dict[str, int] = {}
    for _ in range(args.runs):  # each run measures every path once, the baseline first
        for name, measure in paths:
            lat = measure()
            if len(lat) < n:
                lost[name] = lost.get(name, 0) + n - len(lat)
            if not lat:
                continue  # nothing arrived on this path in this run: noted below
            m, p = summary(lat)
            medians[name].append(m)
            p99s[name].append(p)
    print(f"{n} packets at {rate:.0f} Hz, message {size} bytes, {args.runs} run(s); each "
          f"figure is the median over runs (range)")
    for name, _ in paths:
        ms, ps = medians[name], p99s[name]
        if not ms:
            print(f"{name}: nothing received")
            continue
        print(f"{name}:\n    median {spread(ms)} ms  p99 {spread(ps)} ms", end="")
        if name != RAW and len(ms) == len(medians[RAW]):
            ratio = statistics.median(ms) / statistics.median(medians[RAW])
            per_run = [m / r for m, r in zip(ms, medians[RAW], strict=True)]
            print(f"\n    ratio to raw Zenoh {ratio:.2f}x (medians over runs; run by run "
                  f"{min(per_run):.2f}-{max(per_run):.2f}x)", end="")
        for floor, words in ((BARE, "the bare loop"),
                             (BARE_PLAIN, "the bare loop with plain publishers")):
            if name != PLAIN or len(ms) != len(medians[floor]):
                continue
            ratio = statistics.median(ms) / statistics.median(medians[floor])
            per_run = [m / b for m, b in zip(ms, medians[floor], strict=True)]
            print(f"\n    ratio to {words} {ratio:.2f}x (run by run "
                  f"{min(per_run):.2f}-{max(per_run):.2f}x)", end="")
        print()
        if name.startswith("gateway to the Python client"):
            print(f"    of which the gateway's read returning -> the callback: median "
                  f"{spread(after_read)} ms (the rest is the serial device's wake-up)")
    for name, count in lost.items():
        print(f"note: {count} messages not received on: {name}")


RAW = "raw Zenoh between two processes (the baseline)"
BARE = ("the bare loop in the gateway's place (reads the pty, puts what the gateway puts, made "
        "ahead, through the gateway's publishers) to a plain Python subscriber (the engine's "
        "floor)")
BARE_PLAIN = "the same bare loop with Zenoh's plain publishers (no late joiners' cache)"
PLAIN = ("gateway to a plain Python subscriber (its callback keeps the payload, as the raw "
         "baseline's does: no check, no typed message)")


def spread(values: list[float]) -> str:
    """The median of ``values`` and, for more than one, their range."""
    m = statistics.median(values)
    if len(values) == 1:
        return f"{m:.3f}"
    return f"{m:.3f} ({min(values):.3f}-{max(values):.3f})"


if __name__ == "__main__":
    main()
