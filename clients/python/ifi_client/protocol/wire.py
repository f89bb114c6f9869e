"""A packet's wire forms straight from its 26 bytes, without building a message object.

Every field of a frame is a function of a few bytes of the packet (plus ``seq``, the receive
time and, for status frames, the battery scale). So each frame kind's encoding is compiled once
into a list of pieces: constants, and tables indexed by an expression over the bytes whose
entries are the already-encoded text of that field (key and separators included). Encoding a
packet is then one ``b"".join`` over a tuple of table lookups, three to four times faster than
``decode_packet(...).to_msgpack()`` and touching far less code, which is what a packet costs on
a line where every packet arrives to cold caches.

The template is read from the one declaration of each kind's fields (``layout.FRAME_FIELDS``),
the one ``decode_packet`` and the messages' ``to_dict`` are compiled from, and its tables are
filled by the same serializers, so the bytes are identical; ``tests/test_wire.py`` checks that on
every vector and on random packets of every kind. The forms:

- ``msgpack(kind)``: ``Frame.to_msgpack()``, as the gateway publishes it;
- ``json(kind)``: ``json_line(frame)``, as ``decode`` writes it;
- ``csv(kind)``: the row ``ifi-gateway decode --format csv`` writes (without named values).

Each returns ``encode(raw, seq, rx_time_ns) -> bytes`` for one kind and one battery scale.
"""

from __future__ import annotations

import re
from binascii import hexlify
from collections.abc import Callable
from functools import lru_cache
from typing import Any, NamedTuple

import msgpack

from ifi_client.errors import ArgumentError
from ifi_client.protocol.layout import (
    FIELD_ENV,
    FRAME_FIELDS,
    LIST,
    PACKET_SIZE,
    Field,
    team_of,
)
from ifi_client.protocol.messages import json_dumps

Encoder = Callable[[bytes, int, int], bytes]

# -- the template: each kind's fields in canonical order, as functions of the packet -----------


class _Look:
    """A value looked up by ``expr`` (Python over the packet ``r``), in 0..size-1."""

    def __init__(self, expr: str, size: int, value: Callable[[int], Any]) -> None:
        self.expr, self.size, self.value = expr, size, value


class _Dyn:
    """``seq``, ``t`` (the receive time) or ``r`` (the packet itself)."""

    def __init__(self, name: str) -> None:
        self.name = name


def _wire(v: Any) -> Any:
    """A value as the message's wire map holds it: a group as a map, a tuple as a list."""
    if hasattr(v, "_asdict"):
        return v._asdict()
    return list(v) if isinstance(v, tuple) else v


def _node(f: Field, kind: str, scale: float) -> Any:
    if f.items:
        nodes = [_node(x, kind, scale) for x in f.items]
        return nodes if f.type == LIST else {x.name: n for x, n in zip(f.items, nodes)}
    if not f.index:
        return kind if f.name == "frame" else _Dyn(_DYN[f.name])
    env = {**FIELD_ENV, "scale": scale}
    value = eval(f"lambda i: {f.value.format('i')}", env)
    return _Look(f.index, f.size, lambda i, v=value: _wire(v(i)))


_DYN = {"seq": "seq", "rx_time_ns": "t", "raw": "r"}


def _template(kind: str, scale: float) -> dict[str, Any]:
    """The wire map of ``kind`` as constants, lookups and dynamic values, from the one
    declaration of its fields (``layout.FRAME_FIELDS``)."""
    if kind not in FRAME_FIELDS:
        raise ArgumentError(f"unknown frame kind {kind!r}")
    return {f.name: _node(f, kind, scale) for f in FRAME_FIELDS[kind]}


# -- the forms: how a template's structure and values are written ----------------------------

class _Form:
    """Writes a template as a list of pieces: bytes constants, ``_Look`` with the encoded
    value function, and ``(code, constant before)`` for the dynamic values."""

    def value(self, v: Any) -> bytes:
        raise NotImplementedError

    def dyn(self, name: str) -> tuple[bytes, str, bytes]:
        """(constant before, Python expression, constant after) for a dynamic value."""
        raise NotImplementedError

    def walk(self, node: Any, out: list[Any]) -> None:
        raise NotImplementedError

    def leaf(self, node: Any, out: list[Any]) -> None:
        if isinstance(node, _Look):
            out.append(_Look(node.expr, node.size, lambda i, f=node.value: self.value(f(i))))
        elif isinstance(node, _Dyn):
            before, code, after = self.dyn(node.name)
            out += [before, _Dyn(code), after]
        else:
            out.append(self.value(node))


class _Msgpack(_Form):
    def value(self, v: Any) -> bytes:
        return msgpack.packb(v, use_bin_type=True)

    def dyn(self, name: str) -> tuple[bytes, str, bytes]:
        if name == "r":
            return b"\xc4\x1a", "r", b""  # bin 8 of 26 bytes
        return b"", f"P({name})", b""

    def walk(self, node: Any, out: list[Any]) -> None:
        if isinstance(node, dict):
            out.append(_map_header(len(node)))
            for k, v in node.items():
                out.append(self.value(k))
                self.walk(v, out)
        elif isinstance(node, list):
            out.append(_array_header(len(node)))
            for v in node:
                self.walk(v, out)
        else:
            self.leaf(node, out)


def _map_header(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")


def _array_header(n: int) -> bytes:
    return bytes([0x90 | n]) if n < 16 else b"\xdc" + n.to_bytes(2, "big")


class _Json(_Form):
    def value(self, v: Any) -> bytes:
        return json_dumps(v)

    def dyn(self, name: str) -> tuple[bytes, str, bytes]:
        if name == "r":
            return b'"', "H(r)", b'"'
        return b"", f"b'%d' % {name}", b""

    def walk(self, node: Any, out: list[Any]) -> None:
        if isinstance(node, dict):
            out.append(b"{")
            for i, (k, v) in enumerate(node.items()):
                out.append((b"," if i else b"") + json_dumps(k) + b":")
                self.walk(v, out)
            out.append(b"}")
        elif isinstance(node, list):
            out.append(b"[")
            for i, v in enumerate(node):
                if i:
                    out.append(b",")
                self.walk(v, out)
            out.append(b"]")
        else:
            self.leaf(node, out)


class _Csv(_Form):
    """The flattened message (``export.flatten``): nested maps and lists as their leaves in
    order, booleans 0/1, the tripped breakers space separated, the packet in hex. No cell can
    hold a comma, quote or newline, so none is quoted."""

    def value(self, v: Any) -> bytes:
        if isinstance(v, bool):
            return b"1" if v else b"0"
        if isinstance(v, list):
            return " ".join(map(str, v)).encode()
        if isinstance(v, dict):
            return b",".join(self.value(x) for x in v.values())
        return str(v).encode()

    def dyn(self, name: str) -> tuple[bytes, str, bytes]:
        if name == "r":
            return b"", "H(r)", b""
        return b"", f"b'%d' % {name}", b""


def _flat(node: Any) -> list[Any]:
    items = node.values() if isinstance(node, dict) else node
    out: list[Any] = []
    for v in items:
        out += _flat(v) if isinstance(v, (dict, list)) else [v]
    return out


# -- compiling: pieces -> one function ----------------------------------------------------------

class _Tables(dict):  # type: ignore[type-arg]
    """A table too large to fill ahead: entries made on first use, at most ``LIMIT`` kept."""

    LIMIT = 4096

    def __init__(self, make: Callable[[int], bytes]) -> None:
        super().__init__()
        self.make = make

    def __missing__(self, index: int) -> bytes:
        value = self.make(index)
        if len(self) >= self.LIMIT:
            self.clear()
        self[index] = value
        return value


TABLE_MAX = 1 << 16  # larger lookups are filled on first use
COMPLETE_AFTER = 16  # a table filled as values turn up is filled whole after this many


def _filler(env: dict[str, Any], name: str, look: _Look) -> Callable[[int], None]:
    """Fill entry ``i`` of the table ``env[name]``; once ``COMPLETE_AFTER`` have been, fill
    the rest and put a tuple in its place (the fastest lookup)."""
    misses = 0

    def fill(i: int) -> None:
        nonlocal misses
        table = env[name]
        table[i] = look.value(i)
        misses += 1
        if misses >= COMPLETE_AFTER:
            env[name] = tuple(table[j] if j in table else look.value(j)
                              for j in range(look.size))

    return fill


def _parts(pieces: list[Any], suffix: bytes = b"") -> list[Any]:
    """Every constant folded into the lookup or dynamic piece that follows it, and adjacent
    lookups by the same expression made one table."""
    parts: list[Any] = []
    pending = b""
    for p in pieces:
        if isinstance(p, bytes):
            pending += p
        elif isinstance(p, _Look):
            parts.append(_Look(p.expr, p.size, lambda i, pre=pending, f=p.value: pre + f(i)))
            pending = b""
        else:
            if pending:
                parts.append(pending)
            parts.append(p)
            pending = b""
    pending += suffix
    if pending:
        parts.append(pending)
    merged: list[Any] = []
    for p in parts:
        last = merged[-1] if merged else None
        if (isinstance(p, _Look) and isinstance(last, _Look) and last.expr == p.expr):
            merged[-1] = _Look(p.expr, p.size,
                               lambda i, a=last.value, b=p.value: a(i) + b(i))
        else:
            merged.append(p)
    return merged


def _env() -> dict[str, Any]:
    # One packer for every integer: packb would build a Packer per call.
    return {"P": msgpack.Packer().pack, "H": hexlify}


def _items(parts: list[Any], env: dict[str, Any], tag: str = "", lazy: bool = False,
           fill: list[str] | None = None, names: dict[str, str] | None = None) -> list[str]:
    """The join's items as code, their constants and tables put in ``env`` (named after
    ``tag``); ``names``: expressions a local already holds."""
    names = names or {}
    items = []
    for n, p in enumerate(parts):
        if isinstance(p, bytes):
            env[f"C{tag}{n}"] = p
            items.append(f"C{tag}{n}")
        elif isinstance(p, _Look):
            table = f"T{tag}{n}"
            if p.size > TABLE_MAX:
                env[table] = _Tables(p.value)
            elif lazy:
                assert fill is not None
                env[table], env[f"F{tag}{n}"] = {}, _filler(env, table, p)
                fill.append(f"    if type({table}) is dict:\n        i = {p.expr}\n"
                            f"        if i not in {table}:\n            F{tag}{n}(i)\n")
            else:
                env[table] = tuple(p.value(i) for i in range(p.size))
            items.append(f"{table}[{names.get(p.expr, p.expr)}]")
        else:
            items.append(names.get(p.name, p.name))
    return items


def _join(items: list[str]) -> str:
    return f"b''.join(({', '.join(items)},))"


def _compile(pieces: list[Any], suffix: bytes = b"", lazy: bool = False) -> Encoder:
    """``lazy``: tables start empty and fill as values turn up, for a caller whose start-up
    counts (a short file's decode spent more on filling every table ahead than on its
    packets); a value's first packet raises KeyError on a plain dict, then fills."""
    env = _env()
    fill = ["def fill(r):\n"]
    join = _join(_items(_parts(pieces, suffix), env, lazy=lazy, fill=fill))
    if len(fill) > 1:
        src = (f"def encode(r, seq, t):\n    try:\n        return {join}\n"
               f"    except KeyError:\n        fill(r)\n        return {join}\n"
               + "".join(fill))
    else:
        src = f"def encode(r, seq, t):\n    return {join}\n"
    exec(src, env)
    return env["encode"]


@lru_cache(maxsize=64)
def msgpack_encoder(kind: str, battery_scale: float) -> Encoder:
    """``encode(raw, seq, rx_time_ns)``: ``decode_packet(raw, ...).to_msgpack()`` for a packet
    of ``kind`` (the caller has checked the kind)."""
    pieces: list[Any] = []
    _Msgpack().walk(_template(kind, battery_scale), pieces)
    return _compile(pieces)


def msgpack_prefix(kind: str) -> bytes:
    """What every frame of ``kind`` starts with, up to its ``seq``: the map header, the kind,
    the ``seq`` key (the constant the encoder's first piece holds)."""
    pieces: list[Any] = []
    _Msgpack().walk(_template(kind, 1.0), pieces)
    prefix = b""
    for p in pieces:  # constants up to the first dynamic value, seq
        if isinstance(p, _Dyn):
            break
        prefix += p
    return prefix


@lru_cache(maxsize=64)
def json_encoder(kind: str, battery_scale: float, newline: bool = False) -> Encoder:
    """``json_line(decode_packet(raw, ...))``, with a newline after it when asked."""
    pieces: list[Any] = []
    _Json().walk(_template(kind, battery_scale), pieces)
    return _compile(pieces, b"\n" if newline else b"", lazy=True)


@lru_cache(maxsize=64)
def csv_encoder(kind: str, battery_scale: float, end: bytes = b"") -> Encoder:
    """The CSV row (frame kind first, then ``end``) of a packet of ``kind``."""
    leaves = _flat(_template(kind, battery_scale))
    form = _Csv()
    pieces: list[Any] = []
    for i, leaf in enumerate(leaves):
        if i:
            pieces.append(b",")
        form.leaf(leaf, pieces)
    return _compile(pieces, end, lazy=True)


_TEAM = next(f for f in FRAME_FIELDS["legacy"] if f.name == "team")


def _raw_pieces(kind: str) -> list[Any]:
    template = {"seq": _Dyn("seq"), "rx_time_ns": _Dyn("t"), "frame": kind,
                "team": _node(_TEAM, kind, 1.0), "raw": _Dyn("r")}
    pieces: list[Any] = []
    _Msgpack().walk(template, pieces)
    return pieces


@lru_cache(maxsize=8)
def raw_encoder(kind: str) -> Encoder:
    """``RawPacket(seq, rx_time_ns, kind, team, raw).to_msgpack()`` (``kind`` may be
    ``undefined``), the team read from the packet."""
    return _compile(_raw_pieces(kind))


PacketEncoder = Callable[[bytes, int, int], tuple[int, str, bytes, bytes]]


@lru_cache(maxsize=64)
def packet_encoder(kind: str, battery_scale: float) -> PacketEncoder:
    """``encode(raw, seq, rx_time_ns) -> (team, kind, frame, raw message)``: the team, and
    what ``msgpack_encoder`` and ``raw_encoder`` make, in one call that packs ``seq``, the
    time and the team's index once for both messages (the gateway's live path, where every
    line a packet runs after a wake-up is time)."""
    frame: list[Any] = []
    _Msgpack().walk(_template(kind, battery_scale), frame)
    frame_parts, raw_parts = _parts(frame), _parts(_raw_pieces(kind))
    # What both messages read goes to a local, computed once.
    names = {"P(seq)": "s", "P(t)": "u", _TEAM.index: "m"}
    env = _env()
    body = (f"    s = P(seq)\n    u = P(t)\n    m = {_TEAM.index}\n"
            f"    return (m, K, {_join(_items(frame_parts, env, 'a', names=names))}, "
            f"{_join(_items(raw_parts, env, 'b', names=names))})\n")
    # The packet's bytes unpacked into locals once: cheaper, after a wake-up, than indexing
    # the packet for every field.
    body = re.sub(r"\br\[(\d+)\]", r"b\1", body)
    unpack = ", ".join(f"b{i}" for i in range(PACKET_SIZE))
    src = f"def encode(r, seq, t):\n    {unpack} = r\n{body}"
    env["K"] = kind
    exec(src, env)
    return env["encode"]  # type: ignore[no-any-return]


KINDS = ("oi", "legacy", "extended", "status")


def json_lines(battery_scale: float) -> Callable[[str, bytes, int, int], bytes]:
    """A ``StreamDecoder`` builder that makes each packet its JSON line, newline included."""
    encoders = {k: json_encoder(k, battery_scale, True) for k in KINDS}

    def build(kind: str, raw: bytes, seq: int, rx_time_ns: int) -> bytes:
        return encoders[kind](raw, seq, rx_time_ns)

    return build


class Packet(NamedTuple):
    """An accepted packet with what every wire form needs and nothing decoded: what
    ``packets`` makes for writers that take their cells from the tables above. Its fields are
    named as a frame's, so such a writer takes either."""

    FRAME: str  # the frame kind
    team: int
    seq: int
    rx_time_ns: int
    raw: bytes


def packets(kind: str, raw: bytes, seq: int, rx_time_ns: int) -> Packet:
    """A ``StreamDecoder`` builder that makes each packet a ``Packet``."""
    return _new_tuple(Packet, (kind, team_of(raw), seq, rx_time_ns, raw))


_new_tuple = tuple.__new__
