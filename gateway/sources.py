"""Where the bytes come from: a serial device (or any pyserial URL), the simulator, a replay.

Each source is read from one thread with ``read()``, which returns ``(rx_time_ns, data)``;
``data`` is b"" when nothing arrived within a short timeout, and ``RESET`` where the device
was reopened, after which the caller starts the decoder afresh. A source never raises
for a lost device: it reports its ``state`` and recovers by itself. Only a problem the user must
fix (permission denied, a port another program holds) raises ``SourceError`` at start.
"""

from __future__ import annotations

import bisect
import errno
import logging
import math
import os
import select
import socket
import threading
import time
from array import array
from enum import Enum
from typing import Any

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
from ifi_client.protocol.stream import StreamDecoder, UndefinedFrameReceived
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


class Jumped:
    """``ReplaySource.read``'s word that a seek moved the position: what the decoder holds is
    decided now, so nothing from before the jump is published after it."""


JUMPED = Jumped()

#: Packets a replay indexes at most (34 bytes each: about 14 hours at 40 Hz in 70 MB).
MAX_REPLAY_PACKETS = 2_000_000
MAX_GAP_S = 10.0  # a longer silence in a recording is replayed as this long
#: Bounds on what a command may ask (``speed``, ``step``).
MIN_SPEED, MAX_SPEED = 0.01, 100.0


class ReplayRefused(Exception):
    """A command the replay cannot carry out; the text says why, in one line."""


class PlayState(str, Enum):
    """Health's ``replay.state``."""

    PLAYING = "playing"
    PAUSED = "paused"
    ENDED = "ended"

    def __str__(self) -> str:
        return self.value


class ReplaySource(Source):
    """A recording or raw capture, replayed packet by packet, as recorded (``speed`` times
    faster; 0 = at once); raw captures have no times and go at one packet per controller loop.

    The file is indexed when the source opens: a decoder with the gateway's settings (mode,
    team hint, ``confirm``) runs over it once and keeps each packet it accepts (its 26 bytes
    and its recorded time, 34 bytes a packet; an hour indexes in a fraction of a second).
    Each read then returns one whole packet, so a position is a packet index, a pause or a
    step falls between packets, and a seek cannot glue half a packet to another: the noise
    the recording holds was the first decoder's to drop. Damage is logged once, at indexing.

    ``pause``, ``resume``, ``step``, ``seek_packet``, ``seek_seconds`` and ``set_speed`` may be
    called from any thread (a command's); ``read`` from the reader's alone.
    """

    def __init__(self, path: str, speed: float = 1.0, loop: bool = False,
                 stop: threading.Event | None = None, source: str = "auto",
                 team: int | None = None, channel: int | None = None,
                 confirm: bool = False) -> None:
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
        self.bytes_scanned = 0
        self._raw = bytearray()
        self._times = array("q")  # recorded ns; 0 throughout for a raw capture
        self._resets: set[int] = set()  # packets the source was reopened before, in the file
        self._index(StreamDecoder(source=source, team=team, channel=channel, confirm=confirm,
                                  build=_keep))
        self.length = len(self._times)
        self._timed = self.length > 0 and self._times[0] != 0
        self._lock = threading.Lock()
        self._kick = threading.Event()  # a command or wake(): a waiting read looks again
        self._pos = 0  # the next packet
        self._paused = False
        self._steps = 0  # packets a step still lets out while paused
        self._jumped = False
        self._reset_told = -1  # the position whose recorded reset was returned
        self._gen = 0  # counts commands: a read that waited across one starts over
        self._anchor: tuple[float, int] | None = None  # (monotonic, packet) pacing runs from
        self._finished_told = False

    # -- indexing -----------------------------------------------------------------------------

    def _index(self, decoder: StreamDecoder) -> None:
        damage: list[Damage] = []
        raw, times = self._raw, self._times

        def take(events: list[Any]) -> None:
            for e in events:
                if isinstance(e, tuple):
                    packet, t = e
                elif isinstance(e, UndefinedFrameReceived):
                    packet, t = e.raw, e.rx_time_ns
                else:
                    continue
                raw.extend(packet)
                times.append(t)

        try:
            for t, data in read_chunks(self.path, damage):
                for d in damage:
                    log.warning("%s", d)
                damage.clear()
                if isinstance(data, Reset):
                    take(decoder.reset())
                    self._resets.add(len(times))
                    continue
                self.bytes_scanned += len(data)
                take(decoder.receive_data(data, t))
                if len(times) >= MAX_REPLAY_PACKETS:
                    log.warning("%s: replaying its first %d packets only", self.path,
                                MAX_REPLAY_PACKETS)
                    break
            else:
                take(decoder.end_of_stream())
        except CaptureError as e:
            self.error = str(e)
            log.warning("%s", e)
            take(decoder.end_of_stream())
        for d in damage:  # a torn tail is found after the last record
            log.warning("%s", d)
        del raw[MAX_REPLAY_PACKETS * PACKET_SIZE:], times[MAX_REPLAY_PACKETS:]

    # -- where the replay is ------------------------------------------------------------------

    def offset_of(self, index: int) -> float:
        """Seconds from the file's first packet to packet ``index``."""
        if self.length == 0:
            return 0.0
        index = min(index, self.length - 1)
        if self._timed:
            return max(0.0, (self._times[index] - self._times[0]) / 1e9)
        return index * PACKET_PERIOD_S

    @property
    def duration_s(self) -> float:
        return self.offset_of(self.length - 1)

    @property
    def position(self) -> int:
        return self._pos

    def play_state(self) -> PlayState:
        if self._pos >= self.length:
            return PlayState.ENDED
        return PlayState.PAUSED if self._paused else PlayState.PLAYING

    # -- commands -----------------------------------------------------------------------------

    def _changed(self) -> None:
        """Under the lock: pacing starts afresh and a waiting read looks again."""
        self._gen += 1
        self._anchor = None
        self._kick.set()

    def pause(self) -> None:
        with self._lock:
            self._paused, self._steps = True, 0
            self._changed()

    def resume(self) -> None:
        with self._lock:
            if self._pos >= self.length and not self.loop:
                raise ReplayRefused("the replay is at its end: seek back first")
            self._paused, self._steps = False, 0
            self._changed()

    def step(self, count: int) -> None:
        """Let ``count`` more packets out, then stay paused."""
        with self._lock:
            if self._pos >= self.length and not self.loop:
                raise ReplayRefused("the replay is at its end: seek back first")
            if not 1 <= count <= max(1, self.length):
                raise ReplayRefused(f"step takes 1 to {self.length} packets, not {count}")
            self._paused, self._steps = True, count
            self._changed()

    def seek_packet(self, index: int) -> None:
        """Go to packet ``index``: the next packet out is that one."""
        with self._lock:
            if not 0 <= index < self.length:
                raise ReplayRefused(f"packet #{index} is not in the file (#0 to "
                                    f"#{self.length - 1})")
            self._pos, self._steps, self._jumped = index, 0, True
            if self.state is SourceState.FINISHED:
                self.state, self._finished_told = SourceState.OPEN, False
            self._changed()

    def seek_seconds(self, seconds: float) -> int:
        """Go to the first packet at or after ``seconds`` from the file's start; returns it."""
        duration = self.duration_s
        if not 0 <= seconds <= duration:
            raise ReplayRefused(f"the file lasts {duration:.3f} s: seek 0 to that, "
                                f"not {seconds:g}")
        if self._timed:
            index = bisect.bisect_left(self._times, self._times[0] + round(seconds * 1e9))
        else:
            index = math.ceil(seconds / PACKET_PERIOD_S - 1e-9)
        index = min(index, self.length - 1)
        self.seek_packet(index)
        return index

    def set_speed(self, speed: float) -> None:
        if not MIN_SPEED <= speed <= MAX_SPEED:
            raise ReplayRefused(f"speed must be {MIN_SPEED:g} to {MAX_SPEED:g}, not {speed:g}")
        with self._lock:
            self.speed = speed
            self._changed()

    def wake(self) -> None:
        self._kick.set()

    # -- the reader ---------------------------------------------------------------------------

    def _wait(self, seconds: float) -> None:
        if seconds > 0 and self._kick.wait(seconds):
            self._kick.clear()

    def read(self) -> tuple[int, Chunk | Jumped]:
        with self._lock:
            gen, pos = self._gen, self._pos
            if self._jumped:
                self._jumped, self._reset_told = False, -1
                return time.time_ns(), JUMPED
            if pos >= self.length:
                if self.loop and self.length:
                    self._pos, self._reset_told = 0, -1
                    self._changed()
                    return time.time_ns(), RESET  # between loops, as after a reconnect
                if self.state is not SourceState.FINISHED:
                    self.state = SourceState.FINISHED
                    if not self._finished_told:
                        self._finished_told = True
                        log.info("%s: replay finished", self.path)
                    return time.time_ns(), b""
                held = True
            else:
                held = self._paused and self._steps == 0
            if not held and pos in self._resets and self._reset_told != pos:
                self._reset_told = pos
                return time.time_ns(), RESET  # where the recorded source was reopened
            delay = 0.0 if held else self._due(pos)
        if held:
            self._wait(READ_TIMEOUT_S)
            return time.time_ns(), b""
        if delay > 0:
            self._wait(min(delay, READ_TIMEOUT_S))
        with self._lock:
            # A command while waiting, or not due yet (a long wait is taken in pieces, so a
            # command or a stop is heard within READ_TIMEOUT_S): look again next read.
            if gen != self._gen or self._stop.is_set() or self._due(pos) > 0.001:
                return time.time_ns(), b""
            self._pos = pos + 1
            if self._paused:
                self._steps -= 1
        return time.time_ns(), bytes(self._raw[pos * PACKET_SIZE:(pos + 1) * PACKET_SIZE])

    def _due(self, pos: int) -> float:
        """Under the lock: seconds until packet ``pos`` is due, by the pacing anchor (set
        here when there is none: after a command, pacing runs from the packet it finds)."""
        if self.speed <= 0:
            return 0.0
        now = time.monotonic()
        if self._anchor is None:
            self._anchor = (now, pos)
        start, first = self._anchor
        delay = start + (self.offset_of(pos) - self.offset_of(first)) / self.speed - now
        if delay > MAX_GAP_S:  # a long silence in the recording: replayed shorter
            self._anchor = (now + MAX_GAP_S, pos)
            delay = MAX_GAP_S
        return delay


def _keep(kind: str, raw: bytes, seq: int, rx_time_ns: int) -> tuple[bytes, int]:
    """The indexing decoder's ``build``: the packet's bytes and recorded time, nothing more."""
    return raw, rx_time_ns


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
