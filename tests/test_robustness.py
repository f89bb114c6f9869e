"""Scored runs on damaged streams: what the decoder recovers against what was sent. The runs
with faults are statistics over minutes of telemetry: the slow tier."""

from __future__ import annotations

import functools

import pytest
from conftest import slow_for

from ifi_client.protocol.messages import Frame
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import FaultInjector, Faults, Simulator

PACKETS = 12_000  # ~5 minutes of telemetry


@functools.cache
def sent_packets(source: str, seed: int, count: int = PACKETS) -> tuple[bytes, ...]:
    sim = Simulator(source=source, seed=seed)
    return tuple(sim.packet(i) for i in range(count))


def score(source: str, faults: Faults, seed: int,
          count: int = PACKETS) -> tuple[float, int, int, int]:
    sent = sent_packets(source, seed, count)
    inj = FaultInjector(faults, seed=seed)
    stream = b"".join(inj.apply(p) for p in sent)
    d = StreamDecoder()
    out: list = []
    for i in range(0, len(stream), 4096):
        out += d.receive_data(stream[i:i + 4096])
    out += d.end_of_stream()
    got = [f.raw for f in out if isinstance(f, Frame)]
    intact = set(inj.intact)
    recall = len(intact & set(got)) / len(intact)
    sent_set = set(sent)
    false = sum(1 for g in got if g not in sent_set)
    dups = len(got) - len(set(got))
    return recall, false, dups, inj.damaged


@pytest.mark.slow
@pytest.mark.parametrize("source", ["rc", "oi"])
@pytest.mark.parametrize("faults", [
    Faults(noise=0.01), Faults(drop=0.005), Faults(marker=0.005), Faults(flip=0.005),
    Faults(noise=0.003, drop=0.002, flip=0.002, marker=0.002),
], ids=["noise", "drop", "marker", "flip", "mixed"])
def test_recovers_intact_packets_and_invents_nothing(source: str, faults: Faults) -> None:
    recall, false, dups, damaged = score(source, faults, seed=11)
    assert recall >= 0.999
    assert dups == 0
    # A frame that matches nothing sent can only come from a damaged packet read in lock.
    assert false <= damaged


@pytest.mark.slow
def test_heavy_damage_still_never_duplicates() -> None:
    recall, false, dups, damaged = score("oi", Faults(noise=0.03, drop=0.03, flip=0.03,
                                                      marker=0.03), seed=5)
    assert dups == 0
    assert recall >= 0.99
    assert false <= damaged


@pytest.mark.parametrize("count", slow_for([600, PACKETS], slow=[PACKETS]))
def test_clean_stream_is_perfect(count: int) -> None:
    recall, false, dups, damaged = score("rc", Faults(), seed=3, count=count)
    assert (recall, false, dups, damaged) == (1.0, 0, 0, 0)


# -- issue 8: what `decode` gives on the streams that once gave nothing, and on noisy ones -----

TARGET_FAULTS = Faults(noise=0.01, drop=0.005, flip=0.005, marker=0.003)


def decode_capture(tmp_path, data: bytes) -> list:
    from ifi_client.tools.decode import decode_file

    cap = tmp_path / "cap.bin"
    cap.write_bytes(data)
    frames: list = []
    decode_file(str(cap), frames.append)  # what `ifi-gateway decode` does: boundaries confirmed
    return frames


@pytest.mark.slow
@pytest.mark.parametrize("source", ["rc", "oi"])
@pytest.mark.parametrize("seed", [11, 12])
def test_decode_meets_the_noisy_targets(tmp_path, source: str, seed: int) -> None:
    sent = sent_packets(source, seed)
    inj = FaultInjector(TARGET_FAULTS, seed=seed)
    frames = decode_capture(tmp_path, b"".join(inj.apply(p) for p in sent))
    got = [f.raw for f in frames]
    intact = set(inj.intact)
    assert len(intact & set(got)) / len(intact) >= 0.999
    assert len(got) == len(set(got))
    # A flipped data bit cannot be seen without a checksum: those are counted apart.
    false = [g for g in got if g not in set(sent) and g not in set(inj.flipped)]
    assert len(false) <= 0.001 * len(got), len(false)


TABLE = {
    "packet-number-constant": Simulator(packet_numbers="constant"),
    "packet-number-counting-down": Simulator(packet_numbers="decrement"),
    "packet-number-shared-by-triplet": Simulator(packet_numbers="shared-by-triplet"),
    "packet-number-random": Simulator(packet_numbers="random"),
    "oi-ports-3-4-unplugged-packet-number-constant": Simulator(source="oi",
                                                               packet_numbers="constant"),
    "jumper-rc-then-oi-for-600-then-rc": Simulator(jumper=((600, "oi"), (1200, "rc"))),
}


@pytest.mark.parametrize("name", TABLE)
def test_the_streams_that_once_gave_nothing(tmp_path, name: str) -> None:
    from ifi_client.protocol.packet import decode_packet

    sim = TABLE[name]
    count = 1800 if name.startswith("jumper") else 2000
    sent = [sim.packet(i) for i in range(count)]
    frames = decode_capture(tmp_path, b"".join(sent))
    kinds = {}
    for i, raw in enumerate(sent):
        frame = decode_packet(raw, sim.mode_at(i) == "oi")
        assert frame is not None
        kinds[raw] = frame.FRAME
    assert [f.raw for f in frames] == sent  # every one, once, in order
    assert all(f.FRAME == kinds[f.raw] for f in frames)  # under its true kind


@pytest.mark.e2e
def test_serve_confirm_publishes_only_confirmed_boundaries(tmp_path) -> None:

    import zenoh
    from gwutil import (
        Collector,
        GatewayProc,
        client,
        free_port,
        router_config,
        serve_args,
        wait_for,
    )

    packets = [Simulator().packet(i) for i in range(60)]
    # Packet 20 loses a byte after its control bytes: the live path cannot see it in time.
    damaged = b"".join(packets[:20]) + packets[20][:17] + packets[20][18:] + b"".join(
        packets[21:])
    capture = tmp_path / "lost-byte.bin"
    capture.write_bytes(damaged)
    port = free_port()
    router = zenoh.open(router_config(port))
    gw = None
    try:
        with client(port) as c:
            got = Collector()
            c.subscribe("*", callback=got, history=False)  # a replay waits for a subscriber
            gw = GatewayProc(serve_args("--replay", str(capture), "--confirm", "--speed", "4",
                                        connect=port), tmp_path / "gw.log")
            wait_for(lambda: len(got.frames()) >= 59, timeout=30, what="59 frames")
            h = wait_for(lambda: (x := c.health("test-gw")) is not None
                         and x.source_state == "finished" and x, what="health: finished")
            assert [f.raw for f in got.frames()] == packets[:20] + packets[21:]
            assert h.mode_changes == 0 and h.phase_undecided is False
    finally:
        if gw is not None:
            gw.stop()
        router.close()


# -- issue 20: hard damage on the FF phase's own team --------------------------------------------

HARD_FAULTS = Faults(burst=0.03, lose=0.02, marker=0.01)


def hard_recall(source: str, seed: int, count: int, team: int = 4095,
                channel: int = 63) -> tuple[float, float]:
    """``decode`` (boundaries confirmed) on a stream with mostly-FF bursts of 3-60 bytes before
    3% of packets, 1-3 bytes lost inside 2% and a damaged marker on 1%: the recall of intact
    packets, and the share of output matching nothing sent."""
    sim = Simulator(source=source, team=team, channel=channel, seed=seed)
    sent = [sim.packet(i) for i in range(count)]
    inj = FaultInjector(HARD_FAULTS, seed=seed)
    data = b"".join(inj.apply(p) for p in sent)
    d = StreamDecoder(confirm=True)
    out: list = []
    for i in range(0, len(data), 4096):
        out += d.receive_data(data[i:i + 4096])
    out += d.end_of_stream()
    got = [f.raw for f in out if isinstance(f, Frame)]
    intact = set(inj.intact)
    sent_set = set(sent)
    return len(intact & set(got)) / len(intact), sum(g not in sent_set for g in got) / len(got)


def test_hard_damage_on_another_team_is_mostly_recovered() -> None:
    """The fast tier's small version: 1,500 OI packets of team 1234 under the hard faults."""
    recall, false = hard_recall("oi", 3, 1500, team=1234, channel=7)
    assert recall >= 0.995 and false <= 0.005


@pytest.mark.slow
@pytest.mark.parametrize("source", ["oi", "rc"])
def test_hard_damage_on_team_1234_meets_the_targets(source: str) -> None:
    recall, false = hard_recall(source, 11, PACKETS, team=1234, channel=7)
    assert recall >= 0.999 and false <= 0.001


@pytest.mark.slow
@pytest.mark.parametrize("source", ["oi", "rc"])
def test_hard_damage_on_team_4095_channel_63_meets_the_targets(source: str) -> None:
    """The FF phase's own team: a burst of FF bytes reads as its packets, and OI's unplugged
    ports as its markers; what tells them apart is the packet number (the sync rule)."""
    recall, false = hard_recall(source, 11, PACKETS)
    assert recall >= 0.999 and false <= 0.001


def test_hard_damage_on_team_4095_channel_63_is_mostly_recovered() -> None:
    """The fast tier's small version on the FF phase's team (90% recall before the rule)."""
    recall, false = hard_recall("oi", 3, 1500)
    assert recall >= 0.995 and false <= 0.005
