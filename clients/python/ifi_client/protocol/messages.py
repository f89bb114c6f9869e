"""Typed messages published by ifi-gateway, defined once for the gateway and its clients.

Frames are events: ``Frame`` derives from ``Event``, the base of everything the stream decoder
returns, so one ``match`` handles a decoder's output. Every message is read-only (frozen).

Every message travels as a msgpack map with string keys. The key order of ``to_dict`` is the
canonical order of ``schemas/`` (and of the Rust structs), so that Python and Rust write the same
bytes for the same message. The frame classes are plain slotted dataclasses: the gateway builds
tens of thousands of them a second, so construction stays cheap and nested flag groups are
immutable named tuples shared from lookup tables.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar, NamedTuple, get_type_hints

import msgpack

from ifi_client.protocol.layout import RC_KINDS, frame_type, team_of

MSGPACK_ENCODING = "application/msgpack"
FRAME_KINDS = ("oi", "legacy", "extended", "status")

#: IFI's default code: volts = raw * 15.64 / 256.
DEFAULT_BATTERY_SCALE = 15.64 / 256


class JoystickPort(NamedTuple):
    """One OI joystick port: axes 0-255 (127 centre by convention) and its four buttons."""

    x: int
    y: int
    wheel: int
    aux: int
    trigger: bool
    top: bool
    aux1: bool
    aux2: bool


class Leds(NamedTuple):
    """LED byte 1 (bits 0-7) and LED byte 2 (bits 0-2). The red/green order flips between the
    PWM pairs and the relay pairs, as on the OI's front panel."""

    pwm1_green: bool
    pwm1_red: bool
    pwm2_green: bool
    pwm2_red: bool
    relay1_red: bool
    relay1_green: bool
    relay2_red: bool
    relay2_green: bool
    switch1: bool
    switch2: bool
    switch3: bool


class AuxFlags(NamedTuple):
    """The AUX byte ("Robot Controller" indicators); bits 0, 3 and 6 are reserved."""

    dead_main_battery: bool
    valid_rx: bool
    low_main_battery: bool
    code_violation: bool
    low_backup_battery: bool


AUX_FLAG_BITS = (1, 2, 4, 5, 7)


def _bits(value: int, positions: tuple[int, ...] | range) -> list[bool]:
    return [bool(value >> b & 1) for b in positions]


#: Every possible flag group, built once: frames share these immutable values.
LEDS_TABLE: tuple[Leds, ...] = tuple(
    Leds(*_bits(i & 0xFF, range(8)), *_bits(i >> 8, range(3))) for i in range(8 * 256)
)
AUX_TABLE: tuple[AuxFlags, ...] = tuple(AuxFlags(*_bits(i, AUX_FLAG_BITS)) for i in range(256))
# Their wire maps, looked up by value (copied on use, so callers may change them).
_LED_DICTS = {v: v._asdict() for v in LEDS_TABLE}
_AUX_DICTS = {v: v._asdict() for v in AUX_TABLE}


def _pack(d: dict[str, Any]) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


@dataclass(frozen=True, slots=True)
class Event:
    """Base class of everything ``StreamDecoder.receive_data`` returns, frames included."""


class MessageError(ValueError):
    """A payload that is not a valid ifi-gateway message; the text says which field failed."""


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
        """The message as it goes on the wire: canonical key order, nested groups as maps."""
        out: dict[str, Any] = {
            "frame": self.FRAME, "seq": self.seq, "rx_time_ns": self.rx_time_ns,
            "team": self.team, "channel": self.channel, "packet_number": self.packet_number,
            "ctrl_a": self.ctrl_a, "ctrl_b": self.ctrl_b, "ctrl_c": self.ctrl_c,
            "moding_a": self.ctrl_a >> 4, "moding_c": self.ctrl_c >> 6,
            "checksum_a": self.checksum_a, "checksum_b": self.checksum_b,
        }
        self._add_specific(out)
        out["raw"] = self.raw
        return out

    def to_msgpack(self) -> bytes:
        return _pack(self.to_dict())

    def _add_specific(self, out: dict[str, Any]) -> None:
        """Add the frame-specific fields in canonical order (explicit, for speed)."""
        raise NotImplementedError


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

    def _add_specific(self, out: dict[str, Any]) -> None:
        out["ports"] = [
            {"x": x, "y": y, "wheel": w, "aux": a, "trigger": t, "top": top, "aux1": a1,
             "aux2": a2}
            for x, y, w, a, t, top, a1, a2 in self.ports
        ]
        out["switches_a"] = self.switches_a
        out["switches_b"] = self.switches_b


@dataclass(frozen=True, slots=True)
class _RcFrame(Frame):
    led1: int = 0
    led2: int = 0
    leds: Leds = LEDS_TABLE[0]
    aux: int = 0
    aux_flags: AuxFlags = AUX_TABLE[0]

    def _add_rc(self, out: dict[str, Any]) -> None:
        out["led1"] = self.led1
        out["led2"] = self.led2
        out["leds"] = _LED_DICTS[self.leds].copy()
        out["aux"] = self.aux
        out["aux_flags"] = _AUX_DICTS[self.aux_flags].copy()


@dataclass(frozen=True, slots=True)
class LegacyFrame(_RcFrame):
    """RC -> OI frame 1 (CTRL_C bit 7 = 0, CTRL_A bit 4 = 0). Byte map: 3 PWM1, 4 LED2, 5 PWM2,
    6 user byte 2, 7 PWM3, 9 PWM4, 11 PWM5, 13 PWM6, 15 PWM7, 17 PWM8, 19 PWM9, 20 LED1,
    21-25 PWM10-14, 26 AUX."""

    FRAME: ClassVar[str] = "legacy"

    pwm: tuple[int, ...] = ()
    user_byte2: int = 0

    def _add_specific(self, out: dict[str, Any]) -> None:
        out["pwm"] = list(self.pwm)
        out["user_byte2"] = self.user_byte2
        self._add_rc(out)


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

    def _add_specific(self, out: dict[str, Any]) -> None:
        out["pwm15"] = self.pwm15
        out["pwm16"] = self.pwm16
        out["user_bytes"] = list(self.user_bytes)
        out["config1"] = self.config1
        out["config2"] = self.config2
        out["user_cmd"] = self.user_cmd
        out["breakers_tripped"] = list(self.breakers_tripped)
        out["breaker_alarm"] = self.breaker_alarm
        self._add_rc(out)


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

    def _add_specific(self, out: dict[str, Any]) -> None:
        out["user_byte2"] = self.user_byte2
        out["rc_version"] = self.rc_version
        out["main_battery_raw"] = self.main_battery_raw
        out["main_battery_volts"] = self.main_battery_volts
        out["backup_battery_raw"] = self.backup_battery_raw
        out["backup_battery_volts"] = self.backup_battery_volts
        out["master_error"] = self.master_error
        out["user_error"] = self.user_error
        out["user_warning"] = self.user_warning
        self._add_rc(out)


FRAME_CLASSES: dict[str, type[Frame]] = {
    cls.FRAME: cls for cls in (OiFrame, LegacyFrame, ExtendedFrame, StatusFrame)
}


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

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["teams_seen"] = list(self.teams_seen)
        return out

    def to_msgpack(self) -> bytes:
        return _pack(self.to_dict())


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

_FRAME_HINTS = {
    cls: {f.name: get_type_hints(cls)[f.name] for f in fields(cls)}
    for cls in FRAME_CLASSES.values()
}
_NESTED_HINTS = {cls: get_type_hints(cls) for cls in (JoystickPort, Leds, AuxFlags)}
_HEALTH_HINTS = get_type_hints(Health)


U64 = (0, 2**64 - 1)
#: Value ranges that differ from a byte's 0-255 (the schemas say the same).
_INT_RANGES = {"seq": U64, "rx_time_ns": U64, "team": (0, 4095), "channel": (0, 63),
               "moding_a": (0, 15), "moding_c": (0, 3), "breakers_tripped": (1, 28)}
_LENGTHS = {"ports": 4, "pwm": 14, "user_bytes": 6, "raw": 26}
_HEALTH_INT_RANGES = {"team": (-1, 4095), "teams_seen": (0, 4095)}
_PACKET_KINDS = ("oi", "legacy", "extended", "status", "undefined")


def _check(kind: str, name: str, value: Any, expected: Any,
           ranges: dict[str, tuple[int, int]] = _INT_RANGES,
           default_range: tuple[int, int] = (0, 255)) -> Any:
    """``value`` converted to the field's Python type, or MessageError naming the field."""
    base = name.split("[")[0].split(".")[-1]
    bad = MessageError(f"{kind}: field {name!r} is not a valid value: {value!r}")
    if expected is int and isinstance(value, int) and not isinstance(value, bool):
        lo, hi = ranges.get(base, default_range)
        if not lo <= value <= hi:
            raise bad
        return value
    if expected is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise bad
        return float(value)
    if expected in (bool, bytes, str) and isinstance(value, expected):
        if expected is bytes and base in _LENGTHS and len(value) != _LENGTHS[base]:
            raise bad
        return value
    if isinstance(expected, type) and issubclass(expected, tuple) and hasattr(expected, "_fields"):
        if isinstance(value, dict) and set(value) == set(expected._fields):
            hints = _NESTED_HINTS[expected]
            return expected(**{k: _check(kind, f"{name}.{k}", value[k], hints[k], ranges,
                                         default_range)
                               for k in expected._fields})
    elif getattr(expected, "__origin__", None) is tuple and isinstance(value, (list, tuple)):
        if base in _LENGTHS and len(value) != _LENGTHS[base]:
            raise bad
        item = expected.__args__[0]
        return tuple(_check(kind, f"{name}[{i}]", v, item, ranges, default_range)
                     for i, v in enumerate(value))
    elif getattr(expected, "__origin__", None) is dict and isinstance(value, dict):
        key_type, value_type = expected.__args__
        if base == "packets" and set(value) != set(_PACKET_KINDS):
            raise bad
        if base in ("rates_hz", "expected_rates_hz") and not set(value) <= set(FRAME_KINDS):
            raise bad
        if value_type is Any:
            return _check_extra(kind, name, value)
        return {_check(kind, f"{name} key", k, key_type, ranges, default_range):
                _check(kind, f"{name}[{k!r}]", v, value_type, ranges, default_range)
                for k, v in value.items()}
    raise bad


#: Bounds on what health's ``extra`` may hold: a few scalars a page or a terminal can show.
MAX_EXTRA_ITEMS = 32
MAX_EXTRA_TEXT = 1024
_I64 = (-(2**63), 2**63 - 1)


def _check_extra(kind: str, name: str, value: dict[Any, Any]) -> dict[str, Any]:
    """A map of scalars only: text, whole numbers, finite floats, booleans, nil. Bytes, NaN
    or nested maps here once broke every dashboard page."""
    if len(value) > MAX_EXTRA_ITEMS:
        raise MessageError(f"{kind}: field {name!r} has {len(value)} entries, over "
                           f"{MAX_EXTRA_ITEMS}")
    for k, v in value.items():
        ok = isinstance(k, str) and len(k) <= 64 and (
            v is None or isinstance(v, bool)
            or (isinstance(v, int) and _I64[0] <= v <= _I64[1])
            or (isinstance(v, float) and math.isfinite(v))
            or (isinstance(v, str) and len(v) <= MAX_EXTRA_TEXT))
        if not ok:
            raise MessageError(f"{kind}: field {name}[{k!r}] is not a finite number, text, "
                               f"boolean or nil: {v!r:.80}")
    return value


def frame_from_dict(d: dict[str, Any]) -> Frame:
    """Rebuild a typed frame from its wire map (the inverse of ``Frame.to_dict``); raises
    MessageError naming the first missing, ill-typed or out-of-range field."""
    kind = d.get("frame")
    cls = FRAME_CLASSES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError(f"unknown frame kind {kind!r}")
    args: dict[str, Any] = {}
    for name, expected in _FRAME_HINTS[cls].items():
        if name not in d:
            raise MessageError(f"{kind}: missing field {name!r}")
        args[name] = _check(kind, name, d[name], expected)
    frame = cls(**args)
    for name in ("moding_a", "moding_c"):  # derived, but on the wire: they must agree
        if name not in d:
            raise MessageError(f"{kind}: missing field {name!r}")
        if type(d[name]) is not int or d[name] != getattr(frame, name):
            raise MessageError(f"{kind}: field {name!r} disagrees with its control byte")
    return frame


def raw_from_dict(d: dict[str, Any]) -> RawPacket:
    args = {}
    for name, expected in get_type_hints(RawPacket).items():
        if name not in d:
            raise MessageError(f"raw: missing field {name!r}")
        args[name] = _check("raw", name, d[name], expected)
    if args["frame"] not in (*FRAME_KINDS, "undefined"):
        raise MessageError(f"raw: unknown frame kind {args['frame']!r}")
    return RawPacket(**args)


#: Health fields appended after the first release: an older gateway does not send them.
_HEALTH_OPTIONAL = {"recording_error", "mode_changes", "mode_changed_ns", "phase_undecided"}


def health_from_dict(d: dict[str, Any]) -> Health:
    """A Health message from its wire map; fields this version does not know are ignored,
    so an older client reads a newer gateway's health."""
    args = {}
    for f in fields(Health):
        if f.name not in d and f.name in _HEALTH_OPTIONAL:
            continue
        if f.name not in d:
            if f.name in _HEALTH_OPTIONAL:
                continue
            raise MessageError(f"health: missing field {f.name!r}")
        args[f.name] = _check("health", f.name, d[f.name], _HEALTH_HINTS[f.name],
                              _HEALTH_INT_RANGES, U64)
    return Health(**args)


#: The largest payload each kind may have. The gateway's are far smaller (a frame ~600 bytes,
#: health ~800); anything bigger is padding or an attack, dropped before it is unpacked.
MAX_PAYLOAD = {"frame": 2048, "raw": 256, "health": 16384}
#: Volts per battery count: above this a byte would read more than 255 V.
MAX_BATTERY_SCALE = 1.0


def unpack(payload: bytes) -> dict[str, Any]:
    try:
        d = msgpack.unpackb(payload, raw=False)
    except Exception as e:  # msgpack raises several unrelated types
        raise MessageError(f"not msgpack: {e}") from None
    if not isinstance(d, dict):
        raise MessageError("message is not a map")
    return d


def battery_scale(frame: StatusFrame) -> float:
    """The volts-per-count the gateway used, recovered from the frame; MessageError unless
    both batteries agree on one finite scale in (0, MAX_BATTERY_SCALE] (a raw reading of 0 must
    read 0 V). The gateway's ``--battery-scale`` is not known to clients, so this is how
    "volts equal to decoding raw" is checked."""
    scale = 0.0
    for raw, volts, name in ((frame.main_battery_raw, frame.main_battery_volts,
                              "main_battery_volts"),
                             (frame.backup_battery_raw, frame.backup_battery_volts,
                              "backup_battery_volts")):
        if not math.isfinite(volts):
            raise MessageError(f"status: field {name!r} is not finite: {volts!r}")
        if raw == 0:
            if volts != 0.0:
                raise MessageError(f"status: field {name!r} is {volts!r} V for 0 counts")
            continue
        s = volts / raw
        if not 0.0 < s <= MAX_BATTERY_SCALE:
            raise MessageError(f"status: field {name!r} is {volts!r} V for {raw} counts, "
                               f"not 0-{MAX_BATTERY_SCALE} V a count")
        if scale and not math.isclose(s, scale, rel_tol=1e-9):
            raise MessageError("status: main and backup battery volts use different scales")
        scale = scale or s
    return scale or DEFAULT_BATTERY_SCALE


def check_frame(frame: Frame) -> Frame:
    """``frame`` if it is exactly what the gateway would have sent: every field equal to
    decoding its own ``raw`` (the OI layout for an ``oi`` frame, the frame-type bits for the
    rest), the sync marker in place; else MessageError naming the first field that differs."""
    from ifi_client.protocol.packet import decode_packet  # packet imports this module

    kind = frame.FRAME
    raw = frame.raw
    if raw[:2] != b"\xff\xff":
        raise MessageError(f"{kind}: raw does not start with the ff ff marker: {raw[:2].hex()}")
    status = isinstance(frame, StatusFrame)
    scale = battery_scale(frame) if status else DEFAULT_BATTERY_SCALE
    want = decode_packet(raw, kind == "oi", frame.seq, frame.rx_time_ns, scale)
    if want is None:
        raise MessageError(f"{kind}: raw holds the undefined frame type")
    if type(want) is not type(frame):
        raise MessageError(f"{kind}: raw holds a {want.FRAME} frame")
    if status:  # checked above against one scale, within rounding
        want = replace(want, main_battery_volts=frame.main_battery_volts,
                       backup_battery_volts=frame.backup_battery_volts)
    if want != frame:
        for f in fields(frame):
            if getattr(want, f.name) != getattr(frame, f.name):
                raise MessageError(f"{kind}: field {f.name!r} disagrees with raw: "
                                   f"{getattr(frame, f.name)!r:.80}, raw says "
                                   f"{getattr(want, f.name)!r:.80}")
    return frame


def check_raw(msg: RawPacket) -> RawPacket:
    """``msg`` if its team and frame kind are what its 26 bytes say (any type bits for
    ``oi``, whose layout has none) and the marker is in place; else MessageError."""
    raw = msg.raw
    if raw[:2] != b"\xff\xff":
        raise MessageError(f"raw: raw does not start with the ff ff marker: {raw[:2].hex()}")
    team = team_of(raw)
    if msg.team != team:
        raise MessageError(f"raw: field 'team' is {msg.team}, raw says {team}")
    said = RC_KINDS[frame_type(raw)]
    if msg.frame != "oi" and msg.frame != said:
        raise MessageError(f"raw: field 'frame' is {msg.frame!r}, raw says {said!r}")
    return msg


def _uint(payload: bytes, pos: int) -> tuple[int, int]:
    """A msgpack unsigned integer at ``pos``: (value, position after it), or (-1, pos)."""
    if pos >= len(payload):
        return -1, pos
    first = payload[pos]
    if first < 0x80:
        return first, pos + 1
    width = _UINT_WIDTHS.get(first)
    if width is None or pos + 1 + width > len(payload):
        return -1, pos
    return int.from_bytes(payload[pos + 1:pos + 1 + width], "big"), pos + 1 + width


_UINT_WIDTHS = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}
_RX_TIME_KEY = msgpack.packb("rx_time_ns")
_RAW_TAIL = msgpack.packb("raw") + b"\xc4\x1a"  # then the 26 bytes, last in every frame


def _as_the_gateway_sent_it(payload: bytes, kind: str) -> Frame | None:
    """The fast check of a frame: read its ``seq``, receive time and ``raw`` from where the
    canonical encoding puts them, encode that packet again from ``wire``'s tables and compare,
    byte for byte. A payload the gateway sent passes without being unpacked; anything else,
    valid or not, returns None and goes the long way (which names what is wrong). Status
    frames are encoded at IFI's battery scale: a gateway run with another ``--battery-scale``
    is checked the long way (learning scales from the network would let anyone make a client
    build tables at will)."""
    if not _FAST:
        _load_fast()
    fast = _FAST.get(kind)
    if fast is None:
        return None
    prefix, encode = fast
    if not payload.startswith(prefix):
        return None
    seq, pos = _uint(payload, len(prefix))
    if seq < 0 or not payload.startswith(_RX_TIME_KEY, pos):
        return None
    t, pos = _uint(payload, pos + len(_RX_TIME_KEY))
    raw = payload[-26:]
    if (t < 0 or payload[-26 - len(_RAW_TAIL):-26] != _RAW_TAIL or raw[:2] != b"\xff\xff"
            or (kind != "oi" and RC_KINDS[frame_type(raw)] != kind)
            or encode(raw, seq, t) != payload):
        return None
    return _decode(raw, kind == "oi", seq, t)


# The fast check's (prefix, encoder) per kind, and decode_packet: loaded on first use (both
# modules import this one), then plain lookups on a path that runs for every frame received.
_FAST: dict[str, tuple[bytes, Any]] = {}
_decode: Any = None


def _load_fast() -> None:
    global _decode
    from ifi_client.protocol import wire
    from ifi_client.protocol.packet import decode_packet

    _decode = decode_packet
    for k in FRAME_KINDS:
        _FAST[k] = (wire.msgpack_prefix(k), wire.msgpack_encoder(k, DEFAULT_BATTERY_SCALE))


def decode_message(payload: bytes, kind: str, team: int | None = None,
                   name: str | None = None) -> Message:
    """Decode a payload published under the key for ``kind`` (a frame kind, "raw" or "health")
    and check it as if the network lied: bounded size, finite floats, fields that agree with
    ``raw``, and, when given, the key's ``team`` (frames, raw) or gateway ``name`` (health).
    Anything else raises MessageError naming what is wrong."""
    bound = MAX_PAYLOAD.get(kind, MAX_PAYLOAD["frame"])
    if len(payload) > bound:
        raise MessageError(f"{kind}: payload of {len(payload)} bytes, over the {bound}-byte "
                           f"bound")
    if kind == "health":
        h = health_from_dict(unpack(payload))
        if name is not None and h.name != name:
            raise MessageError(f"health: field 'name' is {h.name!r:.80} under the key of "
                               f"gateway {name!r}")
        return h
    msg: Frame | RawPacket | None
    if kind == "raw":
        msg = check_raw(raw_from_dict(unpack(payload)))
    else:
        msg = _as_the_gateway_sent_it(payload, kind)
        if msg is None:  # the field-by-field path, which names what is wrong
            msg = frame_from_dict(unpack(payload))
            if msg.FRAME != kind:
                raise MessageError(f"expected a {kind} frame, got {msg.FRAME}")
            check_frame(msg)
    if team is not None and msg.team != team:
        raise MessageError(f"{kind}: field 'team' is {msg.team} under the key of team {team}")
    return msg
