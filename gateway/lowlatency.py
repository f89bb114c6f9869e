"""Asking a serial driver to pass bytes on at once.

A USB serial adapter holds received bytes until its buffer fills or a timer runs out: FTDI
chips wait up to their latency timer, 16 ms by default, which is more than the whole gateway
costs and spreads one packet over several reads. Two knobs exist on Linux:

* the tty's ``ASYNC_LOW_LATENCY`` flag (TIOCSSERIAL), as pyserial's ``set_low_latency_mode``
  sets it; honoured by ftdi_sio (it then sets the timer to 1 ms) and some other drivers;
* FTDI's own ``latency_timer`` in sysfs, in milliseconds, writable by root (or by a udev rule,
  see the README).

Either may be missing (a pty, a socket URL, another OS, another driver) or refused (no
permission). Nothing here raises: the caller reports what it got.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SYSFS_TTY = Path("/sys/class/tty")


@dataclass(frozen=True, slots=True)
class LowLatency:
    """What the driver granted: ``flag`` is ASYNC_LOW_LATENCY (None: not a local serial
    device), ``timer_ms`` the FTDI latency timer after asking for 1 ms (None: no such knob)."""

    flag: bool | None
    timer_ms: int | None


def latency_timer_path(device: str, sysfs: Path = SYSFS_TTY) -> Path | None:
    """The latency_timer file of the tty behind ``device`` (a path or a /dev/serial/by-id
    link), or None when its driver has none."""
    name = os.path.basename(os.path.realpath(device))
    path = sysfs / name / "device" / "latency_timer"
    return path if path.is_file() else None


def read_latency_timer(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def request(port: Any, device: str, sysfs: Path = SYSFS_TTY) -> LowLatency:
    """Ask for low latency on an open pyserial port; returns what the driver now has."""
    if getattr(port, "fd", None) is None or not sys.platform.startswith("linux"):
        return LowLatency(None, None)
    try:
        port.set_low_latency_mode(True)
        flag = True
    except (OSError, ValueError, AttributeError):
        # pyserial raises ValueError when TIOCSSERIAL is refused (a pty, a driver without it).
        flag = False
    timer = None
    path = latency_timer_path(device, sysfs)
    if path is not None:
        timer = read_latency_timer(path)
        if timer is not None and timer > 1:
            try:
                path.write_text("1")
            except OSError:
                pass  # no permission: report the timer as it is
            timer = read_latency_timer(path)
    return LowLatency(flag, timer)
