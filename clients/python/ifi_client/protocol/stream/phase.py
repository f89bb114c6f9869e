"""Proving a phase: hunting for a marker whose packets hold together, the chain that proves it,
the rival phases near it, their scores, and taking the lock (with the packets stranded before
it). The rule these implement is the sync rule of ``decoder``'s docstring.

A hunt that runs out of bytes notes where its earliest check can go on (``_watch``), and the
runs and packet-number steps it checked are remembered by stream offset, so rivals compared
over many packets are not checked again from their start at every read.
"""

from __future__ import annotations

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
from ifi_client.protocol.stream.buffer import HEADER, Buffer
from ifi_client.protocol.stream.events import PhaseUndecided, SyncAcquired, TeamChanged

PROOF = 1  # mode's: the held packets wait for the layout to be proven

LOCK_PACKETS = 3
RESOLVE_PACKETS = 8
LONG_PACKETS = 16  # a chain whose packet numbers do not count
MAX_RIVAL_PACKETS = 96  # how long equally valid phases are compared before giving up
RIVAL_WINDOW = 2 * 26  # bytes after a valid candidate searched for a better phase
BACKFILL_BYTES = LONG_PACKETS * 26  # how far back stranded packets are looked for
MAX_PACKET_STEP = 8  # a few whole packets may be lost on the radio link
MAX_GAP_PACKETS = 32  # the FF phase's team: how far its numbers may move across lost sync
FF_TEAM, FF_CHANNEL = 0xFFF, 0x3F  # what a phase made of FF bytes reads


def counts_on(buf: bytes | bytearray, q: int) -> bool:
    """Whether the packet at ``q`` is numbered 1 to ``MAX_PACKET_STEP`` after the one that
    starts a packet before it."""
    i = q + PACKET_NUMBER_OFFSET
    return 0 < (buf[i] - buf[i - PACKET_SIZE]) & 0xFF <= MAX_PACKET_STEP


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
_NO_WATCH = 1 << 62  # no check of the hunt ran out of bytes
MAX_RUNS_KNOWN = 512  # runs remembered while hunting; noise makes one per marker it holds
_TIE: Final = "tie"

Score = tuple[bool, int, int, int, bool]


class Phase(Buffer):
    """The hunting part of ``StreamDecoder``: its state and the phase proof."""

    source: SourceMode
    team: int | None  # the proven team
    hint_team: int | None  # the team the user said to expect
    hint_channel: int | None
    undecided_rivals: int  # how many phases the last PhaseUndecided found equally valid
    phase_undecided: bool
    _locked: bool
    _channel: int  # the proven channel
    _last_start: int  # index of the last accepted packet
    _last_pn: int  # of the last accepted packet: backfill's evidence for the FF team
    _prev_team: int | None  # team of the lock last lost, for backfill
    _eof: bool
    _hunt_at: int  # stream offset the buffer must reach before a hunt can decide anything new
    _watch: int  # during a hunt, the earliest index where a check ran out of bytes
    # Runs checked while hunting, by stream offset: (packets checked, team, channel, first
    # frame type, broken). Forgotten at every lock and layout decision, which change the rules
    # a run is checked by.
    _runs: dict[int, tuple[int, int, int, int, bool]]
    _step_counts: dict[int, tuple[int, int, int]]  # _steps's, the same way
    _undecided_reported: bool  # one PhaseUndecided per episode
    _tied: int
    _tied_cands: list[int]

    def _init_phase(self) -> None:
        self.team = None
        self.undecided_rivals = 0
        self._locked = False
        self._channel = 0
        self._last_start = -1
        self._last_pn = 0
        self._prev_team = None
        self.phase_undecided = False  # rivals are being compared past RESOLVE_PACKETS, or tied
        self._eof = False
        self._hunt_at = 0
        self._watch = _NO_WATCH
        self._runs = {}
        self._step_counts = {}
        self._undecided_reported = False
        self._tied = 0
        self._tied_cands = []

    def _hunt_waits(self) -> bool:
        """The last hunt needed bytes that have not all come: hunting again now would redo
        every check it made and end the same way. Without this, a stream whose rival phases
        stay undecided was checked again, whole, for every byte that arrived."""
        return not self._eof and self._base + len(self._buf) < self._hunt_at

    def _hunt(self, events: list) -> bool:
        """Look for a proven phase; returns True once locked, False when more bytes are
        needed."""
        buf = self._buf
        self._watch = _NO_WATCH
        while True:
            p = buf.find(SYNC, self._pos)
            if p < 0:
                self._pos = max(self._pos, len(buf) - 1)
                self._hunt_at = 0  # the next byte may complete a marker
                return False
            self._pos = p
            need = self._proof(p)
            if need is NEED_DATA:
                return self._wait_for_bytes()
            if not need:
                self.stats.candidates_rejected += 1
                self._pos = p + 1
                continue
            best = self._resolve(p, need)
            if best is NEED_DATA:
                return self._wait_for_bytes()
            if best is _TIE:
                if not self._undecided_reported:
                    self._undecided_reported = True
                    self.stats.phases_undecided += 1
                    self.undecided_rivals = self._tied
                    events.append(PhaseUndecided(self._base + p, self._tied))
                # Drop the tied phases one packet at a time: a phase better than both would
                # have been among the candidates.
                self.stats.candidates_rejected += 1
                self._pos = p + PACKET_SIZE
                continue
            start, count = best
            if start != p:
                proof = self._proof(start)
                if proof is NEED_DATA:
                    return self._wait_for_bytes()
                if not proof:
                    self.stats.candidates_rejected += 1
                    self._pos = p + 1
                    continue
            self._hunt_at = 0
            self._lock(start, count, events)
            return True

    def _wait_for_bytes(self) -> bool:
        """A hunt that ran out of bytes: note where the earliest of its checks can go on."""
        watch = self._watch
        self._hunt_at = 0 if watch is _NO_WATCH else self._base + watch
        return False

    def _valid_run(self, p: int, limit: int, partial: bool = False) -> int | _NeedData:
        """How many consistent packets follow from ``p`` (up to ``limit``), or NEED_DATA when the
        run is still consistent but the buffer ends before ``limit`` packets (unless
        ``partial`` or at end of stream: then the count so far)."""
        buf = self._buf
        n = len(buf)
        src = self.source
        # A run checked before goes on from where it stopped: rival phases compared over many
        # packets would otherwise be checked again from their start at every hunt.
        runs = self._runs
        at = self._base + p
        known = runs.get(at)
        if known is None:
            # The same phase a packet earlier (tied phases move on a packet at a time): past
            # its first packet, that run is this one's, judged by the same team and type.
            known = runs.get(at - PACKET_SIZE)
            if known is not None and known[0] >= 2:
                known = (known[0] - 1, *known[1:])
            else:
                known = None
        if known is None:
            start, team, channel, first_type = 0, -1, -1, -1
        else:
            start, team, channel, first_type, broke = known
            if broke or start >= limit:
                return min(start, limit)
        if len(runs) >= MAX_RUNS_KNOWN:
            self._forget_runs()
        for i in range(start, limit):
            q = p + i * PACKET_SIZE
            if q + PACKET_SIZE > n:
                # Reject early on what has arrived, so hunting through noise never stalls.
                if (q + 2 <= n and (buf[q] != 0xFF or buf[q + 1] != 0xFF)) or (
                        q + CTRL_B_OFFSET < n and team >= 0 and (
                        (buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | buf[q + CTRL_B_OFFSET]) != team):
                    runs[at] = (i, team, channel, first_type, True)
                    return i
                runs[at] = (i, team, channel, first_type, False)
                # The next byte count at which this run's answer can change.
                more = (q + 2 if q + 2 > n else
                        q + CTRL_B_OFFSET + 1 if team >= 0 and q + CTRL_B_OFFSET >= n else
                        q + PACKET_SIZE)
                if more < self._watch:
                    self._watch = more
                return i if partial or self._eof else NEED_DATA
            ok = buf[q] == 0xFF and buf[q + 1] == 0xFF
            if ok:
                t = (buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | buf[q + CTRL_B_OFFSET]
                c = buf[q + CTRL_C_OFFSET] & 0x3F
                if team < 0:
                    team, channel = t, c
                elif t != team or c != channel:
                    ok = False
                elif team == FF_TEAM and channel == FF_CHANNEL and not counts_on(buf, q):
                    ok = False  # FF bytes forge this team, not numbers that count
            if ok:
                ft = frame_type(buf, q)
                if src is SourceMode.RC and ft == TYPE_UNDEFINED:
                    ok = False
                elif src is SourceMode.OI:
                    if first_type < 0:
                        first_type = ft if self._oi_type < 0 else self._oi_type
                    ok = ft == first_type
            if not ok:
                runs[at] = (i, team, channel, first_type, True)
                return i
        runs[at] = (limit, team, channel, first_type, False)
        return limit

    def _forget_runs(self) -> None:
        self._runs.clear()
        self._step_counts.clear()

    def _steps(self, p: int, count: int) -> tuple[int, int]:
        """Packet-number steps over ``count`` packets from ``p``: how many are exactly 1, and
        how many are 1 to ``MAX_PACKET_STEP``."""
        buf = self._buf
        # Counted on from where a count of the same run stopped, as in _valid_run.
        at = self._base + p
        counted = self._step_counts
        known = counted.get(at)
        if known is None:
            known = (1, 0, 0)
            before = counted.get(at - PACKET_SIZE)
            if before is not None and before[0] >= 2 and p >= PACKET_SIZE:
                # A packet earlier, as in _valid_run: its count less its first step.
                step = (buf[p + PACKET_NUMBER_OFFSET]
                        - buf[p - PACKET_SIZE + PACKET_NUMBER_OFFSET]) & 0xFF
                known = (before[0] - 1, before[1] - (step == 1),
                         before[2] - (0 < step <= MAX_PACKET_STEP))
        done, ones, small = known
        keep = done <= count  # a shorter count is made afresh and leaves the longer one
        if not keep:
            done, ones, small = 1, 0, 0
        q = p + PACKET_NUMBER_OFFSET + (done - 1) * PACKET_SIZE
        for _ in range(count - done):
            step = (buf[q + PACKET_SIZE] - buf[q]) & 0xFF
            if step == 1:
                ones += 1
            if 0 < step <= MAX_PACKET_STEP:
                small += 1
            q += PACKET_SIZE
        if keep and count > 1:
            counted[at] = (count, ones, small)
        return ones, small

    def _familiar(self, p: int) -> bool:
        team = self._team_at(p)
        channel = self._buf[p + CTRL_C_OFFSET] & 0x3F
        return (team == self.team and channel == self._channel
                and not (team == FF_TEAM and channel == FF_CHANNEL))

    def _proof(self, p: int) -> int | _NeedData:
        """The length of the chain that proves ``p`` (0: it does not), per the sync rule."""
        if p + HEADER > len(self._buf):
            if p + HEADER < self._watch:
                self._watch = p + HEADER
            return 0 if self._eof else NEED_DATA
        team = self._team_at(p)
        suspect = team == FF_TEAM and self._buf[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL
        if self._familiar(p):
            count = self._valid_run(p, LOCK_PACKETS)
            if count is NEED_DATA:
                return NEED_DATA
            return LOCK_PACKETS if count == LOCK_PACKETS else 0
        if suspect and self._carries_on(p):
            return LOCK_PACKETS
        if suspect or (self.team is not None and team != self.team):
            count = self._valid_run(p, RESOLVE_PACKETS)
            if count is NEED_DATA:
                return NEED_DATA
            if (count == RESOLVE_PACKETS and self._steps(p, count)[1] >= RESOLVE_PACKETS - 2
                    and (not suspect or self._starts_in_step(p))):
                return RESOLVE_PACKETS
            if suspect or count < RESOLVE_PACKETS:
                return 0
        else:
            count = self._valid_run(p, LOCK_PACKETS)
            if count is NEED_DATA:
                return NEED_DATA
            if count < LOCK_PACKETS:
                return 0
            if self._steps(p, count)[1] == LOCK_PACKETS - 1:
                return LOCK_PACKETS
        count = self._valid_run(p, LONG_PACKETS)
        if count is NEED_DATA:
            return NEED_DATA
        if count < LONG_PACKETS:
            return 0
        if self.team is not None and team != self.team and self._familiar_within(p):
            return 0  # a phase made of data bytes inside the proven team's packets
        return LONG_PACKETS

    def _carries_on(self, p: int) -> bool:
        """Whether ``p`` re-locks on the FF phase's team already proven: ``LOCK_PACKETS``
        whose numbers step by 1 to ``MAX_PACKET_STEP``, the first within ``MAX_GAP_PACKETS``
        after the last accepted packet's. Noise forges the team, not numbers that carry on."""
        if self.team != FF_TEAM or self._channel != FF_CHANNEL:
            return False
        count = self._valid_run(p, LOCK_PACKETS, partial=True)
        return (count == LOCK_PACKETS and self._starts_in_step(p)
                and 0 < (self._buf[p + PACKET_NUMBER_OFFSET] - self._last_pn) & 0xFF
                <= MAX_GAP_PACKETS)

    def _starts_in_step(self, p: int) -> bool:
        """Whether the first step of the packet numbers from ``p`` equals the second. A burst
        of ``FF`` bytes a packet before a chain of the FF phase's team reads as one more
        packet of it, numbered 255: that joins a chain numbered 0 to 7 with a step the chain
        does not take next."""
        buf = self._buf
        i = p + PACKET_NUMBER_OFFSET
        first = (buf[i + PACKET_SIZE] - buf[i]) & 0xFF
        return first == (buf[i + 2 * PACKET_SIZE] - buf[i + PACKET_SIZE]) & 0xFF

    def _familiar_within(self, p: int) -> bool:
        """Whether a chain of the proven team and channel starts inside the ``LONG_PACKETS``
        that follow ``p`` (the FF phase's team's included: its runs must count, which a run
        of ``FF`` bytes does not)."""
        buf = self._buf
        end = p + LONG_PACKETS * PACKET_SIZE
        q = buf.find(SYNC, p + 1, end)
        while 0 <= q < end:
            if q + HEADER > len(buf):
                self._watch = min(self._watch, q + HEADER)
            elif self._team_at(q) == self.team and buf[q + CTRL_C_OFFSET] & 0x3F == self._channel:
                count = self._valid_run(q, LOCK_PACKETS, partial=True)
                if count == LOCK_PACKETS:
                    return True
            q = buf.find(SYNC, q + 1, end)
        return False

    def _hinted(self, p: int) -> bool:
        return self._team_at(p) == self.hint_team and (
            self.hint_channel is None or self._buf[p + CTRL_C_OFFSET] & 0x3F == self.hint_channel)

    def _score(self, p: int, count: int) -> Score:
        """The proven team and channel first; then packet numbers stepping by exactly 1; then
        the longer valid run; then, in an RC stream, frame types that rotate; then a team that
        is not the FF phase's."""
        buf = self._buf
        kinds = 0
        if self.detected is SourceMode.RC:
            kinds = len({frame_type(buf, p + i * PACKET_SIZE) for i in range(count)})
        suspect = (self._team_at(p) == FF_TEAM
                   and buf[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL)
        return self._familiar(p), self._steps(p, count)[0], count, kinds, not suspect

    def _resolve(self, p: int, need: int) -> tuple[int, int] | _NeedData | str:
        """``p`` is proven; pick between it and any rival phase that starts within the next two
        packets (the first true packet after ``p`` may be the damaged one). Returns the winner
        and its run, NEED_DATA, or ``_TIE`` when the rivals stayed equal to the end."""
        buf = self._buf
        cands = [p]
        end = p + RIVAL_WINDOW
        if end + 1 > len(buf):  # a rival may yet start in the window: look again at each byte
            self._watch = min(self._watch, len(buf) + 1)
        q = buf.find(SYNC, p + 1, end + 1)
        while 0 <= q < end:
            if (q - p) % PACKET_SIZE:  # not p's own next packet
                count = self._valid_run(q, LOCK_PACKETS)
                if count is NEED_DATA:
                    return NEED_DATA
                if count == LOCK_PACKETS:
                    cands.append(q)
            q = buf.find(SYNC, q + 1, end + 1)
        if len(cands) == 1:
            return p, need
        if self.hint_team is not None:
            # The user said which team to expect: rivals whose teams differ are decided now.
            hinted = [c for c in cands if self._hinted(c)]
            if len(hinted) == 1:
                return hinted[0], need if hinted[0] == p else LOCK_PACKETS
        best = self._compare(cands, max(RESOLVE_PACKETS, need))
        if best is _TIE:
            self.phase_undecided = True
            tied = self._tied_cands
            best = self._compare(tied, MAX_RIVAL_PACKETS)
            if best is _TIE:
                self._tied = len(tied)
                return _TIE
        if best is not NEED_DATA:
            self.phase_undecided = False
        return best

    def _compare(self, cands: list[int], limit: int) -> tuple[int, int] | _NeedData | str:
        if self._eof:
            # Compare over the packets every candidate has, so the end of the input does not
            # make the earliest phase look the longest.
            limit = min(limit, (len(self._buf) - cands[-1]) // PACKET_SIZE)
        finished: list[tuple[Score, int]] = []
        still_open: list[tuple[Score, int]] = []
        for cand in cands:
            count = self._valid_run(cand, limit)
            if count is NEED_DATA:
                partial = self._valid_run(cand, limit, partial=True)
                assert isinstance(partial, int)
                still_open.append((self._score(cand, partial), cand))
            else:
                finished.append((self._score(cand, count), cand))
        if still_open:
            # Decide early when one run is still going and already beats every other.
            if len(still_open) == 1 and all(still_open[0][0] > f[0] for f in finished):
                score, start = still_open[0]
                return start, score[2]
            return NEED_DATA
        finished.sort(key=lambda f: f[0], reverse=True)
        if finished[0][0] == finished[1][0]:
            self._tied_cands = sorted(c for score, c in finished if score == finished[0][0])
            return _TIE
        score, start = finished[0]
        return start, score[2]

    def _lock(self, start: int, count: int, events: list) -> None:
        buf = self._buf
        team = self._team_at(start)
        if self.team is not None and team != self.team:
            self.stats.team_changes += 1
            events.append(TeamChanged(self.team, team))
        self.team = team
        self._channel = buf[start + CTRL_C_OFFSET] & 0x3F
        self.stats.locks += 1
        self._forget_runs()
        self.phase_undecided = False
        self._undecided_reported = False
        events.append(SyncAcquired(team, count))
        if self.source is SourceMode.OI and self._oi_type < 0:
            self._oi_type = frame_type(buf, start)
        self._restart_history()  # packets were lost: the pattern of types starts again
        if self.source is SourceMode.AUTO:
            # The jumper may have moved while the lock was lost: what is held joins the proof.
            self._proving = True
            self._doubt = PROOF
        self._locked = True
        self._backfill(start, team, events)
        for i in range(count):
            q = start + i * PACKET_SIZE
            self._accept(q, events, self._time_at(q + PACKET_SIZE))

    def _backfill(self, start: int, team: int, events: list) -> None:
        """Recover packets stranded between the lost lock and the new one (each too close to
        damage on both sides to form a chain of its own): whole packets with the marker and the
        same team and channel, after the lost lock. The FF phase's team, which noise can forge,
        also needs packet numbers between the two locks' numbers."""
        if self._prev_team not in (None, team):
            return
        buf = self._buf
        # The FF phase's team must also carry a packet number between the two locks' numbers.
        suspect = team == FF_TEAM and self._channel == FF_CHANNEL
        lo_pn = self._last_pn
        span = (buf[start + PACKET_NUMBER_OFFSET] - lo_pn) & 0xFF
        if suspect and not (self._prev_team == team and 1 < span <= 2 * MAX_PACKET_STEP):
            return
        limit = start + 1
        q = buf.find(SYNC, max(self._last_start + 1, 0), limit)
        while 0 <= q < start:
            ft = frame_type(buf, q)
            step = (buf[q + PACKET_NUMBER_OFFSET] - lo_pn) & 0xFF
            if (self._team_at(q) == team and buf[q + CTRL_C_OFFSET] & 0x3F == self._channel
                    and not (self.source is SourceMode.RC and ft == TYPE_UNDEFINED)
                    and not (self.source is SourceMode.OI and ft != self._oi_type)
                    and not (suspect and not 0 < step < span)
                    # One that runs into the new lock's first packet is whole only if its
                    # next marker is where it was due; then that first packet lost bytes.
                    and (q + PACKET_SIZE <= start or self._marker_at(q + PACKET_SIZE))):
                if suspect:
                    lo_pn = buf[q + PACKET_NUMBER_OFFSET]
                    span -= step
                self._accept(q, events, self._time_at(q + PACKET_SIZE))
            q = buf.find(SYNC, q + 1, limit)  # at every byte, after a kept packet too
