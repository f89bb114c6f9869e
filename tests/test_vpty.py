"""ifi-pty: a legacy program opens the virtual port with pyserial at 19200 8N1 and reads
exactly the packets the gateway published, in order, while other subscribers keep theirs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
import zenoh
from gwutil import (
    ENV,
    Collector,
    GatewayProc,
    client,
    ep,
    free_port,
    router_config,
    wait_for,
    wait_matching,
    zenoh_session,
)

from ifi_client.protocol.messages import Frame, RawPacket
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import FaultInjector, Faults, Simulator

pytestmark = pytest.mark.e2e  # real processes or Zenoh sessions


@pytest.mark.e2e
def test_legacy_program_reads_the_published_packets_in_order(tmp_path: Path) -> None:
    port = free_port()
    router = zenoh.open(router_config(port))
    link = tmp_path / "ttyIFI0"
    vpty = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.pty", "--link", str(link),
                             "--mode", "client", "--connect", ep(port), "--no-multicast"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    gw = None
    try:
        assert vpty.stdout is not None
        printed = vpty.stdout.readline().strip()
        assert printed.startswith("/dev/pts/") and str(link) in printed
        ser = serial.Serial(str(link), 19200, bytesize=8, parity="N", stopbits=1, timeout=0.2)
        with client(port) as c:
            other = Collector()  # another tool subscribed at the same time
            c.subscribe("raw", callback=other, history=False)
            wait_matching(router, "ifi/1234/raw")  # declared before the replay starts
            inj = FaultInjector(Faults(noise=0.05), seed=3)
            capture = tmp_path / "cap.bin"
            capture.write_bytes(b"".join(inj.apply(Simulator().packet(i)) for i in range(120)))
            gw = GatewayProc(["--replay", str(capture), "--speed", "2", "--no-multicast",
                              "--name", "src", "--mode", "client", "--connect", ep(port)],
                             tmp_path / "gw.log")
            ser.write(b"AT\r\n" * 5)  # a legacy program poking the port: ignored
            got = bytearray()
            deadline = time.monotonic() + 30
            while len(got) < 120 * 26 and time.monotonic() < deadline:
                got += ser.read(4096)
            wait_for(lambda: len(other) >= 120, what="the other subscriber's packets")
            published = [m.raw for m in other.items]
            d = StreamDecoder()
            frames = [f.raw for f in d.receive_data(bytes(got)) + d.end_of_stream()
                      if isinstance(f, Frame)]
            assert frames == published
            assert bytes(got) == b"".join(published)  # the original bytes, nothing else

            # The gateway goes away: the port stays open and silent.
            gw.stop()
            stopped = time.monotonic()
            assert ser.read(4096) + ser.read(4096) == b""
            assert ser.is_open and vpty.poll() is None
            # It comes back: data resumes. ifi-pty lets another publisher of the same team take
            # over once the one it followed has been silent for a second (not sooner: two
            # gateways for one team must not interleave their bytes), so the new one starts
            # after that.
            while time.monotonic() - stopped < 1.2:
                assert ser.read(4096) == b""
            other.items.clear()
            gw = GatewayProc(["--replay", str(capture), "--speed", "4", "--no-multicast",
                              "--name", "src2", "--mode", "client", "--connect", ep(port)],
                             tmp_path / "gw2.log")
            again = bytearray()
            deadline = time.monotonic() + 30
            while len(again) < 120 * 26 and time.monotonic() < deadline:
                again += ser.read(4096)
            wait_for(lambda: len(other) >= 120, what="the second run's packets")
            assert bytes(again) == b"".join(m.raw for m in other.items)
        ser.close()
    finally:
        if gw is not None:
            gw.stop()
        vpty.send_signal(signal.SIGTERM)
        _, err = vpty.communicate(timeout=10)
        router.close()
    assert vpty.returncode == 0, err
    assert "discarded 20 bytes written by the program" in err
    assert not link.exists()


def read_available(fd: int) -> bytes:
    """Everything waiting on a non-blocking descriptor, as a program that does not flush."""
    out = b""
    try:
        while chunk := os.read(fd, 100_000):
            out += chunk
    except BlockingIOError:
        pass
    return out


def test_unread_packets_go_stale_whole_not_torn() -> None:
    from ifi_client.tools.pty import MAX_BACKLOG, VirtualPort

    port = VirtualPort()
    try:
        sim = Simulator()
        sent = [sim.packet(i) for i in range(200)]
        for p in sent:  # nobody reads for ~3 s of packets
            port.send(p)
        wait_for(lambda: port.written >= 200, timeout=20, what="the writer")
        # A program that opens the port without flushing it (pyserial flushes on open).
        fd = os.open(port.path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        try:
            waiting = read_available(fd)
        finally:
            os.close(fd)
        assert 0 < len(waiting) <= MAX_BACKLOG
        assert len(waiting) % 26 == 0  # whole packets only
        chunks = [waiting[i:i + 26] for i in range(0, len(waiting), 26)]
        assert chunks == sent[-len(chunks):]  # the newest ones, in order
    finally:
        port.close()


def test_a_program_that_pauses_mid_packet_never_reads_a_torn_one() -> None:
    from ifi_client.tools.pty import VirtualPort

    port = VirtualPort()
    fd = os.open(port.path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        sim = Simulator()
        sent = [sim.packet(i) for i in range(150)]
        port.send(sent[0])
        wait_for(lambda: port.written >= 1, what="the first packet")
        head = os.read(fd, 10)  # the program reads 10 bytes, then stalls
        for p in sent[1:]:
            port.send(p)
        wait_for(lambda: port.written >= 150, timeout=20, what="the writer")
        got = head + read_available(fd)
        assert len(got) % 26 == 0
        packets = [got[i:i + 26] for i in range(0, len(got), 26)]
        assert packets[0] == sent[0]  # the packet it was in the middle of, finished
        assert all(p in sent for p in packets)  # nothing torn
        assert packets[1:] == sent[-(len(packets) - 1):]  # then the newest, in order
    finally:
        os.close(fd)
        port.close()


def test_exit_line_counts_delivered_and_stale_apart() -> None:
    from ifi_client.tools.pty import VirtualPort

    port = VirtualPort()
    fd = os.open(port.path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        sim = Simulator()
        for i in range(10):
            port.send(sim.packet(i))
        wait_for(lambda: port.written >= 10, what="the first packets")
        read = read_available(fd)
        assert len(read) == 260
        for i in range(10, 200):  # nobody reads for ~3 s of packets: most go stale
            port.send(sim.packet(i))
        wait_for(lambda: port.written >= 200, timeout=20, what="the writer")
    finally:
        os.close(fd)
        port.close()
    assert port.stale > 0
    assert port.delivered == 10  # what the program read, not what was written
    assert port.written == 10 + port.stale + port.unread_at_close
    line = port.summary()
    assert line.startswith(f"delivered 10 packets to the program, dropped {port.stale} as stale")
    assert f"{port.unread_at_close} unread at exit" in line


def _raw(team: int, frame: str, raw: bytes, seq: int = 0) -> bytes:
    return RawPacket(seq, 0, frame, team, raw).to_msgpack()


@pytest.mark.e2e
def test_only_real_packets_from_the_followed_gateway_reach_the_program(tmp_path: Path) -> None:
    port = free_port()
    router = zenoh.open(router_config(port))
    vpty = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.pty", "--mode", "client",
                             "--connect", ep(port), "--no-multicast"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    gw = None
    sim = Simulator()
    real = [sim.packet(i) for i in range(300)]
    try:
        assert vpty.stdout is not None
        path = vpty.stdout.readline().strip()
        ser = serial.Serial(path, 19200, timeout=0.2)
        with zenoh_session(port, timestamping=True) as evil:
            legacy = real[2]  # a Legacy packet of team 1234
            assert decode_packet(legacy).FRAME == "legacy"
            other_team = bytearray(legacy)
            other_team[9] ^= 0x01  # team 1235 in the bytes
            fakes = {
                "ifi/1234/raw": [
                    b"\x93garbage",  # not msgpack of a raw message
                    _raw(1234, "legacy", bytes(26)),  # no FF FF marker
                    _raw(1234, "legacy", legacy[:20]),  # short
                    _raw(1234, "legacy", os.urandom(24).rjust(26, b"\xff")),  # random data
                    _raw(1234, "legacy", bytes(other_team)),  # bytes say another team
                    _raw(1234, "status", legacy),  # decodes as legacy, says status
                    _raw(77, "legacy", legacy),  # message team differs from the key
                ],
                "ifi/1235/raw": [_raw(1234, "legacy", legacy)],  # key team differs
            }
            capture = tmp_path / "cap.bin"
            capture.write_bytes(b"".join(real))
            gw = GatewayProc(["--replay", str(capture), "--speed", "1", "--no-multicast",
                              "--name", "real", "--mode", "client", "--connect", ep(port)],
                             tmp_path / "gw.log")
            got = bytearray()
            deadline = time.monotonic() + 60
            while len(got) < 26 * 20 and time.monotonic() < deadline:
                got += ser.read(4096)  # the real stream is flowing
            # While it flows: invalid packets, and valid-looking ones from another session.
            for _ in range(3):
                for key, payloads in fakes.items():
                    for payload in payloads:
                        evil.put(key, payload)
            for i in range(40):
                forged = bytearray(sim.packet(1000 + i))
                forged[16] = 0x11  # a PWM / battery byte no real packet of this run has
                f = decode_packet(bytes(forged))
                kind = f.FRAME if f is not None else "undefined"
                evil.put("ifi/1234/raw", _raw(1234, kind, bytes(forged), 1000 + i))
            deadline = time.monotonic() + 60
            while len(got) < 26 * 300 and time.monotonic() < deadline:
                got += ser.read(4096)
        ser.close()
    finally:
        if gw is not None:
            gw.stop()
        vpty.send_signal(signal.SIGTERM)
        _, err = vpty.communicate(timeout=10)
        router.close()
    assert bytes(got) == b"".join(real)  # exactly the gateway's packets, nothing else
    assert "refused 24 invalid raw messages" in err, err
    assert "ignored 40 from a publisher not followed" in err, err
    assert "delivered 300 packets to the program" in err, err
