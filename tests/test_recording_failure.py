"""The live path outlives its side jobs: a recording that fails (a really full filesystem, the
file removed, permission) stops recording with one log line and a health
field, while decoding and publishing go on and SIGTERM still stops the gateway within 2 s.
And a replugged device keeps the bytes that were waiting when it was reopened."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from gwutil import (
    Collector,
    GatewayProc,
    Pty,
    client,
    reached_gateway,
    serve_args,
    wait_for,
)

from ifi_client.protocol.messages import StatusFrame
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e

SIM = Simulator(source="rc", team=1234)


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A real 64 KiB filesystem (tmpfs; the tests run as root), nearly full already."""
    disk = tmp_path / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], check=True)
    try:
        filler = disk / "filler"
        with open(filler, "wb") as fh:
            try:
                fh.write(b"\0" * (64 * 1024 - 3 * 1024))  # leave about 3 KiB: ~2 s of data
            except OSError:
                pass
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def recording_error(c, name: str = "test-gw") -> str:
    h = c.health(name, timeout=0.5)
    return h.recording_error if h is not None else ""


def assert_live_path_unharmed(c, gw: GatewayProc) -> None:
    """After the failure: 40 status frames in a row with no packet lost (seq steps by 3, one
    status per RC rotation), then SIGTERM stops the gateway within 2 s, cleanly."""
    got = Collector()
    c.subscribe("status", team=1234, callback=got, history=False)
    wait_for(lambda: len(got) >= 40, timeout=20, what="40 status frames after the failure")
    seqs = [f.seq for f in got.frames()[:40]]
    assert all(isinstance(f, StatusFrame) for f in got.frames())
    assert [b - a for a, b in itertools.pairwise(seqs)] == [3] * 39, seqs
    stopped = [ln for ln in gw.text().splitlines() if "recording stopped" in ln]
    assert len(stopped) == 1, gw.text()
    gw.signal(signal.SIGTERM)
    assert gw.wait(timeout=2.0) == 0
    assert "Traceback" not in gw.text()


def start(tmp_path: Path, router: int, record: Path) -> GatewayProc:
    return GatewayProc(serve_args("--simulate", "--record", str(record), connect=router),
                       tmp_path / "gateway.log")


def test_a_full_disk_stops_recording_not_telemetry(tmp_path, router, tiny_disk) -> None:
    gw = start(tmp_path, router, tiny_disk)
    try:
        with client(router) as c:
            err = wait_for(lambda: recording_error(c), timeout=20, what="recording_error")
            assert "No space left on device" in err and "recording stopped" in err
            h = c.health("test-gw")
            assert h is not None and h.recording == "" and h.source_state == "open"
            assert_live_path_unharmed(c, gw)
    finally:
        gw.stop()


def test_a_removed_file_stops_recording_not_telemetry(tmp_path, router) -> None:
    rec = tmp_path / "rec"
    gw = start(tmp_path, router, rec)
    try:
        with client(router) as c:
            path = wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) and h.recording,
                            timeout=15, what="recording file")
            os.unlink(path)
            err = wait_for(lambda: recording_error(c), timeout=10, what="recording_error")
            assert "removed" in err and path in err
            assert_live_path_unharmed(c, gw)
    finally:
        gw.stop()


@pytest.mark.parametrize("error", [PermissionError(13, "Permission denied"),
                                   OSError(28, "No space left on device")])
def test_record_failure_is_one_line_and_a_health_field(tmp_path, caplog, error) -> None:
    """Unit: whatever OSError the writer raises (permission on a rotated file, a full disk
    at a flush), the gateway drops the recorder once, logs once, and says why in health."""
    import threading

    from gateway.serve import Gateway
    from ifi_client.protocol.recording import RecordingWriter

    class FailingWriter(RecordingWriter):
        def write(self, t_ns, data):  # type: ignore[no-untyped-def]
            raise error

    class Pub:
        prefix, name = "ifi", "unit"

    class Src:
        idle_timeout = None

    gw = Gateway(source=Src(), decoder=None, publisher=Pub(),  # type: ignore[arg-type]
                 recorder=FailingWriter(tmp_path), stop=threading.Event())
    with caplog.at_level("ERROR", logger="ifi-gateway"):
        for _ in range(3):
            gw._record(1, b"data")
    assert gw.recorder is None
    assert error.strerror in gw.recording_error and "recording stopped" in gw.recording_error
    assert [r.getMessage() for r in caplog.records] == [gw.recording_error]


def test_a_replug_keeps_the_bytes_waiting_at_reopen(tmp_path, router) -> None:
    link = tmp_path / "ttyUSB-IFI"
    pty = Pty(link)
    gw = GatewayProc(serve_args("--serial", str(link), connect=router), tmp_path / "gw.log")
    try:
        with client(router) as c:
            got = Collector()
            c.subscribe("*", team=1234, callback=got, history=False)
            wait_for(lambda: "test-gw" in c.gateways(timeout=0.5), timeout=15, what="gateway")
            reached_gateway(c)
            pty.write_paced([SIM.packet(i) for i in range(30)], rate_hz=200)
            wait_for(lambda: len(got) >= 30, what="first 30 frames")
            for _ in range(5):  # five replugs, each with packets waiting before the reopen
                n = len(got)
                pty.unplug()
                link.unlink()
                wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                         and h.source_state == "reconnecting", what="health: reconnecting")
                pty = Pty(link)
                pty.write(b"".join(SIM.packet(i) for i in range(n, n + 30)))
                wait_for(lambda n=n: len(got) >= n + 30, timeout=10,
                         what=f"the 30 packets waiting at reopen, not {len(got) - n}")
            frames = got.frames()
            assert [f.packet_number for f in frames] == [i % 256 for i in range(180)]
    finally:
        gw.stop()


def test_sigkill_while_recording_loses_at_most_the_last_flush(tmp_path: Path, router: int
                                                              ) -> None:
    """A held row: the gateway killed outright (power cut, OOM killer) loses only what was
    read since its last flush (every 0.5 s), and the file decodes."""
    import time

    from ifi_client.protocol.recording import read_chunks
    from ifi_client.protocol.stream import StreamDecoder

    rec = tmp_path / "rec"
    pty = Pty()
    gw = GatewayProc(serve_args("--serial", pty.device, "--record", str(rec), connect=router),
                     tmp_path / "gateway.log")
    try:
        with client(router) as c:
            wait_for(lambda: "test-gw" in c.gateways(timeout=0.5), timeout=15, what="gateway")
        sent: list[tuple[float, bytes]] = []
        t = time.monotonic()
        for i in range(80):  # two seconds at the real rate
            packet = SIM.packet(i)
            pty.write(packet)
            sent.append((time.monotonic(), packet))
            t += 1 / 40
            time.sleep(max(0.0, t - time.monotonic()))
        killed = time.monotonic()
        gw.proc.kill()
        gw.proc.wait(timeout=10)
    finally:
        gw.stop()
    recorded = b"".join(d for _, d in read_chunks(rec) if isinstance(d, bytes))
    everything = b"".join(p for _, p in sent)
    # At most 0.5 s since the last flush; another 0.5 s allowed for a loaded machine.
    must = b"".join(p for when, p in sent if when < killed - 1.0)
    assert recorded == everything[:len(recorded)] and len(recorded) >= len(must)
    d = StreamDecoder()
    frames = [f for f in d.receive_data(recorded) + d.end_of_stream() if hasattr(f, "FRAME")]
    assert len(frames) >= len(must) // 26
