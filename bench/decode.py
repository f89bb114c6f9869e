"""StreamDecoder throughput: bytes -> message objects and bytes -> JSON lines, in packets a second.

Each figure is printed with its ratio to a baseline measured in the same run: slicing the same
buffer into 26-byte pieces, the least any decoder must do. Best of several rounds, on one core.
Aim: 200,000 packets/s to message objects and 100,000/s to JSON lines (an hour of telemetry is
144,000 packets).

    python bench/decode.py [--packets N] [--rounds N]
"""

from __future__ import annotations

import argparse
import time

from ifi_client.protocol.messages import Frame, json_line
from ifi_client.protocol.simulator import Simulator
from ifi_client.protocol.stream import StreamDecoder

CHUNK = 4096  # what a busy serial read or a capture read hands over


def baseline(data: bytes) -> int:
    pieces = [data[i:i + 26] for i in range(0, len(data), 26)]
    return len(pieces)


def to_objects(data: bytes) -> int:
    d = StreamDecoder()
    n = 0
    for i in range(0, len(data), CHUNK):
        n += sum(1 for x in d.receive_data(data[i:i + CHUNK]) if isinstance(x, Frame))
    return n


def to_jsonl(data: bytes) -> int:
    d = StreamDecoder()
    out = []
    for i in range(0, len(data), CHUNK):
        out += [json_line(x) for x in d.receive_data(data[i:i + CHUNK]) if isinstance(x, Frame)]
    return len(b"\n".join(out).splitlines())


def best_rate(fn, data: bytes, rounds: int) -> float:
    best = 0.0
    for _ in range(rounds):
        t = time.perf_counter()
        n = fn(data)
        best = max(best, n / (time.perf_counter() - t))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=50_000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    print(f"{args.packets} packets per round, best of {args.rounds}")
    for source in ("rc", "oi"):
        data = Simulator(source=source).stream(args.packets)
        base = best_rate(baseline, data, args.rounds)
        objs = best_rate(to_objects, data, args.rounds)
        jsonl = best_rate(to_jsonl, data, args.rounds)
        print(f"{source}: baseline slice {base:12,.0f} pkt/s")
        print(f"{source}: -> objects    {objs:12,.0f} pkt/s  ratio {objs / base:.4f} of baseline")
        print(f"{source}: -> JSON lines {jsonl:12,.0f} pkt/s  ratio {jsonl / base:.4f} of baseline")


if __name__ == "__main__":
    main()
