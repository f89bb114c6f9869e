//! Throughput of the Rust side: msgpack -> typed message, and raw packet -> typed frame,
//! in messages a second, each with its ratio to a baseline in the same run (copying the same
//! bytes into a new Vec, the least a decoder does).
//!
//!     cargo run --release --example bench [-- N]

use std::hint::black_box;
use std::time::Instant;

use ifi_client::{decode_packet, DecodeOptions, Frame, Source};

fn packets(n: usize) -> Vec<Vec<u8>> {
    // A deterministic mix of the three RC frames, varied data bytes.
    (0..n)
        .map(|i| {
            let mut p = vec![0u8; 26];
            for (j, b) in p.iter_mut().enumerate() {
                *b = (i * 31 + j * 17) as u8;
            }
            p[0] = 0xFF;
            p[1] = 0xFF;
            let (a, c) = [(0x10u8, 0x80u8), (0x10, 0x00), (0x00, 0x00)][i % 3];
            p[7] = a | 0x04;
            p[9] = 0xD2;
            p[11] = c | 0x07;
            p[13] = i as u8;
            p
        })
        .collect()
}

fn rate<F: FnMut() -> usize>(mut f: F) -> f64 {
    let mut best = 0.0f64;
    for _ in 0..5 {
        let t = Instant::now();
        let n = f();
        best = best.max(n as f64 / t.elapsed().as_secs_f64());
    }
    best
}

fn main() -> std::process::ExitCode {
    let n: usize = match std::env::args().nth(1) {
        None => 200_000,
        Some(a) if a == "-h" || a == "--help" => {
            println!("usage: bench [N]\n\nMessages a second decoded from msgpack and from raw packets, over N packets (default 200000), each with its ratio to copying the bytes.");
            return std::process::ExitCode::SUCCESS;
        }
        Some(a) => match a.parse() {
            Ok(n) if n > 0 => n,
            _ => {
                eprintln!("bench: error: N must be a whole number above 0, not {a:?}");
                return std::process::ExitCode::from(2);
            }
        },
    };
    let raws = packets(n);
    let payloads: Vec<Vec<u8>> = raws
        .iter()
        .map(|r| {
            decode_packet(r, Source::Rc, DecodeOptions::default())
                .unwrap()
                .to_msgpack()
        })
        .collect();
    let copy_raw = rate(|| {
        raws.iter()
            .filter(|r| !black_box((*r).clone()).is_empty())
            .count()
    });
    let copy_mp = rate(|| {
        payloads
            .iter()
            .filter(|p| !black_box((*p).clone()).is_empty())
            .count()
    });
    let dec_raw = rate(|| {
        raws.iter()
            .filter(|r| black_box(decode_packet(r, Source::Rc, DecodeOptions::default())).is_ok())
            .count()
    });
    let dec_mp = rate(|| {
        payloads
            .iter()
            .filter(|p| black_box(Frame::from_msgpack(p)).is_ok())
            .count()
    });
    println!("{n} messages per round, best of 5");
    println!("raw -> frame    : {dec_raw:12.0} msg/s  ratio {:.3} of copying the 26 bytes ({copy_raw:.0}/s)", dec_raw / copy_raw);
    println!("msgpack -> typed: {dec_mp:12.0} msg/s  ratio {:.3} of copying the payload ({copy_mp:.0}/s)", dec_mp / copy_mp);
    std::process::ExitCode::SUCCESS
}
