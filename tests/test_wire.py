"""The table-driven wire forms (``ifi_client.protocol.wire``) write exactly the bytes of the
message objects: on every shared vector, and on random packets of every kind, every battery
scale the gateway accepts, and receive times and sequence numbers at each msgpack width."""

from __future__ import annotations

import csv
import io
import random

import pytest
from conftest import load_vectors

from gateway.export import csv_cells
from ifi_client.protocol import wire
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.messages import Frame, json_line
from ifi_client.protocol.packet import decode_packet

KINDS = ("oi", "legacy", "extended", "status")
# Each crosses a msgpack integer width (fixint, uint8, uint16, uint32, uint64).
NUMBERS = (0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**64 - 1)
TYPE_BITS = {"legacy": (0, 0), "extended": (0, 1), "status": (1, 1)}  # (CTRL_C b7, CTRL_A b4)


def random_packet(rng: random.Random, kind: str) -> bytes:
    p = bytearray(rng.randbytes(26))
    p[0] = p[1] = 0xFF
    if rng.random() < 0.3:  # the breaker panel bytes: often all clear on a robot
        for o in (8, 10, 12, 14):
            p[o] = 0
    if kind != "oi":
        c7, a4 = TYPE_BITS[kind]
        p[11] = p[11] & 0x7F | c7 << 7
        p[7] = p[7] & 0xEF | a4 << 4
    return bytes(p)


def csv_row(frame: Frame) -> bytes:
    out = io.StringIO()
    csv.writer(out, lineterminator="").writerow(csv_cells(frame))
    return out.getvalue().encode()


def check(raw: bytes, kind: str, seq: int, t: int, scale: float) -> None:
    frame = decode_packet(raw, kind == "oi", seq, t, scale)
    assert frame is not None and frame.FRAME == kind
    assert wire.msgpack_encoder(kind, scale)(raw, seq, t) == frame.to_msgpack()
    assert wire.json_encoder(kind, scale)(raw, seq, t) == json_line(frame)
    assert wire.json_encoder(kind, scale, True)(raw, seq, t) == json_line(frame) + b"\n"
    assert wire.csv_encoder(kind, scale)(raw, seq, t) == csv_row(frame)
    assert wire.csv_encoder(kind, scale, end=b"\r\n")(raw, seq, t) == csv_row(frame) + b"\r\n"


@pytest.mark.parametrize("kind", KINDS)
def test_every_vector_encodes_to_the_same_bytes(kind: str) -> None:
    cases = load_vectors(kind)
    assert cases
    for case in cases:
        check(bytes.fromhex(case["raw"]), kind, case["seq"], case["rx_time_ns"],
              DEFAULT_BATTERY_SCALE)


SCALES = (DEFAULT_BATTERY_SCALE, 0.1, 1.0, 1e-6, 0.0625)


# Building one scale's encoders costs more than encoding thousands of packets with them: the
# fast tier tries the default scale and one far from it.
@pytest.mark.parametrize(("count", "scales"), [
    (300, (DEFAULT_BATTERY_SCALE, 1e-6)),
    pytest.param(3000, SCALES, marks=pytest.mark.slow)], ids=["300", "3000"])
@pytest.mark.parametrize("kind", KINDS)
def test_random_packets_encode_to_the_same_bytes(kind: str, count: int,
                                                 scales: tuple[float, ...]) -> None:
    rng = random.Random(f"wire-{kind}")
    for i in range(count):
        check(random_packet(rng, kind), kind, rng.choice(NUMBERS), rng.choice(NUMBERS),
              scales[i % len(scales)])


def test_the_breaker_cache_stays_bounded_and_right() -> None:
    rng = random.Random("breakers")
    enc = wire.msgpack_encoder("extended", DEFAULT_BATTERY_SCALE)
    for _ in range(wire._Tables.LIMIT * 2 + 10):
        raw = random_packet(rng, "extended")
        assert enc(raw, 1, 2) == decode_packet(raw, False, 1, 2).to_msgpack()
    tables = [v for v in enc.__globals__.values() if isinstance(v, wire._Tables)]
    assert len(tables) == 1 and len(tables[0]) <= wire._Tables.LIMIT


def test_an_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown frame kind"):
        wire.msgpack_encoder("undefined", DEFAULT_BATTERY_SCALE)


@pytest.mark.parametrize("kind", (*KINDS, "undefined"))
def test_raw_messages_encode_to_the_same_bytes(kind: str) -> None:
    from ifi_client.protocol.messages import RawPacket

    rng = random.Random(f"raw-{kind}")
    for _ in range(500):
        raw = random_packet(rng, "legacy")
        team = (raw[7] & 15) << 8 | raw[9]
        seq, t = rng.choice(NUMBERS), rng.choice(NUMBERS)
        assert wire.raw_encoder(kind)(raw, seq, t) == RawPacket(seq, t, kind, team,
                                                                raw).to_msgpack()


def test_a_decoder_building_json_lines_writes_what_the_frames_would() -> None:
    from ifi_client.protocol.stream import StreamDecoder
    from ifi_client.simulator import Simulator

    for source in ("rc", "oi"):
        data = Simulator(source=source).stream(300)
        for confirm in (False, True):
            objects = StreamDecoder(confirm=confirm)
            lines = StreamDecoder(confirm=confirm, build=wire.json_lines(DEFAULT_BATTERY_SCALE))
            want = [json_line(f) + b"\n" for i in range(0, len(data), 100)
                    for f in objects.receive_data(data[i:i + 100], i) if isinstance(f, Frame)]
            got = [x for i in range(0, len(data), 100)
                   for x in lines.receive_data(data[i:i + 100], i) if type(x) is bytes]
            want += [json_line(f) + b"\n" for f in objects.end_of_stream()
                     if isinstance(f, Frame)]
            got += [x for x in lines.end_of_stream() if type(x) is bytes]
            assert len(want) > 250 and got == want
            assert lines.stats.packets == objects.stats.packets


@pytest.mark.parametrize("kind", KINDS)
def test_every_frame_starts_with_its_prefix(kind: str) -> None:
    raw = random_packet(random.Random(kind), kind)
    payload = wire.msgpack_encoder(kind, DEFAULT_BATTERY_SCALE)(raw, 300, 2**40)
    prefix = wire.msgpack_prefix(kind)
    assert payload.startswith(prefix) and payload[len(prefix):].startswith(b"\xcd\x01\x2c")


@pytest.mark.parametrize("kind", KINDS)
def test_a_packet_encoder_makes_the_team_and_both_messages(kind: str) -> None:
    rng = random.Random(f"packet-{kind}")
    encode = wire.packet_encoder(kind, DEFAULT_BATTERY_SCALE)
    for _ in range(300):
        raw = random_packet(rng, kind)
        seq, t = rng.choice(NUMBERS), rng.choice(NUMBERS)
        assert encode(raw, seq, t) == (
            (raw[7] & 15) << 8 | raw[9], kind,
            wire.msgpack_encoder(kind, DEFAULT_BATTERY_SCALE)(raw, seq, t),
            wire.raw_encoder(kind)(raw, seq, t))
