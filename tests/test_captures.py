"""Every capture in tests/captures decodes to its expected output (gpsd's daemon tests are the
model): a capture that once broke something stays in the suite. The Rust crate's
tests/captures.rs reads the same folder through its StreamDecoder.

Also: ``ifi-gateway capture`` on a real pseudo-terminal, and ``decode --accept``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
from conftest import ROOT

from gateway.capture_cmd import (
    CAPTURE_SUFFIXES,
    expected_lines,
    expected_path,
    read_hints,
    read_settings,
)
from gateway.cli import main
from ifi_client.protocol.recording import read_chunks
from ifi_client.simulator import Simulator

CAPTURES = ROOT / "tests" / "captures"


def capture_files() -> list[Path]:
    if not CAPTURES.is_dir():
        raise FileNotFoundError(f"capture folder missing: {CAPTURES}")
    return sorted(p for p in CAPTURES.iterdir() if p.suffix in CAPTURE_SUFFIXES)


def check_capture(path: Path) -> None:
    expected = expected_path(path)
    assert expected.is_file(), (f"{path.name} has no expected output: run scripts/dev "
                                f"accept-capture {path} and read the result before committing")
    source, confirm = read_settings(expected)
    want = expected.read_text().splitlines()
    got = expected_lines(path, source, confirm, **read_hints(expected))
    assert got[-1] == want[-1], f"{path.name}: counters differ"
    assert got == want, f"{path.name}: frames differ"


def test_the_folder_holds_captures() -> None:
    assert len(capture_files()) >= 17


@pytest.mark.parametrize("path", capture_files(), ids=lambda p: p.name)
def test_capture_decodes_to_its_expected_output(path: Path) -> None:
    check_capture(path)


def test_a_capture_without_expected_output_fails(tmp_path: Path) -> None:
    cap = tmp_path / "new-robot.bin"
    cap.write_bytes(Simulator().stream(30))
    with pytest.raises(AssertionError, match="no expected output"):
        check_capture(cap)


def test_decode_accept_writes_what_the_check_compares(tmp_path: Path, capsys) -> None:
    cap = tmp_path / "new-robot.bin"
    cap.write_bytes(Simulator(packet_numbers="constant").stream(40))
    assert main(["decode", str(cap), "--accept"]) == 0
    lines = expected_path(cap).read_text().splitlines()
    assert len(lines) == 41 and '"counters"' in lines[-1]
    check_capture(cap)
    assert main(["decode", str(tmp_path / "x.txt"), "--accept"]) == 2
    assert "NAME.bin or NAME.ifirec" in capsys.readouterr().err


@pytest.mark.e2e  # runs scripts/dev
def test_accept_capture_script(tmp_path: Path) -> None:
    cap = tmp_path / "robot.bin"
    cap.write_bytes(Simulator(order=("legacy",)).stream(20))
    p = subprocess.run([str(ROOT / "scripts" / "dev"), "accept-capture", str(cap), "--source",
                        "rc"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert read_settings(expected_path(cap)) == ("rc", True)
    check_capture(cap)


@pytest.mark.e2e
def test_capture_command_saves_raw_bytes_and_a_recording(tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)  # no line discipline on what is written before the capture opens it
    path = os.ttyname(slave)
    stream = Simulator().stream(400)
    out = tmp_path / "field"
    proc = subprocess.Popen([sys.executable, "-m", "gateway", "capture", "--serial", path,
                             "--seconds", "2", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()

    def writer() -> None:
        for i in range(0, len(stream), 26):
            if stop.is_set():
                return
            os.write(master, stream[i:i + 26])
            time.sleep(0.005)

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        stop.set()
        t.join(timeout=5)
        os.close(master)
        os.close(slave)
    assert proc.returncode == 0, err
    raw = (tmp_path / "field.bin").read_bytes()
    assert raw and raw in stream  # what arrived, in order, nothing added
    recorded = b"".join(d for _, d in read_chunks(tmp_path / "field.ifirec")
                        if isinstance(d, bytes))
    assert recorded == raw
    assert all(t > 0 for t, _ in read_chunks(tmp_path / "field.ifirec"))
    assert "wrote" in err


@pytest.mark.e2e  # a `python -m gateway` subprocess
def test_capture_of_a_missing_port_is_one_line(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "gateway", "capture", "--serial",
                        "bogus://nothing", "--seconds", "1", "-o", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("ifi-gateway: error: ")


def test_a_resting_oi_says_what_to_do_and_team_settles_it(tmp_path: Path, capsys) -> None:
    """Every packet the same (an OI at rest): decode and inspect say what is happening in
    words a user can act on, and --team settles it (issue 20)."""
    cap = CAPTURES / "oi-at-rest-every-port-unplugged-undecided.bin"
    out = tmp_path / "out.jsonl"
    assert main(["decode", str(cap), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert ("phases fit equally: the stream repeats itself exactly, as an OI at rest does; "
            "move a joystick, or pass --team") in err
    assert "no packet found" not in err and out.read_text() == ""
    assert main(["decode", str(cap), "--team", "1234", "--channel", "7", "-o", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 200
    assert "fit equally" not in capsys.readouterr().err
    assert main(["inspect", str(cap)]) == 0
    text = capsys.readouterr().out
    assert "phases fit equally" in text and "pass --team" in text
    assert main(["inspect", str(cap), "--team", "1234", "--json"]) == 0
    assert '"packets": 200' in capsys.readouterr().out
