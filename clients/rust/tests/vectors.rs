//! Every vector in `schemas/vectors`, the contract shared with the Python gateway: msgpack
//! decodes to the expected typed value and re-encodes byte-identical, raw packets decode to
//! the expected frame, and invalid payloads are refused.

use std::path::PathBuf;

use ifi_client::decode::{bytes_to_hex, hex_to_bytes};
use ifi_client::messages::message_from_json;
use ifi_client::{decode_packet, DecodeOptions, Frame, FrameKind, Kind, Message, Source};
use serde_json::Value;

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../schemas/vectors")
}

fn cases(name: &str) -> Vec<Value> {
    let path = vectors_dir().join(format!("{name}.json"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("vector file {} missing: {e}", path.display()));
    let doc: Value = serde_json::from_str(&text).expect("vector file is JSON");
    let cases = doc["cases"].as_array().expect("cases").clone();
    assert!(!cases.is_empty(), "{name}: no cases");
    cases
}

fn hex(v: &Value) -> Vec<u8> {
    hex_to_bytes(v.as_str().expect("hex string")).expect("valid hex")
}

#[test]
fn vector_folder_exists_with_every_file() {
    let dir = vectors_dir();
    assert!(dir.is_dir(), "missing vector folder {}", dir.display());
    for name in [
        "oi", "legacy", "extended", "status", "raw", "health", "stream", "invalid",
    ] {
        assert!(
            dir.join(format!("{name}.json")).is_file(),
            "{name}.json missing"
        );
    }
}

#[test]
fn frame_vectors() {
    let mut n = 0;
    for file in ["oi", "legacy", "extended", "status"] {
        let kind = FrameKind::parse(file).unwrap();
        for case in cases(file) {
            let name = case["name"].as_str().unwrap();
            let payload = hex(&case["msgpack"]);
            // msgpack -> typed, equal to the JSON message
            let msg = Message::from_msgpack(&payload, Kind::Frame(kind))
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(msg.to_json(), case["message"], "{name}: decoded fields");
            let from_json = message_from_json(&case["message"], Kind::Frame(kind)).unwrap();
            assert_eq!(msg, from_json, "{name}: JSON form");
            // typed -> msgpack, byte-identical to the canonical encoding
            assert_eq!(
                bytes_to_hex(&msg.to_msgpack()),
                case["msgpack"].as_str().unwrap(),
                "{name}: re-encoding"
            );
            // raw packet -> the same typed frame
            let source = if case["source"] == "oi" {
                Source::Oi
            } else {
                Source::Rc
            };
            let opts = DecodeOptions {
                seq: case["seq"].as_u64().unwrap(),
                rx_time_ns: case["rx_time_ns"].as_u64().unwrap(),
                ..Default::default()
            };
            let frame = decode_packet(&hex(&case["raw"]), source, opts)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(Message::Frame(frame), msg, "{name}: packet decode");
            n += 1;
        }
    }
    assert!(n > 50, "only {n} frame vectors");
}

#[test]
fn raw_and_health_vectors() {
    for (file, kind) in [("raw", Kind::Raw), ("health", Kind::Health)] {
        for case in cases(file) {
            let name = case["name"].as_str().unwrap();
            let payload = hex(&case["msgpack"]);
            let msg =
                Message::from_msgpack(&payload, kind).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(msg.to_json(), case["message"], "{name}");
            assert_eq!(msg.to_msgpack(), payload, "{name}: re-encoding");
            assert_eq!(
                message_from_json(&case["message"], kind).unwrap(),
                msg,
                "{name}"
            );
        }
    }
}

#[test]
fn invalid_vectors_are_refused_with_a_reason() {
    for case in cases("invalid") {
        let name = case["name"].as_str().unwrap();
        let kind = Kind::parse(case["kind"].as_str().unwrap()).unwrap();
        let err = Message::from_msgpack(&hex(&case["msgpack"]), kind)
            .expect_err(&format!("{name}: accepted"));
        assert!(!err.to_string().is_empty());
    }
}

#[test]
fn stream_vector_frames_decode_as_packets() {
    // Every frame a stream vector expects is a whole packet this decoder turns into the same
    // kind (undefined ones are refused).
    for case in cases("stream") {
        let source = if case["detected"] == "oi" {
            Source::Oi
        } else {
            Source::Rc
        };
        for f in case["frames"].as_array().unwrap() {
            let raw = hex(&f["raw"]);
            let got = decode_packet(&raw, source, DecodeOptions::default());
            match f["frame"].as_str().unwrap() {
                "undefined" => assert!(got.is_err()),
                kind => assert_eq!(got.unwrap().kind().as_str(), kind),
            }
        }
    }
}

#[test]
fn packet_errors_carry_the_value() {
    let mut p = [0u8; 26];
    assert_eq!(
        decode_packet(&p[..25], Source::Rc, DecodeOptions::default())
            .unwrap_err()
            .to_string(),
        "a packet is 26 bytes, not 25"
    );
    p[0] = 0xFF;
    p[1] = 0x7F;
    assert!(matches!(
        decode_packet(&p, Source::Rc, DecodeOptions::default()),
        Err(ifi_client::PacketError::BadMarker {
            found: [0xFF, 0x7F]
        })
    ));
    p[1] = 0xFF;
    p[11] = 0x80;
    assert!(matches!(
        decode_packet(&p, Source::Rc, DecodeOptions::default()),
        Err(ifi_client::PacketError::UndefinedFrameType {
            ctrl_a: 0,
            ctrl_c: 0x80
        })
    ));
    let f = decode_packet(&p, Source::Oi, DecodeOptions::default()).unwrap();
    assert!(matches!(f, Frame::Oi(_)));
}
