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

Then whole commands, each a process of its own as a user runs it, start-up included: raw
captures of 100 packets and of an hour (150,000 packets) to JSON lines through ``ifi-gateway
decode`` and ``ifi-decode``, and ``ifi-gateway inspect`` of the short one, beside two bare loops
in Python that read the same file, slice it into 26-byte packets and write one ``json.dumps`` a
packet (its bytes as a list of numbers; its seq and hex), and Python's own start-up. Runs
alternate the commands; printed are the medians over runs (range) of wall and CPU time (user
and system, from ``wait4``), each command's ratio to the bare loop in the same runs, and the load
average. The commands run with their bytecode compiled, as an installed package has it (where
``PYTHONDONTWRITEBYTECODE`` is set, a cache folder of the run's own). Aims: the short file
under 0.25 s, the hour within 2x the bare loop.

    python bench/decode.py [--packets N] [--rounds N] [--runs N] [--commands-only]
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import subprocess
import sys
import tempfile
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


# -- whole commands ----------------------------------------------------------------------------

BARE_LIST = """
import json, sys
data = open(sys.argv[1], "rb").read()
with open(sys.argv[2], "w") as out:
    for i in range(0, len(data) - 25, 26):
        out.write(json.dumps(list(data[i:i + 26])) + "\\n")
"""

BARE_HEX = """
import json, sys
data = open(sys.argv[1], "rb").read()
with open(sys.argv[2], "w") as out:
    for i in range(0, len(data) - 25, 26):
        out.write(json.dumps({"seq": i // 26, "raw": data[i:i + 26].hex()}) + "\\n")
"""

HOUR = 150_000


def run_process(argv: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds: user and system) of one command, run to its end."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    assert p.stderr is not None
    err = p.stderr.read()
    p.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {err.decode(errors='replace')}")
    return wall, usage.ru_utime + usage.ru_stime


def commands(runs: int) -> None:
    py = sys.executable
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if env.pop("PYTHONDONTWRITEBYTECODE", None) and "PYTHONPYCACHEPREFIX" not in env:
            env["PYTHONPYCACHEPREFIX"] = os.path.join(tmp, "pycache")
        files = {}
        for name, n in (("100 packets", 100), ("an hour", HOUR)):
            files[name] = os.path.join(tmp, f"{n}.bin")
            Path(files[name]).write_bytes(Simulator(source="rc").stream(n))
        out = os.path.join(tmp, "out.jsonl")
        cases: list[tuple[str, str, list[str]]] = []  # (file, what, argv)
        for name, f in files.items():
            cases += [
                (name, "bare loop, bytes as numbers", [py, "-c", BARE_LIST, f, out]),
                (name, "bare loop, seq and hex", [py, "-c", BARE_HEX, f, out]),
                (name, "ifi-gateway decode", [py, "-m", "gateway", "decode", f, "-o", out,
                                              "-q"]),
                (name, "ifi-decode", [py, "-m", "ifi_client.tools.decode", f, "-o", out,
                                      "-q"]),
            ]
        cases += [("100 packets", "ifi-gateway inspect",
                   [py, "-m", "gateway", "inspect", files["100 packets"]]),
                  ("", "Python's start-up (python -c pass)", [py, "-c", "pass"])]
        for _, _, argv in cases:  # compiles what is not compiled yet; not timed
            run_process(argv, env)
        load = os.getloadavg()
        times: dict[int, list[tuple[float, float]]] = {i: [] for i in range(len(cases))}
        for r in range(runs):
            order = range(len(cases)) if r % 2 == 0 else range(len(cases) - 1, -1, -1)
            for i in order:  # forwards, then backwards: no command always follows another
                times[i].append(run_process(cases[i][2], env))
        load_end = os.getloadavg()
    print(f"whole commands, {runs} runs each, alternating; load average {load[0]:.1f} at the "
          f"start, {load_end[0]:.1f} at the end (2 cores here); median (range), and the ratio "
          f"of the medians to the bare loop putting bytes as numbers")

    def med(i: int, k: int) -> float:
        return statistics.median(t[k] for t in times[i])

    def rng(i: int, k: int) -> str:
        values = [t[k] for t in times[i]]
        return f"{min(values):.3f}-{max(values):.3f}"

    for i, (name, what, _) in enumerate(cases):
        base = next((j for j, c in enumerate(cases) if c[0] == name
                     and c[1] == "bare loop, bytes as numbers"), None)
        ratio = ""
        if base is not None and base != i:
            ratio = (f"  ratio wall {med(i, 0) / med(base, 0):.2f}x, "
                     f"CPU {med(i, 1) / med(base, 1):.2f}x")
        label = f"{name}: {what}" if name else what
        print(f"{label:48s} wall {med(i, 0):6.3f} s ({rng(i, 0)})  CPU {med(i, 1):6.3f} s "
              f"({rng(i, 1)}){ratio}")
    hexes = {c[0]: j for j, c in enumerate(cases) if c[1] == "bare loop, seq and hex"}
    for i, (name, what, _) in enumerate(cases):
        if what == "ifi-gateway decode":
            j = hexes[name]
            print(f"{name}: ifi-gateway decode to the bare loop putting seq and hex: wall "
                  f"{med(i, 0) / med(j, 0):.2f}x, CPU {med(i, 1) / med(j, 1):.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=50_000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--runs", type=int, default=5, help="runs of each whole command")
    ap.add_argument("--commands-only", action="store_true",
                    help="only the whole commands")
    args = ap.parse_args()
    if args.commands_only:
        commands(args.runs)
        return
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
    commands(args.runs)


if __name__ == "__main__":
    main()
