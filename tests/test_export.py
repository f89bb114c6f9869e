"""``ifi-gateway decode --format wpilog | mcap | csv``: every file read back with a reader
nobody here wrote (wpiutil's DataLogReader, mcap's reader, the csv module) and compared value
by value with the frames the decoder makes of the same input, walked independently through
each frame's JSON form. What the viewers themselves accept (AdvantageScope's CSV import,
Lichtblick's schema parser) is in test_viewers.py."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path
from typing import Any

import pytest
from conftest import VECTORS
from jsonschema import Draft202012Validator

from gateway import cli, export
from ifi_client.protocol.messages import Frame, json_dict
from ifi_client.protocol.names import TeamMap, map_from_toml
from ifi_client.protocol.recording import RecordingWriter
from ifi_client.simulator import Simulator
from ifi_client.tools.decode import decode_file

T0 = 1_765_000_000_000_000_000
PERIOD_NS = 26_200_000
ROBOT = json.loads((VECTORS / "map.json").read_text())["valid"][0]["toml"]
TEAM_MAP = map_from_toml(ROBOT)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """A recording folder (two files, receive times 26.2 ms apart) and a raw capture."""
    d = tmp_path_factory.mktemp("inputs")
    sim = Simulator(source="rc", team=1234)
    folder = d / "rec"
    for part in range(2):
        w = RecordingWriter(folder, name_prefix=f"part{part}")
        for i in range(part * 150, part * 150 + 150):
            w.write(T0 + i * PERIOD_NS, sim.packet(i))
        w.close()
    (d / "robot.toml").write_text(ROBOT)
    raw = d / "capture.bin"
    raw.write_bytes(sim.stream(90))
    return {"rec": folder, "raw": raw, "map": d / "robot.toml"}


def frames_of(path: Path) -> list[Frame]:
    out: list[Frame] = []
    decode_file(str(path), out.append)
    return out


def field_value(frame: Frame, path: str) -> Any:
    """A field by its path (``ports/1/x``, ``pwm/3``, ``leds/relay1_red``), from the JSON form."""
    d: Any = json_dict(frame)
    for part in path.split("/"):
        d = d[int(part) - 1] if isinstance(d, list) else d[part]
    if path == "raw":
        return bytes.fromhex(d)
    return d


def named_nested(team_map: TeamMap, frame: Frame) -> dict[str, Any]:
    """The ``named`` object of the MCAP/Foxglove named channel, built from the map's rule:
    ``group.name``, or ``name`` without a group (this map has no name that is also a
    group)."""
    out: dict[str, Any] = {}
    for key, value in named_scalar(team_map, frame).items():
        group, _, name = key.rpartition("/")
        (out.setdefault(group, {}) if group else out)[name] = value
    return out


def named_scalar(team_map: TeamMap, frame: Frame) -> dict[str, Any]:
    out = {}
    for e in team_map.entries_for(frame.FRAME):
        v = next(v for v in team_map.named(frame) if v.source == e.source)
        out[e.key] = (v.label if v.label is not None else str(v.raw)) if e.labels else v.value
    return out


def run_decode(*args: str) -> None:
    assert cli.main(["decode", *args, "-q"]) == 0


# -- WPILOG -------------------------------------------------------------------------------------

def read_wpilog(path: Path) -> tuple[dict[str, dict], dict[str, list[tuple[int, Any]]]]:
    from wpiutil.log import DataLogReader

    reader = DataLogReader(str(path))
    assert reader.isValid()
    starts: dict[int, Any] = {}
    info: dict[str, dict] = {}
    records: dict[str, list[tuple[int, Any]]] = {}
    getters = {"int64": "getInteger", "double": "getDouble", "boolean": "getBoolean",
               "raw": "getRaw", "int64[]": "getIntegerArray", "string": "getString"}
    for rec in reader:
        if rec.isControl():
            if rec.isStart():
                s = rec.getStartData()
                starts[s.entry] = s
                info[s.name] = {"type": s.type, "metadata": s.metadata}
                records[s.name] = []
            continue
        s = starts[rec.getEntry()]
        value = getattr(rec, getters[s.type])()
        if s.type == "raw":
            value = bytes(value)
        elif s.type == "int64[]":
            value = list(value)
        records[s.name].append((rec.getTimestamp(), value))
    return info, records


def check_wpilog(path: Path, frames: list[Frame], times_us: list[int],
                 kinds: tuple[str, ...] = ("legacy", "extended", "status")) -> None:
    info, records = read_wpilog(path)
    base = "NT:/ifi/1234/"
    if "status" in kinds:
        assert info[base + "status/main_battery_volts"] == {
            "type": "double", "metadata": json.dumps({"unit": "V"})}
        assert info[base + "legacy/leds/relay1_red"]["type"] == "boolean"
        assert info[base + "extended/raw"]["type"] == "raw"
        assert json.loads(info[base + "named/arm/arm_angle"]["metadata"]) == {
            "unit": "deg", "source": "user_byte1"}
        assert info[base + "named/auto/auto_step"]["type"] == "string"
    else:
        assert info[base + "oi/ports/1/trigger"]["type"] == "boolean"
        assert info[base + "named/driver/throttle"]["type"] == "double"
    assert not [n for n in info if not n.startswith(base) and n != "systemTime"]
    # Every value of every field at every packet: the latest record at that packet's time.
    by_name = {n: dict(r) for n, r in records.items()}
    current: dict[str, Any] = {}
    compared = 0
    for frame, t in zip(frames, times_us):
        fbase = f"{base}{frame.FRAME}/"
        for name, recs in by_name.items():
            if name.startswith(fbase) and t in recs:
                current[name] = recs[t]
        for name in [n for n in info if n.startswith(fbase)]:
            path_ = name[len(fbase):]
            if path_ == "rx_time_us":
                assert current[name] == frame.rx_time_ns // 1000
                continue
            want = field_value(frame, path_)
            if isinstance(want, bool) or not isinstance(want, (list, bytes)):
                assert current[name] == want, (name, frame.seq)
            else:
                assert current[name] == (list(want) if isinstance(want, list) else want), name
            compared += 1
        nbase = base + "named/"
        for key, want in named_scalar(TEAM_MAP, frame).items():
            name = nbase + key
            if t in by_name[name]:
                current[name] = by_name[name][t]
            assert current[name] == want, (name, frame.seq)
            compared += 1
    assert compared > 40 * len(frames)
    # seq changes with every packet: one record each, at the packet's time.
    seq_times = sorted(t for k in kinds for t, _ in records[f"{base}{k}/seq"])
    assert seq_times == sorted(times_us)
    # A named value is written when it changes, whichever frame kinds carry it.
    for name, recs in records.items():
        if name.startswith(base + "named/"):
            assert all(a[1] != b[1] for a, b in itertools.pairwise(recs)), name
    assert min(t for recs in records.values() for t, _ in recs) > 0


def log_times(frames: list[Frame]) -> list[int]:
    """WPILOG times: µs from one packet period before the first packet."""
    start = (frames[0].rx_time_ns or (frames[0].seq + 1) * PERIOD_NS) - PERIOD_NS
    return [((f.rx_time_ns or (f.seq + 1) * PERIOD_NS) - start) // 1000 for f in frames]


def test_wpilog_from_a_recording_folder(inputs, tmp_path) -> None:
    out = tmp_path / "rec.wpilog"
    run_decode(str(inputs["rec"]), "--format", "wpilog", "--map", str(inputs["map"]),
               "-o", str(out))
    frames = frames_of(inputs["rec"])
    assert len(frames) == 300
    times = log_times(frames)
    assert times[0] == PERIOD_NS // 1000
    check_wpilog(out, frames, times)
    # The wall clock as WPILib's DataLogManager writes it: an int64 "systemTime" entry of
    # µs since the epoch, every ~5 s of log time.
    info, records = read_wpilog(out)
    assert info["systemTime"] == {"type": "int64", "metadata": json.dumps(
        {"source": "ifi-gateway", "format": "time_t_us"}, separators=(",", ":"))}
    by_time = {t: f for f, t in zip(frames, times)}
    sys_time = records["systemTime"]
    assert sys_time[0] == (times[0], T0 // 1000)
    assert all(v == by_time[t].rx_time_ns // 1000 for t, v in sys_time)
    assert len(sys_time) == 2  # 300 packets at 26.2 ms: 7.9 s


def test_wpilog_from_a_raw_capture_has_packet_period_times(inputs, tmp_path) -> None:
    out = tmp_path / "raw.wpilog"
    run_decode(str(inputs["raw"]), "--format", "wpilog", "--map", str(inputs["map"]),
               "-o", str(out))
    frames = frames_of(inputs["raw"])
    assert frames and all(f.rx_time_ns == 0 for f in frames)
    check_wpilog(out, frames, [(f.seq + 1) * PERIOD_NS // 1000 for f in frames])
    info, _ = read_wpilog(out)
    assert "systemTime" not in info  # no receive times, no wall clock


def test_wpilog_of_the_oi_stream(tmp_path) -> None:
    capture = tmp_path / "oi.bin"
    capture.write_bytes(Simulator(source="oi", team=1234).stream(120))
    out = tmp_path / "oi.wpilog"
    run_decode(str(capture), "--format", "wpilog", "--map", str(_map_file(tmp_path)),
               "-o", str(out))
    frames = frames_of(capture)
    assert len(frames) >= 100 and {f.FRAME for f in frames} == {"oi"}
    check_wpilog(out, frames, [(f.seq + 1) * PERIOD_NS // 1000 for f in frames], ("oi",))


def _map_file(tmp_path: Path) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(ROBOT)
    return p


# -- MCAP ---------------------------------------------------------------------------------------

@pytest.mark.slow  # 900 messages through jsonschema; the OI stream's test below is the quick one
def test_mcap_every_message_valid_and_counted(inputs, tmp_path) -> None:
    from mcap.reader import make_reader

    out = tmp_path / "rec.mcap"
    run_decode(str(inputs["rec"]), "--format", "mcap", "--map", str(inputs["map"]),
               "-o", str(out))
    frames = frames_of(inputs["rec"])
    by_seq = {f.seq: f for f in frames}
    counts: dict[str, int] = {}
    validators: dict[int, Draft202012Validator] = {}
    with open(out, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                Draft202012Validator.check_schema(s)
                v = validators[schema.id] = Draft202012Validator(s)
            body = json.loads(message.data)
            errors = list(v.iter_errors(body))
            assert not errors, (channel.topic, errors[0].message)
            frame = by_seq[body["seq"]]
            assert message.log_time == message.publish_time == frame.rx_time_ns
            assert message.sequence == frame.seq
            kind = channel.topic.rsplit("/", 1)[1]
            if kind == "raw":
                assert body["raw"] == frame.raw.hex() and body["frame"] == frame.FRAME
            elif kind == "named":
                assert body["named"] == named_nested(TEAM_MAP, frame)
                assert body["frame"] == frame.FRAME
            else:
                assert body == json_dict(frame)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    per_kind = {k: sum(1 for f in frames if f.FRAME == k) for k in ("legacy", "extended",
                                                                    "status")}
    assert counts == {"ifi/1234/raw": 300, **{f"ifi/1234/{k}": n for k, n in per_kind.items()},
                      "ifi/1234/named": 300}
    assert json.loads(metadata["ifi-map"]["map"]) == TEAM_MAP.doc


# -- CSV ----------------------------------------------------------------------------------------

def test_per_frame_csv_files(inputs, tmp_path) -> None:
    stem = tmp_path / "rec"
    run_decode(str(inputs["rec"]), "--format", "csv", "--map", str(inputs["map"]),
               "-o", str(stem))
    frames = frames_of(inputs["rec"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "rec-extended.csv", "rec-legacy.csv", "rec-status.csv", "rec-table.csv"]
    with open(f"{stem}-status.csv", newline="") as fh:
        status_rows = list(csv.DictReader(fh))
    status = [f for f in frames if f.FRAME == "status"]
    assert len(status_rows) == len(status)
    assert status_rows[0]["named/main_battery"] == str(
        status[0].main_battery_raw * 0.0637 + 0.2)
    assert status_rows[0]["main_battery_raw"] == str(status[0].main_battery_raw)
    assert status_rows[0]["named/master_error"] == "none"


def test_csv_table_layout_alone(inputs, tmp_path) -> None:
    stem = tmp_path / "only"
    run_decode(str(inputs["raw"]), "--format", "csv", "--csv-layout", "table", "-o", str(stem))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["only-table.csv"]
    with open(tmp_path / "only-table.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    # A raw capture: packets at the packet period.
    assert [r[0] for r in rows[1:4]] == ["0.026200", "0.052400", "0.078600"]


def test_jsonl_with_a_map_adds_named_values(inputs, tmp_path) -> None:
    out = tmp_path / "named.jsonl"
    run_decode(str(inputs["raw"]), "--map", str(inputs["map"]), "-o", str(out))
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    frames = frames_of(inputs["raw"])
    assert len(lines) == len(frames)
    for line, frame in zip(lines, frames):
        named = line.pop("named")
        assert line == json_dict(frame)
        assert named == [v.to_dict() for v in TEAM_MAP.named(frame)]


def test_a_missing_extra_is_one_line(monkeypatch, tmp_path, capsys) -> None:
    def no_module(name: str) -> None:
        raise ImportError(name)

    monkeypatch.setattr(export.importlib, "import_module", no_module)
    capture = tmp_path / "c.bin"
    capture.write_bytes(Simulator().stream(3))  # not empty: that would be said first
    assert cli.main(["decode", str(capture), "--format", "wpilog"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # What installs it from a checkout, not a package name that is on no index.
    assert err == ["ifi-gateway: error: this format needs the 'wpilog' extra; from the "
                   "checkout: pip install '.[wpilog]'"]


@pytest.mark.slow  # the stall came past ~1 MB: 15,000 packets
@pytest.mark.timeout(120)
def test_a_long_wpilog_does_not_stall_the_writer(tmp_path) -> None:
    # DataLogWriter stalled for good past ~1 MB of unflushed records; the writer flushes.
    capture = tmp_path / "long.bin"
    capture.write_bytes(Simulator(source="rc", team=1234).stream(15_000))
    out = tmp_path / "long.wpilog"
    run_decode(str(capture), "--format", "wpilog", "-o", str(out))
    _, records = read_wpilog(out)
    assert sum(len(r) for r in records.values()) > 100_000
    assert sum(len(records[f"NT:/ifi/1234/{k}/seq"]) for k in ("legacy", "extended",
                                                               "status")) == 15_000


def test_mcap_of_the_oi_stream_validates(tmp_path) -> None:
    from mcap.reader import make_reader

    capture = tmp_path / "oi.bin"
    capture.write_bytes(Simulator(source="oi", team=1234).stream(60))
    out = tmp_path / "oi.mcap"
    run_decode(str(capture), "--format", "mcap", "--map", str(_map_file(tmp_path)),
               "-o", str(out))
    frames = frames_of(capture)
    counts: dict[str, int] = {}
    with open(out, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            body = json.loads(message.data)
            errors = list(Draft202012Validator(json.loads(schema.data)).iter_errors(body))
            assert not errors, (channel.topic, errors[0].message)
            assert message.log_time == (body["seq"] + 1) * PERIOD_NS  # synthesized times
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    n = len(frames)
    assert counts == {"ifi/1234/oi": n, "ifi/1234/raw": n, "ifi/1234/named": n}
