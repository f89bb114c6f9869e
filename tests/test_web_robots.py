"""The overview's table and ifi-web's plot series called directly, and its HTTP endpoints in
process (aiohttp's test server, no subprocess, no Zenoh): cards ordered live first, stale
greyed and last; the table's bounds; decimation; history filling a page opened late; the
replay commands refused or passed on as the gateway answers."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import json
from typing import Any

import pytest
from aiohttp.test_utils import TestClient, TestServer
from conftest import NOW_S, Clock, load_vectors

from ifi_client.protocol.messages import ExtendedFrame, Health, LegacyFrame, StatusFrame
from ifi_client.protocol.validate import decode_message
from ifi_client.tools import follow
from ifi_client.tools.follow import GatewaySeen, Robots
from ifi_client.tools.watch import AllView, visible_len
from ifi_client.tools.web import hub as hub_module
from ifi_client.tools.web.app import make_app
from ifi_client.tools.web.hub import Hub, Page


def _vector(kind: str) -> Any:
    return decode_message(bytes.fromhex(load_vectors(kind)[0]["msgpack"]), kind)


STATUS: StatusFrame = _vector("status")
LEGACY: LegacyFrame = _vector("legacy")
EXTENDED: ExtendedFrame = _vector("extended")
HEALTH: Health = _vector("health")


def status(team: int, at: float, **changes: Any) -> StatusFrame:
    return dataclasses.replace(STATUS, team=team, rx_time_ns=int(at * 1e9), **changes)


# -- the robots table ----------------------------------------------------------------------

def test_cards_are_live_first_then_stale_each_by_team() -> None:
    robots = Robots()
    for team in (30, 10, 20):
        robots.on_frame(status(team, NOW_S), NOW_S, NOW_S)
    later = NOW_S + follow.STALE_S + 1
    robots.on_frame(status(30, later), later, later)
    robots.on_frame(status(20, later), later, later)
    cards = robots.cards(later)
    assert [(c.team, c.stale) for c in cards] == [(20, False), (30, False), (10, True)]


def test_a_card_carries_its_gateway_mode_batteries_and_alarms() -> None:
    robots = Robots()
    flags = STATUS.aux_flags._replace(low_main_battery=True, valid_rx=False)
    robots.on_frame(status(1234, NOW_S, aux_flags=flags, master_error=0, user_error=3),
                    NOW_S, NOW_S)
    robots.on_frame(dataclasses.replace(EXTENDED, team=1234, breaker_alarm=True,
                                        rx_time_ns=int(NOW_S * 1e9) - 1), NOW_S, NOW_S)
    gone = GatewaySeen("old", 1234, False, "running", "rc", heard_at=1.0)
    live = GatewaySeen("pit", 1234, True, "running", "rc", heard_at=0.5)
    other = GatewaySeen("elsewhere", 99, True, "running", "oi", heard_at=2.0)
    (card,) = robots.cards(NOW_S, [gone, live, other])
    assert card.gateway == "pit" and card.link == "connected"  # the live one serving it
    assert card.mode == "RC"
    assert card.main_volts == STATUS.main_battery_volts
    assert card.alarms == ("low battery", "breaker", "code error", "no RX")
    assert json.dumps(card.as_dict(), allow_nan=False)
    (card,) = robots.cards(NOW_S, [gone])
    assert card.link == "gone"


def test_the_trend_keeps_a_point_every_two_seconds_for_a_minute() -> None:
    robots = Robots()
    t = NOW_S
    for i in range(400):  # four a second for 100 s: a minute's trend, a point every 2 s
        t = NOW_S + i * 0.25
        robots.on_frame(status(1, t, main_battery_volts=10 + i / 100), t, t)
    (card,) = robots.cards(t)
    assert follow.TREND_S / follow.TREND_STEP_S - 1 <= len(card.trend) <= 31
    assert 3.5 < card.rate_hz <= 4.5  # four frames a second, counted over the window


def test_the_table_is_capped_and_a_live_robot_never_evicted() -> None:
    robots = Robots(limit=3)
    for team in (1, 2, 3):
        assert robots.on_frame(status(team, NOW_S), NOW_S, NOW_S) is not None
    assert robots.on_frame(status(4, NOW_S), NOW_S, NOW_S) is None  # all three are live
    assert robots.refused == 1 and 4 not in robots
    later = NOW_S + follow.STALE_S + 1
    for team in (2, 3):
        robots.on_frame(status(team, later), later, later)
    assert robots.on_frame(status(4, later), later, later) is not None  # 1 was stale
    assert robots.teams() == [2, 3, 4]
    assert robots.expire(later + follow.TEAM_KEEP_S + 1) == [2, 3, 4]
    assert len(robots) == 0


def test_the_hub_tells_every_page_the_cards_and_forgets_silent_robots(
        hub: Hub, clock: Clock) -> None:
    page = Page(overview=True)
    hub.open_page(page)
    hub.on_frame(status(1, clock.wall))
    hub.on_frame(status(2, clock.wall))
    assert page.robots_pending and page.take() == {}  # frames are not sent to the overview
    cards = json.loads(hub.robots_json())
    assert [c["team"] for c in cards] == [1, 2] and not any(c["stale"] for c in cards)
    clock.advance(2.0)
    hub.on_frame(status(2, clock.wall))
    page.robots_pending = False
    hub.expire()  # every second: a robot turns stale with no message to say so
    assert page.robots_pending
    assert [(c["team"], c["stale"]) for c in json.loads(hub.robots_json())] == [
        (2, False), (1, True)]
    snap = json.loads(hub.snapshot_json(page))
    assert snap["overview"] is True and snap["latest"] == {} and len(snap["robots"]) == 2
    clock.advance(follow.TEAM_KEEP_S)
    hub.expire()
    assert [c["team"] for c in json.loads(hub.robots_json())] == [2]


def test_a_team_page_gets_only_its_team(hub: Hub, clock: Clock) -> None:
    mine, front = Page(team=2), Page()
    hub.open_page(mine)
    hub.open_page(front)
    hub.on_frame(status(1, clock.wall))  # the front page follows the first robot heard
    hub.on_frame(status(2, clock.wall, seq=77))
    assert json.loads(mine.take()["status"])["seq"] == 77
    hub.on_frame(status(2, clock.wall, seq=78))
    assert json.loads(mine.take()["status"])["seq"] == 78
    assert json.loads(front.take()["status"])["team"] == 1
    snap = json.loads(hub.snapshot_json(mine))
    assert snap["team"] == 2 and snap["latest"]["status"]["seq"] == 78


# -- ifi-watch --all -------------------------------------------------------------------------

def test_watch_all_is_one_line_per_robot_live_first_and_fits() -> None:
    view = AllView()
    now = __import__("time").time()
    for team in (300, 100, 200):
        view.on_frame(status(team, now))
    view.robots.robots[100].last_at = now - 10  # silent: greyed and last
    screen = view.render(60, 10)
    rows = [line for line in screen if "team " in line]
    assert [int(line.split("team ")[1].split()[0]) for line in rows] == [200, 300, 100]
    assert "STALE" in rows[-1] and rows[-1].startswith("\x1b[90m")
    assert all(visible_len(line) <= 60 for line in screen)
    assert len(view.render(60, 4)) <= 3  # a short terminal: cut, and said
    assert "more robots" in view.render(120, 4)[-1]


# -- plots: decimation and history ---------------------------------------------------------

def _status_at(clock: Clock, offset_s: float, volts: float) -> StatusFrame:
    return status(1234, clock.wall + offset_s, main_battery_volts=volts)


def test_plot_series_keep_one_row_per_half_second(hub: Hub, clock: Clock) -> None:
    hub.open_page(Page(team=1234))
    for i in range(200):  # 40 a second for 5 s
        hub.on_frame(_status_at(clock, 0, 10 + i / 1000))
        clock.advance(0.025)
    points = json.loads(hub.series_json(1234, "status/main_battery_volts") or "")["points"]
    assert 9 <= len(points) <= 11
    times = [t for t, _ in points]
    assert all(b - a >= hub_module.PLOT_STEP_MS for a, b in itertools.pairwise(times))
    assert hub.series_json(1234, "status/nonsense") is None
    assert hub.series_json(1234, "nokind/x") is None
    assert json.loads(hub.series_json(1234, "legacy/pwm/3") or "")["points"] == []


def test_history_fills_a_page_opened_late_once_per_team_and_kind(hub: Hub,
                                                                 clock: Clock) -> None:
    asked: list[tuple[int, str]] = []
    hub.history_from(lambda team, kind: asked.append((team, kind)))
    page = Page(team=1234)
    hub.open_page(page)
    assert sorted(asked) == sorted((1234, k) for k in hub_module.PLOT_FIELDS)
    hub.open_page(Page(team=1234))  # a second page: asked once only
    assert len(asked) == len(hub_module.PLOT_FIELDS)
    hub.on_frame(_status_at(clock, 0, 12.0))  # live, after the page opened
    # Two minutes of history at the gateway's full rate, ending before the live frame.
    history = [_status_at(clock, -120 + i * 0.025, 11.0) for i in range(4800)]
    hub.on_history(1234, "status", history)
    told = json.loads(page.take()["history/status"])["history"]
    battery = told["battery"]
    assert battery[-1][1] == 12.0 and battery[0][1] == 11.0
    assert (battery[-1][0] - battery[0][0]) / 1000 == pytest.approx(120, abs=1)
    assert len(battery) <= 120 / 0.5 + 2  # decimated
    assert json.loads(hub.snapshot_json(page))["battery"] == battery
    hub.on_history(1234, "status", history)  # again: nothing older to add
    assert "history/status" not in page.take()


def test_series_and_history_queries_are_bounded(hub: Hub, clock: Clock) -> None:
    asked: list[tuple[int, str]] = []
    hub.history_from(lambda team, kind: asked.append((team, kind)))
    for team in range(10):
        hub.open_page(Page(team=team))
    assert len(hub.series) == hub_module.MAX_SERIES_TEAMS
    assert list(hub.series) == list(range(10 - hub_module.MAX_SERIES_TEAMS, 10))
    assert len(asked) == hub.history_pending == hub_module.MAX_HISTORY_PENDING
    for team, kind in list(asked):  # answered (or failed: nothing)
        hub.on_history(team, kind, [])
    hub.expire()  # the ones that waited are asked now, for the teams still kept
    kept = set(hub.series)
    assert {t for t, _ in asked[hub_module.MAX_HISTORY_PENDING:]} <= kept
    assert len(asked) > hub_module.MAX_HISTORY_PENDING


# -- the HTTP endpoints, in process -------------------------------------------------------------

@dataclasses.dataclass
class Reply:
    state: str
    position: int


def _serve(hub: Hub, check: Any) -> None:
    async def go() -> None:
        async with TestClient(TestServer(make_app(hub))) as c:
            await check(c)

    asyncio.run(go())


def test_control_is_post_json_only_checked_and_passes_the_gateway_answer(
        hub: Hub, clock: Clock) -> None:
    hub.on_token("replay-gw", True)
    hub.on_health(dataclasses.replace(HEALTH, name="replay-gw", time_ns=int(clock.wall * 1e9)))
    sent: list[tuple[str, str, Any]] = []

    class Refused(Exception):
        pass

    def control(name: str, command: str, arg: Any) -> Reply:
        sent.append((name, command, arg))
        if command == "speed" and arg == 50:
            raise Refused("control is off (start the gateway with --control)")
        return Reply("paused", 12)

    hub.control = control

    async def check(c: TestClient) -> None:
        async def post(body: Any, **kw: Any) -> tuple[int, Any]:
            r = await c.post("/control", data=json.dumps(body),
                             headers={"Content-Type": "application/json"}, **kw)
            return r.status, await r.json()

        assert (await c.get("/control")).status == 405  # an action: never a GET
        r = await c.post("/control", data="command=pause",
                         headers={"Content-Type": "application/x-www-form-urlencoded"})
        assert r.status == 415  # what a cross-site form can send
        status, body = await post({"gateway": "replay-gw", "command": "pause"})
        assert status == 200 and body == {"ok": True, "reply": {"state": "paused",
                                                                 "position": 12}}
        for bad in ({"gateway": "replay-gw", "command": "step", "arg": 0},
                    {"gateway": "replay-gw", "command": "step", "arg": 1.5},
                    {"gateway": "replay-gw", "command": "seek", "arg": -1},
                    {"gateway": "replay-gw", "command": "speed", "arg": 1e9},
                    {"gateway": "replay-gw", "command": "rm -rf"}, [1, 2]):
            assert (await post(bad))[0] == 400, bad
        assert (await post({"gateway": "nobody", "command": "pause"}))[0] == 404
        status, body = await post({"gateway": "replay-gw", "command": "speed", "arg": 50})
        assert status == 409 and "--control" in body["error"]
        assert sent == [("replay-gw", "pause", None), ("replay-gw", "speed", 50)]

    _serve(hub, check)


def test_the_front_page_is_the_overview_once_two_robots_are_heard(
        hub: Hub, clock: Clock) -> None:
    async def check(c: TestClient) -> None:
        assert (await c.get("/", allow_redirects=False)).status == 200
        hub.on_frame(status(1, clock.wall))
        assert (await c.get("/", allow_redirects=False)).status == 200
        hub.on_frame(status(2, clock.wall))
        r = await c.get("/?token=x", allow_redirects=False)
        assert r.status == 302 and r.headers["Location"] == "/overview?token=x"
        assert (await c.get("/overview")).status == 200
        assert (await c.get("/team/2")).status == 200
        assert (await c.get("/team/99999")).status == 404
        field = "/series?team=2&field=status/main_battery_volts"
        r = await c.get(field)  # team 2's series are kept from now on
        assert r.status == 200 and (await r.json())["points"] == []
        clock.advance(1.0)
        hub.on_frame(status(2, clock.wall))
        assert len((await (await c.get(field)).json())["points"]) == 1
        assert (await c.get("/series?team=2&field=status/x")).status == 404

    _serve(hub, check)


def test_watch_all_cleans_the_gateway_name_from_the_network() -> None:
    view = AllView()
    now = __import__("time").time()
    view.on_health(dataclasses.replace(HEALTH, name="evil\u202egw\x1b]0;x\x07",
                                       team=STATUS.team, time_ns=int(now * 1e9)))
    view.on_frame(status(STATUS.team, now))
    (line,) = [line for line in view.render(200, 10) if "team " in line]
    assert "evilgw]0;x" in line
    assert "\u202e" not in line and "\x07" not in line and "\x1b]" not in line


def test_the_overview_trend_of_a_robot_just_seen_fills_from_history(hub: Hub,
                                                                    clock: Clock) -> None:
    asked: list[tuple[int, str]] = []
    hub.history_from(lambda team, kind: asked.append((team, kind)))
    hub.on_frame(_status_at(clock, 0, 12.0))  # the front page follows it: every kind asked
    assert asked.count((1234, "status")) == 1  # the series' answer fills the trend too
    hub.on_frame(status(4000, clock.wall))  # a second robot, not followed: its trend only
    hub.on_frame(_status_at(clock, 0.025, 12.0))
    assert [a for a in asked if a[0] == 4000] == [(4000, "status")]
    assert asked.count((1234, "status")) == 1
    history = [_status_at(clock, -120 + i * 0.025, 11.0) for i in range(4800)]
    hub.on_history(1234, "status", history)
    card = next(c for c in hub.cards() if c["team"] == 1234)
    trend = card["trend"]
    assert len(trend) == follow.TREND_S / follow.TREND_STEP_S + 1  # a whole minute at once
    assert trend[-1] == 12.0 and set(trend[:-1]) == {11.0}
    hub.on_history(1234, "status", history)  # again: nothing older than what is there
    assert next(c for c in hub.cards() if c["team"] == 1234)["trend"] == trend
