//! The holding rule and the timer, through the decoder's public API, as
//! `tests/test_decoder.py` pins them in Python.

use super::testing::{check_accounting, frames, hex, ordered, packet};
use super::testing::{ORDERS, RESTING};
use super::{Event, StreamDecoder, HOLD_NS};
use crate::protocol::layout::{Mode, Source};
use crate::protocol::messages::{Frame, FrameKind};

/// The simulator's default order with the jumper moved at each `(packet, layout)`.
fn with_moves(order: &[&str], moves: &[(usize, Source)], count: usize) -> Vec<Vec<u8>> {
    (0..count)
        .map(|i| match moves.iter().rev().find(|m| m.0 <= i) {
            Some((_, Source::Oi)) => packet("oi", i),
            _ => packet(order[i % order.len()], i),
        })
        .collect()
}

/// Feed each packet in two reads, its 26th byte alone: the share of packets from `after`
/// on whose frame comes out of the call that fed its 26th byte, every frame, and the
/// decoder.
fn on_time(packets: &[Vec<u8>], after: usize) -> (f64, Vec<Frame>, StreamDecoder) {
    let mut d = StreamDecoder::new(Mode::Auto);
    let mut all = Vec::new();
    let mut prompt = 0;
    for (i, p) in packets.iter().enumerate() {
        d.receive_data(&p[..25], i as u64);
        let out = d.receive_data(&p[25..], i as u64);
        let got = frames(&out);
        if i >= after && got.last().is_some_and(|f| f.raw() == &p[..]) {
            prompt += 1;
        }
        all.extend(got.into_iter().cloned());
        check_accounting(&d);
    }
    all.extend(frames(&d.end_of_stream()).into_iter().cloned());
    (prompt as f64 / (packets.len() - after) as f64, all, d)
}

fn raws(frames: &[Frame]) -> Vec<&[u8]> {
    frames.iter().map(|f| f.raw()).collect()
}

#[test]
fn a_move_to_oi_holds_one_packet_and_the_next_decides() {
    // Packet 29 is a Legacy frame and OI's type bits read Legacy too: packet 30 repeats its
    // predecessor's type where the learned order says Status, so it alone waits; packet
    // 31, out of place again, says the jumper moved.
    let packets = with_moves(ORDERS[0], &[(30, Source::Oi)], 32);
    let mut d = StreamDecoder::new(Mode::Auto);
    let mut out = Vec::new();
    for p in &packets[..30] {
        out.extend(d.receive_data(p, 0));
    }
    assert_eq!(frames(&out).len(), 30);
    assert!(frames(&d.receive_data(&packets[30], 0)).is_empty());
    assert_eq!(d.held(), 1);
    check_accounting(&d);
    let out = d.receive_data(&packets[31], 0);
    let kinds: Vec<FrameKind> = frames(&out).iter().map(|f| f.kind()).collect();
    assert_eq!(kinds, [FrameKind::Oi, FrameKind::Oi]);
    assert!(out.contains(&Event::SourceChanged {
        old: Source::Rc,
        new: Source::Oi,
        offset: 30 * 26,
    }));
    // Packet 29 went out as Legacy, rightly here; it is counted because the OI run could
    // have begun with it.
    assert_eq!((d.held(), d.stats().layout_doubtful), (0, 1));
}

#[test]
fn any_order_publishes_every_packet_on_its_26th_byte() {
    for order in ORDERS {
        let packets = ordered(order, 400, 0, 7);
        let (share, got, _) = on_time(&packets, 12);
        assert_eq!(share, 1.0, "{order:?}");
        assert_eq!(raws(&got), packets, "{order:?}");
        assert!(got.iter().all(|f| f.kind() != FrameKind::Oi), "{order:?}");
    }
}

#[test]
fn irregular_orders_publish_95_percent_on_the_26th_byte() {
    for order in &ORDERS[..3] {
        for seed in [7, 8] {
            let packets = ordered(order, 600, 10, seed);
            let (share, got, d) = on_time(&packets, 12);
            assert!(share >= 0.95, "{order:?} seed {seed}: {share}");
            assert_eq!(raws(&got), packets, "every one, once, in order");
            assert!(
                got.iter().all(|f| f.kind() != FrameKind::Oi),
                "an RC stream read as OI"
            );
            assert_eq!(d.stats().mode_changes, 0);
        }
    }
}

/// Every phase of the order, both ways, eight moves each: from RC to OI, at most the first
/// OI packet (when its type differs from the last RC packet's) and, for an order that
/// sends a type twice running, the repeat it predicts; from OI to RC, the RC packets before
/// the first of another type than OI's. Counted in layout_doubtful.
#[test]
fn a_jumper_move_publishes_under_the_old_layout_only_what_the_rule_says() {
    for order in &ORDERS[..4] {
        let repeats = (0..order.len()).any(|i| order[i] == order[(i + 1) % order.len()]);
        let legacy = order.iter().filter(|k| **k == "legacy").count();
        for phase in 0..order.len() {
            let moves: Vec<(usize, Source)> = (1..9)
                .map(|k| {
                    let to = if k % 2 == 1 { Source::Oi } else { Source::Rc };
                    (60 * k + phase, to)
                })
                .collect();
            let count = 60 * 9 + phase;
            let packets = with_moves(order, &moves, count);
            let mut d = StreamDecoder::new(Mode::Auto);
            let mut got = Vec::new();
            for (i, p) in packets.iter().enumerate() {
                got.extend(frames(&d.receive_data(p, i as u64)).into_iter().cloned());
            }
            got.extend(frames(&d.end_of_stream()).into_iter().cloned());
            assert_eq!(raws(&got), packets);
            let truth_oi =
                |i: usize| matches!(moves.iter().rev().find(|m| m.0 <= i), Some((_, Source::Oi)));
            let oi_as_rc = (0..count)
                .filter(|&i| got[i].kind() != FrameKind::Oi && truth_oi(i))
                .count();
            let rc_as_oi = (0..count)
                .filter(|&i| got[i].kind() == FrameKind::Oi && !truth_oi(i))
                .count();
            let most = 4 * if repeats { 2 } else { 1 };
            assert!(oi_as_rc <= most, "{order:?} phase {phase}: {oi_as_rc}");
            assert!(
                rc_as_oi <= 4 * (1 + legacy),
                "{order:?} {phase}: {rc_as_oi}"
            );
            assert_eq!(d.stats().mode_changes, 8);
            assert!(d.stats().layout_doubtful >= oi_as_rc as u64);
        }
    }
}

/// OI and RC packets every other packet: recognised within two cycles of the shape, and
/// from then on each packet is published in its own layout; the counters say so.
#[test]
fn alternating_layouts_never_publish_oi_bytes_as_pwms_once_seen() {
    let packets: Vec<Vec<u8>> = (0..1500)
        .map(|i| packet(if i % 2 == 0 { "oi" } else { ORDERS[0][i % 3] }, i))
        .collect();
    let mut d = StreamDecoder::new(Mode::Auto);
    let mut events = Vec::new();
    for (i, p) in packets.iter().enumerate() {
        events.extend(d.receive_data(p, i as u64));
    }
    events.extend(d.end_of_stream());
    let got = frames(&events);
    assert_eq!(got.iter().map(|f| f.raw()).collect::<Vec<_>>(), packets);
    let misread: Vec<usize> = (0..got.len())
        .filter(|&i| i % 2 == 0 && got[i].kind() != FrameKind::Oi)
        .collect();
    assert!(
        misread.len() <= 6 && misread.iter().all(|&i| i < 16),
        "{misread:?}"
    );
    assert!((16..got.len()).all(|i| (got[i].kind() == FrameKind::Oi) == (i % 2 == 0)));
    let seen = events
        .iter()
        .filter(|e| matches!(e, Event::AlternationDetected { .. }))
        .count();
    assert_eq!(seen, 1);
    assert_eq!(d.stats().alternating, 750 - misread.len() as u64);
    assert_eq!(d.stats().layout_doubtful, misread.len() as u64);
}

const PERIOD: u64 = 26_200_000;

#[test]
fn silence_publishes_a_held_packet_by_the_timer() {
    let packets = with_moves(ORDERS[0], &[(30, Source::Oi)], 31);
    let mut d = StreamDecoder::new(Mode::Auto);
    for (i, p) in packets.iter().enumerate() {
        d.receive_data(p, i as u64 * PERIOD);
    }
    assert_eq!(d.held(), 1);
    assert_eq!(d.timer(), Some(30 * PERIOD + HOLD_NS));
    assert_eq!(d.handle_timer(30 * PERIOD + HOLD_NS - 1), []); // not yet
    let out = d.handle_timer(30 * PERIOD + HOLD_NS); // the line went quiet
    let got = frames(&out);
    assert_eq!(got.len(), 1);
    assert_eq!(
        (got[0].kind(), got[0].raw()),
        (FrameKind::Legacy, &packets[30][..])
    );
    assert_eq!((d.held(), d.timer(), d.stats().held_given_up), (0, None, 1));
    check_accounting(&d);
}

#[test]
fn silence_drops_a_held_packet_not_valid_in_the_layout_in_force() {
    let mut d = StreamDecoder::new(Mode::Auto);
    for i in 0..20 {
        d.receive_data(&packet("oi", i), i as u64);
    }
    let mut flipped = packet("oi", 20);
    flipped[7] |= 0x10; // a type bit flipped: Extended's bits in an OI stream
    d.receive_data(&flipped, 20);
    assert_eq!((d.detected(), d.held()), (Some(Source::Oi), 1));
    let out = d.handle_timer(20 + HOLD_NS);
    assert!(frames(&out).is_empty());
    assert_eq!((d.held(), d.stats().held_dropped), (0, 1));
    check_accounting(&d);
    // The next packets decode as before.
    let next = packet("oi", 21);
    let out = d.receive_data(&next, 30 + HOLD_NS);
    assert_eq!(raws_of(&out), [&next[..]]);
}

fn raws_of(events: &[Event]) -> Vec<&[u8]> {
    frames(events).into_iter().map(|f| f.raw()).collect()
}

#[test]
fn silence_emits_a_packet_waiting_for_its_boundary() {
    let packets = ordered(ORDERS[0], 12, 0, 0);
    let mut d = StreamDecoder::new(Mode::Rc).with_confirm(true);
    for (i, p) in packets[..10].iter().enumerate() {
        d.receive_data(p, i as u64);
    }
    assert_eq!((d.held(), d.timer()), (1, Some(9 + HOLD_NS)));
    assert_eq!(raws_of(&d.handle_timer(9 + HOLD_NS)), [&packets[9][..]]);
    assert_eq!(d.timer(), None);
    // The next one waits for the one after it.
    assert!(raws_of(&d.receive_data(&packets[10], 10 + HOLD_NS)).is_empty());
    let out = d.receive_data(&packets[11], 11 + HOLD_NS);
    assert_eq!(raws_of(&out), [&packets[10][..]]);
    check_accounting(&d);
}

/// Fed at 40 Hz with the timer called as a gateway calls it, no packet of a stream full of
/// jumper moves and irregular frames is published later than HOLD_NS after it arrived.
#[test]
fn nothing_waits_past_the_timer_on_a_steady_stream_of_doubt() {
    let moves: Vec<(usize, Source)> = (1..12)
        .map(|k| {
            let to = if k % 2 == 1 { Source::Oi } else { Source::Rc };
            (40 * k + k % 3, to)
        })
        .collect();
    let packets = with_moves(ORDERS[2], &moves, 500);
    let mut d = StreamDecoder::new(Mode::Auto);
    let mut worst = 0;
    for (i, p) in packets.iter().enumerate() {
        let mut now = i as u64 * 25_000_000;
        let mut out = d.receive_data(p, now);
        if let Some(timer) = d.timer().filter(|t| *t <= now + 25_000_000) {
            out.extend(d.handle_timer(timer));
            now = now.max(timer);
        }
        for f in frames(&out) {
            worst = worst.max(now - f.rx_time_ns());
        }
    }
    assert!(worst <= HOLD_NS, "{worst}");
}

#[test]
fn a_resting_oi_is_undecided_and_says_how_many_phases_fit() {
    let mut d = StreamDecoder::new(Mode::Auto);
    let mut events = d.receive_data(&hex(RESTING).repeat(200), 0);
    events.extend(d.end_of_stream());
    assert!(frames(&events).is_empty());
    let rivals: Vec<usize> = events
        .iter()
        .filter_map(|e| match e {
            Event::PhaseUndecided { rivals, .. } => Some(*rivals),
            _ => None,
        })
        .collect();
    assert!(
        rivals[0] >= 2 && d.undecided_rivals() == rivals[0],
        "{rivals:?}"
    );
}

#[test]
fn a_team_hint_settles_equally_valid_phases_at_once() {
    let resting = hex(RESTING);
    for channel in [None, Some(7)] {
        let mut d = StreamDecoder::new(Mode::Auto).with_team(1234);
        if let Some(c) = channel {
            d = d.with_channel(c);
        }
        let mut events = d.receive_data(&resting.repeat(200), 0);
        events.extend(d.end_of_stream());
        assert_eq!(raws_of(&events), vec![&resting[..]; 200]);
        assert_eq!(d.stats().phases_undecided, 0);
        assert_eq!(d.detected(), Some(Source::Oi));
    }
}

#[test]
fn a_hint_of_another_team_or_channel_decides_nothing_wrongly() {
    let resting = hex(RESTING).repeat(200);
    for d in [
        StreamDecoder::new(Mode::Auto).with_team(99),
        StreamDecoder::new(Mode::Auto)
            .with_team(1234)
            .with_channel(8),
    ] {
        let mut d = d;
        let mut events = d.receive_data(&resting, 0);
        events.extend(d.end_of_stream());
        assert!(frames(&events).is_empty());
    }
}

#[test]
#[should_panic(expected = "team must be 0-4095, not 4096")]
fn a_team_hint_above_4095_is_refused() {
    let _ = StreamDecoder::new(Mode::Auto).with_team(4096);
}

/// Python's `test_hard_damage_on_team_4095_channel_63_meets_the_targets` on a stream made
/// here: `decode`'s path (boundaries confirmed) recovers at least 99.9% of the intact packets
/// and publishes at most 0.1% matching nothing sent, OI and RC alike.
#[test]
fn hard_damage_on_team_4095_channel_63_meets_the_targets() {
    use std::collections::HashSet;
    for oi in [true, false] {
        let s = super::testing::hard_damaged(oi, 12_000, 11);
        let mut d = StreamDecoder::new(Mode::Auto).with_confirm(true);
        let mut events = Vec::new();
        for chunk in s.bytes.chunks(4096) {
            events.extend(d.receive_data(chunk, 0));
        }
        events.extend(d.end_of_stream());
        check_accounting(&d);
        let got: Vec<&[u8]> = frames(&events).iter().map(|f| f.raw()).collect();
        let got_set: HashSet<&[u8]> = got.iter().copied().collect();
        let sent: HashSet<&[u8]> = s.sent.iter().map(|p| &p[..]).collect();
        let found = s.intact.iter().filter(|p| got_set.contains(&p[..])).count();
        let recall = found as f64 / s.intact.len() as f64;
        let false_share =
            got.iter().filter(|g| !sent.contains(*g)).count() as f64 / got.len() as f64;
        assert!(
            recall >= 0.999 && false_share <= 0.001,
            "oi={oi}: recall {recall:.4}, matching nothing sent {false_share:.4}"
        );
    }
}
