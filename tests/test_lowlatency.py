"""Asking the serial driver for low latency: what a pty and an FTDI-like sysfs entry give.
A real pseudo-terminal opened through pyserial; the sysfs tree is a folder laid out as
Linux lays out /sys/class/tty (the function takes its root as a parameter)."""

from __future__ import annotations

import os
import tty
from pathlib import Path

import pytest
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


@pytest.mark.e2e
def test_a_serial_read_waits_for_the_bytes_the_decoder_wants() -> None:
    """With VMIN set from the decoder's bytes_wanted, a packet trickling in (as a USB adapter
    hands it over, a couple of bytes a millisecond) is one read at its last byte; asking
    for one byte again reads whatever is there."""
    from gateway.sources import SerialSource

    master, slave = os.openpty()
    tty.setraw(slave)
    source = SerialSource(os.ttyname(slave))
    source.idle_timeout = 0.2  # a read with too few bytes in returns b"" after this
    try:
        source.want(26)
        os.write(master, b"\xff\xff")
        assert source.read()[1] == b""  # 2 of 26: not yet
        os.write(master, bytes(range(24)))
        assert source.read()[1] == b"\xff\xff" + bytes(range(24))
        source.want(1)
        os.write(master, b"ab")
        assert source.read()[1] == b"ab"
    finally:
        source.close()
        os.close(master)
        os.close(slave)


def test_a_url_source_ignores_what_the_decoder_wants() -> None:
    from gateway.sources import SerialSource

    source = SerialSource("socket://127.0.0.1:9")  # nothing listens: waiting, not open
    source.want(26)  # no port, no tty: nothing to set, nothing raises
    source.close()
