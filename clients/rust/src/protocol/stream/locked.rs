//! The locked path: while in sync, the next packet must start exactly one packet on with the
//! marker, the team and the channel (and, fixed OI, the frame-type bits); the first one that
//! does not drops the lock, and hunting resumes from the byte after the last accepted packet's
//! start. With `confirm`, a packet waits until the next marker confirms its end. Accepting a
//! packet, from a lock's chain, a backfill or this path, is here too: the buffer counts its
//! bytes, the mode part publishes or holds it.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/locked.py`.

use crate::protocol::layout::{
    team_of, type_bits, CTRL_C_OFFSET, PACKET_NUMBER_OFFSET, PACKET_SIZE as P,
};

use super::buffer::{Buffer, Held, HEADER, NUMBERED_HEADER};
use super::events::{Event, SyncLossReason};
use super::mode::Detector;
use super::phase::{counts_on, Phase, FF_CHANNEL, FF_TEAM};

/// The locked path's state.
#[derive(Debug, Default)]
pub(super) struct Locked {
    pub(super) locked: bool,
    /// Emit a packet only once its boundary is confirmed.
    pub(super) confirm: bool,
    /// `confirm`: the accepted packet waiting for its boundary.
    pub(super) pending: Option<Held>,
    /// `confirm`: the stream offset where the last confirmed packet ends.
    confirmed_end: u64,
}

impl Locked {
    /// Accept the packet at buffer index `q`, which arrived at `rx_time_ns`.
    pub(super) fn accept(
        &mut self,
        b: &mut Buffer,
        phase: &mut Phase,
        det: &mut Detector,
        q: usize,
        events: &mut Vec<Event>,
        rx_time_ns: u64,
    ) {
        let (raw, offset) = b.take_packet(q, events);
        phase.last_pn = raw[PACKET_NUMBER_OFFSET];
        if self.confirm {
            if offset < self.confirmed_end {
                // It starts inside a packet a marker confirmed: it is the one that lost a byte.
                b.discard_packet(events);
                return;
            }
            if let Some(pending) = &self.pending {
                let end = pending.2 + P as u64;
                let inside = offset < end;
                if inside && b.marker_at((end - b.base) as usize) {
                    // The waiting one's next marker is where it was due: it is whole, and
                    // this one borrowed its last bytes to make up for lost ones.
                    b.discard_packet(events);
                    return;
                }
                // A packet that starts inside the waiting one shows it lost a byte.
                self.settle(b, det, inside, events);
            }
            self.pending = Some((raw, rx_time_ns, offset));
        } else {
            det.admit(raw, rx_time_ns, offset, &mut b.stats, events);
        }
    }

    /// The packet waiting for its boundary is decided: dropped, or admitted.
    pub(super) fn settle(
        &mut self,
        b: &mut Buffer,
        det: &mut Detector,
        drop: bool,
        events: &mut Vec<Event>,
    ) {
        let Some((raw, t, offset)) = self.pending.take() else {
            return;
        };
        if drop {
            b.discard_packet(events);
        } else {
            self.confirmed_end = offset + P as u64;
            det.admit(raw, t, offset, &mut b.stats, events);
        }
    }

    pub(super) fn run_locked(
        &mut self,
        b: &mut Buffer,
        phase: &mut Phase,
        det: &mut Detector,
        events: &mut Vec<Event>,
        rx_time_ns: u64,
    ) {
        let n = b.buf.len();
        let team = phase.team.unwrap_or(0);
        let ff = team == FF_TEAM && phase.channel == FF_CHANNEL;
        let fixed_oi = det.fixed_oi();
        let mut q = (b.last_start + P as i64) as usize;
        let earlier_end = b.earlier_end();
        let mut reason = None;
        while q + P <= n {
            let buf = &b.buf;
            if buf[q] != 0xFF || buf[q + 1] != 0xFF {
                reason = Some(SyncLossReason::SyncMarker);
            } else if team_of(buf, q) != team {
                reason = Some(SyncLossReason::Team);
            } else if buf[q + CTRL_C_OFFSET] & 0x3F != phase.channel {
                reason = Some(SyncLossReason::Channel);
            } else if ff && !counts_on(buf, q) {
                // FF bytes forge the FF phase's team, not its count.
                reason = Some(SyncLossReason::PacketNumber);
            } else if fixed_oi.is_some_and(|t| type_bits(buf, q) != t) {
                reason = Some(SyncLossReason::FrameType);
            } else {
                let t = if (q + P) as i64 > earlier_end {
                    rx_time_ns
                } else {
                    b.time_at(q + P)
                };
                // Packets in lock are contiguous: nothing to discard, nothing shared.
                self.accept(b, phase, det, q, events, t);
                q += P;
                continue;
            }
            break;
        }
        let buf = &b.buf;
        if reason.is_none() && q + 2 <= n && (buf[q] != 0xFF || buf[q + 1] != 0xFF) {
            reason = Some(SyncLossReason::SyncMarker);
        }
        if let Some(reason) = reason {
            self.lose_lock(b, phase, events, reason);
        }
    }

    pub(super) fn run_locked_confirmed(
        &mut self,
        b: &mut Buffer,
        phase: &mut Phase,
        det: &mut Detector,
        events: &mut Vec<Event>,
        rx_time_ns: u64,
    ) {
        let n = b.buf.len();
        let team = phase.team.unwrap_or(0);
        let ff = team == FF_TEAM && phase.channel == FF_CHANNEL;
        let header = if ff { NUMBERED_HEADER } else { HEADER };
        let fixed_oi = det.fixed_oi();
        let earlier_end = b.earlier_end();
        let mut q = (b.last_start + P as i64) as usize;
        let mut reason = None;
        while q + 2 <= n {
            if b.buf[q] != 0xFF || b.buf[q + 1] != 0xFF {
                reason = Some(SyncLossReason::SyncMarker);
                break;
            }
            if q + header > n {
                break;
            }
            reason = if team_of(&b.buf, q) != team {
                Some(SyncLossReason::Team)
            } else if b.buf[q + CTRL_C_OFFSET] & 0x3F != phase.channel {
                Some(SyncLossReason::Channel)
            } else if ff && !counts_on(&b.buf, q) {
                // FF bytes forge the FF phase's team, not its count.
                Some(SyncLossReason::PacketNumber)
            } else {
                None
            };
            // The marker is where it was due: the waiting packet is whole, whatever follows.
            if self.pending.is_some() {
                self.settle(b, det, false, events);
            }
            if reason.is_some() {
                break;
            }
            if q + P > n {
                break;
            }
            if fixed_oi.is_some_and(|t| type_bits(&b.buf, q) != t) {
                reason = Some(SyncLossReason::FrameType);
                break;
            }
            let t = if (q + P) as i64 > earlier_end {
                rx_time_ns
            } else {
                b.time_at(q + P)
            };
            self.accept(b, phase, det, q, events, t);
            q += P;
        }
        if let Some(reason) = reason {
            self.lose_lock(b, phase, events, reason);
        }
    }

    pub(super) fn lose_lock(
        &mut self,
        b: &mut Buffer,
        phase: &mut Phase,
        events: &mut Vec<Event>,
        reason: SyncLossReason,
    ) {
        self.locked = false;
        phase.forget_runs();
        phase.prev_team = phase.team;
        b.stats.resyncs += 1;
        b.stats.candidates_rejected += 1;
        events.push(Event::SyncLost(reason));
        b.pos = (b.last_start + 1).max(0) as usize;
    }
}
