"""Regenerate ``schemas/vectors/*.json`` from the Python decoder.

The vectors are the contract between languages: once committed, a change to them is a change
of the wire format and must be deliberate. Run ``python tools/make_vectors.py`` and review the
diff. The hand-checked unit tests in ``tests/test_protocol.py`` pin the decoder itself, so the
vectors do not merely agree with whatever the code does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgpack

from ifi_client import __version__
from ifi_client.protocol import keys
from ifi_client.protocol.messages import Frame, Health, RawPacket, ReplayState, json_dict
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.stream import Event, StreamDecoder
from ifi_client.simulator import FaultInjector, Faults, Simulator

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "schemas" / "vectors"
T0 = 1_765_000_000_000_000_000  # a fixed receive time for every vector


def packet(team: int = 1234, channel: int = 7, pn: int = 0, kind: str = "legacy",
           body: dict[int, int] | None = None, fill: int = 0) -> bytes:
    """A packet from scratch: ``body`` maps 0-based offsets to values."""
    p = bytearray([fill] * 26)
    p[0] = p[1] = 0xFF
    bit_a, bit_c = {"legacy": (0, 0), "extended": (1, 0), "status": (1, 1), "undefined": (0, 1),
                    "oi": (0, 0)}[kind]
    p[7] = bit_a << 4 | team >> 8
    p[9] = team & 0xFF
    p[11] = bit_c << 7 | channel
    p[13] = pn
    for off, v in (body or {}).items():
        p[off] = v
    return bytes(p)


def frame_case(name: str, raw: bytes, source: str, seq: int = 0,
               note: str = "") -> dict[str, Any]:
    frame = decode_packet(raw, source == "oi", seq, T0 + seq)
    assert frame is not None, name
    case = {"name": name, "source": source, "raw": raw.hex(), "seq": seq, "rx_time_ns": T0 + seq,
            "message": json_dict(frame), "msgpack": frame.to_msgpack().hex()}
    if note:
        case["note"] = note
    return case


def write(name: str, description: str, cases: list[dict[str, Any]]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    doc = {"description": description, "cases": cases}
    (OUT / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")


def frames() -> None:
    rc = Simulator(source="rc", team=1234, channel=7)
    oi = Simulator(source="oi", team=1234, channel=7)
    by_kind: dict[str, list[dict[str, Any]]] = {"legacy": [], "extended": [], "status": [],
                                                 "oi": []}
    for i in (0, 1, 2, 3, 4, 5, 301, 302, 303, 751, 752, 753):
        f = decode_packet(rc.packet(i), False)
        assert f is not None
        by_kind[f.FRAME].append(frame_case(f"simulator-rc-{i}", rc.packet(i), "rc", i))
    for i in (0, 1, 500, 1234):
        by_kind["oi"].append(frame_case(f"simulator-oi-{i}", oi.packet(i), "oi", i))

    lg = by_kind["legacy"]
    lg.append(frame_case("pwm-1-to-14-distinct", packet(body={
        2: 1, 4: 2, 6: 3, 8: 4, 10: 5, 12: 6, 14: 7, 16: 8, 18: 9, 20: 10, 21: 11, 22: 12,
        23: 13, 24: 14}), "rc", note="PWM n holds n: pins the PWM byte order"))
    lg.append(frame_case("pwms-at-255", packet(fill=0xFF, kind="legacy", body={
        3: 0, 5: 0, 19: 0, 25: 0}), "rc", note="FF FF inside the data"))
    for bit in range(8):
        lg.append(frame_case(f"led1-bit{bit}", packet(body={19: 1 << bit}), "rc"))
    for bit in range(3):
        lg.append(frame_case(f"led2-bit{bit}", packet(body={3: 1 << bit}), "rc"))
    for bit in range(8):
        lg.append(frame_case(f"aux-bit{bit}", packet(body={25: 1 << bit}), "rc"))
    lg.append(frame_case("team-4095-channel-63", packet(team=4095, channel=63), "rc"))
    lg.append(frame_case("team-0-channel-0", packet(team=0, channel=0), "rc"))
    lg.append(frame_case("moding-bits-set", packet(body={7: 0xE4, 11: 0x47}), "rc",
                         note="CTRL_A bits 7-5 and CTRL_C bit 6 are published raw"))

    ex = by_kind["extended"]
    for n, (d1, d2, d3, d4) in {1: (0x80, 0, 0, 1), 8: (0x80, 0, 0, 0x80), 9: (0x80, 0, 1, 0),
                                17: (0x80, 1, 0, 0), 25: (0x81, 0, 0, 0),
                                28: (0x88, 0, 0, 0)}.items():
        ex.append(frame_case(f"breaker-{n}-tripped", packet(kind="extended", body={
            16: n, 8: d1, 10: d2, 12: d3, 14: d4}), "rc"))
    ex.append(frame_case("breakers-many", packet(kind="extended", body={
        8: 0x8F, 10: 0xFF, 12: 0x81, 14: 0x11}), "rc"))
    ex.append(frame_case("d1-upper-bits-not-breakers", packet(kind="extended", body={8: 0x70}),
                         "rc", note="D1 bits 4-6 are not breakers; bit 7 clear: no alarm"))
    ex.append(frame_case("user-bytes-1-to-6-distinct", packet(kind="extended", body={
        16: 1, 5: 2, 8: 3, 10: 4, 12: 5, 14: 6, 2: 15, 4: 16, 22: 0xC1, 23: 0xC2, 24: 0xC3}),
        "rc", note="user byte n holds n; PWM15/16 hold 15/16; config1, user cmd, config2"))
    ex.append(frame_case("zero-bytes-not-zero", packet(kind="extended", body={6: 4, 18: 4,
                                                                              20: 4}), "rc",
                         note="bytes the note calls zero can be anything; never reject"))

    st = by_kind["status"]
    for raw_v in (0, 1, 128, 200, 209, 255):
        st.append(frame_case(f"main-battery-{raw_v}", packet(kind="status", body={
            16: raw_v, 18: 255 - raw_v}), "rc"))
    st.append(frame_case("error-codes", packet(kind="status", body={
        6: 0x21, 22: 0x11, 23: 0x22, 24: 0x33, 5: 0x44}), "rc"))

    o = by_kind["oi"]
    o.append(frame_case("oi-axes-distinct", packet(kind="oi", body={
        4: 11, 12: 12, 19: 13, 23: 14, 2: 21, 10: 22, 18: 23, 22: 24,
        8: 31, 16: 32, 21: 33, 25: 34, 6: 41, 14: 42, 20: 43, 24: 44}), "oi",
        note="port p axis k holds 10*p+k (x=1, y=2, wheel=3, aux=4)"))
    for bit in range(8):
        o.append(frame_case(f"oi-switches-a-bit{bit}", packet(kind="oi", body={3: 1 << bit}),
                            "oi"))
        o.append(frame_case(f"oi-switches-b-bit{bit}", packet(kind="oi", body={5: 1 << bit}),
                            "oi"))
    o.append(frame_case("oi-unplugged-ports", packet(kind="oi", fill=0xFF, body={
        3: 0, 5: 0}), "oi", note="every axis 255"))
    o.append(frame_case("oi-status-like-type-bits", packet(kind="status", fill=0x7F), "oi",
                        note="an OI packet whose constant type bits look like Status"))

    descriptions = {
        "legacy": "RC -> OI Legacy frames: raw packet, decoded message, canonical msgpack",
        "extended": "RC -> OI Extended frames, breaker panel cases",
        "status": "RC -> OI Status frames, battery scale 15.64/256",
        "oi": "OI -> RC packets (joysticks)",
    }
    for kind, cases in by_kind.items():
        write(kind, descriptions[kind], cases)


def raw_and_health() -> None:
    rc = Simulator(source="rc")
    cases = []
    for i in range(3):
        raw = rc.packet(i)
        f = decode_packet(raw, False)
        assert f is not None
        msg = RawPacket(seq=i, rx_time_ns=T0 + i, frame=f.FRAME, team=f.team, raw=raw)
        j = msg.to_dict()
        j["raw"] = raw.hex()
        cases.append({"name": f"raw-{f.FRAME}", "message": j, "msgpack": msg.to_msgpack().hex()})
    write("raw", "<prefix>/<team>/raw messages", cases)

    h = Health(
        name="robot-pc-ttyUSB0", version=__version__, time_ns=T0, uptime_s=12.5,
        source="/dev/ttyUSB0", source_state="open", source_error="", detected_mode="rc",
        locked=True, team=1234, teams_seen=(1234,), bytes_read=12480, bytes_discarded=13,
        packets={"oi": 0, "legacy": 160, "extended": 160, "status": 160, "undefined": 0},
        rates_hz={"oi": 0.0, "legacy": 12.7, "extended": 12.7, "status": 12.75},
        expected_rates_hz={"oi": 0.0, "legacy": 12.72, "extended": 12.72, "status": 12.72},
        resyncs=0, candidates_rejected=0, team_changes=0, undefined_frames=0, reconnects=0,
        published=2880, recording="", mode_changes=2, mode_changed_ns=T0 - 5 * 10**9,
        phase_undecided=False, serial_low_latency=True, latency_timer_ms=1,
    )
    h2 = Health(
        name="lab", version=__version__, time_ns=T0 + 10**9, uptime_s=3.0,
        source="/dev/ttyUSB0", source_state="reconnecting",
        source_error="device reports readiness to read but returned no data",
        detected_mode="", locked=False, team=-1, teams_seen=(), bytes_read=0,
        bytes_discarded=0,
        packets={"oi": 0, "legacy": 0, "extended": 0, "status": 0, "undefined": 0},
        rates_hz={}, expected_rates_hz={}, resyncs=0, candidates_rejected=0, team_changes=0,
        undefined_frames=0, reconnects=2, published=3, recording="/var/log/ifi/x.ifirec",
        serial_low_latency=False, latency_timer_ms=None,
    )
    h3 = Health(**{**h.to_dict(), "teams_seen": (1234,), "recording": "",
                   "recording_error": "/var/lib/ifi/robot-pc-20261214T221500-001.ifirec: "
                                      "No space left on device; recording stopped"})
    h4 = Health(**{**h.to_dict(), "teams_seen": (1234,), "source": "replay:match-3.ifirec",
                   "serial_low_latency": None, "latency_timer_ms": None,
                   "replay": ReplayState(state="paused", position=1200, length=4800,
                                         offset_s=30.125, duration_s=121.5, speed=0.5,
                                         control=True)})
    write("health", "<prefix>/gateway/<name>/health messages", [
        {"name": "healthy-rc", "message": h.to_dict(), "msgpack": h.to_msgpack().hex()},
        {"name": "device-lost", "message": h2.to_dict(), "msgpack": h2.to_msgpack().hex()},
        {"name": "recording-failed", "message": h3.to_dict(), "msgpack": h3.to_msgpack().hex()},
        {"name": "replay-paused", "message": h4.to_dict(), "msgpack": h4.to_msgpack().hex()},
    ])


def _outputs(items: list) -> list[dict[str, Any]]:
    out = []
    for item in items:
        if isinstance(item, Frame):
            out.append({"frame": item.FRAME, "seq": item.seq, "raw": item.raw.hex()})
        elif type(item).__name__ == "UndefinedFrameReceived":
            out.append({"frame": "undefined", "seq": item.seq, "raw": item.raw.hex()})
    return out


def _event_names(items: list) -> list[str]:
    return [type(i).__name__ for i in items if isinstance(i, Event) and not isinstance(i, Frame)
            and type(i).__name__ != "BytesDiscarded"]


def stream_case(name: str, chunks: list[bytes], source: str = "auto",
                note: str = "", confirm: bool = False, team: int | None = None,
                channel: int | None = None) -> dict[str, Any]:
    d = StreamDecoder(source=source, confirm=confirm, team=team, channel=channel)
    items: list = []
    for c in chunks:
        items += d.receive_data(c)
    items += d.end_of_stream()
    s = d.stats
    hints = {k: v for k, v in (("team", team), ("channel", channel)) if v is not None}
    return {
        "name": name, "note": note, "source": source, "confirm": confirm, **hints,
        "chunks": [c.hex() for c in chunks],
        "frames": _outputs(items),
        "events": _event_names(items),
        "stats": {"bytes_in": s.bytes_in, "bytes_discarded": s.bytes_discarded,
                  "bytes_shared": s.bytes_shared, "packets": dict(s.packets),
                  "resyncs": s.resyncs, "team_changes": s.team_changes,
                  "mode_changes": s.mode_changes, "phases_undecided": s.phases_undecided},
        "detected": d.detected or "",
    }


def streams() -> None:
    rc = Simulator(source="rc")
    oi = Simulator(source="oi")
    r = [rc.packet(i) for i in range(12)]
    o = [oi.packet(i) for i in range(12)]
    cases = [
        stream_case("clean-rc-whole", [b"".join(r)], note="one chunk"),
        stream_case("clean-rc-split-odd", [b"".join(r)[i:i + 7] for i in range(0, 312, 7)]),
        stream_case("clean-oi", [b"".join(o)], note="auto detects oi after 6 packets"),
        stream_case("fixed-rc", [b"".join(r[:4])], "rc", note="fixed mode: no detection wait"),
        stream_case("start-mid-packet", [b"".join(r)[13:]]),
        stream_case("leading-garbage", [b"\x00\x12\xff\x34\xff\xff\x01" + b"".join(r)]),
        stream_case("ff-trap-oi-unplugged", [b"".join(o)],
                    note="ports 3 and 4 unplugged: FF FF at offsets 20, 24 in every packet"),
        stream_case("ff-trap-rc-pwm", [b"".join(r)],
                    note="PWM 11 and 12 at 255: FF FF at offset 21 in every Legacy frame"),
        stream_case("false-marker-hides-packet",
                    [b"\xff\xff\x01\x02" + b"".join(r)],
                    note="a marker 4 bytes before a real packet; the real one is kept"),
        stream_case("truncated-packet", [b"".join(r[:5]) + r[5][:17] + b"".join(r[6:])],
                    note="packet 5 cut short; the rest recovered"),
        stream_case("noise-burst", [b"".join(r[:6]) + bytes(range(200, 240)) + b"".join(r[6:])]),
        stream_case("dropped-byte", [b"".join(r[:6]) + r[6][:10] + r[6][11:] + b"".join(r[7:])],
                    note="the damaged packet is emitted shifted: nothing can tell in time"),
        stream_case("damaged-marker", [b"".join(r[:6]) + b"\xff\xfe" + r[6][2:]
                                       + b"".join(r[7:])]),
        stream_case("team-change", [b"".join(r[:6]) + b"".join(
            Simulator(source="rc", team=321).packet(i) for i in range(6, 18))],
            note="another robot: 8 packets of proof before the keys follow"),
        stream_case("undefined-frame-type", [b"".join(r[:6]) + packet(pn=6, kind="undefined")
                                             + b"".join(r[7:])], "rc",
                    note="reported in sync, not dropped, not crashed on"),
        stream_case("pure-ff", [b"\xff" * 400], note="no frames from a line of FF"),
        stream_case("all-zero", [bytes(400)]),
        stream_case("partial-only", [r[0][:20]], note="nothing yet"),
    ]
    inj = FaultInjector(Faults(noise=0.1, drop=0.05, flip=0.05, marker=0.05), seed=7)
    noisy = b"".join(inj.apply(rc.packet(i)) for i in range(60))
    cases.append(stream_case("noisy-60", [noisy[i:i + 50] for i in range(0, len(noisy), 50)],
                             note="simulator faults, seed 7"))
    def sim_stream(count: int, **kw: Any) -> bytes:
        return Simulator(**kw).stream(count)

    cases += [
        stream_case("packet-number-constant", [sim_stream(24, packet_numbers="constant")],
                    note="no counting: locks on the long chain (16 packets)"),
        stream_case("packet-number-decrements", [sim_stream(24, packet_numbers="decrement")]),
        stream_case("packet-number-shared-by-triplet",
                    [sim_stream(24, packet_numbers="shared-by-triplet")]),
        stream_case("packet-number-random", [sim_stream(24, packet_numbers="random")]),
        stream_case("oi-unplugged-packet-number-constant",
                    [sim_stream(140, source="oi", packet_numbers="constant")],
                    note="rival phases in the unplugged ports' FF bytes, decided by the data"),
        stream_case("jumper-rc-oi-rc",
                    [sim_stream(90, jumper=((30, "oi"), (60, "rc")))],
                    note="the layout follows the jumper both ways; nothing under the wrong kind"),
        stream_case("team-4095-channel-63", [sim_stream(24, team=4095, channel=63)],
                    note="the FF phase's numbers: legal, proven by counting"),
        stream_case("legacy-only-rc", [sim_stream(12, order=("legacy",))], "rc",
                    note="RC firmware before 2004: Legacy frames alone"),
        stream_case("order-status-legacy-extended",
                    [sim_stream(24, order=("status", "legacy", "extended"))]),
        stream_case("confirm-dropped-byte",
                    [b"".join(r[:6]) + r[6][:10] + r[6][11:] + b"".join(r[7:])], confirm=True,
                    note="the packet that lost a byte is dropped, not emitted shifted"),
        stream_case("confirm-noisy-60", [noisy[i:i + 50] for i in range(0, len(noisy), 50)],
                    confirm=True, note="simulator faults, seed 7, boundaries confirmed"),
        stream_case("phase-undecided", [(b"\xff" * 25 + b"\x00") * 200],
                    note="24 equally valid phases: none is published"),
        stream_case("order-legacy-extended-legacy-status",
                    [sim_stream(24, order=("legacy", "extended", "legacy", "status"))],
                    note="any cycle of frame types: every packet RC, none held"),
        stream_case("order-legacy-legacy-extended-status",
                    [sim_stream(24, order=("legacy", "legacy", "extended", "status"))],
                    note="a type twice running: the learned cycle explains the repeat"),
        stream_case("jumper-rc-to-oi-after-legacy",
                    [sim_stream(36, jumper=((30, "oi"),))],
                    note="the first OI packet repeats the last Legacy frame's type: held, then "
                         "decided OI by the next"),
        stream_case("alternating-layouts",
                    [b"".join(Simulator(source="oi").packet(i) if i % 2 == 0
                              else Simulator().packet(i) for i in range(40))],
                    note="OI and RC packets every other packet: each in its own layout once "
                         "the shape shows"),
        stream_case("oi-at-rest-team-hint",
                    [Simulator(source="oi", unplugged=(1, 2, 3, 4),
                               packet_numbers="constant").packet(0) * 40], team=1234,
                    note="every packet the same: the team hint settles the phases at once"),
    ]
    # The FF phase's own team (issue 20): FF bytes forge its header, not its packet numbers.
    f_oi = [Simulator(source="oi", team=4095, channel=63).packet(i) for i in range(40)]
    f_rc = [Simulator(team=4095, channel=63).packet(i) for i in range(24)]
    burst = b"\xff" * 17 + b"\x3a" + b"\xff" * 22

    def marker_damaged(p: bytes) -> bytes:
        return b"\xff\xfe" + p[2:]

    cases += [
        stream_case("ff-team-burst-where-due",
                    [b"".join(f_oi[:12]) + burst + b"".join(f_oi[12:24])],
                    note="team 4095: a burst of FF bytes where packet 12 was due reads as one; "
                         "its number does not count, so it is not a packet"),
        stream_case("ff-team-burst-where-due-rc-confirm",
                    [b"".join(f_rc[:12]) + burst + b"".join(f_rc[12:])], confirm=True,
                    note="the same in RC, boundaries confirmed: the packet before it is whole"),
        stream_case("ff-team-relock-between-bursts",
                    [b"".join(f_oi[:10]) + burst + b"".join(f_oi[10:14]) + burst
                     + b"".join(f_oi[14:24])], confirm=True,
                    note="4 packets between two bursts: re-locked on 3 that carry on the count"),
        stream_case("ff-team-two-damaged-markers",
                    [b"".join(f_oi[:10]) + marker_damaged(f_oi[10]) + b"".join(f_oi[11:15])
                     + marker_damaged(f_oi[15]) + b"".join(f_oi[16:])],
                    note="the unplugged ports' FF FF two bytes early is no phase: the proven "
                         "team's packets run inside it"),
        stream_case("ff-team-confirm-borrowed-byte",
                    [b"".join(f_oi[:8]) + marker_damaged(f_oi[8]) + f_oi[9] + f_oi[10][:5]
                     + f_oi[10][6:] + b"".join(f_oi[11:24])], confirm=True,
                    note="packet 10 lost byte 5; the window a byte early, made whole with "
                         "packet 9's last FF, is dropped: 9's next marker is where it was due"),
    ]
    write("stream", "chunked byte streams -> the frames (seq, kind, raw) a decoder must emit, "
          "the events (BytesDiscarded omitted) and final counters, after end_of_stream()", cases)


#: The word each client's error must contain for each invalid vector: the field at fault, or
#: what is wrong when no one field is (both languages are held to it).
INVALID_FAULT = {
    "not-msgpack": "msgpack", "truncated-map": "msgpack", "not-a-map": "map",
    "missing-team": "team", "team-is-a-string": "team", "unknown-frame-kind": "frame",
    "kind-mismatch": "frame", "leds-missing-key": "leds", "team-out-of-range": "team",
    "channel-out-of-range": "channel", "byte-out-of-range": "led1", "raw-wrong-length": "raw",
    "moding-disagrees-with-ctrl": "moding_a", "missing-moding": "moding_c",
    "pwm-too-short": "pwm", "breaker-number-out-of-range": "breakers_tripped",
    "health-field-wrong-type": "bytes_read", "health-teams-not-a-list": "teams_seen",
    "health-packets-wrong-keys": "packets", "health-rate-not-a-number": "rates_hz",
    "health-missing-extra": "extra", "moding-is-a-bool": "moding_a",
    "raw-unknown-frame": "frame", "volts-zero-for-nonzero-raw": "main_battery_volts",
    "volts-nan": "main_battery_volts", "volts-infinite": "backup_battery_volts",
    "volts-negative": "main_battery_volts", "volts-scale-over-bound": "main_battery_volts",
    "volts-scales-differ": "volts", "field-disagrees-with-raw": "main_battery_raw",
    "pwm-disagrees-with-raw": "pwm", "oi-port-disagrees-with-raw": "ports",
    "team-disagrees-with-raw": "team", "team-disagrees-with-key": "team",
    "raw-without-marker": "marker", "type-bits-disagree-with-kind": "raw",
    "padded-over-size-bound": "bound", "raw-team-disagrees-with-packet": "team",
    "raw-frame-disagrees-with-type-bits": "frame", "raw-packet-without-marker": "marker",
    "raw-team-disagrees-with-key": "team", "health-uptime-nan": "uptime_s",
    "health-rate-infinite": "rates_hz", "health-rate-unknown-kind": "rates_hz",
    "health-extra-holds-bytes": "extra", "health-extra-holds-nan": "extra",
    "health-extra-nested": "extra", "health-name-disagrees-with-key": "name",
    "health-padded-over-size-bound": "bound",
    "health-low-latency-not-a-bool": "serial_low_latency",
    "health-latency-timer-negative": "latency_timer_ms",
    "health-replay-unknown-state": "state", "health-replay-position-past-length": "position",
    "health-replay-speed-nan": "speed", "health-replay-missing-length": "length",
}


def invalid() -> None:
    good = decode_packet(Simulator().packet(0), False)
    assert good is not None
    d = good.to_dict()
    legacy_frame = decode_packet(Simulator().packet(2), False)
    extended_frame = decode_packet(Simulator().packet(1), False)
    assert legacy_frame is not None and extended_frame is not None
    legacy, extended = legacy_frame.to_dict(), extended_frame.to_dict()
    health_cases = json.loads((OUT / "health.json").read_text())["cases"]
    health = health_cases[0]["message"]
    replay = next(c["message"]["replay"] for c in health_cases if c["message"].get("replay"))

    def variant(**changes: Any) -> str:
        v = dict(d)
        for k, val in changes.items():
            if val is None:
                v.pop(k)
            else:
                v[k] = val
        return msgpack.packb(v, use_bin_type=True).hex()

    cases = [
        {"name": "not-msgpack", "kind": "status", "msgpack": "c1"},
        {"name": "truncated-map", "kind": "status", "msgpack": good.to_msgpack()[:-5].hex()},
        {"name": "not-a-map", "kind": "status", "msgpack": msgpack.packb([1, 2, 3]).hex()},
        {"name": "missing-team", "kind": "status", "msgpack": variant(team=None)},
        {"name": "team-is-a-string", "kind": "status", "msgpack": variant(team="1234")},
        {"name": "unknown-frame-kind", "kind": "status", "msgpack": variant(frame="bogus")},
        {"name": "kind-mismatch", "kind": "legacy", "msgpack": good.to_msgpack().hex(),
         "note": "a status frame where a legacy one was expected"},
        {"name": "leds-missing-key", "kind": "status",
         "msgpack": variant(leds={k: v for k, v in d["leds"].items() if k != "switch3"})},
        {"name": "team-out-of-range", "kind": "status", "msgpack": variant(team=5000)},
        {"name": "channel-out-of-range", "kind": "status", "msgpack": variant(channel=64)},
        {"name": "byte-out-of-range", "kind": "status", "msgpack": variant(led1=256)},
        {"name": "raw-wrong-length", "kind": "status", "msgpack": variant(raw=b"\xff\xff")},
        {"name": "moding-disagrees-with-ctrl", "kind": "status",
         "msgpack": variant(moding_a=0)},
        {"name": "missing-moding", "kind": "status", "msgpack": variant(moding_c=None)},
        {"name": "pwm-too-short", "kind": "legacy",
         "msgpack": msgpack.packb({**legacy, "pwm": [1, 2]}, use_bin_type=True).hex()},
        {"name": "breaker-number-out-of-range", "kind": "extended",
         "msgpack": msgpack.packb({**extended, "breakers_tripped": [29]},
                                  use_bin_type=True).hex()},
        {"name": "health-field-wrong-type", "kind": "health",
         "msgpack": msgpack.packb({**health, "bytes_read": "lots"}, use_bin_type=True).hex()},
        {"name": "health-teams-not-a-list", "kind": "health",
         "msgpack": msgpack.packb({**health, "teams_seen": 5}, use_bin_type=True).hex()},
        {"name": "health-packets-wrong-keys", "kind": "health",
         "msgpack": msgpack.packb({**health, "packets": {"bogus": 1}}, use_bin_type=True).hex()},
        {"name": "health-rate-not-a-number", "kind": "health",
         "msgpack": msgpack.packb({**health, "rates_hz": {"oi": "x"}}, use_bin_type=True).hex()},
        {"name": "health-missing-extra", "kind": "health",
         "msgpack": msgpack.packb({k: v for k, v in health.items() if k != "extra"},
                                  use_bin_type=True).hex()},
        {"name": "moding-is-a-bool", "kind": "status", "msgpack": variant(moding_a=True)},
        {"name": "health-low-latency-not-a-bool", "kind": "health",
         "msgpack": _pack_hex({**health, "serial_low_latency": "yes"})},
        {"name": "health-latency-timer-negative", "kind": "health",
         "msgpack": _pack_hex({**health, "latency_timer_ms": -1})},
        {"name": "health-replay-unknown-state", "kind": "health",
         "msgpack": _pack_hex({**health, "replay": {**replay, "state": "rewinding"}})},
        {"name": "health-replay-position-past-length", "kind": "health",
         "msgpack": _pack_hex({**health, "replay": {**replay, "position": replay["length"] + 1}})},
        {"name": "health-replay-speed-nan", "kind": "health",
         "msgpack": _pack_hex({**health, "replay": {**replay, "speed": float("nan")}})},
        {"name": "health-replay-missing-length", "kind": "health",
         "msgpack": _pack_hex({**health, "replay": {k: v for k, v in replay.items()
                                                    if k != "length"}})},
        {"name": "raw-unknown-frame", "kind": "raw",
         "msgpack": msgpack.packb({"seq": 1, "rx_time_ns": 2, "frame": "bogus", "team": 3,
                                   "raw": bytes(26)}, use_bin_type=True).hex()},
    ]
    cases += _hostile(good, health)
    for c in cases:
        c["fault"] = INVALID_FAULT[c["name"]]
    write("invalid", "payloads every client must reject with an error naming the problem; "
          "`team` and `gateway`, where given, are the key's (the payload is published under "
          "another team's or gateway's key)", cases)


def _pack_hex(d: dict[str, Any]) -> str:
    return msgpack.packb(d, use_bin_type=True).hex()


def _hostile(status: Frame, health: dict[str, Any]) -> list[dict[str, Any]]:
    """What another session could put on a gateway's keys: each case well formed but for its
    one lie, so a client that only checked types would deliver it."""
    rc = Simulator()
    d = status.to_dict()
    legacy = decode_packet(rc.packet(2), False)
    oi = decode_packet(Simulator(source="oi").packet(0), True)
    assert legacy is not None and oi is not None
    other_team = decode_packet(Simulator(team=321).packet(0), False)
    assert other_team is not None
    no_marker = decode_packet(b"\x00\x00" + rc.packet(0)[2:], False)
    assert no_marker is not None
    as_ext = bytearray(status.raw)
    as_ext[11] &= 0x7F  # CTRL_C bit 7 clear, CTRL_A bit 4 set: Extended type bits
    raw_msg = {"seq": 1, "rx_time_ns": T0, "frame": "status", "team": 1234, "raw": status.raw}
    main, backup = d["main_battery_raw"], d["backup_battery_raw"]
    assert main and backup, "the simulator's first status has both batteries non-zero"
    return [
        {"name": "volts-zero-for-nonzero-raw", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_volts": 0.0}),
         "note": "a valid-looking status with 0.0 V, as an attacker put it"},
        {"name": "volts-nan", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_volts": float("nan")})},
        {"name": "volts-infinite", "kind": "status",
         "msgpack": _pack_hex({**d, "backup_battery_volts": float("inf")})},
        {"name": "volts-negative", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_volts": -main * 0.0611,
                               "backup_battery_volts": -backup * 0.0611})},
        {"name": "volts-scale-over-bound", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_volts": main * 2.0,
                               "backup_battery_volts": backup * 2.0}),
         "note": "one scale for both batteries, but 2 V a count: 255 counts would read 510 V"},
        {"name": "volts-scales-differ", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_volts": main * 0.0637}),
         "note": "main at 0.0637 V a count, backup at 15.64/256"},
        {"name": "field-disagrees-with-raw", "kind": "status",
         "msgpack": _pack_hex({**d, "main_battery_raw": (main + 1) % 256,
                               "main_battery_volts": (main + 1) % 256 * 15.64 / 256})},
        {"name": "pwm-disagrees-with-raw", "kind": "legacy",
         "msgpack": _pack_hex({**legacy.to_dict(), "pwm": [127] * 14})},
        {"name": "oi-port-disagrees-with-raw", "kind": "oi",
         "msgpack": _pack_hex({**oi.to_dict(), "ports": [
             {**p, "x": (p["x"] + 1) % 256} for p in oi.to_dict()["ports"]]})},
        {"name": "team-disagrees-with-raw", "kind": "status",
         "msgpack": _pack_hex({**d, "team": 321})},
        {"name": "team-disagrees-with-key", "kind": "status", "team": 1234,
         "msgpack": other_team.to_msgpack().hex(),
         "note": "a consistent frame of team 321 published under team 1234's key"},
        {"name": "raw-without-marker", "kind": "status", "msgpack": no_marker.to_msgpack().hex(),
         "note": "every field agrees with raw, but raw does not start with ff ff"},
        {"name": "type-bits-disagree-with-kind", "kind": "status",
         "msgpack": _pack_hex({**d, "raw": bytes(as_ext), "ctrl_c": as_ext[11],
                               "moding_c": as_ext[11] >> 6})},
        {"name": "padded-over-size-bound", "kind": "status",
         "msgpack": _pack_hex({**d, "padding": "x" * 4096}),
         "note": "valid fields padded past the 2048-byte bound on a frame"},
        {"name": "raw-team-disagrees-with-packet", "kind": "raw",
         "msgpack": _pack_hex({**raw_msg, "team": 321})},
        {"name": "raw-frame-disagrees-with-type-bits", "kind": "raw",
         "msgpack": _pack_hex({**raw_msg, "frame": "legacy"})},
        {"name": "raw-packet-without-marker", "kind": "raw",
         "msgpack": _pack_hex({**raw_msg, "raw": b"\x00\x00" + status.raw[2:]})},
        {"name": "raw-team-disagrees-with-key", "kind": "raw", "team": 321,
         "msgpack": _pack_hex(raw_msg)},
        {"name": "health-uptime-nan", "kind": "health",
         "msgpack": _pack_hex({**health, "uptime_s": float("nan")})},
        {"name": "health-rate-infinite", "kind": "health",
         "msgpack": _pack_hex({**health, "rates_hz": {**health["rates_hz"],
                                                      "status": float("inf")}})},
        {"name": "health-rate-unknown-kind", "kind": "health",
         "msgpack": _pack_hex({**health, "rates_hz": {"evil": 1.0}})},
        {"name": "health-extra-holds-bytes", "kind": "health",
         "msgpack": _pack_hex({**health, "extra": {"zenoh_state": b"\xff\x00"}}),
         "note": "bytes in extra once cut off every ifi-web page"},
        {"name": "health-extra-holds-nan", "kind": "health",
         "msgpack": _pack_hex({**health, "extra": {"load": float("nan")}})},
        {"name": "health-extra-nested", "kind": "health",
         "msgpack": _pack_hex({**health, "extra": {"deep": {"deeper": [1]}}})},
        {"name": "health-name-disagrees-with-key", "kind": "health",
         "gateway": "robot-pc-ttyUSB0",
         "msgpack": _pack_hex({**health, "name": "evil"})},
        {"name": "health-padded-over-size-bound", "kind": "health",
         "msgpack": _pack_hex({**health, "padding": "x" * 20000})},
    ]


def key_cases() -> None:
    """Keys both clients build and parse (``ifi_client.protocol.keys`` and ``keys.rs``)."""
    cases: list[dict[str, Any]] = []

    def case(name: str, prefix: str, key: str, build: dict[str, Any] | None = None) -> None:
        built = None
        if build is not None:
            what = build["what"]
            if what == "frame":
                built = keys.frame_key(prefix, build["kind"], build["team"])
            elif what == "health":
                built = keys.health_key(prefix, build["name"])
            elif what == "map":
                built = keys.map_key(prefix, build["team"])
            else:
                built = keys.token_key(prefix, build["name"])
            assert built == key, (name, built, key)
        p = keys.parse_key(prefix, key)
        parsed = (None if p is None else {"kind": p.kind, "team": p.team}
                  if isinstance(p, keys.FrameKey) else {"gateway": p.name, "health": p.health})
        c: dict[str, Any] = {"name": name, "prefix": prefix, "key": key, "parsed": parsed}
        if build is not None:
            c["build"] = build
        cases.append(c)

    for kind in keys.KINDS:
        case(f"frame-{kind}", "ifi", f"ifi/1234/{kind}",
             {"what": "frame", "kind": kind, "team": 1234})
    case("map", "ifi", "ifi/1234/map", {"what": "map", "team": 1234})
    case("team-zero", "ifi", "ifi/0/status", {"what": "frame", "kind": "status", "team": 0})
    case("team-4095", "ifi", "ifi/4095/raw", {"what": "frame", "kind": "raw", "team": 4095})
    case("any-team-any-kind", "ifi", "ifi/*/*", {"what": "frame", "kind": "*", "team": "*"})
    case("two-chunk-prefix", "pit/a", "pit/a/254/legacy",
         {"what": "frame", "kind": "legacy", "team": 254})
    case("health", "ifi", "ifi/gateway/robot-pc-ttyUSB0/health",
         {"what": "health", "name": "robot-pc-ttyUSB0"})
    case("token", "ifi", "ifi/gateway/robot-pc-ttyUSB0",
         {"what": "token", "name": "robot-pc-ttyUSB0"})
    case("any-gateway-health", "ifi", "ifi/gateway/*/health", {"what": "health", "name": "*"})
    case("team-above-4095", "ifi", "ifi/4096/status")
    case("team-leading-zero", "ifi", "ifi/01234/status")
    case("team-not-decimal", "ifi", "ifi/0x4d2/status")
    case("team-negative", "ifi", "ifi/-1/status")
    case("unknown-kind", "ifi", "ifi/1234/bogus")
    case("other-prefix", "ifi", "other/1234/status")
    case("prefix-is-only-a-prefix-of-a-chunk", "ifi", "ifi2/1234/status")
    case("too-deep", "ifi", "ifi/1234/status/x")
    case("too-short", "ifi", "ifi/1234")
    case("gateway-wildcard-name", "ifi", "ifi/gateway/*")
    case("gateway-health-extra-chunk", "ifi", "ifi/gateway/gw/health/x")
    case("gateway-other-leaf", "ifi", "ifi/gateway/gw/status")
    write("keys", "key expressions: what each builds to, and what each concrete key names "
          "(null: not one of the prefix's keys)", cases)


def fields_doc() -> dict[str, Any]:
    """``fields.json``: each kind's flat field list (``fields.FIELDS``), and the flat values of
    a few frame vectors (the first two of each kind, and a frame with breakers tripped)."""
    from ifi_client.protocol import fields as flat

    def plain(v: Any) -> Any:
        if isinstance(v, bytes):
            return v.hex()
        return list(v) if isinstance(v, tuple) else v

    cases = []
    for kind in flat.FIELDS:
        doc = json.loads((OUT / f"{kind}.json").read_text())
        picked = doc["cases"][:2] + [c for c in doc["cases"]
                                     if c["message"].get("breakers_tripped")][:1]
        for c in picked:
            frame = decode_packet(bytes.fromhex(c["raw"]), kind == "oi", c["seq"],
                                  c["rx_time_ns"])
            assert frame is not None, c["name"]
            cases.append({"name": c["name"], "vector": f"{kind}.json", "kind": kind,
                          "raw": c["raw"], "seq": c["seq"], "rx_time_ns": c["rx_time_ns"],
                          "values": [plain(v) for v in flat.values(frame)]})
    return {"description": "each frame kind's flat field list ([path, NetworkTables type]) "
                           "and the flat values of a few frame vectors, in that order",
            "fields": {k: [list(f) for f in fs] for k, fs in flat.FIELDS.items()},
            "values": cases}


def fields_vectors() -> None:
    (OUT / "fields.json").write_text(json.dumps(fields_doc(), indent=1) + "\n")


def main() -> None:
    frames()
    fields_vectors()
    raw_and_health()
    streams()
    invalid()
    key_cases()
    print(f"wrote {len(list(OUT.glob('*.json')))} vector files to {OUT}")


if __name__ == "__main__":
    main()
