//! Hunting for sync: the proof a phase needs before it is locked, the rival phases inside the
//! rival window and how they are ranked, ties that stay undecided, and the packets stranded
//! between a lost lock and the next. Runs and packet-number steps checked while hunting are
//! remembered by stream offset, so a hunt that waits for bytes does not check the same
//! packets again on every read. The hunt reads the buffer and the layout's rules it is given;
//! what a proven phase leads to (accepting its packets) is the facade's to do.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/phase.py`.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;

use crate::protocol::layout::{
    team_of, type_bits, Mode, Source, CTRL_B_OFFSET, CTRL_C_OFFSET, PACKET_NUMBER_OFFSET,
    PACKET_SIZE as P, TYPE_UNDEFINED,
};

use super::buffer::{find_sync, Buffer, HEADER};
use super::events::Event;

/// Packets that prove a lock on a familiar phase, or a first lock whose numbers count.
pub(super) const LOCK_PACKETS: usize = 3;
/// Packets that prove another team's phase, and that rivals are ranked over at least.
const RESOLVE_PACKETS: usize = 8;
/// Packets that prove a phase whose numbers do not count.
const LONG_PACKETS: usize = 16;
/// How far tied rivals are compared before they stay undecided.
const MAX_RIVAL_PACKETS: usize = 96;
/// Where a rival marker may start after a proven one.
const RIVAL_WINDOW: usize = 2 * P;
/// What the buffer keeps behind a hunt, for backfill.
pub(super) const BACKFILL_BYTES: usize = LONG_PACKETS * P;
/// The largest packet-number step that counts as counting.
pub(super) const MAX_PACKET_STEP: u8 = 8;
/// The FF phase's team: how far its numbers may move across lost sync.
const MAX_GAP_PACKETS: u8 = 32;
/// The team and channel a phase of `FF` bytes reads.
pub(super) const FF_TEAM: u16 = 0xFFF;
pub(super) const FF_CHANNEL: u8 = 0x3F;
/// No check of the hunt ran out of bytes.
const NO_WATCH: usize = usize::MAX;
/// Runs remembered while hunting; noise makes one per marker it holds.
const MAX_RUNS_KNOWN: usize = 512;

/// Whether the packet at `q` is numbered 1 to MAX_PACKET_STEP after the one that starts a
/// packet before it.
pub(super) fn counts_on(b: &[u8], q: usize) -> bool {
    let i = q + PACKET_NUMBER_OFFSET;
    (1..=MAX_PACKET_STEP).contains(&b[i].wrapping_sub(b[i - P]))
}

/// Whether the first step of the packet numbers from `p` equals the second. A burst of `FF`
/// bytes a packet before a chain of the FF phase's team reads as one more packet of it,
/// numbered 255: that joins a chain numbered 0 to 7 with a step the chain does not take next.
fn starts_in_step(b: &[u8], p: usize) -> bool {
    let i = p + PACKET_NUMBER_OFFSET;
    b[i + P].wrapping_sub(b[i]) == b[i + 2 * P].wrapping_sub(b[i + P])
}

/// A run checked while hunting: packets checked, team, channel, first frame type, broken.
pub(super) type Run = (usize, Option<u16>, u8, Option<u8>, bool);
pub(super) type Score = (bool, usize, usize, usize, bool);

pub(super) enum Resolved {
    Need,
    Tie,
    Win(usize, usize),
}

/// What the layout in force allows a phase, as the mode part says: the fixed mode (RC never
/// the undefined pair, OI one constant pair), OI's type, and the detected layout (rotating
/// types rank a rival in RC).
#[derive(Debug, Clone, Copy)]
pub(super) struct Rules {
    pub(super) mode: Mode,
    pub(super) oi_type: Option<u8>,
    pub(super) detected: Option<Source>,
    /// How many layout decisions the mode part has made: runs checked under one decision's
    /// rules are not valid under the next.
    pub(super) decisions: u64,
}

/// The hunt's state: the proven team and channel, the user's hint, and what the hunt has
/// checked and is waiting for.
pub(super) struct Phase {
    /// The proven team and channel.
    pub(super) team: Option<u16>,
    pub(super) channel: u8,
    /// The team and channel the user said to expect.
    pub(super) hint_team: Option<u16>,
    pub(super) hint_channel: Option<u8>,
    /// How many phases the last `PhaseUndecided` found equally valid.
    pub(super) undecided_rivals: usize,
    pub(super) phase_undecided: bool,
    /// The last accepted packet's number: backfill's evidence for the FF team.
    pub(super) last_pn: u8,
    /// The team of the lock last lost, for backfill.
    pub(super) prev_team: Option<u16>,
    undecided_reported: bool,
    tied: usize,
    tied_cands: Vec<usize>,
    pub(super) eof: bool,
    /// The stream offset the buffer must reach before a hunt can decide anything the last one
    /// did not (where its checks ran out of bytes); 0: hunt on any byte.
    pub(super) hunt_at: u64,
    /// During a hunt, the earliest index where a check ran out of bytes.
    watch: Cell<usize>,
    /// Runs and packet-number steps checked while hunting, by stream offset; forgotten at
    /// every lock and layout decision, which change the rules a run is checked by.
    runs: RefCell<HashMap<u64, Run>>,
    step_counts: RefCell<HashMap<u64, (usize, usize, usize)>>,
    /// The layout decision the remembered runs were checked under.
    checked_under: u64,
    /// Tests: hunt on every read and check every run from its start, as before.
    #[cfg(test)]
    pub(super) afresh: bool,
}

impl Phase {
    pub(super) fn new() -> Self {
        Phase {
            team: None,
            channel: 0,
            hint_team: None,
            hint_channel: None,
            undecided_rivals: 0,
            phase_undecided: false,
            last_pn: 0,
            prev_team: None,
            undecided_reported: false,
            tied: 0,
            tied_cands: Vec::new(),
            eof: false,
            hunt_at: 0,
            watch: Cell::new(NO_WATCH),
            runs: RefCell::default(),
            step_counts: RefCell::default(),
            checked_under: 0,
            #[cfg(test)]
            afresh: false,
        }
    }

    pub(super) fn forget_runs(&self) {
        self.runs.borrow_mut().clear();
        self.step_counts.borrow_mut().clear();
    }

    /// The last hunt needed bytes that have not all come: hunting again now would redo
    /// every check it made and end the same way.
    pub(super) fn hunt_waits(&self, b: &Buffer) -> bool {
        #[cfg(test)]
        if self.afresh {
            return false;
        }
        !self.eof && b.end() < self.hunt_at
    }

    /// A hunt that ran out of bytes: note where the earliest of its checks can go on.
    fn wait_for_bytes(&mut self, b: &Buffer) -> Option<(usize, usize)> {
        let watch = self.watch.get();
        self.hunt_at = if watch == NO_WATCH {
            0
        } else {
            b.base + watch as u64
        };
        None
    }

    fn note_wait(&self, at: usize) {
        if at < self.watch.get() {
            self.watch.set(at);
        }
    }

    fn reject(b: &mut Buffer, p: usize) {
        b.stats.candidates_rejected += 1;
        b.pos = p + 1;
    }

    /// Look for a proven phase: where it starts and how many packets prove it, or None when
    /// more bytes are needed.
    pub(super) fn hunt(
        &mut self,
        b: &mut Buffer,
        rules: Rules,
        events: &mut Vec<Event>,
    ) -> Option<(usize, usize)> {
        if self.checked_under != rules.decisions {
            self.checked_under = rules.decisions;
            self.forget_runs();
        }
        self.watch.set(NO_WATCH);
        loop {
            let Some(p) = find_sync(&b.buf, b.pos, b.buf.len()) else {
                b.pos = b.pos.max(b.buf.len().saturating_sub(1));
                self.hunt_at = 0; // the next byte may complete a marker
                return None;
            };
            b.pos = p;
            let need = match self.proof(b, rules, p) {
                None => return self.wait_for_bytes(b),
                Some(0) => {
                    Self::reject(b, p);
                    continue;
                }
                Some(c) => c,
            };
            let (start, count) = match self.resolve(b, rules, p, need) {
                Resolved::Need => return self.wait_for_bytes(b),
                Resolved::Tie => {
                    if !self.undecided_reported {
                        self.undecided_reported = true;
                        b.stats.phases_undecided += 1;
                        self.undecided_rivals = self.tied;
                        events.push(Event::PhaseUndecided {
                            offset: b.base + p as u64,
                            rivals: self.tied,
                        });
                    }
                    // Drop the tied phases one packet at a time.
                    b.stats.candidates_rejected += 1;
                    b.pos = p + P;
                    continue;
                }
                Resolved::Win(s, c) => (s, c),
            };
            if start != p {
                match self.proof(b, rules, start) {
                    None => return self.wait_for_bytes(b),
                    Some(0) => {
                        Self::reject(b, p);
                        continue;
                    }
                    Some(_) => {}
                }
            }
            self.hunt_at = 0;
            return Some((start, count));
        }
    }

    /// How many consistent packets follow from `p` (up to `limit`); None when still
    /// consistent but the buffer ends first (unless `partial` or at end of stream).
    pub(super) fn valid_run(
        &self,
        buffer: &Buffer,
        rules: Rules,
        p: usize,
        limit: usize,
        partial: bool,
    ) -> Option<usize> {
        let b = &buffer.buf;
        let n = b.len();
        // A run checked before goes on from where it stopped; the same phase a packet earlier
        // (tied phases move on a packet at a time) is, past its first packet, this run.
        let at = buffer.base + p as u64;
        #[cfg(test)]
        if self.afresh {
            self.forget_runs();
        }
        let mut runs = self.runs.borrow_mut();
        let known = runs.get(&at).copied().or_else(|| {
            let before = runs.get(&at.wrapping_sub(P as u64))?;
            (before.0 >= 2).then(|| (before.0 - 1, before.1, before.2, before.3, before.4))
        });
        let (start, mut team, mut channel, mut first_type) = match known {
            Some((done, _, _, _, broke)) if broke || done >= limit => {
                return Some(done.min(limit));
            }
            Some((done, t, c, f, _)) => (done, t, c, f),
            None => (0, None, 0u8, None),
        };
        if runs.len() >= MAX_RUNS_KNOWN {
            runs.clear();
            self.step_counts.borrow_mut().clear();
        }
        for i in start..limit {
            let q = p + i * P;
            if q + P > n {
                if (q + 2 <= n && (b[q] != 0xFF || b[q + 1] != 0xFF))
                    || (q + CTRL_B_OFFSET < n && team.is_some_and(|t| team_of(b, q) != t))
                {
                    runs.insert(at, (i, team, channel, first_type, true));
                    return Some(i);
                }
                runs.insert(at, (i, team, channel, first_type, false));
                // The next byte count at which this run's answer can change.
                self.note_wait(if q + 2 > n {
                    q + 2
                } else if team.is_some() && q + CTRL_B_OFFSET >= n {
                    q + CTRL_B_OFFSET + 1
                } else {
                    q + P
                });
                return if partial || self.eof { Some(i) } else { None };
            }
            let mut ok = b[q] == 0xFF && b[q + 1] == 0xFF;
            if ok {
                let t = team_of(b, q);
                let c = b[q + CTRL_C_OFFSET] & 0x3F;
                match team {
                    None => {
                        team = Some(t);
                        channel = c;
                    }
                    Some(t0) if t != t0 || c != channel => ok = false,
                    // FF bytes forge this team, not numbers that count.
                    Some(FF_TEAM) if channel == FF_CHANNEL && !counts_on(b, q) => ok = false,
                    _ => {}
                }
            }
            if ok {
                let ft = type_bits(b, q);
                if rules.mode == Mode::Rc && ft == TYPE_UNDEFINED {
                    ok = false;
                }
                if rules.mode == Mode::Oi {
                    ok = ft == *first_type.get_or_insert(rules.oi_type.unwrap_or(ft));
                }
            }
            if !ok {
                runs.insert(at, (i, team, channel, first_type, true));
                return Some(i);
            }
        }
        runs.insert(at, (limit, team, channel, first_type, false));
        Some(limit)
    }

    /// Packet-number steps over `count` packets: exactly 1, and 1 to MAX_PACKET_STEP.
    pub(super) fn steps(&self, buffer: &Buffer, p: usize, count: usize) -> (usize, usize) {
        let b = &buffer.buf;
        let at = buffer.base + p as u64;
        #[cfg(test)]
        if self.afresh {
            self.forget_runs();
        }
        let mut counted = self.step_counts.borrow_mut();
        let known = counted.get(&at).copied().or_else(|| {
            let before = counted.get(&at.wrapping_sub(P as u64))?;
            (before.0 >= 2 && p >= P).then(|| {
                // A packet earlier, as in valid_run: its count less its first step.
                let step =
                    b[p + PACKET_NUMBER_OFFSET].wrapping_sub(b[p - P + PACKET_NUMBER_OFFSET]);
                (
                    before.0 - 1,
                    before.1 - usize::from(step == 1),
                    before.2 - usize::from((1..=MAX_PACKET_STEP).contains(&step)),
                )
            })
        });
        // A shorter count is made afresh and leaves the longer one.
        let (done, mut ones, mut small, keep) = match known {
            Some((done, ones, small)) if done <= count => (done, ones, small, true),
            Some(_) => (1, 0, 0, false),
            None => (1, 0, 0, true),
        };
        for i in done.max(1)..count {
            let q = p + i * P + PACKET_NUMBER_OFFSET;
            let step = b[q].wrapping_sub(b[q - P]);
            if step == 1 {
                ones += 1;
            }
            if (1..=MAX_PACKET_STEP).contains(&step) {
                small += 1;
            }
        }
        if keep && count > 1 {
            counted.insert(at, (count, ones, small));
        }
        (ones, small)
    }

    fn familiar(&self, b: &Buffer, p: usize) -> bool {
        let team = team_of(&b.buf, p);
        let channel = b.buf[p + CTRL_C_OFFSET] & 0x3F;
        Some(team) == self.team
            && channel == self.channel
            && !(team == FF_TEAM && channel == FF_CHANNEL)
    }

    /// The chain that proves `p` (Some(0): it does not; None: need more bytes).
    fn proof(&self, b: &Buffer, rules: Rules, p: usize) -> Option<usize> {
        if p + HEADER > b.buf.len() {
            self.note_wait(p + HEADER);
            return if self.eof { Some(0) } else { None };
        }
        let team = team_of(&b.buf, p);
        let suspect = team == FF_TEAM && b.buf[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL;
        if self.familiar(b, p) {
            let count = self.valid_run(b, rules, p, LOCK_PACKETS, false)?;
            return Some(if count == LOCK_PACKETS {
                LOCK_PACKETS
            } else {
                0
            });
        }
        if suspect && self.carries_on(b, rules, p) {
            return Some(LOCK_PACKETS);
        }
        if suspect || self.team.is_some_and(|t| t != team) {
            let count = self.valid_run(b, rules, p, RESOLVE_PACKETS, false)?;
            if count == RESOLVE_PACKETS
                && self.steps(b, p, count).1 >= RESOLVE_PACKETS - 2
                && (!suspect || starts_in_step(&b.buf, p))
            {
                return Some(RESOLVE_PACKETS);
            }
            if suspect || count < RESOLVE_PACKETS {
                return Some(0);
            }
        } else {
            let count = self.valid_run(b, rules, p, LOCK_PACKETS, false)?;
            if count < LOCK_PACKETS {
                return Some(0);
            }
            if self.steps(b, p, count).1 == LOCK_PACKETS - 1 {
                return Some(LOCK_PACKETS);
            }
        }
        let count = self.valid_run(b, rules, p, LONG_PACKETS, false)?;
        if count < LONG_PACKETS {
            return Some(0);
        }
        if self.team.is_some_and(|t| t != team) && self.familiar_within(b, rules, p) {
            return Some(0);
        }
        Some(LONG_PACKETS)
    }

    /// Whether `p` re-locks on the FF phase's team already proven: LOCK_PACKETS in step
    /// (valid_run: each numbered 1 to MAX_PACKET_STEP on), the first within MAX_GAP_PACKETS
    /// after the last accepted packet's. Noise forges the team, not numbers that carry on.
    fn carries_on(&self, b: &Buffer, rules: Rules, p: usize) -> bool {
        self.team == Some(FF_TEAM)
            && self.channel == FF_CHANNEL
            && self.valid_run(b, rules, p, LOCK_PACKETS, true) == Some(LOCK_PACKETS)
            && starts_in_step(&b.buf, p)
            && (1..=MAX_GAP_PACKETS)
                .contains(&b.buf[p + PACKET_NUMBER_OFFSET].wrapping_sub(self.last_pn))
    }

    /// Whether a chain of the proven team and channel starts inside the LONG_PACKETS after `p`
    /// (the FF phase's team's included: its runs must count, which a run of `FF` bytes does
    /// not).
    fn familiar_within(&self, b: &Buffer, rules: Rules, p: usize) -> bool {
        let end = p + LONG_PACKETS * P;
        let mut q = find_sync(&b.buf, p + 1, end);
        while let Some(r) = q {
            if r + HEADER > b.buf.len() {
                self.note_wait(r + HEADER);
            } else if Some(team_of(&b.buf, r)) == self.team
                && b.buf[r + CTRL_C_OFFSET] & 0x3F == self.channel
                && self.valid_run(b, rules, r, LOCK_PACKETS, true) == Some(LOCK_PACKETS)
            {
                return true;
            }
            q = find_sync(&b.buf, r + 1, end);
        }
        false
    }

    /// Whether the packet at `p` carries the team (and channel) the user said to expect.
    fn hinted(&self, b: &Buffer, p: usize) -> bool {
        Some(team_of(&b.buf, p)) == self.hint_team
            && self
                .hint_channel
                .is_none_or(|c| b.buf[p + CTRL_C_OFFSET] & 0x3F == c)
    }

    fn score(&self, buffer: &Buffer, rules: Rules, p: usize, count: usize) -> Score {
        let b = &buffer.buf;
        let kinds = if rules.detected == Some(Source::Rc) {
            let mut seen = [false; 4];
            for i in 0..count {
                seen[type_bits(b, p + i * P) as usize] = true;
            }
            seen.iter().filter(|s| **s).count()
        } else {
            0
        };
        let suspect = team_of(b, p) == FF_TEAM && b[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL;
        (
            self.familiar(buffer, p),
            self.steps(buffer, p, count).0,
            count,
            kinds,
            !suspect,
        )
    }

    /// `p` is proven; pick between it and any rival phase within two packets.
    fn resolve(&mut self, b: &Buffer, rules: Rules, p: usize, need: usize) -> Resolved {
        let end = p + RIVAL_WINDOW;
        if end + 1 > b.buf.len() {
            // A rival may yet start in the window: look again at each byte.
            self.note_wait(b.buf.len() + 1);
        }
        let mut cands = vec![p];
        let mut q = find_sync(&b.buf, p + 1, end + 1);
        while let Some(r) = q.filter(|r| *r < end) {
            if (r - p) % P != 0 {
                match self.valid_run(b, rules, r, LOCK_PACKETS, false) {
                    None => return Resolved::Need,
                    Some(c) if c == LOCK_PACKETS => cands.push(r),
                    Some(_) => {}
                }
            }
            q = find_sync(&b.buf, r + 1, end + 1);
        }
        if cands.len() == 1 {
            return Resolved::Win(p, need);
        }
        if self.hint_team.is_some() {
            // The user said which team to expect: rivals whose teams differ are decided now.
            let mut hinted = cands.iter().filter(|&&c| self.hinted(b, c));
            if let (Some(&h), None) = (hinted.next(), hinted.next()) {
                return Resolved::Win(h, if h == p { need } else { LOCK_PACKETS });
            }
        }
        let mut best = self.compare(b, rules, &cands, RESOLVE_PACKETS.max(need));
        if matches!(best, Resolved::Tie) {
            self.phase_undecided = true;
            let tied = std::mem::take(&mut self.tied_cands);
            best = self.compare(b, rules, &tied, MAX_RIVAL_PACKETS);
            if matches!(best, Resolved::Tie) {
                self.tied = tied.len();
                return Resolved::Tie;
            }
        }
        if !matches!(best, Resolved::Need) {
            self.phase_undecided = false;
        }
        best
    }

    fn compare(&mut self, b: &Buffer, rules: Rules, cands: &[usize], limit: usize) -> Resolved {
        let mut limit = limit;
        if self.eof {
            let last = *cands.last().unwrap_or(&0);
            limit = limit.min(b.buf.len().saturating_sub(last) / P);
        }
        let mut finished: Vec<(Score, usize)> = Vec::new();
        let mut still_open: Vec<(Score, usize)> = Vec::new();
        for &cand in cands {
            match self.valid_run(b, rules, cand, limit, false) {
                None => {
                    let partial = self.valid_run(b, rules, cand, limit, true).unwrap_or(0);
                    still_open.push((self.score(b, rules, cand, partial), cand));
                }
                Some(count) => finished.push((self.score(b, rules, cand, count), cand)),
            }
        }
        if !still_open.is_empty() {
            if still_open.len() == 1 && finished.iter().all(|f| still_open[0].0 > f.0) {
                let (score, start) = still_open[0];
                return Resolved::Win(start, score.2);
            }
            return Resolved::Need;
        }
        // The best score, first among equals (a stable sort, as in Python).
        let mut best = 0;
        for i in 1..finished.len() {
            if finished[i].0 > finished[best].0 {
                best = i;
            }
        }
        let top = finished[best].0;
        if finished.iter().filter(|f| f.0 == top).count() > 1 {
            let mut tied: Vec<usize> = finished
                .iter()
                .filter(|f| f.0 == top)
                .map(|f| f.1)
                .collect();
            tied.sort_unstable();
            self.tied_cands = tied;
            return Resolved::Tie;
        }
        Resolved::Win(finished[best].1, finished[best].0 .2)
    }

    /// The phase at `start` is proven by `count` packets: take its team and channel. Returns
    /// the team.
    pub(super) fn lock(
        &mut self,
        b: &mut Buffer,
        start: usize,
        count: usize,
        events: &mut Vec<Event>,
    ) -> u16 {
        let team = team_of(&b.buf, start);
        if let Some(old) = self.team.filter(|t| *t != team) {
            b.stats.team_changes += 1;
            events.push(Event::TeamChanged { old, new: team });
        }
        self.team = Some(team);
        self.channel = b.buf[start + CTRL_C_OFFSET] & 0x3F;
        b.stats.locks += 1;
        self.forget_runs();
        self.phase_undecided = false;
        self.undecided_reported = false;
        events.push(Event::SyncAcquired {
            team,
            packets: count,
        });
        team
    }

    /// The packets stranded between the lost lock and the new one at `start`, to accept
    /// before the new lock's chain.
    pub(super) fn backfill(
        &self,
        buffer: &Buffer,
        rules: Rules,
        start: usize,
        team: u16,
    ) -> Vec<usize> {
        let mut found = Vec::new();
        if self.prev_team.is_some_and(|t| t != team) {
            return found;
        }
        let b = &buffer.buf;
        // The FF phase's team must also carry a packet number between the two locks' numbers.
        let suspect = team == FF_TEAM && self.channel == FF_CHANNEL;
        let mut lo_pn = self.last_pn;
        let mut span = b[start + PACKET_NUMBER_OFFSET].wrapping_sub(lo_pn);
        if suspect && !(self.prev_team == Some(team) && (2..=2 * MAX_PACKET_STEP).contains(&span)) {
            return found;
        }
        // Looked for at every byte, as hunting is: a packet that lost bytes makes a window
        // that runs into the next, and that one must still be found.
        let limit = start + 1;
        let mut q = find_sync(b, (buffer.last_start + 1).max(0) as usize, limit);
        while let Some(c) = q.filter(|c| *c < start) {
            let ft = type_bits(b, c);
            let step = b[c + PACKET_NUMBER_OFFSET].wrapping_sub(lo_pn);
            if team_of(b, c) == team
                && b[c + CTRL_C_OFFSET] & 0x3F == self.channel
                && !(rules.mode == Mode::Rc && ft == TYPE_UNDEFINED)
                && !(rules.mode == Mode::Oi && Some(ft) != rules.oi_type)
                && !(suspect && !(0 < step && step < span))
                // One that runs into the new lock's first packet is whole only if its next
                // marker is where it was due; then that first packet lost bytes.
                && (c + P <= start || buffer.marker_at(c + P))
            {
                if suspect {
                    lo_pn = b[c + PACKET_NUMBER_OFFSET];
                    span -= step;
                }
                found.push(c);
            }
            q = find_sync(b, c + 1, limit);
        }
        found
    }
}
