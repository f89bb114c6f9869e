"""``ifi-gateway decode`` to every format, on a one-hour recording (150,000 packets).

Each figure is printed beside two baselines measured in the same run: reading the recording
alone (its records, no decoding), and decoding it to frames with nothing written. Conversions
run through the command line's own code (``gateway.cli.main``) with the team map of the shared
vectors, so named values are included. Aim: under 10 s for each format.

    python bench/convert.py [--packets N] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from gateway import cli
from ifi_client.protocol.recording import RecordingWriter, read_chunks
from ifi_client.simulator import Simulator
from ifi_client.tools.decode import decode_file

ROOT = Path(__file__).resolve().parent.parent
T0 = 1_765_000_000_000_000_000
PERIOD_NS = 26_200_000
FORMATS = ("jsonl", "csv", "wpilog", "mcap")


def make_recording(folder: Path, packets: int) -> Path:
    """One record per packet, as a gateway reading a quiet line records them."""
    sim = Simulator(source="rc", team=1234)
    w = RecordingWriter(folder, max_bytes=1 << 40, name_prefix="bench")
    for i in range(packets):
        w.write(T0 + i * PERIOD_NS, sim.packet(i))
    w.close()
    return folder


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=150_000)
    ap.add_argument("--keep", metavar="DIR", help="write the outputs here (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep or tmp)
        out.mkdir(parents=True, exist_ok=True)
        rec = make_recording(Path(tmp) / "rec", args.packets)
        team_map = Path(tmp) / "robot.toml"
        team_map.write_text(json.loads((ROOT / "schemas/vectors/map.json").read_text())
                            ["valid"][0]["toml"])
        read_s = timed(lambda: sum(1 for _ in read_chunks(rec)))
        frames = [0]

        def count(_frame: object) -> None:
            frames[0] += 1

        decode_s = timed(lambda: decode_file(str(rec), count))
        print(f"{args.packets} packets ({frames[0]} frames), one record each")
        print(f"  {'read the recording alone':28s} {read_s:6.2f} s")
        print(f"  {'decode to frames, no output':28s} {decode_s:6.2f} s")
        for fmt in FORMATS:
            target = str(out / f"bench.{fmt}") if fmt != "csv" else str(out / "bench")
            argv = ["decode", str(rec), "--format", fmt, "--map", str(team_map), "-o", target,
                    "-q"]
            s = timed(lambda argv=argv: cli.main(argv))
            verdict = "ok" if s < 10 else "OVER 10 s"
            print(f"  {'to ' + fmt + (' (named values)'):28s} {s:6.2f} s  "
                  f"{s / decode_s:4.1f}x decode  {verdict}")


if __name__ == "__main__":
    main()
