"""Replay controls (issue 24): pause, resume, step, seek and speed on a replaying gateway.

The command parser and ReplaySource's positioning are tested without processes; the rest runs
a real gateway replaying a capture, a real Zenoh client on loopback, and the secure profile.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from gwutil import Collector, client, free_port, serve_args, start_gateway, wait_for
from test_security import MAKE_CERTS, laptop

from gateway.control import (
    MAX_COMMAND_BYTES,
    Command,
    CommandError,
    Controller,
    command_of,
    encode_command,
    parse_command,
)
from gateway.sources import JUMPED, ReplayRefused, ReplaySource, SourceState
from ifi_client.client import ControlRefused, GatewayNotFound
from ifi_client.protocol.recording import Reset
from ifi_client.simulator import PACKET_PERIOD_S, Simulator
from ifi_client.tools.args import UsageError

SIM = Simulator()
CAPTURES = Path(__file__).resolve().parent / "captures"


# -- the command parser: every field checked as the receiving side ----------------------------

@pytest.mark.parametrize(("payload", "want"), [
    (encode_command("pause"), Command("pause")),
    (encode_command("resume"), Command("resume")),
    (encode_command("step", 5), Command("step", 5)),
    (encode_command("seek", 2), Command("seek", 2.0)),
    (encode_command("seek", 2.5), Command("seek", 2.5)),
    (encode_command("seek_packet", 7), Command("seek_packet", 7)),
    (encode_command("speed", 0.5), Command("speed", 0.5)),
    (msgpack.packb({"command": "pause", "arg": None}), Command("pause")),
])
def test_valid_commands_parse(payload: bytes, want: Command) -> None:
    assert parse_command(payload) == want


HOSTILE = {
    "not-msgpack": b"\xc1",
    "empty": b"",
    "truncated": encode_command("step", 5)[:-1],
    "not-a-map": msgpack.packb(["pause"]),
    "a-bare-string": msgpack.packb("pause"),
    "unknown-command": encode_command("rewind"),
    "command-not-text": msgpack.packb({"command": 3}),
    "extra-field": msgpack.packb({"command": "pause", "evil": 1}),
    "no-command": msgpack.packb({"arg": 1}),
    "pause-with-arg": encode_command("pause", 1),
    "step-without-arg": encode_command("step"),
    "step-float": encode_command("step", 1.5),
    "step-bool": msgpack.packb({"command": "step", "arg": True}),
    "step-string": msgpack.packb({"command": "step", "arg": "1"}),
    "seek-nan": encode_command("seek", math.nan),
    "seek-infinite": encode_command("speed", math.inf),
    "huge-int": msgpack.packb({"command": "step", "arg": 2**64 - 1}),
    "nested-arg": msgpack.packb({"command": "speed", "arg": {"x": 1}}),
    "oversize": msgpack.packb({"command": "pause", "pad": "x" * MAX_COMMAND_BYTES}),
    "bytes-command": msgpack.packb({"command": b"pause"}, use_bin_type=True),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_payloads_are_refused_with_a_reason(name: str) -> None:
    with pytest.raises(CommandError) as e:
        parse_command(HOSTILE[name])
    assert str(e.value) and len(str(e.value)) < 200


def test_terminal_words_become_commands() -> None:
    assert command_of("step", "3") == ("step", 3)
    assert command_of("seek", "#1234") == ("seek_packet", 1234)
    assert command_of("seek", "12.5") == ("seek", 12.5)
    assert command_of("speed", "2") == ("speed", 2.0)
    assert command_of("pause", None) == ("pause", None)
    for action, value in (("step", None), ("step", "x"), ("seek", "inf"), ("pause", "1"),
                          ("seek", "#x")):
        with pytest.raises(UsageError):
            command_of(action, value)


# -- ReplaySource's positioning, read by read -----------------------------------------------

def capture(tmp_path: Path, count: int = 40, noise: bytes = b"") -> Path:
    path = tmp_path / "cap.bin"
    path.write_bytes(noise + SIM.stream(count))
    return path


def packets_read(source: ReplaySource, reads: int) -> list[bytes]:
    out = []
    for _ in range(reads):
        _, data = source.read()
        if isinstance(data, bytes) and data:
            out.append(data)
    return out


def test_the_file_is_indexed_into_whole_packets(tmp_path: Path) -> None:
    # Noise before the first packet is the indexing decoder's to drop: reads are packets.
    source = ReplaySource(str(capture(tmp_path, 40, noise=b"\x00\xff\x13" * 5)), speed=0)
    assert source.length == 40
    assert source.duration_s == pytest.approx(39 * PACKET_PERIOD_S)
    assert packets_read(source, 40) == [SIM.packet(i) for i in range(40)]
    assert source.position == 40 and str(source.play_state()) == "ended"
    assert source.read()[1] == b"" and source.state is SourceState.FINISHED


def test_pause_holds_and_step_lets_out_exactly_n(tmp_path: Path) -> None:
    source = ReplaySource(str(capture(tmp_path)), speed=0)
    assert packets_read(source, 3) == [SIM.packet(i) for i in range(3)]
    source.pause()
    assert packets_read(source, 3) == [] and source.position == 3
    source.step(2)
    assert packets_read(source, 5) == [SIM.packet(3), SIM.packet(4)]
    assert source.position == 5 and str(source.play_state()) == "paused"
    source.resume()
    assert packets_read(source, 2) == [SIM.packet(5), SIM.packet(6)]


def test_seek_says_it_jumped_then_reads_from_there(tmp_path: Path) -> None:
    source = ReplaySource(str(capture(tmp_path)), speed=0)
    packets_read(source, 5)
    source.pause()
    source.seek_packet(20)
    assert source.read()[1] is JUMPED
    source.step(1)
    assert packets_read(source, 3) == [SIM.packet(20)]
    assert source.seek_seconds(10 * PACKET_PERIOD_S) == 10
    assert source.read()[1] is JUMPED and source.position == 10


def test_seek_back_from_the_end_plays_again(tmp_path: Path) -> None:
    source = ReplaySource(str(capture(tmp_path, 10)), speed=0)
    packets_read(source, 11)
    assert source.state is SourceState.FINISHED
    with pytest.raises(ReplayRefused, match="end"):
        source.resume()
    source.seek_packet(8)
    assert source.state is SourceState.OPEN
    assert packets_read(source, 4) == [SIM.packet(8), SIM.packet(9)]


@pytest.mark.parametrize(("call", "arg"), [
    ("seek_packet", -1), ("seek_packet", 40), ("seek_seconds", -0.5), ("seek_seconds", 1e9),
    ("set_speed", 0.0), ("set_speed", 1e6), ("step", 0), ("step", 10**12),
])
def test_out_of_range_commands_are_refused_and_change_nothing(tmp_path: Path, call: str,
                                                              arg: float) -> None:
    source = ReplaySource(str(capture(tmp_path)), speed=0)
    packets_read(source, 2)
    with pytest.raises(ReplayRefused):
        getattr(source, call)(arg)
    assert source.position == 2 and source.speed == 0
    assert packets_read(source, 1) == [SIM.packet(2)]


def test_a_recording_is_positioned_by_its_recorded_times(tmp_path: Path) -> None:
    from ifi_client.protocol.recording import RecordingWriter

    rec = RecordingWriter(str(tmp_path / "rec"), 2**20, "gw")
    for i in range(20):  # one packet every 100 ms, a reconnect before packet 10
        if i == 10:
            rec.write(10**18 + i * 10**8, Reset())
        rec.write(10**18 + i * 10**8, SIM.packet(i))
    rec.close()
    source = ReplaySource(str(tmp_path / "rec"), speed=0)
    assert source.length == 20 and source.duration_s == pytest.approx(1.9)
    assert source.seek_seconds(0.55) == 6 and source.offset_of(6) == pytest.approx(0.6)
    assert source.read()[1] is JUMPED
    got = [source.read()[1] for _ in range(5)]
    assert got[:4] == [SIM.packet(i) for i in range(6, 10)] and isinstance(got[4], Reset)


def test_the_controller_refuses_without_control_and_on_another_key(tmp_path: Path) -> None:
    source = ReplaySource(str(capture(tmp_path)), speed=0)
    off = Controller(source, "ifi/gateway/gw/control", enabled=False)
    accepted, why = off.handle("ifi/gateway/gw/control", encode_command("pause"))
    assert not accepted and "--control" in why
    on = Controller(source, "ifi/gateway/gw/control", enabled=True)
    assert on.handle("ifi/gateway/*/control", encode_command("pause"))[0] is False
    assert on.handle("ifi/gateway/gw/control", None)[0] is False
    assert on.handle("ifi/gateway/gw/control", encode_command("pause")) == (
        True, "paused at packet #0")
    state = on.state()
    assert state is not None and state.state == "paused" and state.control
    assert state.length == 40 and state.position == 0


# -- a real gateway replaying a capture ------------------------------------------------------

LONG = 3000  # packets: 79 s at speed 1, far longer than any test runs


@pytest.fixture
def long_capture(tmp_path: Path) -> Path:
    path = tmp_path / "long.bin"
    path.write_bytes(SIM.stream(LONG))
    return path


def replay_health(c, name: str = "test-gw"):
    h = c.health(name, timeout=1.0)
    return h if h is not None and h.replay is not None else None


def next_health(c, after_ns: int, name: str = "test-gw"):
    """A health message made after ``after_ns`` (each is made once a second)."""
    return wait_for(lambda: (h := replay_health(c, name)) is not None and h.time_ns > after_ns
                    and h, timeout=10, what="a newer health message")


@pytest.mark.e2e
def test_pause_step_and_seek_on_a_live_replay(tmp_path, router, procs, long_capture) -> None:
    with client(router) as c:
        got = Collector()
        c.subscribe("raw", callback=got, history=False)
        start_gateway(procs, tmp_path, serve_args("--replay", str(long_capture), "--control",
                                                  connect=router))
        wait_for(lambda: len(got) >= 10, timeout=20, what="the replay to start")
        reply = c.control("test-gw", "pause")
        assert reply.accepted and reply.replay is not None and reply.replay.state == "paused"
        # Paused: health's position and packet count stay from one health to the next.
        h1 = next_health(c, time.time_ns())  # made after the pause (one clock: this machine)
        h2 = next_health(c, h1.time_ns)
        assert h1.replay.state == h2.replay.state == "paused"
        assert h1.replay.position == h2.replay.position == reply.replay.position
        assert h1.packets == h2.packets
        p = h2.replay.position
        wait_for(lambda: len(got) == p, what=f"the {p} packets published before the pause")
        # Step 1: exactly one more packet, the file's next one.
        assert c.control("test-gw", "step", 1).accepted
        wait_for(lambda: len(got) == p + 1, what="the stepped packet")
        h3 = wait_for(lambda: (h := replay_health(c)) is not None
                      and h.replay.position == p + 1 and h, what="health at the next packet")
        assert sum(h3.packets.values()) == sum(h2.packets.values()) + 1
        assert got.raws()[-1].raw == SIM.packet(p)
        # Seek to the middle while paused: the first packet after it is the file's there.
        mid = LONG // 2
        reply = c.control("test-gw", "seek_packet", mid)
        assert reply.replay.position == mid and reply.replay.state == "paused"
        assert c.control("test-gw", "step", 2).accepted
        wait_for(lambda: len(got) == p + 3, what="two packets from the middle")
        assert [r.raw for r in got.raws()[-2:]] == [SIM.packet(mid), SIM.packet(mid + 1)]
        # Seek by time, then play from there.
        reply = c.control("test-gw", "seek", 1000 * PACKET_PERIOD_S)
        assert reply.replay.position == 1000
        n = len(got)
        assert c.control("test-gw", "resume").replay.state == "playing"
        wait_for(lambda: len(got) >= n + 3, what="playing from packet 1000")
        assert got.raws()[n].raw == SIM.packet(1000)
        h = wait_for(lambda: (x := replay_health(c)) is not None
                     and x.replay.state == "playing" and x.replay.position > 1000 and x,
                     what="health playing past 1000")
        assert h.replay.length == LONG and h.replay.control
        assert h.replay.duration_s == pytest.approx((LONG - 1) * PACKET_PERIOD_S, abs=1e-3)


@pytest.mark.e2e
def test_speed_changes_the_pace(tmp_path, router, procs, long_capture) -> None:
    with client(router) as c:
        got = Collector()
        c.subscribe("raw", callback=got, history=False)
        start_gateway(procs, tmp_path, serve_args("--replay", str(long_capture), "--control",
                                                  "--speed", "0.5", connect=router))
        wait_for(lambda: len(got) >= 5, timeout=20, what="the replay to start")

        def pace() -> float:
            """Packets a second of the gateway's own clock, between two health messages."""
            a = next_health(c, time.time_ns())
            b = next_health(c, a.time_ns)
            return (b.replay.position - a.replay.position) / ((b.time_ns - a.time_ns) / 1e9)

        slow = pace()
        assert c.control("test-gw", "speed", 4).replay.speed == 4
        fast = pace()
        assert fast > 4 * slow, (slow, fast)


@pytest.mark.e2e
def test_without_control_commands_are_refused(tmp_path, router, procs, long_capture) -> None:
    with client(router) as c:
        start_gateway(procs, tmp_path, serve_args("--replay", str(long_capture),
                                                  connect=router))
        wait_for(lambda: replay_health(c) is not None, timeout=20, what="the replay's health")
        with pytest.raises(ControlRefused, match="--control") as e:
            c.control("test-gw", "pause")
        assert e.value.reply.replay is not None and not e.value.reply.replay.control
        assert next_health(c, time.time_ns()).replay.state == "playing"
        with pytest.raises(GatewayNotFound):
            c.control("no-such-gw", "pause", timeout=0.5)


@pytest.mark.e2e
def test_hostile_commands_are_refused_and_the_gateway_lives_on(tmp_path, router, procs,
                                                               long_capture) -> None:
    gw = start_gateway(procs, tmp_path, serve_args("--replay", str(long_capture), "--control",
                                                   connect=router))
    with client(router) as c:
        wait_for(lambda: replay_health(c) is not None, timeout=20, what="the replay's health")
        key = "ifi/gateway/test-gw/control"
        for name, payload in [*HOSTILE.items(), ("no-payload", None)]:
            replies = list(c.session.get(key, payload=payload, timeout=2.0,
                                         target=zenoh.QueryTarget.ALL))
            errs = [r.err for r in replies if r.err is not None]
            assert not [r for r in replies if r.ok is not None], name
            answer = msgpack.unpackb(errs[0].payload.to_bytes())
            assert answer["accepted"] is False and answer["message"], name
        # A wildcard query reaches the queryable but is no command.
        replies = list(c.session.get("ifi/gateway/*/control", payload=encode_command("pause"),
                                     timeout=2.0, target=zenoh.QueryTarget.ALL))
        assert not [r for r in replies if r.ok is not None]
        assert next_health(c, time.time_ns()).replay.state == "playing"
        assert c.control("test-gw", "pause").accepted  # and it still takes a good one
    assert gw.proc.poll() is None
    log = gw.text()
    assert "Traceback" not in log
    assert log.count("replay command refused") <= 3  # rate-limited, not one per command


# -- the secure profile: only the laptops it names may send commands --------------------------

def make_commanding_profile(root: Path, commander: str, *others: str) -> Path:
    """deploy/make-certs with ``--control-from commander`` under ``root/ours`` (the layout
    test_security's ``laptop`` reads)."""
    p = subprocess.run([sys.executable, str(MAKE_CERTS), str(root / "ours"), "--gateway",
                        "test-gw", "--host", "127.0.0.1",
                        *(a for n in (commander, *others) for a in ("--laptop", n)),
                        "--control-from", commander], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    return root


@pytest.mark.e2e
def test_the_secure_profile_lets_only_named_laptops_command(tmp_path, procs,
                                                            long_capture) -> None:
    profile = make_commanding_profile(tmp_path / "deploy", "coach", "pit1")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    start_gateway(procs, tmp_path, ["--replay", str(long_capture), "--control", "--name",
                                    "test-gw", "--zenoh-config",
                                    str(profile / "ours" / "gateway" / "gateway.json5"),
                                    "--listen", endpoint])
    with laptop(profile, "pit1", endpoint) as pit, laptop(profile, "coach", endpoint) as coach:
        wait_for(lambda: replay_health(pit) is not None, timeout=20, what="health via TLS")
        with pytest.raises(GatewayNotFound):  # the ACL drops the query: no answer at all
            pit.control("test-gw", "pause", timeout=1.0)
        assert next_health(pit, time.time_ns()).replay.state == "playing"
        reply = coach.control("test-gw", "pause")
        assert reply.accepted and reply.replay.state == "paused"
        with pytest.raises(GatewayNotFound):
            pit.control("test-gw", "resume", timeout=1.0)
        assert next_health(coach, time.time_ns()).replay.state == "paused"


@pytest.mark.e2e
def test_a_profile_names_only_its_own_laptops_as_commanders(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, str(MAKE_CERTS), str(tmp_path / "d"), "--gateway", "g",
                        "--laptop", "pit1", "--control-from", "stranger"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "stranger" in p.stderr
