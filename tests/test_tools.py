"""The tools as a user meets them: real subprocesses, real Zenoh sessions on loopback.

Bad input is one line naming the bad value, exit 2, in both languages; a tool started before
its router waits for it, says so once, starts when it comes and rejoins it when it comes back;
``ifi-watch`` says when no gateway is heard and never passes terminal escapes through; the
development script's first run and Ctrl-C behave.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT, load_vectors
from gwutil import ENV, GatewayProc, ep, free_port, router_config, wait_for, zenoh_session

from ifi_client.protocol.messages import Health
from ifi_client.protocol.validate import decode_message

pytestmark = pytest.mark.e2e

TOOLS = {
    "ifi-watch": [sys.executable, "-m", "ifi_client.tools.watch"],
    "ifi-pty": [sys.executable, "-m", "ifi_client.tools.pty"],
    "ifi-web": [sys.executable, "-m", "ifi_client.tools.web"],
    "ifi-decode": [sys.executable, "-m", "ifi_client.tools.decode"],
    "ifi-gateway": [sys.executable, "-m", "gateway"],
}
CRATE = ROOT / "clients" / "rust"
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", CRATE / "target"))
DEBUG_TEXT = ("Json5Err", "location: Some", "Location {", "Traceback", "usage:", ".rs:")


class Proc:
    """A tool as a subprocess whose stdout and stderr lines are collected as they come."""

    def __init__(self, cmd: list[str], **kw: object) -> None:
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=ENV, **kw)  # type: ignore[call-overload]
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(s, d), daemon=True)
                         for s, d in ((self.p.stdout, self.out), (self.p.stderr, self.err))]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line)

    def wait_err(self, text: str, timeout: float = 20.0) -> str:
        return wait_for(lambda: next((x for x in self.err if text in x), None), timeout,
                        f"{text!r} on stderr (got {self.err[-5:]})")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            rc = self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            rc = self.p.wait(timeout=5)
        for t in self._threads:
            t.join(timeout=5)
        return rc


def run(cmd: list[str], timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV)


def assert_one_line(p: subprocess.CompletedProcess, prog: str, *words: str) -> None:
    err = p.stderr
    assert p.returncode == 2, (p.returncode, err)
    assert err.count("\n") == 1, err
    assert err.startswith(f"{prog}: error: "), err
    for bad in DEBUG_TEXT:
        assert bad not in err, err
    for w in words:
        assert w in err, (w, err)


BAD_INPUT = [
    ("ifi-watch", ["--bogus"], ["--bogus"]),
    ("ifi-watch", ["--team", "99999"], ["99999", "0-4095"]),
    ("ifi-watch", ["--count", "many"], ["many", "whole number"]),
    ("ifi-watch", ["--listen", "garbage"], ["garbage", "<protocol>/<address>"]),
    ("ifi-watch", ["--mode", "client"], ["--connect", "address"]),
    ("ifi-watch", ["--mode", "client", "--zenoh-config", "/no/such.json5"], ["/no/such.json5"]),
    ("ifi-pty", ["--bogus"], ["--bogus"]),
    ("ifi-pty", ["--mode", "client"], ["--connect"]),
    ("ifi-pty", ["--connect", "tcp/127.0.0.1:notaport", "--mode", "client"], ["notaport"]),
    ("ifi-web", ["--bind", "x"], ["'x'", "HOST:PORT"]),
    ("ifi-web", ["--bogus"], ["--bogus"]),
    ("ifi-web", ["--mode", "client"], ["--connect"]),
    ("ifi-web", ["--token", "short"], ["--token", "8"]),
    ("ifi-decode", ["--bogus"], ["--bogus"]),
    ("ifi-gateway", ["serve", "--bogus"], ["--bogus"]),
    ("ifi-gateway", ["--bogus"], ["--bogus"]),
    ("ifi-gateway", ["serve", "--simulate", "--mode", "client"], ["--connect"]),
    ("ifi-gateway", ["serve", "--simulate", "--listen", "garbage"], ["garbage"]),
]


@pytest.mark.parametrize(("prog", "args", "words"), BAD_INPUT,
                         ids=[f"{p} {' '.join(a)}" for p, a, _ in BAD_INPUT])
def test_bad_input_is_one_line_naming_it_and_exit_2(prog: str, args: list[str],
                                                    words: list[str]) -> None:
    assert_one_line(run(TOOLS[prog] + args), prog, *words)


@pytest.fixture(scope="module")
def examples(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This checkout's Rust examples. A target folder shared by several checkouts holds one
    ``examples/watch`` for whoever built last, so the build's own hashed file (the one the
    uplifted name is a hard link to right after the build) is copied aside at once."""
    cargo = shutil.which("cargo")
    assert cargo, "cargo is needed for the Rust examples (install Rust with rustup)"
    p = subprocess.run([cargo, "build", "--quiet", "--examples"], cwd=CRATE,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    built = TARGET / "debug" / "examples"
    mine = tmp_path_factory.mktemp("examples")
    for name in ("watch", "decode", "encode", "bench"):
        inode = (built / name).stat().st_ino
        hashed = [f for f in built.glob(f"{name}-*") if f.stat().st_ino == inode]
        shutil.copy2(hashed[0] if hashed else built / name, mine / name)
    return mine


RUST_BAD = [
    ("watch", ["--bogus"], ["--bogus"]),
    ("watch", ["--team", "5000"], ["5000", "0-4095"]),
    ("watch", ["--listen", "garbage"], ["garbage", "<protocol>/<address>"]),
    ("watch", ["--mode", "client"], ["--connect"]),
    ("watch", ["--mode", "sideways"], ["sideways", "peer, client or router"]),
    ("watch", ["--count", "x"], ["whole number"]),
    ("decode", [], ["CAPTURE"]),
    ("decode", ["/no/such/file"], ["/no/such/file"]),
    ("decode", ["f", "both"], ["both", "auto, rc or oi"]),
    ("encode", ["--x"], ["--x"]),
    ("bench", ["lots"], ["lots"]),
]


@pytest.mark.parametrize(("example", "args", "words"), RUST_BAD,
                         ids=[f"{e} {' '.join(a)}" for e, a, _ in RUST_BAD])
def test_rust_examples_bad_input_is_one_line(examples: Path, example: str, args: list[str],
                                             words: list[str]) -> None:
    assert_one_line(run([str(examples / example), *args]), example, *words)


@pytest.mark.parametrize("example", ["watch", "decode", "encode", "bench"])
def test_rust_examples_answer_help(examples: Path, example: str) -> None:
    p = run([str(examples / example), "--help"])
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith(f"usage: {example}"), p.stdout
    assert p.stderr == ""


def _gateway(port: int, tmp_path: Path, name: str = "wait-gw") -> GatewayProc:
    return GatewayProc(["--simulate", "--no-multicast", "--name", name, "--mode", "client",
                        "--connect", ep(port)], tmp_path / f"{name}.log")




def test_ifi_watch_waits_for_its_router_and_rejoins_it(tmp_path: Path) -> None:
    port = free_port()
    watch = Proc(TOOLS["ifi-watch"] + ["--json", "--frames", "status", "--mode", "client",
                                       "--connect", ep(port), "--no-multicast"])
    gw = None
    router = None
    try:
        watch.wait_err(f"waiting for a router at {ep(port)}")
        assert watch.p.poll() is None
        router = zenoh.open(router_config(port))
        gw = _gateway(port, tmp_path)
        watch.wait_err("connected to")
        wait_for(lambda: len(watch.out) >= 3, 30, "status lines")
        # The router goes away and comes back: the session rejoins it by itself.
        router.close()
        router = None
        n = len(watch.out)
        router = zenoh.open(router_config(port))
        wait_for(lambda: len(watch.out) >= n + 3, 60, "status lines after the router came back")
        assert sum("waiting for a router" in x for x in watch.err) == 1  # said once
    finally:
        if gw is not None:
            gw.stop()
        rc = watch.stop()
        if router is not None:
            router.close()
    assert rc == 0, watch.err  # Ctrl-C without --count is the normal way to stop


def test_ifi_web_serves_its_page_while_waiting_for_its_router(tmp_path: Path) -> None:
    import json
    import urllib.request

    port, http = free_port(), free_port()
    web = Proc(TOOLS["ifi-web"] + ["--bind", f"127.0.0.1:{http}", "--mode", "client",
                                   "--connect", ep(port), "--no-multicast"])
    router = gw = None

    def snapshot() -> dict:
        with urllib.request.urlopen(f"http://127.0.0.1:{http}/events", timeout=10) as r:
            for line in r:
                if line.startswith(b"data: "):
                    return json.loads(line[6:])
        raise AssertionError("no snapshot")

    try:
        web.wait_err(f"waiting for a router at {ep(port)}")
        assert web.p.poll() is None
        html = urllib.request.urlopen(f"http://127.0.0.1:{http}/", timeout=10).read()
        assert b"/static/app.js" in html  # the page is there already
        assert snapshot()["status"].startswith(f"waiting for a router at {ep(port)}: "
                                               "connection refused")
        router = zenoh.open(router_config(port))
        web.wait_err("connected to")
        gw = _gateway(port, tmp_path, "web-wait-gw")
        wait_for(lambda: (lambda s: s["status"] == "" and "status" in s["latest"])(snapshot()),
                 30, "frames at ifi-web")
    finally:
        if gw is not None:
            gw.stop()
        rc = web.stop()
        if router is not None:
            router.close()
    assert rc == 0, web.err
    stopped = Proc(TOOLS["ifi-web"] + ["--bind", f"127.0.0.1:{free_port()}", "--mode", "client",
                                       "--connect", ep(free_port()), "--no-multicast"])
    stopped.wait_err("waiting for a router")
    assert stopped.stop() == 130
    assert "Traceback" not in "".join(stopped.err)


def test_ifi_pty_waits_for_its_router(tmp_path: Path) -> None:
    port = free_port()
    pty = Proc(TOOLS["ifi-pty"] + ["--mode", "client", "--connect", ep(port),
                                   "--no-multicast"])
    router = None
    try:
        pty.wait_err(f"waiting for a router at {ep(port)}")
        assert pty.out == [] and pty.p.poll() is None
        router = zenoh.open(router_config(port))
        wait_for(lambda: pty.out, 20, "the port's path")
        assert pty.out[0].startswith("/dev/pts/")
    finally:
        rc = pty.stop()
        if router is not None:
            router.close()
    assert rc == 0, pty.err


def test_rust_watch_waits_for_its_router(examples: Path, tmp_path: Path) -> None:
    port = free_port()
    watch = Proc([str(examples / "watch"), "--mode", "client", "--connect", ep(port),
                  "--no-multicast", "--frames", "status"])
    gw = router = None
    try:
        watch.wait_err(f"waiting for a router at {ep(port)}")
        assert watch.p.poll() is None
        router = zenoh.open(router_config(port))
        gw = _gateway(port, tmp_path, "rust-wait-gw")
        watch.wait_err("subscribed")
        wait_for(lambda: len(watch.out) >= 3, 30, "status lines from the Rust watch")
        assert '"frame":"status"' in watch.out[-1].replace(" ", "")
    finally:
        if gw is not None:
            gw.stop()
        watch.stop()
        if router is not None:
            router.close()
    assert sum("waiting for a router" in x for x in watch.err) == 1


def test_stopped_while_waiting_exits_130() -> None:
    watch = Proc(TOOLS["ifi-watch"] + ["--json", "--mode", "client", "--connect",
                                       ep(free_port()), "--no-multicast"])
    watch.wait_err("waiting for a router")
    assert watch.stop() == 130
    assert "Traceback" not in "".join(watch.err)


def test_ifi_watch_json_says_when_no_gateway_is_heard() -> None:
    watch = Proc(TOOLS["ifi-watch"] + ["--json", "--listen", ep(free_port()),
                                       "--no-multicast"])
    try:
        line = watch.wait_err("no gateway found", timeout=20)
        assert "still waiting" in line
        assert watch.p.poll() is None and watch.out == []
    finally:
        watch.stop()


def test_ctrl_c_before_count_exits_non_zero(tmp_path: Path) -> None:
    port = free_port()
    gw = GatewayProc(["--simulate", "--no-multicast", "--name", "count-gw", "--listen",
                      ep(port)], tmp_path / "gw.log")
    watch = Proc(TOOLS["ifi-watch"] + ["--json", "--count", "1000000", "--mode", "client",
                                       "--connect", ep(port), "--no-multicast"])
    try:
        wait_for(lambda: len(watch.out) >= 2, 30, "the first messages")
        rc = watch.stop(signal.SIGINT)
    finally:
        gw.stop()
    assert rc == 130, watch.err
    assert "Traceback" not in "".join(watch.err)


def _health_with_name(name: str) -> bytes:
    case = next(c for c in load_vectors("health"))
    h = decode_message(bytes.fromhex(case["msgpack"]), "health")
    assert isinstance(h, Health)
    import dataclasses

    return dataclasses.replace(h, name=name, source="sim\x1b[2J", time_ns=time.time_ns(),
                               source_state="open\x9b31m").to_msgpack()


def test_ifi_watch_strips_terminal_escapes_from_network_strings(tmp_path: Path) -> None:
    port = free_port()
    router = zenoh.open(router_config(port))
    watch = Proc(TOOLS["ifi-watch"] + ["--mode", "client", "--connect", ep(port),
                                       "--no-multicast"])
    try:
        with zenoh_session(port) as attacker:
            evil = "evil\x1b]0;pwned\x07\x1b[2J\x1b[31mred\x07"
            payload = _health_with_name(evil)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any("pwned" in x for x in watch.out):
                # Under its own name's key: a health message must match its key to be shown.
                attacker.put(f"ifi/gateway/{evil}/health", payload)
                time.sleep(0.2)
    finally:
        watch.stop()
        router.close()
    out = "".join(watch.out)
    assert "pwned" in out, out[-500:]
    assert "\x1b]" not in out and "\x07" not in out and "\x9b" not in out
    assert out.count("\x1b[2J") == 1  # only the view's own clear at start
    assert "evil]0;pwned[2J[31mred" in out


def test_dev_script_demo_ctrl_c_exits_0_and_leaves_no_log() -> None:
    p = subprocess.Popen([str(ROOT / "scripts" / "dev"), "demo"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True, env=ENV)
    try:
        assert p.stdout is not None
        first = p.stdout.readline()
        assert "gateway on tcp/127.0.0.1:" in first, first
        seen = ""
        deadline = time.monotonic() + 30
        while "main battery" not in seen and time.monotonic() < deadline:
            seen += p.stdout.readline()
        assert "main battery" in seen
        os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 0, err
    log = first.split("(log: ")[1].split(")")[0]
    assert err.strip().splitlines()[-1] == "demo stopped", err
    assert not Path(log).exists()  # a clean run leaves nothing behind


def test_dev_script_test_without_cargo_runs_python_and_says_rust_did_not_run() -> None:
    path = ":".join(d for d in os.environ["PATH"].split(":")
                    if not (Path(d) / "cargo").exists())
    p = subprocess.run([str(ROOT / "scripts" / "dev"), "test", "-k",
                        "test_simulate_seconds_and_stdout_pipe", "-q"],
                       capture_output=True, text=True, timeout=300,
                       env={**ENV, "PATH": path})
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr
    assert "1 passed" in p.stdout
    assert p.stderr.strip().splitlines()[-1].startswith("the Rust half did not run")


def test_packages_build_without_packaging_warnings(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-v",
                        "--disable-pip-version-check", "-w", str(tmp_path),
                        str(ROOT / "clients" / "python"), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    text = p.stdout + p.stderr
    for warning in ("SetuptoolsDeprecationWarning", "is absent from the `packages`",
                    "Package would be ignored", "License classifiers are deprecated",
                    "project.license` as a TOML table"):
        assert warning not in text, warning
    assert len(list(tmp_path.glob("*.whl"))) == 2


def test_ifi_watch_started_after_the_source_stopped_never_says_live(tmp_path: Path) -> None:
    from gwutil import client

    port = free_port()
    router = zenoh.open(router_config(port))
    capture = tmp_path / "short.bin"
    from ifi_client.simulator import Simulator

    capture.write_bytes(Simulator().stream(60))
    gw = GatewayProc(["--replay", str(capture), "--speed", "4", "--no-multicast", "--name",
                      "cache-gw", "--mode", "client", "--connect", ep(port)],
                     tmp_path / "gw.log")
    watch = None
    try:
        with client(port) as c:
            wait_for(lambda: (lambda h: h is not None and h.source_state == "finished")(
                c.health("cache-gw", timeout=1.0)), 40, "the replay to finish")
            last = c.latest("status", 1234)
        assert last is not None
        wait_for(lambda: time.time() - last.rx_time_ns / 1e9 > 4, 10, "the data to age")
        watch = Proc(TOOLS["ifi-watch"] + ["--mode", "client", "--connect", ep(port),
                                           "--no-multicast"])
        wait_for(lambda: "STALE" in "".join(watch.out), 20, "the view")
    finally:
        gw.stop()
        if watch is not None:
            watch.stop()
        router.close()
    screens = "".join(watch.out).split("\x1b[H")
    with_data = [x for x in screens if "main battery" in x]
    assert with_data, screens[-1]
    assert not any("\x1b[32mlive" in x for x in with_data)  # never live, from the first screen
