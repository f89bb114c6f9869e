"""``StreamDecoder.next_packet``, the gateway reader's one call a read: a read that is the next
packet in step is the item ``receive_data`` would return, and leaves the decoder as steady as it
was; anything else is None with nothing changed, and ``receive_data`` then takes the read."""

from __future__ import annotations

import random

import pytest

from ifi_client.protocol.layout import PACKET_SIZE
from ifi_client.protocol.stream import StreamDecoder, UndefinedFrameReceived
from ifi_client.simulator import FaultInjector, Faults, Simulator


def _state(d: StreamDecoder) -> tuple:
    s = d.stats
    return (d.locked, d.detected, d.team, d.next_seq, d.pending, d.held, d.buffered,
            d.bytes_wanted, d.timer(), s.bytes_in, s.bytes_discarded, s.bytes_shared,
            dict(s.packets), s.locks, s.resyncs, s.candidates_rejected, s.team_changes,
            s.mode_changes)


@pytest.mark.parametrize("source", ["auto", "rc", "oi"])
@pytest.mark.parametrize("sim_source", ["rc", "oi"])
def test_a_read_taken_by_next_packet_or_else_receive_data_gives_what_receive_data_gives(
        source: str, sim_source: str) -> None:
    sim = Simulator(source=sim_source, seed=11)
    faults = FaultInjector(Faults(noise=0.02, drop=0.02, flip=0.02, marker=0.02), seed=5)
    rng = random.Random(f"next-{source}-{sim_source}")
    live, reference = StreamDecoder(source=source), StreamDecoder(source=source)
    taken = 0
    for i in range(1500):
        data = faults.apply(sim.packet(i))
        if rng.random() < 0.02:  # now and then a read that is not one packet
            data += sim.packet(10_000 + i)[:rng.randrange(1, 26)]
        t = 1_000 * i
        before = _state(live)
        item = live.next_packet(data, t)
        if item is None:
            assert _state(live) == before, i  # nothing changed: the general path takes it
            got = live.receive_data(data, t)
        else:
            taken += 1
            got = [item]
            # As steady as before: nothing held, no timer, a whole packet wanted.
            assert live.timer() is None and live.bytes_wanted == PACKET_SIZE, i
        assert got == reference.receive_data(data, t), i
        assert _state(live) == _state(reference), i
    if (source, sim_source) not in (("rc", "oi"), ("oi", "rc")):  # a layout that never locks
        assert taken > 500  # the short path did carry much of the stream


def test_an_undefined_frame_in_step_is_its_event() -> None:
    d = StreamDecoder(source="rc")
    sim = Simulator(source="rc")
    d.receive_data(sim.stream(12))
    packet = bytearray(sim.packet(12))
    packet[11] |= 0x80  # frame-type bits 10: the undefined pair
    packet[7] &= 0xEF
    item = d.next_packet(bytes(packet), 5)
    assert isinstance(item, UndefinedFrameReceived) and item.raw == bytes(packet)
    assert d.stats.packets["undefined"] == 1


def test_a_confirming_decoder_never_takes_the_short_path() -> None:
    d = StreamDecoder(source="rc", confirm=True)
    sim = Simulator(source="rc")
    d.receive_data(sim.stream(12))
    assert d.next_packet(sim.packet(12), 0) is None
