//! What the stream decoder reports, in stream order: the frames it decoded and an event for
//! everything else, so a shell counts and reports bad bytes instead of catching errors.
//!
//! Python twin: `clients/python/ifi_client/protocol/stream/events.py`.

use crate::protocol::layout::Source;
use crate::protocol::messages::Frame;

/// What the stream decoder's `receive_data` returns, in stream order.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Event {
    /// A frame, decoded in the detected layout and stamped.
    Frame(Frame),
    /// A packet in sync whose frame-type bits name no frame.
    UndefinedFrame {
        /// The packet's `seq`.
        seq: u64,
        /// The team in the packet.
        team: u16,
        /// The 26 bytes.
        raw: Vec<u8>,
        /// When its last byte arrived.
        rx_time_ns: u64,
    },
    /// Bytes that belong to no packet.
    BytesDiscarded(usize),
    /// A phase was proven and locked.
    SyncAcquired {
        /// The team in the packet.
        team: u16,
        /// How many packets proved it.
        packets: usize,
    },
    /// The lock was lost, and why.
    SyncLost(SyncLossReason),
    /// Locked on another team than the last.
    TeamChanged {
        /// Before.
        old: u16,
        /// After.
        new: u16,
    },
    /// The layout was detected for the first time.
    SourceDetected(Source),
    /// The layout changed mid-stream (the jumper moved) at stream byte `offset`.
    SourceChanged {
        /// Before.
        old: Source,
        /// After.
        new: Source,
        /// The stream offset where it happened.
        offset: u64,
    },
    /// From stream byte `offset` on, packets alternate between the OI and RC layouts: every
    /// other packet is decoded as OI, the others as RC frames.
    AlternationDetected {
        /// The stream offset of the packet that showed it.
        offset: u64,
    },
    /// Equally valid phases that nothing told apart: none of them is published.
    PhaseUndecided {
        /// The stream offset where it happened.
        offset: u64,
        /// How many phases stayed tied.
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
            Event::AlternationDetected { .. } => "AlternationDetected",
            Event::PhaseUndecided { .. } => "PhaseUndecided",
        }
    }
}

/// Why a lock was lost: the first check the next packet failed, or a reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum SyncLossReason {
    /// No `FF FF` marker where the next packet was due.
    SyncMarker,
    /// The next packet carries another team.
    Team,
    /// The next packet carries another radio channel.
    Channel,
    /// Fixed OI: the next packet's frame-type bits changed.
    FrameType,
    /// Locked on the FF phase's team: the next packet's number is not 1 to 8 on (a burst of
    /// `FF` bytes passes every other check).
    PacketNumber,
    /// The decoder was reset (the source was reopened).
    Reset,
}

impl SyncLossReason {
    /// The reason in a few words.
    pub fn as_str(self) -> &'static str {
        match self {
            SyncLossReason::SyncMarker => "sync marker",
            SyncLossReason::Team => "team",
            SyncLossReason::Channel => "channel",
            SyncLossReason::FrameType => "frame type",
            SyncLossReason::PacketNumber => "packet number",
            SyncLossReason::Reset => "reset",
        }
    }
}

impl std::fmt::Display for SyncLossReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
