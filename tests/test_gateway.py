"""The gateway as users run it: a subprocess reading a pseudo-terminal through pyserial,
publishing over real Zenoh sessions on loopback, observed from this process."""

from __future__ import annotations

import ctypes
import fcntl
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from gwutil import (
    ENV,
    Collector,
    Pty,
    assert_delivered_in_order,
    assert_one_line,
    client,
    ep,
    free_port,
    reached_gateway,
    run_serve,
    serve_args,
    start_gateway,
    wait_for,
    without_time,
)

from ifi_client.protocol.messages import Frame, Health, StatusFrame
from ifi_client.protocol.recording import read_chunks
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import FaultInjector, Faults, Simulator

pytestmark = pytest.mark.e2e  # real processes or Zenoh sessions

SIM = Simulator(source="rc", team=1234)


def expected_frames(data: bytes) -> list[Frame]:
    d = StreamDecoder()
    items = d.receive_data(data)
    return [f for f in items if isinstance(f, Frame)]


def gateway_alive(c, name: str = "test-gw") -> bool:
    return name in c.gateways(timeout=0.5)


def test_every_message_arrives_once_with_the_right_fields(tmp_path, router, procs) -> None:
    pty = Pty(tmp_path / "ttyIFI")
    gw = start_gateway(procs, tmp_path, serve_args("--serial", pty.device, connect=router))
    with client(router) as c:
        frames, raws = Collector(), Collector()
        c.subscribe("*", callback=frames, history=False)
        c.subscribe("raw", callback=raws, history=False)
        wait_for(lambda: gateway_alive(c), what="the gateway's liveliness token")
        reached_gateway(c)
        packets = [SIM.packet(i) for i in range(300)]
        # A 301st packet last: the gateway publishes in order, so once its frame and raw
        # message are in, anything extra from the first 300 would have arrived before them.
        pty.write_paced([*packets, SIM.packet(300)], rate_hz=200)
        want = expected_frames(b"".join(packets))
        assert len(want) == 300
        wait_for(lambda: any(f.seq == 300 for f in frames.frames())
                 and any(r.seq == 300 for r in raws.raws()), timeout=20,
                 what="the frame and the raw message of the 301st packet")
        *got, last = frames.frames()
        assert last.seq == 300
        assert [without_time(f.to_dict()) for f in got] == [without_time(f.to_dict())
                                                            for f in want]
        assert all(f.rx_time_ns > 0 for f in got)
        *raw, last_raw = raws.raws()
        assert last_raw.seq == 300
        assert [(r.seq, r.frame, r.team, r.raw) for r in raw] == [
            (f.seq, f.FRAME, f.team, f.raw) for f in want]
        assert [r.rx_time_ns for r in raw] == [f.rx_time_ns for f in got]
    assert gw.proc.poll() is None


LATE_JOINER_BOUND_S = 2.0


def test_late_joiner_gets_the_latest_value_at_once(tmp_path, procs) -> None:
    port = free_port()
    pty = Pty()
    start_gateway(procs, tmp_path, serve_args("--serial", pty.device, port=port))  # peer
    with client(port) as c:
        wait_for(lambda: gateway_alive(c), what="gateway")
        pty.write_paced([SIM.packet(i) for i in range(60)], rate_hz=400)
        last_status = next(f for f in reversed(expected_frames(SIM.stream(60)))
                           if isinstance(f, StatusFrame))
        wait_for(lambda: c.latest("status", 1234, timeout=0.5) is not None
                 and c.latest("status", 1234).seq == last_status.seq, what="latest status")
    with client(port) as late:
        # The stream has stopped, so whatever arrives comes from the gateway's cache; the bound
        # is schemas/CLIENT.md's "within the time of one query", generous for a loaded machine.
        sub = late.subscribe("status", team=1234)
        msg = sub.get(timeout=LATE_JOINER_BOUND_S)
        assert isinstance(msg, StatusFrame), f"no history within {LATE_JOINER_BOUND_S} s"
        assert without_time(msg.to_dict()) == without_time(last_status.to_dict())
        every = late.subscribe("*", team=1234)  # a wildcard gets the latest of every key
        got = [every.get(timeout=LATE_JOINER_BOUND_S) for _ in range(3)]
        assert sorted(m.FRAME for m in got if m is not None) == ["extended", "legacy", "status"]
        q = late.latest("status", 1234)
        assert isinstance(q, StatusFrame) and q.seq == last_status.seq
        assert late.gateways() == ["test-gw"]
        h = wait_for(lambda: (x := late.health("test-gw")) is not None
                     and x.packets["status"] == 20 and x, what="health after the stream")
        assert isinstance(h, Health)
        assert h.team == 1234 and h.detected_mode == "rc" and h.teams_seen == (1234,)
        assert h.source == pty.device and h.source_state == "open"
        # A pty has neither knob; the gateway says so instead of failing.
        assert h.serial_low_latency is False and h.latency_timer_ms is None
        assert "serial_low_latency" not in h.extra  # top-level now, not in extra


SUBSCRIBER = r"""
import json, sys, time
from ifi_client import Client
port, count = int(sys.argv[1]), int(sys.argv[2])
seqs = []
deadline = time.monotonic() + 60
while True:
    try:
        c = Client(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast=False)
        break
    except Exception:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.1)
with c:
    sub = c.subscribe("*", team=1234, history=False)
    # A query the gateway answers travels behind the subscription's declaration.
    while c.health("*", timeout=0.5) is None and time.monotonic() < deadline:
        pass
    print("ready", flush=True)
    while len(seqs) < count and time.monotonic() < deadline:
        m = sub.get(timeout=0.5)
        if m is not None:
            seqs.append(m.seq)
    print(json.dumps(seqs), flush=True)
"""


def spawn_subscriber(port: int, count: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(port), str(count)],
                            stdout=subprocess.PIPE, text=True, env=ENV)


def test_ten_subscriber_processes_all_receive_everything_at_40_hz(tmp_path, router,
                                                                    procs) -> None:
    pty = Pty()
    start_gateway(procs, tmp_path, serve_args("--serial", pty.device,
                                              connect=router))
    count = 200
    subs = [spawn_subscriber(router, count) for _ in range(10)]
    try:
        for s in subs:
            assert s.stdout is not None
            assert s.stdout.readline().strip() == "ready"
        with client(router) as c:
            wait_for(lambda: gateway_alive(c), what="gateway")
        pty.write_paced([SIM.packet(i) for i in range(count)], rate_hz=40)
        for s in subs:
            out, _ = s.communicate(timeout=60)
            # Congestion control is drop: ordered and unique always, complete in practice.
            assert_delivered_in_order(json.loads(out.strip().splitlines()[-1]),
                                      list(range(count)), min_fraction=0.99)
    finally:
        for s in subs:
            if s.poll() is None:
                s.kill()


def test_a_stuck_subscriber_does_not_hold_up_the_others(tmp_path, procs) -> None:
    # Both subscribers connect straight to the gateway: only its own queues are in play.
    port = free_port()
    pty = Pty()
    start_gateway(procs, tmp_path, serve_args("--serial", pty.device, port=port))
    stuck = spawn_subscriber(port, 10**6)
    try:
        assert stuck.stdout is not None and stuck.stdout.readline().strip() == "ready"
        stuck.send_signal(signal.SIGSTOP)  # reads nothing from now on: its buffers fill
        with client(port) as c:
            wait_for(lambda: gateway_alive(c), what="gateway")
            got = Collector()
            c.subscribe("*", team=1234, callback=got, history=False)
            reached_gateway(c)
            n = 3000  # 25 times the real rate, so the stuck link's buffers fill
            pty.write_paced((SIM.packet(i) for i in range(n)), rate_hz=1000)
            wait_for(lambda: got.frames() and got.frames()[-1].seq == n - 1, timeout=30,
                     what=f"the last of {n} frames")
            # The stuck link drops; the healthy one may only lose what drop allows, in order.
            assert_delivered_in_order([f.seq for f in got.frames()], list(range(n)),
                                      min_fraction=0.99)
            assert wait_for(lambda: (h := c.health("test-gw")) is not None
                            and h.packets["status"] == n // 3, what="health")
    finally:
        stuck.send_signal(signal.SIGCONT)
        stuck.kill()
        stuck.wait(timeout=10)


def test_unplug_and_replug_resumes(tmp_path, router, procs) -> None:
    link = tmp_path / "ttyUSB-IFI"
    pty = Pty(link)
    gw = start_gateway(procs, tmp_path, serve_args("--serial", str(link), connect=router))
    with client(router) as c:
        got = Collector()
        c.subscribe("*", team=1234, callback=got, history=False)
        wait_for(lambda: gateway_alive(c), what="gateway")
        reached_gateway(c)
        pty.write_paced([SIM.packet(i) for i in range(30)], rate_hz=200)
        wait_for(lambda: len(got) >= 30, what="first 30 frames")
        pty.unplug()
        link.unlink()
        lost = wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                        and h.source_state == "reconnecting" and h, what="health: reconnecting")
        # Half a second of reopening (every 0.05 s and more), by the gateway's own clock.
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.source_state == "reconnecting" and h.uptime_s >= lost.uptime_s + 0.5,
                 what="health: still reconnecting half a second later")
        assert gw.proc.poll() is None
        pty2 = Pty(link)  # the adapter comes back under the same path
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.source_state == "open" and h.reconnects == 1, timeout=5,
                 what="health: open again")
        pty2.write_paced([SIM.packet(i) for i in range(30, 60)], rate_hz=200)
        wait_for(lambda: len(got) >= 60, what="30 frames after the replug")
        frames = got.frames()
        assert [f.packet_number for f in frames] == list(range(60))
        assert [f.seq for f in frames] == list(range(60))
    assert "lost" in gw.text() and gw.proc.poll() is None


def test_missing_device_at_start_is_waited_for(tmp_path, router, procs) -> None:
    link = tmp_path / "ttyLATER"
    gw = start_gateway(procs, tmp_path, serve_args("--serial", str(link), connect=router))
    with client(router) as c:
        got = Collector()
        c.subscribe("*", callback=got, history=False)
        missing = wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                           and h.source_state == "waiting" and h, what="health: waiting")
        # A second of retries (every 0.05 to 0.5 s), by the gateway's own clock.
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.source_state == "waiting" and h.uptime_s >= missing.uptime_s + 1.0,
                 what="health: still waiting a second later")
        assert gw.proc.poll() is None
        pty = Pty(link)
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.source_state == "open", timeout=5, what="device opened")
        # Every retry was logged (if at all) before the open: one line said it was waiting.
        waiting_lines = [ln for ln in gw.text().splitlines() if "waiting" in ln]
        assert len(waiting_lines) == 1, gw.text()
        pty.write_paced([SIM.packet(i) for i in range(20)], rate_hz=200)
        wait_for(lambda: len(got) >= 20, what="20 frames")


ROUTER = r"""
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:%s"]' % sys.argv[1])
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("timestamping/enabled", "true")
with zenoh.open(c):
    print("up", flush=True)
    time.sleep(120)
"""


def start_router(port: int) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", ROUTER, str(port)], stdout=subprocess.PIPE,
                         text=True, env=ENV)
    assert p.stdout is not None and p.stdout.readline().strip() == "up"
    return p


def test_router_restart_in_client_mode(tmp_path, procs) -> None:
    port = free_port()
    gw = start_gateway(procs, tmp_path, serve_args("--simulate", connect=port))
    time.sleep(1.0)  # the gateway starts before its router: it must keep trying
    assert gw.proc.poll() is None
    router = start_router(port)
    try:
        with client(port) as c:
            got = Collector()
            c.subscribe("status", callback=got, history=False)
            wait_for(lambda: len(got) >= 10, timeout=15, what="status frames via the router")
            router.kill()
            router.wait(timeout=5)
            time.sleep(1.0)
            assert gw.proc.poll() is None
            before = max(f.seq for f in got.frames())
            router = start_router(port)
            wait_for(lambda: any(f.seq > before + 40 for f in got.frames()), timeout=20,
                     what="status frames after the router came back")
    finally:
        router.kill()
        router.wait(timeout=5)
    assert gw.proc.poll() is None


def test_record_then_replay_gives_the_same_messages(tmp_path, router, procs) -> None:
    rec = tmp_path / "rec"
    pty = Pty()
    live = start_gateway(procs, tmp_path, serve_args("--serial", pty.device, "--record", str(rec),
                                                     connect=router))
    inj = FaultInjector(Faults(noise=0.05, drop=0.02), seed=4)
    stream = b"".join(inj.apply(SIM.packet(i)) for i in range(200))
    with client(router) as c:
        a_frames, a_raw = Collector(), Collector()
        a_subs = [c.subscribe("*", callback=a_frames, history=False),
                  c.subscribe("raw", callback=a_raw, history=False)]
        wait_for(lambda: gateway_alive(c), what="live gateway")
        reached_gateway(c)
        for i in range(0, len(stream), 40):  # reads of varying size, as a real line gives
            pty.write(stream[i:i + 40])
            time.sleep(0.01)
        want = len(expected_frames(stream))
        wait_for(lambda: len(a_frames) >= want, what=f"{want} live frames, not {len(a_frames)}")
        live.signal(signal.SIGTERM)
        assert live.wait(timeout=5) == 0
        assert b"".join(d for _, d in read_chunks(rec)) == stream
        for sub in a_subs:
            sub.close()

        b_frames, b_raw = Collector(), Collector()
        c.subscribe("*", callback=b_frames, history=False)
        c.subscribe("raw", callback=b_raw, history=False)
        start_gateway(procs, tmp_path,
                      serve_args("--replay", str(rec), "--speed", "4", connect=router))
        # Each subscriber hears the gateway in order: once the last live frame and raw message
        # are in again, anything extra would have arrived before them.
        last_frame, last_raw = a_frames.items[-1].seq, a_raw.items[-1].seq
        wait_for(lambda: any(f.seq == last_frame for f in b_frames.frames())
                 and any(r.seq == last_raw for r in b_raw.raws()),
                 timeout=30, what="the replay's last frame and raw message")
        assert [without_time(f.to_dict()) for f in b_frames.frames()] == [
            without_time(f.to_dict()) for f in a_frames.frames()]
        assert [without_time(r.to_dict()) for r in b_raw.items] == [
            without_time(r.to_dict()) for r in a_raw.items]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_shuts_down_cleanly_with_the_recording_flushed(tmp_path, procs, sig) -> None:
    rec = tmp_path / "rec"
    pty = Pty()
    port = free_port()
    gw = start_gateway(procs, tmp_path, serve_args("--serial", pty.device, "--record", str(rec),
                                                   port=port))
    wait_for(lambda: "gateway test-gw" in gw.text(), what="start-up")
    data = SIM.stream(100)
    pty.write(data)
    with client(port) as c:  # health counts what the reader has taken (and recorded)
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.bytes_read == len(data), what="the gateway to read every byte")
    gw.signal(sig)
    assert gw.wait(timeout=2.0) == 0  # the promise: clean shutdown within 2 s
    assert b"".join(d for _, d in read_chunks(rec)) == data
    assert "Traceback" not in gw.text()


def test_bad_flags_and_sources(tmp_path) -> None:
    assert_one_line(run_serve(), "one of the arguments")
    assert_one_line(run_serve("--simulate", "--serial", "/dev/x"), "not allowed")
    assert_one_line(run_serve("--simulate", "--mode", "bridge"), "--mode")
    assert_one_line(run_serve("--simulate", "--speed", "fast"), "speed")
    assert_one_line(run_serve("--simulate", "--prefix", "ifi/*"), "prefix")
    assert_one_line(run_serve("--serial", "bogus://nowhere", "--no-multicast"), "bogus")
    assert_one_line(run_serve("--replay", str(tmp_path / "missing.ifirec"), "--no-multicast"),
                    "no such file")


def test_malformed_zenoh_config(tmp_path) -> None:
    bad = tmp_path / "zenoh.json5"
    bad.write_text('{ mode: "peer", listen: { endpoints: [ }')
    assert_one_line(run_serve("--simulate", "--zenoh-config", str(bad)), "Zenoh config")
    assert_one_line(run_serve("--simulate", "--zenoh-config", str(tmp_path / "nope.json5")),
                    "Zenoh config")


def test_listen_endpoint_in_use(tmp_path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert_one_line(run_serve("--simulate", "--no-multicast", "--listen", ep(port)),
                        "Zenoh session")


def test_busy_port_is_a_one_line_error(tmp_path) -> None:
    pty = Pty()
    fd = os.open(pty.path, os.O_RDWR | os.O_NOCTTY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what another exclusive reader holds
        assert_one_line(run_serve("--serial", pty.path, "--no-multicast"), "busy")
    finally:
        os.close(fd)


def test_permission_denied_names_the_dialout_group(tmp_path) -> None:
    pty = Pty()
    os.chmod(pty.path, 0o600)
    os.chmod(pty.path, 0o000)

    def drop_root_override() -> None:
        # Root opens anything: take away the capabilities that let it ignore file modes.
        libc = ctypes.CDLL(None, use_errno=True)
        for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
            if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
                raise OSError(ctypes.get_errno(), "prctl")

    p = subprocess.run([sys.executable, "-m", "gateway", "serve", "--serial", pty.path,
                        "--no-multicast"], capture_output=True, text=True, timeout=30, env=ENV,
                       preexec_fn=drop_root_override if os.geteuid() == 0 else None)
    assert_one_line(p, "permission denied", "dialout")


def test_ifi_watch_json_lines(tmp_path, procs) -> None:
    port = free_port()
    start_gateway(procs, tmp_path, serve_args("--simulate", port=port))
    with client(port) as c:
        wait_for(lambda: gateway_alive(c), what="gateway")
    p = subprocess.run([sys.executable, "-m", "ifi_client.tools.watch", "--json", "--count", "6",
                        "--mode", "client", "--connect", ep(port), "--no-multicast"],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert p.returncode == 0, p.stderr
    msgs = [json.loads(x) for x in p.stdout.splitlines()]
    assert len(msgs) == 6
    assert {m["frame"] for m in msgs} <= {"legacy", "extended", "status"}
    assert all(len(m["raw"]) == 52 and m["team"] == 1234 for m in msgs)


def test_a_replay_that_ends_publishes_what_the_decoder_held(tmp_path, router, procs) -> None:
    # Five OI packets: too few for the mode to be settled before the capture ends.
    capture = tmp_path / "short.bin"
    oi = Simulator(source="oi")
    capture.write_bytes(oi.stream(5))
    with client(router) as c:
        got = Collector()
        c.subscribe("*", callback=got, history=False)
        start_gateway(procs, tmp_path, serve_args("--replay", str(capture), connect=router))
        wait_for(lambda: len(got) >= 5, what="the five held frames")
        assert [f.raw for f in got.frames()] == [oi.packet(i) for i in range(5)]
        assert {f.FRAME for f in got.frames()} == {"oi"}
        h = wait_for(lambda: (x := c.health("test-gw")) is not None
                     and x.source_state == "finished" and x, what="health: finished")
        assert h.packets["oi"] == 5
