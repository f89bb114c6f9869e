"""``ifi-gateway inspect --json`` classifies each case of the sync rule correctly, through the
command line itself (in process), and works on streams the decoder cannot lock on."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gateway.cli import main
from ifi_client.simulator import Simulator

KEYS = {"bytes", "packets", "period_bytes", "mode", "teams", "channels", "frames",
        "packet_number", "offsets", "mode_changes", "findings"}


def inspect(tmp_path: Path, data: bytes, capsys: Any) -> dict[str, Any]:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(data)
    assert main(["inspect", str(cap), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert KEYS <= set(report)
    assert len(report["offsets"]) == 26
    return report


def test_counting_rc_stream(tmp_path: Path, capsys: Any) -> None:
    r = inspect(tmp_path, Simulator().stream(300), capsys)
    assert (r["packets"], r["period_bytes"], r["mode"]) == (300, 26, "rc")
    assert r["packet_number"] == {"behaviour": "increments", "steps": {"1": 299}}
    assert r["teams"] == [1234] and r["channels"] == [7]
    assert r["frames"]["status"] == r["frames"]["extended"] == r["frames"]["legacy"] == 100
    assert r["offsets"][9] == {"offset": 9, "min": 0xD2, "max": 0xD2, "distinct": 1}
    assert r["findings"] == ["looks like a healthy Dashboard stream"]


@pytest.mark.parametrize(("how", "behaviour", "finding"), [
    ("constant", "constant", "packet number constant"),
    ("decrement", "decrements", "counts down"),
    ("shared-by-triplet", "repeats", "repeats"),
    ("random", "irregular", "irregular"),
])
def test_packet_number_behaviours(tmp_path: Path, capsys: Any, how: str, behaviour: str,
                                  finding: str) -> None:
    r = inspect(tmp_path, Simulator(packet_numbers=how).stream(300), capsys)
    assert r["packets"] == 300 and r["mode"] == "rc"
    assert r["packet_number"]["behaviour"] == behaviour
    assert any(finding in f for f in r["findings"]), r["findings"]


def test_oi_unplugged_ports_with_a_constant_packet_number(tmp_path: Path, capsys: Any) -> None:
    r = inspect(tmp_path, Simulator(source="oi", packet_numbers="constant").stream(300), capsys)
    assert (r["packets"], r["mode"], r["period_bytes"]) == (300, "oi", 26)
    assert r["packet_number"]["behaviour"] == "constant"
    assert r["frames"]["oi"] == 300
    assert all(r["offsets"][o]["min"] == 255 for o in (8, 14, 20, 24))  # ports 3 and 4


def test_idle_oi_whose_phases_nothing_tells_apart(tmp_path: Path, capsys: Any) -> None:
    idle = Simulator(source="oi", packet_numbers="constant").packet(0) * 200
    r = inspect(tmp_path, idle, capsys)
    assert r["packets"] == 0 and r["period_bytes"] == 26 and r["mode"] is None
    assert r["packet_number"]["behaviour"] is None
    assert any("fit equally" in f and "--team" in f for f in r["findings"])


def test_team_4095_channel_63(tmp_path: Path, capsys: Any) -> None:
    r = inspect(tmp_path, Simulator(team=4095, channel=63).stream(300), capsys)
    assert (r["packets"], r["teams"], r["channels"]) == (300, [4095], [63])


@pytest.mark.parametrize("order", [("status", "legacy", "extended"),
                                   ("legacy", "extended", "status")])
def test_any_frame_order_is_rc(tmp_path: Path, capsys: Any, order: tuple[str, ...]) -> None:
    r = inspect(tmp_path, Simulator(order=order).stream(300), capsys)
    assert (r["packets"], r["mode"]) == (300, "rc")


def test_legacy_only_is_named_as_the_ambiguity_it_is(tmp_path: Path, capsys: Any) -> None:
    r = inspect(tmp_path, Simulator(order=("legacy",)).stream(300), capsys)
    assert r["mode"] == "oi" and r["packets"] == 300
    assert any("before 2004" in f and "--source rc" in f for f in r["findings"])


def test_jumper_moves(tmp_path: Path, capsys: Any) -> None:
    sim = Simulator(jumper=((201, "oi"), (400, "rc")))
    r = inspect(tmp_path, sim.stream(600), capsys)
    assert r["mode"] == "mixed" and r["packets"] == 600
    assert r["mode_changes"] == [201 * 26, 400 * 26]
    assert r["frames"]["oi"] == 199
    assert sum("jumper moved at byte 5226: rc to oi" in f for f in r["findings"]) == 1


def test_jumper_move_whose_first_packet_reads_as_the_next_rc_frame(tmp_path: Path,
                                                                   capsys: Any) -> None:
    # Extended, then the OI's Legacy-like bits: exactly what the RC rotation predicts, so the
    # first OI packet cannot be told from a Legacy frame (and back: a first Legacy frame reads
    # like one more OI packet); each change is seen one packet on.
    sim = Simulator(jumper=((200, "oi"), (401, "rc")))
    r = inspect(tmp_path, sim.stream(600), capsys)
    assert r["mode_changes"] == [201 * 26, 402 * 26]
    assert r["frames"]["oi"] == 201 and r["packets"] == 600


def test_not_the_dashboard_port(tmp_path: Path, capsys: Any) -> None:
    # What a wrong baud rate gives: bytes, markers now and then, no 26-byte rhythm.
    import random

    rng = random.Random(4)
    r = inspect(tmp_path, bytes(rng.choice((0xFF, rng.randrange(256))) for _ in range(5000)),
                capsys)
    assert r["packets"] == 0 and r["period_bytes"] != 26 and r["mode"] is None
    assert any("no FF FF marker every 26 bytes" in f for f in r["findings"])


def test_reserved_bytes_that_are_not_zero(tmp_path: Path, capsys: Any) -> None:
    packets = [bytearray(p) for p in Simulator().packets(60)]
    for p in packets[1::3]:  # the Extended frames: "zero" byte 7
        p[6] = 0x04
    r = inspect(tmp_path, b"".join(map(bytes, packets)), capsys)
    assert any("extended frames: byte 7 (zero) is not zero in 20 packets (most often 0x04)" in f
               for f in r["findings"]), r["findings"]


@pytest.mark.e2e  # the errors come from `python -m gateway` subprocesses
def test_text_report_and_errors(tmp_path: Path, capsys: Any) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(Simulator().stream(30))
    assert main(["inspect", str(cap)]) == 0
    out = capsys.readouterr().out
    assert "marker spacing  26" in out and "findings:" in out
    p = subprocess.run([sys.executable, "-m", "gateway", "inspect", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "no such file" in p.stderr
    p = subprocess.run([sys.executable, "-m", "gateway", "inspect"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1


@pytest.mark.e2e
def test_inspect_serial_reads_a_port_and_says_what_the_driver_granted() -> None:
    """A real pty through pyserial: the packets already waiting are inspected, and a pty has
    neither low-latency knob, which the report says instead of failing."""
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        os.write(master, Simulator().stream(60))
        p = subprocess.run([sys.executable, "-m", "gateway", "inspect", "--serial",
                            os.ttyname(slave), "--seconds", "1", "--json"],
                           capture_output=True, text=True, timeout=60)
    finally:
        os.close(master)
        os.close(slave)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["packets"] == 60 and r["mode"] == "rc"
    assert r["serial_low_latency"] is False and r["latency_timer_ms"] is None
