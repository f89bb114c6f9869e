//! Throughput of the Rust side: msgpack -> typed message, and raw packet -> typed frame,
//! in messages a second, each with its ratio to a baseline in the same run (copying the same
//! bytes into a new Vec, the least a decoder does). Then hunting: the idle-OI capture whose
//! rival phases stay undecided, fed in 2-byte reads, in microseconds a packet beside the
//! simulated-style stream above (which locks) fed the same way.
//!
//!     cargo run --release --example bench [-- N]

use std::hint::black_box;
use std::time::Instant;

use ifi_client::{decode_packet, DecodeOptions, Frame, Mode, Source, StreamDecoder};

/// Best of 5: microseconds a packet to feed `data` to a fresh decoder in reads of `read`.
fn us_per_packet(data: &[u8], read: usize) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let mut d = StreamDecoder::new(Mode::Auto);
        let t = Instant::now();
        for (i, chunk) in data.chunks(read).enumerate() {
            black_box(d.receive_data(chunk, i as u64));
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    best / (data.len() / 26) as f64 * 1e6
}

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
    let capture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/captures/oi-idle-packet-number-constant-undecided.bin"
    );
    match std::fs::read(capture) {
        Ok(undecided) => {
            let locking: Vec<u8> = raws
                .iter()
                .take(undecided.len() / 26)
                .flatten()
                .copied()
                .collect();
            let (u, l) = (us_per_packet(&undecided, 2), us_per_packet(&locking, 2));
            println!("hunting, 2-byte reads: undecided rival phases {u:.1} us/packet, a stream that locks {l:.2} us/packet, ratio {:.1}x", u / l);
        }
        Err(e) => eprintln!("bench: {capture}: {e}; hunting not measured"),
    }
    std::process::ExitCode::SUCCESS
}
