//! One Rust type per message in `schemas/messages/`, with the exact field names and the
//! canonical field order, so `rmp_serde::to_vec_named` writes the same bytes as the Python
//! gateway. Integers are encoded in their smallest msgpack form by both sides, floats as
//! float64, `raw` as bin.

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use crate::decode::PACKET_SIZE;
use crate::Error;

/// The msgpack encoding string every ifi-gateway sample carries.
pub const MSGPACK_ENCODING: &str = "application/msgpack";

/// IFI's default code: volts = raw * 15.64 / 256 (computed as raw * (15.64 / 256) in f64).
pub const DEFAULT_BATTERY_SCALE: f64 = 15.64 / 256.0;

/// Volts per battery count a status frame may use: above this a byte reads over 255 V.
pub const MAX_BATTERY_SCALE: f64 = 1.0;

/// The largest payload of a frame, a raw packet and a health message. The gateway's are far
/// smaller; anything bigger is padding or an attack, refused before it is decoded.
pub const MAX_FRAME_PAYLOAD: usize = 2048;
pub const MAX_RAW_PAYLOAD: usize = 256;
pub const MAX_HEALTH_PAYLOAD: usize = 16384;

/// Bounds on health's `extra`: a few scalars a page or a terminal can show.
pub const MAX_EXTRA_ITEMS: usize = 32;
pub const MAX_EXTRA_TEXT: usize = 1024;

/// The four frame kinds; `Raw` and `Health` name the other published keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    Oi,
    Legacy,
    Extended,
    Status,
}

impl FrameKind {
    pub const ALL: [FrameKind; 4] = [Self::Oi, Self::Legacy, Self::Extended, Self::Status];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Oi => "oi",
            Self::Legacy => "legacy",
            Self::Extended => "extended",
            Self::Status => "status",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// What a key carries: a frame kind, the raw packets, or a gateway's health.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    Frame(FrameKind),
    Raw,
    Health,
}

impl Kind {
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Frame(k) => k.as_str(),
            Kind::Raw => "raw",
            Kind::Health => "health",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "raw" => Some(Kind::Raw),
            "health" => Some(Kind::Health),
            _ => FrameKind::parse(s).map(Kind::Frame),
        }
    }
}

/// One OI joystick port: axes 0-255 (127 centre by convention) and its four buttons.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JoystickPort {
    pub x: u8,
    pub y: u8,
    pub wheel: u8,
    pub aux: u8,
    pub trigger: bool,
    pub top: bool,
    pub aux1: bool,
    pub aux2: bool,
}

/// LED byte 1 (bits 0-7) and LED byte 2 (bits 0-2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Leds {
    pub pwm1_green: bool,
    pub pwm1_red: bool,
    pub pwm2_green: bool,
    pub pwm2_red: bool,
    pub relay1_red: bool,
    pub relay1_green: bool,
    pub relay2_red: bool,
    pub relay2_green: bool,
    pub switch1: bool,
    pub switch2: bool,
    pub switch3: bool,
}

impl Leds {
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
    pub dead_main_battery: bool,
    pub valid_rx: bool,
    pub low_main_battery: bool,
    pub code_violation: bool,
    pub low_backup_battery: bool,
}

impl AuxFlags {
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
            pub frame: FrameKind,
            /// Accepted-packet counter of the link, shared by every message of one packet.
            pub seq: u64,
            /// When the packet's last byte was read, ns since the Unix epoch.
            pub rx_time_ns: u64,
            pub team: u16,
            pub channel: u8,
            pub packet_number: u8,
            pub ctrl_a: u8,
            pub ctrl_b: u8,
            pub ctrl_c: u8,
            /// CTRL_A bits 7-4, raw.
            pub moding_a: u8,
            /// CTRL_C bits 7-6, raw.
            pub moding_c: u8,
            pub checksum_a: u8,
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
        switches_a: u8,
        switches_b: u8,
    }
);

frame_struct!(
    /// RC -> OI frame 1: PWM 1-14.
    LegacyFrame {
        /// PWM 1-14 in order.
        pwm: [u8; 14],
        user_byte2: u8,
        led1: u8,
        led2: u8,
        leds: Leds,
        aux: u8,
        aux_flags: AuxFlags,
    }
);

frame_struct!(
    /// RC -> OI frame 2: PWM 15-16, user bytes, breaker panel.
    ExtendedFrame {
        pwm15: u8,
        pwm16: u8,
        /// User bytes 1-6; 3-6 are breaker panel bytes D1-D4 on robots with a panel.
        user_bytes: [u8; 6],
        config1: u8,
        config2: u8,
        user_cmd: u8,
        /// Tripped breaker numbers (1-28), ascending.
        breakers_tripped: Vec<u8>,
        /// D1 bit 7: a breaker has tripped.
        breaker_alarm: bool,
        led1: u8,
        led2: u8,
        leds: Leds,
        aux: u8,
        aux_flags: AuxFlags,
    }
);

frame_struct!(
    /// RC -> OI frame 3: batteries and error codes.
    StatusFrame {
        user_byte2: u8,
        rc_version: u8,
        main_battery_raw: u8,
        main_battery_volts: f64,
        backup_battery_raw: u8,
        backup_battery_volts: f64,
        master_error: u8,
        user_error: u8,
        user_warning: u8,
        led1: u8,
        led2: u8,
        leds: Leds,
        aux: u8,
        aux_flags: AuxFlags,
    }
);

/// `<prefix>/<team>/raw`: every accepted packet in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawPacket {
    pub seq: u64,
    pub rx_time_ns: u64,
    /// "oi", "legacy", "extended", "status", or "undefined".
    pub frame: String,
    pub team: u16,
    #[serde(with = "serde_bytes")]
    pub raw: Vec<u8>,
}

/// Packets per frame type, as counted by the gateway's decoder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PacketCounts {
    pub oi: u64,
    pub legacy: u64,
    pub extended: u64,
    pub status: u64,
    pub undefined: u64,
}

/// `<prefix>/gateway/<name>/health`, once a second per gateway.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    pub name: String,
    pub version: String,
    pub time_ns: u64,
    pub uptime_s: f64,
    pub source: String,
    /// "open", "waiting", "reconnecting" or "finished".
    pub source_state: String,
    pub source_error: String,
    /// "rc", "oi", or "" before detection.
    pub detected_mode: String,
    pub locked: bool,
    /// -1 before the first lock.
    pub team: i32,
    pub teams_seen: Vec<u16>,
    pub bytes_read: u64,
    pub bytes_discarded: u64,
    pub packets: PacketCounts,
    pub rates_hz: IndexMap<String, f64>,
    pub expected_rates_hz: IndexMap<String, f64>,
    pub resyncs: u64,
    pub candidates_rejected: u64,
    pub team_changes: u64,
    pub undefined_frames: u64,
    pub reconnects: u64,
    pub published: u64,
    pub recording: String,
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
}

/// Any decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Oi(OiFrame),
    Legacy(LegacyFrame),
    Extended(ExtendedFrame),
    Status(StatusFrame),
}

/// Any message a gateway publishes.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Frame(Frame),
    Raw(RawPacket),
    /// Boxed: it is five times the size of a frame and arrives once a second.
    Health(Box<Health>),
}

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

impl Frame {
    pub fn kind(&self) -> FrameKind {
        for_each_frame!(self, f => f.frame)
    }
    pub fn seq(&self) -> u64 {
        for_each_frame!(self, f => f.seq)
    }
    pub fn team(&self) -> u16 {
        for_each_frame!(self, f => f.team)
    }
    pub fn raw(&self) -> &[u8] {
        for_each_frame!(self, f => &f.raw)
    }
    pub fn rx_time_ns(&self) -> u64 {
        for_each_frame!(self, f => f.rx_time_ns)
    }
    pub fn set_stamp(&mut self, seq: u64, rx_time_ns: u64) {
        for_each_frame!(self, f => { f.seq = seq; f.rx_time_ns = rx_time_ns; })
    }

    /// The canonical msgpack encoding (a map with string keys).
    pub fn to_msgpack(&self) -> Vec<u8> {
        for_each_frame!(self, f => encode(f))
    }

    /// Decode a frame of any kind from msgpack, checking the `frame` field.
    pub fn from_msgpack(payload: &[u8]) -> Result<Frame, Error> {
        // The gateway's own encoding names its kind in its first bytes.
        for kind in [
            FrameKind::Oi,
            FrameKind::Legacy,
            FrameKind::Extended,
            FrameKind::Status,
        ] {
            if payload.starts_with(fast_prefix(kind)) {
                return Frame::from_msgpack_as(payload, kind);
            }
        }
        #[derive(Deserialize)]
        struct Head {
            frame: String,
        }
        let head: Head = decode(payload, "frame")?;
        let kind = FrameKind::parse(&head.frame).ok_or_else(|| Error::UnknownKind {
            kind: head.frame.clone(),
        })?;
        Frame::from_msgpack_as(payload, kind)
    }

    /// Decode a frame that must be of `kind`, and that must be exactly what a gateway would
    /// have sent (see [`Frame::check_raw`]).
    pub fn from_msgpack_as(payload: &[u8], kind: FrameKind) -> Result<Frame, Error> {
        match as_the_gateway_sent_it(payload, kind) {
            Some(frame) => Ok(frame),
            None => Self::from_msgpack_checked(payload, kind),
        }
    }

    /// The field-by-field path of [`Frame::from_msgpack_as`], which names what is wrong.
    fn from_msgpack_checked(payload: &[u8], kind: FrameKind) -> Result<Frame, Error> {
        if payload.len() > MAX_FRAME_PAYLOAD {
            return Err(Error::TooLarge {
                what: kind.as_str(),
                len: payload.len(),
                max: MAX_FRAME_PAYLOAD,
            });
        }
        // The `frame` field first, so another kind's payload is refused for its kind, not
        // for the first field the two kinds do not share.
        #[derive(Deserialize)]
        struct Head {
            frame: String,
        }
        let head: Head = decode(payload, kind.as_str())?;
        match FrameKind::parse(&head.frame) {
            None => return Err(Error::UnknownKind { kind: head.frame }),
            Some(found) if found != kind => {
                return Err(Error::KindMismatch {
                    expected: kind.as_str(),
                    found: found.as_str(),
                })
            }
            Some(_) => {}
        }
        let frame = Self::decode_unchecked(payload, kind)?;
        frame.validate()?;
        frame.check_raw()?;
        Ok(frame)
    }

    /// Every field equal to decoding the frame's own `raw` (the OI layout for an `oi` frame,
    /// the frame-type bits for the rest), the `ff ff` marker in place, battery volts on one
    /// finite scale (see [`battery_scale`]).
    pub fn check_raw(&self) -> Result<(), Error> {
        let kind = self.kind();
        let what = kind.as_str();
        let raw = self.raw();
        if raw.len() < 2 || raw[0] != 0xFF || raw[1] != 0xFF {
            return Err(Error::Invalid {
                what,
                field: "raw",
                value: "no ff ff marker".into(),
            });
        }
        let scale = match self {
            Frame::Status(s) => battery_scale(s)?,
            _ => DEFAULT_BATTERY_SCALE,
        };
        let source = if kind == FrameKind::Oi {
            crate::decode::Source::Oi
        } else {
            crate::decode::Source::Rc
        };
        let opts = crate::decode::DecodeOptions {
            seq: self.seq(),
            rx_time_ns: for_each_frame!(self, f => f.rx_time_ns),
            battery_scale: scale,
        };
        let mut want =
            crate::decode::decode_packet(raw, source, opts).map_err(|e| Error::Invalid {
                what,
                field: "raw",
                value: e.to_string(),
            })?;
        if want.kind() != kind {
            return Err(Error::DisagreesWithRaw {
                what,
                field: "frame".into(),
                found: what.into(),
                raw_says: want.kind().as_str().into(),
            });
        }
        if let (Frame::Status(w), Frame::Status(s)) = (&mut want, self) {
            // Checked above against one scale, within rounding.
            w.main_battery_volts = s.main_battery_volts;
            w.backup_battery_volts = s.backup_battery_volts;
        }
        if want == *self {
            return Ok(());
        }
        let (found, says) = (self.to_json(), want.to_json());
        let field = found
            .as_object()
            .and_then(|o| o.iter().find(|(k, v)| says.get(k.as_str()) != Some(*v)))
            .map(|(k, _)| k.clone())
            .unwrap_or_default();
        Err(Error::DisagreesWithRaw {
            what,
            found: found.get(&field).map(|v| v.to_string()).unwrap_or_default(),
            raw_says: says.get(&field).map(|v| v.to_string()).unwrap_or_default(),
            field,
        })
    }

    /// The checks the schemas make beyond types: ranges, lengths, derived fields.
    pub fn validate(&self) -> Result<(), Error> {
        let what = self.kind().as_str();
        let bad = |field: &'static str, value: String| Error::Invalid { what, field, value };
        for_each_frame!(self, f => {
            if f.team > 4095 {
                return Err(bad("team", f.team.to_string()));
            }
            if f.channel > 63 {
                return Err(bad("channel", f.channel.to_string()));
            }
            if f.moding_a != f.ctrl_a >> 4 {
                return Err(bad("moding_a", f.moding_a.to_string()));
            }
            if f.moding_c != f.ctrl_c >> 6 {
                return Err(bad("moding_c", f.moding_c.to_string()));
            }
            if f.raw.len() != PACKET_SIZE {
                return Err(bad("raw", format!("{} bytes", f.raw.len())));
            }
        });
        if let Frame::Extended(e) = self {
            if let Some(b) = e.breakers_tripped.iter().find(|b| !(1..=28).contains(*b)) {
                return Err(bad("breakers_tripped", b.to_string()));
            }
        }
        Ok(())
    }

    fn decode_unchecked(payload: &[u8], kind: FrameKind) -> Result<Frame, Error> {
        let frame = match kind {
            FrameKind::Oi => Frame::Oi(decode(payload, "oi")?),
            FrameKind::Legacy => Frame::Legacy(decode(payload, "legacy")?),
            FrameKind::Extended => Frame::Extended(decode(payload, "extended")?),
            FrameKind::Status => Frame::Status(decode(payload, "status")?),
        };
        if frame.kind() != kind {
            return Err(Error::KindMismatch {
                expected: kind.as_str(),
                found: frame.kind().as_str(),
            });
        }
        Ok(frame)
    }

    /// The message as JSON, `raw` as lowercase hex, as `ifi-watch --json` prints it.
    pub fn to_json(&self) -> serde_json::Value {
        for_each_frame!(self, f => json_with_hex_raw(f))
    }
}

/// The fast check of a frame: read its `seq`, receive time and `raw` from where the canonical
/// encoding puts them, decode that packet and encode it again, and compare byte for byte. A
/// payload the gateway sent passes without being deserialized field by field; anything else,
/// valid or not, returns None and goes the long way. Status frames are encoded at IFI's
/// battery scale, so a gateway run with another scale is checked the long way.
fn as_the_gateway_sent_it(payload: &[u8], kind: FrameKind) -> Option<Frame> {
    let rest = payload.strip_prefix(fast_prefix(kind))?;
    let (seq, rest) = read_uint(rest)?;
    let (rx_time_ns, _) = read_uint(rest.strip_prefix(b"\xaarx_time_ns")?)?;
    let n = payload.len();
    const RAW_TAIL: &[u8] = b"\xa3raw\xc4\x1a"; // the key, then bin8 of 26 bytes
    if n < PACKET_SIZE + RAW_TAIL.len()
        || &payload[n - PACKET_SIZE - RAW_TAIL.len()..n - PACKET_SIZE] != RAW_TAIL
    {
        return None;
    }
    let source = if kind == FrameKind::Oi {
        crate::decode::Source::Oi
    } else {
        crate::decode::Source::Rc
    };
    let opts = crate::decode::DecodeOptions {
        seq,
        rx_time_ns,
        battery_scale: DEFAULT_BATTERY_SCALE,
    };
    let frame = crate::decode::decode_packet(&payload[n - PACKET_SIZE..], source, opts).ok()?;
    (frame.kind() == kind && frame.to_msgpack() == payload).then_some(frame)
}

/// What every frame of `kind` starts with, up to its `seq`: the map header, the kind, the
/// `seq` key; taken from the encoding of a frame of that kind.
fn fast_prefix(kind: FrameKind) -> &'static [u8] {
    static PREFIXES: std::sync::OnceLock<Vec<Vec<u8>>> = std::sync::OnceLock::new();
    let prefixes = PREFIXES.get_or_init(|| {
        [
            FrameKind::Oi,
            FrameKind::Legacy,
            FrameKind::Extended,
            FrameKind::Status,
        ]
        .iter()
        .map(|&k| {
            let mut raw = [0u8; PACKET_SIZE];
            raw[0] = 0xFF;
            raw[1] = 0xFF;
            // The type bits: extended and status set CTRL_A bit 4, status CTRL_C bit 7.
            if matches!(k, FrameKind::Extended | FrameKind::Status) {
                raw[crate::decode::CTRL_A_OFFSET] |= 0x10;
            }
            if k == FrameKind::Status {
                raw[crate::decode::CTRL_C_OFFSET] |= 0x80;
            }
            let source = if k == FrameKind::Oi {
                crate::decode::Source::Oi
            } else {
                crate::decode::Source::Rc
            };
            let sample = crate::decode::decode_packet(&raw, source, Default::default())
                .map(|f| f.to_msgpack())
                .unwrap_or_default();
            let end = sample
                .windows(4)
                .position(|w| w == b"\xa3seq")
                .map_or(0, |i| i + 4);
            sample[..end].to_vec()
        })
        .collect()
    });
    let i = match kind {
        FrameKind::Oi => 0,
        FrameKind::Legacy => 1,
        FrameKind::Extended => 2,
        FrameKind::Status => 3,
    };
    // An empty prefix (no sample could be made) would accept anything: refuse instead.
    Some(prefixes[i].as_slice())
        .filter(|p| !p.is_empty())
        .unwrap_or(b"\xff")
}

/// A msgpack unsigned integer at the start of `bytes`: (value, what follows).
fn read_uint(bytes: &[u8]) -> Option<(u64, &[u8])> {
    let (&first, rest) = bytes.split_first()?;
    let width = match first {
        0x00..=0x7f => return Some((u64::from(first), rest)),
        0xcc => 1,
        0xcd => 2,
        0xce => 4,
        0xcf => 8,
        _ => return None,
    };
    let (value, rest) = (rest.get(..width)?, &rest[width..]);
    Some((value.iter().fold(0u64, |v, b| v << 8 | u64::from(*b)), rest))
}

/// The volts-per-count a status frame's gateway used, recovered from the frame: both
/// batteries on one finite scale in (0, MAX_BATTERY_SCALE] within rounding, 0 V for a raw 0.
/// Clients do not know the gateway's `--battery-scale`; this is how the volts are checked.
pub fn battery_scale(s: &StatusFrame) -> Result<f64, Error> {
    let mut scale = 0.0f64;
    for (raw, volts, field) in [
        (
            s.main_battery_raw,
            s.main_battery_volts,
            "main_battery_volts",
        ),
        (
            s.backup_battery_raw,
            s.backup_battery_volts,
            "backup_battery_volts",
        ),
    ] {
        let bad = |value: String| Error::Invalid {
            what: "status",
            field,
            value,
        };
        if !volts.is_finite() {
            return Err(bad(volts.to_string()));
        }
        if raw == 0 {
            if volts != 0.0 {
                return Err(bad(format!("{volts} V for 0 counts")));
            }
            continue;
        }
        let k = volts / f64::from(raw);
        if !(k > 0.0 && k <= MAX_BATTERY_SCALE) {
            return Err(bad(format!(
                "{volts} V for {raw} counts, not 0-{MAX_BATTERY_SCALE} V a count"
            )));
        }
        if scale != 0.0 && (k - scale).abs() > 1e-9 * k.max(scale) {
            return Err(bad(
                "main and backup battery volts use different scales".into()
            ));
        }
        if scale == 0.0 {
            scale = k;
        }
    }
    Ok(if scale == 0.0 {
        DEFAULT_BATTERY_SCALE
    } else {
        scale
    })
}

fn check_extra(extra: &IndexMap<String, rmpv::Value>) -> Result<(), Error> {
    let bad = |value: String| Error::Invalid {
        what: "health",
        field: "extra",
        value,
    };
    if extra.len() > MAX_EXTRA_ITEMS {
        return Err(bad(format!("{} entries", extra.len())));
    }
    for (k, v) in extra {
        let ok = k.chars().count() <= 64
            && match v {
                rmpv::Value::Nil | rmpv::Value::Boolean(_) => true,
                rmpv::Value::Integer(i) => i.as_i64().is_some(),
                rmpv::Value::F32(f) => f.is_finite(),
                rmpv::Value::F64(f) => f.is_finite(),
                rmpv::Value::String(s) => s
                    .as_str()
                    .is_some_and(|t| t.chars().count() <= MAX_EXTRA_TEXT),
                _ => false,
            };
        if !ok {
            return Err(bad(format!("{k:?} holds {v}")));
        }
    }
    Ok(())
}

fn check_health(h: &Health) -> Result<(), Error> {
    let bad = |field, value| Error::Invalid {
        what: "health",
        field,
        value,
    };
    if !(-1..=4095).contains(&h.team) {
        return Err(bad("team", h.team.to_string()));
    }
    if let Some(t) = h.teams_seen.iter().find(|t| **t > 4095) {
        return Err(bad("teams_seen", t.to_string()));
    }
    if !h.uptime_s.is_finite() {
        return Err(bad("uptime_s", h.uptime_s.to_string()));
    }
    for (field, rates) in [
        ("rates_hz", &h.rates_hz),
        ("expected_rates_hz", &h.expected_rates_hz),
    ] {
        for (k, v) in rates {
            if FrameKind::parse(k).is_none() || !v.is_finite() {
                return Err(bad(field, format!("{k:?}: {v}")));
            }
        }
    }
    check_extra(&h.extra)
}

fn check_raw_packet(r: &RawPacket) -> Result<(), Error> {
    let bad = |field, value| Error::Invalid {
        what: "raw",
        field,
        value,
    };
    if r.frame != "undefined" && FrameKind::parse(&r.frame).is_none() {
        return Err(bad("frame", r.frame.clone()));
    }
    if r.team > 4095 {
        return Err(bad("team", r.team.to_string()));
    }
    if r.raw.len() != crate::decode::PACKET_SIZE {
        return Err(bad("raw", format!("{} bytes", r.raw.len())));
    }
    if r.raw[0] != 0xFF || r.raw[1] != 0xFF {
        return Err(bad("raw", "no ff ff marker".into()));
    }
    let disagrees = |field: &str, found: String, raw_says: String| Error::DisagreesWithRaw {
        what: "raw",
        field: field.into(),
        found,
        raw_says,
    };
    let team = u16::from(r.raw[crate::decode::CTRL_A_OFFSET] & 0x0F) << 8
        | u16::from(r.raw[crate::decode::CTRL_B_OFFSET]);
    if r.team != team {
        return Err(disagrees("team", r.team.to_string(), team.to_string()));
    }
    let said = crate::decode::frame_type(&r.raw).map_or("undefined", FrameKind::as_str);
    if r.frame != "oi" && r.frame != said {
        return Err(disagrees("frame", r.frame.clone(), said.into()));
    }
    Ok(())
}

impl Message {
    /// Decode a payload published under a key of `kind`, checked as if the network lied:
    /// bounded size, finite floats, fields that agree with `raw`.
    pub fn from_msgpack(payload: &[u8], kind: Kind) -> Result<Message, Error> {
        let max = match kind {
            Kind::Frame(_) => MAX_FRAME_PAYLOAD,
            Kind::Raw => MAX_RAW_PAYLOAD,
            Kind::Health => MAX_HEALTH_PAYLOAD,
        };
        if payload.len() > max {
            return Err(Error::TooLarge {
                what: kind.as_str(),
                len: payload.len(),
                max,
            });
        }
        Ok(match kind {
            Kind::Frame(k) => Message::Frame(Frame::from_msgpack_as(payload, k)?),
            Kind::Raw => {
                let r: RawPacket = decode(payload, "raw")?;
                check_raw_packet(&r)?;
                Message::Raw(r)
            }
            Kind::Health => {
                let h: Health = decode(payload, "health")?;
                check_health(&h)?;
                Message::Health(Box::new(h))
            }
        })
    }

    /// `from_msgpack`, and the message must belong to its key: a frame or raw packet to the
    /// key's `team`, a health message to the key's gateway `name`.
    pub fn from_msgpack_for_key(
        payload: &[u8],
        kind: Kind,
        team: Option<u16>,
        name: Option<&str>,
    ) -> Result<Message, Error> {
        let msg = Self::from_msgpack(payload, kind)?;
        let what = kind.as_str();
        let found_team = match &msg {
            Message::Frame(f) => Some(f.team()),
            Message::Raw(r) => Some(r.team),
            Message::Health(_) => None,
        };
        if let (Some(want), Some(found)) = (team, found_team) {
            if want != found {
                return Err(Error::KeyMismatch {
                    what,
                    field: "team",
                    found: found.to_string(),
                    key: format!("team {want}"),
                });
            }
        }
        if let (Some(want), Message::Health(h)) = (name, &msg) {
            if h.name != want {
                return Err(Error::KeyMismatch {
                    what,
                    field: "name",
                    found: format!("{:?}", h.name),
                    key: format!("gateway {want:?}"),
                });
            }
        }
        Ok(msg)
    }

    pub fn to_msgpack(&self) -> Vec<u8> {
        match self {
            Message::Frame(f) => f.to_msgpack(),
            Message::Raw(r) => encode(r),
            Message::Health(h) => encode(h),
        }
    }

    pub fn to_json(&self) -> serde_json::Value {
        match self {
            Message::Frame(f) => f.to_json(),
            Message::Raw(r) => json_with_hex_raw(r),
            Message::Health(h) => serde_json::to_value(h).unwrap_or(serde_json::Value::Null),
        }
    }

    pub fn kind(&self) -> Kind {
        match self {
            Message::Frame(f) => Kind::Frame(f.kind()),
            Message::Raw(_) => Kind::Raw,
            Message::Health(_) => Kind::Health,
        }
    }
}

fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Serializing these plain structs into a Vec cannot fail.
    rmp_serde::to_vec_named(value).expect("msgpack encoding of a message")
}

/// How deep a payload may nest before it is refused (messages need 3; maps of `extra` 4).
const MAX_DEPTH: usize = 16;

/// Deserialize, naming in the error the field at fault (`leds.switch3`, `rates_hz.oi`), or
/// saying the payload is not msgpack or not a map when no field is.
fn decode<T: serde::de::DeserializeOwned>(payload: &[u8], what: &'static str) -> Result<T, Error> {
    use rmp_serde::decode::Error as E;
    // Every message is a msgpack map (fixmap, map16 or map32): structs must not be read from
    // arrays, which serde would otherwise accept.
    match payload.first() {
        None => {
            return Err(Error::Msgpack {
                what,
                reason: "not msgpack: empty payload".into(),
            })
        }
        Some(0x80..=0x8f | 0xde | 0xdf) => {}
        Some(0xc1) => {
            return Err(Error::Msgpack {
                what,
                reason: "not msgpack: 0xc1 is no msgpack marker".into(),
            })
        }
        Some(marker) => {
            return Err(Error::Msgpack {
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
        Error::Msgpack { what, reason }
    })
}

fn json_with_hex_raw<T: Serialize>(value: &T) -> serde_json::Value {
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
pub fn message_from_json(value: &serde_json::Value, kind: Kind) -> Result<Message, Error> {
    let mut v = value.clone();
    if let Some(obj) = v.as_object_mut() {
        if let Some(serde_json::Value::String(hex)) = obj.get("raw") {
            let bytes = crate::decode::hex_to_bytes(hex).ok_or_else(|| Error::Json {
                reason: format!("raw is not hex: {hex:?}"),
            })?;
            obj.insert(
                "raw".into(),
                serde_json::Value::Array(bytes.into_iter().map(Into::into).collect()),
            );
        }
    }
    let err = |e: serde_json::Error| Error::Json {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::{decode_packet, DecodeOptions, Source};

    /// Frames of every kind from random packets, and every one of them with a byte changed:
    /// the fast check accepts exactly the gateway's encoding and returns what the long way
    /// returns; anything it refuses is left to the long way.
    #[test]
    fn the_fast_check_agrees_with_the_long_way() {
        let mut seed = 7u64;
        let mut next = move |m: u64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % m
        };
        let mut fast = 0;
        for i in 0..3000 {
            let mut raw: Vec<u8> = (0..PACKET_SIZE).map(|_| next(256) as u8).collect();
            raw[0] = 0xFF;
            raw[1] = 0xFF;
            let source = if i % 4 == 0 { Source::Oi } else { Source::Rc };
            let opts = DecodeOptions {
                seq: [0, 1, 200, 70_000, 1 << 40][i % 5],
                rx_time_ns: next(1 << 62),
                ..Default::default()
            };
            let Ok(frame) = decode_packet(&raw, source, opts) else {
                continue;
            };
            let kind = frame.kind();
            let payload = frame.to_msgpack();
            assert_eq!(
                as_the_gateway_sent_it(&payload, kind).as_ref(),
                Some(&frame)
            );
            assert_eq!(
                Frame::from_msgpack_checked(&payload, kind).as_ref(),
                Ok(&frame)
            );
            fast += 1;
            let mut changed = payload.clone();
            let at = next(changed.len() as u64) as usize;
            changed[at] ^= 1 << next(8);
            if let Some(f) = as_the_gateway_sent_it(&changed, kind) {
                assert_eq!(Frame::from_msgpack_checked(&changed, kind), Ok(f));
            }
            for other in [
                FrameKind::Oi,
                FrameKind::Legacy,
                FrameKind::Extended,
                FrameKind::Status,
            ] {
                if other != kind {
                    assert!(as_the_gateway_sent_it(&payload, other).is_none());
                }
            }
        }
        assert!(fast > 2000);
    }
}
