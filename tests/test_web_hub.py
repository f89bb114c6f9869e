"""ifi-web's hub called directly: what the pages are told, and the bounds on what the network
can make it keep. No HTTP, no Zenoh, clocks passed in."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest
from conftest import Clock, load_vectors

from ifi_client.protocol.messages import Health, LegacyFrame, StatusFrame
from ifi_client.protocol.validate import decode_message
from ifi_client.tools.web import hub as hub_module
from ifi_client.tools.web.hub import Hub, Page


def _vector(kind: str) -> Any:
    return decode_message(bytes.fromhex(load_vectors(kind)[0]["msgpack"]), kind)


STATUS: StatusFrame = _vector("status")
LEGACY: LegacyFrame = _vector("legacy")
HEALTH: Health = _vector("health")




def _page(hub: Hub) -> Page:
    page = Page()
    hub.pages.add(page)
    return page


def _strict(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in JSON")

    return json.loads(text, parse_constant=refuse)


def _health(clock: Clock, **changes: Any) -> Health:
    """The vector's health as its gateway sends it now (its clock agrees with ours)."""
    return dataclasses.replace(HEALTH, **{"time_ns": int(clock.wall * 1e9), **changes})


def test_a_page_holds_only_the_newest_message_of_each_kind(hub: Hub) -> None:
    page = _page(hub)
    for seq in (1, 2, 3):
        hub.on_frame(dataclasses.replace(STATUS, seq=seq))
    hub.on_frame(LEGACY)
    assert page.wake.is_set()
    batch = page.take()
    assert set(batch) == {"status", "legacy"}
    assert _strict(batch["status"])["seq"] == 3  # a slow page skips, never lags
    assert page.take() == {}


def test_a_new_page_starts_from_a_strict_json_snapshot(hub: Hub, clock: Clock) -> None:
    hub.on_frame(STATUS)
    hub.on_token(HEALTH.name, True)
    hub.on_health(_health(clock))
    hub.set_status("waiting for a router at tcp/127.0.0.1:7447")
    snap = _strict(hub.snapshot_json())
    assert snap["latest"]["status"]["seq"] == STATUS.seq
    assert [g["name"] for g in snap["gateways"]] == [HEALTH.name]
    assert snap["gateways"][0]["alive"] is True
    assert snap["battery"] == [[clock.wall * 1000, STATUS.main_battery_volts,
                                STATUS.backup_battery_volts]]
    assert snap["server_time_ms"] == clock.wall * 1000
    assert snap["stale_ms"] == hub_module.STALE_MS
    assert snap["status"] == "waiting for a router at tcp/127.0.0.1:7447"


def test_what_json_cannot_carry_is_dropped_and_counted_before_any_page(hub: Hub) -> None:
    page = _page(hub)
    hub.on_frame(dataclasses.replace(STATUS, main_battery_volts=float("nan")))
    hub.on_health(dataclasses.replace(HEALTH, uptime_s=float("inf")))
    hub.on_health(dataclasses.replace(HEALTH, name="x" * (hub_module.MAX_NAME + 1)))
    hub.on_health(dataclasses.replace(HEALTH, source="y" * hub_module.MAX_MESSAGE_JSON))
    assert hub.dropped == 4
    assert page.take() == {} and not page.gateways_pending
    assert hub.latest == {} and hub.gateways == {}
    hub.on_frame(STATUS)  # the next good message goes through
    assert set(page.take()) == {"status"}


def test_the_battery_plot_keeps_five_minutes(hub: Hub, clock: Clock) -> None:
    for _ in range(4):
        hub.on_frame(STATUS)
        clock.advance(hub_module.BATTERY_HISTORY_S * 0.4)
    times = [t for t, _, _ in hub.battery]
    assert len(times) == 3
    assert times[-1] - times[0] <= hub_module.BATTERY_HISTORY_S * 1000


def test_a_second_robot_takes_over_only_after_the_first_falls_silent(hub: Hub,
                                                                     clock: Clock) -> None:
    other = dataclasses.replace(STATUS, team=STATUS.team + 1)
    hub.on_frame(STATUS)
    clock.advance(1.0)
    hub.on_frame(other)  # while the first still talks: not shown
    assert _strict(hub.latest["status"])["team"] == STATUS.team
    clock.advance(3.5)
    hub.on_frame(dataclasses.replace(LEGACY, team=other.team))
    # The front page now shows the second robot only: none of the first robot's frames.
    assert {_strict(t)["team"] for t in hub.latest.values()} == {other.team}
    assert "legacy" in hub.latest
    assert not hub.battery


def test_a_cached_frame_counts_from_when_its_gateway_read_it(hub: Hub, clock: Clock) -> None:
    page = _page(hub)
    hub.on_frame(STATUS)  # handed over from a cache before its gateway's health
    assert _strict(hub.latest["status"])["server_time_ms"] == clock.wall * 1000
    page.take()
    hub.on_token(HEALTH.name, True)
    hub.on_health(_health(clock))
    # Dated again by the gateway's clock: read 100 s ago, so the page shows it stale.
    restamped = _strict(page.take()["status"])
    assert restamped["server_time_ms"] == pytest.approx(STATUS.rx_time_ns / 1e6, abs=1)
    clock.advance(1.0)
    hub.on_frame(dataclasses.replace(STATUS, rx_time_ns=int(clock.wall * 1e9)))  # live again
    assert _strict(hub.latest["status"])["server_time_ms"] == pytest.approx(
        clock.wall * 1000, abs=1)


def test_gateway_changes_reach_pages_as_one_pending_table(hub: Hub, clock: Clock) -> None:
    page = _page(hub)
    hub.on_token("a", True)
    hub.on_health(_health(clock, name="a"))
    hub.on_token("b", True)
    assert page.gateways_pending
    assert [g["name"] for g in _strict(hub.gateways_json())] == ["a", "b"]


def test_gateway_table_expiry_follows_liveliness(hub: Hub, clock: Clock) -> None:
    def health(name: str) -> None:
        hub.on_health(dataclasses.replace(HEALTH, name=name))

    hub.on_token("real", True)
    health("real")
    health("tokenless")
    hub.on_token("gone", True)
    health("gone")
    hub.on_token("gone", False)
    clock.advance(hub_module.NO_TOKEN_KEEP_S + 1)
    hub.expire()
    assert set(hub.gateways) == {"real", "gone"}  # health without a token goes first
    clock.advance(hub_module.GONE_KEEP_S)
    hub.expire()
    assert set(hub.gateways) == {"real"}  # a gone gateway later; a live one stays
    for i in range(100):  # invented tokens that never send health, and invented names
        hub.on_token(f"tok{i}", True)
        health(f"fake{i}")
    assert len(hub.gateways) <= hub_module.MAX_GATEWAYS and "real" in hub.gateways
    assert _strict(hub.snapshot_json())["gateways"]


def test_closing_wakes_every_page(hub: Hub) -> None:
    pages = [_page(hub) for _ in range(3)]
    hub.close()
    assert hub.closing and all(p.wake.is_set() for p in pages)


def test_two_sessions_for_the_team_shown_reach_pages_as_a_banner_until_one_is_pinned(
        hub: Hub, clock: Clock) -> None:
    from ifi_client.client.client import Sources

    sources = Sources(lambda: clock.mono)
    hub.sources = sources
    page = _page(hub)
    for name in ("pit-a", "pit-b"):
        hub.on_token(name, True)
        hub.on_health(dataclasses.replace(HEALTH, name=name, team=STATUS.team))
    hub.on_frame(STATUS)
    sources.accept("aaaa", STATUS.team)
    hub.expire()
    assert "conflict" not in page.take()  # one session: nothing to say
    sources.accept("bbbb", STATUS.team)
    hub.expire()
    told = _strict(page.take()["conflict"])["conflict"]
    assert told == {"team": STATUS.team, "sessions": 2, "gateways": ["pit-a", "pit-b"],
                    "pinned": None}
    assert _strict(hub.snapshot_json())["conflict"] == told  # a page opened now sees it too
    hub.expire()
    assert "conflict" not in page.take()  # said again only when it changes
    pinned: list[str] = []
    hub.pin_to = pinned.append
    assert not hub.pin("nobody")  # only a live gateway can be followed
    sources.pin = "pit-a"  # what pin_to does in ifi-web: the client's pin_gateway
    assert hub.pin("pit-a") and pinned == ["pit-a"]
    assert hub.latest == {}  # the mixed frames are not shown as the pinned gateway's
    assert _strict(page.take()["conflict"])["conflict"] == {
        "pinned": "pit-a", "ignored": 0, "team": STATUS.team}
