"""Hostile networks: each attack of issue 13's table, played on loopback against a real gateway
(its simulator) by another Zenoh session, and what the clients must do about it.

The attacker is an ordinary session on the same router. It puts, caches, answers queries and
declares tokens on the gateway's keys; the clients must deliver none of its lies (checks on
every message), and a client pinned to the gateway must deliver nothing of its at all.
"""

from __future__ import annotations

import json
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
    router_config,
    serve_args,
    wait_for,
)

from ifi_client.client.client import CONFLICT_WINDOW_S, PIN_SILENT_S, Sources
from ifi_client.protocol.messages import (
    MSGPACK_ENCODING,
    Frame,
    Health,
    StatusFrame,
    check_frame,
    decode_message,
)
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.simulator import Simulator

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


# -- attacks on a live gateway ----------------------------------------------------------------


@pytest.fixture
def router() -> Iterator[int]:
    port = free_port()
    session = zenoh.open(router_config(port))
    try:
        yield port
    finally:
        session.close()


@pytest.fixture
def gateway(tmp_path: Path, router: int) -> Iterator[GatewayProc]:
    gw = GatewayProc(serve_args("--simulate", connect=router), tmp_path / "gateway.log")
    try:
        yield gw
    finally:
        gw.stop()


def attacker(port: int, timestamping: bool = True) -> zenoh.Session:
    """Another laptop on the pit network: a plain session on the same router."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep(port)]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if timestamping:
        c.insert_json5("timestamping/enabled", "true")
    return zenoh.open(c)


def frames_of(c: Collector) -> list[Frame]:
    return c.frames()


def genuine(f: Frame) -> bool:
    return f.seq < FORGED_SEQ


@pytest.mark.e2e
def test_lies_on_the_status_key_are_dropped_and_counted(router, gateway) -> None:
    with client(router) as c, attacker(router, timestamping=False) as evil:
        got = Collector()
        sub = c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: len(got) >= 3, timeout=15, what="genuine status frames")
        good = forged_status().to_dict()
        good["main_battery_raw"] = 183  # the fake: 0.0 V beside a real-looking reading
        lies = [msgpack.packb(good, use_bin_type=True)] * 20
        lies += [bytes.fromhex(v["msgpack"]) for v in load_vectors("invalid")
                 if v["kind"] == "status"]
        lies.append(msgpack.packb({**good, "padding": b"\0" * 2**20}, use_bin_type=True))
        for payload in lies:
            evil.put("ifi/1234/status", payload, encoding=MSGPACK_ENCODING)
        wait_for(lambda: sub.errors >= len(lies), timeout=10,
                 what=f"{len(lies)} lies counted, not {sub.errors}")
        time.sleep(0.3)
        delivered = frames_of(got)
        assert sub.errors == len(lies)
        assert delivered and all(genuine(f) and f.main_battery_volts > 0 for f in delivered)
        assert all(check_frame(f) for f in delivered)


@pytest.mark.e2e
def test_pinned_client_ignores_another_sessions_cache_replies_and_puts(router, gateway) -> None:
    fake = forged_status()
    with attacker(router) as evil:
        cache = zenoh.ext.declare_advanced_publisher(
            evil, "ifi/1234/status", encoding=MSGPACK_ENCODING,
            cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
        cache.put(fake.to_msgpack())
        queryable = evil.declare_queryable(
            "ifi/**", lambda q: q.reply("ifi/1234/status", fake.to_msgpack(),
                                        encoding=MSGPACK_ENCODING))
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
    with attacker(router) as evil, client(router) as c:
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
    with attacker(router) as evil, client(router) as c:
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
    with attacker(router) as evil, client(router) as c:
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
