"""Hostile networks: each attack of issue 13's table, played on loopback against a real gateway
(its simulator) by another Zenoh session, and what the clients must do about it.

The attacker is an ordinary session on the same router. It puts, caches, answers queries and
declares tokens on the gateway's keys; the clients must deliver none of its lies (checks on
every message), and a client pinned to the gateway must deliver nothing of its at all.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
import zenoh.ext
from conftest import load_vectors
from gwutil import (
    Collector,
    GatewayProc,
    client,
    ep,
    free_port,
    serve_args,
    wait_for,
    zenoh_session,
)

from ifi_client.client import ConnectError
from ifi_client.client.client import (
    CONFLICT_WINDOW_S,
    MAX_REFUSAL_TEXT,
    PIN_SILENT_S,
    Client,
    Sources,
    refusal_text,
    standing_refusal,
)
from ifi_client.protocol.messages import MSGPACK_ENCODING, Frame, Health, StatusFrame
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.validate import check_frame, decode_message
from ifi_client.simulator import Simulator

FORGED_SEQ = 10**12  # every forgery carries a seq the gateway will not reach in a test


def forged_status(seq: int = FORGED_SEQ) -> StatusFrame:
    """A self-consistent lie: a status packet whose batteries read 0, decoded honestly. The
    checks cannot tell it from a real one; only the pin (or the ACL) can."""
    sim = Simulator(team=1234)
    raw = bytearray(next(sim.packet(i) for i in range(3)
                         if isinstance(decode_packet(sim.packet(i)), StatusFrame)))
    raw[16] = raw[18] = 0
    f = decode_packet(bytes(raw), seq=seq, rx_time_ns=time.time_ns())
    assert isinstance(f, StatusFrame) and f.main_battery_volts == 0.0
    return f


# -- Sources: the pin and the two-session notice, on a fake clock ----------------------------


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_pin_learns_the_gateways_session_and_refuses_others() -> None:
    clock = Clock()
    s = Sources(clock)
    s.pin = "gw"
    assert not s.accept("aaaa")  # nothing heard yet: nothing accepted
    assert not s.learn("other", "bbbb")
    assert s.learn("gw", "aaaa")
    assert s.accept("aaaa") and not s.accept("bbbb") and not s.accept(None)
    assert not s.learn("gw", "bbbb")  # a second session under the same name: refused
    assert s.rejected == 4
    clock.t += PIN_SILENT_S + 0.1  # the first fell silent (gateway restarted)
    assert s.learn("gw", "cccc") and s.accept("cccc") and not s.accept("aaaa")
    s.forget("gw")  # its token went away
    assert s.learn("gw", "dddd") and s.accept("dddd")


def test_unpinned_two_sessions_for_one_team_are_reported() -> None:
    clock = Clock()
    s = Sources(clock)
    seen: list[tuple[int, list[str]]] = []
    s.on_conflict = lambda team, sessions: seen.append((team, sessions))
    for _ in range(3):
        assert s.accept("aaaa", 1234) and s.accept("bbbb", 4321)
    assert s.conflicts == 0 and seen == []
    assert s.accept("cccc", 1234)  # unpinned: accepted, but said
    assert s.conflicts == 1 and seen == [(1234, ["aaaa", "cccc"])]
    assert s.sessions(1234) == ["aaaa", "cccc"]
    clock.t += CONFLICT_WINDOW_S + 1  # the old one went quiet: a newcomer is no conflict
    assert s.accept("dddd", 1234)
    assert s.conflicts == 1 and s.sessions(1234) == ["dddd"]


def test_session_tables_are_bounded() -> None:
    s = Sources(Clock())
    for i in range(100):
        s.accept(f"{i:032x}", 7)
    assert len(s.sessions(7)) == 8


def test_consistent_forgery_passes_the_checks() -> None:
    """Why the pin and the ACL exist: a lie built from a forged packet is self-consistent."""
    f = forged_status()
    assert check_frame(f) is f
    assert decode_message(f.to_msgpack(), "status", 1234) == f


def test_a_history_refusal_counts_from_the_speaker_or_when_nobody_answered() -> None:
    gw, other = "a" * 32, "b" * 32
    assert standing_refusal(gw, True, {gw: "busy"}) == "busy"  # whatever others answered
    assert standing_refusal(gw, True, {other: "busy"}) is None  # not the gateway's word
    assert standing_refusal(gw, False, {other: "busy"}) == "busy"  # nothing else came
    assert standing_refusal(None, True, {other: "busy"}) is None
    assert standing_refusal(None, False, {}) is None


def test_a_refusal_reaches_the_user_short_and_without_terminal_controls() -> None:
    text = refusal_text("busy\x1b]0;pwned\x07\u202e\n".encode() + b"\xff" + b"x" * 5000)
    assert text.startswith("busy?]0;pwned???") and "\ufffd" in text
    assert len(text) == MAX_REFUSAL_TEXT and text.isprintable()


# -- attacks on a live gateway ----------------------------------------------------------------


@pytest.fixture
def gateway(tmp_path: Path, router: int) -> Iterator[GatewayProc]:
    gw = GatewayProc(serve_args("--simulate", connect=router), tmp_path / "gateway.log")
    try:
        yield gw
    finally:
        gw.stop()


def speak_for_the_gateway(evil: zenoh.Session, fake: StatusFrame) -> tuple[Any, Any]:
    """What a session can declare to answer for team 1234 with ``fake``: a cache late
    joiners are sent (its one sample put), and a queryable that replies to every query."""
    cache = zenoh.ext.declare_advanced_publisher(
        evil, "ifi/1234/status", encoding=MSGPACK_ENCODING,
        cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
    cache.put(fake.to_msgpack())
    queryable = evil.declare_queryable(
        "ifi/**", lambda q: q.reply("ifi/1234/status", fake.to_msgpack(),
                                    encoding=MSGPACK_ENCODING))
    return cache, queryable


def frames_of(c: Collector) -> list[Frame]:
    return c.frames()


def genuine(f: Frame) -> bool:
    return f.seq < FORGED_SEQ


@pytest.mark.e2e
def test_lies_on_the_status_key_are_dropped_and_counted(router, gateway) -> None:
    with client(router) as c, zenoh_session(router) as evil:
        got = Collector()
        sub = c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: len(got) >= 3, timeout=15, what="genuine status frames")
        good = forged_status().to_dict()
        good["main_battery_raw"] = 183  # the fake: 0.0 V beside a real-looking reading
        lies = [msgpack.packb(good, use_bin_type=True)] * 20
        lies += [bytes.fromhex(v["msgpack"]) for v in load_vectors("invalid")
                 if v["kind"] == "status"]
        lies.append(msgpack.packb({**good, "padding": b"\0" * 2**20}, use_bin_type=True))
        for payload in lies:  # blocking: Zenoh's default drop may lose the fragmented 1 MiB lie
            evil.put("ifi/1234/status", payload, encoding=MSGPACK_ENCODING,
                     congestion_control=zenoh.CongestionControl.BLOCK)
        # Last, a lie no check can see: the attacker's puts arrive in order, so once this one
        # is delivered every lie before it has been counted.
        last = forged_status(FORGED_SEQ + 1)
        evil.put("ifi/1234/status", last.to_msgpack(), encoding=MSGPACK_ENCODING)
        wait_for(lambda: any(f.seq == last.seq for f in frames_of(got)), timeout=10,
                 what=f"the last put delivered ({sub.errors} of {len(lies)} lies counted)")
        delivered = [f for f in frames_of(got) if f.seq != last.seq]
        assert sub.errors == len(lies)
        assert delivered and all(genuine(f) and f.main_battery_volts > 0 for f in delivered)
        assert all(check_frame(f) for f in delivered)


@pytest.mark.e2e
def test_history_ignores_invalid_cached_samples(router, gateway) -> None:
    lie = {**forged_status().to_dict(), "main_battery_raw": 183}  # 0.0 V beside 183 counts
    with zenoh_session(router, timestamping=True) as evil:
        cache = zenoh.ext.declare_advanced_publisher(
            evil, "ifi/1234/status", encoding=MSGPACK_ENCODING,
            cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
        cache.put(msgpack.packb(lie, use_bin_type=True))
        for _ in range(10):  # ten late joiners, each handed the attacker's cached lie
            with client(router) as c:
                got = Collector()
                sub = c.subscribe("status", team=1234, callback=got)
                wait_for(lambda s=sub: s.errors >= 1, timeout=10, what="the cached lie counted")
                wait_for(lambda g=got: len(g) >= 2, timeout=10, what="genuine status")
                assert all(genuine(f) for f in got.frames())
        cache.undeclare()


@pytest.mark.e2e
def test_pinned_client_ignores_another_sessions_cache_replies_and_puts(router, gateway) -> None:
    fake = forged_status()
    with zenoh_session(router, timestamping=True) as evil:
        cache, queryable = speak_for_the_gateway(evil, fake)
        # Unpinned, a self-consistent forgery from a cache reaches a late joiner: the checks
        # cannot catch it, but the client says that two sessions publish for team 1234.
        with client(router) as plain:
            conflicts: list[Any] = []
            plain.sources.on_conflict = lambda team, s: conflicts.append((team, s))
            seen = Collector()
            plain.subscribe("status", team=1234, callback=seen)
            wait_for(lambda: any(not genuine(f) for f in seen.frames())
                     and any(genuine(f) for f in seen.frames()), timeout=15,
                     what="both sessions heard")
            wait_for(lambda: conflicts, what="a conflict reported")
            assert conflicts[0][0] == 1234 and len(conflicts[0][1]) == 2
        # Pinned: nothing of the attacker's, ten late joiners in a row, twenty queries.
        for _ in range(10):
            with client(router) as pinned:
                assert pinned.pin_gateway("test-gw", timeout=10)
                got = Collector()
                pinned.subscribe("status", team=1234, callback=got)
                wait_for(lambda g=got: len(g) >= 2, timeout=10, what="genuine status")
                cache.put(fake.to_msgpack())
                evil.put("ifi/1234/status", fake.to_msgpack(), encoding=MSGPACK_ENCODING)
                wait_for(lambda p=pinned: p.sources.rejected >= 2, what="the lies refused")
                assert all(genuine(f) for f in got.frames())
        with client(router) as pinned:
            assert pinned.pin_gateway("test-gw", timeout=10)
            answers = [pinned.latest("status", 1234, timeout=1.0) for _ in range(20)]
            assert all(isinstance(a, StatusFrame) and genuine(a) for a in answers), (
                [a and a.seq for a in answers], gateway.text())
        queryable.undeclare()
        cache.undeclare()


@pytest.mark.e2e
def test_latest_skips_garbage_and_lying_replies(router, gateway) -> None:
    bad = [b"\xc1", b"\x93\x01\x02\x03", msgpack.packb({**forged_status().to_dict(),
                                                         "main_battery_volts": float("nan")})]
    with zenoh_session(router, timestamping=True) as evil, client(router) as c:
        replies = evil.declare_queryable(
            "ifi/**", lambda q: [q.reply("ifi/1234/status", p, encoding=MSGPACK_ENCODING)
                                 for p in bad])
        wait_for(lambda: c.latest("status", 1234, timeout=0.5) is not None, timeout=15,
                 what="the gateway's status")
        answers = [c.latest("status", 1234, timeout=1.0) for _ in range(20)]  # never raises
        assert all(isinstance(a, StatusFrame) and genuine(a) for a in answers)
        replies.undeclare()


@pytest.mark.e2e
def test_a_token_alone_is_not_a_gateway(router, gateway) -> None:
    with zenoh_session(router, timestamping=True) as evil, client(router) as c:
        wait_for(lambda: c.gateways(timeout=0.5) == ["test-gw"], timeout=15, what="gateway")
        evil_token = evil.liveliness().declare_token("ifi/gateway/evil")
        squat = evil.liveliness().declare_token("ifi/gateway/test-gw")
        assert c.gateways(timeout=1.0) == ["test-gw"]
        gateway.stop()  # killed; the attacker's token under its name stays
        wait_for(lambda: c.gateways(timeout=0.5) == [], timeout=10,
                 what="the killed gateway no longer listed")
        assert c.health("test-gw", timeout=0.5) is None
        evil_token.undeclare()
        squat.undeclare()


@pytest.mark.e2e
def test_raw_and_health_lies_are_dropped(router, gateway) -> None:
    with zenoh_session(router, timestamping=True) as evil, client(router) as c:
        raws, healths = Collector(), Collector()
        raw_sub = c.subscribe("raw", team=1234, callback=raws, history=False)
        health_sub = c.subscribe_health(healths)
        wait_for(lambda: len(raws) >= 3 and len(healths) >= 1, timeout=15, what="raw, health")
        packet = Simulator(team=1234).packet(0)
        raw_lies = [
            {"seq": FORGED_SEQ, "rx_time_ns": 1, "frame": "status", "team": 1234,
             "raw": b"\0\0" + packet[2:]},  # no marker
            {"seq": FORGED_SEQ, "rx_time_ns": 1, "frame": "legacy", "team": 1234,
             "raw": packet},  # type bits say status
        ]
        for lie in raw_lies:
            evil.put("ifi/1234/raw", msgpack.packb(lie, use_bin_type=True))
        h = json.loads(Path(__file__).parent.parent.joinpath(
            "schemas/vectors/health.json").read_text())["cases"][0]["message"]
        health_lies = [{**h, "name": "evil", "extra": {"x": b"\xff"}},  # bytes in extra
                       {**h, "name": "evil", "uptime_s": float("nan")},
                       {**h, "name": "test-gw"}]  # another gateway's name under evil's key
        for lie in health_lies:
            evil.put("ifi/gateway/evil/health", msgpack.packb(lie, use_bin_type=True))
        wait_for(lambda: raw_sub.errors >= 2 and health_sub.errors >= 3, timeout=10,
                 what="the lies counted")
        assert all(r.seq < FORGED_SEQ for r in raws.raws())
        assert all(isinstance(m, Health) and m.name == "test-gw" for m in healths.items)


def test_health_from_an_older_gateway_without_recording_error_decodes() -> None:
    h = dict(load_vectors("health")[0]["message"])
    del h["recording_error"]
    msg = decode_message(msgpack.packb(h, use_bin_type=True), "health")
    assert isinstance(msg, Health) and msg.recording_error == ""


# -- the secure profile: deploy/make-certs, mutual TLS, user/password, the ACL -----------------

ROOT = Path(__file__).resolve().parent.parent
MAKE_CERTS = ROOT / "deploy" / "make-certs"


def make_profile(out: Path, *laptops: str) -> Path:
    p = subprocess.run([sys.executable, str(MAKE_CERTS), str(out), "--gateway", "test-gw",
                        "--host", "127.0.0.1", *(a for n in laptops for a in ("--laptop", n))],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def profile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One deployment (laptops pit1, and insider, a laptop of the pit that holds valid
    credentials but tries to speak for the gateway), and a second, foreign one."""
    base = tmp_path_factory.mktemp("deploy")
    make_profile(base / "ours", "pit1", "insider")
    make_profile(base / "foreign", "pit1")
    return base


@pytest.fixture
def secure_gateway(tmp_path: Path, profile: Path) -> Iterator[tuple[str, GatewayProc]]:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    gw = GatewayProc(["--simulate", "--name", "test-gw", "--zenoh-config",
                      str(profile / "ours" / "gateway" / "gateway.json5"), "--listen", endpoint],
                     tmp_path / "gateway.log")
    try:
        wait_for(lambda: "gateway test-gw" in gw.text(), timeout=15, what="gateway start")
        yield endpoint, gw
    finally:
        gw.stop()


def laptop_config(profile: Path, name: str, endpoint: str, deployment: str = "ours",
                  **changes: str) -> zenoh.Config:
    c = zenoh.Config.from_file(str(profile / deployment / "laptops" / f"{name}.json5"))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for key, value in changes.items():
        c.insert_json5(key.replace("__", "/"), value)
    return c


def laptop(profile: Path, name: str, endpoint: str) -> Client:
    config = profile / "ours" / "laptops" / f"{name}.json5"
    deadline = time.monotonic() + 15
    while True:
        try:
            return Client(config_file=str(config), connect=[endpoint])
        except ConnectError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


@pytest.mark.e2e
def test_profile_carries_legitimate_telemetry(profile, secure_gateway) -> None:
    endpoint, _ = secure_gateway
    with laptop(profile, "pit1", endpoint) as c:
        got = Collector()
        c.subscribe("status", team=1234, callback=got)
        wait_for(lambda: len(got) >= 10, timeout=15, what="status through TLS and the ACL")
        assert c.gateways() == ["test-gw"]
        h = c.health("test-gw")
        assert h is not None and h.source_state == "open"
        assert isinstance(c.latest("status", 1234), StatusFrame)


@pytest.mark.e2e
def test_profile_denies_an_insider_speaking_for_the_gateway(profile, secure_gateway) -> None:
    endpoint, _ = secure_gateway
    fake = forged_status()
    with laptop(profile, "pit1", endpoint) as c, \
            zenoh.open(laptop_config(profile, "insider", endpoint,
                                     timestamping__enabled="true")) as evil:
        got = Collector()
        c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: len(got) >= 3, timeout=15, what="genuine status")
        # Each attack of the table, with a valid laptop credential: put, an AdvancedPublisher
        # cache, a queryable's replies, liveliness tokens.
        for _ in range(20):
            evil.put("ifi/1234/status", fake.to_msgpack(), encoding=MSGPACK_ENCODING)
        cache, queryable = speak_for_the_gateway(evil, fake)
        tokens = [evil.liveliness().declare_token(k)
                  for k in ("ifi/gateway/evil", "ifi/gateway/evil/health")]
        n = len(got)
        wait_for(lambda: len(got) >= n + 20, timeout=15, what="20 more genuine frames")
        assert got.frames() and all(genuine(f) for f in got.frames())
        for _ in range(10):  # late joiners: history from the gateway's cache only
            late = Collector()
            s = c.subscribe("status", team=1234, callback=late)
            wait_for(lambda late=late: len(late) >= 2, timeout=10, what="late joiner")
            assert all(genuine(f) for f in late.frames())
            s.close()
        answers = [c.latest("status", 1234, timeout=1.0) for _ in range(20)]
        assert all(isinstance(a, StatusFrame) and genuine(a) for a in answers)
        listed = {str(r.ok.key_expr) for r in c.session.liveliness().get("ifi/gateway/**",
                                                                           timeout=1.0)
                  if r.ok is not None}
        assert listed == {"ifi/gateway/test-gw"}, listed
        for t in tokens:
            t.undeclare()
        queryable.undeclare()
        cache.undeclare()


@pytest.mark.e2e
@pytest.mark.parametrize("case", ["no-password", "wrong-password", "no-certificate",
                                  "foreign-certificate", "plain-tcp"])
def test_profile_refuses_sessions_without_credentials(profile, secure_gateway, case) -> None:
    endpoint, _ = secure_gateway
    with laptop(profile, "pit1", endpoint):  # the gateway accepts its own laptops meanwhile
        pass
    if case == "no-password":
        config = laptop_config(profile, "pit1", endpoint, transport__auth__usrpwd__user="null",
                               transport__auth__usrpwd__password="null")
    elif case == "wrong-password":
        config = laptop_config(profile, "pit1", endpoint,
                               transport__auth__usrpwd__password='"guess"')
    elif case == "no-certificate":
        config = laptop_config(profile, "pit1", endpoint,
                               transport__link__tls__connect_certificate_base64="null",
                               transport__link__tls__connect_private_key_base64="null",
                               transport__link__tls__enable_mtls="false")
    elif case == "foreign-certificate":  # signed by another deployment's CA
        config = laptop_config(profile, "pit1", endpoint, deployment="foreign")
        ours = laptop_config(profile, "pit1", endpoint)
        config.insert_json5("transport/link/tls/root_ca_certificate_base64",
                            ours.get_json("transport/link/tls/root_ca_certificate_base64"))
        config.insert_json5("transport/auth/usrpwd/password",
                            ours.get_json("transport/auth/usrpwd/password"))
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint.replace("tls/", "tcp/")]))
        config.insert_json5("scouting/multicast/enabled", "false")
    with pytest.raises(zenoh.ZError):
        zenoh.open(config).close()


@pytest.mark.e2e
def test_rust_client_through_the_profile(profile, secure_gateway) -> None:
    endpoint, _ = secure_gateway
    cargo = shutil.which("cargo")
    assert cargo, "cargo is needed (install Rust with rustup)"
    crate = ROOT / "clients" / "rust"
    p = subprocess.run([cargo, "build", "--quiet", "--example", "secure_watch", "--features",
                        "tls,usrpwd"], cwd=crate, capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    target = Path(os.environ.get("CARGO_TARGET_DIR", crate / "target"))
    exe = target / "debug" / "examples" / "secure_watch"
    config = profile / "ours" / "laptops" / "pit1.json5"
    with laptop(profile, "pit1", endpoint) as c:  # the gateway is up and answering
        wait_for(lambda: c.latest("status", 1234, timeout=0.5) is not None, timeout=15,
                 what="status")
    run = [str(exe), "--zenoh-config", str(config), "--connect", endpoint]
    p = subprocess.run([*run, "--latest", "status", "--team", "1234"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    msg = json.loads(p.stdout.splitlines()[0])
    assert msg["frame"] == "status" and msg["team"] == 1234
    p = subprocess.run([*run, "--gateways"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and json.loads(p.stdout) == ["test-gw"], (p.stdout, p.stderr)
    p = subprocess.run([*run, "--frames", "status", "--count", "5", "--team", "1234"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert [json.loads(ln)["frame"] for ln in p.stdout.splitlines()] == ["status"] * 5


@pytest.mark.e2e
def test_profile_holds_against_an_insider_in_peer_mode(profile, secure_gateway) -> None:
    """Peer mode bypassed the ACL when peers met each other directly; in the profile every
    laptop is a client of the gateway, so a peer-mode insider still only reaches the router."""
    endpoint, _ = secure_gateway
    fake = forged_status()
    with laptop(profile, "pit1", endpoint) as c, \
            zenoh.open(laptop_config(profile, "insider", endpoint, mode='"peer"',
                                     timestamping__enabled="true")) as evil:
        got = Collector()
        c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: len(got) >= 3, timeout=15, what="genuine status")
        heard: list[Any] = []  # the insider is connected: it reads, as laptops may
        evil.declare_subscriber("ifi/1234/status", heard.append)
        wait_for(lambda: heard, timeout=15, what="the peer-mode insider connected")
        token = evil.liveliness().declare_token("ifi/gateway/evil")
        for _ in range(20):
            evil.put("ifi/1234/status", fake.to_msgpack(), encoding=MSGPACK_ENCODING)
        n = len(got)
        wait_for(lambda: len(got) >= n + 20, timeout=15, what="20 more genuine frames")
        assert all(genuine(f) for f in got.frames())
        listed = {str(r.ok.key_expr) for r in c.session.liveliness().get("ifi/gateway/**",
                                                                           timeout=1.0)
                  if r.ok is not None}
        assert listed == {"ifi/gateway/test-gw"}, listed
        token.undeclare()


@pytest.mark.e2e
def test_rust_client_pinned_ignores_another_session(router, gateway) -> None:
    cargo = shutil.which("cargo")
    assert cargo, "cargo is needed (install Rust with rustup)"
    crate = ROOT / "clients" / "rust"
    p = subprocess.run([cargo, "build", "--quiet", "--examples"], cwd=crate,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    target = Path(os.environ.get("CARGO_TARGET_DIR", crate / "target"))
    run = [str(target / "debug" / "examples" / "watch"), "--mode", "client", "--connect",
           ep(router), "--no-multicast"]
    fake = forged_status()
    with zenoh_session(router, timestamping=True) as evil, client(router) as c:
        wait_for(lambda: c.latest("status", 1234, timeout=0.5) is not None, timeout=15,
                 what="status")
        cache, queryable = speak_for_the_gateway(evil, fake)
        token = evil.liveliness().declare_token("ifi/gateway/evil")
        for _ in range(5):
            p = subprocess.run([*run, "--gateway", "test-gw", "--latest", "status", "--team",
                                "1234"], capture_output=True, text=True, timeout=60)
            assert p.returncode == 0, p.stderr
            assert json.loads(p.stdout)["seq"] < FORGED_SEQ
        p = subprocess.run([*run, "--gateway", "test-gw", "--frames", "status", "--count", "5",
                            "--team", "1234"], capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        assert all(json.loads(ln)["seq"] < FORGED_SEQ for ln in p.stdout.splitlines())
        # Unpinned, the history from the attacker's cache gets through (it is
        # self-consistent), which is what the pin is for.
        p = subprocess.run([*run, "--frames", "status", "--count", "5", "--team", "1234"],
                           capture_output=True, text=True, timeout=60)
        assert any(json.loads(ln)["seq"] >= FORGED_SEQ for ln in p.stdout.splitlines())
        p = subprocess.run([*run, "--gateways"], capture_output=True, text=True, timeout=60)
        assert json.loads(p.stdout) == ["test-gw"], p.stdout
        token.undeclare()
        queryable.undeclare()
        cache.undeclare()


# -- the secure profile, round two (issue 22, row 12) -----------------------------------------


@pytest.mark.e2e
def test_a_laptops_certificate_works_only_with_its_own_user(profile, secure_gateway) -> None:
    """pit1's certificate with insider's (valid) user and password: the ACL's subjects bind a
    certificate's name to its own user, so that pair matches no subject and is denied
    everything, while pit1 itself is served."""
    endpoint, _ = secure_gateway
    insider = laptop_config(profile, "insider", endpoint)
    mixed = laptop_config(profile, "pit1", endpoint)
    for key in ("transport/auth/usrpwd/user", "transport/auth/usrpwd/password"):
        mixed.insert_json5(key, insider.get_json(key))
    with laptop(profile, "pit1", endpoint) as c, zenoh.open(mixed) as other:
        heard: list[Any] = []
        other.declare_subscriber("ifi/1234/status", heard.append)
        got = Collector()
        c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: len(got) >= 40, timeout=20, what="pit1's own telemetry")
        assert heard == []  # 40 genuine frames went by, none of them to the mixed pair
        assert all(r.ok is None for r in other.get("ifi/1234/status", timeout=1.0))


@pytest.mark.e2e
def test_failed_logins_are_logged_with_the_peer_address(profile, secure_gateway) -> None:
    endpoint, gw = secure_gateway
    for password in ('"guess-1"', '"guess-2"'):
        with pytest.raises(zenoh.ZError):
            zenoh.open(laptop_config(profile, "pit1", endpoint,
                                     transport__auth__usrpwd__password=password)).close()
    wait_for(lambda: gw.text().count("Invalid password") >= 2, timeout=10,
             what="the failed logins in the gateway's log")
    lines = gw.text().splitlines()
    failed = [i for i, line in enumerate(lines) if "Invalid password" in line]
    # The line before each names where it came from and the certificate it showed.
    for i in failed:
        assert any("Accepted TLS connection" in line and "127.0.0.1:" in line
                   and "Common Name: pit1" in line for line in lines[max(0, i - 3):i])
