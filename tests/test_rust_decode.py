"""The Rust `decode` example and `ifi-gateway decode` print the same JSON lines, byte for byte,
for a recording (`.ifirec`, what `serve --record` writes) and a raw capture: one contract, two
readers. Cargo is required: without it this test fails (it does not skip)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT
from gwutil import ENV

from ifi_client.protocol.recording import RESET, RecordingWriter
from ifi_client.simulator import FaultInjector, Faults, Simulator

pytestmark = pytest.mark.e2e

CRATE = ROOT / "clients" / "rust"
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", CRATE / "target"))


@pytest.fixture(scope="module")
def decode_example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This checkout's `decode` example, copied aside (a target folder shared by several
    checkouts holds one `examples/decode` for whoever built last)."""
    cargo = shutil.which("cargo")
    assert cargo, "cargo is needed for the Rust examples (install Rust with rustup)"
    p = subprocess.run([cargo, "build", "--quiet", "--example", "decode"], cwd=CRATE,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    built = TARGET / "debug" / "examples"
    inode = (built / "decode").stat().st_ino
    hashed = [f for f in built.glob("decode-*") if f.stat().st_ino == inode]
    mine = tmp_path_factory.mktemp("rust-decode") / "decode"
    shutil.copy2(hashed[0] if hashed else built / "decode", mine)
    return mine


def recording(folder: Path, source: str) -> Path:
    """A recording as the gateway writes one: reads of uneven sizes stamped with their
    receive times, a reopened source (a reset) half-way, some damage on the line."""
    sim = Simulator(source=source, team=1234, channel=7, seed=3)
    faults = FaultInjector(Faults.parse("noise=0.01,drop=0.005,flip=0.002"), seed=4)
    stream = b"".join(faults.apply(p) for p in sim.packets(3000))
    writer = RecordingWriter(folder)
    t = 1_765_000_000_000_000_000
    sizes = (1, 7, 26, 64, 300, 4096)
    i = n = 0
    while i < len(stream):
        piece = stream[i:i + sizes[n % len(sizes)]]
        writer.write(t, piece)
        i += len(piece)
        n += 1
        t += 3_000_000
        if n == 500:
            writer.write(t, RESET)
    writer.close()
    assert writer.path is not None
    return writer.path


def _decode_both(example: Path, path: Path) -> tuple[bytes, bytes]:
    ours = subprocess.run([sys.executable, "-m", "gateway", "decode", "-q", str(path)],
                          capture_output=True, timeout=300, env=ENV)
    assert ours.returncode in (0, 1), ours.stderr
    rust = subprocess.run([str(example), "--confirm", str(path)], capture_output=True,
                          timeout=300)
    assert rust.returncode == ours.returncode, rust.stderr
    return ours.stdout, rust.stdout


@pytest.mark.parametrize("source", ["rc", "oi"])
def test_rust_decode_prints_what_ifi_gateway_decode_prints_for_a_recording(
        decode_example: Path, tmp_path: Path, source: str) -> None:
    path = recording(tmp_path / "rec", source)
    assert path.suffix == ".ifirec"
    ours, rust = _decode_both(decode_example, path)
    assert ours.count(b"\n") > 1000  # frames, not an empty agreement
    if rust != ours:
        ours_lines, rust_lines = ours.splitlines(), rust.splitlines()
        first = next((i for i, (a, b) in enumerate(zip(ours_lines, rust_lines)) if a != b),
                     min(len(ours_lines), len(rust_lines)))
        raise AssertionError(
            f"line {first + 1} differs ({len(ours_lines)} lines from ifi-gateway decode, "
            f"{len(rust_lines)} from Rust):\n"
            f"python: {ours_lines[first:first + 1]!r}\nrust:   {rust_lines[first:first + 1]!r}")


def test_rust_decode_prints_what_ifi_gateway_decode_prints_for_a_raw_capture(
        decode_example: Path, tmp_path: Path) -> None:
    path = tmp_path / "raw.bin"
    path.write_bytes(Simulator(source="rc", team=1234, seed=5).stream(2000))
    ours, rust = _decode_both(decode_example, path)
    assert ours.count(b"\n") > 1000 and rust == ours
