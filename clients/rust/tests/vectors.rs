//! Every vector in `schemas/vectors`, the contract shared with the Python gateway: msgpack
//! decodes to the expected typed value and re-encodes byte-identical, raw packets decode to
//! the expected frame, and invalid payloads are refused.

use std::path::PathBuf;

use ifi_client::messages::message_from_json;
use ifi_client::{bytes_to_hex, hex_to_bytes};
use ifi_client::{
    decode_packet, DecodeOptions, Event, Frame, FrameKind, Kind, Message, Mode, Source,
    StreamDecoder,
};
use serde_json::Value;

mod common;

fn vectors_dir() -> PathBuf {
    common::repo_data("schemas/vectors").expect("checked by the test")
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
    need!("schemas/vectors");
    let dir = vectors_dir();
    assert!(dir.is_dir(), "missing vector folder {}", dir.display());
    for name in [
        "oi", "legacy", "extended", "status", "raw", "health", "stream", "invalid", "keys",
    ] {
        assert!(
            dir.join(format!("{name}.json")).is_file(),
            "{name}.json missing"
        );
    }
}

#[test]
fn frame_vectors() {
    need!("schemas/vectors");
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
            let opts = DecodeOptions::default()
                .seq(case["seq"].as_u64().unwrap())
                .rx_time_ns(case["rx_time_ns"].as_u64().unwrap());
            let frame = decode_packet(&hex(&case["raw"]), source, opts)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(Message::Frame(frame), msg, "{name}: packet decode");
            n += 1;
        }
    }
    assert!(n > 50, "only {n} frame vectors");
}

/// Health's fields that gateways before them do not send: read as None, written as nil.
const LATER_HEALTH_FIELDS: [&str; 2] = ["serial_low_latency", "latency_timer_ms"];

/// A health vector from a gateway that predates `LATER_HEALTH_FIELDS`, as this crate writes
/// it: the same map with those fields appended as nil.
fn with_later_health_fields(message: &Value, payload: &[u8]) -> (Value, Vec<u8>) {
    let mut message = message.clone();
    let rmpv::Value::Map(mut entries) = rmpv::decode::read_value(&mut &payload[..]).unwrap() else {
        panic!("health is a map")
    };
    for field in LATER_HEALTH_FIELDS {
        if message.get(field).is_none() {
            message[field] = Value::Null;
            entries.push((field.into(), rmpv::Value::Nil));
        }
    }
    let mut bytes = Vec::new();
    rmpv::encode::write_value(&mut bytes, &rmpv::Value::Map(entries)).unwrap();
    (message, bytes)
}

#[test]
fn raw_and_health_vectors() {
    need!("schemas/vectors");
    for (file, kind) in [("raw", Kind::Raw), ("health", Kind::Health)] {
        for case in cases(file) {
            let name = case["name"].as_str().unwrap();
            let payload = hex(&case["msgpack"]);
            let msg =
                Message::from_msgpack(&payload, kind).unwrap_or_else(|e| panic!("{name}: {e}"));
            let (message, encoded) = if kind == Kind::Health {
                with_later_health_fields(&case["message"], &payload)
            } else {
                (case["message"].clone(), payload.clone())
            };
            assert_eq!(msg.to_json(), message, "{name}");
            assert_eq!(msg.to_msgpack(), encoded, "{name}: re-encoding");
            assert_eq!(
                message_from_json(&case["message"], kind).unwrap(),
                msg,
                "{name}"
            );
        }
    }
}

#[test]
fn health_serial_fields_are_nil_when_unknown_and_read_back_when_known() {
    need!("schemas/vectors");
    let case = &cases("health")[0];
    let Message::Health(mut h) =
        Message::from_msgpack(&hex(&case["msgpack"]), Kind::Health).unwrap()
    else {
        panic!("not health")
    };
    for (low_latency, timer) in [(None, None), (Some(true), Some(1)), (Some(false), Some(16))] {
        h.serial_low_latency = low_latency;
        h.latency_timer_ms = timer;
        let payload = Message::Health(h.clone()).to_msgpack();
        let Message::Health(back) = Message::from_msgpack(&payload, Kind::Health).unwrap() else {
            panic!("not health")
        };
        assert_eq!(
            (back.serial_low_latency, back.latency_timer_ms),
            (low_latency, timer)
        );
        let doc: serde_json::Map<String, Value> = rmp_serde::from_slice(&payload).unwrap();
        let last: Vec<&String> = doc.keys().rev().take(3).collect();
        assert_eq!(
            last,
            ["replay", "latency_timer_ms", "serial_low_latency"],
            "appended last, before replay, which came later still"
        );
        assert_eq!(doc["serial_low_latency"], serde_json::json!(low_latency));
    }
}

#[test]
fn invalid_vectors_are_refused_with_a_reason() {
    need!("schemas/vectors");
    let mut unnamed = Vec::new();
    for case in cases("invalid") {
        let name = case["name"].as_str().unwrap();
        let kind = Kind::parse(case["kind"].as_str().unwrap()).unwrap();
        let team = case["team"].as_u64().map(|t| t as u16);
        let gateway = case["gateway"].as_str();
        let err = Message::from_msgpack_for_key(&hex(&case["msgpack"]), kind, team, gateway)
            .expect_err(&format!("{name}: accepted"));
        let fault = case["fault"].as_str().unwrap();
        if !err.to_string().contains(fault) {
            unnamed.push(format!("{name}: the error must name {fault:?}: {err}"));
        }
    }
    assert!(unnamed.is_empty(), "{}", unnamed.join("\n"));
}

fn run_stream(case: &Value, chunks: &[Vec<u8>]) -> (Vec<Value>, Vec<String>, StreamDecoder) {
    let mode = match case["source"].as_str().unwrap() {
        "rc" => Mode::Rc,
        "oi" => Mode::Oi,
        _ => Mode::Auto,
    };
    let confirm = case["confirm"].as_bool().unwrap_or(false);
    let mut d = StreamDecoder::new(mode).with_confirm(confirm);
    // The team and channel hints a vector was made with, as `decode --team` takes them.
    if let Some(team) = case["team"].as_u64() {
        d = d.with_team(team as u16);
    }
    if let Some(channel) = case["channel"].as_u64() {
        d = d.with_channel(channel as u8);
    }
    let mut events = Vec::new();
    for c in chunks {
        events.extend(d.receive_data(c, 0));
    }
    events.extend(d.end_of_stream());
    let mut frames = Vec::new();
    let mut names = Vec::new();
    for e in &events {
        match e {
            Event::Frame(f) => frames.push(serde_json::json!({
                "frame": f.kind().as_str(), "seq": f.seq(), "raw": bytes_to_hex(f.raw())})),
            Event::UndefinedFrame { seq, raw, .. } => {
                frames.push(serde_json::json!({
                    "frame": "undefined", "seq": seq, "raw": bytes_to_hex(raw)}));
                names.push(e.name().to_string());
            }
            Event::BytesDiscarded(_) => {}
            other => names.push(other.name().to_string()),
        }
    }
    (frames, names, d)
}

#[test]
fn stream_vectors_through_the_rust_stream_decoder() {
    need!("schemas/vectors");
    for case in cases("stream") {
        let name = case["name"].as_str().unwrap();
        let chunks: Vec<Vec<u8>> = case["chunks"].as_array().unwrap().iter().map(hex).collect();
        let (frames, names, d) = run_stream(&case, &chunks);
        assert_eq!(Value::Array(frames), case["frames"], "{name}: frames");
        let want: Vec<String> = case["events"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e.as_str().unwrap().to_string())
            .collect();
        assert_eq!(names, want, "{name}: events");
        let s = d.stats();
        let st = &case["stats"];
        assert_eq!(
            s.bytes_in,
            st["bytes_in"].as_u64().unwrap(),
            "{name}: bytes_in"
        );
        assert_eq!(
            s.bytes_discarded,
            st["bytes_discarded"].as_u64().unwrap(),
            "{name}: discarded"
        );
        assert_eq!(
            s.bytes_shared,
            st["bytes_shared"].as_u64().unwrap(),
            "{name}: shared"
        );
        assert_eq!(
            s.resyncs,
            st["resyncs"].as_u64().unwrap(),
            "{name}: resyncs"
        );
        assert_eq!(
            s.team_changes,
            st["team_changes"].as_u64().unwrap(),
            "{name}: team changes"
        );
        assert_eq!(
            [s.mode_changes, s.phases_undecided],
            [&st["mode_changes"], &st["phases_undecided"]].map(|v| v.as_u64().unwrap()),
            "{name}: mode changes, phases undecided"
        );
        let p = &st["packets"];
        assert_eq!(
            [s.oi, s.legacy, s.extended, s.status, s.undefined],
            ["oi", "legacy", "extended", "status", "undefined"].map(|k| p[k].as_u64().unwrap()),
            "{name}: packets"
        );
        let detected = match d.detected() {
            Some(Source::Rc) => "rc",
            Some(Source::Oi) => "oi",
            None => "",
        };
        assert_eq!(detected, case["detected"], "{name}: detected");
        // The same frames whatever the chunk size.
        let whole: Vec<u8> = chunks.concat();
        for size in (1..=60).chain([97, 255, 1024]) {
            let pieces: Vec<Vec<u8>> = whole.chunks(size).map(<[u8]>::to_vec).collect();
            let (f, _, _) = run_stream(&case, &pieces);
            assert_eq!(Value::Array(f), case["frames"], "{name}: chunk size {size}");
        }
    }
}

#[test]
fn stream_vector_frames_decode_as_packets() {
    need!("schemas/vectors");
    // Every frame a stream vector expects is a whole packet this decoder turns into the same
    // kind (undefined ones are refused).
    for case in cases("stream") {
        for f in case["frames"].as_array().unwrap() {
            // A stream whose jumper moved holds both layouts.
            let source = if f["frame"] == "oi" {
                Source::Oi
            } else {
                Source::Rc
            };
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

#[test]
fn key_vectors() {
    need!("schemas/vectors");
    use ifi_client::keys::{frame_key, health_key, map_key, parse_key, token_key, ParsedKey};
    for case in cases("keys") {
        let name = case["name"].as_str().unwrap();
        let prefix = case["prefix"].as_str().unwrap();
        let key = case["key"].as_str().unwrap();
        if let Some(build) = case.get("build") {
            let built = match build["what"].as_str().unwrap() {
                "frame" => {
                    let team = build["team"].as_u64().map(|t| t as u16);
                    frame_key(prefix, build["kind"].as_str().unwrap(), team).unwrap()
                }
                "health" => health_key(prefix, build["name"].as_str().unwrap()),
                "map" => map_key(prefix, build["team"].as_u64().map(|t| t as u16)).unwrap(),
                _ => token_key(prefix, build["name"].as_str().unwrap()),
            };
            assert_eq!(built, key, "{name}: built key");
        }
        let parsed = parse_key(prefix, key);
        let want = &case["parsed"];
        let expected = if want.is_null() {
            None
        } else if want.get("kind").and_then(Value::as_str) == Some("map") {
            Some(ParsedKey::Map {
                team: want["team"].as_u64().unwrap() as u16,
            })
        } else if let Some(kind) = want.get("kind") {
            Some(ParsedKey::Frame {
                team: want["team"].as_u64().unwrap() as u16,
                kind: Kind::parse(kind.as_str().unwrap()).unwrap(),
            })
        } else {
            Some(ParsedKey::Gateway {
                name: want["gateway"].as_str().unwrap().to_string(),
                health: want["health"].as_bool().unwrap(),
            })
        };
        assert_eq!(parsed, expected, "{name}: parsed");
    }
}

#[test]
fn health_from_a_gateway_without_recording_error_still_decodes() {
    need!("schemas/vectors");
    let case = &cases("health")[0];
    let mut v: serde_json::Map<String, Value> =
        serde_json::from_value(case["message"].clone()).unwrap();
    assert!(v.remove("recording_error").is_some());
    let older = rmp_serde::to_vec_named(&v).unwrap();
    match Message::from_msgpack(&older, Kind::Health).unwrap() {
        Message::Health(h) => assert_eq!(h.recording_error, ""),
        other => panic!("not health: {other:?}"),
    }
}

#[test]
fn a_payload_nested_as_deep_as_its_size_bound_allows_is_refused_not_a_stack_overflow() {
    // One byte a level (a one-element array in an array ...), just inside each size bound.
    for (kind, bound) in [
        (Kind::Health, 16_384),
        (Kind::Frame(FrameKind::Status), 2048),
        (Kind::Raw, 256),
    ] {
        let mut payload = vec![0x81, 0xa5];
        payload.extend_from_slice(b"extra");
        payload.extend_from_slice(&[0x81, 0xa1, b'a']); // {"extra": {"a": [[[...]]]}}
        payload.resize(bound - 1, 0x91);
        payload.push(0xc0);
        let err = Message::from_msgpack(&payload, kind).expect_err("refused");
        assert!(
            err.to_string().contains("depth") || err.to_string().contains("deep"),
            "{err}"
        );
    }
}
