"""Reading raw captures and timestamped recordings, and writing recordings.

A raw capture is what ``cat /dev/ttyUSB0 > file`` writes: bytes and nothing else, so its chunks
carry no receive time (``rx_time_ns`` 0).

A recording (``serve --record DIR``) keeps every read as it happened, so a replay feeds the
decoder the same pieces at the same pace. Format, all integers little-endian:

* an 8-byte header: ``b"IFIREC"`` then format version ``0x00 0x01``;
* then records: ``u64 rx_time_ns``, ``u16 length``, ``length`` bytes of data. A record of length
  0 marks a source reset (the device was reopened): the reader yields ``(time, RESET)`` so the
  replay resets its decoder at the same point the live gateway did.

Files are written in append mode and flushed at least once a second; a crash loses at most the
last second, and a torn last record is ignored on reading.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Final

MAGIC = b"IFIREC\x00\x01"
RECORD = struct.Struct("<QH")
SUFFIX = ".ifirec"
RAW_CHUNK = 65536


@dataclass(frozen=True, slots=True)
class Reset:
    """The type of ``RESET``: the source was reopened here; start the decoder afresh."""

    def __repr__(self) -> str:
        return "RESET"


RESET: Final = Reset()

#: What a read gives: the bytes that arrived (maybe none), or RESET.
Chunk = bytes | Reset


class CaptureError(Exception):
    """A capture that cannot be read; the text is one line for the user."""


def capture_files(path: str | os.PathLike[str]) -> list[Path]:
    """The files a path names: itself, or a recording folder's files in time order."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix == SUFFIX and f.is_file())
        if not files:
            raise CaptureError(f"{p}: folder holds no {SUFFIX} recordings")
        return files
    if not p.exists():
        raise CaptureError(f"{p}: no such file")
    return [p]


def read_chunks(path: str | os.PathLike[str]) -> Iterator[tuple[int, Chunk]]:
    """Yield ``(rx_time_ns, data)`` from a raw capture, a recording or a recording folder;
    ``data`` is ``RESET`` where the source was reopened."""
    for f in capture_files(path):
        try:
            fh = open(f, "rb")
        except OSError as e:
            raise CaptureError(f"{f}: {e.strerror or e}") from None
        with fh:
            try:
                head = fh.read(len(MAGIC))
                if head == MAGIC:
                    yield from _records(fh)
                else:
                    if head:
                        yield 0, head
                    while chunk := fh.read(RAW_CHUNK):
                        yield 0, chunk
            except OSError as e:
                raise CaptureError(f"{f}: {e.strerror or e}") from None


def _records(fh: BinaryIO) -> Iterator[tuple[int, Chunk]]:
    size = RECORD.size
    while True:
        head = fh.read(size)
        if len(head) < size:
            return
        t, length = RECORD.unpack(head)
        data = fh.read(length)
        if len(data) < length:
            return  # torn by a crash or power cut
        yield t, data if length else RESET


class RecordingWriter:
    """Appends reads to size-rotated files in a folder. Not thread-safe: one writer thread."""

    def __init__(self, folder: str | os.PathLike[str], max_bytes: int = 64 << 20,
                 name_prefix: str = "ifi") -> None:
        self.folder = Path(folder)
        self.max_bytes = max_bytes
        self.name_prefix = name_prefix
        self.folder.mkdir(parents=True, exist_ok=True)
        self._fh: BinaryIO | None = None
        self._size = 0
        self._index = 0
        self.path: Path | None = None

    def _open(self, t_ns: int) -> BinaryIO:
        stamp = _utc_stamp(t_ns)
        while True:
            self._index += 1
            path = self.folder / f"{self.name_prefix}-{stamp}-{self._index:03d}{SUFFIX}"
            if not path.exists():
                break
        fh = open(path, "ab")
        fh.write(MAGIC)
        self._fh, self._size, self.path = fh, len(MAGIC), path
        return fh

    def write(self, t_ns: int, data: Chunk) -> None:
        """Record one read, or a reset. Long reads are split."""
        fh = self._fh or self._open(t_ns)
        view = memoryview(b"" if isinstance(data, Reset) else data)
        while True:
            piece = view[:0xFFFF]
            fh.write(RECORD.pack(t_ns, len(piece)))
            fh.write(piece)
            self._size += RECORD.size + len(piece)
            view = view[len(piece):]
            if not view:
                break
        if self._size >= self.max_bytes:
            self.close()

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None


def _utc_stamp(t_ns: int) -> str:
    import time

    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(t_ns / 1e9))
