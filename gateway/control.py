"""Replay commands: a replaying gateway paused, stepped, moved and sped up from the network.

The transport is a Zenoh query, so the sender learns at once whether a command was taken. A
command is a ``get`` on ``<prefix>/gateway/<name>/control`` whose payload is a msgpack map:

    {"command": "pause"}              {"command": "resume"}
    {"command": "step", "arg": N}     N more packets (1 to the file's length), then paused
    {"command": "seek", "arg": T}     T seconds from the file's start (0 to its duration)
    {"command": "seek_packet", "arg": I}   packet index I (0 to length - 1)
    {"command": "speed", "arg": X}    X times the recorded pace (0.01 to 100)

The gateway answers each with one reply carrying a msgpack map ``{"accepted": bool, "message":
str, "replay": <health's replay map, or nil>}``: an ordinary reply on the control key when the
command was carried out, an error reply (``reply_err``) when it was refused. A gateway started
without ``serve --control``, or that is not replaying, refuses every command and says why.

Commands come from the network, so this side checks them as a hostile input: the key must be
exactly this gateway's control key (a wildcard query that reaches the queryable is refused, as
the access control of the secure profile only names exact keys), the payload at most
``MAX_COMMAND_BYTES``, a map with no field but ``command`` and ``arg``, a known command, and an
argument of the command's type within its bounds (no bool for a number, no NaN or infinity).
A refused command costs one error reply and at most one log line a ``LOG_EVERY_S``
(``Throttle``), whatever the sender does.

``ifi-gateway replay-control NAME pause|resume|step N|seek T|seek #I|speed X`` sends one from
a terminal (``Client.control`` underneath) and prints the answer in one line.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import msgpack

from gateway.sources import ReplayRefused, ReplaySource, Source
from ifi_client.protocol.messages import MSGPACK_ENCODING, ReplayState

log = logging.getLogger("ifi-gateway")

MAX_COMMAND_BYTES = 256
LOG_EVERY_S = 2.0
#: Each command and the type of its argument (None: takes none).
COMMANDS: dict[str, type | None] = {"pause": None, "resume": None, "step": int,
                                    "seek": float, "seek_packet": int, "speed": float}
_I64 = 2**63 - 1


class CommandError(Exception):
    """A command payload that is not a valid command; the text says what is wrong."""


@dataclass(frozen=True, slots=True)
class Command:
    name: str
    arg: int | float | None = None


def parse_command(payload: bytes) -> Command:
    """A command from its wire form, checked field by field (see the module docstring)."""
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError(f"a command is at most {MAX_COMMAND_BYTES} bytes, not "
                           f"{len(payload)}")
    try:
        value = msgpack.unpackb(payload, raw=False, strict_map_key=True,
                                max_str_len=MAX_COMMAND_BYTES, max_bin_len=0,
                                max_array_len=0, max_map_len=2, max_ext_len=0)
    except Exception:  # msgpack raises several types for garbage, all alike here
        raise CommandError("not msgpack") from None
    if not isinstance(value, dict):
        raise CommandError("a command is a msgpack map")
    if not set(value) <= {"command", "arg"} or "command" not in value:
        raise CommandError("a command map holds 'command' and, for some, 'arg'")
    name = value["command"]
    if not isinstance(name, str) or name not in COMMANDS:
        raise CommandError(f"unknown command {str(name)[:40]!r}; one of "
                           f"{', '.join(COMMANDS)}")
    kind = COMMANDS[name]
    arg = value.get("arg")
    if kind is None:
        if arg is not None:
            raise CommandError(f"{name} takes no argument")
        return Command(name)
    if isinstance(arg, bool) or not isinstance(arg, (int, float)):
        raise CommandError(f"{name} takes a number")
    if kind is int and not isinstance(arg, int):
        raise CommandError(f"{name} takes a whole number")
    if isinstance(arg, float) and not math.isfinite(arg):
        raise CommandError(f"{name} takes a finite number")
    if isinstance(arg, int) and not -_I64 <= arg <= _I64:
        raise CommandError(f"{name}: {arg} is out of range")
    return Command(name, float(arg) if kind is float else arg)


def encode_command(name: str, arg: int | float | None = None) -> bytes:
    """The wire form of a command (what ``Client.control`` sends)."""
    return msgpack.packb({"command": name} if arg is None else {"command": name, "arg": arg},
                         use_bin_type=True)


def replay_state(source: ReplaySource, control: bool) -> ReplayState:
    """Health's ``replay`` for ``source``."""
    return ReplayState(state=str(source.play_state()), position=source.position,
                       length=source.length, offset_s=round(source.offset_of(source.position)
                                                            if source.position < source.length
                                                            else source.duration_s, 6),
                       duration_s=round(source.duration_s, 6), speed=source.speed,
                       control=control)


def apply(source: ReplaySource, command: Command) -> str:
    """Carry out a checked command; returns what was done, or raises ReplayRefused."""
    match command:
        case Command(name="pause"):
            source.pause()
            return f"paused at packet #{source.position}"
        case Command(name="resume"):
            source.resume()
            return f"playing from packet #{source.position}"
        case Command(name="step", arg=int(n)):
            source.step(n)
            return f"stepping {n} packet{'s' if n != 1 else ''} from #{source.position}"
        case Command(name="seek", arg=float(t)):
            index = source.seek_seconds(t)
            return f"at packet #{index} ({source.offset_of(index):.3f} s)"
        case Command(name="seek_packet", arg=int(i)):
            source.seek_packet(i)
            return f"at packet #{i} ({source.offset_of(i):.3f} s)"
        case Command(name="speed", arg=float(x)):
            source.set_speed(x)
            return f"speed {x:g}"
    raise ReplayRefused(f"cannot {command.name}")  # parse_command lets nothing else through


class Throttle:
    """At most one log line of a kind a ``period`` (from any thread); the next line that goes
    out says how many were left out, so a flood is counted without filling the log. Replay
    commands and the serial line's team flood both use it."""

    def __init__(self, period: float) -> None:
        self.period = period
        self._at = float("-inf")
        self.suppressed = 0
        self._lock = threading.Lock()  # queries arrive on several Zenoh threads

    def log(self, level: int, fmt: str, *args: Any) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._at < self.period:
                self.suppressed += 1
                return
            self._at = now
            if self.suppressed:
                fmt += f" ({self.suppressed} more since)"
                self.suppressed = 0
        log.log(level, fmt, *args)


class Controller:
    """The control key's queryable: checks a command, carries it out on the replay, answers.

    ``enabled`` is ``serve --control``; ``source`` is the gateway's (only a ReplaySource takes
    commands). The queryable is declared once the gateway's session is open (``declare``)."""

    def __init__(self, source: Source, key: str, enabled: bool) -> None:
        self.source = source
        self.key = key
        self.enabled = enabled
        self.accepted = 0
        self.refused = 0
        self._queryable: Any = None
        self._closed = False
        self._refusals = Throttle(LOG_EVERY_S)
        self._taken = Throttle(LOG_EVERY_S)

    def declare(self, session: Any) -> None:
        """Declare the queryable on ``session`` (once; a failure is logged and retried)."""
        if self._queryable is not None or session is None or self._closed:
            return
        try:
            self._queryable = session.declare_queryable(self.key, self.on_query)
        except Exception:
            self._refusals.log(logging.WARNING, "cannot take replay commands on %s yet",
                               self.key)

    def close(self) -> None:
        self._closed = True  # the health thread must not declare it again on the way out
        q, self._queryable = self._queryable, None
        if q is not None:
            try:
                q.undeclare()
            except Exception:  # the session is closing anyway
                pass

    def state(self) -> ReplayState | None:
        if isinstance(self.source, ReplaySource):
            return replay_state(self.source, self.enabled)
        return None

    def handle(self, key: str, payload: bytes | None) -> tuple[bool, str]:
        """Decide one command: (accepted, what the reply says). Never raises."""
        if key != self.key:
            return False, f"commands go to {self.key} exactly, not {key[:100]!r}"
        if not isinstance(self.source, ReplaySource):
            return False, "this gateway is not replaying a file: nothing to control"
        if not self.enabled:
            return False, "replay control is off: start the gateway with serve --control"
        if payload is None:
            return False, "a command needs a payload (a msgpack map)"
        try:
            command = parse_command(payload)
            return True, apply(self.source, command)
        except (CommandError, ReplayRefused) as e:
            return False, str(e)

    def on_query(self, query: Any) -> None:
        """A Zenoh thread: decide, answer, log (rate-limited). Never raises."""
        try:
            key = str(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else None
        except Exception:
            key, payload = "", None
        accepted, message = self.handle(key, payload)
        state = self.state()
        reply = msgpack.packb({"accepted": accepted, "message": message,
                               "replay": state.to_dict() if state is not None else None},
                              use_bin_type=True)
        if accepted:
            self.accepted += 1
            self._taken.log(logging.INFO, "replay: %s", message)
        else:
            self.refused += 1
            self._refusals.log(logging.WARNING, "replay command refused: %s", message)
        try:
            if accepted:
                query.reply(self.key, reply, encoding=MSGPACK_ENCODING)
            else:
                query.reply_err(reply, encoding=MSGPACK_ENCODING)
        except Exception:  # the asker went away, or the session is closing
            pass


# -- ifi-gateway replay-control: the command from a terminal ----------------------------------

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
_ARG_WORDS = {"pause": 0, "resume": 0, "step": 1, "seek": 1, "speed": 1}


def add_replay_control_parser(sub: Any) -> None:
    from ifi_client.client.session import add_session_arguments
    from ifi_client.tools.args import positive_float

    p = sub.add_parser("replay-control", help="pause, resume, step, seek or speed up a "
                                              "replaying gateway (serve --replay --control)")
    p.add_argument("name", help="the gateway's name (serve --name)")
    p.add_argument("action", choices=tuple(_ARG_WORDS), help="what to do")
    p.add_argument("value", nargs="?",
                   help="step: packets; seek: seconds from the start, or #INDEX for a packet; "
                        "speed: times the recorded pace")
    p.add_argument("--prefix", default=None, help="key prefix (default ifi)")
    p.add_argument("--timeout", type=positive_float, default=2.0, metavar="S",
                   help="how long to wait for the gateway's answer (default 2)")
    add_session_arguments(p)


def command_of(action: str, value: str | None) -> tuple[str, int | float | None]:
    """The command and argument a terminal's words name, or UsageError."""
    from ifi_client.tools.args import UsageError

    if _ARG_WORDS[action] == 0:
        if value is not None:
            raise UsageError(f"{action} takes no value")
        return action, None
    if value is None:
        raise UsageError(f"{action} needs a value (see --help)")
    try:
        if action == "step":
            return action, int(value)
        if action == "seek" and value.startswith("#"):
            return "seek_packet", int(value[1:])
        number = float(value)
    except ValueError:
        raise UsageError(f"{action}: not a number: {value[:40]!r}") from None
    if not math.isfinite(number):
        raise UsageError(f"{action}: not a finite number: {value[:40]!r}")
    return action, number


def cmd_replay_control(args: argparse.Namespace) -> int:
    from ifi_client.client.client import Client, ControlError, ControlRefused
    from ifi_client.client.session import ConnectError, options_from_args
    from ifi_client.protocol import keys
    from ifi_client.tools.args import UsageError

    command, arg = command_of(args.action, args.value)
    try:
        name = keys.check_chunk(args.name, "gateway name")
        prefix = keys.check_prefix(args.prefix or keys.DEFAULT_PREFIX)
        options = options_from_args(args)
    except Exception as e:  # a bad name, prefix or session option: the user's to fix
        raise UsageError(str(e)) from None
    try:
        with Client(mode=options.mode, connect=options.connect, listen=options.listen,
                    multicast=options.multicast, config_file=options.config_file,
                    prefix=prefix) as c:
            reply = c.control(name, command, arg, timeout=args.timeout)
    except ControlRefused as e:
        print(f"refused: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except (ControlError, ConnectError) as e:
        print(f"ifi-gateway: {e}", file=sys.stderr)
        return EXIT_REFUSED
    r = reply.replay
    where = (f"; {r.state} at #{r.position}/{r.length} ({r.offset_s:.3f} of {r.duration_s:.3f}"
             f" s), speed {r.speed:g}") if r is not None else ""
    print(f"accepted: {reply.message}{where}")
    return EXIT_ACCEPTED
