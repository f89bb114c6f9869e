"""Windows, checked from here: the gateway and the laptop tools where ``fcntl``, ``termios``,
``tty`` and ``pty`` do not exist.

Each check runs a fresh interpreter in which those four modules cannot be imported (as on
Windows), so nothing this process imported earlier can hide a dependency on them. pyserial is
imported first, before they go: it picks its own backend by platform (``serialwin32`` on
Windows, ``serialposix`` here), which is its business; what is checked is ours. The
gateway's read path for a COM port is pyserial's own ``read``; a ``socket://`` URL takes the
same branch, so the gateway is tested end to end through one.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from gwutil import ENV, Collector, client, free_port, reached_gateway, wait_for, without_time

from ifi_client import __version__
from ifi_client.protocol.messages import Frame
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e  # fresh interpreters

POSIX_ONLY = ("fcntl", "termios", "tty", "pty")
BLOCK = ("import sys, serial, serial.tools.list_ports  # their platform backends, first\n"
         f"for _m in {POSIX_ONLY!r}:\n"
         "    sys.modules[_m] = None  # import raises ImportError, as on Windows\n")


def run_blocked(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


def test_every_module_imports_without_the_posix_terminal_modules() -> None:
    p = run_blocked(
        "import importlib, pkgutil, gateway, ifi_client\n"
        "names = []\n"
        "for pkg in (ifi_client, gateway):\n"
        "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "        if m.name.endswith('__main__'):\n"
        "            continue\n"
        "        importlib.import_module(m.name)\n"
        "        names.append(m.name)\n"
        "print(len(names))\n")
    assert p.returncode == 0, p.stderr
    assert int(p.stdout) >= 30  # every module of both packages, not an empty walk


def test_ifi_pty_says_it_needs_a_pseudo_terminal() -> None:
    p = run_blocked("from ifi_client.tools.pty import main\nsys.exit(main([]))")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "pseudo-terminal" in p.stderr, p.stderr


def test_the_offline_tools_run_without_them(tmp_path) -> None:
    capture = tmp_path / "match.bin"
    capture.write_bytes(Simulator(source="rc").stream(90))
    p = run_blocked("from ifi_client.tools.decode import main\n"
                    f"sys.exit(main([{str(capture)!r}]))")
    assert p.returncode == 0, p.stderr
    assert p.stdout.count("\n") == 90


class PacketServer:
    """A TCP server standing in for a COM port: the gateway opens ``socket://`` to it and
    reads through pyserial's own ``read``; the test sends packets when the gateway is in."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.url = f"socket://127.0.0.1:{self.sock.getsockname()[1]}"
        self.conn: socket.socket | None = None
        self._accepted = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        self.sock.settimeout(30)
        try:
            self.conn, _ = self.sock.accept()
        except OSError:
            return
        self._accepted.set()

    def send_paced(self, packets: list[bytes], rate_hz: float) -> None:
        assert self._accepted.wait(20), "the gateway never connected"
        assert self.conn is not None
        for p in packets:
            self.conn.sendall(p)
            time.sleep(1 / rate_hz)

    def close(self) -> None:
        for s in (self.conn, self.sock):
            if s is not None:
                s.close()


def test_the_gateway_reads_through_pyserials_read_and_publishes(tmp_path) -> None:
    """The COM-port branch end to end: a gateway that cannot import the four modules reads a
    ``socket://`` URL, publishes every frame as decoded, and stops on a signal with exit 0."""
    server = PacketServer()
    port = free_port()
    log = tmp_path / "gateway.log"
    code = ("import runpy\n"
            f"sys.argv = ['ifi-gateway', 'serve', '--serial', {server.url!r}, '--no-multicast',"
            f" '--name', 'test-gw', '--listen', 'tcp/127.0.0.1:{port}']\n"
            "runpy.run_module('gateway', run_name='__main__')\n")
    with open(log, "wb") as fh:
        gw = subprocess.Popen([sys.executable, "-c", BLOCK + code], stdout=fh,
                              stderr=subprocess.STDOUT, env=ENV)
    try:
        sim = Simulator(source="rc", team=1234)
        packets = [sim.packet(i) for i in range(120)]
        want = [f for f in StreamDecoder().receive_data(b"".join(packets))
                if isinstance(f, Frame)]
        with client(port) as c:
            got = Collector()
            c.subscribe("*", callback=got, history=False)
            reached_gateway(c)
            server.send_paced(packets, rate_hz=200)
            wait_for(lambda: len(got.frames()) >= len(want), timeout=20,
                     what=f"{len(want)} frames ({len(got.frames())} so far; log: {log})")
            assert [without_time(f.to_dict()) for f in got.frames()] == [
                without_time(f.to_dict()) for f in want]
            health = c.health("test-gw")
            assert health is not None and health.source_state == "open"
            assert health.version == __version__  # the one version (tests/test_version.py)
        gw.send_signal(signal.SIGTERM)
        assert gw.wait(timeout=10) == 0, log.read_text()
    finally:
        if gw.poll() is None:
            gw.kill()
            gw.wait()
        server.close()
    assert "Traceback" not in log.read_text(), log.read_text()
