//! Decode a raw capture with the Rust streaming decoder, in pieces of a given size:
//! prints one JSON line per frame (`frame`, `seq`, `raw` hex) and a last line of counters.
//!
//!     cargo run --example decode -- CAPTURE [auto|rc|oi] [CHUNK]

use std::io::Write;
use std::process::ExitCode;

use ifi_client::decode::bytes_to_hex;
use ifi_client::{Event, Mode, StreamDecoder};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("decode: error: usage: decode CAPTURE [auto|rc|oi] [CHUNK]");
        return ExitCode::from(2);
    };
    let mode = match args.get(1).map(String::as_str) {
        None | Some("auto") => Mode::Auto,
        Some("rc") => Mode::Rc,
        Some("oi") => Mode::Oi,
        Some(other) => {
            eprintln!("decode: error: unknown mode {other}");
            return ExitCode::from(2);
        }
    };
    let chunk: usize = args
        .get(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(4096)
        .max(1);
    let data = match std::fs::read(path) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("decode: error: {path}: {e}");
            return ExitCode::from(2);
        }
    };
    let mut d = StreamDecoder::new(mode);
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut events = Vec::new();
    for piece in data.chunks(chunk) {
        events.extend(d.receive_data(piece, 0));
    }
    events.extend(d.end_of_stream());
    for e in &events {
        let line = match e {
            Event::Frame(f) => serde_json::json!({
                "frame": f.kind().as_str(), "seq": f.seq(), "raw": bytes_to_hex(f.raw())}),
            Event::UndefinedFrame { seq, raw, .. } => serde_json::json!({
                "frame": "undefined", "seq": seq, "raw": bytes_to_hex(raw)}),
            _ => continue,
        };
        let _ = writeln!(out, "{line}");
    }
    let s = &d.stats;
    let _ = writeln!(
        out,
        "{}",
        serde_json::json!({"stats": {
            "bytes_in": s.bytes_in, "bytes_discarded": s.bytes_discarded,
            "bytes_shared": s.bytes_shared, "resyncs": s.resyncs,
            "candidates_rejected": s.candidates_rejected, "team_changes": s.team_changes,
            "locks": s.locks}})
    );
    ExitCode::SUCCESS
}
