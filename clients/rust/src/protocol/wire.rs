//! A decoded packet's wire forms, as the gateway publishes them: the frame's msgpack on
//! `<prefix>/<team>/<kind>` and the raw packet's on `<prefix>/<team>/raw`, both maps with the
//! field names in the canonical order the message types declare (`rmp_serde::to_vec_named`:
//! integers in their smallest form, floats as float64, `raw` as bin), byte for byte what the
//! Python gateway writes; health's too. The vectors in `schemas/vectors/` hold both languages
//! to the same bytes. Messages know nothing of this module: it sits above them and the packet
//! decoder, and [`crate::protocol::validate`] (which re-encodes to check) above it.
//!
//! Python twin: `clients/python/ifi_client/protocol/wire.py` (which also writes the JSON and
//! CSV lines of `decode`; here a message's JSON form is its `to_json`).

use serde::Serialize;

use crate::protocol::messages::{for_each_frame, Frame, Health, Message, RawPacket};

/// The two payloads the gateway publishes for one packet: its frame and its raw packet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// The frame's msgpack, for `<prefix>/<team>/<kind>`.
    pub frame: Vec<u8>,
    /// The raw packet's msgpack, for `<prefix>/<team>/raw`.
    pub raw: Vec<u8>,
}

fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Serializing these plain structs into a Vec cannot fail.
    rmp_serde::to_vec_named(value).expect("msgpack encoding of a message")
}

/// A frame's msgpack, as the gateway publishes it.
pub fn encode_frame(frame: &Frame) -> Vec<u8> {
    for_each_frame!(frame, f => encode(f))
}

/// A raw packet's msgpack, as the gateway publishes it.
pub fn encode_raw(raw: &RawPacket) -> Vec<u8> {
    encode(raw)
}

/// A health message's msgpack, as the gateway publishes it.
pub fn encode_health(health: &Health) -> Vec<u8> {
    encode(health)
}

/// A decoded packet's frame and raw packet, as the gateway publishes the pair.
pub fn encode_packet(frame: &Frame) -> Packet {
    Packet {
        frame: encode_frame(frame),
        raw: encode_raw(&RawPacket::from_frame(frame)),
    }
}

impl Frame {
    /// The canonical msgpack encoding (a map with string keys): [`encode_frame`].
    pub fn to_msgpack(&self) -> Vec<u8> {
        encode_frame(self)
    }
}

impl Message {
    /// The canonical msgpack encoding (a map with string keys), as the gateway publishes it.
    pub fn to_msgpack(&self) -> Vec<u8> {
        match self {
            Message::Frame(f) => encode_frame(f),
            Message::Raw(r) => encode_raw(r),
            Message::Health(h) => encode_health(h),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::layout::Source;
    use crate::protocol::messages::hex_to_bytes;
    use crate::protocol::packet::{decode_packet, DecodeOptions};

    fn cases(name: &str) -> Option<Vec<serde_json::Value>> {
        let path = crate::repo_data(&format!("schemas/vectors/{name}.json"))?;
        let text = std::fs::read_to_string(path).expect("a vector file");
        let doc: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        Some(doc["cases"].as_array().expect("cases").clone())
    }

    fn hex(v: &serde_json::Value) -> Vec<u8> {
        hex_to_bytes(v.as_str().expect("hex")).expect("hex")
    }

    /// Every frame vector's packet, decoded and encoded: the frame's msgpack is the vector's,
    /// byte for byte, and the raw packet beside it is what `raw.json` holds for that packet.
    #[test]
    fn a_decoded_packet_encodes_to_the_vectors_bytes() {
        let Some(raws) = cases("raw") else { return };
        let mut checked = 0;
        let mut raw_checked = 0;
        for kind in ["oi", "legacy", "extended", "status"] {
            let source = if kind == "oi" { Source::Oi } else { Source::Rc };
            for case in cases(kind).expect("frame vectors") {
                let opts = DecodeOptions::default()
                    .seq(case["seq"].as_u64().expect("seq"))
                    .rx_time_ns(case["rx_time_ns"].as_u64().expect("rx_time_ns"));
                let frame = decode_packet(&hex(&case["raw"]), source, opts).expect("a frame");
                let packet = encode_packet(&frame);
                assert_eq!(packet.frame, hex(&case["msgpack"]), "{}", case["name"]);
                for r in &raws {
                    let m = &r["message"];
                    if m["raw"] == case["raw"] && m["seq"] == case["seq"] {
                        assert_eq!(packet.raw, hex(&r["msgpack"]), "{}", r["name"]);
                        raw_checked += 1;
                    }
                }
                checked += 1;
            }
        }
        assert!(checked > 20, "{checked} frame vectors");
        assert!(raw_checked >= 1, "a raw vector beside a frame vector");
    }

    /// Every raw and health vector: its message encodes to its bytes.
    #[test]
    fn raw_packets_and_health_encode_to_the_vectors_bytes() {
        for (name, kind) in [
            ("raw", crate::protocol::messages::Kind::Raw),
            ("health", crate::protocol::messages::Kind::Health),
        ] {
            let Some(cases) = cases(name) else { return };
            for case in cases {
                let msg = crate::protocol::messages::message_from_json(&case["message"], kind)
                    .expect("a message");
                assert_eq!(msg.to_msgpack(), hex(&case["msgpack"]), "{}", case["name"]);
            }
        }
    }
}
