"""``ifi-decode``: a raw capture or a recording to JSON lines, from the laptop install alone.

The output is byte for byte what ``ifi-gateway decode`` writes: both call ``write_jsonl``,
whose lines come from ``wire``'s tables (the bytes of ``json_line``, without the objects).

Both show progress on a terminal for an input that takes more than a second (tqdm, on stderr;
nothing when stderr is not a terminal, or with ``-q``). An output file is written under a
temporary name beside it and renamed once whole: Ctrl-C or an error leaves none. A reader
that leaves (``| head``) ends the decode quietly; an empty input is an error (exit 1).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from typing import Any, BinaryIO

from ifi_client.protocol import wire
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE, PACKET_SIZE, SourceMode
from ifi_client.protocol.messages import Event, Frame
from ifi_client.protocol.recording import (
    MAGIC,
    STREAM_MAX_BYTES,
    CaptureError,
    Damage,
    Reset,
    capture_files,
    read_chunks,
)
from ifi_client.protocol.stream import SOURCES, Builder, DecoderStats, StreamDecoder
from ifi_client.tools.args import OneLineParser, UsageError, int_range, positive_float, run

EXIT_SKIPPED = 1  # decoded, but damaged records were skipped, or no packet was found
PROGRESS_AFTER_S = 1.0  # a decode quicker than this shows no progress
PROGRESS_EVERY = 256 * 1024  # bytes between updates of the bar


def progress_bar(path: str, show: bool = True) -> Any:
    """A progress bar over ``path``'s bytes on stderr, drawn only if the decode lasts more
    than a second and stderr is a terminal; None when ``show`` is false (``-q``)."""
    if not show or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # a laptop install without it: no bar
        return None
    try:
        total = sum(f.stat().st_size for f in capture_files(path) if f.is_file()) or None
    except (CaptureError, OSError):
        total = None
    return tqdm(total=total, unit="B", unit_scale=True, unit_divisor=1024, file=sys.stderr,
                delay=PROGRESS_AFTER_S, leave=False, desc=os.path.basename(path) or path,
                dynamic_ncols=True)


def decode_file(path: str, on_frame: Callable[[Frame], object],
                source: SourceMode | str = SourceMode.AUTO,
                battery_scale: float = DEFAULT_BATTERY_SCALE,
                confirm: bool = True,
                damage: list[Damage] | None = None,
                build: Builder | None = None, progress: bool = False,
                team: int | None = None, channel: int | None = None,
                max_bytes: int | None = None, seconds: float | None = None,
                per_read: bool = False) -> StreamDecoder:
    """Decode every chunk of a capture, recording or folder, calling ``on_frame`` for each
    frame in stream order; returns the decoder for its counters. A reset record restarts the
    decoder's sync, as it did live. Nothing waits on a file, so by default each packet's
    boundary is confirmed before it is emitted (``confirm``): a packet that lost a byte is
    dropped, not written with shifted fields. Damaged records are skipped and listed in
    ``damage``. With ``build``, ``on_frame`` gets what it makes of each packet instead of a
    frame. With ``per_read``, ``on_frame`` gets a list of them for each chunk read instead
    (perhaps empty). With ``progress``, a long decode shows a bar (``progress_bar``).
    ``team`` (and ``channel``): the team to expect, which settles phases that fit equally
    (an OI at rest). ``max_bytes`` and ``seconds`` bound an input that is not a regular file
    (a FIFO, a device; ``read_chunks``). Raises CaptureError for a file that cannot be read."""
    decoder = StreamDecoder(source=source, battery_scale=battery_scale, confirm=confirm,
                            build=build, team=team, channel=channel)
    bar = progress_bar(path, progress)
    pending = 0
    try:
        for t, data in read_chunks(path, damage, max_bytes=max_bytes, seconds=seconds):
            if isinstance(data, Reset):
                items = decoder.reset()
            else:
                items = decoder.receive_data(data, t)
                if bar is not None:
                    pending += len(data)
                    if pending >= PROGRESS_EVERY:
                        bar.update(pending)
                        pending = 0
            _deliver(items, on_frame, per_read)
        _deliver(decoder.end_of_stream(), on_frame, per_read)
    finally:
        if bar is not None:
            bar.close()
    return decoder


def _deliver(items: list[Any], on_frame: Callable[[Any], object], per_read: bool) -> None:
    """The packets among ``items`` (frames, or what a ``build`` made), not the events."""
    packets = [x for x in items
               if x.__class__ is bytes or isinstance(x, Frame) or not isinstance(x, Event)]
    if per_read:
        on_frame(packets)
    else:
        for packet in packets:
            on_frame(packet)


def undecided_words(rivals: int) -> str:
    """What to tell a user whose stream has phases that fit equally."""
    return (f"{max(rivals, 2)} phases fit equally: the stream repeats itself exactly, as an OI "
            f"at rest does; move a joystick, or pass --team")


def empty_input(path: str) -> str | None:
    """The line saying ``path`` holds nothing to decode (every file empty, or a recording's
    header alone), or None; known before any output is made, so none is."""
    try:
        files = capture_files(path)
        for f in files:
            st = f.stat()
            if not stat.S_ISREG(st.st_mode) or st.st_size > len(MAGIC):
                return None
            if st.st_size and f.read_bytes() != MAGIC:
                return None
    except (CaptureError, OSError):
        return None  # the decode says what is wrong with it
    return (f"{path} is empty: no bytes to decode (a capture of a port that sent nothing, or "
            f"a recording stopped before its first packet)")


def problems(path: str, stats: DecoderStats, damage: list[Damage],
             rivals: int = 0) -> tuple[list[str], int]:
    """What a user must hear about a decode even with ``-q``, and the exit code: damaged
    records skipped (1), an empty input (1), phases that fit equally and nothing decoded (1),
    or bytes in which no packet was found (1). ``rivals``: how many phases fit equally."""
    lines = [str(d) for d in damage]
    code = EXIT_SKIPPED if any(not d.torn_tail for d in damage) else 0
    if not stats.bytes_in and not damage:
        lines.append(f"no bytes to decode in {path}")
        code = EXIT_SKIPPED
    elif stats.phases_undecided:
        lines.append(undecided_words(rivals))
        if not stats.packets_total:
            code = EXIT_SKIPPED
    elif not stats.packets_total and stats.bytes_in:
        lines.append(
            f"no packet found in {path} ({stats.bytes_in} bytes): not a Dashboard-port "
            f"capture, or read at the wrong baud rate (19200 8N1), or a port with nothing "
            f"plugged in; `ifi-gateway inspect {path}` shows what the bytes look like")
        code = EXIT_SKIPPED
    return lines, code


def add_hint_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--team", type=int_range(0, 4095, "team"),
                        help="the team to expect: settles phases that fit equally, as a "
                             "resting OI's do (every packet the same)")
    parser.add_argument("--channel", type=int_range(0, 63, "channel"),
                        help="the radio channel to expect, with --team")


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    """``--max-bytes`` and ``--seconds``: where an endless input (a FIFO, a device) stops."""
    parser.add_argument("--max-bytes", type=int_range(PACKET_SIZE, 2**40, "max-bytes"),
                        metavar="N",
                        help="an input that is not a regular file (a FIFO, a device) stops "
                             f"after N bytes (default {STREAM_MAX_BYTES // 2**20} MB); "
                             "a file is read to its end")
    parser.add_argument("--seconds", type=positive_float, metavar="S",
                        help="an input that is not a regular file stops after S seconds "
                             "(default: no limit)")


def add_confirm_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-confirm", dest="confirm", action="store_false",
                        help="emit each packet on its 26th byte as the live path does, without "
                             "waiting for the next marker to confirm its boundary")


def report(prog: str, path: str, decoder: StreamDecoder, damage: list[Damage],
           quiet: bool) -> int:
    """The summary (unless ``quiet``) and what must be heard even with ``-q``, on stderr;
    returns the exit code."""
    if not quiet:
        print(summary(decoder.stats, decoder.detected), file=sys.stderr)
    lines, code = problems(path, decoder.stats, damage, decoder.undecided_rivals)
    for line in lines:
        print(f"{prog}: {line}", file=sys.stderr)
    return code


def summary(stats: DecoderStats, mode: SourceMode | None) -> str:
    kinds = ", ".join(f"{k} {v}" for k, v in stats.packets.items() if v)
    return (f"{stats.packets_total} packets ({kinds or 'none'}) from {stats.bytes_in} bytes; "
            f"mode {mode or 'undetected'}; discarded {stats.bytes_discarded} bytes; "
            f"resyncs {stats.resyncs}; rejected candidates {stats.candidates_rejected}; "
            f"team changes {stats.team_changes}"
            + (f"; mode changes {stats.mode_changes}" if stats.mode_changes else "")
            + (f"; undecided phases {stats.phases_undecided}" if stats.phases_undecided else ""))


@contextlib.contextmanager
def whole_or_absent(path: str, prog: str) -> Iterator[BinaryIO]:
    """A file written under a temporary name beside ``path`` and renamed to it only once the
    block ends normally: an error or Ctrl-C removes it (and says so, for Ctrl-C), so a
    reader never finds half a file. UsageError if it cannot be created."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part",
                                   dir=folder)
    except OSError as e:
        raise UsageError(f"cannot write {path}: {e.strerror}") from None
    done = False
    try:
        with os.fdopen(fd, "wb") as out:
            yield out
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        done = True
    except KeyboardInterrupt:
        print(f"{prog}: stopped; {path} not written", file=sys.stderr)
        raise
    finally:
        if not done:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_jsonl(path: str, output: str | None, source: SourceMode | str,
                battery_scale: float, confirm: bool = True,
                damage: list[Damage] | None = None, progress: bool = False,
                prog: str = "ifi-decode", team: int | None = None,
                channel: int | None = None, max_bytes: int | None = None,
                seconds: float | None = None) -> StreamDecoder:
    """Decode ``path`` to JSON lines in ``output`` (stdout when None; a file only once
    whole)."""
    build = wire.json_lines(battery_scale)

    def writer(out: BinaryIO) -> Callable[[list[bytes]], object]:
        write, join = out.write, b"".join
        return lambda lines: write(join(lines))  # one write a read, not one a line

    try:
        if output is None:
            try:
                return decode_file(path, writer(sys.stdout.buffer), source, battery_scale,
                                   confirm, damage, build=build, progress=progress,
                                   team=team, channel=channel, per_read=True,
                                   max_bytes=max_bytes, seconds=seconds)
            finally:
                sys.stdout.buffer.flush()
        with whole_or_absent(output, prog) as out:
            return decode_file(path, writer(out), source, battery_scale, confirm, damage,
                               build=build, progress=progress, team=team, channel=channel,
                               per_read=True, max_bytes=max_bytes, seconds=seconds)
    except CaptureError as e:
        raise UsageError(str(e)) from None
    except BrokenPipeError:
        raise
    except OSError as e:
        raise UsageError(f"cannot write {e.filename or output}: {e.strerror}") from None


def main(argv: Sequence[str] | None = None) -> int:
    ap = OneLineParser(prog="ifi-decode", description=__doc__.splitlines()[0])
    ap.add_argument("file", help="raw capture (cat /dev/ttyUSB0 > file), .ifirec file or folder")
    ap.add_argument("-o", "--output", metavar="OUT", help="output file (default stdout)")
    ap.add_argument("--source", choices=SOURCES, default="auto")
    ap.add_argument("--battery-scale", type=positive_float, default=DEFAULT_BATTERY_SCALE,
                    metavar="VOLTS", help="volts per battery count (default IFI's 15.64/256)")
    ap.add_argument("-q", "--quiet", action="store_true",
                    help="no summary or progress on stderr")
    add_confirm_argument(ap)
    add_hint_arguments(ap)
    add_limit_arguments(ap)

    def decode() -> int:
        args = ap.parse_args(argv)
        empty = empty_input(args.file)
        if empty is not None:
            print(f"ifi-decode: {empty}", file=sys.stderr)
            return EXIT_SKIPPED
        damage: list[Damage] = []
        decoder = write_jsonl(args.file, args.output, args.source, args.battery_scale,
                              args.confirm, damage, progress=not args.quiet,
                              team=args.team, channel=args.channel,
                              max_bytes=args.max_bytes, seconds=args.seconds)
        return report("ifi-decode", args.file, decoder, damage, args.quiet)

    return run("ifi-decode", decode)

if __name__ == "__main__":
    sys.exit(main())
