"""Typed messages published by ifi-gateway, defined once for the gateway and its clients.

Frames are events: ``Frame`` derives from ``Event``, the base of everything the stream decoder
returns, so one ``match`` handles a decoder's output. Every message is read-only (frozen).

Validation (``decode_message`` and the ``check_*`` functions) sits above this module, in
``validate``: the types know nothing of the decoder that checks them.

Every message travels as a msgpack map with string keys. The key order of ``to_dict`` is the
canonical order of ``schemas/`` (and of the Rust structs), so that Python and Rust write the same
bytes for the same message. The frame classes are plain slotted dataclasses: the gateway builds
tens of thousands of them a second, so construction stays cheap and nested flag groups are
immutable named tuples shared from lookup tables.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, NamedTuple

import msgpack

from ifi_client.protocol.layout import (
    AUX_TABLE,
    FRAME_FIELDS,
    INT_ARRAY,
    LEDS_TABLE,
    AuxFlags,
    JoystickPort,
    Leds,
)

MSGPACK_ENCODING = "application/msgpack"
FRAME_KINDS = ("oi", "legacy", "extended", "status")


def _pack(d: dict[str, Any]) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


@dataclass(frozen=True, slots=True)
class Event:
    """Base class of everything ``StreamDecoder.receive_data`` returns, frames included."""


@dataclass(frozen=True, slots=True)
class Frame(Event):
    """Fields common to every frame. ``seq`` counts accepted packets on one link and is shared by
    every message made from the same packet; ``rx_time_ns`` is when the packet's last byte was
    read (ns since the Unix epoch), stamped by the gateway's I/O shell."""

    FRAME: ClassVar[str] = ""

    seq: int
    rx_time_ns: int
    team: int
    channel: int
    packet_number: int
    ctrl_a: int
    ctrl_b: int
    ctrl_c: int
    checksum_a: int
    checksum_b: int
    raw: bytes

    @property
    def frame(self) -> str:
        return self.FRAME

    @property
    def moding_a(self) -> int:
        """CTRL_A bits 7-4, undocumented apart from the frame-type bit 4."""
        return self.ctrl_a >> 4

    @property
    def moding_c(self) -> int:
        """CTRL_C bits 7-6, undocumented apart from the frame-type bit 7."""
        return self.ctrl_c >> 6

    def to_dict(self) -> dict[str, Any]:
        """The message as it goes on the wire: canonical key order, nested groups as maps.
        Each frame class's is compiled from ``layout.FRAME_FIELDS`` (below the classes)."""
        raise NotImplementedError

    def to_msgpack(self) -> bytes:
        return _pack(self.to_dict())


@dataclass(frozen=True, slots=True)
class OiFrame(Frame):
    """OI -> RC packet (jumper on OI). Byte map (1-based): 3 p2 X, 4 SWITCHES_A, 5 p1 X,
    6 SWITCHES_B, 7 p4 X, 8 CTRL_A, 9 p3 X, 10 CTRL_B, 11 p2 Y, 12 CTRL_C, 13 p1 Y, 14 PACKET
    NUMBER, 15 p4 Y, 16 CHECKSUM_A, 17 p3 Y, 18 CHECKSUM_B, 19-22 wheels p2 p1 p4 p3,
    23-26 aux p2 p1 p4 p3."""

    FRAME: ClassVar[str] = "oi"

    ports: tuple[JoystickPort, ...] = ()
    switches_a: int = 0
    switches_b: int = 0


@dataclass(frozen=True, slots=True)
class _RcFrame(Frame):
    led1: int = 0
    led2: int = 0
    leds: Leds = LEDS_TABLE[0]
    aux: int = 0
    aux_flags: AuxFlags = AUX_TABLE[0]


@dataclass(frozen=True, slots=True)
class LegacyFrame(_RcFrame):
    """RC -> OI frame 1 (CTRL_C bit 7 = 0, CTRL_A bit 4 = 0). Byte map: 3 PWM1, 4 LED2, 5 PWM2,
    6 user byte 2, 7 PWM3, 9 PWM4, 11 PWM5, 13 PWM6, 15 PWM7, 17 PWM8, 19 PWM9, 20 LED1,
    21-25 PWM10-14, 26 AUX."""

    FRAME: ClassVar[str] = "legacy"

    pwm: tuple[int, ...] = ()
    user_byte2: int = 0


@dataclass(frozen=True, slots=True)
class ExtendedFrame(_RcFrame):
    """RC -> OI frame 2 (CTRL_C bit 7 = 0, CTRL_A bit 4 = 1). Byte map: 3 PWM15, 4 LED2, 5 PWM16,
    6 user byte 2, 7 zero, 9/11/13/15 user bytes 3-6, 17 user byte 1, 19 zero, 20 LED1, 21 zero,
    22 reserved, 23 config 1, 24 user cmd, 25 config 2, 26 AUX. On robots with a breaker panel,
    user bytes 3-6 carry its bytes D1-D4."""

    FRAME: ClassVar[str] = "extended"

    pwm15: int = 0
    pwm16: int = 0
    user_bytes: tuple[int, ...] = ()
    config1: int = 0
    config2: int = 0
    user_cmd: int = 0
    breakers_tripped: tuple[int, ...] = ()
    breaker_alarm: bool = False


@dataclass(frozen=True, slots=True)
class StatusFrame(_RcFrame):
    """RC -> OI frame 3 (CTRL_C bit 7 = 1, CTRL_A bit 4 = 1). Byte map: 4 LED2, 6 user byte 2,
    7 RC version, 17 main battery, 19 backup battery, 20 LED1, 23 master error, 24 user error,
    25 user warning, 26 AUX; 3, 5, 9, 13, 15, 21, 22 reserved, 11 zero."""

    FRAME: ClassVar[str] = "status"

    user_byte2: int = 0
    rc_version: int = 0
    main_battery_raw: int = 0
    main_battery_volts: float = 0.0
    backup_battery_raw: int = 0
    backup_battery_volts: float = 0.0
    master_error: int = 0
    user_error: int = 0
    user_warning: int = 0


FRAME_CLASSES: dict[str, type[Frame]] = {
    cls.FRAME: cls for cls in (OiFrame, LegacyFrame, ExtendedFrame, StatusFrame)
}


class _AsDicts(dict):  # type: ignore[type-arg]
    """A flag group's wire map by value, made once per value (groups come from tables)."""

    def __missing__(self, group: Any) -> dict[str, Any]:
        self[group] = d = group._asdict()
        return d


def _compile_to_dict(cls: type[Frame]) -> Any:
    """``cls.to_dict``, one dict display in the declared order (explicit, for speed)."""
    declared = FRAME_FIELDS[cls.FRAME]
    args = {f.name for f in declared if f.name != "frame" and not f.derived}
    if args != {f.name for f in fields(cls)}:
        raise TypeError(f"{cls.__name__}'s fields differ from layout.FRAME_FIELDS"
                        f"[{cls.FRAME!r}]: {sorted(args ^ {f.name for f in fields(cls)})}")
    by_index = {f.index: f.name for f in declared if f.value == "{}" and f.name in args}
    env: dict[str, Any] = {}
    items = []
    for f in declared:
        if f.name == "frame":
            value = repr(cls.FRAME)
        elif f.derived:  # from the field read from the same bytes, as the property does
            value = f.value.format(f"o.{by_index[f.index]}")
        elif f.items and isinstance(f.items[0].type, type):  # a list of groups
            names = [x.name for x in f.items[0].items]
            pairs = ", ".join(f"{n!r}: v{i}" for i, n in enumerate(names))
            value = (f"[{{{pairs}}} for {', '.join(f'v{i}' for i in range(len(names)))}"
                     f" in o.{f.name}]")
        elif isinstance(f.type, type):  # a flag group: its map, copied so callers may change it
            env[f"D{len(env)}"] = _AsDicts()
            value = f"D{len(env) - 1}[o.{f.name}].copy()"
        elif f.items or f.type == INT_ARRAY:
            value = f"list(o.{f.name})"
        else:
            value = f"o.{f.name}"
        items.append(f"{f.name!r}: {value}")
    src = "def to_dict(o):\n    return {" + ", ".join(items) + "}\n"
    exec(src, env)
    fn = env["to_dict"]
    fn.__doc__ = Frame.to_dict.__doc__
    fn.__qualname__ = f"{cls.__name__}.to_dict"
    return fn


for _cls in FRAME_CLASSES.values():
    _cls.to_dict = _compile_to_dict(_cls)  # type: ignore[method-assign]


@dataclass(frozen=True, slots=True)
class RawPacket:
    """``<prefix>/<team>/raw``: every accepted packet, in order, as the 26 bytes that arrived."""

    seq: int
    rx_time_ns: int
    frame: str
    team: int
    raw: bytes

    def to_dict(self) -> dict[str, Any]:
        return {"seq": self.seq, "rx_time_ns": self.rx_time_ns, "frame": self.frame,
                "team": self.team, "raw": self.raw}

    def to_msgpack(self) -> bytes:
        return _pack(self.to_dict())


#: ``ReplayState.state``: what a replaying gateway is doing.
REPLAY_STATES = ("playing", "paused", "ended")


class ReplayState(NamedTuple):
    """Health's ``replay``: where a replaying gateway is in its file. ``position`` is the index
    of the next packet it will publish (``length`` once at the end), ``offset_s`` that
    packet's time from the file's start, ``speed`` the pace (0: as fast as possible) and
    ``control`` whether it takes commands (``serve --control``)."""

    state: str
    position: int
    length: int
    offset_s: float
    duration_s: float
    speed: float
    control: bool

    def to_dict(self) -> dict[str, Any]:
        return self._asdict()


@dataclass(frozen=True, slots=True)
class Health:
    """``<prefix>/gateway/<name>/health``, published once a second by every gateway."""

    name: str
    version: str
    time_ns: int
    uptime_s: float
    source: str
    source_state: str
    source_error: str
    detected_mode: str
    locked: bool
    team: int
    teams_seen: tuple[int, ...]
    bytes_read: int
    bytes_discarded: int
    packets: dict[str, int]
    rates_hz: dict[str, float]
    expected_rates_hz: dict[str, float]
    resyncs: int
    candidates_rejected: int
    team_changes: int
    undefined_frames: int
    reconnects: int
    published: int
    recording: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    #: Why recording stopped (disk full, file removed, permission), or "" while it works.
    recording_error: str = ""
    # The decoder's mode and phase (optional on the wire: older gateways do not send them).
    mode_changes: int = 0  # layout changes (the jumper moved) since start
    mode_changed_ns: int = 0  # receive time of the first packet in the new layout, 0: never
    phase_undecided: bool = False  # rival phases equally valid: nothing published from them
    # The serial device's latency settings (optional on the wire; nil where they do not apply).
    serial_low_latency: bool | None = None  # the tty's low-latency flag; None: not a local tty
    latency_timer_ms: int | None = None  # the FTDI latency timer; None: the driver has none
    #: Where a replay is (``serve --replay``); None when the gateway is not replaying.
    replay: ReplayState | None = None

    def to_dict(self) -> dict[str, Any]:
        """The wire map, in the fields' order (compiled below, as each frame's is: a gateway
        composes one a second, cold, where walking ``fields()`` cost more than the rest)."""
        raise NotImplementedError

    def to_msgpack(self) -> bytes:
        return _pack(self.to_dict())


def _compile_health_to_dict() -> Callable[[Health], dict[str, Any]]:
    special = {"teams_seen": "list(o.teams_seen)",
               "replay": "None if o.replay is None else o.replay.to_dict()"}
    items = [f"{f.name!r}: {special.get(f.name, f'o.{f.name}')}" for f in fields(Health)]
    env: dict[str, Any] = {}
    exec("def to_dict(o):\n    return {" + ", ".join(items) + "}\n", env)
    fn = env["to_dict"]
    fn.__doc__ = Health.to_dict.__doc__
    fn.__qualname__ = "Health.to_dict"
    return fn  # type: ignore[no-any-return]


Health.to_dict = _compile_health_to_dict()  # type: ignore[method-assign]


Message = Frame | RawPacket | Health


def json_dict(msg: Message) -> dict[str, Any]:
    """The wire map as JSON takes it: ``raw`` as lowercase hex (the vectors, ``decode``
    output, ``ifi-watch --json`` and the web dashboard all use this form)."""
    d = msg.to_dict()
    if "raw" in d:
        d["raw"] = d["raw"].hex()
    return d


try:  # orjson where installed (the gateway has it): the same bytes, several times faster
    from orjson import dumps as _orjson_dumps
except ImportError:  # pragma: no cover - the laptop install
    _orjson_dumps = None


def json_dumps(value: Any) -> bytes:
    """Compact JSON, as every JSON form here is written (orjson's bytes where installed)."""
    if _orjson_dumps is not None:
        return _orjson_dumps(value)
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def json_line(msg: Message) -> bytes:
    """One compact JSON line (no newline) of ``json_dict(msg)``: the form of ``decode``
    output and ``ifi-watch --json``."""
    return json_dumps(json_dict(msg))
