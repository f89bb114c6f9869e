//! The streaming decoder: bytes in arbitrary pieces in, frames and events out, for captures
//! and any tool that reads the Dashboard port itself. A line-for-line twin of the Python
//! gateway's `gateway/decoder.py` (read its module docstring for the sync strategy); the
//! `stream` vectors in `schemas/vectors` hold both to the same frames, events and counters.
//!
//! Sans-IO: no clock, no port. The caller passes each piece with the time it arrived.

use crate::decode::{
    decode_packet, frame_type, DecodeOptions, Source, CTRL_A_OFFSET, CTRL_B_OFFSET, CTRL_C_OFFSET,
    PACKET_NUMBER_OFFSET, PACKET_SIZE,
};
use crate::messages::{Frame, FrameKind, DEFAULT_BATTERY_SCALE};

const LOCK_PACKETS: usize = 3;
const RESOLVE_PACKETS: usize = 8;
const DETECT_PACKETS: usize = 6;
const RIVAL_WINDOW: usize = 2 * PACKET_SIZE;
const BACKFILL_BYTES: usize = 6 * PACKET_SIZE;
const MAX_PACKET_STEP: u8 = 8;
const TYPE_UNDEFINED: u8 = 0b10;
const P: usize = PACKET_SIZE;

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
}

impl Stats {
    pub fn packets_total(&self) -> u64 {
        self.oi + self.legacy + self.extended + self.status + self.undefined
    }
}

/// The streaming decoder. See the module docs.
pub struct StreamDecoder {
    pub stats: Stats,
    pub next_seq: u64,
    detected: Option<Source>,
    battery_scale: f64,
    team: Option<u16>,
    buf: Vec<u8>,
    base: u64,
    pos: usize,
    acct: usize,
    locked: bool,
    last_start: i64,
    last_pn: u8,
    channel: u8,
    prev_team: Option<u16>,
    oi_type: Option<u8>,
    held: Vec<(u64, Vec<u8>, u64)>,
    chunk_ends: Vec<(u64, u64)>,
    eof: bool,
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

type Score = (usize, usize, usize, bool);

impl StreamDecoder {
    pub fn new(mode: Mode) -> Self {
        StreamDecoder {
            stats: Stats::default(),
            next_seq: 0,
            detected: match mode {
                Mode::Auto => None,
                Mode::Rc => Some(Source::Rc),
                Mode::Oi => Some(Source::Oi),
            },
            battery_scale: DEFAULT_BATTERY_SCALE,
            team: None,
            buf: Vec::new(),
            base: 0,
            pos: 0,
            acct: 0,
            locked: false,
            last_start: -1,
            last_pn: 0,
            channel: 0,
            prev_team: None,
            oi_type: None,
            held: Vec::new(),
            chunk_ends: Vec::new(),
            eof: false,
        }
    }

    pub fn with_battery_scale(mut self, volts_per_count: f64) -> Self {
        self.battery_scale = volts_per_count;
        self
    }

    /// The detected (or fixed) mode.
    pub fn detected(&self) -> Option<Source> {
        self.detected
    }

    pub fn locked(&self) -> bool {
        self.locked
    }

    /// Bytes received but not yet accounted as framed or discarded.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.acct
    }

    /// Accepted packets an `Auto` stream holds until the mode is detected.
    pub fn held(&self) -> usize {
        self.held.len()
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
        if !self.held.is_empty() {
            let first = type_bits(&self.held[0].1, 0);
            let constant = self.held.iter().all(|h| type_bits(&h.1, 0) == first);
            let mode = if constant && self.held.len() >= 3 {
                Source::Oi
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
    }

    fn process(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        loop {
            if self.locked {
                self.run_locked(events, rx_time_ns);
                if self.locked {
                    return;
                }
            } else if !self.hunt(events) {
                return;
            }
        }
    }

    fn run_locked(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        let n = self.buf.len();
        let team = self.team.unwrap_or(0);
        let mut q = (self.last_start + P as i64) as usize;
        let start = q;
        let earlier_end = if self.chunk_ends.len() > 1 {
            (self.chunk_ends[self.chunk_ends.len() - 2].0 - self.base) as i64
        } else {
            -1
        };
        let mut reason = "";
        while q + P <= n {
            let b = &self.buf;
            if b[q] != 0xFF || b[q + 1] != 0xFF {
                reason = "sync marker";
            } else if team_at(b, q) != team {
                reason = "team";
            } else if b[q + CTRL_C_OFFSET] & 0x3F != self.channel {
                reason = "channel";
            } else if !(1..=MAX_PACKET_STEP)
                .contains(&b[q + PACKET_NUMBER_OFFSET].wrapping_sub(self.last_pn))
            {
                reason = "packet number";
            } else if self.oi_type.is_some_and(|t| type_bits(b, q) != t) {
                reason = "frame type";
            } else {
                self.last_pn = b[q + PACKET_NUMBER_OFFSET];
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
        if q != start {
            self.acct = q;
            self.pos = q;
        }
        let b = &self.buf;
        if reason.is_empty() && q + 2 <= n && (b[q] != 0xFF || b[q + 1] != 0xFF) {
            reason = "sync marker";
        }
        if !reason.is_empty() {
            self.lose_lock(events, reason);
        }
    }

    fn lose_lock(&mut self, events: &mut Vec<Event>, reason: &'static str) {
        self.locked = false;
        self.prev_team = self.team;
        self.stats.resyncs += 1;
        self.stats.candidates_rejected += 1;
        events.push(Event::SyncLost(reason));
        self.pos = (self.last_start + 1).max(0) as usize;
    }

    fn hunt(&mut self, events: &mut Vec<Event>) -> bool {
        loop {
            let Some(p) = find_sync(&self.buf, self.pos, self.buf.len()) else {
                self.pos = self.pos.max(self.buf.len().saturating_sub(1));
                return false;
            };
            self.pos = p;
            match self.valid_run(p, LOCK_PACKETS, false) {
                None => return false,
                Some(c) if c < LOCK_PACKETS => {
                    self.stats.candidates_rejected += 1;
                    self.pos = p + 1;
                    continue;
                }
                Some(_) => {}
            }
            let Some((start, mut count)) = self.resolve(p) else {
                return false;
            };
            let team = team_at(&self.buf, start);
            if team == 0xFFF || self.team.is_some_and(|t| t != team) {
                // Another robot, or a phase made of data bytes: demand the longer proof.
                let Some(c) = self.valid_run(start, RESOLVE_PACKETS, false) else {
                    return false;
                };
                count = c;
                let s = self.score(start, count);
                if (s.0, s.1) < (RESOLVE_PACKETS, RESOLVE_PACKETS - 2) {
                    self.stats.candidates_rejected += 1;
                    self.pos = p + 1;
                    continue;
                }
            }
            self.lock(start, count, events);
            return true;
        }
    }

    /// How many consistent packets follow from `p` (up to `limit`); None when still
    /// consistent but the buffer ends first (unless `partial` or at end of stream).
    fn valid_run(&self, p: usize, limit: usize, partial: bool) -> Option<usize> {
        let b = &self.buf;
        let n = b.len();
        let mut team: Option<u16> = None;
        let mut channel = 0u8;
        let mut first_type: Option<u8> = None;
        let mut last_pn: Option<u8> = None;
        for i in 0..limit {
            let q = p + i * P;
            if q + P > n {
                if q + 2 <= n && (b[q] != 0xFF || b[q + 1] != 0xFF) {
                    return Some(i);
                }
                if q + CTRL_B_OFFSET < n && team.is_some_and(|t| team_at(b, q) != t) {
                    return Some(i);
                }
                return if partial || self.eof { Some(i) } else { None };
            }
            if b[q] != 0xFF || b[q + 1] != 0xFF {
                return Some(i);
            }
            let t = team_at(b, q);
            let c = b[q + CTRL_C_OFFSET] & 0x3F;
            match team {
                None => {
                    team = Some(t);
                    channel = c;
                }
                Some(t0) if t != t0 || c != channel => return Some(i),
                _ => {}
            }
            let pn = b[q + PACKET_NUMBER_OFFSET];
            if last_pn.is_some_and(|l| !(1..=MAX_PACKET_STEP).contains(&pn.wrapping_sub(l))) {
                return Some(i);
            }
            last_pn = Some(pn);
            let ft = type_bits(b, q);
            if self.detected == Some(Source::Rc) && ft == TYPE_UNDEFINED {
                return Some(i);
            }
            if self.detected == Some(Source::Oi) && first_type.is_some_and(|f| f != ft) {
                return Some(i);
            }
            first_type.get_or_insert(ft);
        }
        Some(limit)
    }

    fn score(&self, p: usize, count: usize) -> Score {
        let b = &self.buf;
        let starts: Vec<usize> = (0..count).map(|i| p + i * P).collect();
        let ones = starts
            .windows(2)
            .filter(|w| {
                b[w[1] + PACKET_NUMBER_OFFSET].wrapping_sub(b[w[0] + PACKET_NUMBER_OFFSET]) == 1
            })
            .count();
        let kinds = if self.detected == Some(Source::Rc) {
            let mut seen = [false; 4];
            for &q in &starts {
                seen[type_bits(b, q) as usize] = true;
            }
            seen.iter().filter(|s| **s).count()
        } else {
            0
        };
        (count, ones, kinds, team_at(b, p) != 0xFFF)
    }

    /// `p` starts a valid chain; pick between it and any rival phase within two packets.
    fn resolve(&self, p: usize) -> Option<(usize, usize)> {
        let end = p + RIVAL_WINDOW;
        let mut rivals = Vec::new();
        let mut q = find_sync(&self.buf, p + 1, end + 1);
        while let Some(r) = q.filter(|r| *r < end) {
            if (r - p) % P != 0 {
                match self.valid_run(r, LOCK_PACKETS, false) {
                    None => return None,
                    Some(c) if c >= LOCK_PACKETS => rivals.push(r),
                    Some(_) => {}
                }
            }
            q = find_sync(&self.buf, r + 1, end + 1);
        }
        if rivals.is_empty() {
            return Some((p, LOCK_PACKETS));
        }
        let mut finished: Vec<(Score, usize)> = Vec::new();
        let mut still_open: Vec<(usize, usize)> = Vec::new();
        for cand in std::iter::once(p).chain(rivals) {
            match self.valid_run(cand, RESOLVE_PACKETS, false) {
                None => still_open.push((self.valid_run(cand, RESOLVE_PACKETS, true)?, cand)),
                Some(count) => finished.push((self.score(cand, count), cand)),
            }
        }
        if !still_open.is_empty() {
            let best_done = finished.iter().map(|f| f.0 .0).max().unwrap_or(0);
            if still_open.len() == 1 && still_open[0].0 > best_done {
                let (count, start) = still_open[0];
                return Some((start, count));
            }
            return None;
        }
        // The best score; the earliest candidate among equals.
        let mut best = finished[0];
        for f in &finished[1..] {
            if f.0 > best.0 {
                best = *f;
            }
        }
        Some((best.1, best.0 .0))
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
        events.push(Event::SyncAcquired {
            team,
            packets: count,
        });
        if self.detected == Some(Source::Oi) && self.oi_type.is_none() {
            self.oi_type = Some(type_bits(&self.buf, start));
        }
        self.locked = true;
        self.backfill(start, team, events);
        for i in 0..count {
            let q = start + i * P;
            let t = self.time_at(q + P);
            self.accept(q, events, t);
        }
        self.last_pn = self.buf[self.last_start as usize + PACKET_NUMBER_OFFSET];
    }

    /// Recover packets stranded between the lost lock and the new one.
    fn backfill(&mut self, start: usize, team: u16, events: &mut Vec<Event>) {
        if self.prev_team != Some(team) || start < P {
            return;
        }
        let mut lo_pn = self.last_pn;
        let hi_pn = self.buf[start + PACKET_NUMBER_OFFSET];
        let mut span = hi_pn.wrapping_sub(lo_pn);
        if !(2..=2 * MAX_PACKET_STEP).contains(&span) {
            return;
        }
        let limit = start - P + 2;
        let mut q = find_sync(&self.buf, (self.last_start + 1).max(0) as usize, limit);
        while let Some(c) = q.filter(|c| *c + P <= start) {
            let b = &self.buf;
            let step = b[c + PACKET_NUMBER_OFFSET].wrapping_sub(lo_pn);
            let ft = type_bits(b, c);
            if team_at(b, c) == team
                && 0 < step
                && step < span
                && b[c + CTRL_C_OFFSET] & 0x3F == self.channel
                && !(self.detected == Some(Source::Rc) && ft == TYPE_UNDEFINED)
                && self.oi_type.is_none_or(|t| t == ft)
            {
                let t = self.time_at(c + P);
                self.accept(c, events, t);
                lo_pn = self.buf[c + PACKET_NUMBER_OFFSET];
                span -= step;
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
        let seq = self.next_seq;
        self.next_seq += 1;
        if self.detected.is_none() {
            self.hold(seq, raw, rx_time_ns, events);
        } else {
            self.emit(seq, raw, rx_time_ns, events);
        }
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

    fn hold(&mut self, seq: u64, raw: Vec<u8>, rx_time_ns: u64, events: &mut Vec<Event>) {
        self.held.push((seq, raw, rx_time_ns));
        let first = type_bits(&self.held[0].1, 0);
        if self.held.iter().any(|h| type_bits(&h.1, 0) != first) {
            self.decide(Source::Rc, events);
        } else if self.held.len() >= DETECT_PACKETS {
            self.decide(Source::Oi, events);
        }
    }

    fn decide(&mut self, source: Source, events: &mut Vec<Event>) {
        self.detected = Some(source);
        if source == Source::Oi {
            self.oi_type = Some(type_bits(&self.held[0].1, 0));
        }
        events.push(Event::SourceDetected(source));
        for (seq, raw, t) in std::mem::take(&mut self.held) {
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
