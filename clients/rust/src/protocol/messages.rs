//! One Rust type per published message, with the exact field names and the canonical field
//! order, so `rmp_serde::to_vec_named` writes the same bytes as the Python gateway, and the
//! JSON form (`raw` as lowercase hex) that `ifi-watch --json` and the vectors use. Integers are
//! encoded in their smallest msgpack form by both sides, floats as float64, `raw` as bin.
//! Writing that msgpack is [`crate::protocol::wire`]'s job, and checking a received payload
//! [`crate::protocol::validate`]'s, both above this module.
//!
//! Python twin: `clients/python/ifi_client/protocol/messages.py`.

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use crate::protocol::layout::{named, ParseNameError};

/// The msgpack encoding string every ifi-gateway sample carries.
pub const MSGPACK_ENCODING: &str = "application/msgpack";

/// The four frame kinds; `Raw` and `Health` name the other published keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    /// OI -> RC joysticks (the jumper on OI).
    Oi,
    /// RC -> OI frame 1: PWM 1-14.
    Legacy,
    /// RC -> OI frame 2: PWM 15-16, user bytes, breaker panel.
    Extended,
    /// RC -> OI frame 3: batteries and error codes.
    Status,
}

impl FrameKind {
    /// Every frame kind, in the order the gateway counts them.
    pub const ALL: [FrameKind; 4] = [Self::Oi, Self::Legacy, Self::Extended, Self::Status];

    /// The kind of a name (`oi`, `legacy`, `extended`, `status`).
    pub fn parse(s: &str) -> Option<Self> {
        s.parse().ok()
    }
}

named!(FrameKind, "frame kind", "oi, legacy, extended or status", {
    Oi => "oi", Legacy => "legacy", Extended => "extended", Status => "status",
});

/// What a key carries: a frame kind, the raw packets, or a gateway's health.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Kind {
    /// `<prefix>/<team>/<frame kind>`.
    Frame(FrameKind),
    /// `<prefix>/<team>/raw`.
    Raw,
    /// `<prefix>/gateway/<name>/health`.
    Health,
}

impl Kind {
    /// The kind's chunk in a key.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Frame(k) => k.as_str(),
            Kind::Raw => "raw",
            Kind::Health => "health",
        }
    }

    /// The kind of a name (a frame kind, `raw` or `health`).
    pub fn parse(s: &str) -> Option<Self> {
        s.parse().ok()
    }
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Kind {
    type Err = ParseNameError;

    fn from_str(s: &str) -> Result<Kind, ParseNameError> {
        match s {
            "raw" => Ok(Kind::Raw),
            "health" => Ok(Kind::Health),
            _ => s.parse().map(Kind::Frame).map_err(|_| {
                ParseNameError::new("kind", "oi, legacy, extended, status, raw or health", s)
            }),
        }
    }
}

/// One OI joystick port: axes 0-255 (127 centre by convention) and its four buttons.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JoystickPort {
    /// Stick x axis, 0-255.
    pub x: u8,
    /// Stick y axis, 0-255.
    pub y: u8,
    /// The wheel (third axis), 0-255.
    pub wheel: u8,
    /// Stick aux axis (fourth axis), 0-255.
    pub aux: u8,
    /// The trigger button.
    pub trigger: bool,
    /// The top button.
    pub top: bool,
    /// Auxiliary button 1.
    pub aux1: bool,
    /// Auxiliary button 2.
    pub aux2: bool,
}

/// LED byte 1 (bits 0-7) and LED byte 2 (bits 0-2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Leds {
    /// LED byte 1 bit 0.
    pub pwm1_green: bool,
    /// LED byte 1 bit 1.
    pub pwm1_red: bool,
    /// LED byte 1 bit 2.
    pub pwm2_green: bool,
    /// LED byte 1 bit 3.
    pub pwm2_red: bool,
    /// LED byte 1 bit 4.
    pub relay1_red: bool,
    /// LED byte 1 bit 5.
    pub relay1_green: bool,
    /// LED byte 1 bit 6.
    pub relay2_red: bool,
    /// LED byte 1 bit 7.
    pub relay2_green: bool,
    /// LED byte 2 bit 0.
    pub switch1: bool,
    /// LED byte 2 bit 1.
    pub switch2: bool,
    /// LED byte 2 bit 2.
    pub switch3: bool,
}

impl Leds {
    /// The LEDs that LED bytes 1 and 2 light.
    pub fn from_bytes(led1: u8, led2: u8) -> Self {
        let b = |v: u8, n: u8| v >> n & 1 == 1;
        Leds {
            pwm1_green: b(led1, 0),
            pwm1_red: b(led1, 1),
            pwm2_green: b(led1, 2),
            pwm2_red: b(led1, 3),
            relay1_red: b(led1, 4),
            relay1_green: b(led1, 5),
            relay2_red: b(led1, 6),
            relay2_green: b(led1, 7),
            switch1: b(led2, 0),
            switch2: b(led2, 1),
            switch3: b(led2, 2),
        }
    }
}

/// The AUX byte ("Robot Controller" indicators); bits 0, 3 and 6 are reserved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuxFlags {
    /// AUX bit 1: the main battery is dead.
    pub dead_main_battery: bool,
    /// AUX bit 2: the radio link is up.
    pub valid_rx: bool,
    /// AUX bit 4: the main battery is low.
    pub low_main_battery: bool,
    /// AUX bit 5: the user program broke a rule (a code error).
    pub code_violation: bool,
    /// AUX bit 7: the backup battery is low.
    pub low_backup_battery: bool,
}

impl AuxFlags {
    /// The flags the AUX byte sets.
    pub fn from_byte(aux: u8) -> Self {
        let b = |n: u8| aux >> n & 1 == 1;
        AuxFlags {
            dead_main_battery: b(1),
            valid_rx: b(2),
            low_main_battery: b(4),
            code_violation: b(5),
            low_backup_battery: b(7),
        }
    }
}

/// Declares a frame struct: the common head, the frame's own fields, then `raw`, in the
/// canonical order shared with Python.
macro_rules! frame_struct {
    ($(#[$doc:meta])* $name:ident { $($(#[$fdoc:meta])* $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        pub struct $name {
            /// The frame kind, as the `frame` field names it.
            pub frame: FrameKind,
            /// Accepted-packet counter of the link, shared by every message of one packet.
            pub seq: u64,
            /// When the packet's last byte was read, ns since the Unix epoch.
            pub rx_time_ns: u64,
            /// The team number, 0-4095: CTRL_A bits 3-0, then CTRL_B.
            pub team: u16,
            /// The radio channel: CTRL_C bits 5-0.
            pub channel: u8,
            /// The packet number the controller wrote.
            pub packet_number: u8,
            /// CTRL_A as it arrived.
            pub ctrl_a: u8,
            /// CTRL_B as it arrived.
            pub ctrl_b: u8,
            /// CTRL_C as it arrived.
            pub ctrl_c: u8,
            /// CTRL_A bits 7-4, raw.
            pub moding_a: u8,
            /// CTRL_C bits 7-6, raw.
            pub moding_c: u8,
            /// The first checksum byte, as it arrived.
            pub checksum_a: u8,
            /// The second checksum byte, as it arrived.
            pub checksum_b: u8,
            $($(#[$fdoc])* pub $field: $ty,)*
            /// The 26 bytes as they arrived.
            #[serde(with = "serde_bytes")]
            pub raw: Vec<u8>,
        }
    };
}

frame_struct!(
    /// OI -> RC packet (jumper on OI): the four joystick ports.
    OiFrame {
        /// Ports 1-4.
        ports: [JoystickPort; 4],
        /// Switch byte A: ports 1 and 3 buttons.
        switches_a: u8,
        /// Switch byte B: ports 2 and 4 buttons.
        switches_b: u8,
    }
);

frame_struct!(
    /// RC -> OI frame 1: PWM 1-14.
    LegacyFrame {
        /// PWM 1-14 in order.
        pwm: [u8; 14],
        /// User byte 2, set by the robot's code.
        user_byte2: u8,
        /// LED byte 1 as it arrived.
        led1: u8,
        /// LED byte 2 as it arrived.
        led2: u8,
        /// The LEDs, bit by bit.
        leds: Leds,
        /// The AUX byte as it arrived.
        aux: u8,
        /// The AUX byte's flags.
        aux_flags: AuxFlags,
    }
);

frame_struct!(
    /// RC -> OI frame 2: PWM 15-16, user bytes, breaker panel.
    ExtendedFrame {
        /// PWM 15.
        pwm15: u8,
        /// PWM 16.
        pwm16: u8,
        /// User bytes 1-6; 3-6 are breaker panel bytes D1-D4 on robots with a panel.
        user_bytes: [u8; 6],
        /// Configuration byte 1.
        config1: u8,
        /// Configuration byte 2.
        config2: u8,
        /// The user command byte.
        user_cmd: u8,
        /// Tripped breaker numbers (1-28), ascending.
        breakers_tripped: Vec<u8>,
        /// D1 bit 7: a breaker has tripped.
        breaker_alarm: bool,
        /// LED byte 1 as it arrived.
        led1: u8,
        /// LED byte 2 as it arrived.
        led2: u8,
        /// The LEDs, bit by bit.
        leds: Leds,
        /// The AUX byte as it arrived.
        aux: u8,
        /// The AUX byte's flags.
        aux_flags: AuxFlags,
    }
);

frame_struct!(
    /// RC -> OI frame 3: batteries and error codes.
    StatusFrame {
        /// User byte 2, set by the robot's code.
        user_byte2: u8,
        /// The controller's firmware version.
        rc_version: u8,
        /// The main battery in counts.
        main_battery_raw: u8,
        /// The main battery in volts (counts times the gateway's battery scale).
        main_battery_volts: f64,
        /// The backup battery in counts.
        backup_battery_raw: u8,
        /// The backup battery in volts.
        backup_battery_volts: f64,
        /// The master processor's error code.
        master_error: u8,
        /// The user program's error code.
        user_error: u8,
        /// The user program's warning code.
        user_warning: u8,
        /// LED byte 1 as it arrived.
        led1: u8,
        /// LED byte 2 as it arrived.
        led2: u8,
        /// The LEDs, bit by bit.
        leds: Leds,
        /// The AUX byte as it arrived.
        aux: u8,
        /// The AUX byte's flags.
        aux_flags: AuxFlags,
    }
);

/// What a raw packet decoded as: a frame kind, or the undefined frame-type pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PacketKind {
    /// An OI -> RC packet.
    Oi,
    /// An RC Legacy frame.
    Legacy,
    /// An RC Extended frame.
    Extended,
    /// An RC Status frame.
    Status,
    /// An RC packet whose frame-type bits name no frame.
    Undefined,
}

named!(PacketKind, "packet kind", "oi, legacy, extended, status or undefined", {
    Oi => "oi", Legacy => "legacy", Extended => "extended", Status => "status",
    Undefined => "undefined",
});

impl From<FrameKind> for PacketKind {
    fn from(k: FrameKind) -> PacketKind {
        match k {
            FrameKind::Oi => PacketKind::Oi,
            FrameKind::Legacy => PacketKind::Legacy,
            FrameKind::Extended => PacketKind::Extended,
            FrameKind::Status => PacketKind::Status,
        }
    }
}

/// `<prefix>/<team>/raw`: every accepted packet in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawPacket {
    /// The link's accepted-packet counter, shared with the frame of the same packet.
    pub seq: u64,
    /// When the packet's last byte was read, ns since the Unix epoch.
    pub rx_time_ns: u64,
    /// What the packet decoded as.
    pub frame: PacketKind,
    /// The team in the packet.
    pub team: u16,
    #[serde(with = "serde_bytes")]
    /// The 26 bytes as they arrived.
    pub raw: Vec<u8>,
}

/// Packets per frame type, as counted by the gateway's decoder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PacketCounts {
    /// OI packets.
    pub oi: u64,
    /// Legacy frames.
    pub legacy: u64,
    /// Extended frames.
    pub extended: u64,
    /// Status frames.
    pub status: u64,
    /// RC packets with the undefined frame-type pair.
    pub undefined: u64,
}

/// `<prefix>/gateway/<name>/health`, once a second per gateway.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct Health {
    /// The gateway's name, as in its keys.
    pub name: String,
    /// The gateway's version.
    pub version: String,
    /// When this health was made, ns since the Unix epoch.
    pub time_ns: u64,
    /// Seconds since the gateway started.
    pub uptime_s: f64,
    /// What the gateway reads: a device, a replayed file, the simulator.
    pub source: String,
    /// "open", "waiting", "reconnecting" or "finished".
    pub source_state: String,
    /// Why the source is not open, "" while it is.
    pub source_error: String,
    /// "rc", "oi", or "" before detection.
    pub detected_mode: String,
    /// Whether the decoder is in sync now.
    pub locked: bool,
    /// -1 before the first lock.
    pub team: i32,
    /// Every team the decoder has locked on.
    pub teams_seen: Vec<u16>,
    /// Bytes read from the source.
    pub bytes_read: u64,
    /// Bytes the decoder discarded as no packet.
    pub bytes_discarded: u64,
    /// Packets decoded, by frame type.
    pub packets: PacketCounts,
    /// Frames a second by kind, measured.
    pub rates_hz: IndexMap<String, f64>,
    /// Frames a second by kind that the detected mode should give.
    pub expected_rates_hz: IndexMap<String, f64>,
    /// Locks lost.
    pub resyncs: u64,
    /// Markers that did not prove a packet.
    pub candidates_rejected: u64,
    /// Locks on another team than the last.
    pub team_changes: u64,
    /// Packets with the undefined frame-type pair.
    pub undefined_frames: u64,
    /// Times the source was reopened.
    pub reconnects: u64,
    /// Messages published.
    pub published: u64,
    /// The file being recorded to, "" when not recording.
    pub recording: String,
    /// A few more scalars the gateway reports (bounded in number and size).
    pub extra: IndexMap<String, rmpv::Value>,
    /// Why recording stopped (disk full, file removed, permission), "" while it works.
    /// Absent from older gateways' health.
    #[serde(default)]
    pub recording_error: String,
    /// Layout changes (the jumper moved) since start; absent from older gateways.
    #[serde(default)]
    pub mode_changes: u64,
    /// Receive time of the first packet in the new layout, 0 if it never changed.
    #[serde(default)]
    pub mode_changed_ns: u64,
    /// Rival phases the data has not told apart: nothing is published from them.
    #[serde(default)]
    pub phase_undecided: bool,
    /// Whether the serial adapter's low-latency mode is on; None where the gateway cannot
    /// tell (not a USB serial adapter, another OS) or predates the field.
    #[serde(default)]
    pub serial_low_latency: Option<bool>,
    /// The USB serial adapter's latency timer in ms; None where the gateway cannot tell or
    /// predates the field.
    #[serde(default)]
    pub latency_timer_ms: Option<u32>,
    /// Where a replay is; None when the gateway is not replaying or predates the field.
    #[serde(default)]
    pub replay: Option<ReplayState>,
}

/// Health's `replay`: where a replaying gateway is in its file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayState {
    /// "playing", "paused" or "ended".
    pub state: String,
    /// Index of the next packet it will publish (`length` at the end).
    pub position: u64,
    /// Packets in the file.
    pub length: u64,
    /// The next packet's time from the file's start, seconds.
    pub offset_s: f64,
    /// The file's length in seconds.
    pub duration_s: f64,
    /// The pace against the recording's; 0 as fast as possible.
    pub speed: f64,
    /// Whether the gateway takes commands (`serve --control`).
    pub control: bool,
}

/// Any decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// OI -> RC joysticks (the jumper on OI).
    Oi(OiFrame),
    /// RC -> OI frame 1: PWM 1-14.
    Legacy(LegacyFrame),
    /// RC -> OI frame 2: PWM 15-16, user bytes, breaker panel.
    Extended(ExtendedFrame),
    /// RC -> OI frame 3: batteries and error codes.
    Status(StatusFrame),
}

/// Any message a gateway publishes.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// A frame of any kind.
    Frame(Frame),
    /// A raw packet: `<prefix>/<team>/raw`.
    Raw(RawPacket),
    /// Boxed: it is five times the size of a frame and arrives once a second.
    Health(Box<Health>),
}

/// Why a payload is not the message its key promises; each variant carries the value at
/// fault.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum MessageError {
    /// A payload that is not the message its key promises.
    /// A payload that is not the message its key promises.
    Msgpack {
        /// The kind of message: `status`, `raw`, `health`, ...
        what: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A `frame` field naming no known frame kind.
    /// A `frame` field naming no known frame kind.
    UnknownKind {
        /// The name the field gave.
        kind: String,
    },
    /// A frame of one kind where another was expected.
    KindMismatch {
        /// The kind that was expected.
        expected: &'static str,
        /// What the message holds.
        found: &'static str,
    },
    /// A field outside what the schema allows (a team above 4095, a 25-byte `raw`, ...).
    Invalid {
        /// The kind of message: `status`, `raw`, `health`, ...
        what: &'static str,
        /// The field at fault.
        field: &'static str,
        /// The value at fault.
        value: String,
    },
    /// A field that is not what decoding the message's own `raw` gives: not what a gateway
    /// would have sent.
    DisagreesWithRaw {
        /// The kind of message: `status`, `raw`, `health`, ...
        what: &'static str,
        /// The field at fault.
        field: String,
        /// What the message holds.
        found: String,
        /// What decoding the message's own `raw` gives.
        raw_says: String,
    },
    /// A payload larger than any the gateway sends.
    TooLarge {
        /// The kind of message: `status`, `raw`, `health`, ...
        what: &'static str,
        /// The payload size in bytes.
        len: usize,
        /// The bound for this kind of message.
        max: usize,
    },
    /// A message published under another team's or gateway's key.
    KeyMismatch {
        /// The kind of message: `status`, `raw`, `health`, ...
        what: &'static str,
        /// The field at fault.
        field: &'static str,
        /// What the message holds.
        found: String,
        /// The key's team or gateway.
        key: String,
    },
    /// A JSON message that does not fit its type.
    /// A JSON message that does not fit its type.
    Json {
        /// What is wrong.
        reason: String,
    },
}

impl std::fmt::Display for MessageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MessageError::Msgpack { what, reason } => {
                write!(f, "not a valid {what} message: {reason}")
            }
            MessageError::UnknownKind { kind } => write!(f, "unknown frame kind {kind:?}"),
            MessageError::KindMismatch { expected, found } => {
                write!(f, "expected a {expected} frame, got {found}")
            }
            MessageError::Invalid { what, field, value } => {
                write!(f, "{what}: field {field} is out of range: {value}")
            }
            MessageError::DisagreesWithRaw {
                what,
                field,
                found,
                raw_says,
            } => write!(
                f,
                "{what}: field {field} disagrees with raw: {found}, raw says {raw_says}"
            ),
            MessageError::TooLarge { what, len, max } => {
                write!(
                    f,
                    "{what}: payload of {len} bytes, over the {max}-byte bound"
                )
            }
            MessageError::KeyMismatch {
                what,
                field,
                found,
                key,
            } => write!(f, "{what}: field {field} is {found} under the key of {key}"),
            MessageError::Json { reason } => write!(f, "bad JSON message: {reason}"),
        }
    }
}

impl std::error::Error for MessageError {}

/// `match` over the four frame kinds with one body, binding the frame struct to `$f`.
macro_rules! for_each_frame {
    ($frame:expr, $f:ident => $body:expr) => {
        match $frame {
            Frame::Oi($f) => $body,
            Frame::Legacy($f) => $body,
            Frame::Extended($f) => $body,
            Frame::Status($f) => $body,
        }
    };
}
pub(crate) use for_each_frame;

impl Frame {
    /// The frame kind.
    pub fn kind(&self) -> FrameKind {
        for_each_frame!(self, f => f.frame)
    }
    /// The frame's `seq`: the link's accepted-packet counter.
    pub fn seq(&self) -> u64 {
        for_each_frame!(self, f => f.seq)
    }
    /// The team.
    pub fn team(&self) -> u16 {
        for_each_frame!(self, f => f.team)
    }
    /// The 26 bytes as they arrived.
    pub fn raw(&self) -> &[u8] {
        for_each_frame!(self, f => &f.raw)
    }
    /// When the packet's last byte was read, ns since the Unix epoch.
    pub fn rx_time_ns(&self) -> u64 {
        for_each_frame!(self, f => f.rx_time_ns)
    }
    /// Sets the frame's `seq` and receive time.
    pub fn set_stamp(&mut self, seq: u64, rx_time_ns: u64) {
        for_each_frame!(self, f => { f.seq = seq; f.rx_time_ns = rx_time_ns; })
    }

    /// The message as JSON, `raw` as lowercase hex, as `ifi-watch --json` prints it.
    pub fn to_json(&self) -> serde_json::Value {
        for_each_frame!(self, f => json_with_hex_raw(f))
    }
}

impl Message {
    /// The message as JSON, `raw` as lowercase hex, as `ifi-watch --json` prints it.
    pub fn to_json(&self) -> serde_json::Value {
        match self {
            Message::Frame(f) => f.to_json(),
            Message::Raw(r) => json_with_hex_raw(r),
            Message::Health(h) => serde_json::to_value(h).unwrap_or(serde_json::Value::Null),
        }
    }

    /// The kind of message.
    pub fn kind(&self) -> Kind {
        match self {
            Message::Frame(f) => Kind::Frame(f.kind()),
            Message::Raw(_) => Kind::Raw,
            Message::Health(_) => Kind::Health,
        }
    }
}

/// Conversions between a frame struct, [`Frame`] and [`Message`]: `From` one way, `TryFrom`
/// (a [`MessageError::KindMismatch`] naming both kinds) the other.
macro_rules! frame_conversions {
    ($($ty:ident => $variant:ident),* $(,)?) => {$(
        impl From<$ty> for Frame {
            fn from(f: $ty) -> Frame {
                Frame::$variant(f)
            }
        }

        impl From<$ty> for Message {
            fn from(f: $ty) -> Message {
                Message::Frame(Frame::$variant(f))
            }
        }

        impl TryFrom<Frame> for $ty {
            type Error = MessageError;

            fn try_from(f: Frame) -> Result<$ty, MessageError> {
                match f {
                    Frame::$variant(f) => Ok(f),
                    other => Err(MessageError::KindMismatch {
                        expected: FrameKind::$variant.as_str(),
                        found: other.kind().as_str(),
                    }),
                }
            }
        }

        impl TryFrom<Message> for $ty {
            type Error = MessageError;

            fn try_from(m: Message) -> Result<$ty, MessageError> {
                match m {
                    Message::Frame(f) => f.try_into(),
                    other => Err(MessageError::KindMismatch {
                        expected: FrameKind::$variant.as_str(),
                        found: other.kind().as_str(),
                    }),
                }
            }
        }
    )*};
}

frame_conversions!(
    OiFrame => Oi,
    LegacyFrame => Legacy,
    ExtendedFrame => Extended,
    StatusFrame => Status,
);

impl RawPacket {
    /// The raw packet the gateway publishes beside a frame.
    pub fn from_frame(frame: &Frame) -> RawPacket {
        RawPacket {
            seq: frame.seq(),
            rx_time_ns: frame.rx_time_ns(),
            frame: frame.kind().into(),
            team: frame.team(),
            raw: frame.raw().to_vec(),
        }
    }
}

impl From<Frame> for Message {
    fn from(f: Frame) -> Message {
        Message::Frame(f)
    }
}

impl From<RawPacket> for Message {
    fn from(r: RawPacket) -> Message {
        Message::Raw(r)
    }
}

impl From<Health> for Message {
    fn from(h: Health) -> Message {
        Message::Health(Box::new(h))
    }
}

impl TryFrom<Message> for Frame {
    type Error = MessageError;

    fn try_from(m: Message) -> Result<Frame, MessageError> {
        match m {
            Message::Frame(f) => Ok(f),
            other => Err(MessageError::KindMismatch {
                expected: "frame",
                found: other.kind().as_str(),
            }),
        }
    }
}

impl TryFrom<Message> for RawPacket {
    type Error = MessageError;

    fn try_from(m: Message) -> Result<RawPacket, MessageError> {
        match m {
            Message::Raw(r) => Ok(r),
            other => Err(MessageError::KindMismatch {
                expected: "raw",
                found: other.kind().as_str(),
            }),
        }
    }
}

impl TryFrom<Message> for Health {
    type Error = MessageError;

    fn try_from(m: Message) -> Result<Health, MessageError> {
        match m {
            Message::Health(h) => Ok(*h),
            other => Err(MessageError::KindMismatch {
                expected: "health",
                found: other.kind().as_str(),
            }),
        }
    }
}

/// How deep a payload may nest before it is refused (messages need 3; maps of `extra` 4).
const MAX_DEPTH: usize = 16;

/// Deserialize, naming in the error the field at fault (`leds.switch3`, `rates_hz.oi`), or
/// saying the payload is not msgpack or not a map when no field is.
pub(crate) fn decode<T: serde::de::DeserializeOwned>(
    payload: &[u8],
    what: &'static str,
) -> Result<T, MessageError> {
    use rmp_serde::decode::Error as E;
    // Every message is a msgpack map (fixmap, map16 or map32): structs must not be read from
    // arrays, which serde would otherwise accept.
    match payload.first() {
        None => {
            return Err(MessageError::Msgpack {
                what,
                reason: "not msgpack: empty payload".into(),
            })
        }
        Some(0x80..=0x8f | 0xde | 0xdf) => {}
        Some(0xc1) => {
            return Err(MessageError::Msgpack {
                what,
                reason: "not msgpack: 0xc1 is no msgpack marker".into(),
            })
        }
        Some(marker) => {
            return Err(MessageError::Msgpack {
                what,
                reason: format!("not a map: starts with marker 0x{marker:02x}"),
            })
        }
    }
    let mut de = rmp_serde::Deserializer::from_read_ref(payload);
    // A payload nested thousands deep (a health `extra` of maps in maps) would overflow the
    // stack before any check runs; no message of ours nests more than a few levels.
    de.set_max_depth(MAX_DEPTH);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = match (&inner, path.as_str()) {
            (E::InvalidMarkerRead(_) | E::InvalidDataRead(_), _) => format!("not msgpack: {inner}"),
            (_, "." | "") => format!("not a map of the message's fields: {inner}"),
            _ => format!("field {path}: {inner}"),
        };
        MessageError::Msgpack { what, reason }
    })
}

pub(crate) fn json_with_hex_raw<T: Serialize>(value: &T) -> serde_json::Value {
    let mut v = serde_json::to_value(value).unwrap_or(serde_json::Value::Null);
    if let Some(obj) = v.as_object_mut() {
        if let Some(serde_json::Value::Array(bytes)) = obj.get("raw") {
            let hex: String = bytes
                .iter()
                .filter_map(|b| b.as_u64())
                .map(|b| format!("{b:02x}"))
                .collect();
            obj.insert("raw".into(), serde_json::Value::String(hex));
        }
    }
    v
}

/// Build a typed message from its JSON form (`raw` as hex), as the vectors and
/// `ifi-watch --json` write it.
pub fn message_from_json(value: &serde_json::Value, kind: Kind) -> Result<Message, MessageError> {
    let mut v = value.clone();
    if let Some(obj) = v.as_object_mut() {
        if let Some(serde_json::Value::String(hex)) = obj.get("raw") {
            let bytes = hex_to_bytes(hex).ok_or_else(|| MessageError::Json {
                reason: format!("raw is not hex: {hex:?}"),
            })?;
            obj.insert(
                "raw".into(),
                serde_json::Value::Array(bytes.into_iter().map(Into::into).collect()),
            );
        }
    }
    let err = |e: serde_json::Error| MessageError::Json {
        reason: e.to_string(),
    };
    Ok(match kind {
        Kind::Frame(FrameKind::Oi) => {
            Message::Frame(Frame::Oi(serde_json::from_value(v).map_err(err)?))
        }
        Kind::Frame(FrameKind::Legacy) => {
            Message::Frame(Frame::Legacy(serde_json::from_value(v).map_err(err)?))
        }
        Kind::Frame(FrameKind::Extended) => {
            Message::Frame(Frame::Extended(serde_json::from_value(v).map_err(err)?))
        }
        Kind::Frame(FrameKind::Status) => {
            Message::Frame(Frame::Status(serde_json::from_value(v).map_err(err)?))
        }
        Kind::Raw => Message::Raw(serde_json::from_value(v).map_err(err)?),
        Kind::Health => Message::Health(Box::new(serde_json::from_value(v).map_err(err)?)),
    })
}

/// Lowercase hex to bytes; None if it is not hex.
pub fn hex_to_bytes(hex: &str) -> Option<Vec<u8>> {
    if hex.len() % 2 != 0 {
        return None;
    }
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok())
        .collect()
}

/// Bytes as lowercase hex, as the JSON form writes `raw`.
pub fn bytes_to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::layout::{AUX_BITS, LED1_BITS, LED2_BITS};

    #[test]
    fn kinds_display_as_they_parse() {
        use crate::protocol::layout::{Mode, Source};
        for k in FrameKind::ALL {
            assert_eq!(k.to_string().parse::<FrameKind>(), Ok(k));
            assert_eq!(
                Kind::Frame(k).to_string().parse::<Kind>(),
                Ok(Kind::Frame(k))
            );
            assert_eq!(PacketKind::from(k).to_string(), k.to_string());
        }
        for k in [Kind::Raw, Kind::Health] {
            assert_eq!(k.to_string().parse::<Kind>(), Ok(k));
        }
        assert_eq!("undefined".parse::<PacketKind>(), Ok(PacketKind::Undefined));
        assert_eq!("auto".parse::<Mode>(), Ok(Mode::Auto));
        assert_eq!(Source::Oi.to_string(), "oi");
        let err = "bogus".parse::<FrameKind>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "frame kind must be oi, legacy, extended or status, not \"bogus\""
        );
        assert_eq!(err.found(), "bogus");
    }

    /// The bit tables in `layout` name the fields each bit sets.
    #[test]
    fn led_and_aux_bits_set_the_fields_the_layout_names() {
        let on = |v: serde_json::Value| -> Vec<String> {
            let mut names: Vec<String> = v
                .as_object()
                .unwrap()
                .iter()
                .filter(|(_, b)| b.as_bool() == Some(true))
                .map(|(k, _)| k.clone())
                .collect();
            names.sort();
            names
        };
        for (bit, name) in LED1_BITS.iter().enumerate() {
            let leds = serde_json::to_value(Leds::from_bytes(1 << bit, 0)).unwrap();
            assert_eq!(on(leds), [name.to_string()]);
        }
        for (bit, name) in LED2_BITS.iter().enumerate() {
            let leds = serde_json::to_value(Leds::from_bytes(0, 1 << bit)).unwrap();
            assert_eq!(on(leds), [name.to_string()]);
        }
        for bit in 0..8u8 {
            let flags = serde_json::to_value(AuxFlags::from_byte(1 << bit)).unwrap();
            let want: Vec<String> = AUX_BITS
                .iter()
                .filter(|(b, _)| *b == bit)
                .map(|(_, n)| n.to_string())
                .collect();
            assert_eq!(on(flags), want, "AUX bit {bit}");
        }
    }
}
