"""StreamDecoder throughput: bytes -> message objects and bytes -> JSON lines, in packets a second.

Each figure is printed with its ratio to a baseline measured in the same run: slicing the same
buffer into 26-byte pieces, the least any decoder must do. Best of several rounds, on one core.
JSON lines are made as ``ifi-gateway decode`` makes them (``wire``'s tables, no objects), with
each boundary confirmed (the command's default) and without; the old way, through message
objects and ``json_line``, is printed beside them. Aim: 300,000 packets/s to JSON lines (an
hour of telemetry is 144,000 packets).

Then hunting: an idle OI whose rival phases stay undecided (the capture
tests/captures/oi-idle-packet-number-constant-undecided.bin), fed in 2-byte reads (a USB adapter
at 1 ms) and in whole packets, in microseconds a packet, beside a simulated stream that locks,
fed the same way (the baseline). At 40 packets a second, 250 us a packet is 1% of a core.

    python bench/decode.py [--packets N] [--rounds N]
"""

from __future__ import annotations

import argparse
import io
import os
import time
from pathlib import Path

from ifi_client.protocol import wire
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.messages import Frame, json_line
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import Simulator

CHUNK = 4096  # what a busy serial read or a capture read hands over
UNDECIDED = (Path(__file__).resolve().parent.parent / "tests" / "captures"
             / "oi-idle-packet-number-constant-undecided.bin")


def baseline(data: bytes) -> int:
    pieces = [data[i:i + 26] for i in range(0, len(data), 26)]
    return len(pieces)


def to_objects(data: bytes) -> int:
    d = StreamDecoder()
    n = 0
    for i in range(0, len(data), CHUNK):
        n += sum(1 for x in d.receive_data(data[i:i + CHUNK]) if isinstance(x, Frame))
    return n


def via_objects(data: bytes) -> int:
    d = StreamDecoder()
    out = []
    for i in range(0, len(data), CHUNK):
        out += [json_line(x) for x in d.receive_data(data[i:i + CHUNK]) if isinstance(x, Frame)]
    return len(b"\n".join(out).splitlines())


def lines(confirm: bool):
    """As ``decode`` writes them: each line to a buffered sink as it is made."""
    def run(data: bytes) -> int:
        d = StreamDecoder(confirm=confirm, build=wire.json_lines(DEFAULT_BATTERY_SCALE))
        sink = io.BufferedWriter(io.FileIO(os.devnull, "w"))
        write = sink.write
        n = 0
        for i in range(0, len(data), CHUNK):
            for x in d.receive_data(data[i:i + CHUNK]):
                if type(x) is bytes:
                    write(x)
                    n += 1
        for x in d.end_of_stream():
            if type(x) is bytes:
                write(x)
                n += 1
        sink.close()
        return n
    return run


def best_rate(fn, data: bytes, rounds: int) -> float:
    best = 0.0
    for _ in range(rounds):
        t = time.perf_counter()
        n = fn(data)
        best = max(best, n / (time.perf_counter() - t))
    return best


def us_per_packet(data: bytes, read: int, rounds: int) -> float:
    """Best of ``rounds``: microseconds a packet to feed ``data`` in reads of ``read`` bytes."""
    best = float("inf")
    for _ in range(rounds):
        d = StreamDecoder()
        t = time.perf_counter()
        for i in range(0, len(data), read):
            d.receive_data(data[i:i + read], i)
        best = min(best, time.perf_counter() - t)
    return best / (len(data) / 26) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=50_000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    print(f"{args.packets} packets per round, best of {args.rounds}")
    for source in ("rc", "oi"):
        data = Simulator(source=source).stream(args.packets)
        base = best_rate(baseline, data, args.rounds)
        rows = [("objects", best_rate(to_objects, data, args.rounds)),
                ("JSON lines, confirmed (decode's default)", best_rate(lines(True), data,
                                                                       args.rounds)),
                ("JSON lines, live path", best_rate(lines(False), data, args.rounds)),
                ("JSON lines via objects", best_rate(via_objects, data, args.rounds))]
        print(f"{source}: baseline slice {base:12,.0f} pkt/s")
        for name, rate in rows:
            print(f"{source}: -> {name:40s} {rate:10,.0f} pkt/s  ratio {rate / base:.4f} of "
                  f"baseline")
    undecided = UNDECIDED.read_bytes()
    locking = Simulator(source="oi").stream(len(undecided) // 26)
    for read in (2, 26):
        u = us_per_packet(undecided, read, args.rounds)
        b = us_per_packet(locking, read, args.rounds)
        print(f"hunting, {read:2d}-byte reads: undecided rival phases {u:7.1f} us/packet, a "
              f"stream that locks {b:5.1f} us/packet, ratio {u / b:.1f}x")


if __name__ == "__main__":
    main()
