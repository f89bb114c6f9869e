"""How much Python a steady packet runs through ``serve``'s reader: bytecodes and calls by
function, counted with ``sys.settrace``'s opcode events, and the same for one health message.

After a wake-up every line costs far more than it does in a loop (see docs/performance.md), so
this count, unlike a timing, is exact and the same on a busy machine and a quiet one. The reader
is the gateway's own (``Gateway._step``) on a source that hands over one simulated packet a read
(made ahead, so the simulator is not counted) and a publisher whose session listens on loopback
with nobody subscribed; Zenoh's own work, in compiled code, is not counted.

    python bench/ops.py [--packets N]
"""

from __future__ import annotations

import argparse
import collections
import sys
import threading
import time
from typing import Any

from gateway import history
from gateway.publisher import Publisher
from gateway.serve import Gateway, encoded_builder
from gateway.sources import Source
from ifi_client.client.session import SessionOptions
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import Simulator


class Packets(Source):
    """One packet a read, made ahead."""

    name = "bench"

    def __init__(self, count: int) -> None:
        sim = Simulator()
        self.packets = [sim.packet(i) for i in range(count)]
        self.i = 0
        self.idle_timeout = None

    def read(self) -> tuple[int, bytes]:
        packet = self.packets[self.i % len(self.packets)]
        self.i += 1
        return time.time_ns(), packet


def count(run: Any, times: int) -> tuple[collections.Counter, collections.Counter]:
    ops: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()

    def where(frame: Any) -> str:
        return f"{frame.f_code.co_filename.rsplit('/', 1)[-1]}:{frame.f_code.co_name}"

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        if event == "call":
            frame.f_trace_opcodes = True
            calls[where(frame)] += 1
        elif event == "opcode":
            ops[where(frame)] += 1
        return tracer

    sys.settrace(tracer)
    try:
        for _ in range(times):
            run()
    finally:
        sys.settrace(None)
    return ops, calls


def show(what: str, ops: collections.Counter, calls: collections.Counter, n: int) -> None:
    print(f"{what}: {sum(ops.values()) / n:.0f} bytecodes in {sum(calls.values()) / n:.1f} "
          f"Python calls")
    for k, v in ops.most_common(10):
        print(f"    {v / n:6.1f} bytecodes  {calls[k] / n:4.1f} calls  {k}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=30, help="packets counted (after 100)")
    args, _ = ap.parse_known_args()  # scripts/dev bench passes every bench the same options
    stop = threading.Event()
    options = SessionOptions(mode="peer", listen=["tcp/127.0.0.1:0"], multicast=False,
                             timestamping=True)
    publisher = Publisher(options, "ifi", "bench", stop, history.History())
    publisher.open()
    try:
        decoder = StreamDecoder(build=encoded_builder(DEFAULT_BATTERY_SCALE))
        gw = Gateway(Packets(300), decoder, publisher, None, stop)
        for _ in range(100):  # locked, the layout proven, every key's publisher declared
            gw._step()
        show("a packet, read to both puts (serve's reader, Gateway._step)",
             *count(gw._step, args.packets), args.packets)

        def health() -> None:
            gw._health_at = float("-inf")
            gw.publish_health()

        show("a health message (once a second)", *count(health, 10), 10)
    finally:
        publisher.close()


if __name__ == "__main__":
    main()
