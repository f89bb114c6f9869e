"""Files and inputs without end (issue 22, row 12): a long garbage tail after a recording is
damage, not a torn write; a FIFO or a device given to decode is read within bounds and said;
an unwritable ``--record`` folder is found before the gateway starts."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from gwutil import ENV, free_port

from ifi_client.protocol.recording import (
    MAX_RECORD,
    InputStopped,
    RecordingWriter,
    read_chunks,
)
from ifi_client.simulator import Simulator


def recording(tmp_path: Path, packets: int = 400) -> tuple[Path, list[bytes]]:
    sim = Simulator()
    sent = [sim.packet(i) for i in range(packets)]
    w = RecordingWriter(tmp_path / "rec", name_prefix="t")
    t0 = 1_765_000_000 * 10**9
    for i, p in enumerate(sent):
        w.write(t0 + i * 26_000_000, p)
    w.close()
    assert w.path is not None
    return w.path, sent


def decode(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, timeout=timeout,
                          env=ENV)


@pytest.mark.slow
def test_an_8_mb_garbage_tail_is_damage_not_a_torn_write(tmp_path: Path) -> None:
    rec, sent = recording(tmp_path)
    with open(rec, "ab") as fh:
        fh.write(random.Random(22).randbytes(8 * 2**20))
    for cmd in (("gateway", "decode"), ("ifi_client.tools.decode",)):
        p = decode(*cmd, str(rec))
        err = p.stderr.decode()
        assert p.returncode == 1, err
        assert "to the end" in err and "no valid record" in err, err
        assert "stopped mid-write" not in err
        assert len(p.stdout.splitlines()) >= len(sent) - 2  # what came before is decoded


def test_a_tail_longer_than_one_record_is_damage_a_short_one_torn(tmp_path: Path) -> None:
    rec, _ = recording(tmp_path)
    good = rec.read_bytes()
    for tail, torn in ((good[-36:-10], True),  # a record cut short: what a crash leaves
                       (random.Random(2).randbytes(2 * MAX_RECORD), False),  # too long
                       (random.Random(1).randbytes(100), False)):  # no header in time
        rec.write_bytes(good + tail)
        damage: list = []
        chunks = list(read_chunks(rec, damage))
        assert len(chunks) >= 399
        assert len(damage) == 1 and damage[0].resumed_at is None
        assert damage[0].torn_tail is torn, (tail[:20], damage)


def test_dev_zero_is_read_within_bounds_and_said(tmp_path: Path) -> None:
    p = decode("ifi_client.tools.decode", "/dev/zero", "-q")
    err = p.stderr.decode()
    assert "/dev/zero is a character device, not a file" in err, err
    assert "stopped" in err
    damage: list = []
    total = sum(len(d) for _, d in read_chunks("/dev/zero", damage, max_bytes=100_000)
                if isinstance(d, bytes))
    assert total == 100_000
    assert isinstance(damage[0], InputStopped) and damage[0].read == 100_000


@pytest.mark.e2e
@pytest.mark.parametrize("command", [["gateway", "decode"], ["ifi_client.tools.decode"]])
def test_decode_takes_its_limits_from_the_command_line(command: list[str], tmp_path) -> None:
    """``--max-bytes`` bounds an endless input, said in one line; a FIFO whose writer goes
    quiet stops at ``--seconds``, and the packets before it are decoded."""
    out = tmp_path / "zero.jsonl"
    p = decode(*command, "/dev/zero", "--max-bytes", "52000", "-o", str(out))
    err = p.stderr.decode()
    assert "read 52000 bytes, then stopped (at most 52000 bytes)" in err, err
    assert p.returncode == 1 and "Traceback" not in err
    fifo = tmp_path / "port"
    os.mkfifo(fifo)
    sim = Simulator()
    sent = b"".join(sim.packet(i) for i in range(40))
    done = threading.Event()

    def writer() -> None:  # 40 packets, then the line goes quiet with the FIFO held open
        with open(fifo, "wb") as fh:
            fh.write(sent)
            fh.flush()
            done.wait(60)

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    try:
        p = decode(*command, str(fifo), "--seconds", "1", "-o", str(out))
    finally:
        done.set()
        t.join(timeout=5)
    err = p.stderr.decode()
    assert "is a FIFO, not a file" in err and "after 1 s" in err, err
    assert len(out.read_text().splitlines()) == 40
    bad = decode(*command, "/dev/zero", "--max-bytes", "5")
    assert bad.returncode == 2 and len(bad.stderr.decode().strip().splitlines()) == 1


@pytest.mark.slow  # waits for its deadline
def test_a_fifo_with_a_silent_writer_stops_at_its_deadline(tmp_path: Path) -> None:
    fifo = tmp_path / "port"
    os.mkfifo(fifo)
    opened = threading.Event()

    def writer() -> None:  # writes one packet, then holds the FIFO open and says nothing
        with open(fifo, "wb") as fh:
            fh.write(Simulator().packet(0))
            fh.flush()
            opened.wait(30)

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    try:
        damage: list = []
        chunks = [d for _, d in read_chunks(fifo, damage, seconds=0.5)]
        assert b"".join(c for c in chunks if isinstance(c, bytes)) == Simulator().packet(0)
        assert len(damage) == 1 and isinstance(damage[0], InputStopped)
        assert damage[0].what == "a FIFO" and "after 0.5 s" in str(damage[0])
    finally:
        opened.set()
        t.join(timeout=5)


@pytest.mark.e2e
def test_an_unwritable_record_folder_is_found_at_start() -> None:
    folder = "/sys"  # exists, is a folder, and no one (root included) may create files in it
    assert os.path.isdir(folder)
    p = decode("gateway", "serve", "--simulate", "--record", folder, "--no-multicast",
               "--listen", f"tcp/127.0.0.1:{free_port()}", timeout=60)
    lines = p.stderr.decode().strip().splitlines()
    assert p.returncode == 2, lines
    assert lines[-1].startswith(f"ifi-gateway: error: cannot record to {folder}: ")
    assert not any("gateway test" in line or "-> ifi/" in line for line in lines)
