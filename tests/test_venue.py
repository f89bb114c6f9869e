"""The venue profile end to end: two ``ifi-gateway router`` processes meshed, three simulated
gateways of different teams and a laptop on each router, all through the profile's mutual TLS,
passwords and access control (``deploy/venue/make-venue``), on loopback with ports picked free
at run time. And the router command's own contract: one line and exit 2 for a bad flag or a
port in use, exit 0 on Ctrl-C.

``zenohd`` in one router's place is tested only where it is on PATH; elsewhere that test is
skipped and says why.
"""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from gwutil import ENV, GatewayProc, wait_for

from ifi_client import Client
from ifi_client.protocol.messages import Frame, StatusFrame
from ifi_client.protocol.names import load_map
from ifi_client.protocol.packet import decode_packet
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent
MAKE_VENUE = ROOT / "deploy" / "venue" / "make-venue"
TEAMS = {"g1": 1111, "g2": 2222, "g3": 3333}
HOME = {"g1": "pa", "g2": "pb", "g3": "pa"}
MAP_TOML = """version = 1

[user_byte1]
name = "arm_angle"
unit = "deg"
"""


def free_ports(n: int) -> list[int]:
    """n distinct free ports (held open together so none is handed out twice)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class RouterProc:
    """``ifi-gateway router`` (or, given ``command``, zenohd) as a subprocess logging to a
    file."""

    def __init__(self, args: list[str], log: Path, command: list[str] | None = None) -> None:
        self.log = log
        self._fh = open(log, "wb")
        cmd = command or [sys.executable, "-m", "gateway", "router"]
        self.proc = subprocess.Popen([*cmd, *args], stdout=self._fh, stderr=subprocess.STDOUT,
                                     env=ENV)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_listening(self) -> None:
        wait_for(lambda: "listening on" in self.text() or self.proc.poll() is not None,
                 timeout=20, what="the router to listen")
        assert self.proc.poll() is None, self.text()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._fh.close()
        return self.proc.returncode


def wait_port(port: int, timeout: float = 20) -> None:
    def up() -> bool:
        with socket.socket() as s:
            s.settimeout(0.2)
            return s.connect_ex(("127.0.0.1", port)) == 0
    wait_for(up, timeout, f"a listener on port {port}")


@pytest.fixture(scope="module")
def venue(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, int]]:
    """The profile for routers pa and pb, gateways g1-g3, laptops l1 (pa), l2 and late (pb)."""
    out = tmp_path_factory.mktemp("venue") / "profile"
    ports = dict(zip(("pa", "pb"), free_ports(2)))
    args = [sys.executable, str(MAKE_VENUE), str(out),
            *(a for r, p in ports.items() for a in ("--router", f"{r}=127.0.0.1:{p}")),
            *(a for g, r in HOME.items() for a in ("--gateway", f"{g}@{r}")),
            "--laptop", "l1@pa", "--laptop", "l2@pb", "--laptop", "late@pb"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return out, ports


def start_router(venue: tuple[Path, dict[str, int]], name: str, log: Path,
                 command: list[str] | None = None, extra: list[str] | None = None) -> RouterProc:
    out, ports = venue
    listen = f"tls/127.0.0.1:{ports[name]}"
    config = str(out / "routers" / f"{name}.json5")
    if command is None:
        args = ["--zenoh-config", config, "--listen", listen]
    else:  # zenohd's own flags
        args = ["-c", config, "-l", listen, *(extra or [])]
    return RouterProc(args, log, command)


def laptop(venue: tuple[Path, dict[str, int]], name: str) -> Client:
    config = venue[0] / "laptops" / f"{name}.json5"
    deadline = time.monotonic() + 15
    while True:
        try:
            return Client(config_file=str(config))
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class Teams:
    """Status frames received, by team: how many, and the latest receive time stamped."""

    def __init__(self) -> None:
        self.count: dict[int, int] = {}
        self.latest_rx: dict[int, int] = {}
        self.seqs: set[int] = set()
        self._lock = threading.Lock()

    def __call__(self, msg: object) -> None:
        if isinstance(msg, Frame):
            with self._lock:
                self.seqs.add(msg.seq)
                self.count[msg.team] = self.count.get(msg.team, 0) + 1
                self.latest_rx[msg.team] = max(self.latest_rx.get(msg.team, 0), msg.rx_time_ns)

    def every_team_since(self, t_ns: int) -> bool:
        with self._lock:
            return all(self.latest_rx.get(t, 0) > t_ns for t in TEAMS.values())


@pytest.fixture
def network(tmp_path: Path, venue: tuple[Path, dict[str, int]]
            ) -> Iterator[tuple[dict[str, RouterProc], list[GatewayProc]]]:
    """Routers pa and pb meshed, and the three gateways, each on its home router, each with
    the team's map."""
    robot = tmp_path / "robot.toml"
    robot.write_text(MAP_TOML)
    routers: dict[str, RouterProc] = {}
    gateways: list[GatewayProc] = []
    try:
        for name in ("pa", "pb"):
            routers[name] = start_router(venue, name, tmp_path / f"{name}.log")
        for r in routers.values():
            r.wait_listening()
        for g, team in TEAMS.items():
            gateways.append(GatewayProc(
                ["--simulate", "--team", str(team), "--name", g, "--map", str(robot),
                 "--zenoh-config", str(venue[0] / "gateways" / f"{g}.json5")],
                tmp_path / f"{g}.log"))
        yield routers, gateways
    finally:
        for gw in gateways:
            gw.stop()
        for r in routers.values():
            r.stop()


def all_healthy(c: Client) -> bool:
    for g in TEAMS:
        h = c.health(g, timeout=1.0)
        if h is None or h.extra.get("zenoh_state") != "open" or h.source_state != "open":
            return False
    return True


def test_two_routers_three_gateways_two_laptops_and_a_router_restart(
        tmp_path: Path, venue: tuple[Path, dict[str, int]], network) -> None:
    routers, gateways = network
    robot_map = load_map(str(tmp_path / "robot.toml"))
    with laptop(venue, "l1") as l1, laptop(venue, "l2") as l2:
        seen = {"l1": Teams(), "l2": Teams()}
        l1.subscribe("status", callback=seen["l1"], history=False)
        l2.subscribe("status", callback=seen["l2"], history=False)

        # Delivery: every team's status reaches the laptop on each router.
        for name, got in seen.items():
            wait_for(lambda got=got: got.every_team_since(0), timeout=30,
                     what=f"every team's status at {name}")
        # Health: every gateway answers, streaming and open, on both routers.
        for c in (l1, l2):
            wait_for(lambda c=c: sorted(c.gateways(timeout=1.0)) == sorted(TEAMS), timeout=15,
                     what="all three gateways listed")
            wait_for(lambda c=c: all_healthy(c), timeout=15, what="every gateway's health")

        # A late joiner gets history: each team's map was published once, at sync, so only
        # the gateways' caches (across the mesh for two of them) can hand it over.
        with laptop(venue, "late") as late:
            maps: dict[int, object] = {}
            late.follow_maps(callback=lambda team, m: maps.__setitem__(team, m))
            wait_for(lambda: set(maps) == set(TEAMS.values()), timeout=15,
                     what="every team's cached map at the late joiner")
            assert all(m == robot_map for m in maps.values())

        # A router restart (killed, as a crash would): every party comes back. The gateways
        # on pa and the laptop on it rejoin (pa again, or pb: their configs name both), pb
        # reconnects to pa, and both laptops hear every team again.
        routers["pa"].stop(signal.SIGKILL)
        routers["pa"] = start_router(venue, "pa", tmp_path / "pa-again.log")
        routers["pa"].wait_listening()
        restarted = time.time_ns()
        for name, got in seen.items():
            wait_for(lambda got=got: got.every_team_since(restarted), timeout=30,
                     what=f"every team's status at {name} after the restart")
        for c in (l1, l2):
            wait_for(lambda c=c: all_healthy(c), timeout=15,
                     what="every gateway's health after the restart")
        assert all(gw.proc.poll() is None for gw in gateways), [g.text() for g in gateways]
        assert routers["pb"].proc.poll() is None
        wait_for(lambda: "1 router(s)" in routers["pa"].text(), timeout=15,
                 what="pb meshed with the restarted pa")


FORGED_SEQ = 987_654_321


def forged_status(team: int) -> bytes:
    """A self-consistent lie from a laptop: a status packet for ``team`` with both batteries at
    0, decoded honestly, so only the ACL can stop it."""
    sim = Simulator(team=team)
    raw = bytearray(next(p for p in sim.packets(3) if isinstance(decode_packet(p), StatusFrame)))
    raw[16] = raw[18] = 0
    return decode_packet(bytes(raw), seq=FORGED_SEQ, rx_time_ns=time.time_ns()).to_msgpack()


def test_a_laptop_cannot_speak_for_a_gateway_across_the_mesh(
        venue: tuple[Path, dict[str, int]], network) -> None:
    """l1 (on pa) puts forged statuses for a team on pb and declares a gateway token; l2 (on
    pb) never sees either, while it keeps hearing the real gateway."""
    import zenoh

    team = TEAMS["g2"]
    with laptop(venue, "l2") as l2:
        got = Teams()
        l2.subscribe("status", team=team, callback=got, history=False)
        wait_for(lambda: got.count.get(team, 0) > 0, timeout=30, what="the real status at l2")
        wait_for(lambda: "g2" in l2.gateways(timeout=1.0), timeout=15, what="g2 listed")
        config = zenoh.Config.from_file(str(venue[0] / "laptops" / "l1.json5"))
        with zenoh.open(config) as evil:
            token = evil.liveliness().declare_token("ifi/gateway/evil")
            payload = forged_status(team)
            before = got.count[team]
            for _ in range(20):
                evil.put(f"ifi/{team}/status", payload, encoding="application/msgpack")
                time.sleep(0.01)
            # 40 more real statuses (3 s) cross the same routers after the forgeries did.
            wait_for(lambda: got.count[team] >= before + 40, timeout=30,
                     what="40 more real statuses")
            assert FORGED_SEQ not in got.seqs
            assert "evil" not in l2.gateways(timeout=1.0)
            token.undeclare()


def test_zenohd_in_a_routers_place(tmp_path: Path, venue: tuple[Path, dict[str, int]]) -> None:
    zenohd = shutil.which("zenohd")
    if zenohd is None:
        pytest.skip("zenohd is not on PATH (cargo install zenohd --version 1.10.2): the venue "
                    "profile under zenohd was NOT tested; ifi-gateway router was")
    out, ports = venue
    pa = start_router(venue, "pa", tmp_path / "pa.log", command=[zenohd],
                      extra=["--no-multicast-scouting"])
    pb = start_router(venue, "pb", tmp_path / "pb.log")
    gw = None
    try:
        wait_port(ports["pa"])
        pb.wait_listening()
        gw = GatewayProc(["--simulate", "--team", "1111", "--name", "g1", "--zenoh-config",
                          str(out / "gateways" / "g1.json5")], tmp_path / "g1.log")
        with laptop(venue, "l2") as l2:  # on pb: the samples cross zenohd and the mesh
            got = Teams()
            l2.subscribe("status", team=1111, callback=got, history=False)
            wait_for(lambda: got.count.get(1111, 0) >= 10, timeout=30,
                     what="status from the gateway on zenohd")
            wait_for(lambda: l2.health("g1", timeout=1.0) is not None, timeout=15,
                     what="the gateway's health through zenohd")
    finally:
        if gw is not None:
            gw.stop()
        pb.stop()
        pa.stop()


# -- the router command's contract -------------------------------------------------------------

def run_router(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gateway", "router", *args],
                          capture_output=True, text=True, timeout=30, env=ENV)


def one_line(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_router_bad_flag_is_one_line() -> None:
    one_line(run_router("--bogus"), "--bogus")
    one_line(run_router("--listen", "tcp/127.0.0.1:notaport"), "port")
    one_line(run_router("--zenoh-config", "/nonexistent/router.json5"), "/nonexistent")


def test_router_port_in_use_is_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        one_line(run_router("--no-multicast", "--listen", f"tcp/127.0.0.1:{port}"),
                 f"tcp/127.0.0.1:{port}", "in use")


def test_router_ends_quietly_on_ctrl_c(tmp_path: Path) -> None:
    (port,) = free_ports(1)
    r = RouterProc(["--no-multicast", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path / "r.log")
    try:
        r.wait_listening()
        wait_port(port)
    finally:
        code = r.stop(signal.SIGINT)
    assert code == 0, r.text()
    assert "Traceback" not in r.text() and "stopped" in r.text()


@pytest.mark.parametrize("args, words", [
    (["--router", "pa", "--laptop", "l1"], ["NAME=HOST"]),
    (["--router", "pa=127.0.0.1", "--gateway", "g1@pz"], ["g1@pz", "no router named"]),
    (["--router", "pa=127.0.0.1", "--laptop", "pa"], ["a name of its own"]),
    (["--router", "pa=127.0.0.1"], ["--gateway or --laptop"]),
], ids=["router-without-address", "unknown-home-router", "name-twice", "no-clients"])
def test_make_venue_refuses_what_cannot_work(tmp_path: Path, args: list[str],
                                             words: list[str]) -> None:
    p = subprocess.run([sys.executable, str(MAKE_VENUE), str(tmp_path / "out"), *args],
                       capture_output=True, text=True, timeout=30)
    one_line(p, *words)
    assert not (tmp_path / "out" / "ca.key").exists()
