//! The stream decoder's facade: [`StreamDecoder`], made of one part per job, each its own
//! state with its own code: the buffer and its accounting ([`buffer`](super::buffer)), the
//! hunt and its phase proof ([`phase`](super::phase)), the layout ([`mode`](super::mode)) and
//! the locked path ([`locked`](super::locked)). The parts know nothing of this facade: the
//! arrows run one way, locked → mode → phase → buffer → events, and where a lower part's
//! result leads to a higher part's work (a proven phase's packets to accept, bytes to trim)
//! the facade makes the call.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/decoder.py`.

use crate::protocol::layout::{type_bits, Mode, Source, PACKET_SIZE as P};

use super::buffer::{Buffer, Stats, HEADER, NUMBERED_HEADER};
use super::events::{Event, SyncLossReason};
use super::locked::Locked;
use super::mode::{Detector, HOLD_NS};
use super::phase::{Phase, BACKFILL_BYTES, FF_CHANNEL, FF_TEAM};

/// The stream decoder: bytes in any pieces in, [`Event`]s out (see the [module](super)).
///
/// ```
/// use ifi_client::{Event, Mode, StreamDecoder};
///
/// // Three status frames of team 1234, one packet number apart.
/// let mut packet = [0u8; 26];
/// packet[..2].copy_from_slice(&[0xFF, 0xFF]);
/// packet[7] = 0x14; // CTRL_A: the Extended/Status type bit, team bits 11-8
/// packet[9] = 0xD2; // CTRL_B: team bits 7-0
/// packet[11] = 0x80; // CTRL_C: the Status type bit
/// let mut stream = Vec::new();
/// for n in 0..3 {
///     packet[13] = n;
///     stream.extend_from_slice(&packet);
/// }
/// let mut decoder = StreamDecoder::new(Mode::Rc);
/// let mut frames = 0;
/// for byte in stream.chunks(1) {
///     for event in decoder.receive_data(byte, 0) {
///         if let Event::Frame(frame) = event {
///             assert_eq!(frame.team(), 1234);
///             frames += 1;
///         }
///     }
/// }
/// assert_eq!(frames, 3);
/// assert_eq!(decoder.stats().status, 3);
/// ```
pub struct StreamDecoder {
    buffer: Buffer,
    phase: Phase,
    det: Detector,
    lock: Locked,
}

impl StreamDecoder {
    /// A decoder for a stream in `mode`, hunting for sync.
    pub fn new(mode: Mode) -> Self {
        StreamDecoder {
            buffer: Buffer::new(),
            phase: Phase::new(),
            det: Detector::new(mode),
            lock: Locked::default(),
        }
    }

    /// Volts per battery count for status frames (IFI's 15.64 / 256 by default).
    pub fn with_battery_scale(mut self, volts_per_count: f64) -> Self {
        self.det.battery_scale = volts_per_count;
        self
    }

    /// Emit a packet only once its boundary is confirmed (files; one packet of latency).
    pub fn with_confirm(mut self, confirm: bool) -> Self {
        self.lock.confirm = confirm;
        self
    }

    /// Start numbering accepted packets at `seq` (a gateway that resumes a link's count).
    pub fn with_next_seq(mut self, seq: u64) -> Self {
        self.det.next_seq = seq;
        self
    }

    /// The team the user expects: when rival phases are equally valid (an OI at rest repeats
    /// one packet exactly, so several phases hold), the one with this team is taken at once.
    /// Without it, such a stream publishes nothing and says [`Event::PhaseUndecided`].
    ///
    /// # Panics
    ///
    /// If `team` is above 4095, the largest team a packet can carry.
    pub fn with_team(mut self, team: u16) -> Self {
        assert!(team <= 0xFFF, "team must be 0-4095, not {team}");
        self.phase.hint_team = Some(team);
        self
    }

    /// With [`with_team`](Self::with_team): the radio channel the user expects too.
    ///
    /// # Panics
    ///
    /// If `channel` is above 63, the largest channel a packet can carry.
    pub fn with_channel(mut self, channel: u8) -> Self {
        assert!(channel <= 0x3F, "channel must be 0-63, not {channel}");
        self.phase.hint_channel = Some(channel);
        self
    }

    /// What the decoder has counted so far.
    pub fn stats(&self) -> &Stats {
        &self.buffer.stats
    }

    /// The `seq` the next accepted packet gets.
    pub fn next_seq(&self) -> u64 {
        self.det.next_seq
    }

    /// The detected (or fixed) mode.
    pub fn detected(&self) -> Option<Source> {
        self.det.detected
    }

    /// Whether the decoder is in sync now.
    pub fn locked(&self) -> bool {
        self.lock.locked
    }

    /// The decoder's team once a lock has proven one.
    pub fn team(&self) -> Option<u16> {
        self.phase.team
    }

    /// Rival phases are being compared past the usual length, or stayed tied.
    pub fn phase_undecided(&self) -> bool {
        self.phase.phase_undecided
    }

    /// How many phases the last [`Event::PhaseUndecided`] found equally valid (0: none yet).
    pub fn undecided_rivals(&self) -> usize {
        self.phase.undecided_rivals
    }

    /// Stream offset of the first packet of the last layout change.
    pub fn mode_changed_at(&self) -> Option<u64> {
        self.det.mode_changed_at
    }

    /// Bytes received but not yet accounted as framed or discarded.
    pub fn pending(&self) -> usize {
        self.buffer.pending()
    }

    /// Accepted packets not yet emitted (mode being proven, or boundary not yet confirmed).
    pub fn held(&self) -> usize {
        self.det.held.len() + usize::from(self.lock.pending.is_some())
    }

    /// The caller's time (in the `rx_time_ns` clock) by which
    /// [`handle_timer`](Self::handle_timer) must be called, or None while nothing is held.
    pub fn timer(&self) -> Option<u64> {
        let held = self.det.held.first().map(|h| h.1.saturating_add(HOLD_NS));
        let pending = self
            .lock
            .pending
            .as_ref()
            .map(|p| p.1.saturating_add(HOLD_NS));
        match (held, pending) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The caller's clock reads `now_ns` (a read timed out, or [`timer`](Self::timer)
    /// passed): what has waited [`HOLD_NS`](super::HOLD_NS) is decided now. Held packets are
    /// published under the layout in force, or dropped and counted when they are not valid
    /// there; a `confirm` packet still waiting for its boundary is emitted.
    pub fn handle_timer(&mut self, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        if self
            .lock
            .pending
            .as_ref()
            .is_some_and(|p| p.1.saturating_add(HOLD_NS) <= now_ns)
        {
            // Nothing came to contradict its boundary.
            self.lock
                .settle(&mut self.buffer, &mut self.det, false, &mut events);
        }
        if self
            .det
            .held
            .first()
            .is_some_and(|h| h.1.saturating_add(HOLD_NS) <= now_ns)
        {
            self.det.give_up_held(&mut self.buffer.stats, &mut events);
        }
        events
    }

    /// How many more bytes must arrive before `receive_data` can return anything new, so an
    /// I/O shell may wait for that many in one read (a tty's VMIN): the rest of the next
    /// packet while locked (of its header, where a packet waits for its boundary); while
    /// hunting, the bytes up to where the last hunt's checks ran out (at most a packet); 1
    /// while the layout is still being proven. Waiting longer never loses a byte.
    pub fn bytes_wanted(&self) -> usize {
        let b = &self.buffer;
        if !self.lock.locked {
            return self
                .phase
                .hunt_at
                .saturating_sub(b.end())
                .clamp(1, P as u64) as usize;
        }
        if self.det.proving {
            return 1;
        }
        let next = b.last_start + P as i64;
        let header = if self.phase.team == Some(FF_TEAM) && self.phase.channel == FF_CHANNEL {
            NUMBERED_HEADER
        } else {
            HEADER
        };
        let end = next
            + if self.lock.pending.is_some() {
                header
            } else {
                P
            } as i64;
        (end - b.buf.len() as i64).clamp(1, P as i64) as usize
    }

    /// Feed bytes that arrived at `rx_time_ns`.
    pub fn receive_data(&mut self, data: &[u8], rx_time_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        if data.is_empty() {
            return events;
        }
        self.buffer.append(data, rx_time_ns);
        self.process(&mut events, rx_time_ns);
        self.trim(&mut events);
        events
    }

    /// The input has ended (end of a capture): decide everything still waiting on bytes that
    /// will never come. A packet waiting for its boundary is emitted (nothing follows to
    /// contradict it). Held packets are decided as the timer decides them: published under
    /// the layout in force, or dropped when not valid there; those of an undecided `Auto`
    /// stream are released as OI when three or more share one frame type, as the last layout
    /// when fewer do, else as RC.
    pub fn end_of_stream(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        self.phase.eof = true;
        let t = self.buffer.chunk_ends.last().map_or(0, |c| c.1);
        self.process(&mut events, t);
        self.phase.eof = false;
        if self.lock.pending.is_some() {
            self.lock
                .settle(&mut self.buffer, &mut self.det, false, &mut events);
        }
        self.det.give_up_held(&mut self.buffer.stats, &mut events);
        // Nothing more is coming: drop what is left, and the lock with it, so bytes fed after
        // this start afresh instead of completing a packet that was already given up on.
        self.drop_buffer(&mut events);
        self.lock.locked = false;
        events
    }

    /// Forget partial bytes and the lock (after a reconnect), keeping counters and `seq`.
    pub fn reset(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        if self.lock.locked {
            self.lock.lose_lock(
                &mut self.buffer,
                &mut self.phase,
                &mut events,
                SyncLossReason::Reset,
            );
        }
        if self.lock.pending.is_some() {
            self.lock
                .settle(&mut self.buffer, &mut self.det, false, &mut events);
        }
        self.drop_buffer(&mut events);
        events
    }

    fn process(&mut self, events: &mut Vec<Event>, rx_time_ns: u64) {
        loop {
            if self.lock.locked {
                let (b, phase, det) = (&mut self.buffer, &mut self.phase, &mut self.det);
                if self.lock.confirm {
                    self.lock
                        .run_locked_confirmed(b, phase, det, events, rx_time_ns);
                } else {
                    self.lock.run_locked(b, phase, det, events, rx_time_ns);
                }
                if self.lock.locked {
                    return;
                }
            } else if self.phase.hunt_waits(&self.buffer) {
                return;
            } else {
                let rules = self.det.rules();
                match self.phase.hunt(&mut self.buffer, rules, events) {
                    Some((start, count)) => self.take_lock(start, count, events),
                    None => return,
                }
            }
        }
    }

    /// The phase at `start` is proven by `count` packets: lock on it, and accept the packets
    /// stranded before it and its chain.
    fn take_lock(&mut self, start: usize, count: usize, events: &mut Vec<Event>) {
        let team = self.phase.lock(&mut self.buffer, start, count, events);
        self.det.locked_on(type_bits(&self.buffer.buf, start));
        self.lock.locked = true;
        let stranded = self
            .phase
            .backfill(&self.buffer, self.det.rules(), start, team);
        let chain = (0..count).map(|i| start + i * P);
        for q in stranded.into_iter().chain(chain) {
            let t = self.buffer.time_at(q + P);
            let (b, phase, det) = (&mut self.buffer, &mut self.phase, &mut self.det);
            self.lock.accept(b, phase, det, q, events, t);
        }
    }

    /// Drop bytes no candidate can need, keeping the memory bound: a lock keeps the last
    /// packet's tail, hunting what backfill may need.
    fn trim(&mut self, events: &mut Vec<Event>) {
        let b = &self.buffer;
        let floor = b.last_start + 1;
        let pos = b.pos as i64;
        let keep = if self.lock.locked {
            floor
        } else {
            floor.min(pos).max(pos - BACKFILL_BYTES as i64)
        };
        if keep <= 0 {
            return;
        }
        let keep = keep as usize;
        let base = b.base;
        if self
            .lock
            .pending
            .as_ref()
            .is_some_and(|p| base + keep as u64 >= p.2 + P as u64)
        {
            // No packet can start inside it any more.
            self.lock
                .settle(&mut self.buffer, &mut self.det, false, events);
        }
        self.buffer.drop_front(keep, events);
    }

    fn drop_buffer(&mut self, events: &mut Vec<Event>) {
        self.buffer.clear(events);
        self.phase.hunt_at = 0;
        self.phase.forget_runs();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::layout::{CTRL_A_OFFSET, CTRL_B_OFFSET, PACKET_NUMBER_OFFSET};

    fn state(d: &StreamDecoder) -> impl PartialEq + std::fmt::Debug {
        let b = &d.buffer;
        (
            b.buf.clone(),
            (
                b.base,
                b.pos,
                b.acct,
                b.last_start,
                d.locked(),
                d.next_seq(),
            ),
            (d.detected(), d.team(), d.phase_undecided(), b.stats.clone()),
        )
    }

    /// Every capture in reads of 1 to 30 bytes: the same events after every read, and the
    /// same state, as a decoder that hunts on every read and checks every run afresh.
    #[test]
    fn a_hunt_that_waits_for_bytes_decides_what_hunting_every_read_decides() {
        let Some(dir) = crate::repo_data("tests/captures") else {
            return;
        };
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
                every.phase.afresh = true;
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
        let Some(path) = crate::repo_data("tests/captures/rc-packet-number-counts.bin") else {
            return;
        };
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
            afresh.phase.afresh = true;
            remembering.buffer.buf = buf.clone();
            afresh.buffer.buf = buf.clone();
            let starts: Vec<usize> = (0..buf.len() - 1)
                .filter(|&i| buf[i] == 0xFF && buf[i + 1] == 0xFF)
                .collect();
            for _ in 0..40 {
                let mut p = starts[next(starts.len())];
                while p + P <= buf.len() && next(5) != 0 {
                    let limit = 1 + next(40);
                    let run = |d: &StreamDecoder| {
                        d.phase.valid_run(&d.buffer, d.det.rules(), p, limit, false)
                    };
                    assert_eq!(run(&remembering), run(&afresh));
                    let count = (1 + next(40)).min((buf.len() - p - 14) / P + 1);
                    let steps = |d: &StreamDecoder| d.phase.steps(&d.buffer, p, count);
                    assert_eq!(steps(&remembering), steps(&afresh));
                    p += P;
                }
            }
        }
    }
}
