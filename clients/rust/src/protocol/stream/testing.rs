//! Packets for the stream decoder's tests: the Python simulator's packets of each kind (team
//! 1234, channel 7) with their packet number set, the orders of frames the Python tests try,
//! and the byte accounting every test checks.

use crate::protocol::layout::{PACKET_NUMBER_OFFSET, PACKET_SIZE as P};
use crate::protocol::messages::Frame;

use super::{Event, StreamDecoder};

/// `Simulator(order=(kind,)).packet(0)` and `Simulator(source="oi").packet(0)`.
const LEGACY: &str = "ffffb4004a00b4044ad27f07bc0000c5f2d77f997fffff007f04";
const EXTENDED: &str = "ffffa5007f00001400d20007000000c500d70099000001000004";
const STATUS: &str = "ffff00000000201400d20087000000c5c9d79299000000000004";
const OI: &str = "ffff7f03ea04ff04ffd2f2077f00ffc5ffd77f7fffffea7fffff";
/// An OI at rest with every port unplugged and a constant packet number: every packet the
/// same, so several phases fit equally.
pub(super) const RESTING: &str = "ffffff03ff04ff04ffd2ff07ff00ffc5ffd7ffffffffffffffff";

/// The frame orders `tests/test_decoder.py` tries.
pub(super) const ORDERS: [&[&str]; 5] = [
    &["status", "extended", "legacy"],
    &["legacy", "extended", "legacy", "status"],
    &["legacy", "legacy", "extended", "status"],
    &["extended", "legacy", "legacy"],
    &[
        "legacy", "status", "legacy", "legacy", "extended", "status", "extended", "legacy",
    ],
];

pub(super) fn hex(s: &str) -> Vec<u8> {
    crate::protocol::messages::hex_to_bytes(s).expect("hex")
}

/// Packet `i` of `kind` (an RC frame kind, or "oi").
pub(super) fn packet(kind: &str, i: usize) -> Vec<u8> {
    let mut p = hex(match kind {
        "legacy" => LEGACY,
        "extended" => EXTENDED,
        "status" => STATUS,
        _ => OI,
    });
    p[PACKET_NUMBER_OFFSET] = i as u8;
    p
}

/// A small deterministic generator (the tests' streams need no more).
pub(super) struct Lcg(pub(super) u64);

impl Lcg {
    pub(super) fn below(&mut self, m: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as usize % m
    }
}

/// RC packets whose types follow `order`, repeating; with `irregular` (per cent), that share
/// of them after the first 12 replaced by a frame of another type.
pub(super) fn ordered(order: &[&str], count: usize, irregular: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = Lcg(seed);
    (0..count)
        .map(|i| {
            let mut kind = order[i % order.len()];
            if irregular > 0 && i >= 12 && rng.below(100) < irregular {
                let others: Vec<&str> = ["status", "extended", "legacy"]
                    .into_iter()
                    .filter(|k| *k != kind)
                    .collect();
                kind = others[rng.below(2)];
            }
            packet(kind, i)
        })
        .collect()
}

/// The frames among `events`.
pub(super) fn frames(events: &[Event]) -> Vec<&Frame> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Frame(f) => Some(f),
            _ => None,
        })
        .collect()
}

/// Every byte in is framed, held, discarded or pending; shared bytes counted twice.
pub(super) fn check_accounting(d: &StreamDecoder) {
    let s = d.stats();
    assert_eq!(
        s.bytes_in + s.bytes_shared,
        P as u64 * (s.packets_total() + d.held() as u64) + s.bytes_discarded + d.pending() as u64,
        "{s:?}"
    );
}

/// A stream of `count` packets of team 4095 on channel 63 (the FF phase's own numbers), OI
/// with ports 3 and 4 unplugged or RC's three frames in turn, numbered 0, 1, 2, ..., damaged
/// as the Python suite's `hard_recall` damages them (`FaultInjector`'s burst, lose and marker
/// at 3%, 2% and 1%): returns the bytes, the packets sent and those that went out intact.
pub(super) fn hard_damaged(oi: bool, count: usize, seed: u64) -> HardDamaged {
    use crate::protocol::layout::{
        CHECKSUM_A_OFFSET, CHECKSUM_B_OFFSET, CTRL_A_OFFSET, CTRL_B_OFFSET, CTRL_C_OFFSET,
        OI_PORT_OFFSETS,
    };
    let mut rng = Lcg(seed);
    let mut axes = [127usize; 8];
    let kinds = ["status", "extended", "legacy"];
    let mut out = HardDamaged::default();
    for i in 0..count {
        let mut p = packet(if oi { "oi" } else { kinds[i % 3] }, i);
        p[CTRL_A_OFFSET] = p[CTRL_A_OFFSET] & 0xF0 | 0x0F;
        p[CTRL_B_OFFSET] = 0xFF;
        p[CTRL_C_OFFSET] = p[CTRL_C_OFFSET] & 0xC0 | 0x3F;
        p[CHECKSUM_A_OFFSET] = rng.below(256) as u8;
        p[CHECKSUM_B_OFFSET] = rng.below(256) as u8;
        if oi {
            // Ports 1 and 2 move (0-254, as IFI's axes do); 3 and 4 read 255.
            for (a, &off) in axes.iter_mut().zip(OI_PORT_OFFSETS[..2].iter().flatten()) {
                *a = (*a + rng.below(9)).saturating_sub(4).min(254);
                p[off] = *a as u8;
            }
        }
        let mut sent = p.clone();
        let mut hurt = false;
        if rng.below(100) < 1 {
            sent[rng.below(2)] ^= 1 << rng.below(8);
            hurt = true;
        }
        if rng.below(100) < 2 {
            let k = 1 + rng.below(3);
            let at = 2 + rng.below(P - k - 1);
            sent.drain(at..at + k);
            hurt = true;
        }
        if rng.below(100) < 3 {
            for _ in 0..3 + rng.below(58) {
                let noise = if rng.below(10) < 8 {
                    0xFF
                } else {
                    rng.below(256)
                };
                out.bytes.push(noise as u8);
            }
        }
        out.bytes.extend_from_slice(&sent);
        if !hurt {
            out.intact.push(p.clone());
        }
        out.sent.push(p);
    }
    out
}

/// What `hard_damaged` makes.
#[derive(Default)]
pub(super) struct HardDamaged {
    pub(super) bytes: Vec<u8>,
    pub(super) sent: Vec<Vec<u8>>,
    pub(super) intact: Vec<Vec<u8>>,
}
