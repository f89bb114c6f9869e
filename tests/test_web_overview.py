"""Every robot on one screen, in a real browser (Debian's chromium, headless): three simulated
gateways of different teams behind one router, ifi-web and ``ifi-watch --all`` on them. The
cards show values that were published; a stopped gateway's robot greys and sorts last; a
click opens its page; the terminal shows one line per robot. A page opened late fills its
plots from the gateway's history at once; the replay timeline's controls drive a replaying
gateway."""

from __future__ import annotations

import itertools
import json
import time
import urllib.request

import pytest
import test_web
import zenoh
from gwutil import GatewayProc, client, ep, free_port, router_config, wait_for
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select
from test_watch_view import Terminal, client_args, plain
from test_web import Web, state_of

from ifi_client.protocol.messages import LegacyFrame, StatusFrame
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e

TEAMS = (1111, 2222, 3333)
chromium = test_web.browser  # the headless browser fixture


def team_gateway(tmp_path, zport: int, team: int, *extra: str) -> GatewayProc:
    return GatewayProc(["--simulate", "--team", str(team), "--no-multicast", "--name",
                        f"gw-{team}", "--mode", "client", "--connect", ep(zport), *extra],
                       tmp_path / f"gw-{team}.log")


def cards(browser) -> list[dict]:
    """The overview's cards as drawn, in order."""
    return browser.execute_script("""
        return Array.from(document.querySelectorAll('#cards .card'), (c) => ({
          team: Number(c.dataset.team), state: c.dataset.state,
          main: c.querySelector('.main').textContent, gateway: c.querySelector('.gw').textContent,
          link: c.querySelector('.link').textContent,
          opacity: getComputedStyle(c).opacity}));""")


def test_overview_cards_greying_sorting_click_and_watch_all(tmp_path, chromium) -> None:
    browser = chromium
    zport = free_port()
    router = zenoh.open(router_config(zport))
    gws = {team: team_gateway(tmp_path, zport, team) for team in TEAMS}
    web = Web(zport)
    watch = None
    try:
        with client(zport) as c:
            published: dict[int, list[StatusFrame]] = {t: [] for t in TEAMS}
            c.subscribe("status", callback=lambda f: published[f.team].append(f),
                        history=False)
            wait_for(lambda: len(web.snapshot()["robots"]) == 3, 30, "three robots at ifi-web")
            # More than one robot: the front page is the overview.
            with urllib.request.urlopen(web.url, timeout=10) as resp:
                assert resp.url.endswith("/overview")
            browser.get(web.url)
            wait_for(lambda: len(cards(browser)) == 3
                     and all(x["main"] != "-" for x in cards(browser)), 30, "three cards")
            shown = cards(browser)
            assert [x["team"] for x in shown] == list(TEAMS)  # live ones by team number
            for x in shown:
                assert x["state"] == "live" and x["link"].startswith("connected")
                assert x["gateway"] == f"gw-{x['team']}"
                # A value that was published for that team, not another robot's.
                assert x["main"] in {f"{f.main_battery_volts:.2f} V"
                                     for f in published[x["team"]]}, x
            # The team picker is on the page too.
            picks = browser.find_elements(By.CSS_SELECTOR, "#pick-teams a")
            assert [p.text for p in picks] == [str(t) for t in TEAMS]

            watch = Terminal(["--all", *client_args(zport)], cols=100, rows=24)
            screen = watch.wait_screen(lambda s: all(f"team {t}" in s for t in TEAMS)
                                       and "live" in s, "ifi-watch --all's three robots")
            rows = [plain(line) for line in screen if plain(line).lstrip().startswith("team ")]
            assert len(rows) == 3, screen
            assert all(len(plain(line)) <= 100 for line in screen)

            gws[1111].stop()  # the first robot stops: greyed, and last
            wait_for(lambda: [x["team"] for x in cards(browser)] == [2222, 3333, 1111]
                     and cards(browser)[-1]["state"] == "stale", 10, "the stopped robot last")
            last = cards(browser)[-1]
            assert float(last["opacity"]) < 0.9
            assert all(x["state"] == "live" for x in cards(browser)[:2])
            watch.wait_screen(lambda s: s.index("team 1111") > s.index("team 3333"),
                              "ifi-watch --all sorting the stopped robot last")

            browser.find_element(By.CSS_SELECTOR, '#cards .card[data-team="2222"]').click()
            wait_for(lambda: browser.current_url.endswith("/team/2222"), 10, "team 2222's page")
            wait_for(lambda: state_of(browser) == "live", 20, "team 2222 live")
            wait_for(lambda: browser.find_element(By.ID, "team").text == "team 2222", 10,
                     "the header naming team 2222")
            assert browser.find_element(By.ID, "gw-name").text == "gw-2222"
    finally:
        if watch is not None:
            watch.stop()
        for g in gws.values():
            g.stop()
        web.stop()
        router.close()


def plot_state(browser, field: str) -> dict | None:
    return browser.execute_script(
        "const p = document.querySelector(`.plot[data-field='${arguments[0]}']`);"
        "return p ? {points: Number(p.dataset.points), span: Number(p.dataset.spanMs)} : null;",
        field)


def test_a_page_opened_late_shows_history_at_once(tmp_path, chromium) -> None:
    """Needs the gateway's history (``serve --history-seconds``) and ``Client.history``."""
    browser = chromium
    zport = free_port()
    router = zenoh.open(router_config(zport))
    gw = team_gateway(tmp_path, zport, 4000)
    web = None
    try:
        with client(zport) as c:
            wait_for(lambda: c.latest("status", 4000, timeout=1.0), 30, "the gateway's frames")
            started = time.time()
            wait_for(lambda: time.time() - started > 25, 30, "25 s of data at the gateway")
            got = c.history("legacy", 4000, since=60.0)
            assert got and isinstance(got[0], LegacyFrame)
        web = Web(zport)  # ifi-web itself starts late too: all it shows comes from history
        browser.get(web.url.rstrip("/") + "/team/4000")
        wait_for(lambda: state_of(browser) == "live", 30, "the page going live")
        span = lambda: browser.execute_script(  # noqa: E731
            "return battery.length ? battery[battery.length - 1][0] - battery[0][0] : 0")
        wait_for(lambda: span() > 20_000, 15, "20 s of battery history on the page")
        n = browser.execute_script("return battery.length")
        # Decimated: about two points a second, not one a packet.
        assert n <= span() / 500 + 5, (n, span())
        Select(browser.find_element(By.ID, "plot-field")).select_by_value("legacy/pwm/1")
        browser.find_element(By.ID, "plot-add").click()
        wait_for(lambda: ((plot_state(browser, "legacy/pwm/1") or {}).get("span") or 0) > 20_000,
                 15, "the PWM plot filled from history")
        series = json.loads(urllib.request.urlopen(
            f"http://127.0.0.1:{web.http}/series?team=4000&field=legacy/pwm/1",
            timeout=10).read())
        times = [t for t, _ in series["points"]]
        assert all(b - a >= 500 for a, b in itertools.pairwise(times))
    finally:
        gw.stop()
        if web is not None:
            web.stop()
        router.close()


def replay_state(browser) -> dict:
    return browser.execute_script("""
        const g = currentGateway();
        return g && g.health && g.health.replay ? g.health.replay : null;""")


def test_the_timeline_drives_a_replaying_gateway(tmp_path, chromium) -> None:
    """Needs the gateway's replay control (``serve --replay ... --control``), health's
    ``replay`` and ``Client.control``."""
    browser = chromium
    zport = free_port()
    router = zenoh.open(router_config(zport))
    capture = tmp_path / "long.bin"
    capture.write_bytes(Simulator().stream(4000))
    gw = GatewayProc(["--replay", str(capture), "--control", "--no-multicast", "--name",
                      "replay-gw", "--mode", "client", "--connect", ep(zport)],
                     tmp_path / "gw.log")
    web = Web(zport)
    try:
        browser.get(web.url)
        timeline = lambda: browser.find_element(By.ID, "timeline")  # noqa: E731
        wait_for(lambda: timeline().is_displayed(), 30, "the timeline")
        assert "replay-gw" in timeline().text
        browser.find_element(By.ID, "tl-pause").click()
        wait_for(lambda: (replay_state(browser) or {}).get("state") == "paused", 10, "paused")
        reply = browser.find_element(By.ID, "tl-reply")
        wait_for(lambda: reply.text.startswith("pause:"), 10, "the gateway's reply shown")
        at = replay_state(browser)["position"]
        browser.find_element(By.ID, "tl-step").click()
        wait_for(lambda: replay_state(browser)["position"] == at + 1, 10, "one step")
        Select(browser.find_element(By.ID, "tl-speed-choice")).select_by_visible_text("4")
        wait_for(lambda: replay_state(browser)["speed"] == 4, 10, "speed 4")
        middle = replay_state(browser)["duration_s"] / 2
        browser.execute_script(
            "const s = document.getElementById('tl-slider'); s.value = arguments[0];"
            "s.dispatchEvent(new Event('change'));", middle)
        wait_for(lambda: abs(replay_state(browser)["offset_s"] - middle) < 2, 10,
                 "the seek to the middle")
        browser.find_element(By.ID, "tl-resume").click()
        wait_for(lambda: replay_state(browser)["state"] == "playing", 10, "playing again")
        assert browser.find_element(By.ID, "tl-state").text == "playing"
    finally:
        gw.stop()
        web.stop()
        router.close()
