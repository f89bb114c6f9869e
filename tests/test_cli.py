"""The ifi-gateway command as a user runs it: real subprocesses, real files."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ifi_client.protocol.simulator import Simulator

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
