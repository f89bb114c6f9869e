"""``ifi-gateway``: the command line. Every user error is one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from importlib import import_module
from typing import Any

from gateway import __version__
from ifi_client.protocol import wire
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.recording import CaptureError, Damage
from ifi_client.protocol.stream import SOURCES
from ifi_client.tools.args import (
    OneLineParser,
    UsageError,
    int_range,
    positive_float,
    run,
)
from ifi_client.tools.decode import (
    EXIT_SKIPPED,
    add_confirm_argument,
    add_hint_arguments,
    add_limit_arguments,
    decode_file,
    empty_input,
    report,
    summary,
    write_jsonl,
)


def _faults(text: str) -> Any:
    from ifi_client.simulator import Faults  # only simulate needs it: decode starts faster

    try:
        return Faults.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


#: Commands whose parser and code live in a module of their own (``add_<name>_parser``,
#: ``cmd_<name>``), imported only when the command line names them or help lists them all:
#: a file's decode loads neither Zenoh nor pyserial (serve's).
COMMAND_MODULES = {"serve": "gateway.serve", "inspect": "gateway.inspect",
                   "capture": "gateway.capture_cmd", "router": "gateway.router",
                   "replay-control": "gateway.control"}
COMMANDS = ("decode", "simulate", *COMMAND_MODULES)


def _command(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names, if it names one: its first word that is not an option (the
    top level's options, ``--help`` and ``--version``, take no value)."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or with ``command``, of that one (and decode and
    simulate, which need no module of their own)."""
    parser = OneLineParser(prog="ifi-gateway", description=__doc__)
    parser.add_argument("--version", action="version", version=f"ifi-gateway {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("decode", help="decode a raw capture or a recording to JSON lines, "
                                      "CSV, WPILOG or MCAP")
    p.add_argument("file", help="raw capture (cat /dev/ttyUSB0 > file), .ifirec file or folder")
    p.add_argument("--format", choices=("jsonl", "csv", "wpilog", "mcap"), default="jsonl",
                   help="jsonl (default), csv, wpilog (AdvantageScope), mcap (Foxglove, "
                        "PlotJuggler)")
    p.add_argument("--csv-layout", choices=("both", "frames", "table"), default="both",
                   help="csv: one file per frame type (frames), AdvantageScope's table "
                        "OUT-table.csv (table), or both (default)")
    p.add_argument("--map", metavar="FILE",
                   help="the team's map (TOML): named values beside the raw fields")
    p.add_argument("--source", choices=SOURCES, default="auto")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="jsonl: output file (default stdout); csv: file prefix, one "
                        "OUT-<frame>.csv per frame type (default: the input's name); "
                        "wpilog, mcap: output file (default: the input's name + suffix)")
    p.add_argument("--battery-scale", type=positive_float, default=DEFAULT_BATTERY_SCALE,
                   metavar="VOLTS", help="volts per battery count (default IFI's 15.64/256)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no summary or progress on stderr")
    add_confirm_argument(p)
    add_hint_arguments(p)
    add_limit_arguments(p)
    p.add_argument("--accept", action="store_true",
                   help="write FILE.expected.jsonl beside a capture: its frames and final "
                        "counters, the output tests/test_captures.py compares against")

    p = sub.add_parser("simulate", help="write a synthetic Dashboard-port stream")
    p.add_argument("--source", choices=("rc", "oi"), default="rc")
    p.add_argument("--team", type=int_range(0, 4095, "team"), default=1234)
    p.add_argument("--channel", type=int_range(0, 63, "channel"), default=7)
    length = p.add_mutually_exclusive_group()
    length.add_argument("--packets", type=int_range(1, 10**9, "packets"))
    length.add_argument("--seconds", type=positive_float)
    p.add_argument("--out", metavar="FILE", help="output file (default stdout)")
    p.add_argument("--faults", type=_faults, default=None, metavar="SPEC",
                   help="damage to add, e.g. noise=0.01,drop=0.005,flip=0.002,marker=0.002 "
                        "or all=0.01 (rates per packet)")
    p.add_argument("--seed", type=int, default=0)

    for name, module in COMMAND_MODULES.items():
        if command in (None, name):
            getattr(import_module(module), f"add_{name.replace('-', '_')}_parser")(sub)
    return parser


def cmd_decode(args: argparse.Namespace) -> int:
    if args.format == "jsonl" and args.accept:
        from gateway.capture_cmd import accept_capture

        return accept_capture(args.file, args.source, args.confirm, args.team, args.channel)
    team_map = None
    if args.map:
        from ifi_client.protocol.names import MapError, load_map

        try:
            team_map = load_map(args.map)
        except MapError as e:
            raise UsageError(str(e)) from None
    empty = empty_input(args.file)
    if empty is not None:  # said before any output file is made
        print(f"ifi-gateway: {empty}", file=sys.stderr)
        return EXIT_SKIPPED
    damage: list[Damage] = []
    if args.format == "jsonl" and team_map is None:
        decoder = write_jsonl(args.file, args.output, args.source, args.battery_scale,
                              args.confirm, damage, progress=not args.quiet,
                              prog="ifi-gateway", team=args.team, channel=args.channel,
                              max_bytes=args.max_bytes, seconds=args.seconds)
        return report("ifi-gateway", args.file, decoder, damage, args.quiet)
    from gateway import export

    stem = args.output or os.path.splitext(os.path.basename(args.file.rstrip("/")))[0]
    try:
        if args.format == "jsonl":
            writers: list[Any] = [export.JsonlNamed(args.output, team_map)]
        elif args.format == "csv":
            writers = []
            if args.csv_layout in ("both", "frames"):
                writers.append(export.CsvFiles(stem, team_map, args.battery_scale))
            if args.csv_layout in ("both", "table"):
                writers.append(export.AdvantageScopeCsv(f"{stem}-table.csv", team_map,
                                                          battery_scale=args.battery_scale))
        elif args.format == "wpilog":
            writers = [export.WpilogFile(args.output or stem + ".wpilog", team_map)]
        else:
            writers = [export.McapFile(args.output or stem + ".mcap", team_map)]
    except export.ExportError as e:
        raise UsageError(str(e)) from None
    write = writers[0].write if len(writers) == 1 else _both(writers[0].write, writers[1].write)
    done = False
    try:
        # CSV without a map takes its cells from the packet's bytes: no frame objects.
        build = wire.packets if args.format == "csv" and team_map is None else None
        decoder = decode_file(args.file, write, args.source, args.battery_scale,
                              args.confirm, damage=damage, build=build,
                              progress=not args.quiet, team=args.team, channel=args.channel,
                              max_bytes=args.max_bytes, seconds=args.seconds)
        done = True
    except CaptureError as e:
        raise UsageError(str(e)) from None
    except BrokenPipeError:  # the reader left (| head): quiet, as run() ends it
        raise
    except OSError as e:
        raise UsageError(f"cannot write {e.filename}: {e.strerror}") from None
    except KeyboardInterrupt:
        print("ifi-gateway: stopped; no file written", file=sys.stderr)
        raise
    finally:
        for w in writers:  # a file is whole or absent: kept only when decoding finished
            (w.close if done else w.discard)()
    if not args.quiet:
        print(summary(decoder.stats, decoder.detected), file=sys.stderr)
        paths = [p for w in writers for p in w.paths]
        if paths:
            print("wrote " + ", ".join(paths), file=sys.stderr)
    return report("ifi-gateway", args.file, decoder, damage, quiet=True)


def _both(first: Any, second: Any) -> Any:
    """One call writing a frame to two writers (CSV's two layouts), 150,000 times an hour."""
    def write(frame: Any) -> None:
        first(frame)
        second(frame)
    return write


def cmd_simulate(args: argparse.Namespace) -> int:
    from ifi_client.simulator import PACKET_RATE_HZ, FaultInjector, Simulator

    sim = Simulator(source=args.source, team=args.team, channel=args.channel, seed=args.seed)
    if args.packets is not None:
        count = args.packets
    else:
        count = max(1, round((args.seconds if args.seconds is not None else 10) * PACKET_RATE_HZ))
    if args.out is None and sys.stdout.isatty():
        raise UsageError("refusing to write binary packets to a terminal: give --out FILE "
                         "or redirect stdout")
    try:
        out = open(args.out, "wb") if args.out else sys.stdout.buffer
    except OSError as e:
        raise UsageError(f"cannot write {args.out}: {e.strerror}") from None
    faults = args.faults
    injector = FaultInjector(faults, seed=args.seed + 1) if faults and faults.any else None
    try:
        batch = []
        for packet in sim.packets(count):
            batch.append(injector.apply(packet) if injector else packet)
            if len(batch) >= 1024:
                out.write(b"".join(batch))
                batch.clear()
        out.write(b"".join(batch))
    finally:
        if out is not sys.stdout.buffer:
            out.close()
        else:
            out.flush()
    if injector:
        print(f"{count} packets, {injector.damaged} damaged", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command(words))

    def dispatch() -> int:
        args = parser.parse_args(words)
        if args.command == "decode":
            return cmd_decode(args)
        if args.command == "simulate":
            return cmd_simulate(args)
        command = args.command.replace("-", "_")
        return getattr(import_module(COMMAND_MODULES[args.command]), f"cmd_{command}")(args)

    return run("ifi-gateway", dispatch)

if __name__ == "__main__":
    sys.exit(main())
