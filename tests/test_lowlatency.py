"""Asking the serial driver for low latency: what a pty and an FTDI-like sysfs entry give.
A real pseudo-terminal opened through pyserial; the sysfs tree is a folder laid out as
Linux lays out /sys/class/tty (the function takes its root as a parameter)."""

from __future__ import annotations

import os
import tty
from pathlib import Path

import serial

from gateway import lowlatency


def _pty_port() -> tuple[serial.Serial, str, int, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    return serial.Serial(path, 19200, timeout=0), path, master, slave


def test_a_pty_refuses_the_flag_and_has_no_timer_and_nothing_raises(tmp_path: Path) -> None:
    port, path, master, slave = _pty_port()
    try:
        got = lowlatency.request(port, path, sysfs=tmp_path)
    finally:
        port.close()
        os.close(master)
        os.close(slave)
    assert got == lowlatency.LowLatency(flag=False, timer_ms=None)


def test_an_ftdi_timer_is_set_to_one_ms_and_reported(tmp_path: Path) -> None:
    port, path, master, slave = _pty_port()
    timer = tmp_path / os.path.basename(path) / "device" / "latency_timer"
    timer.parent.mkdir(parents=True)
    timer.write_text("16\n")
    try:
        got = lowlatency.request(port, path, sysfs=tmp_path)
    finally:
        port.close()
        os.close(master)
        os.close(slave)
    assert got.timer_ms == 1 and timer.read_text() == "1"


def test_a_url_port_is_not_a_local_device() -> None:
    port = serial.serial_for_url("loop://", timeout=0)
    try:
        assert lowlatency.request(port, "loop://") == lowlatency.LowLatency(None, None)
    finally:
        port.close()
