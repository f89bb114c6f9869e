"""Real parts for gateway tests: pseudo-terminals, gateway subprocesses, loopback Zenoh.

Every Zenoh session here has multicast scouting off and tcp/127.0.0.1 endpoints on ports
picked free at run time. Every wait is bounded.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from ifi_client import Client
from ifi_client.client import ConnectError
from ifi_client.protocol.messages import Frame, RawPacket

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def zenoh_session(port: int, timestamping: bool = False) -> zenoh.Session:
    """A plain Zenoh session in client mode to the gateway or router on ``port``: what a
    stranger's tool (or an attacker) opens, none of the project's code in between."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{ep(port)}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if timestamping:
        conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


def wait_for(cond: Callable[[], Any], timeout: float = 10.0,
             what: str | Callable[[], str] = "condition") -> Any:
    """``cond()`` once it is true; ``what`` (or what it returns, said at the time out) names
    the wait."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    said = what() if callable(what) else what
    raise AssertionError(f"timed out after {timeout} s waiting for {said}")


def wait_matching(session: zenoh.Session, key: str, timeout: float = 10.0) -> None:
    """Wait until a subscriber on ``key`` is known to ``session`` (Zenoh's matching status on a
    probe publisher): the declaration has arrived, so what is put now is delivered."""
    probe = session.declare_publisher(key)
    try:
        wait_for(lambda: probe.matching_status.matching, timeout, f"a subscriber on {key}")
    finally:
        probe.undeclare()


def reached_gateway(c: Client, name: str = "test-gw", timeout: float = 10.0) -> None:
    """Return once a query from ``c`` has been answered by the gateway: Zenoh sends a session's
    declarations ahead of its later queries on the same link, so the subscriptions ``c``
    declared before calling this have reached the gateway (or the router in between)."""
    wait_for(lambda: c.health(name, timeout=0.5) is not None, timeout, f"an answer from {name}")


class Pty:
    """A pseudo-terminal: the gateway opens the slave path through pyserial, the test writes
    the master. ``link`` is a stable symlink that can be re-pointed (a replugged adapter)."""

    def __init__(self, link: Path | None = None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no line discipline on data written before the gateway opens
        self.path = os.ttyname(self._slave)
        self.link = link
        if link is not None:
            tmp = link.with_suffix(".new")
            if tmp.is_symlink():
                tmp.unlink()
            tmp.symlink_to(self.path)
            os.replace(tmp, link)

    @property
    def device(self) -> str:
        return str(self.link or self.path)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def write_paced(self, packets: Iterable[bytes], rate_hz: float) -> None:
        period = 1.0 / rate_hz
        t = time.monotonic()
        for p in packets:
            self.write(p)
            t += period
            delay = t - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self._slave)


class GatewayProc:
    """``ifi-gateway serve`` as a subprocess; stderr goes to a log file the test can read."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str] | None = None) -> None:
        self.log = log
        self._fh = open(log, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "gateway", "serve", *args],
                                     stdout=self._fh, stderr=subprocess.STDOUT,
                                     env=env or ENV)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._fh.close()
        return self.proc.returncode


def router_config(port: int) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("listen/endpoints", f'["{ep(port)}"]')
    c.insert_json5("connect/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("timestamping/enabled", "true")
    return c


def client(port: int) -> Client:
    """A client-mode ifi_client session to a router or gateway on ``port`` (retried while the
    other side starts)."""
    last: Exception | None = None
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            return Client(mode="client", connect=[ep(port)], multicast=False)
        except ConnectError as e:
            last = e
            time.sleep(0.1)
    raise AssertionError(f"could not connect to {ep(port)}: {last}")


class Collector:
    """Collects typed messages from callbacks, thread-safely."""

    def __init__(self) -> None:
        self.items: list[Any] = []
        self._lock = threading.Lock()

    def __call__(self, msg: Any) -> None:
        with self._lock:
            self.items.append(msg)

    def frames(self) -> list[Frame]:
        with self._lock:
            return [m for m in self.items if isinstance(m, Frame)]

    def raws(self) -> list[RawPacket]:
        with self._lock:
            return [m for m in self.items if isinstance(m, RawPacket)]

    def __len__(self) -> int:
        with self._lock:
            return len(self.items)


def without_time(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k != "rx_time_ns"}


def serve_args(*extra: str, port: int | None = None, connect: int | None = None) -> list[str]:
    args = ["--no-multicast", "--name", "test-gw", *extra]
    if port is not None:
        args += ["--listen", ep(port)]
    if connect is not None:
        args += ["--mode", "client", "--connect", ep(connect)]
    return args


def assert_delivered_in_order(got: list[int], sent: list[int], min_fraction: float) -> None:
    """What congestion control *drop* promises: every sequence number arrives at most once,
    in order, and nothing arrives that was not sent. Loss is allowed under overload; the
    test states how much it tolerates (``min_fraction`` of what was sent must arrive)."""
    assert len(got) == len(set(got)), "a duplicate arrived"
    assert got == sorted(got, key=sent.index), "out of order"
    assert set(got) <= set(sent), "something arrived that was not sent"
    assert len(got) >= min_fraction * len(sent), f"only {len(got)} of {len(sent)} arrived"


def start_gateway(procs: list[GatewayProc], tmp_path: Path, args: list[str]) -> GatewayProc:
    """A gateway subprocess, stopped by the ``procs`` fixture (conftest.py)."""
    g = GatewayProc(args, tmp_path / f"gateway{len(procs)}.log")
    procs.append(g)
    return g


def run_serve(*args: str, timeout: float = 30,
              env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gateway", "serve", *args],
                          capture_output=True, timeout=timeout, env=env or ENV, text=True)


def assert_one_line(p: subprocess.CompletedProcess, *words: str) -> None:
    """A usage error: exit code 2 and one line on stderr holding ``words``, no traceback."""
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    for w in words:
        assert w in lines[0], lines[0]
