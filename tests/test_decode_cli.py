"""``ifi-decode`` and ``ifi-gateway decode`` at the edges a user meets: an empty input is an
error (exit 1) and writes nothing; a reader that leaves (``| head -1``) ends it quietly;
Ctrl-C during a conversion leaves no partial file and says so; a long decode shows progress
on a terminal, never in a pipe or with ``-q``."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from gwutil import ENV, wait_for

from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e  # subprocesses

fcntl = pytest.importorskip("fcntl")
termios = pytest.importorskip("termios")

TOOLS = {
    "ifi-decode": [sys.executable, "-m", "ifi_client.tools.decode"],
    "ifi-gateway": [sys.executable, "-m", "gateway", "decode"],
}


@pytest.fixture(scope="module")
def long_capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A raw capture that takes several seconds to decode (26 MB)."""
    path = tmp_path_factory.mktemp("long") / "long.bin"
    path.write_bytes(Simulator().stream(4000) * 250)
    return path


@pytest.mark.parametrize("tool", list(TOOLS))
@pytest.mark.parametrize("fmt", ["jsonl", "csv"])
def test_an_empty_input_is_one_line_exit_1_and_writes_nothing(tmp_path: Path, tool: str,
                                                              fmt: str) -> None:
    if tool == "ifi-decode" and fmt != "jsonl":
        pytest.skip("ifi-decode writes JSON lines only")
    empty = tmp_path / "match3.bin"
    empty.write_bytes(b"")
    extra = ["--format", fmt] if tool == "ifi-gateway" else []
    p = subprocess.run([*TOOLS[tool], str(empty), *extra, "-o", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert p.returncode == 1, p.stderr
    assert p.stderr == f"{tool}: {empty} is empty: no bytes to decode (a capture of a port " \
        "that sent nothing, or a recording stopped before its first packet)\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["match3.bin"]


@pytest.mark.parametrize("cmd", [TOOLS["ifi-decode"], TOOLS["ifi-gateway"],
                                 [*TOOLS["ifi-gateway"], "--map", "MAP"]],
                         ids=["ifi-decode", "ifi-gateway", "ifi-gateway --map"])
def test_a_reader_that_leaves_ends_the_decode_quietly(tmp_path: Path, long_capture: Path,
                                                      cmd: list[str]) -> None:
    team_map = tmp_path / "map.toml"
    team_map.write_text('version = 1\n[pwm1]\nname = "left_drive"\n')
    cmd = [str(team_map) if a == "MAP" else a for a in cmd]
    p = subprocess.Popen([*cmd, str(long_capture)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=ENV)
    assert p.stdout is not None and p.stderr is not None
    first = p.stdout.readline()  # `| head -1`
    p.stdout.close()
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    assert first.startswith(b'{"frame":')
    assert rc == 0, err
    assert err == ""


def _stop_when_started(p: subprocess.Popen, out: Path) -> None:
    """Ctrl-C once the conversion is under way: its temporary file exists beside ``out``."""
    wait_for(lambda: any(f.name.startswith(f".{out.name}.") for f in out.parent.iterdir()),
             60, "the conversion to start")
    p.send_signal(signal.SIGINT)


@pytest.mark.parametrize("tool", list(TOOLS))
def test_ctrl_c_during_a_conversion_leaves_no_file_and_says_so(tmp_path: Path,
                                                               long_capture: Path,
                                                               tool: str) -> None:
    out = tmp_path / "out" / "match3.jsonl"
    out.parent.mkdir()
    p = subprocess.Popen([*TOOLS[tool], str(long_capture), "-o", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    _stop_when_started(p, out)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert f"{tool}: stopped; {out} not written" in err
    assert "Traceback" not in err
    assert list(out.parent.iterdir()) == []  # no partial file, no temporary one
    assert "\r" not in err and "B/s" not in err  # stderr is a pipe: no progress bar


@pytest.mark.parametrize("tool", list(TOOLS))
def test_a_long_decode_shows_progress_on_a_terminal_unless_quiet(tmp_path: Path,
                                                                 long_capture: Path,
                                                                 tool: str) -> None:
    def run_on_terminal(*extra: str) -> tuple[str, int]:
        out = tmp_path / f"out{len(extra)}.jsonl"
        master, slave = os.openpty()
        fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
        p = subprocess.Popen([*TOOLS[tool], str(long_capture), "-o", str(out), *extra],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=slave, env=ENV)
        os.close(slave)
        seen = bytearray()

        def read() -> None:
            while True:
                try:
                    chunk = os.read(master, 4096)
                except OSError:
                    return
                if not chunk:
                    return
                seen.extend(chunk)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        if extra:  # quiet: nothing may be drawn however long it runs; stop it half-way
            _stop_when_started(p, out)
        else:
            wait_for(lambda: b"B/s" in seen or b"B [" in seen, 60, "a progress bar")
            p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=60)
        reader.join(timeout=5)
        os.close(master)
        return seen.decode(errors="replace"), rc

    shown, rc = run_on_terminal()
    assert rc == 130
    assert "long.bin" in shown and "%" in shown  # the file's name and how far it got
    quiet, rc = run_on_terminal("-q")
    assert rc == 130
    assert "%" not in quiet and "B/s" not in quiet
