"""Checking messages as if the network lied: ``decode_message`` and the ``check_*`` functions.

This module sits above the types it checks (``messages``), the packet decoder it compares a
frame's fields with (``packet``) and the wire encoders of its fast path (``wire``), and nothing
below imports it: the arrows run layout <- messages <- packet <- wire <- validate.

Two paths. The fast one reads a frame's ``seq``, receive time and ``raw`` from where the
canonical encoding puts them and compares the payload, byte for byte, with what ``wire`` encodes
from that packet: a payload the gateway sent passes without being unpacked. Anything else takes
the field-by-field path, which names what is wrong in a ``MessageError``.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from types import NoneType, UnionType
from typing import Any, Union, get_args, get_origin, get_type_hints

import msgpack

from ifi_client.errors import IfiError
from ifi_client.protocol import wire
from ifi_client.protocol.layout import (
    DEFAULT_BATTERY_SCALE,
    RC_KINDS,
    AuxFlags,
    JoystickPort,
    Leds,
    frame_type,
    team_of,
)
from ifi_client.protocol.messages import (
    FRAME_CLASSES,
    FRAME_KINDS,
    REPLAY_STATES,
    Frame,
    Health,
    Message,
    RawPacket,
    ReplayState,
    StatusFrame,
)
from ifi_client.protocol.packet import decode_packet


class MessageError(IfiError, ValueError):
    """A payload that is not a valid ifi-gateway message; the text says which field failed."""

_FRAME_HINTS = {
    cls: {f.name: get_type_hints(cls)[f.name] for f in fields(cls)}
    for cls in FRAME_CLASSES.values()
}
_NESTED_HINTS = {cls: get_type_hints(cls) for cls in (JoystickPort, Leds, AuxFlags, ReplayState)}
_HEALTH_HINTS = get_type_hints(Health)


U64 = (0, 2**64 - 1)
#: Value ranges that differ from a byte's 0-255 (the schemas say the same).
_INT_RANGES = {"seq": U64, "rx_time_ns": U64, "team": (0, 4095), "channel": (0, 63),
               "moding_a": (0, 15), "moding_c": (0, 3), "breakers_tripped": (1, 28)}
_LENGTHS = {"ports": 4, "pwm": 14, "user_bytes": 6, "raw": 26}
_HEALTH_INT_RANGES = {"team": (-1, 4095), "teams_seen": (0, 4095),
                      "latency_timer_ms": (0, 2**32 - 1)}
_PACKET_KINDS = ("oi", "legacy", "extended", "status", "undefined")


def _check(kind: str, name: str, value: Any, expected: Any,
           ranges: dict[str, tuple[int, int]] = _INT_RANGES,
           default_range: tuple[int, int] = (0, 255)) -> Any:
    """``value`` converted to the field's Python type, or MessageError naming the field."""
    base = name.split("[")[0].split(".")[-1]
    bad = MessageError(f"{kind}: field {name!r} is not a valid value: {value!r}")
    if get_origin(expected) in (Union, UnionType):  # ``T | None``: nil, or a valid T
        if value is None:
            return None
        (expected,) = (t for t in get_args(expected) if t is not NoneType)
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
_HEALTH_OPTIONAL = {"recording_error", "mode_changes", "mode_changed_ns", "phase_undecided",
                    "serial_low_latency", "latency_timer_ms", "replay"}


def replay_from_dict(value: Any, what: str = "health") -> ReplayState:
    """Health's ``replay`` map (also in a control reply) as a ReplayState, or MessageError:
    every field present and typed, a known state, no negative time or speed, and a position
    inside the file."""
    _replay_keys(what, value)
    r = _check(what, "replay", value, ReplayState, _HEALTH_INT_RANGES, U64)
    return _check_replay(what, r)


def _replay_keys(what: str, value: Any) -> None:
    """Name the field a replay map lacks or should not have, as Rust's serde does."""
    if isinstance(value, dict):
        missing = [k for k in ReplayState._fields if k not in value]
        if missing:
            raise MessageError(f"{what}: field 'replay' misses {missing[0]!r}")
        extra = [k for k in value if k not in ReplayState._fields]
        if extra:
            raise MessageError(f"{what}: field 'replay' has unknown {extra[0]!r:.40}")


def _check_replay(what: str, r: ReplayState) -> ReplayState:
    def bad(name: str, v: Any) -> MessageError:
        return MessageError(f"{what}: field 'replay.{name}' is not a valid value: {v!r:.80}")

    if r.state not in REPLAY_STATES:
        raise bad("state", r.state)
    if r.position > r.length:
        raise bad("position", r.position)
    for name in ("offset_s", "duration_s", "speed"):
        if getattr(r, name) < 0:
            raise bad(name, getattr(r, name))
    return r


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
        if f.name == "replay":
            _replay_keys("health", d["replay"])
        args[f.name] = _check("health", f.name, d[f.name], _HEALTH_HINTS[f.name],
                              _HEALTH_INT_RANGES, U64)
    if args.get("replay") is not None:
        _check_replay("health", args["replay"])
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
    fast = (_FAST or _load_fast()).get(kind)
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
    return decode_packet(raw, kind == "oi", seq, t)


# The fast check's (prefix, encoder) per kind, built on first use (the tables take a moment
# that a tool which never checks a frame should not pay at import).
_FAST: dict[str, tuple[bytes, Any]] = {}


def _load_fast() -> dict[str, tuple[bytes, Any]]:
    for k in FRAME_KINDS:
        _FAST[k] = (wire.msgpack_prefix(k), wire.msgpack_encoder(k, DEFAULT_BATTERY_SCALE))
    return _FAST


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
