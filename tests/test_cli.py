"""The ifi-gateway command as a user runs it: real subprocesses, real files."""

from __future__ import annotations

import csv
import json
import logging
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.sources import ReplaySource
from ifi_client.protocol.recording import RecordingWriter, Reset
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e  # real processes or Zenoh sessions

ENV = dict(os.environ)


def run(*args: str, input: bytes | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gateway", *args], input=input,
                          capture_output=True, timeout=timeout, env=ENV)


def assert_one_line_error(p: subprocess.CompletedProcess, *words: str) -> None:
    err = p.stderr.decode()
    assert p.returncode == 2, err
    assert err.count("\n") == 1, err
    assert err.startswith("ifi-gateway: error: ")
    assert "Traceback" not in err
    for w in words:
        assert w in err


def test_simulate_then_decode_jsonl(tmp_path: Path) -> None:
    cap = tmp_path / "cap.bin"
    p = run("simulate", "--packets", "300", "--team", "77", "--out", str(cap))
    assert p.returncode == 0, p.stderr
    assert cap.read_bytes() == Simulator(team=77).stream(300)
    p = run("decode", str(cap))
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    assert len(lines) == 300
    assert [x["seq"] for x in lines] == list(range(300))
    assert {x["team"] for x in lines} == {77}
    assert lines[5]["raw"] == Simulator(team=77).packet(5).hex()
    assert "300 packets" in p.stderr.decode() and "mode rc" in p.stderr.decode()


def test_decode_to_file_and_quiet(tmp_path: Path) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(Simulator(source="oi").stream(50))
    out = tmp_path / "out.jsonl"
    p = run("decode", str(cap), "-o", str(out), "-q", "--source", "oi")
    assert p.returncode == 0 and p.stderr == b"" and p.stdout == b""
    assert [json.loads(x)["frame"] for x in out.read_text().splitlines()] == ["oi"] * 50


def test_decode_csv_one_file_per_frame_type(tmp_path: Path) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(Simulator().stream(90))
    p = run("decode", str(cap), "--format", "csv", "-o", str(tmp_path / "t"))
    assert p.returncode == 0, p.stderr
    for kind in ("legacy", "extended", "status"):
        rows = list(csv.DictReader((tmp_path / f"t-{kind}.csv").open()))
        assert len(rows) == 30
        assert rows[0]["frame"] == kind
    legacy = list(csv.DictReader((tmp_path / "t-legacy.csv").open()))
    assert {"pwm1", "pwm14", "leds_relay1_green", "aux_flags_valid_rx"} <= set(legacy[0])
    assert legacy[0]["pwm11"] == "255" and legacy[0]["aux_flags_valid_rx"] == "1"


def test_simulate_with_faults_decodes_with_resyncs(tmp_path: Path) -> None:
    cap = tmp_path / "noisy.bin"
    p = run("simulate", "--source", "oi", "--packets", "2000", "--faults", "all=0.02",
            "--out", str(cap))
    assert p.returncode == 0
    assert "damaged" in p.stderr.decode()
    p = run("decode", str(cap), "-q")
    n = len(p.stdout.splitlines())
    assert 1800 < n < 2000


def test_simulate_seconds_and_stdout_pipe() -> None:
    p = run("simulate", "--seconds", "1")
    assert p.returncode == 0
    assert len(p.stdout) == 26 * 38


@pytest.mark.parametrize(("args", "words"), [
    (("decode", "/no/such/capture"), ("no such file",)),
    (("decode",), ("file",)),
    (("decode", "x", "--format", "xml"), ("--format",)),
    (("decode", "x", "--source", "both"), ("--source",)),
    (("simulate", "--team", "5000"), ("team", "0-4095")),
    (("simulate", "--channel", "x"), ("channel",)),
    (("simulate", "--packets", "5", "--seconds", "1"), ("not allowed",)),
    (("simulate", "--faults", "lightning=0.1"), ("unknown fault",)),
    (("simulate", "--out", "/no/such/dir/f.bin"), ("cannot write",)),
    (("frobnicate",), ("invalid choice",)),
    ((), ("required",)),
])
def test_bad_input_is_one_line_and_exit_2(args: tuple[str, ...], words: tuple[str, ...]) -> None:
    assert_one_line_error(run(*args), *words)


def test_decode_folder_without_recordings(tmp_path: Path) -> None:
    assert_one_line_error(run("decode", str(tmp_path)), "no .ifirec")


def _recording(tmp_path: Path, packets: int = 400) -> tuple[Path, list[bytes]]:
    """A recording of one packet per read, 26 ms apart, as `serve --record` writes it."""
    sim = Simulator()
    sent = [sim.packet(i) for i in range(packets)]
    w = RecordingWriter(tmp_path / "rec", name_prefix="t")
    t0 = 1_765_000_000 * 10**9
    for i, p in enumerate(sent):
        w.write(t0 + i * 26_000_000, p)
    w.close()
    assert w.path is not None
    return w.path, sent


RECORD_SIZE = 10 + 26  # u64 time, u16 length, one packet


@pytest.mark.parametrize(("what", "damage"), [
    ("length", lambda b, o: b.__setitem__(slice(o + 8, o + 10), b"\x60\xea")),
    ("time", lambda b, o: b.__setitem__(slice(o, o + 8), b"\x13\x57\x9b\xdf\x02\x46\x8a\xce")),
    ("burst", lambda b, o: b.__setitem__(slice(o + 3, o + 43), bytes(range(7, 47)))),
])
def test_a_damaged_record_is_reported_skipped_and_the_rest_decoded(tmp_path: Path, what,
                                                                   damage) -> None:
    rec, sent = _recording(tmp_path)
    data = bytearray(rec.read_bytes())
    offset = 8 + 50 * RECORD_SIZE  # the 51st record
    damage(data, offset)
    rec.write_bytes(bytes(data))
    for cmd in (["gateway", "decode"], ["ifi_client.tools.decode"]):
        p = subprocess.run([sys.executable, "-m", *cmd, str(rec)], capture_output=True,
                           timeout=60, env=ENV)
        err = p.stderr.decode()
        assert p.returncode == 1, err
        assert f"{rec}: damaged record at byte " in err, err
        reported = int(err.split("damaged record at byte ")[1].split(";")[0])
        assert offset - RECORD_SIZE <= reported <= offset
        raws = [bytes.fromhex(json.loads(x)["raw"]) for x in p.stdout.splitlines()]
        assert len(raws) >= 400 - 3  # the ~350 after the damage are not lost
        assert raws[:49] == sent[:49] and raws[-340:] == sent[-340:]
        assert "Traceback" not in err


def test_a_replay_logs_a_damaged_record_once_and_goes_on(tmp_path: Path, caplog) -> None:
    rec, sent = _recording(tmp_path)
    data = bytearray(rec.read_bytes())
    offset = 8 + 50 * RECORD_SIZE
    data[offset + 8:offset + 10] = b"\x60\xea"  # a damaged length
    rec.write_bytes(bytes(data))
    source = ReplaySource(str(rec), speed=0, loop=True)
    caplog.set_level(logging.WARNING, logger="ifi-gateway")
    chunks: list[bytes] = []
    resets = 0
    for _ in range(2000):  # two passes and a little
        _, chunk = source.read()
        if isinstance(chunk, Reset):
            resets += 1
            if resets == 2:
                break
        else:
            chunks.append(chunk)
    warned = [r.getMessage() for r in caplog.records if "damaged record" in r.getMessage()]
    assert len(warned) == 1 and warned[0].startswith(f"{rec}: damaged record at byte ")
    one_pass = chunks[:len(chunks) // 2]
    assert one_pass[:49] == sent[:49] and one_pass[-340:] == sent[-340:]


def test_an_intact_recording_and_a_torn_tail_exit_0(tmp_path: Path) -> None:
    rec, _ = _recording(tmp_path)
    p = run("decode", str(rec))
    assert p.returncode == 0 and len(p.stdout.splitlines()) == 400
    rec.write_bytes(rec.read_bytes()[:-10])  # a crash in the middle of the last write
    p = run("decode", str(rec))
    assert p.returncode == 0, p.stderr
    assert len(p.stdout.splitlines()) == 399
    assert "stopped mid-write" in p.stderr.decode()


@pytest.mark.parametrize("fmt", ["jsonl", "csv"])
def test_random_bytes_say_no_packet_was_found_and_what_it_may_mean(tmp_path: Path,
                                                                   fmt: str) -> None:
    noise = tmp_path / "noise.bin"
    noise.write_bytes(random.Random(4).randbytes(20_000))
    p = run("decode", str(noise), "--format", fmt, "-o", str(tmp_path / "out"))
    err = p.stderr.decode()
    assert p.returncode == 1, err
    assert f"no packet found in {noise}" in err
    assert "baud" in err and f"ifi-gateway inspect {noise}" in err
    assert "wrote no files" not in err


@pytest.mark.e2e
def test_serve_record_prints_where_it_records(tmp_path: Path) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(Simulator().stream(40))
    folder = tmp_path / "recs"
    p = run("serve", "--replay", str(cap), "--speed", "max", "--exit-at-end", "--record",
            str(folder), "--no-multicast", "--name", "rec-gw", "--listen",
            f"tcp/127.0.0.1:{_free_port()}", timeout=60)
    err = p.stderr.decode()
    assert p.returncode == 0, err
    line = next(x for x in err.splitlines() if "recording to" in x)
    assert f"{folder}/rec-gw-" in line and ".ifirec" in line
    said = Path(line.split("recording to ", 1)[1].strip())
    assert said.is_file() and said.parent == folder  # the file itself, not its pattern
    assert list(folder.glob("rec-gw-*.ifirec")) == [said]


@pytest.mark.e2e
@pytest.mark.parametrize("content", [b"", b"\x00" * 500], ids=["empty", "no-packet"])
def test_serve_replay_of_a_file_with_no_packet_is_an_error(tmp_path: Path,
                                                           content: bytes) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(content)
    p = run("serve", "--replay", str(cap), "--speed", "max", "--no-multicast", "--name",
            "gw", "--listen", f"tcp/127.0.0.1:{_free_port()}", timeout=60)
    err = p.stderr.decode()
    assert p.returncode == 1, err
    assert "no packet in it" in err and "inspect" in err and "Traceback" not in err


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
