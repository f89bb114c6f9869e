"""Offline output formats beyond JSON lines (which ``ifi_client.tools.decode`` writes): CSV
(one file per frame type, and AdvantageScope's table), WPILOG and MCAP, each written so the
viewer teams open it with reads it as its own exports (checked in ``tests/test_viewers.py``
against re-implementations of AdvantageScope's and Lichtblick's readers).

WPILOG and MCAP need optional packages (``pip install '.[wpilog,mcap]'`` from a checkout),
imported only when asked for. With a team map, every format carries the named values beside
the raw fields, never instead of them; the map's labels and units are cleaned first
(``clean_map``), as every place that shows them does.

Every file is written under a temporary name beside it and renamed at ``close()``;
``discard()`` (an error, Ctrl-C) removes it, so no half-written file is ever left under the
name asked for.
"""

from __future__ import annotations

import csv
import importlib
import io
import json
import math
import os
import re
import secrets
import shutil
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from ifi_client.protocol import wire
from ifi_client.protocol.fields import (
    BOOLEAN,
    DOUBLE,
    FIELDS,
    INT,
    INT_ARRAY,
    RAW,
    UNITS,
    named_type,
    values,
)
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.messages import Frame, json_dict, json_line
from ifi_client.protocol.names import TeamMap
from ifi_client.protocol.packet import decode_packet
from ifi_client.simulator import PACKET_PERIOD_S
from ifi_client.tools.foxglove import (
    NamedMessages,
    channel_messages,
    channel_schemas,
    clean_map,
    named_scalar,
    named_schema,
    schema_name,
)

#: The repository's schemas (``ifi_client/tools/foxglove_schemas.json`` is made from them).
SCHEMAS = Path(__file__).resolve().parent.parent / "schemas"


class ExportError(Exception):
    """An export that cannot run (an optional package missing); one line for the user."""


def _need(module: str, extra: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExportError(f"this format needs the {extra!r} extra; from the checkout: "
                          f"pip install '.[{extra}]'") from None


class _Output:
    """A file written under a temporary name in its folder, renamed over ``path`` by
    ``commit`` or removed by ``discard``."""

    def __init__(self, path: str) -> None:
        self.path = path
        folder, name = os.path.split(os.path.abspath(path))
        self.temp = os.path.join(folder, f".{name}.{secrets.token_hex(4)}.partial")
        try:  # O_EXCL: never through a planted name; mode 0o666 less the umask, as open()
            os.close(os.open(self.temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except OSError as e:
            raise ExportError(f"cannot write {path}: {e.strerror}") from None

    def commit(self) -> None:
        os.replace(self.temp, self.path)

    def discard(self) -> None:
        try:
            os.unlink(self.temp)
        except OSError:
            pass


# -- spreadsheet safety --------------------------------------------------------------------------

_NUMBER = re.compile(r"-?[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)?")


def spreadsheet_safe(text: str) -> str:
    """A text cell a spreadsheet will not run: one that starts with ``=``, ``+``, ``-``,
    ``@``, a tab or a carriage return gets a leading ``'``, as the OWASP guidance on CSV
    injection says; a plain number (``-90.0``) is left as it is, being data to every
    spreadsheet."""
    if text and text[0] in "=+-@\t\r" and not _NUMBER.fullmatch(text):
        return "'" + text
    return text


def flatten(d: dict[str, Any]) -> dict[str, Any]:
    """Nested maps become ``parent_key`` columns, lists of numbers ``name1..nameN`` (PWMs,
    user bytes, ports), and the list of tripped breakers one space-separated column."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        if key == "ports":
            for i, port in enumerate(value, 1):
                for k, v in port.items():
                    out[f"port{i}_{k}"] = int(v) if isinstance(v, bool) else v
        elif key == "breakers_tripped":
            out[key] = " ".join(str(b) for b in value)
        elif key == "user_bytes":
            for i, v in enumerate(value, 1):
                out[f"user_byte{i}"] = v
        elif key == "pwm":
            for i, v in enumerate(value, 1):
                out[f"pwm{i}"] = v
        elif isinstance(value, dict):
            for k, v in value.items():
                out[f"{key}_{k}"] = int(v) if isinstance(v, bool) else v
        elif isinstance(value, bool):
            out[key] = int(value)
        else:
            out[key] = value
    return out


def csv_cells(frame: Frame, team_map: TeamMap | None = None) -> list[Any]:
    """One CSV row's cells the plain way, the flattened message then the named values: the
    reference the table-driven rows (``wire.csv_encoder``) are held to."""
    row = list(flatten(json_dict(frame)).values())
    if team_map is not None:
        row += [_safe_cell(named_scalar(e, v)) for e, v in team_map.pairs(frame)]
    return row


def _safe_cell(v: Any) -> Any:
    return spreadsheet_safe(v) if isinstance(v, str) else v


def full_frame(frame: Frame | wire.Packet, battery_scale: float) -> Frame:
    """The typed frame of a ``wire.Packet`` (a frame stays as it is)."""
    if isinstance(frame, Frame):
        return frame
    full = decode_packet(frame.raw, frame.FRAME == "oi", frame.seq, frame.rx_time_ns,
                         battery_scale)
    assert full is not None  # a Packet is made only for defined frame types
    return full


def _csv_line(cells: list[Any], terminator: str = "") -> bytes:
    out = io.StringIO()
    csv.writer(out, lineterminator=terminator).writerow(cells)
    return out.getvalue().encode()


class CsvFiles:
    """One CSV file per frame type, opened on first use: ``<prefix>-<frame>.csv``. With a
    map, the frame's named values follow its fields, as ``named/<group>/<name>`` columns,
    labels made spreadsheet-safe. Rows come from ``wire``'s tables; the first of each file is
    checked against ``csv_cells``."""

    def __init__(self, prefix: str, team_map: TeamMap | None = None,
                 battery_scale: float = DEFAULT_BATTERY_SCALE) -> None:
        self.prefix = prefix
        self.team_map = clean_map(team_map) if team_map is not None else None
        self.battery_scale = battery_scale
        self._files: dict[str, tuple[BinaryIO, wire.Encoder, _Output]] = {}
        self._named_cells: dict[int, bytes] = {}

    @property
    def paths(self) -> list[str]:
        return [out.path for _, _, out in self._files.values()]

    def write(self, frame: Frame | wire.Packet) -> None:
        """A frame, or (no map: the named values need the frame) a ``wire.Packet``."""
        entry = self._files.get(frame.FRAME)
        if entry is None:
            entry = self._open(frame)
        fh, encode, _ = entry
        fh.write(encode(frame.raw, frame.seq, frame.rx_time_ns) if self.team_map is None
                 else self._line(frame, encode))

    def _line(self, frame: Frame | wire.Packet, encode: wire.Encoder) -> bytes:
        """The row, line ending included (without a map the encoder writes it)."""
        line = encode(frame.raw, frame.seq, frame.rx_time_ns)
        if self.team_map is None:
            return line
        parts = [line]
        cells = self._named_cells
        for e, v in self.team_map.pairs(frame):  # type: ignore[arg-type]
            # The map keeps each NamedValue it made, so its id names it for good.
            text = cells.get(id(v))
            if text is None:
                text = cells[id(v)] = b"," + _csv_line([_safe_cell(named_scalar(e, v))])
            parts.append(text)
        parts.append(b"\r\n")
        return b"".join(parts)

    def _open(self, frame: Frame | wire.Packet) -> tuple[BinaryIO, wire.Encoder, _Output]:
        frame = full_frame(frame, self.battery_scale)
        header = list(flatten(json_dict(frame)))
        if self.team_map is not None:
            header += [f"named/{e.key}" for e, _ in self.team_map.pairs(frame)]
        encode = wire.csv_encoder(frame.FRAME, self.battery_scale,
                                  end=b"\r\n" if self.team_map is None else b"")
        want = _csv_line(csv_cells(frame, self.team_map), "\r\n")
        if self._line(frame, encode) != want:
            raise ExportError(f"{frame.FRAME}: the CSV row does not match the message (is the "
                              f"battery scale the one it was decoded with?)")
        out = _Output(f"{self.prefix}-{frame.FRAME}.csv")
        fh = open(out.temp, "wb")
        fh.write(_csv_line(header, "\r\n"))
        entry = self._files[frame.FRAME] = (fh, encode, out)
        return entry

    def close(self) -> None:
        for fh, _, out in self._files.values():
            fh.close()
            out.commit()

    def discard(self) -> None:
        for fh, _, out in self._files.values():
            fh.close()
            out.discard()


# -- timelines ---------------------------------------------------------------------------------
#
# A frame's time is its receive time (``rx_time_ns``, ns since the Unix epoch). A raw capture
# has none (``rx_time_ns`` 0), so its packets are laid out at the controller's packet period:
# packet n (``seq`` n, from 0) at (n + 1) x 26.2 ms. The frames' own ``rx_time_ns`` fields stay
# as decoded (0).
#
# WPILOG and AdvantageScope's table count from the log's start, as WPILib's logs do: the start
# is one packet period before the first packet (so a raw capture's times are unchanged, and no
# record is at 0, which DataLogWriter reads as "now"); the wall clock goes in ``systemTime``,
# microseconds since the epoch, as WPILib's DataLogManager writes it. MCAP keeps epoch times.

PACKET_PERIOD_NS = round(PACKET_PERIOD_S * 1e9)
#: How often WPILOG's ``systemTime`` is written, in log time (DataLogManager: about 5 s).
SYSTEM_TIME_PERIOD_US = 5_000_000
SYSTEM_TIME_METADATA = json.dumps({"source": "ifi-gateway", "format": "time_t_us"},
                                  separators=(",", ":"))


def frame_time_ns(frame: Frame | wire.Packet) -> int:
    """When a frame happened, for a timeline: its receive time, or synthesized (above)."""
    return frame.rx_time_ns or (frame.seq + 1) * PACKET_PERIOD_NS


def nt_name(prefix: str, team: int, path: str) -> str:
    """How AdvantageScope names a topic of ``ifi-nt4`` live (``NT:`` then the topic, as
    WPILib's DataLogManager logs NetworkTables): the WPILOG entry and table column of the same
    data, so one layout binds to both."""
    return f"NT:/{prefix}/{team}/{path}"


# DataLogWriter called from Python stalls for good once its buffers fill (seen with
# robotpy-wpiutil 2026.2: ~75,000 small records, about 1 MB, without a flush); flushing every
# 8192 records (at most ~60 bytes each) keeps well below that.
WPILOG_FLUSH_RECORDS = 8192

_WPILOG_TYPES = {INT: "int64", DOUBLE: "double", BOOLEAN: "boolean", RAW: "raw",
                 INT_ARRAY: "int64[]", "string": "string"}


class WpilogFile:
    """A WPILOG file for AdvantageScope, written with wpiutil's DataLogWriter: one entry per
    field, named as AdvantageScope names the ``ifi-nt4`` topic of the same field
    (``NT:/<prefix>/<team>/<frame>/<field>``, named values ``NT:/<prefix>/<team>/named/<key>``),
    plus ``.../<frame>/rx_time_us``, the receive time in µs (``rx_time_ns`` is above 2^53,
    where JavaScript readers lose its last digits); units in each entry's metadata (JSON);
    timestamps in µs from the log's start, the wall clock in ``systemTime``. A field is
    written at its first frame and then whenever its value changes (a WPILOG value holds until
    the next record); a named value likewise, whichever frame kinds carry it; ``seq`` changes
    with every packet, so each packet leaves at least one record."""

    def __init__(self, path: str, team_map: TeamMap | None = None, prefix: str = "ifi") -> None:
        wpiutil = _need("wpiutil", "wpilog")
        self.team_map = clean_map(team_map) if team_map is not None else None
        header: dict[str, Any] = {"writer": "ifi-gateway decode"}
        if self.team_map is not None:
            header["map"] = self.team_map.doc
        self.path = path
        self._out = _Output(path)
        try:
            self.log = wpiutil.DataLogWriter(self._out.temp, json.dumps(header))
        except Exception as e:  # wpiutil raises its own OSError-like types
            self._out.discard()
            raise ExportError(f"cannot write {path}: {e}") from None
        self.prefix = prefix
        self.records = 0
        self._flushed = 0
        self._start_ns: int | None = None
        self._system_id: int | None = None
        self._system_last = -SYSTEM_TIME_PERIOD_US
        # (team, kind) -> [append functions, entry ids, last values]
        self._blocks: dict[tuple[int, str], list[Any]] = {}
        # (team, key) -> [append function, entry id, last value]
        self._named: dict[tuple[int, str], list[Any]] = {}

    def _appender(self, nt_type: str) -> Callable[[int, Any, int], None]:
        log = self.log
        return {INT: log.appendInteger, DOUBLE: log.appendDouble, BOOLEAN: log.appendBoolean,
                RAW: log.appendRaw, INT_ARRAY: log.appendIntegerArray,
                "string": log.appendString}[nt_type]

    def _start(self, name: str, nt_type: str, meta: dict[str, str], t_us: int) -> int:
        return self.log.start(name, _WPILOG_TYPES[nt_type], json.dumps(meta) if meta else "",
                              t_us)

    def log_time_us(self, frame: Frame) -> int:
        """The frame's WPILOG timestamp: µs from the log's start, never 0."""
        t = frame_time_ns(frame)
        if self._start_ns is None:
            self._start_ns = t - PACKET_PERIOD_NS
        return max(1, (t - self._start_ns) // 1000)

    def write(self, frame: Frame) -> None:
        t_us = self.log_time_us(frame)
        if frame.rx_time_ns and t_us - self._system_last >= SYSTEM_TIME_PERIOD_US:
            if self._system_id is None:
                self._system_id = self.log.start("systemTime", "int64", SYSTEM_TIME_METADATA,
                                                 t_us)
            self.log.appendInteger(self._system_id, frame.rx_time_ns // 1000, t_us)
            self._system_last = t_us
            self.records += 1
        kind = frame.FRAME
        key = (frame.team, kind)
        block = self._blocks.get(key)
        if block is None:
            fields = [*FIELDS[kind], ("rx_time_us", INT)]
            units = {**UNITS, "rx_time_us": "us"}
            block = self._blocks[key] = [
                [self._appender(t) for _, t in fields],
                [self._start(nt_name(self.prefix, frame.team, f"{kind}/{p}"), t,
                             {"unit": units[p]} if p in units else {}, t_us)
                 for p, t in fields],
                None]
        appends, ids, last = block
        vals = (*values(frame), frame.rx_time_ns // 1000)
        if last is None:
            for i, v in enumerate(vals):
                appends[i](ids[i], v, t_us)
            self.records += len(vals)
        else:
            for i, v in enumerate(vals):
                if v != last[i]:
                    appends[i](ids[i], v, t_us)
                    self.records += 1
        block[2] = vals
        if self.team_map is not None:
            self._write_named(frame, t_us)
        if self.records - self._flushed >= WPILOG_FLUSH_RECORDS:
            self.log.flush()
            self._flushed = self.records

    def _write_named(self, frame: Frame, t_us: int) -> None:
        assert self.team_map is not None
        named = self._named
        for e, v in self.team_map.pairs(frame):
            value = named_scalar(e, v)
            slot = named.get((frame.team, e.key))
            if slot is None:
                typ = named_type(e)
                meta = {"unit": e.unit, "source": e.source} if e.unit else {"source": e.source}
                slot = named[(frame.team, e.key)] = [
                    self._appender(typ),
                    self._start(nt_name(self.prefix, frame.team, f"named/{e.key}"), typ, meta,
                                t_us),
                    None]
            elif slot[2] == value and type(slot[2]) is type(value):
                continue
            slot[0](slot[1], value, t_us)
            slot[2] = value
            self.records += 1

    def close(self) -> None:
        self.log.flush()
        self.log.stop()
        self._out.commit()

    def discard(self) -> None:
        self.log.stop()
        self._out.discard()

    @property
    def paths(self) -> list[str]:
        return [self.path]


def mcap_schema(kind: str, team_map: TeamMap | None = None) -> dict[str, Any]:
    """The JSON Schema of a channel kind as MCAP and ``ifi-foxglove`` carry it: explicit
    (every property typed, no ``$ref``), made from ``schemas/messages/``; ``named`` from the
    map."""
    if kind == "named":
        assert team_map is not None
        return named_schema(team_map)
    return channel_schemas()[kind]


class McapFile:
    """An MCAP file for Foxglove, Lichtblick and PlotJuggler, with the channels of
    ``ifi-foxglove``: one per key expression (``<prefix>/<team>/<frame>`` and
    ``<prefix>/<team>/raw``, and ``<prefix>/<team>/named`` with a map), JSON messages exactly
    as ``decode`` writes them (named values as typed leaves), each channel's explicit JSON
    Schema (``mcap_schema``), ``log_time`` and ``publish_time`` from ``frame_time_ns``,
    ``sequence`` the packet's ``seq``, and the map as metadata ``ifi-map``."""

    def __init__(self, path: str, team_map: TeamMap | None = None, prefix: str = "ifi") -> None:
        writer_mod = _need("mcap.writer", "mcap")
        self.path = path
        self._out = _Output(path)
        self._fh = open(self._out.temp, "wb")
        self.w = writer_mod.Writer(self._fh)
        self.w.start(profile="", library="ifi-gateway")
        self.team_map = clean_map(team_map) if team_map is not None else None
        self._named = NamedMessages(self.team_map) if self.team_map is not None else None
        self.prefix = prefix
        self.messages = 0
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        if self.team_map is not None:
            self.w.add_metadata("ifi-map", {"map": json.dumps(self.team_map.doc)})

    def _channel(self, topic: str, kind: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(kind)
            if sid is None:
                sid = self._schemas[kind] = self.w.register_schema(
                    name=schema_name(kind), encoding="jsonschema",
                    data=json.dumps(mcap_schema(kind, self.team_map)).encode())
            cid = self._channels[topic] = self.w.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
        return cid

    def write(self, frame: Frame) -> None:
        t = frame_time_ns(frame)
        seq = frame.seq & 0xFFFFFFFF
        add = self.w.add_message
        for topic, kind, data in channel_messages(frame, self.prefix, self._named):
            add(self._channel(topic, kind), log_time=t, data=data, publish_time=t,
                sequence=seq)
            self.messages += 1

    def close(self) -> None:
        self.w.finish()
        self._fh.close()
        self._out.commit()

    def discard(self) -> None:
        self._fh.close()
        self._out.discard()

    @property
    def paths(self) -> list[str]:
        return [self.path]


# -- AdvantageScope's CSV table ----------------------------------------------------------------
#
# AdvantageScope's CSV import (src/hub/dataSources/csv/CSVDecoder.ts) splits the file on "\n"
# and each row on "," with no quoting, takes ``Timestamp`` as seconds, and reads every other
# cell as its own CSV export writes values (getLogValueText): "(empty)" or dashed hex
# ("ff-ff-00") for raw bytes, "[a; b]" for arrays (items JSON), anything else JSON ("null" for
# no value, strings quoted). A cell it cannot read fails the whole import, and a column whose
# type changes keeps only its first type. So no cell here holds a comma, quote or newline:
# strings are JSON with those characters, and a leading ``=``, ``+``, ``-`` or ``@`` (which a
# spreadsheet would run), written as ``\uXXXX`` escapes, which JSON reads back unchanged.

_JSON_ESCAPE = set(',"\\') | {chr(c) for c in range(0x20)} | {"\x7f"}


def json_text_cell(text: str) -> str:
    """``text`` as a JSON string for a table cell (above)."""
    out = ['"']
    for i, c in enumerate(text):
        if c in _JSON_ESCAPE or (i == 0 and c in "=+-@"):
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    out.append('"')
    return "".join(out)


def _number_cell(v: float) -> str:
    return repr(v) if math.isfinite(v) else "null"


_CELL: dict[str, Callable[[Any], str]] = {
    INT: str,
    DOUBLE: _number_cell,
    BOOLEAN: lambda v: "true" if v else "false",
    RAW: lambda v: v.hex("-") if v else "(empty)",
    INT_ARRAY: lambda v: "[" + "; ".join(map(str, v)) + "]",
    "string": json_text_cell,
}


def table_cell(nt_type: str, value: Any) -> str:
    """One value as AdvantageScope's table cell for a column of ``nt_type``."""
    if value is None:
        return "null"
    return _CELL[nt_type](value)


class _TeamTable:
    """One team's table while it is written: rows go to a body file first (columns appear as
    frame kinds do), the header and the padding of early rows at the end."""

    def __init__(self, out: _Output, body: str) -> None:
        self.out = out
        self.body = body
        self.columns: list[str] = []
        self.widths: list[tuple[int, int]] = []  # (rows written before, columns) as it grew
        self.blocks: dict[str, tuple[int, tuple[Callable[[Any], str], ...]]] = {}
        self.cells: list[bytes] = []  # each block's latest row segment
        self.named_slots: dict[str, list[int]] = {}
        self.named_index: dict[str, int] = {}
        self.rows = 0

    def block(self, names: list[str]) -> int:
        i = len(self.cells)
        self.columns.extend(names)
        self.widths.append((self.rows, len(self.columns)))
        self.cells.append(b",".join([b"null"] * len(names)))
        return i


class AdvantageScopeCsv:
    """AdvantageScope's CSV table layout, one table per team (so its size is linear in the
    input however often the team changes): the first team's in ``path``, each other team's in
    ``<path stem>-<team>.csv``. ``Timestamp`` (seconds from the log's start) first, then
    ``systemTime`` (µs since the epoch, when there are receive times), then one column per
    field, named as AdvantageScope names the ``ifi-nt4`` topic (``NT:/ifi/<team>/<frame>/
    <field>``, and ``.../rx_time_us``), and one per named value (``NT:/ifi/<team>/named/
    <key>``); one row per packet, every column holding its field's latest value
    (AdvantageScope's own export of all changes), ``null`` before a field's first packet.
    Cells as AdvantageScope's export writes them (see above)."""

    #: Team bodies kept open at once (a capture may hold every team).
    OPEN_FILES = 32

    def __init__(self, path: str, team_map: TeamMap | None = None, prefix: str = "ifi",
                 battery_scale: float = DEFAULT_BATTERY_SCALE) -> None:
        self.path = path
        self.team_map = clean_map(team_map) if team_map is not None else None
        self.prefix = prefix
        self.battery_scale = battery_scale
        self.rows = 0
        self._tables: dict[int, _TeamTable] = {}
        self._open: OrderedDict[int, BinaryIO] = OrderedDict()
        self._start_ns: int | None = None
        self._wall_clock = False
        self._texts: dict[int, bytes] = {}

    def table_path(self, team: int, first: bool) -> str:
        if first:
            return self.path
        stem, ext = os.path.splitext(self.path)
        return f"{stem}-{team}{ext or '.csv'}"

    def _table(self, team: int) -> _TeamTable:
        table = self._tables.get(team)
        if table is None:
            out = _Output(self.table_path(team, not self._tables))
            table = self._tables[team] = _TeamTable(out, out.temp + ".body")
            if self._wall_clock:
                table.block(["systemTime"])
        return table

    def _body(self, team: int, table: _TeamTable) -> BinaryIO:
        fh = self._open.get(team)
        if fh is not None:
            self._open.move_to_end(team)
            return fh
        if len(self._open) >= self.OPEN_FILES:
            self._open.popitem(last=False)[1].close()
        fh = self._open[team] = open(table.body, "ab")
        return fh

    def write(self, frame: Frame | wire.Packet) -> None:
        """A frame, or a ``wire.Packet`` (decoded here)."""
        frame = full_frame(frame, self.battery_scale)
        t = frame_time_ns(frame)
        if self._start_ns is None:
            self._start_ns = t - PACKET_PERIOD_NS
            self._wall_clock = frame.rx_time_ns != 0
        table = self._table(frame.team)
        kind = frame.FRAME
        entry = table.blocks.get(kind)
        if entry is None:
            fields = [*FIELDS[kind], ("rx_time_us", INT)]
            index = table.block([nt_name(self.prefix, frame.team, f"{kind}/{p}")
                                 for p, _ in fields])
            entry = table.blocks[kind] = (index, tuple(_CELL[t] for _, t in fields))
        i, cells_of = entry
        cells = table.cells
        vals = (*values(frame), frame.rx_time_ns // 1000)
        cells[i] = ",".join([f(v) for f, v in zip(cells_of, vals)]).encode()
        if self._wall_clock:
            cells[0] = b"%d" % (frame.rx_time_ns // 1000) if frame.rx_time_ns else b"null"
        if self.team_map is not None:
            self._named(frame, table)
        rel = max(0, t - self._start_ns)
        self._body(frame.team, table).write(
            b"%d.%06d,%s\n" % (rel // 1_000_000_000, rel % 1_000_000_000 // 1000,
                                b",".join(cells)))
        table.rows += 1
        self.rows += 1

    def _named(self, frame: Frame, table: _TeamTable) -> None:
        assert self.team_map is not None
        pairs = self.team_map.pairs(frame)
        slots = table.named_slots.get(frame.FRAME)
        if slots is None:
            # One column per named value, whichever frame kinds carry it (user byte 2 and
            # the relays are in all three RC frames).
            slots = []
            for e, _ in pairs:
                j = table.named_index.get(e.key)
                if j is None:
                    j = table.named_index[e.key] = table.block(
                        [nt_name(self.prefix, frame.team, f"named/{e.key}")])
                slots.append(j)
            table.named_slots[frame.FRAME] = slots
        texts = self._texts
        for j, (e, v) in zip(slots, pairs):
            # The map keeps each NamedValue it made, so its id names it for good.
            text = texts.get(id(v))
            if text is None:
                text = texts[id(v)] = table_cell(named_type(e), named_scalar(e, v)).encode()
            table.cells[j] = text

    def _finish(self, table: _TeamTable) -> None:
        with open(table.out.temp, "wb") as out, open(table.body, "rb") as body:
            out.write(",".join(["Timestamp", *table.columns]).encode() + b"\n")
            total = len(table.columns)
            # Rows written before the last block appeared lack its columns: pad them (a
            # handful at the start, as frame kinds first show up); copy the rest whole.
            for i, (first, have) in enumerate(table.widths[:-1]):
                for _ in range(table.widths[i + 1][0] - first):
                    line = body.readline()
                    out.write(line[:-1] + b",null" * (total - have) + b"\n")
            shutil.copyfileobj(body, out)

    def close(self) -> None:
        for fh in self._open.values():
            fh.close()
        self._open.clear()
        try:
            for table in self._tables.values():
                self._finish(table)
            for table in self._tables.values():
                table.out.commit()
        finally:
            self.discard()

    def discard(self) -> None:
        for fh in self._open.values():
            fh.close()
        self._open.clear()
        for table in self._tables.values():
            for name in (table.body, table.out.temp):
                try:
                    os.unlink(name)
                except OSError:
                    pass

    @property
    def paths(self) -> list[str]:
        return [t.out.path for t in self._tables.values()]


class JsonlNamed:
    """JSON lines as ``decode`` writes them, each frame with its named values added as
    ``"named": [...]`` (``NamedValue.to_dict``, the map's labels cleaned)."""

    def __init__(self, path: str | None, team_map: TeamMap | None) -> None:
        import sys

        self.team_map = clean_map(team_map) if team_map is not None else None
        self._file = _Output(path) if path else None
        self._out: BinaryIO = open(self._file.temp, "wb") if self._file else sys.stdout.buffer
        self.paths = [path] if path else []

    def write(self, frame: Frame) -> None:
        line = json_line(frame)
        if self.team_map is not None:
            line = line[:-1] + b',"named":' + self.team_map.named_json(frame) + b"}"
        self._out.write(line + b"\n")

    def close(self) -> None:
        if self._file is not None:
            self._out.close()
            self._file.commit()
        else:
            self._out.flush()

    def discard(self) -> None:
        if self._file is not None:
            self._out.close()
            self._file.discard()
        else:
            self._out.flush()
