"""The sans-IO decoder: chunking, the named resync traps, auto-detection, accounting, bounds."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from conftest import chunk_sizes, feed, slow_for
from hypothesis import given, settings
from hypothesis import strategies as st

from ifi_client.protocol.messages import Frame
from ifi_client.protocol.stream import (
    BACKFILL_BYTES,
    MAX_RIVAL_PACKETS,
    RIVAL_WINDOW,
    SourceChanged,
    SourceDetected,
    StreamDecoder,
    SyncAcquired,
    SyncLost,
    TeamChanged,
    UndefinedFrameReceived,
)
from ifi_client.simulator import Simulator

RC = Simulator(source="rc", team=1234)
OI = Simulator(source="oi", team=1234)
OI_PLUGGED = Simulator(source="oi", team=1234, unplugged=())


def frames_of(items: list) -> list[bytes]:
    return [i.raw for i in items if isinstance(i, Frame)]


def decode_all(data: bytes, chunk: int | None = None, source: str = "auto") -> list[bytes]:
    d = StreamDecoder(source=source)
    items = feed(d, data, chunk or max(1, len(data)))
    items += d.end_of_stream()
    return frames_of(items)


def check_accounting(d: StreamDecoder) -> None:
    s = d.stats
    assert s.bytes_in == (26 * (s.packets_total + d.held) + s.bytes_discarded - s.bytes_shared
                          + d.pending)


@pytest.mark.parametrize("sim", [RC, OI], ids=["rc", "oi"])
def test_every_chunk_size_gives_the_same_frames(sim: Simulator) -> None:
    packets = [sim.packet(i) for i in range(40)]
    data = b"".join(packets)
    for size in chunk_sizes(data):
        assert decode_all(data, size) == packets, f"chunk size {size}"


@pytest.mark.parametrize("sim", [RC, OI], ids=["rc", "oi"])
def test_frames_emitted_on_the_26th_byte_once_locked(sim: Simulator) -> None:
    d = StreamDecoder(source=sim.source)
    feed(d, sim.stream(10), 26)
    assert d.locked
    nxt = sim.packet(10)
    assert frames_of(d.receive_data(nxt[:25])) == []
    assert frames_of(d.receive_data(nxt[25:])) == [nxt]


def test_seq_and_rx_time_stamped() -> None:
    d = StreamDecoder(source="rc")
    out = []
    for i in range(8):
        out += d.receive_data(RC.packet(i), rx_time_ns=1000 + i)
    frames = [f for f in out if isinstance(f, Frame)]
    assert [f.seq for f in frames] == list(range(8))
    # The first three were proven together as the chain arrived; each keeps its own read time.
    assert [f.rx_time_ns for f in frames] == [1000 + i for i in range(8)]


def test_every_frame_keeps_the_time_its_last_byte_arrived() -> None:
    # A rival phase makes the lock wait for more packets; those already complete must keep
    # their own read times, not the time of the chunk that finally settled the lock.
    for sim in (RC, OI):
        packets = _trap_phase_one(sim, 2)
        d = StreamDecoder()
        out: list = []
        for i, p in enumerate(packets[1:], start=1):
            out += d.receive_data(p, rx_time_ns=1000 * i)
        frames = [f for f in out if isinstance(f, Frame)]
        assert len(frames) == len(packets) - 1
        assert [f.rx_time_ns for f in frames] == [1000 * (i + 1) for i in range(len(frames))]


def test_held_packets_are_accounted() -> None:
    d = StreamDecoder(source="rc", confirm=True)
    d.receive_data(RC.stream(5))  # the fifth waits for the sixth's marker
    assert d.held == 1 and d.stats.packets_total == 4
    check_accounting(d)
    d.end_of_stream()
    assert d.held == 0 and d.stats.packets_total == 5
    check_accounting(d)
    d = StreamDecoder()
    d.receive_data(b"".join(OI_PLUGGED.packet(i) for i in range(5)))  # not yet enough for OI
    assert d.held == 5 and d.detected is None
    check_accounting(d)
    d.receive_data(OI_PLUGGED.packet(5))
    assert d.held == 0 and d.detected == "oi"
    check_accounting(d)


def test_end_of_stream_then_more_bytes_starts_afresh() -> None:
    d = StreamDecoder(source="rc")
    out = feed(d, RC.stream(5) + RC.packet(5)[:10], 26) + d.end_of_stream()
    assert not d.locked
    out += feed(d, b"".join(RC.packet(i) for i in range(6, 12)), 26) + d.end_of_stream()
    assert frames_of(out) == [RC.packet(i) for i in range(5)] + [RC.packet(i)
                                                                 for i in range(6, 12)]
    check_accounting(d)


# -- the named resync traps --------------------------------------------------------------------


def test_start_mid_packet() -> None:
    data = RC.stream(30)
    for cut in range(1, 26):
        assert decode_all(data[cut:]) == [RC.packet(i) for i in range(1, 30)], cut


def test_leading_garbage_with_markers() -> None:
    garbage = bytes([0xFF, 0xFF, 0x12, 0xFF, 0xFF, 0xFF, 0x00, 0xFF])
    assert decode_all(garbage + RC.stream(20)) == [RC.packet(i) for i in range(20)]


def test_oi_unplugged_ports_put_ff_ff_in_every_packet() -> None:
    packets = [OI.packet(i) for i in range(60)]
    assert all(p[20:22] == b"\xff\xff" and p[24:26] == b"\xff\xff" for p in packets)
    data = b"".join(packets)
    for cut in range(26):
        assert decode_all(data[cut:]) == packets[1 if cut else 0:], cut


def test_every_packet_with_ff_ff_at_the_same_offset_in_every_frame() -> None:
    # A stream whose packets all carry FF FF at offsets 4-5 and whose other bytes are constant:
    # only the packet number tells the phases apart.
    packets = []
    for i in range(40):
        p = bytearray(RC.packet(i))
        p[4] = p[5] = 0xFF
        packets.append(bytes(p))
    data = b"".join(packets)
    for cut in range(26):
        assert decode_all(data[cut:]) == packets[1 if cut else 0:], cut


def _trap_phase_one(sim: Simulator, step: int) -> list[bytes]:
    """Packets with a perfect false phase one byte in: byte offset 2 is FF (so offsets 1-2
    read FF FF), the false CTRL bytes (offsets 8, 10, 12) are constant and the false packet
    number (offset 14) counts up by ``step``."""
    packets = []
    for i in range(60):
        p = bytearray(sim.packet(i))
        p[2] = 0xFF
        p[8], p[10], p[12] = 0x03, 0x21, 0x05
        p[14] = (step * i + 50) & 0xFF
        packets.append(bytes(p))
    return packets


@pytest.mark.parametrize("sim", [RC, OI], ids=["rc", "oi"])
def test_false_phase_counting_by_two_loses_to_the_true_one(sim: Simulator) -> None:
    packets = _trap_phase_one(sim, 2)
    data = b"".join(packets)
    for cut in (0, 1, 2, 3, 10, 25):
        assert decode_all(data[cut:], source=sim.source) == packets[1 if cut else 0:], cut


def test_rc_false_phase_counting_by_one_loses_to_the_rotating_frame_types() -> None:
    packets = _trap_phase_one(RC, 1)
    data = b"".join(packets)
    for cut in (0, 1, 2, 3, 10, 25):
        assert decode_all(data[cut:], source="rc") == packets[1 if cut else 0:], cut


def test_false_marker_hiding_a_real_packet() -> None:
    # A marker two bytes before the real one: the candidate fails and the real packet is kept.
    data = b"\x00\xff\xff\x07" + RC.stream(12)
    assert decode_all(data) == [RC.packet(i) for i in range(12)]


def test_truncated_packet_loses_only_itself() -> None:
    # Cut before the team byte: the checks see it and nothing false comes out.
    packets = [RC.packet(i) for i in range(30)]
    data = b"".join(packets[:10]) + packets[10][:8] + b"".join(packets[11:])
    assert decode_all(data) == packets[:10] + packets[11:]


def test_packet_truncated_late_costs_one_merged_frame_and_nothing_else() -> None:
    # Cut after the packet number: in lock, the 26 bytes pass every check the line allows
    # before the next marker is due, so one merged frame is emitted (it cannot be recalled
    # without delaying every frame); every intact packet is still recovered, once.
    packets = [RC.packet(i) for i in range(30)]
    data = b"".join(packets[:10]) + packets[10][:15] + b"".join(packets[11:])
    got = decode_all(data)
    assert [g for g in got if g in packets] == packets[:10] + packets[11:]
    assert len(got) == 30


def test_damaged_marker_loses_only_that_packet() -> None:
    packets = [RC.packet(i) for i in range(30)]
    bad = b"\xff\x7f" + packets[10][2:]
    data = b"".join(packets[:10]) + bad + b"".join(packets[11:])
    assert decode_all(data) == packets[:10] + packets[11:]


def test_noise_burst_between_packets() -> None:
    packets = [OI.packet(i) for i in range(30)]
    rng = random.Random(1)
    noise = bytes(0xFF if rng.random() < 0.5 else rng.randrange(256) for _ in range(45))
    data = b"".join(packets[:10]) + noise + b"".join(packets[10:])
    assert decode_all(data) == packets


def test_packets_stranded_between_two_bursts_are_recovered() -> None:
    # Two intact packets between bursts can't form a chain of three on their own.
    packets = [OI.packet(i) for i in range(30)]
    data = (b"".join(packets[:10]) + b"\x01\xff\x02" + packets[10] + packets[11]
            + b"\xff\x03" + b"".join(packets[12:]))
    assert decode_all(data) == packets


def test_dropped_byte_then_next_packet_recovered() -> None:
    packets = [RC.packet(i) for i in range(30)]
    # Lose the last byte of packet 10: packet 11 then starts inside what looked like packet 10.
    data = b"".join(packets[:10]) + packets[10][:25] + b"".join(packets[11:])
    got = decode_all(data)
    assert packets[:10] == got[:10]
    assert got[-19:] == packets[11:]
    assert set(got) - set(packets) <= {packets[10][:25] + b"\xff"}


def test_team_change_followed_after_proof() -> None:
    other = Simulator(source="rc", team=321)
    data = RC.stream(10) + b"".join(other.packet(i) for i in range(10, 30))
    d = StreamDecoder()
    items = feed(d, data, 13) + d.end_of_stream()
    changes = [e for e in items if isinstance(e, TeamChanged)]
    assert changes == [TeamChanged(1234, 321)]
    assert len(frames_of(items)) == 30
    assert d.stats.team_changes == 1


def test_undefined_frame_type_reported_in_sync() -> None:
    p = bytearray(RC.packet(10))
    p[7] &= ~0x10
    p[11] |= 0x80
    packets = [RC.packet(i) for i in range(20)]
    data = b"".join(packets[:10]) + bytes(p) + b"".join(packets[11:])
    d = StreamDecoder()
    items = feed(d, data, 26)
    undefined = [e for e in items if isinstance(e, UndefinedFrameReceived)]
    assert [u.raw for u in undefined] == [bytes(p)]
    assert undefined[0].seq == 10
    assert frames_of(items) == packets[:10] + packets[11:]
    assert d.stats.packets["undefined"] == 1


@pytest.mark.slow  # 350 kB of random noise
def test_no_frames_from_ff_heavy_noise() -> None:
    rng = random.Random(42)
    for p_ff in (0.3, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0):
        noise = bytes(0xFF if rng.random() < p_ff else rng.randrange(256) for _ in range(50_000))
        assert decode_all(noise) == [], p_ff
        d = StreamDecoder(confirm=True)
        assert frames_of(d.receive_data(noise) + d.end_of_stream()) == [], p_ff


def test_no_frames_from_repeating_ff_patterns() -> None:
    # FF alone reads team 4095 on channel 63 with a constant number; the last pattern makes
    # 24 equally valid phases that nothing ever tells apart.
    for pattern in (b"\xff", b"\xff\xff\x00", b"\xff" * 25 + b"\x00"):
        assert decode_all(pattern * 2000) == [], pattern


def test_one_packet_repeated_is_a_stream() -> None:
    # Marker, team 0, channel 0, Legacy bits, a constant packet number: nothing in the
    # structure says it is not a robot, so it decodes (on the long chain).
    assert decode_all((b"\xff\xff" + bytes(24)) * 100) == [b"\xff\xff" + bytes(24)] * 100


# -- auto detection ----------------------------------------------------------------------------


@pytest.mark.parametrize("sim", [RC, OI], ids=["rc", "oi"])
def test_auto_detects_and_keeps_the_packets_it_watched(sim: Simulator) -> None:
    d = StreamDecoder()
    items = feed(d, sim.stream(20), 5)
    assert d.detected == sim.source
    assert [e for e in items if isinstance(e, SourceDetected)] == [SourceDetected(sim.source)]
    frames = [i for i in items if isinstance(i, Frame)]
    assert [f.raw for f in frames] == [sim.packet(i) for i in range(20)]
    assert {f.FRAME for f in frames} == ({"oi"} if sim.source == "oi" else
                                         {"legacy", "extended", "status"})


def test_oi_stream_whose_type_bits_look_like_status() -> None:
    packets = []
    for i in range(20):
        p = bytearray(OI.packet(i))
        p[7] |= 0x10
        p[11] |= 0x80
        packets.append(bytes(p))
    d = StreamDecoder()
    items = feed(d, b"".join(packets), 26)
    assert d.detected == "oi"
    assert frames_of(items) == packets


def test_fixed_mode_rc_decodes_without_waiting() -> None:
    d = StreamDecoder(source="rc")
    items = feed(d, RC.stream(3), 26)
    assert len(frames_of(items)) == 3


def test_end_of_stream_releases_a_short_capture() -> None:
    assert decode_all(RC.stream(4)) == [RC.packet(i) for i in range(4)]
    assert decode_all(OI.stream(4)) == [OI.packet(i) for i in range(4)]


# -- accounting, events, bounds ----------------------------------------------------------------


def test_events_tell_the_story() -> None:
    packets = [RC.packet(i) for i in range(30)]
    data = b"junk" + b"".join(packets[:10]) + bytes(30) + b"".join(packets[10:])
    d = StreamDecoder()
    items = feed(d, data, 7)
    kinds = [type(i).__name__ for i in items if not isinstance(i, Frame)]
    assert kinds[:3] == ["SyncAcquired", "BytesDiscarded", "SourceDetected"]
    assert "SyncLost" in kinds
    assert kinds.count("SyncAcquired") == 2
    assert any(isinstance(i, SyncLost) and i.reason == "sync marker" for i in items)
    assert isinstance(items[0], SyncAcquired)
    assert d.stats.bytes_discarded == 34
    assert d.stats.resyncs == 1
    check_accounting(d)


def test_reset_drops_the_partial_packet_and_keeps_seq() -> None:
    d = StreamDecoder(source="rc")
    feed(d, RC.stream(5), 26)
    d.receive_data(RC.packet(5)[:12])
    d.reset()
    out = frames_of(feed(d, b"".join(RC.packet(i) for i in range(6, 12)), 26))
    assert out == [RC.packet(i) for i in range(6, 12)]
    assert d.next_seq == 11
    check_accounting(d)


def test_memory_stays_bounded() -> None:
    d = StreamDecoder()
    rng = random.Random(3)
    for _ in range(400):
        d.receive_data(bytes(0xFF if rng.random() < 0.6 else rng.randrange(256)
                             for _ in range(rng.randrange(1, 300))))
        assert d.buffered < 600
        assert len(d._chunk_ends) < 600  # each chunk's time, trimmed with the bytes
    for i in range(400):
        d.receive_data(RC.packet(i)[:9])
        d.receive_data(RC.packet(i)[9:])
        assert d.buffered < 600


@settings(deadline=None)  # examples: conftest.HYPOTHESIS_EXAMPLES
@given(st.lists(st.one_of(
    st.binary(max_size=80),
    st.lists(st.sampled_from([0xFF, 0xFF, 0x00, 0x10, 0x80, 0xD2, 0x04]),
             max_size=80).map(bytes),
    st.integers(0, 60).map(lambda i: RC.packet(i)),
    st.integers(0, 60).map(lambda i: OI.packet(i)[: 5 + i % 22]),
), max_size=30), st.sampled_from(["auto", "rc", "oi"]))
def test_any_bytes_no_exception_and_every_byte_accounted(chunks: list[bytes],
                                                         source: str) -> None:
    d = StreamDecoder(source=source)
    for c in chunks:
        d.receive_data(c)
        check_accounting(d)
    d.end_of_stream()
    check_accounting(d)
    assert d.pending == 0
    assert d.stats.bytes_in == sum(map(len, chunks))


# -- issue 8: sync from structure, the mode follows the jumper, confirmed boundaries ------------


def _kinds(sim: Simulator, count: int) -> list[tuple[str, bytes]]:
    from ifi_client.protocol.packet import decode_packet

    out = []
    for i in range(count):
        raw = sim.packet(i)
        frame = decode_packet(raw, sim.mode_at(i) == "oi")
        assert frame is not None
        out.append((frame.FRAME, raw))
    return out


def decode_kinds(data: bytes, chunk: int = 4096, **kw: object) -> list[tuple[str, bytes]]:
    d = StreamDecoder(**kw)  # type: ignore[arg-type]
    items = feed(d, data, chunk) + d.end_of_stream()
    return [(i.FRAME, i.raw) for i in items if isinstance(i, Frame)]


@pytest.mark.parametrize("how", ["constant", "decrement", "shared-by-triplet", "random"])
@pytest.mark.parametrize("source", ["rc", "oi"])
def test_packet_number_that_does_not_count_still_locks(how: str, source: str) -> None:
    sim = Simulator(source=source, packet_numbers=how)
    for chunk in (1, 26, 4096):
        assert decode_kinds(sim.stream(300), chunk) == _kinds(sim, 300), chunk


def test_repeated_and_skipped_packet_numbers_in_lock_are_not_faults() -> None:
    packets = [bytearray(RC.packet(i)) for i in range(60)]
    packets[20][13] = packets[19][13]  # repeated
    packets[30][13] = (packets[29][13] + 100) & 0xFF  # a jump
    d = StreamDecoder(source="rc")
    items = feed(d, b"".join(map(bytes, packets)), 26)
    assert frames_of(items) == [bytes(p) for p in packets]
    assert not any(isinstance(i, SyncLost) for i in items)


def test_a_counting_packet_number_locks_sooner() -> None:
    d = StreamDecoder(source="rc")
    assert len(frames_of(d.receive_data(RC.stream(3)))) == 3
    d = StreamDecoder(source="rc")
    flat = Simulator(packet_numbers="constant")
    assert frames_of(d.receive_data(flat.stream(15))) == []  # the long chain is 16
    assert len(frames_of(d.receive_data(flat.packet(15)))) == 16


def test_equally_valid_phases_wait_for_evidence_and_say_so() -> None:
    from ifi_client.protocol.stream import PhaseUndecided

    sim = Simulator(source="oi", packet_numbers="constant")
    idle = sim.packet(0) * 150  # nothing moves: the unplugged ports' FF bytes make rivals
    d = StreamDecoder()
    items = d.receive_data(idle)
    assert frames_of(items) == []
    undecided = [i for i in items if isinstance(i, PhaseUndecided)]
    assert len(undecided) == 1 and undecided[0].rivals >= 2
    assert d.phase_undecided and d.stats.phases_undecided == 1
    # A joystick moves: the data now tells the phases apart and the true one is published.
    moving = [sim.packet(i) for i in range(150)]
    items = d.receive_data(b"".join(moving)) + d.end_of_stream()
    got = frames_of(items)
    assert got and set(got) <= set(moving) | {sim.packet(0)}
    assert got[-100:] == moving[-100:]
    assert not d.phase_undecided


@pytest.mark.slow  # a recall over 3,000 damaged packets
def test_team_4095_channel_63_decodes_with_the_same_recall() -> None:
    from ifi_client.simulator import FaultInjector, Faults

    for team, channel in ((4095, 63), (1234, 7)):
        sim = Simulator(team=team, channel=channel, seed=4)
        inj = FaultInjector(Faults(noise=0.01, drop=0.005, marker=0.003), seed=4)
        data = b"".join(inj.apply(sim.packet(i)) for i in range(3000))
        got = set(decode_all(data))
        assert len(set(inj.intact) - got) <= 2, team


@pytest.mark.parametrize("order", [("status", "extended", "legacy"),
                                   ("extended", "status", "legacy"),
                                   ("legacy", "status", "extended"),
                                   ("legacy", "legacy", "status", "extended"),
                                   ("legacy",)])
def test_any_frame_order_decodes_in_rc_mode(order: tuple[str, ...]) -> None:
    sim = Simulator(order=order)
    assert decode_kinds(sim.stream(200), source="rc") == _kinds(sim, 200)
    if len(set(order)) > 1:  # Legacy alone reads as OI in auto (see the mode rule)
        assert decode_kinds(sim.stream(200)) == _kinds(sim, 200)


@pytest.mark.parametrize("confirm", [False, True])
def test_the_mode_follows_the_jumper_both_ways_many_times(confirm: bool) -> None:
    from ifi_client.protocol.stream import SourceChanged

    moves = ((600, "oi"), (1200, "rc"), (1500, "oi"), (1800, "rc"))
    sim = Simulator(jumper=moves)
    d = StreamDecoder(confirm=confirm)
    items = feed(d, sim.stream(2100), 26) + d.end_of_stream()
    assert [(i.FRAME, i.raw) for i in items if isinstance(i, Frame)] == _kinds(sim, 2100)
    changes = [i for i in items if isinstance(i, SourceChanged)]
    assert [(c.old, c.new, c.offset) for c in changes] == [
        ("rc", "oi", 600 * 26), ("oi", "rc", 1200 * 26), ("rc", "oi", 1500 * 26),
        ("oi", "rc", 1800 * 26)]
    assert d.stats.mode_changes == 4 and d.mode_changed_at == 1800 * 26
    check_accounting(d)


def test_a_move_to_oi_holds_one_packet_and_the_next_decides() -> None:
    # Packet 29 is a Legacy frame and OI's type bits read Legacy too: packet 30 repeats its
    # predecessor's type where the learned order says Status, so it alone waits; packet 31,
    # out of place again, says the jumper moved.
    sim = Simulator(jumper=((30, "oi"),))
    d = StreamDecoder()
    assert len(frames_of(feed(d, sim.stream(30), 26))) == 30
    assert frames_of(d.receive_data(sim.packet(30))) == [] and d.held == 1
    check_accounting(d)
    out = d.receive_data(sim.packet(31))
    assert [f.FRAME for f in out if isinstance(f, Frame)] == ["oi", "oi"]
    assert [(e.old, e.new, e.offset) for e in out if isinstance(e, SourceChanged)] == [
        ("rc", "oi", 30 * 26)]
    # Packet 29 went out as Legacy, rightly here; it is counted because the OI run could have
    # begun with it.
    assert d.held == 0 and d.stats.layout_doubtful == 1


# -- issue 20: the 26th byte whatever the order, the timer, a tie settled by the user ----------

KINDS = ("status", "extended", "legacy")
_BY_KIND = {k: Simulator(order=(k,)) for k in KINDS}


def ordered(order: tuple[str, ...], count: int, irregular: float = 0.0,
            seed: int = 7) -> list[bytes]:
    """RC packets whose types follow ``order``, repeating, a fraction ``irregular`` of them
    (after the first 12) replaced by a frame of another type."""
    rng = random.Random(seed)
    out = []
    for i in range(count):
        kind = order[i % len(order)]
        if irregular and i >= 12 and rng.random() < irregular:
            kind = rng.choice([k for k in KINDS if k != kind])
        out.append(_BY_KIND[kind].packet(i))
    return out


def on_time(packets: list[bytes], after: int = 12,
            **kw: object) -> tuple[float, list[Frame], StreamDecoder]:
    """Feed each packet in two reads, its 26th byte alone: the share of packets from ``after``
    on whose frame comes out of the call that fed its 26th byte, every frame in order, and the
    decoder."""
    d = StreamDecoder(**kw)  # type: ignore[arg-type]
    frames: list[Frame] = []
    prompt = 0
    for i, p in enumerate(packets):
        d.receive_data(p[:25], i)
        out = [f for f in d.receive_data(p[25:], i) if isinstance(f, Frame)]
        prompt += i >= after and bool(out) and out[-1].raw == p
        frames += out
        check_accounting(d)
    frames += [f for f in d.end_of_stream() if isinstance(f, Frame)]
    return prompt / (len(packets) - after), frames, d


ORDERS = [("status", "extended", "legacy"), ("legacy", "extended", "legacy", "status"),
          ("legacy", "legacy", "extended", "status"), ("extended", "legacy", "legacy"),
          ("legacy", "status", "legacy", "legacy", "extended", "status", "extended", "legacy")]


@pytest.mark.parametrize("order", ORDERS, ids=lambda o: "-".join(k[0] for k in o))
def test_any_order_publishes_every_packet_on_its_26th_byte(order: tuple[str, ...]) -> None:
    packets = ordered(order, 400)
    share, frames, _ = on_time(packets)
    assert share == 1.0
    assert [f.raw for f in frames] == packets
    assert all(f.FRAME != "oi" for f in frames)


@pytest.mark.parametrize("order", ORDERS[:3], ids=lambda o: "-".join(k[0] for k in o))
@pytest.mark.parametrize("seed", [7, 8])
def test_irregular_orders_publish_95_percent_on_the_26th_byte(order: tuple[str, ...],
                                                             seed: int) -> None:
    packets = ordered(order, 600, irregular=0.1, seed=seed)
    share, frames, d = on_time(packets)
    assert share >= 0.95
    assert [f.raw for f in frames] == packets  # every one, once, in order
    assert all(f.FRAME != "oi" for f in frames), "an RC stream read as OI"
    assert d.stats.mode_changes == 0


def test_silence_publishes_a_held_packet_by_the_timer() -> None:
    from ifi_client.protocol.stream import HOLD_NS

    sim = Simulator(jumper=((30, "oi"),))
    d = StreamDecoder()
    period = 26_200_000
    for i in range(31):
        d.receive_data(sim.packet(i), i * period)
    assert d.held == 1 and d.timer() == 30 * period + HOLD_NS
    assert d.handle_timer(30 * period + HOLD_NS - 1) == []  # not yet
    out = d.handle_timer(30 * period + HOLD_NS)  # the line went quiet: the layout in force
    assert [(f.FRAME, f.raw) for f in out if isinstance(f, Frame)] == [
        ("legacy", sim.packet(30))]
    assert d.held == 0 and d.timer() is None and d.stats.held_given_up == 1
    check_accounting(d)


def test_silence_drops_a_held_packet_not_valid_in_the_layout_in_force() -> None:
    from ifi_client.protocol.stream import HOLD_NS

    packets = [OI.packet(i) for i in range(20)]
    flipped = bytearray(OI.packet(20))
    flipped[7] |= 0x10  # a type bit flipped: Extended's bits in an OI stream
    d = StreamDecoder()
    for i, p in enumerate([*packets, bytes(flipped)]):
        d.receive_data(p, i)
    assert d.detected == "oi" and d.held == 1
    out = d.handle_timer(20 + HOLD_NS)
    assert frames_of(out) == [] and d.held == 0
    assert d.stats.held_dropped == 1
    check_accounting(d)
    # The next packets decode as before.
    assert frames_of(d.receive_data(OI.packet(21), 30 + HOLD_NS)) == [OI.packet(21)]


def test_silence_emits_a_packet_waiting_for_its_boundary() -> None:
    from ifi_client.protocol.stream import HOLD_NS

    d = StreamDecoder(source="rc", confirm=True)
    for i in range(10):
        d.receive_data(RC.packet(i), i)
    assert d.held == 1 and d.timer() == 9 + HOLD_NS
    assert frames_of(d.handle_timer(9 + HOLD_NS)) == [RC.packet(9)]
    assert d.timer() is None
    assert frames_of(d.receive_data(RC.packet(10), 10 + HOLD_NS)) == []  # waits for the 12th
    assert frames_of(d.receive_data(RC.packet(11), 11 + HOLD_NS)) == [RC.packet(10)]
    check_accounting(d)


def test_nothing_waits_past_the_timer_on_a_steady_stream_of_doubt() -> None:
    """Fed at 40 Hz with the timer called as the gateway calls it, no packet of a stream full
    of jumper moves and irregular frames is published later than HOLD_NS after it arrived."""
    from ifi_client.protocol.stream import HOLD_NS

    moves = tuple((40 * k + k % 3, "oi" if k % 2 else "rc") for k in range(1, 12))
    sim = Simulator(order=("legacy", "legacy", "extended", "status"), jumper=moves)
    d = StreamDecoder()
    arrived = {}
    worst = 0
    for i in range(500):
        now = i * 25_000_000
        p = sim.packet(i)
        arrived[p] = now
        out = d.receive_data(p, now)
        timer = d.timer()
        if timer is not None and timer <= now + 25_000_000:
            out += d.handle_timer(timer)
            now = max(now, timer)
        worst = max([worst] + [now - arrived[f.raw] for f in out if isinstance(f, Frame)])
    assert worst <= HOLD_NS


@pytest.mark.parametrize("order", ORDERS[:4], ids=lambda o: "-".join(k[0] for k in o))
def test_a_jumper_move_publishes_under_the_old_layout_only_what_the_rule_says(
        order: tuple[str, ...]) -> None:
    """Every phase of the order, both ways, eight moves each: from RC to OI, at most the first
    OI packet (when its type differs from the last RC packet's) and, for an order that sends a
    type twice running, the repeat it predicts; from OI to RC, the RC packets before the first
    of another type than OI's. Counted in layout_doubtful."""
    from ifi_client.protocol.packet import decode_packet

    repeats = any(a == b for a, b in zip(order, order[1:] + order[:1]))
    for phase in range(len(order)):
        moves = tuple((60 * k + phase, "oi" if k % 2 else "rc") for k in range(1, 9))
        sim = Simulator(order=order, jumper=moves)
        count = 60 * 9 + phase
        d = StreamDecoder()
        frames = frames_and(d, [sim.packet(i) for i in range(count)])
        assert [f.raw for f in frames] == [sim.packet(i) for i in range(count)]
        truth = [decode_packet(sim.packet(i), sim.mode_at(i) == "oi").FRAME  # type: ignore
                 for i in range(count)]
        oi_as_rc = sum(f.FRAME != "oi" and t == "oi" for f, t in zip(frames, truth))
        rc_as_oi = sum(f.FRAME == "oi" and t != "oi" for f, t in zip(frames, truth))
        assert oi_as_rc <= 4 * (2 if repeats else 1), (phase, oi_as_rc)
        assert rc_as_oi <= 4 * (1 + order.count("legacy")), (phase, rc_as_oi)
        assert d.stats.mode_changes == 8
        assert d.stats.layout_doubtful >= oi_as_rc


def frames_and(d: StreamDecoder, packets: list[bytes]) -> list[Frame]:
    frames = []
    for i, p in enumerate(packets):
        frames += [f for f in d.receive_data(p, i) if isinstance(f, Frame)]
    return frames + [f for f in d.end_of_stream() if isinstance(f, Frame)]


def test_alternating_layouts_never_publish_oi_bytes_as_pwms_once_seen() -> None:
    """OI and RC packets every other packet (issue 22): recognised within two cycles of the
    shape, and from then on each packet is published in its own layout; health counts it."""
    from ifi_client.protocol.stream import AlternationDetected

    oi, rc = Simulator(source="oi"), Simulator(source="rc")
    packets = [oi.packet(i) if i % 2 == 0 else rc.packet(i) for i in range(1500)]
    d = StreamDecoder()
    items: list = []
    for i, p in enumerate(packets):
        items += d.receive_data(p, i)
    items += d.end_of_stream()
    frames = [f for f in items if isinstance(f, Frame)]
    assert [f.raw for f in frames] == packets
    oi_sent = set(packets[0::2])
    misread = [i for i, f in enumerate(frames) if f.FRAME != "oi" and f.raw in oi_sent]
    assert len(misread) <= 6 and max(misread) < 16  # only before the shape showed
    assert all(f.FRAME == "oi" for f in frames if f.raw in oi_sent and frames.index(f) >= 16)
    assert all(f.FRAME != "oi" for f in frames if f.raw not in oi_sent)
    assert len([e for e in items if isinstance(e, AlternationDetected)]) == 1
    assert d.stats.alternating == 750 - len(misread)
    assert d.stats.layout_doubtful == len(misread)


RESTING = Simulator(source="oi", unplugged=(1, 2, 3, 4), packet_numbers="constant").packet(0)


def test_a_resting_oi_is_undecided_and_says_how_many_phases_fit() -> None:
    from ifi_client.protocol.stream import PhaseUndecided

    d = StreamDecoder()
    items = d.receive_data(RESTING * 200) + d.end_of_stream()
    assert frames_of(items) == []
    undecided = [i for i in items if isinstance(i, PhaseUndecided)]
    assert undecided and undecided[0].rivals >= 2 and d.undecided_rivals == undecided[0].rivals


@pytest.mark.parametrize("channel", [None, 7])
def test_a_team_hint_settles_equally_valid_phases_at_once(channel: int | None) -> None:
    d = StreamDecoder(team=1234, channel=channel)
    items = d.receive_data(RESTING * 200) + d.end_of_stream()
    assert frames_of(items) == [RESTING] * 200
    assert d.stats.phases_undecided == 0 and d.detected == "oi"


def test_a_hint_of_another_team_decides_nothing_wrongly() -> None:
    d = StreamDecoder(team=99)
    assert frames_of(d.receive_data(RESTING * 200) + d.end_of_stream()) == []
    with pytest.raises(ValueError):
        StreamDecoder(team=4096)


def test_confirm_drops_the_packet_that_lost_a_byte() -> None:
    packets = [RC.packet(i) for i in range(30)]
    data = b"".join(packets[:10]) + packets[10][:20] + packets[10][21:] + b"".join(packets[11:])
    assert decode_all(data) != packets[:10] + packets[11:]  # the live path emits it shifted
    d = StreamDecoder(confirm=True)
    got = frames_of(feed(d, data, 7) + d.end_of_stream())
    assert got == packets[:10] + packets[11:]
    check_accounting(d)


def test_confirm_keeps_a_packet_whose_successor_is_damaged() -> None:
    packets = [OI.packet(i) for i in range(30)]
    hurt = bytearray(packets[11])
    del hurt[6]  # lost before its control bytes: the marker is still where it was due
    data = b"".join(packets[:11]) + bytes(hurt) + b"".join(packets[12:])
    d = StreamDecoder(confirm=True)
    got = frames_of(feed(d, data, 26) + d.end_of_stream())
    assert got == packets[:11] + packets[12:]


def test_confirm_waits_for_the_next_marker_then_emits() -> None:
    d = StreamDecoder(source="rc", confirm=True)
    feed(d, RC.stream(10), 26)
    nxt = RC.packet(10)
    assert frames_of(d.receive_data(nxt)) == [RC.packet(9)]
    assert frames_of(d.receive_data(RC.packet(11)[:11])) == []
    assert frames_of(d.receive_data(RC.packet(11)[11:12])) == [nxt]  # its 12th byte: CTRL_C
    assert frames_of(d.receive_data(RC.packet(11)[12:])) == []
    assert frames_of(d.end_of_stream()) == [RC.packet(11)]  # nothing follows to contradict it


def test_health_from_an_older_gateway_reads_without_the_mode_fields() -> None:
    from conftest import load_vectors

    from ifi_client.protocol.validate import health_from_dict

    message = load_vectors("health")[0]["message"]
    assert message["mode_changes"] == 2 and message["phase_undecided"] is False
    old = {k: v for k, v in message.items()
           if k not in ("mode_changes", "mode_changed_ns", "phase_undecided")}
    h = health_from_dict(old)
    assert (h.mode_changes, h.mode_changed_ns, h.phase_undecided) == (0, 0, False)
    assert health_from_dict(message).mode_changes == 2


def test_memory_stays_bounded_while_phases_are_undecided() -> None:
    idle = Simulator(source="oi", packet_numbers="constant").packet(0)
    d = StreamDecoder()
    for _ in range(600):
        d.receive_data(idle)
        # what backfill keeps behind the candidate, plus the longest comparison ahead of it
        assert d.buffered <= BACKFILL_BYTES + RIVAL_WINDOW + (MAX_RIVAL_PACKETS + 1) * 26
    assert d.phase_undecided and d.stats.packets_total == 0
    check_accounting(d)


def test_bytes_wanted_is_the_rest_of_the_next_packet_once_locked() -> None:
    from ifi_client.protocol.stream import HEADER

    data = Simulator(source="rc").stream(40)
    d = StreamDecoder(source="rc")
    assert d.bytes_wanted == 1  # hunting: any byte may matter
    d.receive_data(data[:26 * 10])
    assert d.locked and d.bytes_wanted == 26
    d.receive_data(data[260:270])
    assert d.bytes_wanted == 16
    d.receive_data(data[270:286])
    assert d.bytes_wanted == 26
    d.receive_data(b"\x00\x00")  # no marker: the lock goes, and every byte matters again
    assert not d.locked and d.bytes_wanted == 1

    c = StreamDecoder(source="rc", confirm=True)
    c.receive_data(data[:26 * 10])
    assert c.locked and c.held == 1  # the last packet waits for the next one's header
    assert c.bytes_wanted == HEADER


class _GeneralOnly(StreamDecoder):
    """Never takes the short live path: the reference it is held to."""

    def _next_in_step(self, data, rx_time_ns):  # type: ignore[no-untyped-def]
        return None


class _CountsShortcuts(StreamDecoder):
    """Counts the reads the short live path carried, so a test knows it was exercised."""

    shortcuts = 0

    def _next_in_step(self, data, rx_time_ns):  # type: ignore[no-untyped-def]
        events = super()._next_in_step(data, rx_time_ns)
        self.shortcuts += events is not None
        return events


def _state(d: StreamDecoder) -> tuple:
    """Everything the decoder shows of itself: what two decoders that agree here will go on
    doing alike, as the events after every later read then check."""
    s = d.stats
    return (d.locked, d.detected, d.team, d.next_seq, d.pending, d.held, d.buffered,
            d.bytes_wanted, d.phase_undecided, d.mode_changed_at, s.bytes_in, s.bytes_discarded,
            s.bytes_shared, dict(s.packets), s.locks, s.resyncs, s.candidates_rejected,
            s.team_changes, s.mode_changes, s.phases_undecided)


@pytest.mark.parametrize("source", slow_for(["auto", "rc", "oi"], slow=["rc", "oi"]))
@pytest.mark.parametrize("sim_source", ["rc", "oi"])
def test_the_short_live_path_leaves_what_the_general_path_leaves(source: str,
                                                                  sim_source: str) -> None:
    """Whole packets a read, the gateway's usual case, through the short path and through the
    general one alone: the same events and the same state after every read, across damage,
    noise and lost bytes that break and retake the lock."""
    from ifi_client.simulator import FaultInjector, Faults

    sim = Simulator(source=sim_source, seed=7)
    faults = FaultInjector(Faults(noise=0.02, drop=0.02, flip=0.02, marker=0.02), seed=3)
    rng = random.Random(f"{source}-{sim_source}")
    fast, general = _CountsShortcuts(source=source), _GeneralOnly(source=source)
    for i in range(3000):
        data = faults.apply(sim.packet(i))
        if rng.random() < 0.02:  # now and then a read that is not one packet
            data += sim.packet(10_000 + i)[:rng.randrange(1, 26)]
        t = 1_000 * i
        got, want = fast.receive_data(data, t), general.receive_data(data, t)
        assert got == want, i
        assert _state(fast) == _state(general), i
    assert fast.end_of_stream() == general.end_of_stream()
    assert _state(fast) == _state(general)
    if (source, sim_source) not in (("rc", "oi"), ("oi", "rc")):  # a layout that never locks
        assert fast.shortcuts > 1000  # the short path did carry the stream


class _HuntsEveryRead(StreamDecoder):
    """Hunts on every read and checks every run from its start, as before hunts waited for
    the bytes they need and remembered the runs they checked."""

    def _hunt_waits(self) -> bool:
        return False

    def _valid_run(self, p, limit, partial=False):  # type: ignore[no-untyped-def]
        self._forget_runs()
        return super()._valid_run(p, limit, partial)

    def _steps(self, p, count):  # type: ignore[no-untyped-def]
        self._forget_runs()
        return super()._steps(p, count)


_CAPTURES = Path(__file__).parent / "captures"


@pytest.mark.parametrize("capture", slow_for(sorted(p.name for p in _CAPTURES.glob("*.bin")),
                                             slow=["oi-idle-packet-number-constant-undecided.bin",
                                                   "oi-at-rest-every-port-unplugged-undecided.bin",
                                                   "oi-at-rest-every-port-unplugged-team-1234.bin"]))
def test_a_hunt_that_waits_for_bytes_decides_what_hunting_every_read_decides(
        capture: str) -> None:
    """Every capture in reads of 1 to 30 bytes: the same events after every read, and the same
    state, as a decoder that hunts on every read and checks every run afresh; so waiting
    for the bytes a hunt needs delays nothing and remembering runs changes no answer."""
    data = (_CAPTURES / capture).read_bytes()
    rng = random.Random(capture)
    for source in ("auto", "rc", "oi"):
        waits, every = StreamDecoder(source=source), _HuntsEveryRead(source=source)
        i = 0
        while i < len(data):
            n = rng.randint(1, 30)
            chunk = data[i:i + n]
            assert waits.receive_data(chunk, i) == every.receive_data(chunk, i), (source, i)
            assert _state(waits) == _state(every), (source, i)
            i += n
        assert waits.end_of_stream() == every.end_of_stream()
        assert _state(waits) == _state(every), source


def test_a_hunt_asks_for_the_bytes_it_waits_for() -> None:
    """Undecided rival phases: between the points where a check can go on, the decoder asks
    for more than one byte (a tty's VMIN), and never for more than a packet."""
    data = (_CAPTURES / "oi-idle-packet-number-constant-undecided.bin").read_bytes()
    d = StreamDecoder()
    wanted = []
    for i in range(len(data)):
        d.receive_data(data[i:i + 1], i)
        wanted.append(d.bytes_wanted)
    assert d.phase_undecided
    assert max(wanted) <= 26
    assert sum(w > 1 for w in wanted) > len(data) // 4


@pytest.mark.slow  # 150 random trials
def test_remembered_runs_and_steps_are_what_checking_afresh_gives() -> None:
    """The runs and packet-number steps a hunt remembers (and carries a packet on, as tied
    phases move) against the same checks made from scratch, on packets whose numbers step by
    one, by small steps, randomly or not at all, with noise between runs of them."""
    rng = random.Random(11)
    for trial in range(150):
        sim = Simulator(source=rng.choice(["rc", "oi"]), seed=trial)
        buf = bytearray()
        for i in range(rng.randint(4, 30)):
            packet = bytearray(sim.packet(i))
            packet[13] = rng.choice([i, 2 * i, 7, rng.randrange(256)]) & 0xFF
            buf += packet
            if rng.random() < 0.1:
                buf += bytes(rng.randrange(256) for _ in range(rng.randint(1, 30)))
        source = rng.choice(["auto", "rc", "oi"])
        remembering, afresh = StreamDecoder(source=source), _HuntsEveryRead(source=source)
        remembering._buf, afresh._buf = bytearray(buf), bytearray(buf)
        starts = [i for i in range(len(buf) - 1) if buf[i] == buf[i + 1] == 0xFF]
        for _ in range(40):
            p = rng.choice(starts)
            while p + 26 <= len(buf) and rng.random() < 0.8:  # a phase walked a packet on
                limit = rng.randint(1, 40)
                assert remembering._valid_run(p, limit) == afresh._valid_run(p, limit)
                count = min(rng.randint(1, 40), (len(buf) - p - 14) // 26 + 1)
                assert remembering._steps(p, count) == afresh._steps(p, count), (trial, p)
                p += 26
