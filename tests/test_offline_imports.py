"""The offline commands load only what they use: decoding or inspecting a file imports neither
Zenoh nor pyserial, nor the gateway's live modules, so the command starts as fast as its own
work allows. Each command runs in a fresh interpreter, which then lists what it imported."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from gwutil import ENV

from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e  # fresh interpreters

LIVE_ONLY = ("zenoh", "serial", "gateway.serve", "gateway.publisher", "gateway.sources",
             "ifi_client.client")

RUN = """
import json, sys
{call}
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
sys.exit(code)
"""

COMMANDS = {
    "ifi-gateway decode": "from gateway.cli import main\ncode = main(['decode', {file!r}, '-o', "
                          "{out!r}, '-q'])",
    "ifi-gateway decode --format csv": "from gateway.cli import main\ncode = main(['decode', "
                                       "{file!r}, '--format', 'csv', '-o', {out!r}, '-q'])",
    "ifi-gateway inspect": "from gateway.cli import main\ncode = main(['inspect', {file!r}])",
    "ifi-decode": "from ifi_client.tools.decode import main\ncode = main([{file!r}, '-o', "
                  "{out!r}, '-q'])",
}


def imported(call: str) -> list[str]:
    p = subprocess.run([sys.executable, "-c", RUN.format(call=call)], capture_output=True,
                       text=True, timeout=60, env=ENV)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize("command", COMMANDS)
def test_a_file_is_decoded_without_zenoh_or_serial(tmp_path: Path, command: str) -> None:
    capture = tmp_path / "cap.bin"
    capture.write_bytes(Simulator(source="rc").stream(100))
    out = tmp_path / "out"
    modules = imported(COMMANDS[command].format(file=str(capture), out=str(out)))
    assert "ifi_client.protocol.stream" in modules  # it did decode: not an empty run
    loaded = [m for m in modules if any(m == x or m.startswith(x + ".") for x in LIVE_ONLY)]
    assert loaded == [], f"{command} imported {loaded}"


def test_serve_still_finds_its_parser() -> None:
    """Serve's parser is built only when serve is named: it still is then, and in the
    top-level help beside every offline command."""
    p = subprocess.run([sys.executable, "-m", "gateway", "--help"], capture_output=True,
                       text=True, timeout=60, env=ENV)
    assert p.returncode == 0, p.stderr
    for command in ("decode", "simulate", "serve", "inspect", "capture"):
        assert command in p.stdout
    p = subprocess.run([sys.executable, "-m", "gateway", "serve", "--help"],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert p.returncode == 0, p.stderr
    assert "--serial" in p.stdout and "--connect" in p.stdout
