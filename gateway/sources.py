"""Where the bytes come from: a serial device (or any pyserial URL), the simulator, a replay.

Each source is read from one thread with ``read()``, which returns ``(rx_time_ns, data)``;
``data`` is b"" when nothing arrived within a short timeout, and ``RESET`` where the device
was reopened, after which the caller starts the decoder afresh. A source never raises
for a lost device: it reports its ``state`` and recovers by itself. Only a problem the user must
fix (permission denied, a port another program holds) raises ``SourceError`` at start.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import threading
import time
from collections.abc import Iterator
from enum import Enum

import serial

try:
    import termios
except ImportError:  # Windows: no VMIN; every read returns what has arrived
    termios = None  # type: ignore[assignment]

from gateway import lowlatency, ports
from gateway.lowlatency import LowLatency
from ifi_client.protocol.layout import PACKET_SIZE
from ifi_client.protocol.recording import (
    RESET,
    CaptureError,
    Chunk,
    Damage,
    Reset,
    capture_files,
    read_chunks,
)
from ifi_client.simulator import PACKET_PERIOD_S, Simulator

log = logging.getLogger("ifi-gateway")

# select() takes a serial device and the wake-up pipe only where both are file descriptors;
# on Windows a COM port is read through pyserial's own read (the branch a socket:// or loop://
# URL takes everywhere), and stopping waits at most one READ_TIMEOUT_S.
_SELECTABLE = os.name == "posix"

READ_TIMEOUT_S = 0.2  # also how often an idle reader looks at the stop flag
BACKOFF_START_S = 0.05
BACKOFF_MAX_S = 0.5  # retries never slower than twice a second
MISSING_REPORT_S = 3.0  # a device missing this long: say which ports there are, once


_NO_VMIN = -1  # the port has no VMIN to set (a socket URL) or refused it


class SourceError(Exception):
    """A source that cannot work until the user acts; the text is one line."""


class SourceState(str, Enum):
    """Health's ``source_state``."""

    OPEN = "open"
    WAITING = "waiting"  # the device is not there yet
    RECONNECTING = "reconnecting"  # it was lost; retrying
    FINISHED = "finished"  # a replay reached its end

    def __str__(self) -> str:
        return self.value


class Source:
    name = ""
    state = SourceState.OPEN
    error = ""
    reconnects = 0
    low_latency = LowLatency(None, None)  # what a serial driver granted; see lowlatency.py
    # How long a read may block with nothing arriving (None: until data or wake()); the
    # gateway sets it when it has periodic work, such as flushing a recording.
    idle_timeout: float | None = READ_TIMEOUT_S

    def wake(self) -> None:
        """Make a read that is blocked return now (called when the gateway stops)."""

    def want(self, count: int) -> None:
        """The decoder needs ``count`` more bytes before it can make anything of them: a
        source may hold its next read until they are there (fewer wake-ups), never longer."""

    def read(self) -> tuple[int, Chunk]:
        raise NotImplementedError

    def close(self) -> None:
        pass


def _is_url(name: str) -> bool:
    return "://" in name


def _open_keeping_input(port: serial.SerialBase) -> None:
    """Open without pyserial's input flush: on a replug the bytes already waiting are the
    packets sent since the device came back (2-10 of them were lost at every reopen), and
    the decoder, started afresh after a reopen, resyncs on anything stale by itself."""
    noop = lambda *_: None  # noqa: E731
    for name in ("_reset_input_buffer", "reset_input_buffer"):  # posix; socket://, rfc2217://
        setattr(port, name, noop)
    try:
        port.open()
    finally:
        for name in ("_reset_input_buffer", "reset_input_buffer"):
            delattr(port, name)


class SerialSource(Source):
    """A serial device by path or any pyserial URL (``socket://``, ``rfc2217://``)."""

    def __init__(self, url: str, baud: int = 19200, stop: threading.Event | None = None) -> None:
        self.name = url
        self.url = url
        self.baud = baud
        self._stop = stop or threading.Event()
        self._port: serial.SerialBase | None = None
        self._backoff = BACKOFF_START_S
        self._reset_pending = False
        self.state = SourceState.WAITING
        self.idle_timeout = None
        self._vmin: int | None = None
        self._missing_since: float | None = None  # monotonic, while the device is missing
        self._missing_told = False
        if not _is_url(url):
            wrong = ports.wrong_system(url) or ports.not_a_device(url)
            if wrong:
                raise SourceError(wrong)
        self._wake_r, self._wake_w = -1, -1
        if _SELECTABLE:
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_w, False)
        self._open(first=True)

    def _open(self, first: bool = False) -> bool:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baud, bytesize=8, parity="N",
                                         stopbits=1, timeout=READ_TIMEOUT_S, exclusive=True,
                                         do_not_open=True)
            _open_keeping_input(port)
        except (serial.SerialException, OSError, ValueError) as e:
            return self._open_failed(e, first)
        self._port = port
        self._vmin = None  # pyserial configured the port afresh
        self.low_latency = lowlatency.request(port, self.url)
        if self.state is not SourceState.OPEN:
            log.info("%s: open at %d baud", self.url, self.baud)
            if (self.low_latency.timer_ms or 0) > 1:
                log.warning("%s: the adapter holds bytes up to %d ms (latency_timer); see "
                            "the README's udev rule to set it to 1 ms", self.url,
                            self.low_latency.timer_ms)
        self.state = SourceState.OPEN
        self.error = ""
        self._backoff = BACKOFF_START_S
        self._missing_since = None
        return True

    def _open_failed(self, e: Exception, first: bool) -> bool:
        # pyserial keeps the OS errno on SerialException; classify by it, not by the text.
        err = getattr(e, "errno", None)
        text = " ".join(str(e).split())
        if err in (errno.EACCES, errno.EPERM):
            if first:
                raise SourceError(
                    f"{self.url}: permission denied; add yourself to the dialout group "
                    f"(sudo usermod -aG dialout $USER, then log in again)") from None
        elif err in (errno.EBUSY, errno.EAGAIN):
            if first:
                raise SourceError(f"{self.url}: port is busy: another program has it open "
                                  f"(close it, or share the port through this gateway)") from None
        elif isinstance(e, ValueError) or (
                _is_url(self.url) and not self.url.startswith(("socket://", "rfc2217://"))):
            if first:
                raise SourceError(f"{self.url}: {text}") from None
        missing = err in (errno.ENOENT, errno.ENODEV, errno.ENXIO)
        reason = "device not found" if missing else text
        if missing:
            self._missing()
        if first or reason != self.error:
            if first and missing:
                log.warning("%s: device not found; waiting for it to appear", self.url)
            else:
                log.warning("%s: %s; retrying", self.url, reason)
        self.error = reason
        return False

    def _missing(self) -> None:
        """Waiting for a device is right when it may be plugged in later; after a few seconds
        the user hears, once, which ports the machine does have."""
        now = time.monotonic()
        if self._missing_since is None:
            self._missing_since = now
        elif not self._missing_told and now - self._missing_since >= MISSING_REPORT_S:
            self._missing_told = True
            log.warning("%s", ports.missing_report(self.url))

    def read(self) -> tuple[int, Chunk]:
        if self._port is None:
            if self._stop.wait(self._backoff):
                return time.time_ns(), b""
            self._backoff = min(self._backoff * 2, BACKOFF_MAX_S)
            if self._open() and self._reset_pending:
                self._reset_pending = False
                self.reconnects += 1
                return time.time_ns(), RESET
            return time.time_ns(), b""
        port = self._port
        try:
            fd = getattr(port, "fd", None) if _SELECTABLE else None
            if fd is not None:
                # A local device: one select and one read take whatever has arrived, where
                # pyserial's read(1) would return the first byte alone. With no idle timeout
                # an idle line costs no wake-ups at all; wake() interrupts the wait.
                ready, _, _ = select.select([fd, self._wake_r], [], [], self.idle_timeout)
                if self._wake_r in ready:
                    self._drain_wake()
                    return time.time_ns(), b""
                data = os.read(fd, 4096) if ready else b""
                if ready and not data:
                    raise serial.SerialException("device returned no data (disconnected?)")
            else:
                data = port.read(port.in_waiting or 1)
        except (serial.SerialException, OSError, TypeError) as e:
            # TypeError: pyserial's socket:// backend after the peer went away.
            self._lost(str(e) or type(e).__name__)
            return time.time_ns(), b""
        return time.time_ns(), data

    def want(self, count: int) -> None:
        """Set the tty's VMIN (with VTIME 0, Linux's select then reports a tty readable only
        once that many bytes are in): a packet that a USB adapter hands over two bytes a
        millisecond wakes the reader once, at its last byte, not thirteen times. A socket URL,
        or a device that refuses, keeps waking for every byte."""
        port = self._port
        count = max(1, min(count, 255))
        if port is None or count == self._vmin or self._vmin == _NO_VMIN:
            return
        fd = getattr(port, "fd", None)
        if fd is None or termios is None:  # a URL, or Windows: no VMIN to set
            self._vmin = _NO_VMIN
            return
        try:
            attr = termios.tcgetattr(fd)
            attr[6][termios.VMIN] = count
            attr[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attr)
            self._vmin = count
        except (OSError, termios.error):
            self._vmin = _NO_VMIN

    def wake(self) -> None:
        if self._wake_w < 0:
            return  # pyserial's read times out by itself within READ_TIMEOUT_S
        try:
            os.write(self._wake_w, b"\0")
        except OSError:  # already woken (pipe full) or closed
            pass

    def _drain_wake(self) -> None:
        try:
            os.read(self._wake_r, 64)
        except OSError:
            pass

    def _lost(self, reason: str) -> None:
        log.warning("%s: lost (%s); reconnecting", self.url, reason)
        self.error = reason
        self.state = SourceState.RECONNECTING
        self._reset_pending = True
        self.close()

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None


class SimulatorSource(Source):
    """The built-in simulator at the real packet rate, one packet per read."""

    def __init__(self, sim: Simulator, stop: threading.Event | None = None) -> None:
        self.name = f"simulate:{sim.source}"
        self.sim = sim
        self._stop = stop or threading.Event()
        self._i = 0
        self._next = time.monotonic()

    def read(self) -> tuple[int, Chunk]:
        delay = self._next - time.monotonic()
        if delay > 0 and self._stop.wait(delay):
            return time.time_ns(), b""
        self._next += PACKET_PERIOD_S
        if self._next < time.monotonic() - 1.0:  # fell far behind (suspended): don't burst
            self._next = time.monotonic()
        packet = self.sim.packet(self._i)
        self._i += 1
        return time.time_ns(), packet


class ReplaySource(Source):
    """A recording or raw capture, paced as recorded (``speed`` times faster; 0 = at once).
    Raw captures have no times: they are paced at one packet per controller loop."""

    def __init__(self, path: str, speed: float = 1.0, loop: bool = False,
                 stop: threading.Event | None = None) -> None:
        self.name = f"replay:{path}"
        self.path = path
        self.speed = speed
        self.loop = loop
        self._stop = stop or threading.Event()
        try:  # a missing or unreadable file is a start-up error
            with open(capture_files(path)[0], "rb"):
                pass
        except (CaptureError, OSError) as e:
            raise SourceError(str(e)) from None
        self._items = self._iter()
        self._origin: float | None = None  # set on the first read, after any start-up wait
        self._first_t: int | None = None
        self._n = 0

    def _iter(self) -> Iterator[tuple[int | None, Chunk]]:
        """(recorded time, or None for a raw capture, and the data or RESET). A damaged
        stretch of the recording is logged where the reader finds it, on the first pass."""
        damage: list[Damage] = []  # found and not yet logged

        def tell() -> None:
            for d in damage:
                log.warning("%s", d)
            damage.clear()

        first = True
        while True:
            for t, data in read_chunks(self.path, damage if first else None):
                tell()
                if t == 0 and not isinstance(data, Reset):
                    for i in range(0, len(data), PACKET_SIZE):
                        yield None, data[i:i + PACKET_SIZE]
                else:
                    yield t, data
            tell()  # a torn tail is found after the last record
            first = False
            if not self.loop:
                return
            yield None, RESET  # between loops, as after a reconnect

    def read(self) -> tuple[int, Chunk]:
        if self.state is SourceState.FINISHED:
            self._stop.wait(READ_TIMEOUT_S)
            return time.time_ns(), b""
        try:
            t, data = next(self._items)
        except StopIteration:
            self.state = SourceState.FINISHED
            log.info("%s: replay finished", self.path)
            return time.time_ns(), b""
        except CaptureError as e:
            self.state, self.error = SourceState.FINISHED, str(e)
            log.warning("%s", e)
            return time.time_ns(), b""
        if isinstance(data, Reset):
            self._first_t, self._n, self._origin = None, 0, time.monotonic()
            return time.time_ns(), RESET
        if self._origin is None:
            self._origin = time.monotonic()
        if self.speed > 0:
            if t is None:
                self._n += 1
                target = self._origin + self._n * PACKET_PERIOD_S / self.speed
            else:
                if self._first_t is None:
                    self._first_t, self._origin = t, time.monotonic()
                target = self._origin + (t - self._first_t) / 1e9 / self.speed
            delay = target - time.monotonic()
            if delay > 0:
                self._stop.wait(min(delay, 10.0))
        return time.time_ns(), data


def default_name(source: Source) -> str:
    """Host plus device, readable and unique per port: ``robot-pc-ttyUSB0``."""
    host = socket.gethostname().split(".")[0] or "host"
    if isinstance(source, SerialSource):
        dev = source.url.rstrip("/").split("/")[-1].split(":")[-1] or "serial"
    elif isinstance(source, SimulatorSource):
        dev = "sim"
    else:
        dev = "replay"
    raw = f"{host}-{dev}"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in raw)
