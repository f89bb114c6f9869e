"""The map is the gateway's, like every frame (issue 22, rows 1 and 2).

Another session on the router puts a valid map on ``ifi/1234/map``, serves it from a cache,
and fills the table with 200 other teams' maps. The checks cannot tell a well-formed map from
the gateway's; what must hold is the rule: a team's map comes from the session that publishes
its frames (the pinned gateway's, pinned), the gateway puts its own again so a forged one does
not last, and maps for teams nobody publishes frames for cannot push the real one out.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
import zenoh.ext
from conftest import VECTORS
from gwutil import Collector, GatewayProc, client, serve_args, wait_for, zenoh_session

from ifi_client.client.client import (
    CONFLICT_WINDOW_S,
    MAX_MAPS,
    Client,
    Maps,
    Sources,
)
from ifi_client.protocol import keys
from ifi_client.protocol.messages import MSGPACK_ENCODING
from ifi_client.protocol.names import TeamMap, map_from_payload, map_from_toml

ROBOT = json.loads((VECTORS / "map.json").read_text())["valid"][0]["toml"]
REAL = map_from_toml(ROBOT)
FORGED = map_from_toml('[pwm1]\nname = "forged"\n')
FILLER = map_from_toml('[pwm2]\nname = "filler"\n')


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


# -- the rule, on a fake clock ---------------------------------------------------------------


def test_pinned_a_map_counts_only_from_the_pinned_session() -> None:
    s = Sources(Clock())
    s.pin = "gw"
    assert s.learn("gw", "aaaa")
    maps = Maps(s)
    assert maps.offer(1234, "bbbb", FORGED) is not None  # another session: refused
    assert maps.offer(1234, None, FORGED) is not None  # unstamped: refused
    assert maps.current(1234) is None
    assert maps.offer(1234, "aaaa", REAL) is None
    assert maps.offer(1234, "bbbb", FORGED) is not None
    assert maps.current(1234) is REAL
    assert s.rejected == 2


def test_unpinned_the_map_of_the_session_that_publishes_the_frames() -> None:
    clock = Clock()
    s = Sources(clock)
    told: list[tuple[int, list[str]]] = []
    s.on_conflict = lambda team, sessions: told.append((team, sessions))
    maps = Maps(s)
    assert maps.offer(1234, "aaaa", REAL) is None
    assert maps.current(1234) is REAL  # no frame yet: the only map heard
    assert maps.offer(1234, "bbbb", FORGED) is None
    assert maps.current(1234) is None  # two sessions, no frame yet: neither
    s.heard(1234, "aaaa")  # the gateway's frames
    assert maps.current(1234) is REAL
    assert maps.offer(1234, "bbbb", FORGED) is None  # kept aside, reported
    assert maps.current(1234) is REAL
    assert told == [(1234, ["aaaa", "bbbb"])]
    # A later map from the frames' own session is the team's new map.
    newer = map_from_toml('[pwm3]\nname = "newer"\n')
    assert maps.offer(1234, "aaaa", newer) is None and maps.current(1234) is newer
    for i in range(20):  # sessions per team are bounded; the speaker's map stays
        maps.offer(1234, f"{i:04x}ff", FORGED)
    assert maps.current(1234) is newer


def test_maps_for_teams_nobody_publishes_cannot_push_out_a_live_one() -> None:
    clock = Clock()
    s = Sources(clock)
    maps = Maps(s)
    s.heard(1234, "aaaa")
    assert maps.offer(1234, "aaaa", REAL) is None
    for team in range(2000, 2200):  # 200 other teams' maps, no frames behind them
        assert maps.offer(team, "bbbb", FILLER) is None
    assert 1234 in maps.teams() and len(maps.teams()) == MAX_MAPS
    assert maps.current(1234) is REAL
    # Once the robot has been silent past the window, its map is what makes room.
    clock.t += CONFLICT_WINDOW_S + 1
    maps.offer(3000, "bbbb", FILLER)
    assert 1234 not in maps.teams()


def test_a_full_table_of_live_teams_refuses_a_newcomer() -> None:
    s = Sources(Clock())
    maps = Maps(s)
    for team in range(MAX_MAPS):
        s.heard(team, "aaaa")
        assert maps.offer(team, "aaaa", REAL) is None
    assert maps.offer(4000, "bbbb", FILLER) is not None
    assert len(maps.teams()) == MAX_MAPS


def test_garbage_frames_do_not_make_a_session_the_speaker() -> None:
    """Only a valid frame names the speaker: ``accept`` without a team notes nothing."""
    s = Sources(Clock())
    assert s.accept("bbbb")
    assert s.speaker(1234) is None


# -- on a live gateway -----------------------------------------------------------------------


@pytest.fixture
def mapped_gateway(tmp_path: Path, router: int) -> Iterator[GatewayProc]:
    robot = tmp_path / "robot.toml"
    robot.write_text(ROBOT)
    gw = GatewayProc(serve_args("--simulate", "--map", str(robot), connect=router),
                     tmp_path / "gateway.log")
    try:
        yield gw
    finally:
        gw.stop()


def cache_map(evil: zenoh.Session, team: int, team_map: TeamMap) -> Any:
    pub = zenoh.ext.declare_advanced_publisher(
        evil, keys.map_key("ifi", team), encoding=MSGPACK_ENCODING,
        cache=zenoh.ext.CacheConfig(max_samples=1), publisher_detection=True)
    pub.put(team_map.to_msgpack())
    return pub


def following(port: int, pin: bool, pin_timeout: float = 10.0) -> tuple[Client, Any, Collector]:
    c = client(port)
    if pin:
        assert c.pin_gateway("test-gw", timeout=pin_timeout) or pin_timeout < 1
    maps = c.follow_maps()
    frames = Collector()
    c.subscribe("*", team=1234, callback=frames)
    return c, maps, frames


def real_map_named(c: Client, frames: Collector) -> bool:
    return len(frames) > 0 and c.map_for(1234) == REAL


@pytest.mark.e2e
def test_a_forged_map_changes_no_client_and_does_not_last(router, mapped_gateway) -> None:
    running = [following(router, pin) for pin in (False, True)]
    try:
        for c, _, frames in running:
            wait_for(lambda c=c, f=frames: real_map_named(c, f), timeout=20,
                     what="the gateway's map")
        with zenoh_session(router, timestamping=True) as evil:
            heard: list[bytes] = []
            lock = threading.Lock()

            def on_map(sample: zenoh.Sample) -> None:
                with lock:
                    heard.append(sample.payload.to_bytes())

            watch = evil.declare_subscriber(keys.map_key("ifi", 1234), on_map)
            cache = cache_map(evil, 1234, FORGED)
            for _ in range(5):
                evil.put(keys.map_key("ifi", 1234), FORGED.to_msgpack(),
                         encoding=MSGPACK_ENCODING)
            unpinned, pinned = running
            wait_for(lambda: unpinned[0].sources.conflicts >= 1, what="the conflict said")
            wait_for(lambda: pinned[1].rejected >= 5, what="the pin refusing the forgery")
            for c, _, _ in running:
                assert c.map_for(1234) == REAL
            # The gateway puts its own map again soon after: the last word is the gateway's.

            def answered() -> bool:
                with lock:
                    forged_at = [i for i, p in enumerate(heard) if p == FORGED.to_msgpack()]
                    return bool(forged_at) and any(
                        map_from_payload(p) == REAL for p in heard[forged_at[-1] + 1:])

            wait_for(answered, timeout=10, what="the gateway's map after the forged one")
            # Late joiners, pinned and not, each handed the attacker's cache: the real map.
            for pin in (False, True) * 5:
                c, _, frames = following(router, pin)
                try:
                    wait_for(lambda c=c, f=frames: real_map_named(c, f), timeout=20,
                             what=f"the real map at a late joiner (pinned {pin})")
                    assert c.map_for(1234) == REAL
                finally:
                    c.close()
            cache.undeclare()
            watch.undeclare()
    finally:
        for c, _, _ in running:
            c.close()


@pytest.mark.e2e
def test_two_hundred_teams_maps_do_not_push_out_the_real_one(tmp_path, router) -> None:
    robot = tmp_path / "robot.toml"
    robot.write_text(ROBOT)
    with zenoh_session(router, timestamping=True) as evil:
        # Before the robot is on: caches for 200 other teams (every joiner is handed all of
        # them), and the same maps put again and again, so a table that keeps the first 16
        # teams it hears is full when the real map comes.
        fillers = [cache_map(evil, team, FILLER) for team in range(2000, 2200)]
        stop = threading.Event()

        def flood() -> None:
            payload = FILLER.to_msgpack()
            while not stop.is_set():
                for team in range(2000, 2200):
                    evil.put(keys.map_key("ifi", team), payload, encoding=MSGPACK_ENCODING)
                stop.wait(0.05)

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        joiners = [following(router, pin, pin_timeout=0.1) for pin in (False, True) * 3]
        gw = None
        try:
            for c, maps, _ in joiners:
                if c.sources.pin is None:
                    wait_for(lambda c=c, m=maps: m.errors + len(c.maps.teams()) >= MAX_MAPS,
                             what="the table full of fillers")
            gw = GatewayProc(serve_args("--simulate", "--map", str(robot), connect=router),
                             tmp_path / "gateway.log")
            for c, _, frames in joiners:
                wait_for(lambda c=c, f=frames: real_map_named(c, f), timeout=30,
                         what=f"the real map beside 200 fillers (pinned {c.sources.pin})")
                assert len(c.maps.teams()) <= MAX_MAPS
        finally:
            stop.set()
            flooder.join(timeout=5)
            for c, _, _ in joiners:
                c.close()
            if gw is not None:
                gw.stop()
        for f in fillers:
            f.undeclare()
