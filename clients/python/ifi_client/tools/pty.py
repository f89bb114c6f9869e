"""``ifi-pty``: a virtual Dashboard port for legacy programs, fed from the gateway over Zenoh.

It subscribes to ``<prefix>/<team>/raw`` and writes the original packets into a
pseudo-terminal, so a program that only knows how to open a COM port reads the same byte stream
the OI sends, on any machine on the network, while the gateway keeps the only handle on the
real port. Packets go out no faster than the real line carries them (26 bytes at 19200 baud,
13.5 ms), in the order the gateway accepted them. The port is read-only: bytes the program
writes are read, discarded and counted. When the gateway goes away the port stays open and
silent; when it comes back, data resumes.

This tool keeps its own handle on the slave side open, so the terminal settings survive the
program closing and reopening it, and the master never sees a hang-up.
"""

from __future__ import annotations

import argparse
import array
import collections
import fcntl
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from collections.abc import Sequence

from ifi_client.client import TeamFollower, client_for_tool
from ifi_client.client.session import add_tool_arguments
from ifi_client.protocol.messages import RawPacket

WIRE_TIME_S = 26 * 10 / 19200  # a packet's time on a 19200 8N1 line
QUEUE = 256  # packets waiting to be written; beyond that the oldest go
PACKET = 26
MAX_BACKLOG = 40 * PACKET  # a second of packets unread by the program; older ones go


class VirtualPort:
    """A pseudo-terminal that plays packets at line pace and swallows what is written to it."""

    def __init__(self, link: str | None = None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link:
            tmp = f"{link}.new"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, link)
        self._queue: collections.deque[bytes] = collections.deque(maxlen=QUEUE)
        self._ready = threading.Condition()
        self._stop = threading.Event()
        self.written = 0
        self.dropped = 0  # no room in the terminal: nobody is reading it
        self.discarded = 0  # bytes the program wrote to us
        self._bytes_written = 0  # since the last flush, for finding a packet half read
        self._packets_written = 0
        self._recent: collections.deque[bytes] = collections.deque(
            maxlen=MAX_BACKLOG // PACKET + 2)
        self._threads = [threading.Thread(target=self._writer, name="pty-writer", daemon=True),
                         threading.Thread(target=self._reader, name="pty-reader", daemon=True)]
        for t in self._threads:
            t.start()

    def send(self, packet: bytes) -> None:
        with self._ready:
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append(packet)
            self._ready.notify()

    def _backlog(self) -> int:
        """Bytes written to the port that no program has read yet."""
        buf = array.array("i", [0])
        fcntl.ioctl(self._slave, termios.FIONREAD, buf)
        return buf[0]

    def _write_all(self, packet: bytes) -> bool:
        view = memoryview(packet)
        deadline = time.monotonic() + 0.5
        while view:
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                if time.monotonic() > deadline or self._stop.is_set():
                    return False
                select.select([], [self.master], [], 0.05)
        return True

    def _flush_stale(self, backlog: int) -> None:
        """Drop what no program has read for a second, so a program that opens the port
        later starts on current data; but finish the packet a program may be in the middle
        of, so it never reads a torn one."""
        consumed = self._bytes_written - backlog
        partial = consumed % PACKET
        current = b""
        if partial:
            back = self._packets_written - consumed // PACKET  # 1 is the last one written
            if 0 < back <= len(self._recent):
                current = self._recent[-back]
        termios.tcflush(self._slave, termios.TCIFLUSH)
        self.dropped += backlog // PACKET
        # From here the count starts again at the packet being read (if any).
        self._recent.clear()
        self._bytes_written = self._packets_written = 0
        if current and self._write_all(current[partial:]):
            self._recent.append(current)
            self._bytes_written, self._packets_written = PACKET, 1

    def _writer(self) -> None:
        next_at = 0.0
        while not self._stop.is_set():
            with self._ready:
                if not self._queue:
                    self._ready.wait(0.2)
                    continue
                packet = self._queue.popleft()
            delay = next_at - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            try:
                backlog = self._backlog()
                if backlog + len(packet) > MAX_BACKLOG:
                    self._flush_stale(backlog)
                if self._write_all(packet):
                    self.written += 1
                    self._packets_written += 1
                    self._bytes_written += len(packet)
                    self._recent.append(packet)
                else:
                    self.dropped += 1
            except OSError:
                return
            next_at = time.monotonic() + WIRE_TIME_S

    def _reader(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if not ready:
                continue
            try:
                data = os.read(self.master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                return
            self.discarded += len(data)

    def close(self) -> None:
        self._stop.set()
        with self._ready:
            self._ready.notify_all()
        for t in self._threads:
            t.join(timeout=1.0)
        if self.link and os.path.islink(self.link) and os.readlink(self.link) == self.path:
            os.unlink(self.link)
        os.close(self.master)
        os.close(self._slave)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ifi-pty",
                                 description="a virtual Dashboard port fed by ifi-gateway")
    ap.add_argument("--link", metavar="PATH", help="keep a stable symlink to the port here")
    add_tool_arguments(ap)
    args = ap.parse_args(argv)
    if args.link and os.path.exists(args.link) and not os.path.islink(args.link):
        print(f"ifi-pty: error: {args.link} exists and is not a symlink", file=sys.stderr)
        return 2
    client = client_for_tool("ifi-pty", args)
    try:
        port = VirtualPort(args.link)
    except OSError as e:
        client.close()
        print(f"ifi-pty: error: cannot create the port: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    follower = TeamFollower()

    def on_raw(msg: object) -> None:
        if isinstance(msg, RawPacket) and follower.accept(msg.team, time.monotonic()):
            port.send(msg.raw)

    client.subscribe("raw", team=args.team, callback=on_raw, history=False)
    where = f"{port.path} (link {args.link})" if args.link else port.path
    print(where, flush=True)
    print(f"ifi-pty: serving {args.prefix}/{args.team}/raw on {where}; Ctrl-C to stop",
          file=sys.stderr, flush=True)
    try:
        while not stop.wait(5.0):
            pass
    finally:
        client.close()
        port.close()
        print(f"ifi-pty: wrote {port.written} packets, dropped {port.dropped}, discarded "
              f"{port.discarded} bytes written by the program", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
