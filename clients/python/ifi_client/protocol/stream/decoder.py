"""Sans-IO decoder for the Dashboard port: bytes in, frames and events out.

No clock, no port, no Zenoh: the caller passes bytes in whatever pieces its reads return, with
the time they arrived, and gets back a list of ``Event`` objects in stream order: the decoded
frames (``Frame`` is an ``Event``, stamped with ``seq`` and that time) and events for
everything else. Wire data never makes it raise.

The sync rule. The line has no checksum and no escaping, and ``FF FF`` appears inside data
(unplugged joysticks read 255; PWMs sit at 255), so a marker alone proves nothing; nor can the
packet number be required to count, since nobody has seen what a real OI puts there. A phase is
proven by structure: packets exactly 26 bytes apart, each with the marker, one team, one channel
and frame-type bits the mode allows (fixed ``rc``: never the undefined pair; fixed ``oi``: one
constant pair). The packet number is evidence only:

* a chain of ``LOCK_PACKETS`` packets whose numbers step by 1 to ``MAX_PACKET_STEP`` proves a
  first lock; without that (numbers constant, repeating, counting down, random) it takes
  ``LONG_PACKETS``. Re-locking on the team and channel already proven takes ``LOCK_PACKETS``
  whatever the numbers do; another team takes ``RESOLVE_PACKETS`` counting or ``LONG_PACKETS``.
  Team 4095 on channel 63 is what a phase of ``FF`` bytes reads, so for it the number is
  required: each packet of its runs is numbered 1 to ``MAX_PACKET_STEP`` after the one before
  (a run of ``FF`` bytes reads one constant number); a first lock takes ``RESOLVE_PACKETS``
  whose first two steps are equal (a burst a packet before a chain numbered 0 to 7 reads as
  one more packet, numbered 255); re-locking on it takes ``LOCK_PACKETS`` in step, the first
  numbered within ``MAX_GAP_PACKETS`` after the last accepted packet.
* every other candidate marker in the next ``RIVAL_WINDOW`` bytes whose phase holds for
  ``LOCK_PACKETS`` is a rival. Rivals are ranked, over ``RESOLVE_PACKETS`` packets (at least the
  proof's length), by: the proven team and channel, packet numbers stepping by exactly 1, the
  longer consistent run, rotating frame types (RC), a team that is not the FF phase's. When the
  best two are equal the comparison of the tied ones goes on for up to ``MAX_RIVAL_PACKETS``,
  deciding as soon as the data tells them apart; if it never does, nothing is published from
  any of them, hunting moves on by one packet and ``PhaseUndecided`` says so (once per
  episode).
* a rejected candidate is retried from its next byte, as rust-mavlink and gpsd do, so a real
  packet hidden behind a false marker is never lost. Hunting emits the whole proven chain at
  once, and backfills packets stranded between the lost lock and the new one (same team and
  channel, whole packets, looked for at every byte; for the FF phase's team, numbers between
  the two locks'), so no packet is lost to locking. One that runs into the new lock's first
  packet is taken only when its next marker is where it was due: that first packet lost bytes.
* Locked: the next packet must start exactly 26 bytes on, with the marker, team and channel
  (and, fixed ``oi``, the type bits). A repeated or skipped packet number is not a fault, but
  for the FF phase's team, where a burst of ``FF`` bytes at the next packet's place passes
  every other check, a number not 1 to ``MAX_PACKET_STEP`` on is. It is emitted the moment its
  26th byte arrives. Any failed check drops the lock and hunting resumes
  from the byte after the start of the last accepted packet, since a dropped byte may have made
  that packet's tail the start of the next one.
* ``confirm=True`` (files, ``serve --confirm``): a packet is emitted only once its boundary is
  confirmed, by the next packet's marker, team and channel where they were due, or, after a lost
  lock, by the next accepted packet starting at or after its end. One that starts inside it
  shows that one of the two lost bytes: the waiting one, dropped, unless its next marker is
  where it was due, which confirms it; then the newcomer, which borrowed its last bytes to make
  up for its own lost ones, is dropped. This costs one inter-packet gap of latency.

The mode rule. ``rc`` and ``oi`` are fixed. ``auto`` holds accepted packets until the layout is
proven and then releases them decoded in it: RC once three packets in a row each change type,
OI once ``DETECT_PACKETS`` in a row share one (``LOCK_PACKETS`` when re-proving an OI already
seen); after ``MAX_HOLD`` undecided packets, RC. Every new lock proves the mode again. Once a
layout is in force, only a packet whose layout is genuinely in doubt is held, by the holding
rule in ``mode``'s docstring: in RC, a packet whose type differs from its predecessor's, or
repeats it where the stream's own learned cycle of types says so, is published on its 26th
byte whatever the order of frames; an unexplained repeat (the start of what may be a jumper
move to OI) waits for the next packet; in OI, a packet of another type waits for the next
ones. A decision that differs from the last one is a ``SourceChanged`` event with the stream
offset of the first packet in the new layout; packets that alternate between the layouts are
recognised (``AlternationDetected``) and each published in its own. A constant type
(Legacy-only RC firmware before 2004) reads as OI: such a robot needs ``source="rc"``, where
any order of frames decodes. ``mode``'s docstring lists exactly which packets a jumper move can
publish under the old layout; they are counted in ``stats.layout_doubtful``.

Time. The decoder never reads a clock: it learns the time from each ``receive_data`` call and
from ``handle_timer(now_ns)``, which the caller makes by the time ``timer()`` names, whenever
something is held (aioquic's timer, the same shape). No packet waits longer than ``HOLD_NS``
(two packet periods and a little, 55 ms) of the caller's clock: then held packets are published
under the layout in force, or dropped and counted when they are not valid there, and a
``confirm`` packet still waiting for its boundary is emitted. A caller that never calls it
(decoding a file) gets every decision from the data, and ``end_of_stream`` for the rest.

A hint. ``team`` (and ``channel``) name the team the user expects: when rival phases are equally
valid (an OI at rest repeats one packet exactly, so several phases hold), the one with that team
is taken at once. Without it, such a stream publishes nothing and says ``PhaseUndecided``.

Bytes are accounted exactly: ``bytes_in == 26 * (packets + held) + bytes_discarded -
bytes_shared + pending`` where ``held`` counts accepted packets not yet emitted (held while the
mode is proven, or waiting for their boundary to be confirmed), and ``bytes_shared`` counts
bytes that ended up in two accepted packets (a packet that began inside a damaged one). Memory
is bounded: the buffer holds at most the backfill window behind the candidate plus the rival
comparison ahead of it (``MAX_RIVAL_PACKETS`` packets and the window: about 3 kB), and at most
``MAX_HOLD`` held packets.

The decoder is one class, ``StreamDecoder``, made of one part per job, each in its own module
(the Rust crate's ``src/protocol/stream/`` has the same files): ``buffer`` (the bytes and their
accounting), ``phase`` (hunting, the phase proof and rivals), ``mode`` (the layout and the
jumper), ``locked`` (the per-packet path), and this facade, which owns the public API. Each
part is the base class of the next (``Buffer`` <- ``Phase`` <- ``Mode`` <- ``Locked`` <-
``StreamDecoder``) and sets up the state it owns, so the live path stays attribute reads on one
object, as fast as the single class it was.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ifi_client.errors import ArgumentError
from ifi_client.protocol.layout import (
    DEFAULT_BATTERY_SCALE,
    PACKET_SIZE,
    SourceMode,
    frame_kind,
    team_of,
)
from ifi_client.protocol.messages import Event
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.stream.buffer import HEADER, NUMBERED_HEADER
from ifi_client.protocol.stream.events import UndefinedFrameReceived
from ifi_client.protocol.stream.locked import Locked
from ifi_client.protocol.stream.mode import HOLD_NS
from ifi_client.protocol.stream.phase import BACKFILL_BYTES, FF_CHANNEL, FF_TEAM

SOURCES = tuple(m.value for m in SourceMode)

#: ``build(kind, raw, seq, rx_time_ns)``: what the decoder makes of each accepted packet of a
#: defined frame type. The default is the typed frame (``decode_packet``); a consumer that
#: only writes a wire form passes one of ``wire``'s encoders and skips the objects.
Builder = Callable[[str, bytes, int, int], Any]


class StreamDecoder(Locked):
    """Turns a Dashboard-port byte stream into frames. See the module docstring."""

    def __init__(
        self,
        source: SourceMode | str = SourceMode.AUTO,
        battery_scale: float = DEFAULT_BATTERY_SCALE,
        first_seq: int = 0,
        confirm: bool = False,
        build: Builder | None = None,
        team: int | None = None,
        channel: int | None = None,
    ) -> None:
        try:
            self.source = SourceMode(source)
        except ValueError:
            valid = ", ".join(SOURCES)
            raise ArgumentError(f"source must be one of {valid}, not {source!r}") from None
        self.battery_scale = battery_scale
        self.confirm = confirm
        self.build: Builder = build or self._frame
        self.next_seq = first_seq
        self._init_buffer()
        self._init_phase()
        if team is not None and not 0 <= team <= 0xFFF:
            raise ArgumentError(f"team must be 0-4095, not {team}")
        if channel is not None and not 0 <= channel <= 0x3F:
            raise ArgumentError(f"channel must be 0-63, not {channel}")
        self.hint_team, self.hint_channel = team, channel
        self._init_mode()
        self._init_locked()

    def _frame(self, kind: str, raw: bytes, seq: int, rx_time_ns: int) -> Any:
        return decode_packet(raw, kind == "oi", seq, rx_time_ns, self.battery_scale)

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
        """Accepted packets not yet emitted: held while the mode is proven, or (``confirm``)
        waiting for their boundary."""
        return len(self._held) + (self._pending is not None)

    def timer(self) -> int | None:
        """The caller's time (in the ``rx_time_ns`` clock) by which ``handle_timer`` must be
        called, or None while nothing is held."""
        at = None
        if self._held:
            at = self._held[0][1] + HOLD_NS
        pending = self._pending
        if pending is not None and (at is None or pending[1] + HOLD_NS < at):
            at = pending[1] + HOLD_NS
        return at

    def handle_timer(self, now_ns: int) -> list[Event]:
        """The caller's clock reads ``now_ns`` (a read timed out, or ``timer()`` passed): what
        has waited ``HOLD_NS`` is decided now (see the module docstring)."""
        events: list[Event] = []
        pending = self._pending
        if pending is not None and pending[1] + HOLD_NS <= now_ns:
            self._settle(False, events)  # nothing came to contradict its boundary
        if self._held and self._held[0][1] + HOLD_NS <= now_ns:
            self._steady = False
            self._give_up_held(events)
        return events

    @property
    def bytes_wanted(self) -> int:
        """How many more bytes must arrive before ``receive_data`` can return anything new, so
        an I/O shell may wait for that many in one read (a tty's VMIN): the rest of the next
        packet while locked (of its header, where a packet waits for its boundary); while
        hunting, the bytes up to where the last hunt's checks ran out (at most a packet); 1
        while the layout is still being proven. Waiting longer than that never loses a byte;
        it would only delay."""
        if not self._locked:
            return max(1, min(PACKET_SIZE, self._hunt_at - self._base - len(self._buf)))
        if self._proving:
            return 1
        q = self._last_start + PACKET_SIZE  # where the next packet starts
        header = (NUMBERED_HEADER if self.team == FF_TEAM and self._channel == FF_CHANNEL
                  else HEADER)
        end = q + (header if self._pending is not None else PACKET_SIZE)
        return max(1, min(PACKET_SIZE, end - len(self._buf)))

    @property
    def buffered(self) -> int:
        """Bytes the decoder holds (framed or not): what its memory bound bounds."""
        return len(self._buf)

    def receive_data(
        self, data: bytes | bytearray | memoryview, rx_time_ns: int = 0
    ) -> list[Event]:
        """Feed bytes that arrived at ``rx_time_ns``; returns, in stream order, a ``Frame`` for
        each packet they complete and an ``Event`` for everything else."""
        if self._steady and len(data) == PACKET_SIZE and not self.confirm:
            events = self._next_in_step(data, rx_time_ns)
            if events is not None:
                return events
        events = []
        if not data:
            return events
        self._steady = False
        self._append(data, rx_time_ns)
        self._process(events, rx_time_ns)
        self._trim(events)
        self._steady = (self._locked and not self.confirm and not self._proving
                        and self._last_start == -1 and len(self._buf) == PACKET_SIZE - 1
                        and self._acct == self._pos == len(self._buf)
                        and len(self._chunk_ends) == 1
                        and self._chunk_ends[0][0] == self._base + len(self._buf))
        return events

    def _process(self, events: list, rx_time_ns: int) -> None:
        while True:
            if self._locked:
                if self.confirm:
                    self._run_locked_confirmed(events, rx_time_ns)
                else:
                    self._run_locked(events, rx_time_ns)
                if self._locked:
                    return
            elif self._hunt_waits() or not self._hunt(events):
                return

    def end_of_stream(self) -> list[Event]:
        """The input has ended (end of a capture): decide everything still waiting on bytes
        that will never come. A packet waiting for its boundary is emitted (nothing follows to
        contradict it). Held packets are decided as the timer decides them: published under
        the layout in force, or dropped when not valid there; those of an undecided ``auto``
        stream are released as OI when three or more share one frame type, as the last mode
        when fewer do, else as RC."""
        events: list[Event] = []
        self._steady = False
        self._eof = True
        try:
            self._process(events, self._chunk_ends[-1][1] if self._chunk_ends else 0)
        finally:
            self._eof = False
        if self._pending is not None:
            self._settle(False, events)
        self._give_up_held(events)
        # Nothing more is coming: drop what is left, and the lock with it, so bytes fed after
        # this start afresh instead of completing a packet that was already given up on.
        self._drop_buffer(events)
        self._locked = False
        return events

    def reset(self) -> list:
        """Forget partial bytes and the lock (after a reconnect), keeping counters, sequence
        numbers and the detected mode, so no half packet is glued to new bytes."""
        self._steady = False
        events: list[Event] = []
        if self._locked:
            self._lose_lock(events, "reset")
        if self._pending is not None:
            self._settle(False, events)
        self._drop_buffer(events)
        return events

    # -- bookkeeping --------------------------------------------------------------------------

    def _emit(self, raw: bytes, rx_time_ns: int, events: list, oi: bool | None = None) -> None:
        """Number a packet and emit it, in the OI layout if ``oi`` (default: the detected
        one's)."""
        seq = self.next_seq
        self.next_seq = seq + 1
        kind = frame_kind(raw, self.detected is SourceMode.OI if oi is None else oi)
        self.stats.packets[kind] += 1
        if kind == "undefined":
            events.append(UndefinedFrameReceived(seq, team_of(raw), raw, rx_time_ns))
        else:
            events.append(self.build(kind, raw, seq, rx_time_ns))

    def _trim(self, events: list) -> None:
        """Drop bytes no candidate can need, keeping the memory bound."""
        # A lock keeps the last packet's tail; hunting keeps what backfill may need.
        floor = self._last_start + 1
        keep = floor if self._locked else max(min(floor, self._pos), self._pos - BACKFILL_BYTES)
        if keep <= 0:
            return
        pending = self._pending
        if pending is not None and self._base + keep >= pending[2] + PACKET_SIZE:
            self._settle(False, events)  # no packet can start inside it any more
        self._drop_front(keep, events)
        self._last_start -= keep

    def _drop_buffer(self, events: list) -> None:
        self._clear(events)
        self._hunt_at = 0
        self._forget_runs()
        self._last_start = -1
