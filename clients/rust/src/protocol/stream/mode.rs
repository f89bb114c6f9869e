//! Which layout the port carries (RC or OI, the mode rule of the [module](super)): proving
//! it, following the jumper, and holding only the packets whose layout is genuinely in doubt.
//!
//! The holding rule, once a layout is in force (`Auto`):
//!
//! - RC. OI's type bits are constant, so a packet whose type differs from its predecessor's
//!   cannot be the second packet of an OI run: it is published on its 26th byte. So is a
//!   repeat that the stream's own pattern explains: the cycle of types (period 1 to
//!   `MAX_PERIOD`) that best explains the last `FIT_WINDOW` types, tolerant of packets out of
//!   pattern, predicts the same type at the packet's position and its predecessor's (an order
//!   that sends a type twice running, such as legacy, legacy, extended, status). Only an
//!   unexplained repeat is held, and the next packet decides it: another type, RC (released
//!   at once); the same type where the pattern puts another type again, the jumper moved to
//!   OI (the run is released as OI; with no pattern learned yet, a run of `DETECT_PACKETS`).
//!   In a stream whose unexplained repeats have turned out RC within the last
//!   `IRREGULAR_PACKETS` packets (frames out of pattern), they are published at once, and OI
//!   needs a run of `IRREGULAR_RUN` with two out of place.
//! - OI. A packet of another type is held until the next ones decide: three of OI's type in
//!   a row after it, a bit flip (it was OI: released as OI); types that rotate, the jumper
//!   moved to RC.
//! - Alternating layouts (OI and RC packets every other packet: the learned cycle has one type
//!   at every other place and all three RC types between) are recognised at the first repeat
//!   after the cycle shows (two of its cycles); from then on each packet is published in its
//!   own layout.
//!
//! What can be published under the wrong layout at a jumper move, and is counted
//! (`layout_doubtful`): from RC to OI, the OI packets before the first repeat the RC pattern
//! does not explain, that is the first OI packet when its type differs from the last RC
//! packet's (at most that one for any order that never sends a type twice running, the
//! simulator's included), plus, for an order that does, the repeats of that type the order
//! predicts next; in a stream with frames out of pattern, the run up to `IRREGULAR_RUN`. From
//! OI to RC, the RC packets before the first whose type differs from the OI's (none when it is
//! the first). An alternation's OI packets before it is recognised (six for an OI alternating
//! with the three RC frames). A Legacy-only RC reads as OI. Under a steady stream, a doubt the
//! next two packets do not settle is given up at [`HOLD_NS`] (below) under the layout in force.
//!
//! Held packets never wait past [`HOLD_NS`] of the caller's clock (`timer`/`handle_timer`):
//! then they are published under the layout in force, or dropped and counted when they are not
//! valid there (another type than OI's).
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/mode.py`.

use crate::protocol::layout::{
    team_of, type_bits, Mode, Source, DEFAULT_BATTERY_SCALE, PACKET_SIZE, TYPE_EXTENDED,
    TYPE_LEGACY, TYPE_STATUS,
};
use crate::protocol::messages::FrameKind;
use crate::protocol::packet::{decode_packet, DecodeOptions};

use super::buffer::{Held, Stats};
use super::events::Event;
use super::phase::{Rules, LOCK_PACKETS};

/// Packets of one frame type in a row that prove OI.
const DETECT_PACKETS: usize = 6;
/// Undecided packets held before RC is assumed.
const MAX_HOLD: usize = 24;

/// The longest cycle of RC frame types learned.
pub(super) const MAX_PERIOD: usize = 8;
/// The types a cycle is fitted over.
const FIT_WINDOW: u64 = 48;
/// Packets between two fits (a fit is made only when a repeat needs it).
const FIT_EVERY: u64 = 8;
/// A shorter cycle this close to the best one's agreement is preferred.
const FIT_SLACK: f64 = 0.1;
/// Agreement below this: no pattern, nothing explained.
const FIT_MIN: f64 = 0.6;
/// How long after an unexplained repeat turned out RC the stream counts as irregular.
const IRREGULAR_PACKETS: u64 = 64;
/// In a stream with frames out of pattern, the run of one type that means OI.
const IRREGULAR_RUN: u64 = 8;
/// How long a held packet may wait, in the caller's nanoseconds: two packet periods (26.2 ms)
/// and a little. Past it, the decoder's `handle_timer` decides it under the layout in force.
pub const HOLD_NS: u64 = 55_000_000;
/// Types remembered, a power of two.
const HISTORY: usize = 64;
const MASK: u64 = HISTORY as u64 - 1;
/// The three RC frame types, as a set of type bits.
const RC_TYPES: u8 = 1 << TYPE_LEGACY | 1 << TYPE_EXTENDED | 1 << TYPE_STATUS;

/// What the held packets wait for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Doubt {
    /// Nothing is held.
    None,
    /// The layout is being proven (first lock, or any lock since: the jumper may have moved).
    Proof,
    /// RC in force: an unexplained repeat, and the packets of its run after it.
    RcRun,
    /// OI in force: a packet of another type, and those after it.
    OiOther,
}

/// RC in force: the types of the packets since the last lock or layout decision, in a ring
/// indexed by a running count, and what the pattern learned from them says.
#[derive(Debug, Clone)]
pub(super) struct History {
    types: [u8; HISTORY],
    /// Packets recorded (the next one's index).
    n: u64,
    /// Index of the first packet of the current history.
    from: u64,
    /// The last recorded type (None: none since the history began).
    pub(super) prev_ft: Option<u8>,
    /// Index of the first packet of the run of one type the last one ends.
    run_start: u64,
    /// The run `run_odd` counts in.
    odd_run: u64,
    /// Repeats in that run that the pattern puts another type in the place of.
    run_odd: u64,
    /// Index before which unexplained repeats are published.
    irregular_until: u64,
    /// The learned cycle (0: none) and its type at each index modulo the period.
    period: usize,
    pattern: [u8; MAX_PERIOD],
    /// `n` when it was learned (None: learn at the next need).
    fit_at: Option<u64>,
    /// Alternating layouts: the parity of the OI packets, and their type bits.
    pub(super) alt_parity: Option<u64>,
    alt_type: u8,
}

impl Default for History {
    fn default() -> Self {
        History {
            types: [0; HISTORY],
            n: 0,
            from: 0,
            prev_ft: None,
            run_start: 0,
            odd_run: 0,
            run_odd: 0,
            irregular_until: 0,
            period: 0,
            pattern: [0; MAX_PERIOD],
            fit_at: None,
            alt_parity: None,
            alt_type: 0,
        }
    }
}

impl History {
    /// Packets were lost or the layout changed: the pattern starts again.
    pub(super) fn restart(&mut self) {
        self.from = self.n;
        self.prev_ft = None;
        self.run_start = self.n;
        self.odd_run = self.n;
        self.run_odd = 0;
        self.period = 0;
        self.fit_at = None;
        self.alt_parity = None;
        self.alt_type = 0;
    }

    fn record(&mut self, ft: u8) {
        let n = self.n;
        if Some(ft) != self.prev_ft {
            self.run_start = n;
        }
        self.types[(n & MASK) as usize] = ft;
        self.n = n + 1;
        self.prev_ft = Some(ft);
    }

    fn at(&self, i: u64) -> u8 {
        self.types[(i & MASK) as usize]
    }

    /// The first index a fit looks at.
    fn window_start(&self) -> u64 {
        self.from.max(self.n.saturating_sub(FIT_WINDOW))
    }

    /// Fit again when the pattern is due: every packet while the history is short (a pattern
    /// shows sooner), every `FIT_EVERY` after.
    fn refit_if_due(&mut self) {
        let n = self.n;
        let every = if n - self.from > FIT_WINDOW / 2 {
            FIT_EVERY
        } else {
            1
        };
        if self.fit_at.is_none_or(|at| n - at >= every) {
            self.fit();
        }
    }

    /// Learn the cycle of types that best explains the recent ones (the shortest of those
    /// nearly as good) and its majority type at each position.
    fn fit(&mut self) {
        let n = self.n;
        let lo = self.window_start();
        self.fit_at = Some(n);
        let mut rates = [(0usize, 0f64); MAX_PERIOD];
        let mut found = 0;
        for k in 1..=MAX_PERIOD {
            let start = lo + k as u64;
            if n < start + (k as u64).max(4) {
                break; // not one whole cycle (nor four packets) to compare
            }
            let same = (start..n)
                .filter(|&j| self.at(j) == self.at(j - k as u64))
                .count();
            rates[found] = (k, same as f64 / (n - start) as f64);
            found += 1;
        }
        self.period = 0;
        let rates = &rates[..found];
        let Some(top) = rates.iter().map(|r| r.1).reduce(f64::max) else {
            return;
        };
        if top < FIT_MIN {
            return;
        }
        let Some(&(k, _)) = rates.iter().find(|r| r.1 >= top - FIT_SLACK) else {
            return;
        };
        for r in 0..k {
            let mut votes = [0u32; 4];
            // The latest index at position r.
            let mut i = (n - 1 - (n - 1 - r as u64) % k as u64) as i64;
            let last = self.at(i as u64);
            for _ in 0..4 {
                if i < lo as i64 {
                    break;
                }
                votes[self.at(i as u64) as usize] += 1;
                i -= k as i64;
            }
            let best = votes.iter().copied().max().unwrap_or(0);
            self.pattern[r] = if votes[last as usize] == best {
                last
            } else {
                votes.iter().position(|&v| v == best).unwrap_or(0) as u8
            };
        }
        self.period = k;
    }

    /// Whether the learned pattern predicts `ft` at the next index and the one before.
    fn explained(&mut self, ft: u8) -> bool {
        self.refit_if_due();
        let (n, k) = (self.n, self.period as u64);
        k > 0
            && n > 0
            && self.pattern[((n - 1) % k) as usize] == ft
            && ft == self.pattern[(n % k) as usize]
    }

    /// Whether the learned pattern (fitted by `explained` just before) predicts another type
    /// than `ft` at the next index: a repeat there is evidence of OI, where one that fits its
    /// own place but follows a packet out of place is not.
    fn out_of_place(&self, ft: u8) -> bool {
        let k = self.period as u64;
        k > 0 && self.pattern[(self.n % k) as usize] != ft
    }

    /// Whether the learned cycle has every other packet of one type and the packets between
    /// rotating through all three RC types (an OI interleaved with an RC stream); notes its
    /// parity and type.
    fn alternation(&mut self) -> bool {
        self.refit_if_due();
        let k = self.period;
        if k < 4 || k % 2 != 0 {
            return false;
        }
        let set = |parity: usize| {
            (parity..k)
                .step_by(2)
                .fold(0u8, |s, r| s | 1 << self.pattern[r])
        };
        for parity in 0..2 {
            let same = set(parity);
            if same.count_ones() == 1 && set(1 - parity) & RC_TYPES == RC_TYPES {
                self.alt_parity = Some(parity as u64);
                self.alt_type = same.trailing_zeros() as u8;
                return true;
            }
        }
        false
    }

    /// Repeats out of place in the current run.
    fn odd(&self) -> u64 {
        if self.odd_run == self.run_start {
            self.run_odd
        } else {
            0
        }
    }
}

/// The layout part: the mode asked for and the layout in force, what the held packets wait
/// for, the RC history, and the numbering and decoding of each packet it publishes.
pub(super) struct Detector {
    pub(super) mode: Mode,
    pub(super) detected: Option<Source>,
    pub(super) oi_type: Option<u8>,
    /// Auto: something is held (see `doubt`).
    pub(super) proving: bool,
    /// What the held packets wait for.
    doubt: Doubt,
    /// RC in force: the frame types since the last lock or layout decision.
    hist: History,
    pub(super) held: Vec<Held>,
    pub(super) mode_changed_at: Option<u64>,
    /// Layout decisions made: a hunt's remembered runs were checked under the rules of one.
    decisions: u64,
    pub(super) next_seq: u64,
    pub(super) battery_scale: f64,
}

impl Detector {
    pub(super) fn new(mode: Mode) -> Self {
        Detector {
            mode,
            detected: match mode {
                Mode::Auto => None,
                Mode::Rc => Some(Source::Rc),
                Mode::Oi => Some(Source::Oi),
            },
            oi_type: None,
            proving: mode == Mode::Auto,
            doubt: if mode == Mode::Auto {
                Doubt::Proof
            } else {
                Doubt::None
            },
            hist: History::default(),
            held: Vec::new(),
            mode_changed_at: None,
            decisions: 0,
            next_seq: 0,
            battery_scale: DEFAULT_BATTERY_SCALE,
        }
    }

    /// What the layout in force allows a phase.
    pub(super) fn rules(&self) -> Rules {
        Rules {
            mode: self.mode,
            oi_type: self.oi_type,
            detected: self.detected,
            decisions: self.decisions,
        }
    }

    /// Fixed OI: the one frame type a packet may carry.
    pub(super) fn fixed_oi(&self) -> Option<u8> {
        if self.mode == Mode::Oi {
            self.oi_type
        } else {
            None
        }
    }

    /// A new lock whose first packet has frame type `ft`: packets were lost, so the pattern
    /// of types starts again, and in `Auto` the layout is proven again (the jumper may have
    /// moved while the lock was lost: what is held joins the proof).
    pub(super) fn locked_on(&mut self, ft: u8) {
        if self.mode == Mode::Oi && self.oi_type.is_none() {
            self.oi_type = Some(ft);
        }
        self.hist.restart();
        if self.mode == Mode::Auto {
            self.proving = true;
            self.doubt = Doubt::Proof;
        }
    }

    /// A packet whose boundary stands: emit it, or hold it while its layout is in doubt.
    pub(super) fn admit(
        &mut self,
        raw: Vec<u8>,
        rx_time_ns: u64,
        offset: u64,
        stats: &mut Stats,
        events: &mut Vec<Event>,
    ) {
        if self.mode != Mode::Auto {
            let source = self.detected.unwrap_or(Source::Rc);
            self.emit(raw, rx_time_ns, source, stats, events);
            return;
        }
        let ft = type_bits(&raw, 0);
        if self.doubt == Doubt::Proof {
            self.held.push((raw, rx_time_ns, offset));
            self.prove(stats, events);
        } else if self.detected == Some(Source::Oi) {
            if self.doubt == Doubt::None && Some(ft) == self.oi_type {
                self.emit(raw, rx_time_ns, Source::Oi, stats, events);
                return;
            }
            self.held.push((raw, rx_time_ns, offset));
            self.doubt = Doubt::OiOther;
            self.proving = true;
            self.judge_oi_other(stats, events);
        } else {
            self.admit_rc(raw, ft, rx_time_ns, offset, stats, events);
        }
    }

    fn admit_rc(
        &mut self,
        raw: Vec<u8>,
        ft: u8,
        rx_time_ns: u64,
        offset: u64,
        stats: &mut Stats,
        events: &mut Vec<Event>,
    ) {
        if self.doubt == Doubt::RcRun && Some(ft) != self.hist.prev_ft {
            // The run of repeats ended: they were RC, and, if a pattern had been learned, the
            // stream has frames out of it.
            if self.hist.period > 0 {
                self.hist.irregular_until = self.hist.n + IRREGULAR_PACKETS;
            }
            self.release_held(Source::Rc, false, stats, events);
        }
        let n = self.hist.n;
        let mut alt = self.hist.alt_parity;
        if let Some(parity) = alt {
            let ended = if n & 1 == parity {
                ft != self.hist.alt_type
            } else {
                RC_TYPES & 1 << ft == 0
            };
            if ended {
                self.hist.alt_parity = None;
                alt = None;
            }
        }
        let repeat = Some(ft) == self.hist.prev_ft;
        if alt.is_none() && repeat && self.hist.alternation() {
            alt = self.hist.alt_parity;
            let h = &self.hist;
            let before = (h.window_start()..n)
                .filter(|&i| Some(i & 1) == alt && h.at(i) == h.alt_type)
                .count();
            stats.layout_doubtful += before as u64; // published as RC before it showed
            events.push(Event::AlternationDetected { offset });
            if self.doubt == Doubt::RcRun {
                // The repeats it held are the RC side's.
                self.release_held(Source::Rc, false, stats, events);
            }
        }
        if alt == Some(n & 1) {
            self.hist.record(ft);
            stats.alternating += 1;
            self.emit(raw, rx_time_ns, Source::Oi, stats, events);
            return;
        }
        let explained = !repeat || alt.is_some() || self.hist.explained(ft);
        let h = &mut self.hist;
        if !explained && h.out_of_place(ft) {
            // Evidence of OI: counted in the run.
            if h.odd_run != h.run_start {
                h.odd_run = h.run_start;
                h.run_odd = 0;
            }
            h.run_odd += 1;
        }
        h.record(ft);
        if self.doubt == Doubt::RcRun {
            // The run goes on.
            self.held.push((raw, rx_time_ns, offset));
            let h = &self.hist;
            if h.odd() >= 2 || n + 1 - h.run_start >= DETECT_PACKETS as u64 {
                self.move_to_oi(stats, events);
            }
            return;
        }
        if explained {
            self.emit(raw, rx_time_ns, Source::Rc, stats, events);
            return;
        }
        let h = &mut self.hist;
        let irregular = n < h.irregular_until;
        if h.odd() >= 2 && (!irregular || n + 1 - h.run_start >= IRREGULAR_RUN) {
            self.held.push((raw, rx_time_ns, offset));
            self.move_to_oi(stats, events);
        } else if irregular {
            if h.period > 0 {
                h.irregular_until = n + IRREGULAR_PACKETS;
            }
            self.emit(raw, rx_time_ns, Source::Rc, stats, events);
        } else {
            self.held.push((raw, rx_time_ns, offset));
            self.doubt = Doubt::RcRun;
            self.proving = true;
        }
    }

    /// RC in force, and the run of one type shows the jumper moved to OI: the run's packets
    /// already published as RC are counted as doubtful.
    fn move_to_oi(&mut self, stats: &mut Stats, events: &mut Vec<Event>) {
        let run = self.hist.n - self.hist.run_start;
        stats.layout_doubtful += run.saturating_sub(self.held.len() as u64);
        self.decide(Source::Oi, stats, events);
    }

    fn held_types(&self, last: usize) -> Vec<u8> {
        let from = self.held.len().saturating_sub(last);
        self.held[from..]
            .iter()
            .map(|h| type_bits(&h.0, 0))
            .collect()
    }

    /// OI in force, a packet of another type held: decide when the next ones tell.
    fn judge_oi_other(&mut self, stats: &mut Stats, events: &mut Vec<Event>) {
        let types = self.held_types(self.held.len());
        let len = self.held.len();
        let k = types.len();
        let t = |back: usize| types[k - back];
        let oi = self.oi_type;
        if len >= 4 && (1..=3).all(|b| Some(t(b)) == oi) {
            self.release_held(Source::Oi, false, stats, events); // a bit flip: it was OI
        } else if (len >= 2 && Some(t(2)) != oi && Some(t(1)) != oi && t(2) != t(1))
            || (len >= 3 && t(3) != t(2) && t(2) != t(1))
        {
            // Two other types in a row, or three each changing: the jumper moved to RC.
            self.decide(Source::Rc, stats, events);
        } else if len >= DETECT_PACKETS
            && (1..=DETECT_PACKETS).all(|b| t(b) == t(1))
            && Some(t(1)) != oi
        {
            self.oi_type = Some(t(1));
            self.release_held(Source::Oi, false, stats, events);
        } else if len >= MAX_HOLD {
            self.decide(Source::Rc, stats, events);
        }
    }

    /// The layout is being proven: RC once three packets in a row each change type, OI once
    /// `DETECT_PACKETS` in a row share one (`LOCK_PACKETS` when re-proving an OI already
    /// seen); after `MAX_HOLD` undecided packets, RC.
    fn prove(&mut self, stats: &mut Stats, events: &mut Vec<Event>) {
        let n = self.held.len();
        let types = self.held_types(DETECT_PACKETS);
        let k = types.len();
        let last = types[k - 1];
        if n >= 3 && types[k - 3] != types[k - 2] && types[k - 2] != types[k - 1] {
            self.decide(Source::Rc, stats, events);
        } else if (self.detected == Some(Source::Oi)
            && n >= LOCK_PACKETS
            && types[k - LOCK_PACKETS..]
                .iter()
                .all(|t| Some(*t) == self.oi_type))
            || (n >= DETECT_PACKETS && types.iter().all(|t| *t == last))
        {
            self.decide(Source::Oi, stats, events);
        } else if n >= MAX_HOLD {
            self.decide(Source::Rc, stats, events);
        }
    }

    /// The held packets' layout is `source`: say so if it changed, and release them.
    fn decide(&mut self, source: Source, stats: &mut Stats, events: &mut Vec<Event>) {
        let old = self.detected;
        self.detected = Some(source);
        self.decisions += 1;
        self.hist.restart();
        if source == Source::Oi {
            if let Some(last) = self.held.last() {
                self.oi_type = Some(type_bits(&last.0, 0));
            }
        }
        let offset = self.held.first().map_or(0, |h| h.2);
        match old {
            None => events.push(Event::SourceDetected(source)),
            Some(o) if o != source => {
                stats.mode_changes += 1;
                self.mode_changed_at = Some(offset);
                events.push(Event::SourceChanged {
                    old: o,
                    new: source,
                    offset,
                });
            }
            _ => {}
        }
        self.release_held(source, source == Source::Rc, stats, events);
    }

    /// Emit every held packet in `source`'s layout (`record`: into the RC history, which held
    /// RC repeats already are); nothing is in doubt after.
    fn release_held(
        &mut self,
        source: Source,
        record: bool,
        stats: &mut Stats,
        events: &mut Vec<Event>,
    ) {
        let held = std::mem::take(&mut self.held);
        self.doubt = Doubt::None;
        self.proving = false;
        for (raw, t, _) in held {
            if record {
                self.hist.record(type_bits(&raw, 0));
            }
            self.emit(raw, t, source, stats, events);
        }
    }

    /// Nothing more will decide the held packets (the timer, or the end of the input): publish
    /// them under the layout in force, or drop those not valid there. Packets held to prove the
    /// layout are decided as at the end of a capture: OI when three or more share one frame
    /// type, the last layout when fewer do, else RC.
    pub(super) fn give_up_held(&mut self, stats: &mut Stats, events: &mut Vec<Event>) {
        if self.held.is_empty() {
            return;
        }
        stats.held_given_up += self.held.len() as u64;
        if self.doubt == Doubt::Proof || self.detected.is_none() {
            let first = type_bits(&self.held[0].0, 0);
            let constant = self.held.iter().all(|h| type_bits(&h.0, 0) == first);
            let source = match self.detected {
                _ if constant && self.held.len() >= 3 => Source::Oi,
                Some(detected) if constant => detected,
                _ => Source::Rc,
            };
            self.decide(source, stats, events);
        } else if self.detected == Some(Source::Oi) {
            let before = self.held.len();
            let oi_type = self.oi_type;
            self.held.retain(|h| Some(type_bits(&h.0, 0)) == oi_type);
            let dropped = (before - self.held.len()) as u64;
            if dropped > 0 {
                stats.held_dropped += dropped;
                stats.bytes_discarded += dropped * PACKET_SIZE as u64;
                events.push(Event::BytesDiscarded(dropped as usize * PACKET_SIZE));
            }
            self.release_held(Source::Oi, false, stats, events);
        } else {
            self.release_held(Source::Rc, false, stats, events); // repeats: recorded as they came
        }
    }

    /// Number a packet and emit it, decoded in `source`'s layout.
    fn emit(
        &mut self,
        raw: Vec<u8>,
        rx_time_ns: u64,
        source: Source,
        stats: &mut Stats,
        events: &mut Vec<Event>,
    ) {
        let seq = self.next_seq;
        self.next_seq += 1;
        let opts = DecodeOptions {
            seq,
            rx_time_ns,
            battery_scale: self.battery_scale,
        };
        match decode_packet(&raw, source, opts) {
            Ok(frame) => {
                match frame.kind() {
                    FrameKind::Oi => stats.oi += 1,
                    FrameKind::Legacy => stats.legacy += 1,
                    FrameKind::Extended => stats.extended += 1,
                    FrameKind::Status => stats.status += 1,
                }
                events.push(Event::Frame(frame));
            }
            Err(_) => {
                stats.undefined += 1;
                events.push(Event::UndefinedFrame {
                    seq,
                    team: team_of(&raw, 0),
                    raw,
                    rx_time_ns,
                });
            }
        }
    }
}
