"""``capture`` and ``inspect`` against what users get wrong: an earlier capture is never lost to
a mistyped port or a repeated name, Ctrl-C keeps a whole capture, and an endless input is read
in bounded memory."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from gwutil import ENV, Pty, wait_for

from ifi_client.protocol.recording import read_chunks
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e


def capture(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gateway", "capture", *args],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


def earlier_capture(tmp_path: Path) -> Path:
    name = tmp_path / "match3"
    (tmp_path / "match3.bin").write_bytes(b"earlier raw")
    (tmp_path / "match3.ifirec").write_bytes(b"earlier recording")
    return name


def test_a_mistyped_port_leaves_an_earlier_capture_alone(tmp_path) -> None:
    name = earlier_capture(tmp_path)
    p = capture("--serial", str(tmp_path / "ttyUSB_typo"), "--seconds", "1", "-o", str(name))
    assert p.returncode == 1, p.stderr
    assert "not found" in p.stderr and "nothing written" in p.stderr
    assert (tmp_path / "match3.bin").read_bytes() == b"earlier raw"
    assert (tmp_path / "match3.ifirec").read_bytes() == b"earlier recording"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["match3.bin", "match3.ifirec"]


def test_an_existing_capture_is_overwritten_only_with_force(tmp_path) -> None:
    name = earlier_capture(tmp_path)
    pty = Pty()
    try:
        p = capture("--serial", pty.path, "--seconds", "1", "-o", str(name))
        assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
        assert "--force" in p.stderr
        assert (tmp_path / "match3.bin").read_bytes() == b"earlier raw"
        pty.write(Simulator().stream(40))  # waiting in the pty for the next open
        p = capture("--serial", pty.path, "--seconds", "1", "-o", str(name), "--force")
        assert p.returncode == 0, p.stderr
        assert (tmp_path / "match3.bin").read_bytes() == Simulator().stream(40)
    finally:
        pty.unplug()


def test_ctrl_c_ends_a_capture_with_whole_files(tmp_path) -> None:
    pty = Pty()
    stream = Simulator().stream(80)
    out = tmp_path / "pit"
    proc = subprocess.Popen([sys.executable, "-m", "gateway", "capture", "--serial", pty.path,
                             "--seconds", "60", "-o", str(out)], stderr=subprocess.PIPE,
                            text=True, env=ENV)
    try:
        wait_for(lambda: any(tmp_path.glob(".pit.bin.part")), what="the capture to open")
        pty.write(stream)
        wait_for(lambda: (tmp_path / ".pit.bin.part").stat().st_size == len(stream),
                 what="the bytes to be written")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        pty.unplug()
    assert proc.returncode == 0, err
    assert "stopped early" in err and "Traceback" not in err
    assert (tmp_path / "pit.bin").read_bytes() == stream
    recorded = b"".join(d for _, d in read_chunks(tmp_path / "pit.ifirec")
                        if isinstance(d, bytes))
    assert recorded == stream
    assert not list(tmp_path.glob(".*.part"))


def test_inspect_reads_an_endless_input_in_bounded_memory() -> None:
    code = ("import resource, subprocess, sys\n"
            "p = subprocess.run([sys.executable, '-m', 'gateway', 'inspect', '/dev/zero',"
            " '--max-bytes', '2000000', '--json'], capture_output=True, text=True)\n"
            "print(p.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
            "print(p.stdout, end='')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=ENV)
    status, report = p.stdout.split("\n", 1)
    code_, peak_kb = map(int, status.split())
    assert code_ == 0, p.stderr
    report = json.loads(report)
    assert report["bytes"] == 2_000_000
    assert any("--max-bytes" in f for f in report["findings"])
    assert peak_kb < 400_000, peak_kb  # the first 2 MB, not the whole of an endless file
