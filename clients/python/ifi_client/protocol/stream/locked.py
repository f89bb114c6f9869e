"""The locked path: each packet checked where it is due (marker, team, channel and, fixed
``oi``, the type bits) and released the moment its 26th byte arrives; with ``confirm``, once the
next packet's header confirms its boundary. This is the code every packet of a healthy link
runs, so its loops keep what they read in locals; the rest goes through ``_accept``.
"""

from __future__ import annotations

from typing import Any

from ifi_client.protocol.layout import (
    CTRL_A_OFFSET,
    CTRL_B_OFFSET,
    CTRL_C_OFFSET,
    PACKET_NUMBER_OFFSET,
    PACKET_SIZE,
    RC_KINDS,
    SourceMode,
    frame_type,
)
from ifi_client.protocol.messages import Event
from ifi_client.protocol.stream.buffer import HEADER, NUMBERED_HEADER
from ifi_client.protocol.stream.events import BytesDiscarded, SyncLost, UndefinedFrameReceived
from ifi_client.protocol.stream.mode import _MASK, Mode
from ifi_client.protocol.stream.phase import FF_CHANNEL, FF_TEAM, MAX_PACKET_STEP, counts_on

_OI = SourceMode.OI
_AUTO = SourceMode.AUTO


class Locked(Mode):
    """The locked part of ``StreamDecoder``: the per-packet checks, and the packet waiting for
    its boundary under ``confirm``."""

    confirm: bool
    next_seq: int
    _pending: tuple[bytes, int, int] | None  # confirm: (raw, time, stream offset)
    _confirmed_end: int  # confirm: stream offset of the end of the last emitted packet
    _steady: bool  # locked with nothing left over: see next_packet

    def _init_locked(self) -> None:
        self._pending = None
        self._confirmed_end = 0
        self._steady = False

    def next_packet(self, data: bytes | bytearray | memoryview, rx_time_ns: int) -> Any:
        """The live path's one call a read (``serve``'s reader): when the decoder is steady
        (locked with nothing left over or held, not confirming) and ``data`` is exactly the
        next packet, in place and in rotation, the one item ``receive_data`` would return for
        it (what ``build`` made of it, or ``UndefinedFrameReceived``), and the decoder is still
        steady: ``timer()`` is None and ``bytes_wanted`` a whole packet, as before. Anything
        else is None with nothing changed, and ``receive_data`` takes the same read.

        The state it leaves is the one ``_run_locked`` and ``_trim`` would (tests/
        test_decoder.py compares both on damaged streams). It is the code every packet of a
        healthy link runs after a wake-up, where each line costs, so it reads each attribute
        once."""
        if not self._steady or len(data) != PACKET_SIZE or self.confirm:
            return None
        team = self.team
        if (data[0] != 0xFF or data[1] != 0xFF
                or (data[CTRL_A_OFFSET] & 0x0F) << 8 | data[CTRL_B_OFFSET] != team
                or data[CTRL_C_OFFSET] & 0x3F != self._channel):
            return None
        if (team == FF_TEAM and self._channel == FF_CHANNEL
                and not 0 < (data[PACKET_NUMBER_OFFSET] - self._last_pn) & 0xFF
                <= MAX_PACKET_STEP):
            return None  # the general path loses the lock: see _run_locked
        ft = data[CTRL_C_OFFSET] >> 6 & 2 | data[CTRL_A_OFFSET] >> 4 & 1
        is_oi = self.detected is _OI
        source = self.source
        if source is _OI:
            if ft != self._oi_type:
                return None
        elif source is _AUTO:
            if is_oi:
                if ft != self._oi_type:
                    return None
            elif ft == self._prev_ft or self._alt_parity >= 0:
                return None  # a repeat, or alternating layouts: the general path decides
            else:  # a change of type: RC whatever the order (see mode's holding rule)
                n = self._n
                self._hist[n & _MASK] = ft
                self._n = n + 1
                self._run_start = n
                self._prev_ft = ft
        raw = bytes(data)
        self._buf[:] = raw[1:]  # _trim keeps the packet's tail for the next marker check
        base = self._base + PACKET_SIZE
        self._base = base
        self._chunk_ends[0] = (base + PACKET_SIZE - 1, rx_time_ns)
        self._last_pn = raw[PACKET_NUMBER_OFFSET]
        stats = self.stats
        stats.bytes_in += PACKET_SIZE
        kind = "oi" if is_oi else RC_KINDS[ft]
        stats.packets[kind] += 1
        seq = self.next_seq
        self.next_seq = seq + 1
        if kind == "undefined":
            return UndefinedFrameReceived(seq, team, raw, rx_time_ns)
        return self.build(kind, raw, seq, rx_time_ns)

    def _next_in_step(self, data: bytes | bytearray | memoryview,
                      rx_time_ns: int) -> list[Event] | None:
        """``receive_data``'s short path: ``next_packet``'s item as a list, or None for the
        general path."""
        item = self.next_packet(data, rx_time_ns)
        return None if item is None else [item]

    def _run_locked(self, events: list, rx_time_ns: int) -> None:
        """The live path: check and decode each packet as its 26th byte arrives."""
        buf = self._buf
        n = len(buf)
        team = self.team
        assert team is not None
        team_hi = team >> 8
        team_lo = team & 0xFF
        channel = self._channel
        ff = team == FF_TEAM and channel == FF_CHANNEL
        fixed_oi = self._oi_type if self.source is SourceMode.OI else -1
        follow = self.source is SourceMode.AUTO
        slow = self._proving
        is_oi = self.detected is SourceMode.OI
        oi_type = self._oi_type
        hist = self._hist
        prev = self._prev_ft
        build = self.build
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
            elif ff and not counts_on(buf, q):
                reason = "packet number"  # FF bytes forge the FF phase's team, not its count
            elif fixed_oi >= 0 and (buf[q + CTRL_C_OFFSET] >> 6 & 2
                                    | buf[q + CTRL_A_OFFSET] >> 4 & 1) != fixed_oi:
                reason = "frame type"
            else:
                t = rx_time_ns if q + PACKET_SIZE > earlier_end else self._time_at(q + PACKET_SIZE)
                if follow and not slow:
                    ft = buf[q + CTRL_C_OFFSET] >> 6 & 2 | buf[q + CTRL_A_OFFSET] >> 4 & 1
                    if is_oi:
                        slow = ft != oi_type
                    elif ft == prev or self._alt_parity >= 0:
                        slow = True  # a repeat, or alternating layouts: _admit decides
                    else:  # a change of type: RC whatever the order
                        i = self._n
                        hist[i & _MASK] = ft
                        self._n = i + 1
                        self._run_start = i
                        prev = ft
                if slow:
                    # Through _admit: the layout is being proven, or this packet's is in doubt.
                    self._prev_ft = prev
                    self._acct = q  # the packets before it went out by the fast path
                    self._accept(q, events, t)
                    slow = self._proving
                    is_oi = self.detected is SourceMode.OI
                    oi_type = self._oi_type
                    prev = self._prev_ft
                else:
                    # Packets in lock are contiguous: nothing to discard, nothing shared.
                    raw = bytes(buf[q:q + PACKET_SIZE])
                    seq = self.next_seq
                    self.next_seq = seq + 1
                    kind = "oi" if is_oi else RC_KINDS[raw[CTRL_C_OFFSET] >> 6 & 2
                                                       | raw[CTRL_A_OFFSET] >> 4 & 1]
                    counts[kind] += 1
                    if kind == "undefined":
                        events.append(UndefinedFrameReceived(seq, team, raw, t))
                    else:
                        events.append(build(kind, raw, seq, t))
                q += PACKET_SIZE
                continue
            break
        self._prev_ft = prev
        if q != start:
            self._last_start = q - PACKET_SIZE
            self._acct = self._pos = q
            self._last_pn = buf[q - PACKET_SIZE + PACKET_NUMBER_OFFSET]
        if not reason and q + 2 <= n and (buf[q] != 0xFF or buf[q + 1] != 0xFF):
            reason = "sync marker"  # don't wait for the rest of a lost packet
        if reason:
            self._lose_lock(events, reason)

    def _run_locked_confirmed(self, events: list, rx_time_ns: int) -> None:
        """``confirm``: a packet waits for the next one's marker, team and channel. The common
        case (boundary where due, layout unchanged) is inlined; the rest goes through
        ``_settle`` and ``_accept``."""
        buf = self._buf
        n = len(buf)
        team = self.team
        assert team is not None
        team_hi = team >> 8
        team_lo = team & 0xFF
        channel = self._channel
        ff = team == FF_TEAM and channel == FF_CHANNEL
        header = NUMBERED_HEADER if ff else HEADER
        fixed_oi = self._oi_type if self.source is SourceMode.OI else -1
        follow = self.source is SourceMode.AUTO
        counts = self.stats.packets
        build = self.build
        ends = self._chunk_ends
        earlier_end = ends[-2][0] - self._base if len(ends) > 1 else -1
        q = self._last_start + PACKET_SIZE
        reason = ""
        while q + 2 <= n:
            if buf[q] != 0xFF or buf[q + 1] != 0xFF:
                reason = "sync marker"
                break
            if q + header > n:
                break
            if (buf[q + CTRL_B_OFFSET] != team_lo or buf[q + CTRL_A_OFFSET] & 0x0F != team_hi
                    or buf[q + CTRL_C_OFFSET] & 0x3F != channel):
                reason = "team" if self._team_at(q) != team else "channel"
            elif ff and not counts_on(buf, q):
                reason = "packet number"  # FF bytes forge the FF phase's team, not its count
            if reason:
                # The marker is where it was due, so the waiting packet is whole: the damage
                # is in the next one.
                if self._pending is not None:
                    self._settle(False, events)
                break
            pending = self._pending
            if pending is not None:  # its boundary is where it was due
                raw, t, offset = pending
                ft = raw[CTRL_C_OFFSET] >> 6 & 2 | raw[CTRL_A_OFFSET] >> 4 & 1
                is_oi = self.detected is _OI
                fast = not follow
                if follow and not self._proving:
                    if is_oi:
                        fast = ft == self._oi_type
                    elif ft != self._prev_ft and self._alt_parity < 0:
                        fast = True
                        self._record(ft)
                if fast:
                    self._pending = None
                    self._confirmed_end = offset + PACKET_SIZE
                    seq = self.next_seq
                    self.next_seq = seq + 1
                    kind = "oi" if is_oi else RC_KINDS[ft]
                    counts[kind] += 1
                    if kind == "undefined":
                        events.append(UndefinedFrameReceived(seq, team, raw, t))
                    else:
                        events.append(build(kind, raw, seq, t))
                else:
                    self._settle(False, events)
            if q + PACKET_SIZE > n:
                break
            if fixed_oi >= 0 and frame_type(buf, q) != fixed_oi:
                reason = "frame type"
                break
            t = rx_time_ns if q + PACKET_SIZE > earlier_end else self._time_at(q + PACKET_SIZE)
            # Contiguous with the packet just confirmed: nothing to discard, nothing shared.
            raw = bytes(buf[q:q + PACKET_SIZE])
            self._last_pn = raw[PACKET_NUMBER_OFFSET]
            self._last_start = q
            q += PACKET_SIZE
            self._acct = self._pos = q
            self._pending = (raw, t, self._base + q - PACKET_SIZE)
        if reason:
            self._lose_lock(events, reason)

    def _lose_lock(self, events: list, reason: str) -> None:
        self._locked = False
        self._forget_runs()
        self._prev_team = self.team
        self.stats.resyncs += 1
        self.stats.candidates_rejected += 1
        events.append(SyncLost(reason))
        self._pos = self._last_start + 1

    def _accept(self, q: int, events: list, rx_time_ns: int) -> None:
        if q > self._acct:
            self._discard_to(q, events)
        elif q < self._acct:
            self.stats.bytes_shared += self._acct - q
        self._acct = q + PACKET_SIZE
        self._last_start = q
        self._pos = q + PACKET_SIZE
        raw = bytes(self._buf[q:q + PACKET_SIZE])
        self._last_pn = raw[PACKET_NUMBER_OFFSET]
        offset = self._base + q
        if self.confirm:
            if offset < self._confirmed_end:
                # It starts inside a packet whose boundary a marker confirmed: it is the one
                # that lost a byte (and borrowed the other's last).
                self.stats.bytes_discarded += PACKET_SIZE
                events.append(BytesDiscarded(PACKET_SIZE))
                return
            pending = self._pending
            if pending is not None:
                inside = offset < pending[2] + PACKET_SIZE
                if inside and self._marker_at(pending[2] + PACKET_SIZE - self._base):
                    # The waiting one's boundary has the marker where it was due: it is
                    # whole, and this one borrowed its last bytes to make up for lost ones.
                    self.stats.bytes_discarded += PACKET_SIZE
                    events.append(BytesDiscarded(PACKET_SIZE))
                    return
                # A packet that starts inside the waiting one shows it lost a byte.
                self._settle(inside, events)
            self._pending = (raw, rx_time_ns, offset)
        else:
            self._admit(raw, rx_time_ns, offset, events)

    def _settle(self, drop: bool, events: list) -> None:
        pending = self._pending
        assert pending is not None
        self._pending = None
        if drop:
            self.stats.bytes_discarded += PACKET_SIZE
            events.append(BytesDiscarded(PACKET_SIZE))
        else:
            self._confirmed_end = pending[2] + PACKET_SIZE
            self._admit(*pending, events)
