"""The decoder's bytes and their accounting: the buffer of bytes not yet framed or dropped, the
receive time of each chunk, and ``DecoderStats``.

Every byte is accounted exactly once (the rule is in ``decoder``'s docstring): ``_acct`` is the
index before which every byte of the buffer is framed or discarded, and ``_discard_to`` is the
one place that counts discarded bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ifi_client.protocol.layout import (
    CTRL_A_OFFSET,
    CTRL_B_OFFSET,
    CTRL_C_OFFSET,
    PACKET_NUMBER_OFFSET,
)
from ifi_client.protocol.stream.events import BytesDiscarded

HEADER = CTRL_C_OFFSET + 1  # marker and control bytes: what confirms a boundary
# ... and the packet number: what confirms one for the FF phase's team, which FF bytes forge
NUMBERED_HEADER = PACKET_NUMBER_OFFSET + 1


def _new_packet_counts() -> dict[str, int]:
    return {"oi": 0, "legacy": 0, "extended": 0, "status": 0, "undefined": 0}


@dataclass(slots=True)
class DecoderStats:
    """What the decoder did; the gateway's health messages are built from these."""

    bytes_in: int = 0
    bytes_discarded: int = 0
    bytes_shared: int = 0
    packets: dict[str, int] = field(default_factory=_new_packet_counts)
    locks: int = 0
    resyncs: int = 0  # locks lost
    candidates_rejected: int = 0
    team_changes: int = 0
    mode_changes: int = 0
    phases_undecided: int = 0
    # Packets published under a layout the stream turned out to have left (a jumper move's
    # first packets, as the holding rule in ``mode`` says; an alternation's before it showed).
    layout_doubtful: int = 0
    alternating: int = 0  # OI packets published as OI inside a stream of alternating layouts
    held_given_up: int = 0  # held packets decided by the timer or the end of the input
    held_dropped: int = 0  # of those, dropped: not valid in the layout in force

    @property
    def packets_total(self) -> int:
        return sum(self.packets.values())


class Buffer:
    """The buffer part of ``StreamDecoder``: its state and the bookkeeping on it."""

    stats: DecoderStats
    _buf: bytearray  # bytes not yet dropped
    _base: int  # stream offset of _buf[0]
    _pos: int  # next candidate start, index into _buf
    _acct: int  # bytes of _buf before this index are accounted for
    _chunk_ends: list[tuple[int, int]]  # (stream offset of end, rx time)

    def _init_buffer(self) -> None:
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._base = 0
        self._pos = 0
        self._acct = 0
        self._chunk_ends = []

    def _append(self, data: bytes | bytearray | memoryview, rx_time_ns: int) -> None:
        self._buf += data
        self.stats.bytes_in += len(data)
        self._chunk_ends.append((self._base + len(self._buf), rx_time_ns))

    def _discard_to(self, index: int, events: list) -> None:
        if index > self._acct:
            count = index - self._acct
            self.stats.bytes_discarded += count
            events.append(BytesDiscarded(count))
            self._acct = index

    def _time_at(self, end: int) -> int:
        """Receive time of the chunk that brought the byte before buffer index ``end``."""
        target = self._base + end
        for chunk_end, t in self._chunk_ends:
            if chunk_end >= target:
                return t
        return self._chunk_ends[-1][1]

    def _team_at(self, q: int) -> int:
        return (self._buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | self._buf[q + CTRL_B_OFFSET]

    def _marker_at(self, i: int) -> bool:
        buf = self._buf
        return i + 1 < len(buf) and buf[i] == 0xFF and buf[i + 1] == 0xFF

    def _drop_front(self, keep: int, events: list) -> None:
        """Drop the first ``keep`` bytes (any not yet accounted are discarded)."""
        self._discard_to(keep, events)
        del self._buf[:keep]
        self._base += keep
        self._pos -= keep
        self._acct -= keep
        ends = self._chunk_ends
        while len(ends) > 1 and ends[0][0] <= self._base:
            ends.pop(0)

    def _clear(self, events: list) -> None:
        """Drop every byte (any not yet accounted are discarded) and every chunk's time."""
        self._discard_to(len(self._buf), events)
        self._base += len(self._buf)
        self._buf.clear()
        self._pos = self._acct = 0
        self._chunk_ends.clear()
