"""``serve --engine compiled``: what the compiled engine adds to the gateway's own tests
(tests/test_gateway.py runs its live-path tests on both engines). The engine is the
``ifi-gateway-live`` that ``cargo test`` builds (scripts/dev test runs it first)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import threading
from pathlib import Path

import pytest
from gwutil import (
    ENV,
    Collector,
    GatewayProc,
    Pty,
    assert_one_line,
    build_engine,
    client,
    ep,
    free_port,
    reached_gateway,
    run_serve,
    serve_args,
    start_gateway,
    wait_for,
)

from gateway.live import Engine, EngineDecoder, _event, config_line
from ifi_client.client.session import SessionOptions
from ifi_client.protocol.layout import SourceMode
from ifi_client.protocol.messages import MSGPACK_ENCODING, StatusFrame
from ifi_client.protocol.simulator import Simulator
from ifi_client.protocol.stream import SyncAcquired

SIM = Simulator(source="rc", team=1234)
COMPILED = ["--engine", "compiled"]


def engine_pid(gw: GatewayProc) -> int:
    """The gateway's child: its engine."""
    pid = gw.proc.pid
    for tid in os.listdir(f"/proc/{pid}/task"):
        children = Path(f"/proc/{pid}/task/{tid}/children").read_text().split()
        if children:
            return int(children[0])
    raise AssertionError("the gateway has no engine process")


@pytest.mark.e2e
def test_a_pinned_client_takes_everything_from_the_engines_one_session(tmp_path, router,
                                                                       procs) -> None:
    """Frames, raw packets, health and query answers all come from the engine's session, so
    a client pinned to the gateway accepts them, and refuses another session's."""
    import zenoh

    pty = Pty()
    start_gateway(procs, tmp_path, serve_args("--serial", pty.device, *COMPILED, connect=router))
    evil_config = zenoh.Config()
    evil_config.insert_json5("mode", '"client"')
    evil_config.insert_json5("connect/endpoints", f'["{ep(router)}"]')
    evil_config.insert_json5("scouting/multicast/enabled", "false")
    with client(router) as c, zenoh.open(evil_config) as evil:
        assert c.pin_gateway("test-gw", timeout=10)  # health, from the engine's session
        got, raws = Collector(), Collector()
        c.subscribe("*", callback=got, history=False)
        c.subscribe("raw", callback=raws, history=False)
        reached_gateway(c)
        pty.write_paced([SIM.packet(i) for i in range(60)], rate_hz=200)
        wait_for(lambda: len(got) >= 60 and len(raws) >= 60, what="60 frames and raw packets")
        frames = got.frames()
        assert [f.seq for f in frames] == list(range(60))
        # Not recording, the engine reports how many bytes it read, not the bytes.
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.bytes_read == 60 * 26, what="health counting every byte read")
        assert [r.seq for r in raws.raws()] == list(range(60))
        status = next(f for f in reversed(frames) if isinstance(f, StatusFrame))
        answer = c.latest("status", 1234)
        assert isinstance(answer, StatusFrame) and answer.seq == status.seq
        # A copy that passes every check, from another session: the pin refuses it.
        lie = dataclasses.replace(status, seq=10_000)
        evil.put("ifi/1234/status", lie.to_msgpack(), encoding=MSGPACK_ENCODING)
        wait_for(lambda: c.sources.rejected >= 1, what="the other session refused")
        assert all(f.seq < 60 for f in got.frames())


@pytest.mark.e2e
def test_an_engine_that_dies_is_started_again_and_goes_on_counting(tmp_path, router,
                                                                   procs) -> None:
    pty = Pty()
    gw = start_gateway(procs, tmp_path,
                       serve_args("--serial", pty.device, *COMPILED, connect=router))
    with client(router) as c:
        got = Collector()
        c.subscribe("*", callback=got, history=False)
        reached_gateway(c)
        pty.write_paced([SIM.packet(i) for i in range(30)], rate_hz=200)
        wait_for(lambda: len(got) >= 30, what="30 frames")
        # Its last batch (twice a second) has the sequence number to go on from.
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and sum(h.packets.values()) == 30, what="health counting 30 packets")
        os.kill(engine_pid(gw), signal.SIGKILL)
        wait_for(lambda: gw.text().count("zenoh: session open") >= 2, timeout=15,
                 what="the engine started again")
        reached_gateway(c)
        pty.write_paced([SIM.packet(i) for i in range(30, 60)], rate_hz=200)
        wait_for(lambda: len(got) >= 60, what="30 frames from the new engine")
        seqs = [f.seq for f in got.frames()]
        assert seqs == list(range(60))
        assert "exited" in gw.text() and gw.proc.poll() is None


@pytest.mark.e2e
def test_what_the_engine_cannot_serve_is_a_one_line_error(tmp_path) -> None:
    pty = Pty()
    assert_one_line(run_serve("--simulate", *COMPILED, "--no-multicast"), "device path")
    assert_one_line(run_serve("--serial", "socket://127.0.0.1:9", *COMPILED, "--no-multicast"),
                    "device path")
    missing = {**ENV, "IFI_GATEWAY_LIVE": str(tmp_path / "no-such-engine")}
    assert_one_line(run_serve("--serial", pty.device, *COMPILED, "--no-multicast", env=missing),
                    "not an executable")
    with socket.socket() as s:  # a listener the engine cannot bind
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        # (--log-level warning: the port's "open" line comes first, as on the Python engine)
        assert_one_line(run_serve("--serial", pty.device, *COMPILED, "--no-multicast",
                                  "--log-level", "warning", "--listen", ep(port)),
                        "Zenoh session")
    # A build without TLS (the default) says which build the config needs, where Zenoh would
    # only say the protocol is not supported.
    tcp_only = {**ENV, "IFI_GATEWAY_LIVE": str(build_engine(tmp_path))}
    assert_one_line(run_serve("--serial", pty.device, *COMPILED, "--no-multicast",
                              "--log-level", "warning", "--listen",
                              f"tls/127.0.0.1:{free_port()}", env=tcp_only),
                    "built without TLS", "--features tls,usrpwd")


def test_the_engine_reads_the_config_file_itself_for_what_its_text_leaves_out(
        tmp_path) -> None:
    """Zenoh's text of a config leaves out secrets (a TLS private key), so the engine is
    given the file and the keys the gateway sets over it, with the gateway's values (that the
    engine then finds the key is tests/test_security.py's profile test)."""
    conf = tmp_path / "z.json5"
    conf.write_text('{ mode: "router", transport: { link: { tls: { '
                    'listen_private_key_base64: "c2VjcmV0" } } } }')
    line = json.loads(config_line(SessionOptions(config_file=str(conf),
                                                 listen=["tcp/127.0.0.1:7447"],
                                                 multicast=False, timestamping=True)))
    assert line["file"] == str(conf.resolve())
    assert json.loads(line["set"]["listen/endpoints"]) == ["tcp/127.0.0.1:7447"]
    assert json.loads(line["set"]["mode"]) == "router"  # the file's, kept
    assert json.loads(line["set"]["scouting/multicast/enabled"]) is False
    assert json.loads(line["set"]["transport/shared_memory/enabled"]) is False


# -- what the engine says, checked as input (no processes) ------------------------------------

def _stats(**changes: object) -> dict[str, object]:
    s: dict[str, object] = {
        "bytes_in": 260, "bytes_discarded": 0, "bytes_shared": 0,
        "packets": {"oi": 0, "legacy": 4, "extended": 3, "status": 3, "undefined": 0},
        "locks": 1, "resyncs": 0, "candidates_rejected": 0, "team_changes": 0,
        "mode_changes": 0, "phases_undecided": 0, "locked": True, "team": 1234,
        "detected": "rc", "phase_undecided": False, "next_seq": 10, "published": 20}
    s.update(changes)
    return s


def test_engine_counters_become_the_decoders_that_health_reads() -> None:
    d = EngineDecoder()
    d.update(_stats())
    assert d.stats.packets == {"oi": 0, "legacy": 4, "extended": 3, "status": 3,
                               "undefined": 0}
    assert (d.locked, d.team, d.detected, d.next_seq) == (True, 1234, SourceMode.RC, 10)
    d.update(_stats(team=None, detected=None, locked=False))
    assert (d.locked, d.team, d.detected) == (False, None, None)


@pytest.mark.parametrize("bad", [
    {"bytes_in": -1}, {"resyncs": "many"}, {"locks": True}, {"team": 4096}, {"team": "1234"},
    {"detected": "bridge"}, {"packets": [1, 2]}, {"packets": {"oi": None}},
    {"next_seq": 1.5}])
def test_engine_counters_that_are_not_counts_are_refused_whole(bad: dict[str, object]) -> None:
    d = EngineDecoder()
    d.update(_stats())
    with pytest.raises(ValueError):
        d.update(_stats(**bad))
    assert d.team == 1234 and d.stats.packets["legacy"] == 4  # the last good report stands


def test_engine_events_become_the_decoders_events() -> None:
    assert _event({"event": "SyncAcquired", "team": 1234, "packets": 3}) == SyncAcquired(1234, 3)
    assert _event({"event": "SomethingElse"}) is None
    with pytest.raises((KeyError, ValueError)):
        _event({"event": "SourceDetected", "source": "bridge"})


def test_a_line_the_engine_should_not_say_is_logged_and_skipped(caplog) -> None:
    """Lines of the engine's output, read as the gateway reads them: the good ones count,
    the others are skipped with one log line each, and reading goes on."""
    import io

    from gateway.sources import SerialSource

    source = SerialSource.__new__(SerialSource)  # only its url is read here
    source.url = "/dev/ttyIFI"
    engine = Engine("ifi-gateway-live", SessionOptions(mode="peer", multicast=False), source,
                    "ifi", "gw", "auto", False, 0.06109375, threading.Event())
    lines = ['{"zenoh": "open"}', "not json", '{"read_bytes": 0, "stats": {"bytes_in": -5}}',
             "[1, 2]", '{"read_bytes": 2, "reads": [[1, "zz"]], "events": [], "stats": {}}',
             '{"read_bytes": -2, "reads": [], "events": [], "stats": {}}',
             json.dumps({"read_bytes": 26, "reads": [], "events": [], "stats": _stats()})]
    engine._read(io.StringIO("\n".join(lines) + "\n"))
    assert str(engine.state) == "open"
    assert engine.decoder.team == 1234 and engine.published == 20
    skipped = [r for r in caplog.records if "skipped a line" in r.getMessage()]
    assert len(skipped) == 5


@pytest.mark.e2e
def test_the_engine_reads_a_trickled_packet_at_its_last_byte(tmp_path, procs) -> None:
    """Two bytes a millisecond, as a USB adapter at 1 ms hands a packet over: with VMIN set
    from the decoder's bytes_wanted, the engine reads each packet once (the recording keeps
    one chunk a read), where it would read it thirteen times."""
    import time

    from ifi_client.protocol.recording import read_chunks

    rec = tmp_path / "rec"
    pty = Pty()
    gw = start_gateway(procs, tmp_path, serve_args("--serial", pty.device, "--record", str(rec),
                                           *COMPILED, port=free_port()))
    wait_for(lambda: "gateway test-gw" in gw.text(), what="start-up")
    pty.write_paced([SIM.packet(i) for i in range(12)], rate_hz=100)  # locks
    time.sleep(0.3)
    trickled = [SIM.packet(i) for i in range(12, 32)]
    for packet in trickled:
        for i in range(0, 26, 2):
            pty.write(packet[i:i + 2])
            time.sleep(0.001)
        time.sleep(0.01)
    time.sleep(0.3)
    gw.signal(signal.SIGTERM)
    assert gw.wait(timeout=5) == 0
    chunks = [d for _, d in read_chunks(rec)]
    assert b"".join(chunks) == b"".join(SIM.packet(i) for i in range(32))
    tail = chunks[-len(trickled) - 2:]  # the trickled packets' reads, and a margin
    assert sum(len(c) for c in chunks) - sum(len(c) for c in tail) <= 12 * 26
    assert len(chunks) <= 12 + len(trickled) + 4, [len(c) for c in chunks]
