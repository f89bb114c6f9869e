//! The decoder's bytes and their accounting: every byte received is framed, discarded, shared
//! by two packets, or still pending, and [`Stats`] says which. `acct` is the index before
//! which every byte of the buffer is framed or discarded, and `discard_to` is the one place
//! that counts discarded bytes. The buffer knows nothing of phases or layouts: the parts above
//! it say what to accept, drop or keep.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/buffer.py`.

use crate::protocol::layout::{CTRL_C_OFFSET, PACKET_NUMBER_OFFSET, PACKET_SIZE as P};

use super::events::Event;

/// The bytes up to CTRL_C: marker, team and channel (what confirms a boundary).
pub(super) const HEADER: usize = CTRL_C_OFFSET + 1;
/// The header and the packet number: what confirms a boundary for the FF phase's team, whose
/// header a burst of `FF` bytes forges.
pub(super) const NUMBERED_HEADER: usize = PACKET_NUMBER_OFFSET + 1;

/// An accepted packet not yet emitted: (raw, rx time, stream offset).
pub(super) type Held = (Vec<u8>, u64, u64);

/// What the decoder has counted since it was made (a reset keeps them).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct Stats {
    /// Bytes received.
    pub bytes_in: u64,
    /// Bytes that belong to no accepted packet.
    pub bytes_discarded: u64,
    /// Bytes that ended up in two accepted packets (one began inside a damaged one).
    pub bytes_shared: u64,
    /// OI packets emitted.
    pub oi: u64,
    /// Legacy frames emitted.
    pub legacy: u64,
    /// Extended frames emitted.
    pub extended: u64,
    /// Status frames emitted.
    pub status: u64,
    /// RC packets with the undefined frame-type pair.
    pub undefined: u64,
    /// Times sync was acquired.
    pub locks: u64,
    /// Times a lock was lost.
    pub resyncs: u64,
    /// Markers that did not prove a packet, and locks lost.
    pub candidates_rejected: u64,
    /// Locks on another team than the last.
    pub team_changes: u64,
    /// Layout changes (the jumper moved).
    pub mode_changes: u64,
    /// Episodes of rival phases the data never told apart.
    pub phases_undecided: u64,
    /// Packets published under a layout the stream turned out to have left: a jumper move's
    /// first packets, as the holding rule says, and an alternation's before it showed.
    pub layout_doubtful: u64,
    /// OI packets published as OI inside a stream of alternating layouts.
    pub alternating: u64,
    /// Held packets decided by the timer or the end of the input.
    pub held_given_up: u64,
    /// Of those, dropped: not valid in the layout in force.
    pub held_dropped: u64,
}

impl Stats {
    /// Every packet emitted, of any type.
    pub fn packets_total(&self) -> u64 {
        self.oi + self.legacy + self.extended + self.status + self.undefined
    }
}

/// The first `FF FF` marker in `buf[from..to]`.
pub(super) fn find_sync(buf: &[u8], from: usize, to: usize) -> Option<usize> {
    let to = to.min(buf.len());
    if from + 2 > to {
        return None;
    }
    buf[from..to]
        .windows(2)
        .position(|w| w == [0xFF, 0xFF])
        .map(|i| from + i)
}

/// The bytes not yet dropped, where the hunt and the locked path stand in them, and the
/// counters.
#[derive(Debug, Default)]
pub(super) struct Buffer {
    pub(super) stats: Stats,
    pub(super) buf: Vec<u8>,
    /// Stream offset of `buf[0]`.
    pub(super) base: u64,
    /// The next candidate start.
    pub(super) pos: usize,
    /// Bytes before this index are accounted for.
    pub(super) acct: usize,
    /// Index of the last accepted packet (-1: none in the buffer).
    pub(super) last_start: i64,
    /// (stream offset of each read's end, its rx time).
    pub(super) chunk_ends: Vec<(u64, u64)>,
}

impl Buffer {
    pub(super) fn new() -> Self {
        Buffer {
            last_start: -1,
            ..Buffer::default()
        }
    }

    /// The stream offset just past the last byte received.
    pub(super) fn end(&self) -> u64 {
        self.base + self.buf.len() as u64
    }

    /// Bytes received but not yet accounted as framed or discarded.
    pub(super) fn pending(&self) -> usize {
        self.buf.len() - self.acct
    }

    pub(super) fn append(&mut self, data: &[u8], rx_time_ns: u64) {
        self.buf.extend_from_slice(data);
        self.stats.bytes_in += data.len() as u64;
        self.chunk_ends.push((self.end(), rx_time_ns));
    }

    /// Whether an `FF FF` marker starts at buffer index `i`.
    pub(super) fn marker_at(&self, i: usize) -> bool {
        i + 1 < self.buf.len() && self.buf[i] == 0xFF && self.buf[i + 1] == 0xFF
    }

    /// The end of the read before the last, as a buffer index (-1: one read or none).
    pub(super) fn earlier_end(&self) -> i64 {
        if self.chunk_ends.len() > 1 {
            (self.chunk_ends[self.chunk_ends.len() - 2].0 - self.base) as i64
        } else {
            -1
        }
    }

    /// The 26 bytes at `q` become a packet: what lies before it unaccounted is discarded,
    /// what it shares with the last one is counted. Returns the packet and its stream offset.
    pub(super) fn take_packet(&mut self, q: usize, events: &mut Vec<Event>) -> (Vec<u8>, u64) {
        if q > self.acct {
            self.discard_to(q, events);
        } else if q < self.acct {
            self.stats.bytes_shared += (self.acct - q) as u64;
        }
        self.acct = q + P;
        self.last_start = q as i64;
        self.pos = q + P;
        (self.buf[q..q + P].to_vec(), self.base + q as u64)
    }

    /// A whole packet, accepted, that is dropped after all.
    pub(super) fn discard_packet(&mut self, events: &mut Vec<Event>) {
        self.stats.bytes_discarded += P as u64;
        events.push(Event::BytesDiscarded(P));
    }

    pub(super) fn discard_to(&mut self, index: usize, events: &mut Vec<Event>) {
        if index > self.acct {
            let count = index - self.acct;
            self.stats.bytes_discarded += count as u64;
            events.push(Event::BytesDiscarded(count));
            self.acct = index;
        }
    }

    /// Receive time of the read that brought the byte before buffer index `end`.
    pub(super) fn time_at(&self, end: usize) -> u64 {
        let target = self.base + end as u64;
        self.chunk_ends
            .iter()
            .find(|c| c.0 >= target)
            .or(self.chunk_ends.last())
            .map_or(0, |c| c.1)
    }

    /// Drop the first `keep` bytes (any not yet accounted are discarded).
    pub(super) fn drop_front(&mut self, keep: usize, events: &mut Vec<Event>) {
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

    /// Drop every byte (any not yet accounted are discarded) and every read's time.
    pub(super) fn clear(&mut self, events: &mut Vec<Event>) {
        self.discard_to(self.buf.len(), events);
        self.base += self.buf.len() as u64;
        self.buf.clear();
        self.pos = 0;
        self.acct = 0;
        self.last_start = -1;
        self.chunk_ends.clear();
    }
}
