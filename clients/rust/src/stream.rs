//! The streaming decoder: bytes in arbitrary pieces in, frames and events out, for captures
//! and any tool that reads the Dashboard port itself. A line-for-line twin of the Python
//! `ifi_client.protocol.stream` (read its module docstring for the sync rule and the mode
//! rule); the `stream` vectors in `schemas/vectors` and the captures in `tests/captures` hold
//! both to the same frames, events and counters.
//!
//! Sans-IO: no clock, no port. The caller passes each piece with the time it arrived.

use crate::decode::{
    decode_packet, frame_type, DecodeOptions, Source, CTRL_A_OFFSET, CTRL_B_OFFSET, CTRL_C_OFFSET,
    PACKET_NUMBER_OFFSET, PACKET_SIZE,
};
use crate::messages::{Frame, FrameKind, DEFAULT_BATTERY_SCALE};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;

const LOCK_PACKETS: usize = 3;
const RESOLVE_PACKETS: usize = 8;
const LONG_PACKETS: usize = 16;
const MAX_RIVAL_PACKETS: usize = 96;
const DETECT_PACKETS: usize = 6;
const MAX_HOLD: usize = 24;
const RIVAL_WINDOW: usize = 2 * PACKET_SIZE;
const BACKFILL_BYTES: usize = LONG_PACKETS * PACKET_SIZE;
const MAX_PACKET_STEP: u8 = 8;
const HEADER: usize = CTRL_C_OFFSET + 1;
const FF_TEAM: u16 = 0xFFF;
const FF_CHANNEL: u8 = 0x3F;
const TYPE_UNDEFINED: u8 = 0b10;
const P: usize = PACKET_SIZE;
/// No check of the hunt ran out of bytes.
const NO_WATCH: usize = usize::MAX;
/// Runs remembered while hunting; noise makes one per marker it holds.
const MAX_RUNS_KNOWN: usize = 512;

/// A run checked while hunting: packets checked, team, channel, first frame type, broken.
type Run = (usize, Option<u16>, u8, Option<u8>, bool);

/// The stream mode: fixed, or detected from the frame-type bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Auto,
    Rc,
    Oi,
}

/// What `receive_data` returns, in stream order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Frame(Frame),
    UndefinedFrame {
        seq: u64,
        team: u16,
        raw: Vec<u8>,
        rx_time_ns: u64,
    },
    BytesDiscarded(usize),
    SyncAcquired {
        team: u16,
        packets: usize,
    },
    SyncLost(&'static str),
    TeamChanged {
        old: u16,
        new: u16,
    },
    SourceDetected(Source),
    /// The layout changed mid-stream (the jumper moved) at stream byte `offset`.
    SourceChanged {
        old: Source,
        new: Source,
        offset: u64,
    },
    /// Equally valid phases that nothing told apart: none of them is published.
    PhaseUndecided {
        offset: u64,
        rivals: usize,
    },
}

impl Event {
    /// The Python event class this event mirrors, as the stream vectors name them.
    pub fn name(&self) -> &'static str {
        match self {
            Event::Frame(_) => "Frame",
            Event::UndefinedFrame { .. } => "UndefinedFrameReceived",
            Event::BytesDiscarded(_) => "BytesDiscarded",
            Event::SyncAcquired { .. } => "SyncAcquired",
            Event::SyncLost(_) => "SyncLost",
            Event::TeamChanged { .. } => "TeamChanged",
            Event::SourceDetected(_) => "SourceDetected",
            Event::SourceChanged { .. } => "SourceChanged",
            Event::PhaseUndecided { .. } => "PhaseUndecided",
        }
    }
}

/// What the decoder did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Stats {
    pub bytes_in: u64,
    pub bytes_discarded: u64,
    pub bytes_shared: u64,
    pub oi: u64,
    pub legacy: u64,
    pub extended: u64,
    pub status: u64,
    pub undefined: u64,
    pub locks: u64,
    pub resyncs: u64,
    pub candidates_rejected: u64,
    pub team_changes: u64,
    pub mode_changes: u64,
    pub phases_undecided: u64,
}

impl Stats {
    pub fn packets_total(&self) -> u64 {
        self.oi + self.legacy + self.extended + self.status + self.undefined
    }
}

type Held = (u64, Vec<u8>, u64, u64); // (seq, raw, rx time, stream offset)
type Score = (bool, usize, usize, usize, bool);

enum Resolved {
    Need,
    Tie,
    Win(usize, usize),
}

/// The streaming decoder. See the module docs.
pub struct StreamDecoder {
    pub stats: Stats,
    pub next_seq: u64,
    mode: Mode,
    confirm: bool,
    detected: Option<Source>,
    battery_scale: f64,
    team: Option<u16>,
    phase_undecided: bool,
    mode_changed_at: Option<u64>,
    buf: Vec<u8>,
    base: u64,
    pos: usize,
    acct: usize,
    locked: bool,
    last_start: i64,
    channel: u8,
    last_pn: u8,
    prev_team: Option<u16>,
    oi_type: Option<u8>,
    proving: bool,
    succ: [Option<u8>; 4],
    prev_ft: Option<u8>,
    held: Vec<Held>,
    pending: Option<(Vec<u8>, u64, u64)>,
    confirmed_end: u64,
    chunk_ends: Vec<(u64, u64)>,
    undecided_reported: bool,
    tied: usize,
    tied_cands: Vec<usize>,
    eof: bool,
    /// The stream offset the buffer must reach before a hunt can decide anything the last one
    /// did not (where its checks ran out of bytes); 0: hunt on any byte.
    hunt_at: u64,
    /// During a hunt, the earliest index where a check ran out of bytes.
    watch: Cell<usize>,
    /// Runs and packet-number steps checked while hunting, by stream offset; forgotten at
    /// every lock and layout decision, which change the rules a run is checked by.
    runs: RefCell<HashMap<u64, Run>>,
    step_counts: RefCell<HashMap<u64, (usize, usize, usize)>>,
    /// Tests: hunt on every read and check every run from its start, as before.
    #[cfg(test)]
    afresh: bool,
}

fn find_sync(buf: &[u8], from: usize, to: usize) -> Option<usize> {
    let to = to.min(buf.len());
    if from + 2 > to {
        return None;
    }
    buf[from..to]
        .windows(2)
        .position(|w| w == [0xFF, 0xFF])
        .map(|i| from + i)
}

fn type_bits(buf: &[u8], q: usize) -> u8 {
    (buf[q + CTRL_C_OFFSET] >> 6 & 2) | (buf[q + CTRL_A_OFFSET] >> 4 & 1)
}

fn team_at(buf: &[u8], q: usize) -> u16 {
    u16::from(buf[q + CTRL_A_OFFSET] & 0x0F) << 8 | u16::from(buf[q + CTRL_B_OFFSET])
}

impl StreamDecoder {
    pub fn new(mode: Mode) -> Self {
        StreamDecoder {
            stats: Stats::default(),
            next_seq: 0,
            mode,
            confirm: false,
            detected: match mode {
                Mode::Auto => None,
                Mode::Rc => Some(Source::Rc),
                Mode::Oi => Some(Source::Oi),
            },
            battery_scale: DEFAULT_BATTERY_SCALE,
            team: None,
            phase_undecided: false,
            mode_changed_at: None,
            buf: Vec::new(),
            base: 0,
            pos: 0,
            acct: 0,
            locked: false,
            last_start: -1,
            channel: 0,
            last_pn: 0,
            prev_team: None,
            oi_type: None,
            proving: mode == Mode::Auto,
            succ: [None; 4],
            prev_ft: None,
            held: Vec::new(),
            pending: None,
            confirmed_end: 0,
            chunk_ends: Vec::new(),
            undecided_reported: false,
            tied: 0,
            tied_cands: Vec::new(),
            eof: false,
            hunt_at: 0,
            watch: Cell::new(NO_WATCH),
            runs: RefCell::default(),
            step_counts: RefCell::default(),
            #[cfg(test)]
            afresh: false,
        }
    }

    pub fn with_battery_scale(mut self, volts_per_count: f64) -> Self {
        self.battery_scale = volts_per_count;
        self
    }

    /// Emit a packet only once its boundary is confirmed (files; one packet of latency).
    pub fn with_confirm(mut self, confirm: bool) -> Self {
        self.confirm = confirm;
        self
    }

    /// The detected (or fixed) mode.
    pub fn detected(&self) -> Option<Source> {
        self.detected
    }

    pub fn locked(&self) -> bool {
        self.locked
    }

    /// The decoder's team once a lock has proven one.
    pub fn team(&self) -> Option<u16> {
        self.team
    }

    /// Rival phases are being compared past the usual length, or stayed tied.
    pub fn phase_undecided(&self) -> bool {
        self.phase_undecided
    }

    /// Stream offset of the first packet of the last layout change.
    pub fn mode_changed_at(&self) -> Option<u64> {
        self.mode_changed_at
    }

    /// Bytes received but not yet accounted as framed or discarded.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.acct
    }

    /// Accepted packets not yet emitted (mode being proven, or boundary not yet confirmed).
    pub fn held(&self) -> usize {
        self.held.len() + usize::from(self.pending.is_some())
    }

    /// How many more bytes must arrive before `receive_data` can return anything new, so an
    /// I/O shell may wait for that many in one read (a tty's VMIN): the rest of the next
    /// packet while locked (of its header, where a packet waits for its boundary); while
    /// hunting, the bytes up to where the last hunt's checks ran out (at most a packet); 1
    /// while the layout is still being proven. Waiting longer never loses a byte.
    pub fn bytes_wanted(&self) -> usize {
        let have = self.base + self.buf.len() as u64;
        if !self.locked {
            return self.hunt_at.saturating_sub(have).clamp(1, P as u64) as usize;
        }
        if self.proving {
            return 1;
        }
        let next = self.last_start + P as i64;
        let end = next + if self.pending.is_some() { HEADER } else { P } as i64;
        (end - self.buf.len() as i64).clamp(1, P as i64) as usize
    }

    /// Feed bytes that arrived at `rx_time_ns`.
    pub fn receive_data(&mut self, data: &[u8], rx_time_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        if data.is_empty() {
            return events;
        }
        self.buf.extend_from_slice(data);
        self.stats.bytes_in += data.len() as u64;
        self.chunk_ends
            .push((self.base + self.buf.len() as u64, rx_time_ns));
        self.process(&mut events, rx_time_ns);
        self.trim(&mut events);
        events
    }

    /// The input has ended: decide everything still waiting on bytes that will never come.
    pub fn end_of_stream(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        self.eof = true;
        let t = self.chunk_ends.last().map_or(0, |c| c.1);
        self.process(&mut events, t);
        self.eof = false;
        if self.pending.is_some() {
            self.settle(false, &mut events);
        }
        if !self.held.is_empty() {
            let first = type_bits(&self.held[0].1, 0);
            let constant = self.held.iter().all(|h| type_bits(&h.1, 0) == first);
            let mode = if constant && self.held.len() >= 3 {
                Source::Oi
            } else if constant && self.detected.is_some() {
                self.detected.unwrap_or(Source::Rc)
            } else {
                Source::Rc
            };
            self.decide(mode, &mut events);
        }
        self.drop_buffer(&mut events);
        self.locked = false;
        events
    }

    /// Forget partial bytes and the lock (after a reconnect), keeping counters and `seq`.
    pub fn reset(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        if self.locked {
            self.lose_lock(&mut events, "reset");
        }
        if self.pending.is_some() {
            self.settle(false, &mut events);
        }
        self.drop_buffer(&mut events);
        events
    }

    fn drop_buffer(&mut self, events: &mut Vec<Event>) {
        self.discard_to(self.buf.len(), events);
        self.base += self.buf.len() as u64;
        self.buf.clear();
        self.pos = 0;
        self.acct = 0;
        self.last_start = -1;
        self.chunk_ends.clear();
        self.hunt_at = 0;
        self.forget_runs();
    }

    fn forget_runs(&self) {
        self.runs.borrow_mut().clear();
        self.step_counts.borrow_mut().clear();
    }

    /// The last hunt needed bytes that have not all come: hunting again now would redo
    /// every check it made and end the same way.
    fn hunt_waits(&self) -> bool {
        #[cfg(test)]
        if self.afresh {
            return false;
        }
        !self.eof && self.base + (self.buf.len() as u64) < self.hunt_at
    }

    /// A hunt that ran out of bytes: note where the earliest of its checks can go on.
    fn wait_for_bytes(&mut self) -> bool {
        let watch = self.watch.get();
        self.hunt_at = if watch == NO_WATCH {
            0
        } else {
            self.base + watch as u64
        };
        false
    }

    fn note_wait(&self, at: usize) {
        if at < self.watch.get() {
            self.watch.set(at);
        }
    }

    fn process(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        loop {
            if self.locked {
                if self.confirm {
                    self.run_locked_confirmed(events, rx_time_ns);
                } else {
                    self.run_locked(events, rx_time_ns);
                }
                if self.locked {
                    return;
                }
            } else if self.hunt_waits() || !self.hunt(events) {
                return;
            }
        }
    }

    fn earlier_end(&self) -> i64 {
        if self.chunk_ends.len() > 1 {
            (self.chunk_ends[self.chunk_ends.len() - 2].0 - self.base) as i64
        } else {
            -1
        }
    }

    fn fixed_oi(&self) -> Option<u8> {
        if self.mode == Mode::Oi {
            self.oi_type
        } else {
            None
        }
    }

    fn run_locked(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        let n = self.buf.len();
        let team = self.team.unwrap_or(0);
        let fixed_oi = self.fixed_oi();
        let mut q = (self.last_start + P as i64) as usize;
        let earlier_end = self.earlier_end();
        let mut reason = "";
        while q + P <= n {
            let b = &self.buf;
            if b[q] != 0xFF || b[q + 1] != 0xFF {
                reason = "sync marker";
            } else if team_at(b, q) != team {
                reason = "team";
            } else if b[q + CTRL_C_OFFSET] & 0x3F != self.channel {
                reason = "channel";
            } else if fixed_oi.is_some_and(|t| type_bits(b, q) != t) {
                reason = "frame type";
            } else {
                let t = if (q + P) as i64 > earlier_end {
                    rx_time_ns
                } else {
                    self.time_at(q + P)
                };
                // Packets in lock are contiguous: nothing to discard, nothing shared.
                self.accept(q, events, t);
                q += P;
                continue;
            }
            break;
        }
        let b = &self.buf;
        if reason.is_empty() && q + 2 <= n && (b[q] != 0xFF || b[q + 1] != 0xFF) {
            reason = "sync marker";
        }
        if !reason.is_empty() {
            self.lose_lock(events, reason);
        }
    }

    fn run_locked_confirmed(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        let n = self.buf.len();
        let team = self.team.unwrap_or(0);
        let fixed_oi = self.fixed_oi();
        let earlier_end = self.earlier_end();
        let mut q = (self.last_start + P as i64) as usize;
        let mut reason = "";
        while q + 2 <= n {
            if self.buf[q] != 0xFF || self.buf[q + 1] != 0xFF {
                reason = "sync marker";
                break;
            }
            if q + HEADER > n {
                break;
            }
            let team_ok = team_at(&self.buf, q) == team;
            if !team_ok || self.buf[q + CTRL_C_OFFSET] & 0x3F != self.channel {
                // The marker is where it was due: the waiting packet is whole.
                reason = if team_ok { "channel" } else { "team" };
                if self.pending.is_some() {
                    self.settle(false, events);
                }
                break;
            }
            if self.pending.is_some() {
                self.settle(false, events);
            }
            if q + P > n {
                break;
            }
            if fixed_oi.is_some_and(|t| type_bits(&self.buf, q) != t) {
                reason = "frame type";
                break;
            }
            let t = if (q + P) as i64 > earlier_end {
                rx_time_ns
            } else {
                self.time_at(q + P)
            };
            self.accept(q, events, t);
            q += P;
        }
        if !reason.is_empty() {
            self.lose_lock(events, reason);
        }
    }

    fn lose_lock(&mut self, events: &mut Vec<Event>, reason: &'static str) {
        self.locked = false;
        self.forget_runs();
        self.prev_team = self.team;
        self.stats.resyncs += 1;
        self.stats.candidates_rejected += 1;
        events.push(Event::SyncLost(reason));
        self.pos = (self.last_start + 1).max(0) as usize;
    }

    fn reject(&mut self, p: usize) {
        self.stats.candidates_rejected += 1;
        self.pos = p + 1;
    }

    fn hunt(&mut self, events: &mut Vec<Event>) -> bool {
        self.watch.set(NO_WATCH);
        loop {
            let Some(p) = find_sync(&self.buf, self.pos, self.buf.len()) else {
                self.pos = self.pos.max(self.buf.len().saturating_sub(1));
                self.hunt_at = 0; // the next byte may complete a marker
                return false;
            };
            self.pos = p;
            let need = match self.proof(p) {
                None => return self.wait_for_bytes(),
                Some(0) => {
                    self.reject(p);
                    continue;
                }
                Some(c) => c,
            };
            let (start, count) = match self.resolve(p, need) {
                Resolved::Need => return self.wait_for_bytes(),
                Resolved::Tie => {
                    if !self.undecided_reported {
                        self.undecided_reported = true;
                        self.stats.phases_undecided += 1;
                        events.push(Event::PhaseUndecided {
                            offset: self.base + p as u64,
                            rivals: self.tied,
                        });
                    }
                    // Drop the tied phases one packet at a time.
                    self.stats.candidates_rejected += 1;
                    self.pos = p + P;
                    continue;
                }
                Resolved::Win(s, c) => (s, c),
            };
            if start != p {
                match self.proof(start) {
                    None => return self.wait_for_bytes(),
                    Some(0) => {
                        self.reject(p);
                        continue;
                    }
                    Some(_) => {}
                }
            }
            self.hunt_at = 0;
            self.lock(start, count, events);
            return true;
        }
    }

    /// How many consistent packets follow from `p` (up to `limit`); None when still
    /// consistent but the buffer ends first (unless `partial` or at end of stream).
    fn valid_run(&self, p: usize, limit: usize, partial: bool) -> Option<usize> {
        let b = &self.buf;
        let n = b.len();
        // A run checked before goes on from where it stopped; the same phase a packet earlier
        // (tied phases move on a packet at a time) is, past its first packet, this run.
        let at = self.base + p as u64;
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
                    || (q + CTRL_B_OFFSET < n && team.is_some_and(|t| team_at(b, q) != t))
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
                let t = team_at(b, q);
                let c = b[q + CTRL_C_OFFSET] & 0x3F;
                match team {
                    None => {
                        team = Some(t);
                        channel = c;
                    }
                    Some(t0) if t != t0 || c != channel => ok = false,
                    _ => {}
                }
            }
            if ok {
                let ft = type_bits(b, q);
                if self.mode == Mode::Rc && ft == TYPE_UNDEFINED {
                    ok = false;
                }
                if self.mode == Mode::Oi {
                    ok = ft == *first_type.get_or_insert(self.oi_type.unwrap_or(ft));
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
    fn steps(&self, p: usize, count: usize) -> (usize, usize) {
        let b = &self.buf;
        let at = self.base + p as u64;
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

    fn familiar(&self, p: usize) -> bool {
        let team = team_at(&self.buf, p);
        let channel = self.buf[p + CTRL_C_OFFSET] & 0x3F;
        Some(team) == self.team
            && channel == self.channel
            && !(team == FF_TEAM && channel == FF_CHANNEL)
    }

    /// The chain that proves `p` (Some(0): it does not; None: need more bytes).
    fn proof(&self, p: usize) -> Option<usize> {
        if p + HEADER > self.buf.len() {
            self.note_wait(p + HEADER);
            return if self.eof { Some(0) } else { None };
        }
        let team = team_at(&self.buf, p);
        let suspect = team == FF_TEAM && self.buf[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL;
        if self.familiar(p) {
            let count = self.valid_run(p, LOCK_PACKETS, false)?;
            return Some(if count == LOCK_PACKETS {
                LOCK_PACKETS
            } else {
                0
            });
        }
        if suspect || self.team.is_some_and(|t| t != team) {
            let count = self.valid_run(p, RESOLVE_PACKETS, false)?;
            if count == RESOLVE_PACKETS && self.steps(p, count).1 >= RESOLVE_PACKETS - 2 {
                return Some(RESOLVE_PACKETS);
            }
            if suspect || count < RESOLVE_PACKETS {
                return Some(0);
            }
        } else {
            let count = self.valid_run(p, LOCK_PACKETS, false)?;
            if count < LOCK_PACKETS {
                return Some(0);
            }
            if self.steps(p, count).1 == LOCK_PACKETS - 1 {
                return Some(LOCK_PACKETS);
            }
        }
        let count = self.valid_run(p, LONG_PACKETS, false)?;
        if count < LONG_PACKETS {
            return Some(0);
        }
        if self.team.is_some_and(|t| t != team) && self.familiar_within(p) {
            return Some(0);
        }
        Some(LONG_PACKETS)
    }

    /// Whether a chain of the proven team and channel starts inside the LONG_PACKETS after `p`.
    fn familiar_within(&self, p: usize) -> bool {
        let end = p + LONG_PACKETS * P;
        let mut q = find_sync(&self.buf, p + 1, end);
        while let Some(r) = q {
            if r + HEADER > self.buf.len() {
                self.note_wait(r + HEADER);
            } else if self.familiar(r)
                && self.valid_run(r, LOCK_PACKETS, true) == Some(LOCK_PACKETS)
            {
                return true;
            }
            q = find_sync(&self.buf, r + 1, end);
        }
        false
    }

    fn score(&self, p: usize, count: usize) -> Score {
        let b = &self.buf;
        let kinds = if self.detected == Some(Source::Rc) {
            let mut seen = [false; 4];
            for i in 0..count {
                seen[type_bits(b, p + i * P) as usize] = true;
            }
            seen.iter().filter(|s| **s).count()
        } else {
            0
        };
        let suspect = team_at(b, p) == FF_TEAM && b[p + CTRL_C_OFFSET] & 0x3F == FF_CHANNEL;
        (
            self.familiar(p),
            self.steps(p, count).0,
            count,
            kinds,
            !suspect,
        )
    }

    /// `p` is proven; pick between it and any rival phase within two packets.
    fn resolve(&mut self, p: usize, need: usize) -> Resolved {
        let end = p + RIVAL_WINDOW;
        if end + 1 > self.buf.len() {
            // A rival may yet start in the window: look again at each byte.
            self.note_wait(self.buf.len() + 1);
        }
        let mut cands = vec![p];
        let mut q = find_sync(&self.buf, p + 1, end + 1);
        while let Some(r) = q.filter(|r| *r < end) {
            if (r - p) % P != 0 {
                match self.valid_run(r, LOCK_PACKETS, false) {
                    None => return Resolved::Need,
                    Some(c) if c == LOCK_PACKETS => cands.push(r),
                    Some(_) => {}
                }
            }
            q = find_sync(&self.buf, r + 1, end + 1);
        }
        if cands.len() == 1 {
            return Resolved::Win(p, need);
        }
        let mut best = self.compare(&cands, RESOLVE_PACKETS.max(need));
        if matches!(best, Resolved::Tie) {
            self.phase_undecided = true;
            let tied = std::mem::take(&mut self.tied_cands);
            best = self.compare(&tied, MAX_RIVAL_PACKETS);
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

    fn compare(&mut self, cands: &[usize], limit: usize) -> Resolved {
        let mut limit = limit;
        if self.eof {
            let last = *cands.last().unwrap_or(&0);
            limit = limit.min(self.buf.len().saturating_sub(last) / P);
        }
        let mut finished: Vec<(Score, usize)> = Vec::new();
        let mut still_open: Vec<(Score, usize)> = Vec::new();
        for &cand in cands {
            match self.valid_run(cand, limit, false) {
                None => {
                    let partial = self.valid_run(cand, limit, true).unwrap_or(0);
                    still_open.push((self.score(cand, partial), cand));
                }
                Some(count) => finished.push((self.score(cand, count), cand)),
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

    fn lock(&mut self, start: usize, count: usize, events: &mut Vec<Event>) {
        let team = team_at(&self.buf, start);
        if let Some(old) = self.team.filter(|t| *t != team) {
            self.stats.team_changes += 1;
            events.push(Event::TeamChanged { old, new: team });
        }
        self.team = Some(team);
        self.channel = self.buf[start + CTRL_C_OFFSET] & 0x3F;
        self.stats.locks += 1;
        self.forget_runs();
        self.phase_undecided = false;
        self.undecided_reported = false;
        events.push(Event::SyncAcquired {
            team,
            packets: count,
        });
        if self.mode == Mode::Oi && self.oi_type.is_none() {
            self.oi_type = Some(type_bits(&self.buf, start));
        }
        if self.mode == Mode::Auto {
            self.proving = true;
        }
        self.locked = true;
        self.backfill(start, team, events);
        for i in 0..count {
            let q = start + i * P;
            let t = self.time_at(q + P);
            self.accept(q, events, t);
        }
    }

    /// Recover packets stranded between the lost lock and the new one.
    fn backfill(&mut self, start: usize, team: u16, events: &mut Vec<Event>) {
        if self.prev_team.is_some_and(|t| t != team) || start < P {
            return;
        }
        // The FF phase's team must also carry a packet number between the two locks' numbers.
        let suspect = team == FF_TEAM && self.channel == FF_CHANNEL;
        let mut lo_pn = self.last_pn;
        let mut span = self.buf[start + PACKET_NUMBER_OFFSET].wrapping_sub(lo_pn);
        if suspect && !(self.prev_team == Some(team) && (2..=2 * MAX_PACKET_STEP).contains(&span)) {
            return;
        }
        let limit = start - P + 2;
        let mut q = find_sync(&self.buf, (self.last_start + 1).max(0) as usize, limit);
        while let Some(c) = q.filter(|c| *c + P <= start) {
            let b = &self.buf;
            let ft = type_bits(b, c);
            let step = b[c + PACKET_NUMBER_OFFSET].wrapping_sub(lo_pn);
            if team_at(b, c) == team
                && b[c + CTRL_C_OFFSET] & 0x3F == self.channel
                && !(self.mode == Mode::Rc && ft == TYPE_UNDEFINED)
                && !(self.mode == Mode::Oi && Some(ft) != self.oi_type)
                && !(suspect && !(0 < step && step < span))
            {
                if suspect {
                    lo_pn = b[c + PACKET_NUMBER_OFFSET];
                    span -= step;
                }
                let t = self.time_at(c + P);
                self.accept(c, events, t);
                q = find_sync(&self.buf, c + P, limit);
            } else {
                q = find_sync(&self.buf, c + 1, limit);
            }
        }
    }

    fn accept(&mut self, q: usize, events: &mut Vec<Event>, rx_time_ns: u64) {
        if q > self.acct {
            self.discard_to(q, events);
        } else if q < self.acct {
            self.stats.bytes_shared += (self.acct - q) as u64;
        }
        self.acct = q + P;
        self.last_start = q as i64;
        self.pos = q + P;
        let raw = self.buf[q..q + P].to_vec();
        self.last_pn = raw[PACKET_NUMBER_OFFSET];
        let offset = self.base + q as u64;
        if self.confirm {
            if offset < self.confirmed_end {
                // It starts inside a packet a marker confirmed: it is the one that lost a byte.
                self.stats.bytes_discarded += P as u64;
                events.push(Event::BytesDiscarded(P));
                return;
            }
            if let Some(pending) = &self.pending {
                let drop = offset < pending.2 + P as u64;
                self.settle(drop, events);
            }
            self.pending = Some((raw, rx_time_ns, offset));
        } else {
            self.admit(raw, rx_time_ns, offset, events);
        }
    }

    fn settle(&mut self, drop: bool, events: &mut Vec<Event>) {
        let Some((raw, t, offset)) = self.pending.take() else {
            return;
        };
        if drop {
            self.stats.bytes_discarded += P as u64;
            events.push(Event::BytesDiscarded(P));
        } else {
            self.confirmed_end = offset + P as u64;
            self.admit(raw, t, offset, events);
        }
    }

    /// A packet whose boundary stands: number it, then hold it or emit it.
    fn admit(&mut self, raw: Vec<u8>, rx_time_ns: u64, offset: u64, events: &mut Vec<Event>) {
        let seq = self.next_seq;
        self.next_seq += 1;
        if self.mode == Mode::Auto {
            let ft = type_bits(&raw, 0);
            if !self.proving {
                let brk = if self.detected == Some(Source::Oi) {
                    Some(ft) != self.oi_type
                } else {
                    let prev = self.prev_ft.unwrap_or(0);
                    let s = self.succ[prev as usize];
                    let brk = s != Some(ft) && (s.is_some() || Some(ft) == self.prev_ft);
                    if !brk {
                        self.succ[prev as usize] = Some(ft);
                        self.prev_ft = Some(ft);
                    }
                    brk
                };
                self.proving = brk;
            }
            if self.proving {
                self.hold((seq, raw, rx_time_ns, offset), events);
                return;
            }
        }
        self.emit(seq, raw, rx_time_ns, events);
    }

    fn emit(&mut self, seq: u64, raw: Vec<u8>, rx_time_ns: u64, events: &mut Vec<Event>) {
        let source = self.detected.unwrap_or(Source::Rc);
        let opts = DecodeOptions {
            seq,
            rx_time_ns,
            battery_scale: self.battery_scale,
        };
        match decode_packet(&raw, source, opts) {
            Ok(frame) => {
                match frame.kind() {
                    FrameKind::Oi => self.stats.oi += 1,
                    FrameKind::Legacy => self.stats.legacy += 1,
                    FrameKind::Extended => self.stats.extended += 1,
                    FrameKind::Status => self.stats.status += 1,
                }
                events.push(Event::Frame(frame));
            }
            Err(_) => {
                self.stats.undefined += 1;
                events.push(Event::UndefinedFrame {
                    seq,
                    team: team_at(&raw, 0),
                    raw,
                    rx_time_ns,
                });
            }
        }
    }

    fn hold(&mut self, item: Held, events: &mut Vec<Event>) {
        self.held.push(item);
        let n = self.held.len();
        let types: Vec<u8> = self.held[n.saturating_sub(DETECT_PACKETS)..]
            .iter()
            .map(|h| type_bits(&h.1, 0))
            .collect();
        let k = types.len();
        let last = types[k - 1];
        let rotates = n >= 3 && types[k - 3] != types[k - 2] && types[k - 2] != types[k - 1];
        let oi_again = self.detected == Some(Source::Oi)
            && n >= LOCK_PACKETS
            && types[k - LOCK_PACKETS..]
                .iter()
                .all(|t| Some(*t) == self.oi_type);
        let constant = n >= DETECT_PACKETS && types.iter().all(|t| *t == last);
        if rotates {
            self.decide(Source::Rc, events);
        } else if oi_again || constant {
            self.decide(Source::Oi, events);
        } else if n >= MAX_HOLD {
            self.decide(Source::Rc, events);
        }
    }

    fn decide(&mut self, source: Source, events: &mut Vec<Event>) {
        self.forget_runs();
        let old = self.detected;
        let held = std::mem::take(&mut self.held);
        let types: Vec<u8> = held.iter().map(|h| type_bits(&h.1, 0)).collect();
        let last = *types.last().unwrap_or(&0);
        self.detected = Some(source);
        self.proving = false;
        if source == Source::Oi {
            self.oi_type = Some(last);
        } else {
            self.succ = [None; 4];
            for w in types.windows(2) {
                if w[0] != w[1] {
                    self.succ[w[0] as usize] = Some(w[1]);
                }
            }
        }
        self.prev_ft = Some(last);
        match old {
            None => events.push(Event::SourceDetected(source)),
            Some(o) if o != source => {
                let offset = held.first().map_or(0, |h| h.3);
                self.stats.mode_changes += 1;
                self.mode_changed_at = Some(offset);
                events.push(Event::SourceChanged {
                    old: o,
                    new: source,
                    offset,
                });
            }
            _ => {}
        }
        for (seq, raw, t, _) in held {
            self.emit(seq, raw, t, events);
        }
    }

    fn discard_to(&mut self, index: usize, events: &mut Vec<Event>) {
        if index > self.acct {
            let count = index - self.acct;
            self.stats.bytes_discarded += count as u64;
            events.push(Event::BytesDiscarded(count));
            self.acct = index;
        }
    }

    fn time_at(&self, end: usize) -> u64 {
        let target = self.base + end as u64;
        self.chunk_ends
            .iter()
            .find(|c| c.0 >= target)
            .or(self.chunk_ends.last())
            .map_or(0, |c| c.1)
    }

    fn trim(&mut self, events: &mut Vec<Event>) {
        let floor = self.last_start + 1;
        let pos = self.pos as i64;
        let keep = if self.locked {
            floor
        } else {
            floor.min(pos).max(pos - BACKFILL_BYTES as i64)
        };
        if keep <= 0 {
            return;
        }
        let keep = keep as usize;
        if self
            .pending
            .as_ref()
            .is_some_and(|p| self.base + keep as u64 >= p.2 + P as u64)
        {
            self.settle(false, events);
        }
        self.discard_to(keep, events);
        self.buf.drain(..keep);
        self.base += keep as u64;
        self.pos -= keep;
        self.acct -= keep;
        self.last_start -= keep as i64;
        while self.chunk_ends.len() > 1 && self.chunk_ends[0].0 <= self.base {
            self.chunk_ends.remove(0);
        }
    }
}

/// `frame_type` for one packet, re-exported for tools that sort raw packets.
pub fn packet_kind(raw: &[u8]) -> Option<FrameKind> {
    frame_type(raw)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(d: &StreamDecoder) -> impl PartialEq + std::fmt::Debug {
        (
            d.buf.clone(),
            (d.base, d.pos, d.acct, d.last_start, d.locked, d.next_seq),
            (d.detected, d.team, d.phase_undecided, d.stats.clone()),
        )
    }

    /// Every capture in reads of 1 to 30 bytes: the same events after every read, and the
    /// same state, as a decoder that hunts on every read and checks every run afresh.
    #[test]
    fn a_hunt_that_waits_for_bytes_decides_what_hunting_every_read_decides() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/captures");
        let mut captures: Vec<_> = std::fs::read_dir(&dir)
            .expect("tests/captures")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "bin"))
            .collect();
        captures.sort();
        assert!(captures.len() > 10);
        let mut seed = 12345u64;
        for path in &captures {
            let data = std::fs::read(path).expect("a capture");
            for mode in [Mode::Auto, Mode::Rc, Mode::Oi] {
                let mut waits = StreamDecoder::new(mode);
                let mut every = StreamDecoder::new(mode);
                every.afresh = true;
                let mut i = 0;
                while i < data.len() {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let n = 1 + (seed >> 33) as usize % 30;
                    let chunk = &data[i..(i + n).min(data.len())];
                    let t = i as u64;
                    assert_eq!(
                        waits.receive_data(chunk, t),
                        every.receive_data(chunk, t),
                        "{path:?} {mode:?} at {i}"
                    );
                    assert_eq!(state(&waits), state(&every), "{path:?} {mode:?} at {i}");
                    i += n;
                }
                assert_eq!(waits.end_of_stream(), every.end_of_stream());
            }
        }
    }

    /// The Python twin's test of the same name, on a capture of a clean RC stream.
    #[test]
    fn bytes_wanted_is_the_rest_of_the_next_packet_once_locked() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/captures/rc-packet-number-counts.bin");
        let data = std::fs::read(path).expect("a capture");
        let mut d = StreamDecoder::new(Mode::Rc);
        assert_eq!(d.bytes_wanted(), 1); // hunting: any byte may matter
        d.receive_data(&data[..P * 10], 0);
        assert!(d.locked() && d.bytes_wanted() == P);
        d.receive_data(&data[P * 10..P * 10 + 10], 0);
        assert_eq!(d.bytes_wanted(), 16);
        d.receive_data(&data[P * 10 + 10..P * 11], 0);
        assert_eq!(d.bytes_wanted(), P);
        d.receive_data(&[0, 0], 0); // no marker: the lock goes
        assert!(!d.locked() && d.bytes_wanted() == 1);
        let mut c = StreamDecoder::new(Mode::Rc).with_confirm(true);
        c.receive_data(&data[..P * 10], 0);
        assert!(c.locked() && c.held() == 1 && c.bytes_wanted() == HEADER);
    }

    /// Remembered runs and steps (carried a packet on, as tied phases move) against the same
    /// checks made from scratch, on packets whose numbers step by one, by two, randomly or
    /// not at all, with noise between runs of them.
    #[test]
    fn remembered_runs_and_steps_are_what_checking_afresh_gives() {
        let mut seed = 99u64;
        let mut next = move |m: usize| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as usize % m
        };
        for _ in 0..150 {
            let mut buf = Vec::new();
            let style = next(4);
            for i in 0..4 + next(27) {
                let mut packet: Vec<u8> = (0..P).map(|_| next(256) as u8).collect();
                packet[0] = 0xFF;
                packet[1] = 0xFF;
                packet[CTRL_A_OFFSET] = 0x04;
                packet[CTRL_B_OFFSET] = 0xD2;
                packet[PACKET_NUMBER_OFFSET] = match style {
                    0 => i as u8,
                    1 => (2 * i) as u8,
                    2 => 7,
                    _ => next(256) as u8,
                };
                buf.extend_from_slice(&packet);
                if next(10) == 0 {
                    buf.extend((0..1 + next(30)).map(|_| next(256) as u8));
                }
            }
            let mode = [Mode::Auto, Mode::Rc, Mode::Oi][next(3)];
            let mut remembering = StreamDecoder::new(mode);
            let mut afresh = StreamDecoder::new(mode);
            afresh.afresh = true;
            remembering.buf = buf.clone();
            afresh.buf = buf.clone();
            let starts: Vec<usize> = (0..buf.len() - 1)
                .filter(|&i| buf[i] == 0xFF && buf[i + 1] == 0xFF)
                .collect();
            for _ in 0..40 {
                let mut p = starts[next(starts.len())];
                while p + P <= buf.len() && next(5) != 0 {
                    let limit = 1 + next(40);
                    assert_eq!(
                        remembering.valid_run(p, limit, false),
                        afresh.valid_run(p, limit, false)
                    );
                    let count = (1 + next(40)).min((buf.len() - p - 14) / P + 1);
                    assert_eq!(remembering.steps(p, count), afresh.steps(p, count));
                    p += P;
                }
            }
        }
    }
}
