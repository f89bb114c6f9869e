//! The stream decoder: bytes in whatever pieces a read returns, typed frames and events out,
//! for captures, recordings and any program that reads the Dashboard port itself. Sans-IO: no
//! clock and no port; the caller passes each piece with the time it arrived, and wire data
//! never makes it panic or fail: bad bytes become events and counters.
//!
//! # The sync rule
//!
//! The line has no checksum and no escaping, and `FF FF` turns up inside data (unplugged
//! joysticks read 255, PWMs rest at 255), so a marker alone proves nothing, and the packet
//! number cannot be required to count. A phase is proven by structure: packets exactly 26
//! bytes apart, each with the marker, one team, one channel, and frame-type bits the mode
//! allows (fixed RC: never the undefined pair; fixed OI: one constant pair). The packet number
//! is evidence only:
//!
//! - 3 packets whose numbers step by 1 to 8 prove a first lock; without that (numbers
//!   constant, repeating, counting down, random) it takes 16. Re-locking on the team and
//!   channel already proven takes 3 whatever the numbers do; another team takes 8 counting or
//!   16. Team 4095 on channel 63 is what a phase of `FF` bytes reads: it must count (8, at
//!   most two steps off) and is never backfilled.
//! - Every other candidate marker within two packets whose phase holds for 3 packets is a
//!   rival. Rivals are ranked over at least 8 packets by: the proven team and channel,
//!   numbers stepping by exactly 1, the longer consistent run, rotating frame types (RC), a
//!   team that is not the `FF` phase's. Equal rivals are compared for up to 96 packets; if
//!   the data never tells them apart nothing is published from any of them, hunting moves on
//!   a packet, and [`Event::PhaseUndecided`] says so once.
//! - A rejected candidate is retried from its next byte, so a packet hidden behind a false
//!   marker is never lost. A proven chain is emitted whole, and packets stranded between a
//!   lost lock and the new one (same team and channel, whole packets) are backfilled.
//! - Locked, the next packet must start exactly 26 bytes on with the marker, team and channel;
//!   a repeated or skipped packet number is no fault. It is emitted the moment its 26th byte
//!   arrives. A failed check drops the lock, and hunting resumes from the byte after the last
//!   accepted packet's start, since a lost byte may have made its tail the next one's start.
//! - With `confirm` (files), a packet is emitted only once the next packet's marker, team and
//!   channel confirm its end, or the next accepted packet starts at or after its end (one that
//!   starts inside it shows it lost a byte: it is dropped). This costs one packet of latency.
//!
//! # The mode rule
//!
//! [`Mode::Rc`] and [`Mode::Oi`] are fixed. [`Mode::Auto`] holds accepted packets until the
//! layout is proven: RC once three packets in a row each change type, OI once 6 in a row share
//! one (3 when re-proving an OI seen before); after 24 undecided packets, RC. Every new lock
//! proves the mode again. Once a layout is in force, only a packet whose layout is genuinely in
//! doubt is held, by the holding rule in the `mode` module: in RC, a packet whose type differs
//! from its predecessor's, or repeats it where the stream's own learned cycle of types says
//! so, is emitted on its 26th byte whatever the order of frames; an unexplained repeat (the
//! start of what may be a jumper move to OI) waits for the next packet; in OI, a packet of
//! another type waits for the next ones. A decision that differs from the last is an
//! [`Event::SourceChanged`]; packets that alternate between the layouts are recognised
//! ([`Event::AlternationDetected`]) and each decoded in its own. A constant type (Legacy-only
//! RC firmware before 2004) reads as OI: such a robot needs [`Mode::Rc`]. What a jumper move
//! can emit under the old layout is counted in [`Stats::layout_doubtful`].
//!
//! # Time
//!
//! The decoder never reads a clock: it learns the time from each `receive_data` call and from
//! [`handle_timer`](StreamDecoder::handle_timer), which the caller makes by the time
//! [`timer`](StreamDecoder::timer) names whenever something is held. No packet waits longer
//! than [`HOLD_NS`] (two packet periods and a little, 55 ms) of the caller's clock: then held
//! packets are emitted under the layout in force, or dropped and counted when they are not
//! valid there, and a `confirm` packet still waiting for its boundary is emitted. A caller that
//! never calls it (decoding a file) gets every decision from the data, and `end_of_stream` for
//! the rest.
//!
//! # A hint
//!
//! [`with_team`](StreamDecoder::with_team) (and [`with_channel`](StreamDecoder::with_channel))
//! name the team the user expects: when rival phases are equally valid (an OI at rest repeats
//! one packet exactly, so several phases hold), the one with that team is taken at once.
//! Without it, such a stream emits nothing and says [`Event::PhaseUndecided`].
//!
//! # Accounting
//!
//! Every byte is accounted for: `bytes_in == 26 * (packets + held) + bytes_discarded -
//! bytes_shared + pending`, where `held` counts accepted packets not yet emitted and
//! `bytes_shared` bytes that ended up in two accepted packets. Memory is bounded: about 3 kB
//! of buffer and at most 24 held packets.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/__init__.py`; the `stream` vectors
//! and the captures hold both to the same frames, events and counters.

mod buffer;
mod decoder;
mod events;
mod locked;
mod mode;
mod phase;
#[cfg(test)]
mod testing;
#[cfg(test)]
mod tests;

pub use crate::protocol::layout::Mode;
pub use buffer::Stats;
pub use decoder::StreamDecoder;
pub use events::{Event, SyncLossReason};
pub use mode::HOLD_NS;
