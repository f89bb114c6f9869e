"""``ifi-gateway capture`` and captures as regression tests.

``capture`` saves what a port sends, twice: the raw bytes (``NAME.bin``, what ``cat`` would
give) and a recording with each read's time (``NAME.ifirec``). ``accept_capture`` writes the
expected output beside a capture (``NAME.expected.jsonl``): one line per frame the decoder emits
(kind, seq, team, raw hex) and a last line with its final counters and the settings used.
``tests/test_captures.py`` and the Rust ``tests/captures.rs`` decode every capture in
``tests/captures/`` and compare with that file, as gpsd's daemon tests do.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gateway.lowlatency import LowLatency
from ifi_client.protocol.layout import SourceMode
from ifi_client.protocol.recording import MAGIC, RECORD, CaptureError, Reset
from ifi_client.protocol.stream import DecoderStats
from ifi_client.tools.args import UsageError, int_range, positive_float
from ifi_client.tools.decode import decode_file

CAPTURE_SUFFIXES = (".bin", ".ifirec")
EXPECTED_SUFFIX = ".expected.jsonl"


def expected_path(capture: str | Path) -> Path:
    p = Path(capture)
    return p.with_name(p.name.rsplit(".", 1)[0] + EXPECTED_SUFFIX)


def counters(stats: DecoderStats) -> dict[str, Any]:
    """The counters a capture's expected output pins (both languages keep them)."""
    return {"bytes_in": stats.bytes_in, "bytes_discarded": stats.bytes_discarded,
            "bytes_shared": stats.bytes_shared, "packets": dict(stats.packets),
            "resyncs": stats.resyncs, "team_changes": stats.team_changes,
            "mode_changes": stats.mode_changes, "phases_undecided": stats.phases_undecided}


def expected_lines(capture: str | Path, source: SourceMode | str = SourceMode.AUTO,
                   confirm: bool = True) -> list[str]:
    """What the decoder makes of ``capture``, as the lines of its expected file."""
    lines: list[str] = []

    def on_frame(f: Any) -> None:
        lines.append(json.dumps({"frame": f.FRAME, "seq": f.seq, "team": f.team,
                                 "raw": f.raw.hex()}, separators=(",", ":")))

    d = decode_file(str(capture), on_frame, source, confirm=confirm)
    lines.append(json.dumps({"counters": counters(d.stats), "source": str(d.source),
                             "confirm": confirm, "detected": str(d.detected or "")},
                            separators=(",", ":")))
    return lines


def read_settings(expected: Path) -> tuple[str, bool]:
    """The source and confirm settings a capture was accepted with (its last line)."""
    last = json.loads(expected.read_text().splitlines()[-1])
    return last["source"], last["confirm"]


def accept_capture(capture: str, source: str = "auto", confirm: bool = True) -> int:
    """Write (or rewrite) the expected output beside ``capture``."""
    path = Path(capture)
    if path.suffix not in CAPTURE_SUFFIXES:
        raise UsageError(f"{capture}: a capture is NAME.bin or NAME.ifirec")
    try:
        lines = expected_lines(path, source, confirm)
    except CaptureError as e:
        raise UsageError(str(e)) from None
    out = expected_path(path)
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}: {len(lines) - 1} frames", file=sys.stderr)
    return 0


# -- capture ------------------------------------------------------------------------------------


def add_capture_parser(sub: Any) -> None:
    p = sub.add_parser("capture", help="save what a serial port sends: raw bytes and a recording")
    p.add_argument("--serial", metavar="URL", required=True,
                   help="device path (/dev/ttyUSB0, COM3) or pyserial URL")
    p.add_argument("--baud", type=int_range(50, 4_000_000, "baud"), default=19200)
    p.add_argument("--seconds", type=positive_float, default=30.0,
                   help="how long to capture (default 30)")
    p.add_argument("-o", "--output", metavar="NAME", required=True,
                   help="writes NAME.bin (raw bytes) and NAME.ifirec (with read times)")


def serial_chunks(url: str, baud: int, seconds: float,
                  opened: Callable[[LowLatency], object] | None = None,
                  ) -> Iterator[tuple[int, bytes | Reset]]:
    """Reads of a serial port for ``seconds``: ``(rx_time_ns, data)``. ``opened`` is told
    what the driver granted when asked for low latency."""
    from gateway.sources import READ_TIMEOUT_S, SerialSource, SourceError

    stop = threading.Event()
    try:
        source = SerialSource(url, baud, stop)
    except SourceError as e:
        raise UsageError(str(e)) from None
    source.idle_timeout = READ_TIMEOUT_S  # a silent port must not outlast --seconds
    if opened is not None:
        opened(source.low_latency)
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            t, data = source.read()
            if data:
                yield t, data
    finally:
        stop.set()
        source.close()


def cmd_capture(args: argparse.Namespace) -> int:
    name = args.output
    for suffix in CAPTURE_SUFFIXES:
        if name.endswith(suffix):
            name = name[:-len(suffix)]
    try:
        raw = open(name + ".bin", "wb")
        rec = open(name + ".ifirec", "wb")
    except OSError as e:
        raise UsageError(f"cannot write {e.filename}: {e.strerror}") from None
    total = 0
    with raw, rec:
        rec.write(MAGIC)
        for t, data in serial_chunks(args.serial, args.baud, args.seconds):
            if isinstance(data, Reset):
                rec.write(RECORD.pack(t, 0))
                continue
            raw.write(data)
            for i in range(0, len(data), 0xFFFF):
                piece = data[i:i + 0xFFFF]
                rec.write(RECORD.pack(t, len(piece)))
                rec.write(piece)
            total += len(data)
    print(f"wrote {name}.bin and {name}.ifirec: {total} bytes in {args.seconds:g} s",
          file=sys.stderr)
    if total == 0:
        print("nothing arrived: is the OI on, the cable in its Dashboard port, the baud rate "
              "19200?", file=sys.stderr)
    return 0

