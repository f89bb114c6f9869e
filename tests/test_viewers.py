"""Every export opened the way the viewers teams use open it, by re-implementations of their
readers' rules, each checked first against the cases in the viewer's own repository:

* AdvantageScope's CSV import (``src/hub/dataSources/csv/CSVDecoder.ts`` writing into its
  ``Log``): the file split on newlines and commas with no quoting, ``Timestamp`` in seconds,
  every cell read as AdvantageScope's export writes values (``getLogValueText``), a cell it
  cannot read failing the whole import, a column keeping its first type only.
* Lichtblick's ``parseJsonSchema`` (``packages/mcap-support/src/parseJsonSchema.ts``), which
  the app runs on every ``json`` channel: a channel whose schema has a property it cannot type
  is refused, with none of its messages shown.

Then the hostile inputs of the exports: formula labels, format characters, a capture whose
team changes every 12 packets, and a conversion stopped half-way.
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import SCHEMAS, VECTORS, slow_for
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

from gateway import cli, export
from ifi_client.protocol.layout import USER_BYTE2_OFFSET
from ifi_client.protocol.messages import Frame
from ifi_client.protocol.names import map_from_toml
from ifi_client.protocol.recording import RecordingWriter
from ifi_client.simulator import Simulator
from ifi_client.tools import foxglove
from ifi_client.tools.decode import decode_file

T0 = 1_765_000_000_000_000_000
PERIOD_NS = 26_200_000
ROBOT = json.loads((VECTORS / "map.json").read_text())["valid"][0]["toml"]
TEAM_MAP = map_from_toml(ROBOT)


# -- AdvantageScope's CSV import, re-implemented -------------------------------------------------

class Rejected(Exception):
    """What makes AdvantageScope's import fail, or drop a value."""


def js_json(text: str) -> Any:
    """JSON.parse: no NaN or Infinity, every number a double."""
    def no_constant(name: str) -> Any:
        raise ValueError(name)
    return json.loads(text, parse_int=float, parse_constant=no_constant)


class AdvantageScopeLog:
    """The part of AdvantageScope's ``Log`` a CSV import writes: a field's type is set by its
    first value; a value of another type later is refused (``typeWarning``) and counted here
    as a rejection."""

    def __init__(self) -> None:
        self.types: dict[str, str] = {}
        self.values: dict[str, list[tuple[float, Any]]] = {}

    def put(self, key: str, ts: float, typ: str, value: Any) -> None:
        have = self.types.setdefault(key, typ)
        if have != typ:
            raise Rejected(f"{key}: a {typ} value in a {have} field")
        self.values.setdefault(key, []).append((ts, value))

    def put_unknown(self, key: str, ts: float, value: Any) -> None:
        """putUnknownStruct(key, ts, value, allowRootWrite=true)."""
        if value is None:
            return
        if isinstance(value, bool):
            self.put(key, ts, "boolean", value)
        elif isinstance(value, float):
            self.put(key, ts, "number", value)
        elif isinstance(value, str):
            self.put(key, ts, "string", value)
        elif isinstance(value, list):
            existing = self.types.get(key)
            for item, typ in ((bool, "boolean[]"), (float, "number[]"), (str, "string[]")):
                if (all(type(v) is item for v in value) if value else existing == typ):
                    self.put(key, ts, typ, value)
                    self.put(key + "/length", ts, "number", float(len(value)))
                    return
            self.put(key + "/length", ts, "number", float(len(value)))
            for i, v in enumerate(value):
                self.put_unknown(f"{key}/{i}", ts, v)
        elif isinstance(value, dict):
            for k, v in value.items():
                self.put_unknown(f"{key}/{k}", ts, v)

    def at(self, key: str, ts: float) -> Any:
        """The field's value at ``ts`` (the latest at or before it), or None."""
        out = None
        for t, v in self.values.get(key, ()):
            if t <= ts:
                out = v
        return out


_RAW = re.compile(r"([0123456789abcdef]{2}-)+[0123456789abcdef]{2}(-\.\.\.)?")
_BYTE = re.compile(r"[0123456789abcdef]{2}")


def parse_entry(log: AdvantageScopeLog, ts: float, key: str, cell: str) -> None:
    """CSVDecoder.parseEntry."""
    if cell == "(empty)":
        log.put(key, ts, "raw", b"")
        return
    if _RAW.fullmatch(cell):
        parts = [p for p in cell.split("-") if p != "..."]
        log.put(key, ts, "raw", bytes(int(p, 16) for p in parts))
        return
    if cell.startswith("[") and cell.endswith("]"):
        items = cell[1:-1].split("; ")
        if items == [""]:
            items = []
        if items and items[-1] == "...":
            items.pop()
        try:
            parsed = [js_json(i) for i in items]
        except ValueError:
            pass
        else:
            log.put_unknown(key, ts, parsed)
            return
    try:
        value = js_json(cell)
    except ValueError:
        if _BYTE.fullmatch(cell):
            log.put(key, ts, "raw", bytes([int(cell, 16)]))
            return
        raise Rejected(f"{key} at {ts}: {cell[:40]!r} is not valid JSON") from None
    log.put_unknown(key, ts, value)


def advantagescope_csv(text: str) -> AdvantageScopeLog:
    """CSVDecoder.decode: the list layout (``Timestamp,Key,Value``) or the table layout."""
    log = AdvantageScopeLog()
    rows = text.split("\n")
    if rows[0] == "Timestamp,Key,Value":
        for row in rows[1:]:
            if row:
                cols = row.split(",")
                if len(cols) != 3:
                    raise Rejected(f"Invalid number of columns (expected 3): {len(cols)}")
                parse_entry(log, float(cols[0]), cols[1], cols[2])
    elif rows[0].startswith("Timestamp"):
        keys = rows[0].split(",")
        for row in rows[1:]:
            if not row:
                continue
            cols = row.split(",")
            if len(cols) != len(keys):
                raise Rejected(f"Invalid number of columns (expected {len(keys)}): "
                               f"{len(cols)}")
            ts = float(cols[0])
            for key, cell in zip(keys[1:], cols[1:]):
                parse_entry(log, ts, key, cell)
    else:
        raise Rejected(f"Could not recognize columns: {rows[0][:60]}")
    return log


# Cells as AdvantageScope's own export writes them (getLogValueText, then "," -> ";"), and
# the cells the issue saw the import fail on.
AS_CELLS = [
    ("null", None, None), ("(empty)", "raw", b""), ("ff-00-1a", "raw", b"\xff\x00\x1a"),
    ("ab", "raw", b"\xab"), ("true", "boolean", True), ("12.5", "number", 12.5),
    ("-3", "number", -3.0), ('"drive out"', "string", "drive out"),
    ("[1; 2; 28]", "number[]", [1.0, 2.0, 28.0]), ('["a"; "b"]', "string[]", ["a", "b"]),
]
AS_REJECTED = ["ffff0000000020140000", "idle", "", "1 2", "NaN"]


@pytest.mark.parametrize(("cell", "typ", "value"), AS_CELLS)
def test_the_csv_reader_reads_advantagescope_export_cells(cell: str, typ: str | None,
                                                          value: Any) -> None:
    log = advantagescope_csv(f"Timestamp,/a\n0.02,{cell}\n")
    if typ is None:
        assert "/a" not in log.types
    else:
        assert log.types["/a"] == typ and log.at("/a", 0.02) == value


@pytest.mark.parametrize("cell", AS_REJECTED)
def test_the_csv_reader_rejects_what_advantagescope_rejects(cell: str) -> None:
    with pytest.raises(Rejected):
        advantagescope_csv(f"Timestamp,/a\n0.02,{cell}\n")


def test_the_csv_reader_rejects_a_column_that_changes_type() -> None:
    with pytest.raises(Rejected):
        advantagescope_csv('Timestamp,/a\n0.02,1\n0.04,"one"\n')


# -- Lichtblick's parseJsonSchema, re-implemented ------------------------------------------------

class Unsupported(Exception):
    """A schema Lichtblick refuses: the channel is marked unsupported."""


def parse_json_schema(schema: dict[str, Any], name: str) -> dict[str, list[dict[str, Any]]]:
    """Message definitions from a JSON Schema, as Lichtblick makes them, or Unsupported."""
    datatypes: dict[str, list[dict[str, Any]]] = {}

    def integer(s: dict[str, Any]) -> str:
        lo = s.get("minimum", s.get("exclusiveMinimum"))
        return "uint32" if isinstance(lo, (int, float)) and lo >= 0 else "int32"

    def add(s: dict[str, Any], type_name: str, path: list[str]) -> None:
        if s.get("type") != "object":
            raise Unsupported(f'Expected "type": "object" for schema {type_name}, got '
                              f'{json.dumps(s.get("type"))}')
        fields: list[dict[str, Any]] = []
        for fname, fs in s.get("properties", {}).items():
            where = ".".join([*path, fname])
            if isinstance(fs.get("oneOf"), list):
                if not all(isinstance(a.get("const"), (int, float)) for a in fs["oneOf"]):
                    raise Unsupported(f"Unsupported type for {where}: oneOf alternatives "
                                      f"must have number values")
                fields += [{"name": a.get("title"), "type": "uint32", "isConstant": True,
                            "value": a["const"]} for a in fs["oneOf"]]
                fields.append({"name": fname, "type": "uint32"})
                continue
            t = fs.get("type")
            if t == "boolean":
                fields.append({"name": fname, "type": "bool"})
            elif t == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append({"name": fname, "type": "string"})
                elif enc == "base64":
                    fields.append({"name": fname, "type": "uint8", "isArray": True})
                else:
                    raise Unsupported(f"Unsupported contentEncoding {json.dumps(enc)} in "
                                      f"{where}")
            elif t == "number":
                fields.append({"name": fname, "type": "float64"})
            elif t == "integer":
                fields.append({"name": fname, "type": integer(fs)})
            elif t == "object":
                add(fs, f"{type_name}.{fname}", [*path, fname])
                fields.append({"name": fname, "type": f"{type_name}.{fname}",
                               "isComplex": True})
            elif t == "array":
                item = fs.get("items") or {}
                it = item.get("type")
                if it == "boolean":
                    fields.append({"name": fname, "type": "bool", "isArray": True})
                elif it == "string":
                    if item.get("contentEncoding") is not None:
                        raise Unsupported(f"Unsupported contentEncoding for array item "
                                          f"{where}")
                    fields.append({"name": fname, "type": "string", "isArray": True})
                elif it == "number":
                    fields.append({"name": fname, "type": "float64", "isArray": True})
                elif it == "integer":
                    fields.append({"name": fname, "type": integer(item), "isArray": True})
                elif it == "object":
                    add(item, f"{type_name}.{fname}", [*path, fname])
                    fields.append({"name": fname, "type": f"{type_name}.{fname}",
                                   "isComplex": True, "isArray": True})
                else:
                    raise Unsupported(f"Unsupported type {json.dumps(it)} for array item "
                                      f"{where}")
            else:
                raise Unsupported(f"Unsupported type {json.dumps(t)} for {where}")
        datatypes[type_name] = fields

    add(schema, name, [])
    return datatypes


def test_the_schema_parser_follows_lichtblicks_own_cases() -> None:
    # From packages/mcap-support/src/parseJsonSchema.test.ts.
    for bad, message in [({}, 'Expected "type": "object"'),
                         ({"type": "string"}, 'Expected "type": "object"'),
                         ({"type": "object", "properties": {"x": {"type": "null"}}},
                          'Unsupported type "null" for x'),
                         ({"type": "object", "properties": {
                             "x": {"type": "string", "contentEncoding": "X"}}},
                          'Unsupported contentEncoding "X"')]:
        with pytest.raises(Unsupported, match=message):
            parse_json_schema(bad, "X")
    got = parse_json_schema({"type": "object", "properties": {
        "str": {"type": "string"}, "bin": {"type": "string", "contentEncoding": "base64"},
        "num": {"type": "number"}, "int": {"type": "integer"},
        "uint": {"type": "integer", "minimum": 0}, "bool": {"type": "boolean"},
        "bar": {"type": "object", "properties": {"s": {"type": "string"}}}}}, "Foo")
    assert got == {"Foo.bar": [{"name": "s", "type": "string"}], "Foo": [
        {"name": "str", "type": "string"}, {"name": "bin", "type": "uint8", "isArray": True},
        {"name": "num", "type": "float64"}, {"name": "int", "type": "int32"},
        {"name": "uint", "type": "uint32"}, {"name": "bool", "type": "bool"},
        {"name": "bar", "type": "Foo.bar", "isComplex": True}]}
    assert parse_json_schema({"type": "object"}, "Any object") == {"Any object": []}


def test_the_repository_schemas_as_they_are_would_be_refused() -> None:
    """Why the channels carry rewritten schemas: the shared ones use $ref, allOf and
    typeless const/enum, which this parser (and so Lichtblick) refuses."""
    for kind in foxglove.SCHEMA_KINDS:
        doc = json.loads((SCHEMAS / "messages" / f"{kind}.json").read_text())
        with pytest.raises(Unsupported):
            parse_json_schema(doc, kind)


# -- the explicit schemas ------------------------------------------------------------------------

def _registry() -> Registry:
    paths = sorted((SCHEMAS / "messages").glob("*.json"))
    return Registry().with_resources(
        [(p.name, Resource.from_contents(json.loads(p.read_text()))) for p in paths])


@pytest.mark.e2e  # runs check-jsonschema
def test_check_jsonschema_resolves_the_schemas_without_the_network(tmp_path) -> None:
    """As the README says to run it: no --base-uri, no network. The schemas carry no $id,
    so each $ref is resolved beside the schema file."""
    import shutil
    import subprocess

    tool = shutil.which("check-jsonschema") or str(Path(sys.executable).with_name(
        "check-jsonschema"))
    if not Path(tool).exists():
        pytest.skip("check-jsonschema is not installed")
    for kind in ("status", "health"):
        case = json.loads((VECTORS / f"{kind}.json").read_text())["cases"][0]["message"]
        good, bad = tmp_path / f"{kind}.json", tmp_path / f"{kind}-bad.json"
        good.write_text(json.dumps(case))
        bad.write_text(json.dumps({**case, "not_a_field": 1}))
        schema = str(SCHEMAS / "messages" / f"{kind}.json")
        ok = subprocess.run([tool, "--schemafile", schema, str(good)], capture_output=True,
                            text=True, timeout=60, cwd=tmp_path)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        no = subprocess.run([tool, "--schemafile", schema, str(bad)], capture_output=True,
                            text=True, timeout=60, cwd=tmp_path)
        assert no.returncode == 1 and "not_a_field" in no.stdout, no.stdout + no.stderr


def test_the_shipped_channel_schemas_are_made_from_schemas() -> None:
    shipped = json.loads(foxglove.SCHEMAS_FILE.read_text())
    made = foxglove.generate_schemas(SCHEMAS)
    if shipped != made:
        pytest.fail(f"{foxglove.SCHEMAS_FILE.name} is out of date with schemas/messages/: "
                    "regenerate it with python -c 'import json, pathlib; from ifi_client.tools"
                    " import foxglove as f; f.SCHEMAS_FILE.write_text(json.dumps("
                    "f.generate_schemas(pathlib.Path(\"schemas\")), indent=1) + \"\\n\")'")


def _has_key(node: Any, key: str) -> bool:
    if isinstance(node, dict):
        return key in node or any(_has_key(v, key) for v in node.values())
    if isinstance(node, list):
        return any(_has_key(v, key) for v in node)
    return False


# One kind in the fast tier, every kind in the slow one.
@pytest.mark.parametrize("kind", slow_for(foxglove.SCHEMA_KINDS, set(foxglove.SCHEMA_KINDS)
                                          - {"status"}))
def test_explicit_schemas_accept_and_refuse_what_the_repository_schemas_do(kind: str) -> None:
    explicit = foxglove.channel_schemas()[kind]
    Draft202012Validator.check_schema(explicit)
    for word in ("$ref", "allOf", "$defs", "unevaluatedProperties"):
        assert not _has_key(explicit, word), word
    parse_json_schema(explicit, foxglove.schema_name(kind))
    original = Draft202012Validator(json.loads(
        (SCHEMAS / "messages" / f"{kind}.json").read_text()), registry=_registry())
    flat = Draft202012Validator(explicit)
    cases = json.loads((VECTORS / f"{kind}.json").read_text())["cases"]
    messages = [c["message"] for c in cases]
    assert messages
    # Each valid message, and each broken in one way: both schemas must agree every time.
    variants: list[Any] = []
    for m in messages:
        variants.append(m)
        for k, v in m.items():
            variants += [{**m, k: None}, {**m, k: "x" if not isinstance(v, str) else 7},
                         {kk: vv for kk, vv in m.items() if kk != k}]
        variants.append({**m, "extra": 1})
    for v in variants:
        assert original.is_valid(v) == flat.is_valid(v), v
    assert all(flat.is_valid(m) for m in messages)


def test_a_named_schema_types_every_entry() -> None:
    schema = foxglove.named_schema(TEAM_MAP)
    Draft202012Validator.check_schema(schema)
    types = parse_json_schema(schema, "ifi.named")
    assert {"name": "arm_angle", "type": "float64"} in types["ifi.named.named.arm"]
    assert {"name": "auto_step", "type": "string"} in types["ifi.named.named.auto"]
    assert {"name": "climb", "type": "bool"} in types["ifi.named.named"]


def test_an_ungrouped_name_that_is_a_group_goes_inside_it() -> None:
    m = map_from_toml('version = 1\n[user_byte1]\nname = "arm"\n'
                      '[user_byte3]\nname = "angle"\ngroup = "arm"\n'
                      '[user_byte4]\nname = "arm"\ngroup = "arm"\n')
    assert [p for _, p in foxglove.named_paths(m)] == [("arm", "arm"), ("arm", "angle"),
                                                      ("arm", "arm_")]
    parse_json_schema(foxglove.named_schema(m), "ifi.named")


# -- every export of a simulated RC and OI capture, opened as the viewers open it ---------------

@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("captures")
    sim = Simulator(source="rc", team=1234)
    w = RecordingWriter(d / "rc", name_prefix="rc")
    for i in range(400):
        w.write(T0 + i * PERIOD_NS, sim.packet(i))
    w.close()
    oi = Simulator(source="oi", team=1234)
    w = RecordingWriter(d / "oi", name_prefix="oi")
    for i in range(200):
        w.write(T0 + i * PERIOD_NS, oi.packet(i))
    w.close()
    (d / "robot.toml").write_text(ROBOT)
    return {"rc": d / "rc", "oi": d / "oi", "map": d / "robot.toml"}


def frames_of(path: Path) -> list[Frame]:
    out: list[Frame] = []
    decode_file(str(path), out.append)
    return out


def run_decode(*args: str) -> None:
    assert cli.main(["decode", *args, "-q"]) == 0


@pytest.mark.parametrize("source", ["rc", "oi"])
def test_advantagescope_opens_the_table(captures, tmp_path, source: str) -> None:
    stem = tmp_path / source
    run_decode(str(captures[source]), "--format", "csv", "--csv-layout", "table",
               "--map", str(captures["map"]), "-o", str(stem))
    text = (tmp_path / f"{source}-table.csv").read_text()
    log = advantagescope_csv(text)  # raises on any cell AdvantageScope would reject
    frames = frames_of(captures[source])
    start = frames[0].rx_time_ns - PERIOD_NS
    base = "NT:/ifi/1234/"
    expect_types = {"raw": "raw", "int": "number", "double": "number", "boolean": "boolean",
                    "int[]": "number[]"}
    from ifi_client.protocol.fields import FIELDS, values
    checked = 0
    for frame in frames[::7]:
        ts = (frame.rx_time_ns - start) / 1e9
        for (path, typ), value in zip(FIELDS[frame.FRAME], values(frame)):
            key = f"{base}{frame.FRAME}/{path}"
            got = log.at(key, ts + 1e-7)
            if typ == "int[]" and not value and key not in log.types:
                continue  # only empty arrays so far: AdvantageScope keeps just their length
            assert log.types[key] == expect_types[typ], key
            if typ in ("int", "double"):
                assert got == float(value) or (value > 2**53 and math.isclose(got, value))
            else:
                assert got == (list(map(float, value)) if typ == "int[]" else value), key
            checked += 1
        assert log.at(f"{base}{frame.FRAME}/rx_time_us", ts) == frame.rx_time_ns // 1000
        assert log.at("systemTime", ts) == frame.rx_time_ns // 1000
        for e, v in TEAM_MAP.pairs(frame):
            want = foxglove.named_scalar(e, v)
            got = log.at(f"{base}named/{e.key}", ts)
            assert got == (float(want) if not isinstance(want, (bool, str)) else want), e.key
    assert checked > 20 * len(frames[::7])
    rows = text.split("\n")
    assert rows[1].split(",")[0] == "0.026200"  # from the log's start, as the WPILOG


@pytest.mark.parametrize("source", ["rc", "oi"])
def test_lichtblick_shows_every_mcap_channel(captures, tmp_path, source: str) -> None:
    from mcap.reader import make_reader

    out = tmp_path / f"{source}.mcap"
    run_decode(str(captures[source]), "--format", "mcap", "--map", str(captures["map"]),
               "-o", str(out))
    seen: dict[str, int] = {}
    validators: dict[int, Draft202012Validator] = {}
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            parse_json_schema(json.loads(schema.data), schema.name)  # refused: raises
        for schema, channel, message in reader.iter_messages():
            v = validators.get(schema.id)
            if v is None:
                v = validators[schema.id] = Draft202012Validator(json.loads(schema.data))
            body = json.loads(message.data)
            assert v.is_valid(body), (channel.topic, next(v.iter_errors(body)).message)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    kinds = ["oi"] if source == "oi" else ["legacy", "extended", "status"]
    assert sorted(seen) == sorted(f"ifi/1234/{k}" for k in [*kinds, "raw", "named"])


def test_live_and_mcap_channels_have_one_schema_each() -> None:
    # ifi-foxglove and the MCAP export take their schemas from one place.
    for kind in foxglove.SCHEMA_KINDS:
        assert export.mcap_schema(kind) is foxglove.channel_schemas()[kind]
    assert export.mcap_schema("named", TEAM_MAP) == foxglove.named_schema(TEAM_MAP)


# -- hostile input -------------------------------------------------------------------------------

FORMULAS = {0: '=HYPERLINK("http://x","y")', 1: "@SUM(A1:A2)", 2: "+1+1", 3: "-2+3,\"q\""}
FORMAT_CHARS = {0: "ok\u202egnp.exe", 1: "zero\u200bwidth", 2: "line\u2028sep"}


def _labels_map(labels: dict[int, str], unit: str = "deg") -> str:
    body = ", ".join(f"{k} = {json.dumps(v)}" for k, v in labels.items())
    return (f'version = 1\n[user_byte2]\nname = "step"\ngroup = "auto"\nlabels = {{ {body} }}\n'
            f'[user_byte1]\nname = "arm"\nunit = {json.dumps(unit)}\n')


def _capture_with_values(tmp_path: Path, values_: list[int]) -> Path:
    """A recording whose user byte 2 runs through ``values_`` (one per packet)."""
    sim = Simulator(source="rc", team=1234)
    w = RecordingWriter(tmp_path / "rec", name_prefix="rec")
    for i, v in enumerate(values_):
        packet = bytearray(sim.packet(i))
        # User byte 2 sits at the same offset in all three RC frames.
        packet[USER_BYTE2_OFFSET] = v
        w.write(T0 + i * PERIOD_NS, bytes(packet))
    w.close()
    return tmp_path / "rec"


def _check_offset() -> None:
    from ifi_client.protocol.packet import decode_packet
    sim = Simulator(source="rc", team=1234)
    for i in range(3):
        p = bytearray(sim.packet(i))
        p[USER_BYTE2_OFFSET] = 3
        f = decode_packet(bytes(p), False, i, T0)
        assert f is not None
        got = f.user_bytes[1] if f.FRAME == "extended" else f.user_byte2  # type: ignore
        assert got == 3, "user byte 2 is not where the test puts it"


def test_formula_labels_are_data_in_every_csv(tmp_path) -> None:
    _check_offset()
    (tmp_path / "m.toml").write_text(_labels_map(FORMULAS))
    rec = _capture_with_values(tmp_path, [i % 4 for i in range(60)])
    stem = tmp_path / "out"
    run_decode(str(rec), "--format", "csv", "--map", str(tmp_path / "m.toml"), "-o", str(stem))
    for path in sorted(tmp_path.glob("out-*.csv")):
        with open(path, newline="") as fh:
            for row in csv.reader(fh):
                for cell in row:
                    # What a spreadsheet sees once it has undone the CSV quoting.
                    assert not (cell[:1] in ("=", "+", "-", "@", "\t", "\r")
                                and not re.fullmatch(r"-?[0-9.eE+-]+", cell)), (path, cell)
    status = list(csv.DictReader(open(f"{stem}-status.csv", newline="")))
    assert {r["named/auto/step"] for r in status} == {"'" + v for v in FORMULAS.values()}
    # AdvantageScope reads the labels back exactly.
    log = advantagescope_csv((tmp_path / "out-table.csv").read_text())
    got = {v for _, v in log.values["NT:/ifi/1234/named/auto/step"]}
    assert got == set(FORMULAS.values())


def test_format_characters_never_reach_an_export(tmp_path) -> None:
    _check_offset()
    (tmp_path / "m.toml").write_text(_labels_map(FORMAT_CHARS, unit="d\u200deg"))
    rec = _capture_with_values(tmp_path, [i % 3 for i in range(30)])
    m = str(tmp_path / "m.toml")
    run_decode(str(rec), "--format", "csv", "--map", m, "-o", str(tmp_path / "c"))
    run_decode(str(rec), "--format", "mcap", "--map", m, "-o", str(tmp_path / "c.mcap"))
    run_decode(str(rec), "--format", "wpilog", "--map", m, "-o", str(tmp_path / "c.wpilog"))
    run_decode(str(rec), "--map", m, "-o", str(tmp_path / "c.jsonl"))
    bad = re.compile("[\u202e\u200b\u2028\u200d]")
    outputs = sorted(p for p in tmp_path.iterdir() if p.name.startswith("c"))
    assert len(outputs) == 7
    for path in outputs:
        text = path.read_bytes().decode("utf-8", errors="replace")
        assert not bad.search(text), path.name
        assert "\\u202e" not in text.lower() and "\\u200b" not in text.lower(), path.name
    assert "ok\ufffdgnp.exe" in (tmp_path / "c-status.csv").read_text()


def _team_cycling(count: int, teams: int, every: int = 12) -> bytes:
    sims = [Simulator(source="rc", team=100 + t) for t in range(teams)]
    return b"".join(sims[(i // every) % teams].packet(i) for i in range(count))


def _export_sizes(tmp_path: Path, name: str, data: bytes) -> dict[str, int]:
    d = tmp_path / name
    d.mkdir()
    (d / "in.bin").write_bytes(data)
    (d / "m.toml").write_text(ROBOT)
    src, m = str(d / "in.bin"), str(d / "m.toml")
    run_decode(src, "--format", "csv", "--map", m, "-o", str(d / "o"))
    run_decode(src, "--format", "wpilog", "--map", m, "-o", str(d / "o.wpilog"))
    run_decode(src, "--format", "mcap", "--map", m, "-o", str(d / "o.mcap"))
    sizes = {"table": sum(p.stat().st_size for p in d.glob("o-table*.csv")),
             "frames": sum(p.stat().st_size for p in d.glob("o-*.csv")
                           if "table" not in p.name),
             "wpilog": (d / "o.wpilog").stat().st_size, "mcap": (d / "o.mcap").stat().st_size}
    return sizes


@pytest.mark.slow  # exports of a few thousand packets, four times
def test_export_size_is_linear_whatever_the_teams_do(tmp_path) -> None:
    # Teams changing every 12 packets, from 200: 1,200 packets see 100 teams, 4,800 see all
    # 200 four times. Linear means four times the input, about four times the output (each
    # new team costs its entries, channels or header once, never a copy in every row); the
    # table that held every team's columns in every row grew 8 times here, and 6,300-fold
    # overall on a 125 kB capture.
    small = _export_sizes(tmp_path, "small", _team_cycling(1200, 200))
    large = _export_sizes(tmp_path, "large", _team_cycling(4800, 200))
    one = _export_sizes(tmp_path, "one", _team_cycling(4800, 1))
    for fmt in small:
        assert large[fmt] < 4.5 * small[fmt], (fmt, small[fmt], large[fmt])
        assert large[fmt] < 6 * one[fmt], (fmt, one[fmt], large[fmt])
    tables = sorted(p.name for p in (tmp_path / "large").glob("o-table*.csv"))
    assert len(tables) == 200 and "o-table.csv" in tables and "o-table-101.csv" in tables
    log = advantagescope_csv((tmp_path / "large" / "o-table-150.csv").read_text())
    assert {k.split("/")[2] for k in log.types if k.startswith("NT:")} == {"150"}


@pytest.mark.parametrize("fmt", ["csv", "wpilog", "mcap", "jsonl"])
@pytest.mark.parametrize("stop", [KeyboardInterrupt, OSError])
def test_a_stopped_conversion_leaves_no_file(tmp_path, monkeypatch, capsys, fmt: str,
                                             stop: type[BaseException]) -> None:
    capture = tmp_path / "in.bin"
    capture.write_bytes(Simulator(source="rc", team=1234).stream(200))
    (tmp_path / "m.toml").write_text(ROBOT)
    real = cli.decode_file

    def decode_then_stop(path: str, write: Any, *args: Any, **kwargs: Any) -> Any:
        n = [0]

        def counted(frame: Any) -> None:
            write(frame)
            n[0] += 1
            if n[0] == 150:
                raise stop(28, "No space left on device", "out") if stop is OSError else stop()
        return real(path, counted, *args, **kwargs)

    monkeypatch.setattr(cli, "decode_file", decode_then_stop)
    out = tmp_path / "out"
    out.mkdir()
    target = out / ("o" if fmt == "csv" else f"o.{fmt}")
    code = cli.main(["decode", str(capture), "--format", fmt, "--map", str(tmp_path / "m.toml"),
                     "-o", str(target), "-q"]) if stop is OSError else None
    if stop is KeyboardInterrupt:
        from ifi_client.tools.args import run
        code = run("ifi-gateway", lambda: cli.cmd_decode(cli.build_parser().parse_args(
            ["decode", str(capture), "--format", fmt, "--map", str(tmp_path / "m.toml"),
             "-o", str(target), "-q"])))
        assert code == 130
        assert "no file written" in capsys.readouterr().err
    else:
        assert code == 2
    assert list(out.iterdir()) == []  # neither the file nor a temporary one
