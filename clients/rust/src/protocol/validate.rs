//! Checking a received message as if the network lied: bounded payload sizes, the `frame` and
//! `kind` a key promises, ranges the schemas set, finite floats, and every field equal to what
//! decoding the message's own `raw` gives. A payload exactly as the gateway encodes it takes a
//! fast path (decode its packet, encode again, compare bytes); anything else goes field by
//! field and the error names the field at fault. It sits above the types and the packet
//! decoder, which know nothing of it.
//!
//! Python twin: `clients/python/ifi_client/protocol/validate.py`.

use indexmap::IndexMap;
use serde::Deserialize;

use crate::protocol::layout::{
    team_of, Source, CTRL_A_OFFSET, CTRL_C_OFFSET, DEFAULT_BATTERY_SCALE, PACKET_SIZE,
};
use crate::protocol::messages::{
    decode, for_each_frame, Frame, FrameKind, Health, Kind, Message, MessageError, PacketKind,
    RawPacket, ReplayState, StatusFrame,
};
use crate::protocol::packet::{decode_packet, frame_kind, DecodeOptions};

/// Volts per battery count a status frame may use: above this a byte reads over 255 V.
pub const MAX_BATTERY_SCALE: f64 = 1.0;

/// The largest payload of a frame, a raw packet and a health message. The gateway's are far
/// smaller; anything bigger is padding or an attack, refused before it is decoded.
pub const MAX_FRAME_PAYLOAD: usize = 2048;
/// The largest raw-packet payload accepted.
pub const MAX_RAW_PAYLOAD: usize = 256;
/// The largest health payload accepted.
pub const MAX_HEALTH_PAYLOAD: usize = 16384;

/// Bounds on health's `extra`: a few scalars a page or a terminal can show.
pub const MAX_EXTRA_ITEMS: usize = 32;
/// The longest string in health's `extra`, in characters.
pub const MAX_EXTRA_TEXT: usize = 1024;

impl Frame {
    /// Decode a frame of any kind from msgpack, checking the `frame` field.
    pub fn from_msgpack(payload: &[u8]) -> Result<Frame, MessageError> {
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
        let kind = FrameKind::parse(&head.frame).ok_or_else(|| MessageError::UnknownKind {
            kind: head.frame.clone(),
        })?;
        Frame::from_msgpack_as(payload, kind)
    }

    /// Decode a frame that must be of `kind`, and that must be exactly what a gateway would
    /// have sent (see [`Frame::check_raw`]).
    pub fn from_msgpack_as(payload: &[u8], kind: FrameKind) -> Result<Frame, MessageError> {
        match as_the_gateway_sent_it(payload, kind) {
            Some(frame) => Ok(frame),
            None => Self::from_msgpack_checked(payload, kind),
        }
    }

    /// The field-by-field path of [`Frame::from_msgpack_as`], which names what is wrong.
    fn from_msgpack_checked(payload: &[u8], kind: FrameKind) -> Result<Frame, MessageError> {
        if payload.len() > MAX_FRAME_PAYLOAD {
            return Err(MessageError::TooLarge {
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
            None => return Err(MessageError::UnknownKind { kind: head.frame }),
            Some(found) if found != kind => {
                return Err(MessageError::KindMismatch {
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
    pub fn check_raw(&self) -> Result<(), MessageError> {
        let kind = self.kind();
        let what = kind.as_str();
        let raw = self.raw();
        if raw.len() < 2 || raw[0] != 0xFF || raw[1] != 0xFF {
            return Err(MessageError::Invalid {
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
            Source::Oi
        } else {
            Source::Rc
        };
        let opts = DecodeOptions {
            seq: self.seq(),
            rx_time_ns: for_each_frame!(self, f => f.rx_time_ns),
            battery_scale: scale,
        };
        let mut want = decode_packet(raw, source, opts).map_err(|e| MessageError::Invalid {
            what,
            field: "raw",
            value: e.to_string(),
        })?;
        if want.kind() != kind {
            return Err(MessageError::DisagreesWithRaw {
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
        Err(MessageError::DisagreesWithRaw {
            what,
            found: found.get(&field).map(|v| v.to_string()).unwrap_or_default(),
            raw_says: says.get(&field).map(|v| v.to_string()).unwrap_or_default(),
            field,
        })
    }

    /// The checks the schemas make beyond types: ranges, lengths, derived fields.
    pub fn validate(&self) -> Result<(), MessageError> {
        let what = self.kind().as_str();
        let bad = |field: &'static str, value: String| MessageError::Invalid { what, field, value };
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

    fn decode_unchecked(payload: &[u8], kind: FrameKind) -> Result<Frame, MessageError> {
        let frame = match kind {
            FrameKind::Oi => Frame::Oi(decode(payload, "oi")?),
            FrameKind::Legacy => Frame::Legacy(decode(payload, "legacy")?),
            FrameKind::Extended => Frame::Extended(decode(payload, "extended")?),
            FrameKind::Status => Frame::Status(decode(payload, "status")?),
        };
        if frame.kind() != kind {
            return Err(MessageError::KindMismatch {
                expected: kind.as_str(),
                found: frame.kind().as_str(),
            });
        }
        Ok(frame)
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
        Source::Oi
    } else {
        Source::Rc
    };
    let opts = DecodeOptions {
        seq,
        rx_time_ns,
        battery_scale: DEFAULT_BATTERY_SCALE,
    };
    let frame = decode_packet(&payload[n - PACKET_SIZE..], source, opts).ok()?;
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
                raw[CTRL_A_OFFSET] |= 0x10;
            }
            if k == FrameKind::Status {
                raw[CTRL_C_OFFSET] |= 0x80;
            }
            let source = if k == FrameKind::Oi {
                Source::Oi
            } else {
                Source::Rc
            };
            let sample = decode_packet(&raw, source, Default::default())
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
pub fn battery_scale(s: &StatusFrame) -> Result<f64, MessageError> {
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
        let bad = |value: String| MessageError::Invalid {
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

fn check_extra(extra: &IndexMap<String, rmpv::Value>) -> Result<(), MessageError> {
    let bad = |value: String| MessageError::Invalid {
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

fn check_health(h: &Health) -> Result<(), MessageError> {
    let bad = |field, value| MessageError::Invalid {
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
    if let Some(r) = &h.replay {
        check_replay(r)?;
    }
    check_extra(&h.extra)
}

fn check_replay(r: &ReplayState) -> Result<(), MessageError> {
    let bad = |field, value| MessageError::Invalid {
        what: "health",
        field,
        value,
    };
    if !["playing", "paused", "ended"].contains(&r.state.as_str()) {
        return Err(bad("replay.state", format!("{:?}", r.state)));
    }
    if r.position > r.length {
        return Err(bad("replay.position", r.position.to_string()));
    }
    for (field, v) in [
        ("replay.offset_s", r.offset_s),
        ("replay.duration_s", r.duration_s),
        ("replay.speed", r.speed),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(bad(field, v.to_string()));
        }
    }
    Ok(())
}

fn check_raw_packet(r: &RawPacket) -> Result<(), MessageError> {
    let bad = |field, value| MessageError::Invalid {
        what: "raw",
        field,
        value,
    };
    if r.team > 4095 {
        return Err(bad("team", r.team.to_string()));
    }
    if r.raw.len() != PACKET_SIZE {
        return Err(bad("raw", format!("{} bytes", r.raw.len())));
    }
    if r.raw[0] != 0xFF || r.raw[1] != 0xFF {
        return Err(bad("raw", "no ff ff marker".into()));
    }
    let disagrees = |field: &str, found: String, raw_says: String| MessageError::DisagreesWithRaw {
        what: "raw",
        field: field.into(),
        found,
        raw_says,
    };
    let team = team_of(&r.raw, 0);
    if r.team != team {
        return Err(disagrees("team", r.team.to_string(), team.to_string()));
    }
    let said = frame_kind(&r.raw).map_or(PacketKind::Undefined, PacketKind::from);
    if r.frame != PacketKind::Oi && r.frame != said {
        return Err(disagrees("frame", r.frame.to_string(), said.to_string()));
    }
    Ok(())
}

impl Message {
    /// Decode a payload published under a key of `kind`, checked as if the network lied:
    /// bounded size, finite floats, fields that agree with `raw`.
    pub fn from_msgpack(payload: &[u8], kind: Kind) -> Result<Message, MessageError> {
        let max = match kind {
            Kind::Frame(_) => MAX_FRAME_PAYLOAD,
            Kind::Raw => MAX_RAW_PAYLOAD,
            Kind::Health => MAX_HEALTH_PAYLOAD,
        };
        if payload.len() > max {
            return Err(MessageError::TooLarge {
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
    ) -> Result<Message, MessageError> {
        let msg = Self::from_msgpack(payload, kind)?;
        let what = kind.as_str();
        let found_team = match &msg {
            Message::Frame(f) => Some(f.team()),
            Message::Raw(r) => Some(r.team),
            Message::Health(_) => None,
        };
        if let (Some(want), Some(found)) = (team, found_team) {
            if want != found {
                return Err(MessageError::KeyMismatch {
                    what,
                    field: "team",
                    found: found.to_string(),
                    key: format!("team {want}"),
                });
            }
        }
        if let (Some(want), Message::Health(h)) = (name, &msg) {
            if h.name != want {
                return Err(MessageError::KeyMismatch {
                    what,
                    field: "name",
                    found: format!("{:?}", h.name),
                    key: format!("gateway {want:?}"),
                });
            }
        }
        Ok(msg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::packet::{decode_packet, DecodeOptions};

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
