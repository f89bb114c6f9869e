"""Sans-IO decoder for the Dashboard port: bytes in, frames and events out.

No clock, no port, no Zenoh: the caller passes bytes in whatever pieces its reads return, with
the time they arrived, and gets back a list of ``Event`` objects in stream order: the decoded
frames (``Frame`` is an ``Event``, stamped with ``seq`` and that time) and events for
everything else. Wire data never makes it raise.

How it keeps sync. The line has no checksum and no escaping, and ``FF FF`` appears inside data
(unplugged joysticks read 255; PWMs sit at 255), so a marker alone proves nothing. The decoder
is in one of two states:

* Hunting. Each ``FF FF`` is a candidate. A candidate is accepted only as the start of a chain
  of ``LOCK_PACKETS`` packets spaced exactly 26 bytes apart, each with the marker, one team
  number, a frame type allowed by the mode, and a packet number that advances by 1 to
  ``MAX_PACKET_STEP``. Before accepting, every other candidate in the next 25 bytes is tried
  too: when a repeated ``FF FF`` in the data forms a second plausible chain, the two are
  compared over up to ``RESOLVE_PACKETS`` packets (longer valid run first, then more packet
  numbers advancing by exactly 1). A rejected candidate is retried from its next byte, as
  rust-mavlink and gpsd do, so a real packet hidden behind a false marker is never lost.
  Hunting emits the whole verified chain at once, so no packet is lost to locking.
* Locked. The next packet must start exactly 26 bytes on; it is checked (marker, team, packet
  number step, frame type) and emitted the moment its 26th byte arrives. Any failed check drops
  the lock and hunting resumes from the byte after the start of the last accepted packet, since
  a dropped byte may have made that packet's tail the start of the next one.

Bytes are accounted exactly: ``bytes_in == 26 * (packets + held) + bytes_discarded -
bytes_shared + pending`` where ``held`` counts accepted packets an ``auto`` stream still holds
while it detects the mode, and ``bytes_shared`` counts bytes that ended up in two accepted
packets (a packet that began inside a damaged one). Memory is bounded: between calls the
decoder keeps at most a few hundred bytes (the rival window plus the longest comparison, or
the backfill window) and at most ``DETECT_PACKETS`` held packets.

The source mode: ``rc`` and ``oi`` are fixed; ``auto`` holds the first accepted packets until
the frame-type bits either change (RC: three interlaced frames) or stay constant for
``DETECT_PACKETS`` packets (OI), then releases them all decoded in the detected layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

from ifi_client.protocol.layout import (
    CTRL_A_OFFSET,
    CTRL_B_OFFSET,
    CTRL_C_OFFSET,
    PACKET_NUMBER_OFFSET,
    PACKET_SIZE,
    SYNC,
    TYPE_UNDEFINED,
    SourceMode,
    frame_type,
)
from ifi_client.protocol.messages import DEFAULT_BATTERY_SCALE, Event
from ifi_client.protocol.packet import decode_packet

LOCK_PACKETS = 3
RESOLVE_PACKETS = 8
DETECT_PACKETS = 6
RIVAL_WINDOW = 2 * 26  # bytes after a valid candidate searched for a better phase
BACKFILL_BYTES = 6 * 26  # how far back stranded packets are looked for
MAX_PACKET_STEP = 8  # a few whole packets may be lost on the radio link

SOURCES = tuple(m.value for m in SourceMode)


@dataclass(frozen=True, slots=True)
class UndefinedFrameReceived(Event):
    """A packet in sync whose frame-type bits are the undefined combination (CTRL_C bit 7 set,
    CTRL_A bit 4 clear). It takes a sequence number like any accepted packet."""

    seq: int
    team: int
    raw: bytes
    rx_time_ns: int


@dataclass(frozen=True, slots=True)
class BytesDiscarded(Event):
    count: int


@dataclass(frozen=True, slots=True)
class SyncAcquired(Event):
    team: int
    packets: int  # the chain that proved it


@dataclass(frozen=True, slots=True)
class SyncLost(Event):
    reason: str


@dataclass(frozen=True, slots=True)
class TeamChanged(Event):
    old: int
    new: int


@dataclass(frozen=True, slots=True)
class SourceDetected(Event):
    source: SourceMode  # RC or OI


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

    @property
    def packets_total(self) -> int:
        return sum(self.packets.values())


class _NeedData:
    """The type of ``NEED_DATA``: a check that cannot be decided on the bytes so far."""

    _instance: _NeedData | None = None

    def __new__(cls) -> _NeedData:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "NEED_DATA"

    def __bool__(self) -> bool:
        raise TypeError("NEED_DATA has no truth value: compare with `is NEED_DATA`")


NEED_DATA: Final = _NeedData()


class StreamDecoder:
    """Turns a Dashboard-port byte stream into frames. See the module docstring."""

    def __init__(
        self,
        source: SourceMode | str = SourceMode.AUTO,
        battery_scale: float = DEFAULT_BATTERY_SCALE,
        first_seq: int = 0,
    ) -> None:
        try:
            self.source = SourceMode(source)
        except ValueError:
            valid = ", ".join(SOURCES)
            raise ValueError(f"source must be one of {valid}, not {source!r}") from None
        self.detected: SourceMode | None = None if self.source is SourceMode.AUTO else self.source
        self.battery_scale = battery_scale
        self.stats = DecoderStats()
        self.next_seq = first_seq
        self.team: int | None = None
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._pos = 0  # next candidate start, index into _buf
        self._acct = 0  # bytes of _buf before this index are accounted for
        self._locked = False
        self._last_start = -1  # index of the last accepted packet, while locked
        self._last_pn = 0
        self._channel = 0
        self._prev_team: int | None = None  # team of the lock last lost, for backfill
        self._oi_type = -1  # the constant frame type of an OI stream
        self._held: list[tuple[int, bytes, int]] = []  # auto mode, undecided: (seq, raw, time)
        self._chunk_ends: list[tuple[int, int]] = []  # (stream offset of end, rx time)
        self._eof = False

    # -- public -------------------------------------------------------------------------------

    @property
    def locked(self) -> bool:
        return self._locked

    @property
    def pending(self) -> int:
        """Bytes received but not yet accounted as framed or discarded."""
        return len(self._buf) - self._acct

    @property
    def held(self) -> int:
        """Accepted packets an ``auto`` stream holds until the mode is detected."""
        return len(self._held)

    def receive_data(
        self, data: bytes | bytearray | memoryview, rx_time_ns: int = 0
    ) -> list[Event]:
        """Feed bytes that arrived at ``rx_time_ns``; returns, in stream order, a ``Frame`` for
        each packet they complete and an ``Event`` for everything else."""
        events: list[Event] = []
        if not data:
            return events
        self._buf += data
        self.stats.bytes_in += len(data)
        self._chunk_ends.append((self._base + len(self._buf), rx_time_ns))
        self._process(events, rx_time_ns)
        self._trim(events)
        return events

    def _process(self, events: list, rx_time_ns: int) -> None:
        while True:
            if self._locked:
                self._run_locked(events, rx_time_ns)
                if self._locked:
                    return
            elif not self._hunt(events):
                return

    def end_of_stream(self) -> list[Event]:
        """The input has ended (end of a capture): decide everything still waiting on bytes
        that will never come. Held packets of an undecided ``auto`` stream are released as RC
        unless three or more of them share one frame type, which only an OI stream does."""
        events: list[Event] = []
        self._eof = True
        try:
            self._process(events, self._chunk_ends[-1][1] if self._chunk_ends else 0)
        finally:
            self._eof = False
        if self._held:
            types = {frame_type(r) for _, r, _ in self._held}
            oi = len(types) == 1 and len(self._held) >= 3
            self._decide(SourceMode.OI if oi else SourceMode.RC, events)
        # Nothing more is coming: drop what is left, and the lock with it, so bytes fed after
        # this start afresh instead of completing a packet that was already given up on.
        self._drop_buffer(events)
        self._locked = False
        return events

    def reset(self) -> list:
        """Forget partial bytes and the lock (after a reconnect), keeping counters, sequence
        numbers and the detected mode, so no half packet is glued to new bytes."""
        events: list[Event] = []
        if self._locked:
            self._lose_lock(events, "reset")
        self._drop_buffer(events)
        return events

    def _drop_buffer(self, events: list) -> None:
        self._discard_to(len(self._buf), events)
        self._base += len(self._buf)
        self._buf.clear()
        self._pos = self._acct = 0
        self._last_start = -1
        self._chunk_ends.clear()

    # -- locked -------------------------------------------------------------------------------

    def _run_locked(self, events: list, rx_time_ns: int) -> None:
        """The live path: check and decode each packet as its 26th byte arrives."""
        buf = self._buf
        n = len(buf)
        team = self.team
        assert team is not None
        team_hi = team >> 8
        team_lo = team & 0xFF
        last_pn = self._last_pn
        channel = self._channel
        oi_type = self._oi_type
        holding = self.detected is None
        is_oi = self.detected is SourceMode.OI
        scale = self.battery_scale
        counts = self.stats.packets
        start = q = self._last_start + PACKET_SIZE
        # Packets that were already complete before this chunk (bytes held back while a lock
        # was being proven) keep the time their last byte arrived.
        ends = self._chunk_ends
        earlier_end = ends[-2][0] - self._base if len(ends) > 1 else -1
        reason = ""
        while q + PACKET_SIZE <= n:
            if buf[q] != 0xFF or buf[q + 1] != 0xFF:
                reason = "sync marker"
            elif buf[q + CTRL_B_OFFSET] != team_lo or buf[q + CTRL_A_OFFSET] & 0x0F != team_hi:
                reason = "team"
            elif buf[q + CTRL_C_OFFSET] & 0x3F != channel:
                reason = "channel"
            elif not 0 < (buf[q + PACKET_NUMBER_OFFSET] - last_pn) & 0xFF <= MAX_PACKET_STEP:
                reason = "packet number"
            elif oi_type >= 0 and (buf[q + CTRL_C_OFFSET] >> 6 & 2
                                   | buf[q + CTRL_A_OFFSET] >> 4 & 1) != oi_type:
                reason = "frame type"
            else:
                last_pn = buf[q + PACKET_NUMBER_OFFSET]
                t = rx_time_ns if q + PACKET_SIZE > earlier_end else self._time_at(q + PACKET_SIZE)
                if holding:
                    self._accept(q, events, t)
                    holding = self.detected is None
                    is_oi = self.detected is SourceMode.OI
                    oi_type = self._oi_type
                else:
                    # Packets in lock are contiguous: nothing to discard, nothing shared.
                    raw = bytes(buf[q:q + PACKET_SIZE])
                    seq = self.next_seq
                    self.next_seq = seq + 1
                    frame = decode_packet(raw, is_oi, seq, t, scale)
                    if frame is None:
                        counts["undefined"] += 1
                        events.append(UndefinedFrameReceived(seq, team, raw, t))
                    else:
                        counts[frame.FRAME] += 1
                        events.append(frame)
                q += PACKET_SIZE
                continue
            break
        if q != start:
            self._last_start = q - PACKET_SIZE
            self._acct = self._pos = q
        self._last_pn = last_pn
        if not reason and q + 2 <= n and (buf[q] != 0xFF or buf[q + 1] != 0xFF):
            reason = "sync marker"  # don't wait for the rest of a lost packet
        if reason:
            self._lose_lock(events, reason)

    def _lose_lock(self, events: list, reason: str) -> None:
        self._locked = False
        self._prev_team = self.team
        self.stats.resyncs += 1
        self.stats.candidates_rejected += 1
        events.append(SyncLost(reason))
        self._pos = self._last_start + 1

    # -- hunting ------------------------------------------------------------------------------

    def _hunt(self, events: list) -> bool:
        """Look for a chain; returns True once locked, False when more bytes are needed."""
        buf = self._buf
        while True:
            p = buf.find(SYNC, self._pos)
            if p < 0:
                self._pos = max(self._pos, len(buf) - 1)
                return False
            self._pos = p
            chain = self._is_chain(p)
            if chain is NEED_DATA:
                return False
            if not chain:
                self.stats.candidates_rejected += 1
                self._pos = p + 1
                continue
            best = self._resolve(p)
            if best is NEED_DATA:
                return False
            start, count = best
            team = self._team_at(start)
            if team == 0xFFF or (self.team is not None and team != self.team):
                # Another robot, or a phase made of data bytes: demand the longer proof first.
                count = self._valid_run(start, RESOLVE_PACKETS)
                if count is NEED_DATA:
                    return False
                if self._score(start, count)[:2] < (RESOLVE_PACKETS, RESOLVE_PACKETS - 2):
                    self.stats.candidates_rejected += 1
                    self._pos = p + 1
                    continue
            self._lock(start, count, events)
            return True

    def _is_chain(self, p: int) -> bool | _NeedData:
        """Whether ``p`` starts a chain of ``LOCK_PACKETS`` consistent packets; None if the
        bytes so far are consistent but too few to tell: NEED_DATA."""
        count = self._valid_run(p, LOCK_PACKETS)
        return NEED_DATA if count is NEED_DATA else count == LOCK_PACKETS

    def _valid_run(self, p: int, limit: int, partial: bool = False) -> int | _NeedData:
        """How many consistent packets follow from ``p`` (up to ``limit``), or NEED_DATA when the
        run is still consistent but the buffer ends before ``limit`` packets (unless
        ``partial`` or at end of stream: then the count so far)."""
        buf = self._buf
        n = len(buf)
        src = self.detected
        team = -1
        channel = -1
        types: set[int] = set()
        last_pn = -1
        for i in range(limit):
            q = p + i * PACKET_SIZE
            if q + PACKET_SIZE > n:
                # Reject early on what has arrived, so hunting through noise never stalls.
                if q + 2 <= n and (buf[q] != 0xFF or buf[q + 1] != 0xFF):
                    return i
                if q + CTRL_B_OFFSET < n and team >= 0 and (
                        (buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | buf[q + CTRL_B_OFFSET]) != team:
                    return i
                return i if partial or self._eof else NEED_DATA
            if buf[q] != 0xFF or buf[q + 1] != 0xFF:
                return i
            t = (buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | buf[q + CTRL_B_OFFSET]
            c = buf[q + CTRL_C_OFFSET] & 0x3F
            if team < 0:
                team, channel = t, c
            elif t != team or c != channel:
                return i
            pn = buf[q + PACKET_NUMBER_OFFSET]
            if last_pn >= 0 and not 0 < (pn - last_pn) & 0xFF <= MAX_PACKET_STEP:
                return i
            last_pn = pn
            ft = frame_type(buf, q)
            if src is SourceMode.RC and ft == TYPE_UNDEFINED:
                return i
            types.add(ft)
            if src is SourceMode.OI and len(types) > 1:
                return i
        return limit

    def _team_at(self, q: int) -> int:
        return (self._buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | self._buf[q + CTRL_B_OFFSET]

    def _score(self, p: int, count: int) -> tuple[int, int, int, bool]:
        """Longer valid run first; then packet numbers stepping by exactly 1; then, in an RC
        stream, frame types that rotate; then a team that is not 4095, the value a phase made
        of FF bytes reads."""
        buf = self._buf
        starts = range(p, p + count * PACKET_SIZE, PACKET_SIZE)
        ones = sum(
            1 for q in starts[1:]
            if (buf[q + PACKET_NUMBER_OFFSET] - buf[q - PACKET_SIZE + PACKET_NUMBER_OFFSET])
            & 0xFF == 1
        )
        kinds = len({frame_type(buf, q) for q in starts}) if self.detected is SourceMode.RC else 0
        return count, ones, kinds, self._team_at(p) != 0xFFF

    def _resolve(self, p: int) -> tuple[int, int] | _NeedData:
        """``p`` starts a valid chain; pick between it and any rival phase that starts within
        the next two packets (the first true packet after ``p`` may be the damaged one)."""
        buf = self._buf
        rivals = []
        end = p + RIVAL_WINDOW
        q = buf.find(SYNC, p + 1, end + 1)
        while 0 <= q < end:
            if (q - p) % PACKET_SIZE == 0:  # p's own next packet, not a rival phase
                q = buf.find(SYNC, q + 1, end + 1)
                continue
            chain = self._is_chain(q)
            if chain is NEED_DATA:
                return NEED_DATA
            if chain:
                rivals.append(q)
            q = buf.find(SYNC, q + 1, end + 1)
        if not rivals:
            return p, LOCK_PACKETS
        finished: list[tuple[tuple[int, int, int, bool], int]] = []
        still_open: list[tuple[int, int]] = []
        for cand in [p, *rivals]:
            count = self._valid_run(cand, RESOLVE_PACKETS)
            if count is NEED_DATA:
                still_open.append((self._valid_run(cand, RESOLVE_PACKETS, partial=True), cand))
            else:
                finished.append((self._score(cand, count), cand))
        if still_open:
            # Decide early when one run is still going and already outlasts every other.
            best_done = max((score[0] for score, _ in finished), default=0)
            if len(still_open) == 1 and still_open[0][0] > best_done:
                count, start = still_open[0]
                return start, count
            return NEED_DATA
        (count, *_), start = max(finished, key=lambda f: (f[0], -f[1]))
        return start, count

    def _lock(self, start: int, count: int, events: list) -> None:
        buf = self._buf
        team = (buf[start + CTRL_A_OFFSET] & 0x0F) << 8 | buf[start + CTRL_B_OFFSET]
        if self.team is not None and team != self.team:
            self.stats.team_changes += 1
            events.append(TeamChanged(self.team, team))
        self.team = team
        self._channel = buf[start + CTRL_C_OFFSET] & 0x3F
        self.stats.locks += 1
        events.append(SyncAcquired(team, count))
        if self.detected is SourceMode.OI and self._oi_type < 0:
            self._oi_type = frame_type(buf, start)
        self._locked = True
        self._backfill(start, team, events)
        for i in range(count):
            q = start + i * PACKET_SIZE
            self._accept(q, events, self._time_at(q + PACKET_SIZE))
        self._last_pn = buf[self._last_start + PACKET_NUMBER_OFFSET]

    def _backfill(self, start: int, team: int, events: list) -> None:
        """Recover packets stranded between the lost lock and the new one (each too close to
        damage on both sides to form a chain of its own). A stranded packet must carry the
        marker and the same team, and a packet number between the two locks' numbers."""
        if self._prev_team != team:
            return
        buf = self._buf
        lo_pn = self._last_pn
        hi_pn = buf[start + PACKET_NUMBER_OFFSET]
        span = (hi_pn - lo_pn) & 0xFF
        if not 1 < span <= 2 * MAX_PACKET_STEP:
            return
        q = buf.find(SYNC, max(self._last_start + 1, 0), start - PACKET_SIZE + 2)
        while 0 <= q <= start - PACKET_SIZE:
            step = (buf[q + PACKET_NUMBER_OFFSET] - lo_pn) & 0xFF
            ft = frame_type(buf, q)
            if (self._team_at(q) == team and 0 < step < span
                    and buf[q + CTRL_C_OFFSET] & 0x3F == self._channel
                    and not (self.detected is SourceMode.RC and ft == TYPE_UNDEFINED)
                    and (self._oi_type < 0 or ft == self._oi_type)):
                self._accept(q, events, self._time_at(q + PACKET_SIZE))
                lo_pn = buf[q + PACKET_NUMBER_OFFSET]
                span -= step
                q = buf.find(SYNC, q + PACKET_SIZE, start - PACKET_SIZE + 2)
            else:
                q = buf.find(SYNC, q + 1, start - PACKET_SIZE + 2)

    # -- accepting packets --------------------------------------------------------------------

    def _accept(self, q: int, events: list, rx_time_ns: int) -> None:
        if q > self._acct:
            self._discard_to(q, events)
        elif q < self._acct:
            self.stats.bytes_shared += self._acct - q
        self._acct = q + PACKET_SIZE
        self._last_start = q
        self._pos = q + PACKET_SIZE
        raw = bytes(self._buf[q:q + PACKET_SIZE])
        seq = self.next_seq
        self.next_seq = seq + 1
        if self.detected is None:
            self._hold(seq, raw, rx_time_ns, events)
        else:
            self._emit(seq, raw, rx_time_ns, events)

    def _emit(self, seq: int, raw: bytes, rx_time_ns: int, events: list) -> None:
        frame = decode_packet(raw, self.detected is SourceMode.OI, seq, rx_time_ns,
                              self.battery_scale)
        if frame is None:
            self.stats.packets["undefined"] += 1
            events.append(UndefinedFrameReceived(seq, (raw[7] & 0x0F) << 8 | raw[9], raw,
                                                 rx_time_ns))
        else:
            self.stats.packets[frame.FRAME] += 1
            events.append(frame)

    def _hold(self, seq: int, raw: bytes, rx_time_ns: int, events: list) -> None:
        self._held.append((seq, raw, rx_time_ns))
        types = {frame_type(r) for _, r, _ in self._held}
        if len(types) > 1:
            self._decide(SourceMode.RC, events)
        elif len(self._held) >= DETECT_PACKETS:
            self._decide(SourceMode.OI, events)

    def _decide(self, source: SourceMode, events: list) -> None:
        self.detected = source
        if source is SourceMode.OI:
            self._oi_type = frame_type(self._held[0][1])
        events.append(SourceDetected(source))
        held, self._held = self._held, []
        for item in held:
            self._emit(*item, events)

    # -- bookkeeping --------------------------------------------------------------------------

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

    def _trim(self, events: list) -> None:
        """Drop bytes no candidate can need, keeping the memory bound."""
        # A lock keeps the last packet's tail; hunting keeps what backfill may need.
        floor = self._last_start + 1
        keep = floor if self._locked else max(min(floor, self._pos), self._pos - BACKFILL_BYTES)
        if keep <= 0:
            return
        self._discard_to(keep, events)
        del self._buf[:keep]
        self._base += keep
        self._pos -= keep
        self._acct -= keep
        self._last_start -= keep
        ends = self._chunk_ends
        while len(ends) > 1 and ends[0][0] <= self._base:
            ends.pop(0)
