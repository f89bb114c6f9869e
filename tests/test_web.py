"""ifi-web in a real browser: Debian's chromium, headless, driven through chromedriver, on a
gateway running its simulator. The values the page shows must be values that were published;
the alarm the simulator raises must light up; the stale state must appear when data stops."""

from __future__ import annotations

import http.client
import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh
from conftest import ROOT, load_vectors
from gwutil import (
    ENV,
    Collector,
    GatewayProc,
    client,
    ep,
    free_port,
    router_config,
    wait_for,
    zenoh_session,
)
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

from ifi_client.protocol.messages import LegacyFrame, StatusFrame
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e  # real processes or Zenoh sessions

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[webdriver.Chrome]:
    assert Path(CHROMIUM).exists(), "Debian's chromium is needed (apt-get install chromium)"
    assert Path(CHROMEDRIVER).exists(), "chromedriver is needed (apt-get install chromium-driver)"
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1280,1000",
                 f"--user-data-dir={tmp_path / 'chromium'}"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        yield driver
    finally:
        driver.quit()


def test_dashboard_shows_published_values_alarms_and_stale(tmp_path, browser) -> None:
    zport, http = free_port(), free_port()
    gw = GatewayProc(["--simulate", "--no-multicast", "--name", "web-gw", "--listen", ep(zport)],
                     tmp_path / "gw.log")
    web = None
    try:
        with client(zport) as c:
            got = Collector()
            c.subscribe("*", callback=got, history=False)
            web = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.web", "--bind",
                                    f"127.0.0.1:{http}", "--mode", "client", "--connect",
                                    ep(zport), "--no-multicast"], env=ENV,
                                   stderr=subprocess.PIPE, text=True)
            assert web.stderr is not None and "dashboard on" in web.stderr.readline()
            page = f"http://127.0.0.1:{http}/"
            html = urllib.request.urlopen(page, timeout=10).read().decode()
            assert "/static/app.js" in html and "http" not in html.replace(
                "http-equiv", "")  # every asset local: no CDN
            browser.get(page)
            state = lambda: browser.find_element(By.ID, "state").get_attribute("data-state")  # noqa: E731
            wait_for(lambda: state() == "live", timeout=20, what="the page going live")

            def shown(elem_id: str) -> str:
                return browser.find_element(By.ID, elem_id).text

            def recent(kind: type, n: int = 6) -> list:
                return [f for f in got.frames() if isinstance(f, kind)][-n:]

            for _ in range(5):
                # What the page shows now must be what was published just now: one of the
                # last few messages of its kind (~0.5 s at the simulator's rate) around the
                # moment it was read, not any value the run ever published.
                before_s, before_l = recent(StatusFrame), recent(LegacyFrame)
                v = shown("main-volts")
                pwm1 = browser.find_element(By.CSS_SELECTOR, "#pwm-1 .value").text
                now_s = before_s + recent(StatusFrame)
                now_l = before_l + recent(LegacyFrame)
                assert v in {f"{f.main_battery_volts:.2f}" for f in now_s}, (v, now_s[-1:])
                assert int(pwm1) in {f.pwm[0] for f in now_l}, (pwm1, now_l[-1:])
                time.sleep(0.3)  # five moments spread over the run
            wait_for(lambda: shown("gw-name") == "web-gw", what="the link panel")
            assert shown("gw-mode") == "rc"
            # The simulator sags the battery below 11 V about 5 s after it starts.
            wait_for(lambda: "active" in (browser.find_element(By.ID, "alarm-low_main_battery")
                                          .get_attribute("class") or ""),
                     timeout=40, what="the low-battery alarm")
            assert any(f.aux_flags.low_main_battery for f in got.frames()
                       if isinstance(f, StatusFrame))
            assert browser.find_element(By.ID, "alarm-low_main_battery").is_displayed()
            browser.save_screenshot(str(tmp_path / "dashboard.png"))
            gw.stop()
            wait_for(lambda: state() == "stale", timeout=10, what="the stale state")
            assert "STALE" in shown("state")
    finally:
        gw.stop()
        if web is not None:
            web.terminate()
            web.wait(timeout=10)


# -- a page opened late must tell the truth --------------------------------------------------

class Web:
    """ifi-web as a subprocess in client mode, started once its dashboard line is printed."""

    def __init__(self, zport: int, *extra: str) -> None:
        self.http = free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ifi_client.tools.web", "--bind", f"127.0.0.1:{self.http}",
             "--mode", "client", "--connect", ep(zport), "--no-multicast", *extra],
            env=ENV, stderr=subprocess.PIPE, text=True)
        assert self.proc.stderr is not None
        deadline = time.monotonic() + 30
        self.lines = []
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            self.lines.append(line)
            if not line or "dashboard on" in line:
                break
        assert "dashboard on" in self.lines[-1], self.lines
        self.url = f"http://127.0.0.1:{self.http}/"

    def snapshot(self) -> dict:
        """The first event of a new event stream, parsed as strict JSON."""
        return json.loads(read_events(self.http, 1)[0][1], parse_constant=_no_constant)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


def _no_constant(name: str) -> None:
    raise AssertionError(f"{name} in JSON")


def read_events(port: int, n: int, timeout: float = 20.0,
                headers: dict[str, str] | None = None) -> list[tuple[str, str]]:
    """The first ``n`` server-sent events of /events: (event name, data)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    conn.request("GET", "/events", headers=headers or {})
    resp = conn.getresponse()
    assert resp.status == 200, resp.status
    out: list[tuple[str, str]] = []
    name = data = ""
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        line = resp.fp.readline().decode()
        if not line:
            break
        line = line.rstrip("\n")
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: "):
            data = line[6:]
        elif line == "" and name:
            out.append((name, data))
            name = data = ""
    conn.close()
    return out


def state_of(browser: webdriver.Chrome) -> str:
    return browser.find_element(By.ID, "state").get_attribute("data-state") or ""


def text_of(browser: webdriver.Chrome, elem_id: str) -> str:
    return browser.find_element(By.ID, elem_id).text


def test_a_page_opened_after_the_gateway_died_shows_stale_at_once(tmp_path, browser) -> None:
    zport = free_port()
    router = zenoh.open(router_config(zport))
    gw = GatewayProc(["--simulate", "--no-multicast", "--name", "dead-gw", "--mode", "client",
                      "--connect", ep(zport)], tmp_path / "gw.log")
    web = Web(zport)
    try:
        wait_for(lambda: web.snapshot()["latest"].get("status"), 30, "frames at ifi-web")
        gw.stop()
        wait_for(lambda: not any(g["alive"] for g in web.snapshot()["gateways"]), 30,
                 "ifi-web seeing the gateway's liveliness go")
        snap = web.snapshot()
        age_ms = snap["server_time_ms"] - snap["latest"]["status"]["server_time_ms"]
        if age_ms < 2500:
            wait_for(lambda: (lambda s: s["server_time_ms"]
                              - s["latest"]["status"]["server_time_ms"] > 2500)(web.snapshot()),
                     10, "the last frame to be older than the stale limit")
        browser.get(web.url)
        # Stale from the first look, with its age: never "waiting", never "live".
        wait_for(lambda: state_of(browser) != "waiting" or None, 5, "the first render")
        assert state_of(browser) == "stale"
        assert "STALE" in text_of(browser, "state")
        age = text_of(browser, "age")
        assert age.endswith("s ago") and float(age.split()[0]) > 1.5, age
        assert browser.find_element(By.TAG_NAME, "body").get_attribute("data-state") == "stale"
        assert text_of(browser, "main-volts") != "-"  # the last values, shown as old
        wait_for(lambda: text_of(browser, "gw-name") == "dead-gw", 5, "the link panel")
        assert text_of(browser, "gw-link").startswith("gone")
        health_age = text_of(browser, "gw-health-age")
        assert float(health_age.split()[0]) > 1.5, health_age
        assert browser.find_element(By.ID, "link").get_attribute("data-state") == "stale"
        # The gateway comes back: its liveliness makes it connected again, data live.
        gw = GatewayProc(["--simulate", "--no-multicast", "--name", "dead-gw", "--mode",
                          "client", "--connect", ep(zport)], tmp_path / "gw2.log")
        wait_for(lambda: text_of(browser, "gw-link") == "connected", 30, "connected again")
        wait_for(lambda: state_of(browser) == "live", 30, "live again")
    finally:
        gw.stop()
        web.stop()
        router.close()


def test_a_page_opened_after_the_source_stopped_shows_stale_with_gateway_up(
        tmp_path, browser) -> None:
    zport = free_port()
    router = zenoh.open(router_config(zport))
    capture = tmp_path / "short.bin"
    capture.write_bytes(Simulator().stream(120))
    web = Web(zport)
    gw = GatewayProc(["--replay", str(capture), "--speed", "4", "--no-multicast", "--name",
                      "replay-gw", "--mode", "client", "--connect", ep(zport)],
                     tmp_path / "gw.log")
    try:
        def finished() -> bool:
            snap = web.snapshot()
            gws = [g for g in snap["gateways"] if g["name"] == "replay-gw" and g["health"]]
            return bool(gws and gws[0]["alive"] and gws[0]["health"]["source_state"]
                        == "finished" and snap["server_time_ms"]
                        - snap["latest"]["status"]["server_time_ms"] > 2500)

        wait_for(finished, 40, "the replay to finish and its last frame to age")
        browser.get(web.url)
        wait_for(lambda: state_of(browser) != "waiting" or None, 5, "the first render")
        assert state_of(browser) == "stale"
        assert float(text_of(browser, "age").split()[0]) > 1.5
        wait_for(lambda: text_of(browser, "gw-name") == "replay-gw", 5, "the link panel")
        assert text_of(browser, "gw-link") == "connected"
        assert text_of(browser, "gw-source-state").startswith("finished")
        assert float(text_of(browser, "gw-health-age").split()[0]) < 3.0  # health goes on
    finally:
        gw.stop()
        web.stop()
        router.close()


# -- what a user sees -------------------------------------------------------------------------

TRACE_COLOURS = ((61, 139, 253), (245, 197, 24))


def test_oi_view_unplugged_ports_and_dots_inside_their_squares(tmp_path, browser) -> None:
    zport = free_port()
    gw = GatewayProc(["--simulate", "--source", "oi", "--no-multicast", "--name", "oi-gw",
                      "--listen", ep(zport)], tmp_path / "gw.log")
    web = None
    try:
        web = Web(zport)
        browser.get(web.url)
        wait_for(lambda: state_of(browser) == "live", 30, "the page going live")

        def port_class(n: int) -> str:
            return browser.find_element(By.ID, f"port-{n}").get_attribute("class") or ""

        # The simulator's ports 3 and 4 have nothing plugged in: 255 on every axis.
        wait_for(lambda: "unplugged" in port_class(3), 10, "port 3 shown unplugged")
        assert "unplugged" in port_class(4)
        assert "unplugged" not in port_class(1) and "unplugged" not in port_class(2)
        for n in (3, 4):
            port = browser.find_element(By.ID, f"port-{n}")
            assert "unplugged" in port.text
            assert not port.find_element(By.CSS_SELECTOR, ".dot").is_displayed()
        gw.stop()  # no more frames: what is drawn next is only what the test gives
        wait_for(lambda: state_of(browser) == "stale", 10, "stale")
        for x, y in ((0, 0), (254, 254), (0, 254), (254, 0), (127, 127)):
            frame = json.loads(browser.execute_script("return JSON.stringify(latest.oi)"))
            frame["ports"][0].update(x=x, y=y, wheel=127, aux=127)
            browser.execute_script("accept(arguments[0]); render();", frame)
            pad = browser.find_element(By.CSS_SELECTOR, "#port-1 .pad").rect
            dot = browser.find_element(By.CSS_SELECTOR, "#port-1 .dot").rect
            assert pad["x"] <= dot["x"] and dot["x"] + dot["width"] <= pad["x"] + pad["width"]
            assert pad["y"] <= dot["y"] and dot["y"] + dot["height"] <= pad["y"] + pad["height"]
            if (x, y) == (0, 254):  # x 0 is left, y 254 is up
                assert dot["x"] - pad["x"] < 2 and dot["y"] - pad["y"] < 2
    finally:
        gw.stop()
        if web is not None:
            web.stop()


def test_battery_plot_has_a_legend_a_time_axis_and_stays_off_its_labels(
        tmp_path, browser) -> None:
    zport = free_port()
    gw = GatewayProc(["--simulate", "--no-multicast", "--name", "plot-gw", "--listen",
                      ep(zport)], tmp_path / "gw.log")
    web = None
    try:
        web = Web(zport)
        browser.get(web.url)
        wait_for(lambda: state_of(browser) == "live", 30, "the page going live")
        legend = text_of(browser, "plot-legend")
        assert "main" in legend and "backup" in legend
        gw.stop()
        wait_for(lambda: state_of(browser) == "stale", 10, "stale")
        # Readings across the whole window and beyond the scale, as a long run would have.
        margins = browser.execute_script("""
            battery.length = 0;
            const now = serverNow();
            for (let i = 0; i <= 400; i++)
              battery.push([now - 310000 + i * 775, i % 2 ? 3 : 17, i % 3 ? 5 : 16]);
            drawPlot();
            const c = document.getElementById("battery-plot"), g = c.getContext("2d");
            const strip = (x, y, w, h) => Array.from(g.getImageData(x, y, w, h).data);
            return {left: strip(0, 0, PLOT.left, c.height),
                    bottom: strip(0, c.height - PLOT.bottom, c.width, PLOT.bottom),
                    top: strip(0, 0, c.width, PLOT.top),
                    inside: strip(PLOT.left + 2, PLOT.top + 2, 100, 100)};
        """)

        def trace_pixels(data: list[int]) -> int:
            n = 0
            for i in range(0, len(data), 4):
                r, g, b, a = data[i:i + 4]
                if a > 60 and any(abs(r - R) + abs(g - G) + abs(b - B) < 90
                                  for R, G, B in TRACE_COLOURS):
                    n += 1
            return n

        assert trace_pixels(margins["inside"]) > 0  # the trace is drawn
        for where in ("left", "bottom", "top"):
            assert trace_pixels(margins[where]) == 0, where
        bottom = margins["bottom"]
        assert sum(1 for i in range(3, len(bottom), 4) if bottom[i] > 100) > 50  # time labels
    finally:
        gw.stop()
        if web is not None:
            web.stop()


def test_screenshot_waits_for_the_alarm_it_promises(tmp_path) -> None:
    out = tmp_path / "shot.png"
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "screenshot.py"), str(out)],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr
    assert "showing the low-battery alarm" in p.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "screenshot.py"),
                        str(tmp_path / "early.png"), "--timeout", "0.5"],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 1
    assert "the low-battery alarm did not appear" in p.stderr


# -- hostile messages and hostile connections --------------------------------------------------

def health_map(name: str, **changes: object) -> dict:
    case = load_vectors("health")[0]
    d = msgpack.unpackb(bytes.fromhex(case["msgpack"]), raw=False)
    d.update(name=name, time_ns=time.time_ns(), **changes)
    return d


@pytest.fixture
def served(tmp_path):
    """A gateway on its simulator behind a router, and ifi-web on it."""
    zport = free_port()
    router = zenoh.open(router_config(zport))
    gw = GatewayProc(["--simulate", "--no-multicast", "--name", "real-gw", "--mode", "client",
                      "--connect", ep(zport)], tmp_path / "gw.log")
    web = Web(zport)
    try:
        wait_for(lambda: web.snapshot()["latest"].get("status"), 30, "frames at ifi-web")
        yield zport, web
    finally:
        gw.stop()
        web.stop()
        router.close()


def test_bad_health_messages_are_contained_and_json_never_carries_nan(served) -> None:
    zport, web = served
    with zenoh_session(zport) as evil:
        bad = [health_map("bytes-gw", extra={"zenoh_state": b"\x00\xff", "x": b"\x01"}),
               health_map("nan-gw", uptime_s=float("nan"),
                          rates_hz={"oi": float("inf"), "legacy": float("nan")}),
               health_map("big-gw", source="x" * 200_000)]
        for _ in range(5):
            for d in bad:
                evil.put(f"ifi/gateway/{d['name']}/health", msgpack.packb(d))
        # Every page still gets strict JSON, the real gateway and live frames.
        for _ in range(3):
            snap = web.snapshot()  # parse_constant refuses NaN and Infinity
            names = {g["name"] for g in snap["gateways"]}
            assert "real-gw" in names
            assert not names & {"bytes-gw", "nan-gw", "big-gw"}
        events = read_events(web.http, 40)
        assert sum(1 for name, _ in events if name == "message") >= 10
        for _, data in events:
            json.loads(data, parse_constant=_no_constant)


def test_gateway_table_is_capped_and_the_live_gateway_kept(served) -> None:
    zport, web = served
    with zenoh_session(zport) as evil:
        d = health_map("x")
        for i in range(50_000):  # invented gateway names, one health each
            d["name"] = f"fake{i}"
            evil.put(f"ifi/gateway/fake{i}/health", msgpack.packb(d))
        d["name"] = "fakelast"

        def arrived() -> bool:  # a put may be dropped under load: repeat the last one
            evil.put("ifi/gateway/fakelast/health", msgpack.packb(d))
            return any(g["name"] == "fakelast" for g in web.snapshot()["gateways"])

        wait_for(arrived, 60, "the flood to reach ifi-web")
    events = read_events(web.http, 1)
    snap = json.loads(events[0][1])
    assert len(snap["gateways"]) <= 16
    assert len(events[0][1]) < 200_000  # a new page is not sent megabytes
    assert "real-gw" in {g["name"] for g in snap["gateways"]}  # alive: never evicted


def _half_open(port: int, n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):  # bounded: n connections, each with half a request header
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        socks.append(s)
    return socks


def test_half_open_connections_do_not_deny_service(served) -> None:
    _, web = served
    socks = _half_open(web.http, 1100)
    try:
        # A real browser still gets the page while all of them are open on our side.
        body = urllib.request.urlopen(web.url, timeout=15).read()
        assert b"/static/app.js" in body
        assert read_events(web.http, 1)[0][0] == "snapshot"
        # The oldest were closed to make room, the rest time out on their header.
        closed = 0
        for s in socks[:20] + socks[-20:]:
            s.settimeout(30)
            try:
                closed += s.recv(1024) == b""
            except (ConnectionResetError, TimeoutError):
                closed += 1
        assert closed == 40
    finally:
        for s in socks:
            s.close()


def test_an_event_stream_that_does_not_drain_is_closed(served) -> None:
    zport, web = served
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", web.http))
    s.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    try:
        with zenoh_session(zport) as evil:  # health at a high rate fills the stream faster
            d = health_map("filler", source="y" * 8000)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                if s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) or _peer_closed(s):
                    break
                evil.put("ifi/gateway/filler/health", msgpack.packb(d))
                time.sleep(0.01)
            else:
                raise AssertionError("a stream nobody reads was never closed")
    finally:
        s.close()


def _peer_closed(s: socket.socket) -> bool:
    """Whether the server reset or closed the connection, without reading its data."""
    import select

    _, _, broken = select.select([], [], [s], 0)
    if broken:
        return True
    try:
        s.send(b"")  # a reset connection raises here
    except OSError:
        return True
    return False


def get(port: int, path: str = "/", headers: dict[str, str] | None = None
        ) -> tuple[int, str, dict[str, str]]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path, headers=headers or {})
    resp = conn.getresponse()
    body = resp.read().decode(errors="replace") if path != "/events" else ""
    out = resp.status, body, dict(resp.getheaders())
    conn.close()
    return out


def test_host_and_origin_are_checked(served) -> None:
    _, web = served
    here = f"127.0.0.1:{web.http}"
    assert get(web.http, headers={"Host": here})[0] == 200
    assert get(web.http, headers={"Host": f"localhost:{web.http}"})[0] == 200
    status, body, _ = get(web.http, headers={"Host": "evil.example"})  # DNS rebinding
    assert status == 403 and "--allow-host evil.example" in body
    status, _, _ = get(web.http, "/events", headers={"Host": here,
                                                     "Origin": "http://evil.example"})
    assert status == 403
    assert get(web.http, "/events", headers={"Host": here, "Origin": f"http://{here}"})[0] == 200


def test_allow_host_and_access_token(tmp_path) -> None:
    zport = free_port()
    router = zenoh.open(router_config(zport))
    web = Web(zport, "--allow-host", "pit-laptop.local", "--token", "s3cret-pit-token")
    try:
        assert "?token=s3cret-pit-token" in web.lines[-1]
        host = {"Host": f"pit-laptop.local:{web.http}"}
        status, body, _ = get(web.http, headers=host)
        assert status == 401 and "token" in body
        assert get(web.http, "/?token=wrong-token", headers=host)[0] == 401
        status, _, headers = get(web.http, "/?token=s3cret-pit-token", headers=host)
        assert status == 200
        cookie = headers["Set-Cookie"].split(";")[0]
        assert "HttpOnly" in headers["Set-Cookie"]
        assert get(web.http, "/static/app.js", headers={**host, "Cookie": cookie})[0] == 200
        assert get(web.http, "/events", headers={**host, "Cookie": cookie})[0] == 200
        assert get(web.http, "/static/app.js", headers=host)[0] == 401
        assert get(web.http, headers={"Host": "other.local"})[0] == 403
    finally:
        web.stop()
        router.close()


def test_ifi_web_started_after_the_source_stopped_shows_cached_frames_stale(
        tmp_path, browser) -> None:
    zport = free_port()
    router = zenoh.open(router_config(zport))
    capture = tmp_path / "short.bin"
    capture.write_bytes(Simulator().stream(60))
    gw = GatewayProc(["--replay", str(capture), "--speed", "4", "--no-multicast", "--name",
                      "cache-gw", "--mode", "client", "--connect", ep(zport)],
                     tmp_path / "gw.log")
    web = None
    try:
        with client(zport) as c:
            done = wait_for(lambda: (lambda h: h if h and h.source_state == "finished"
                                     else None)(c.health("cache-gw", timeout=1.0)),
                            40, "the replay to finish")
            last = c.latest("status", 1234)
            assert last is not None
        ended = last.rx_time_ns / 1e9
        wait_for(lambda: time.time() - ended > 4, 10, "the last frame to be 4 s old")
        assert done.source_state == "finished"
        web = Web(zport)  # joins late: the gateway's cache hands it the last frames
        wait_for(lambda: web.snapshot()["latest"].get("status"), 20, "the cached frames")
        browser.get(web.url)
        wait_for(lambda: state_of(browser) != "waiting" or None, 5, "the first render")
        assert state_of(browser) == "stale"
        assert float(text_of(browser, "age").split()[0]) > 3.0
    finally:
        gw.stop()
        if web is not None:
            web.stop()
        router.close()


# -- two gateways for one team -----------------------------------------------------------------

def test_two_gateways_for_one_team_show_a_banner_and_the_choice_of_one(tmp_path, browser) -> None:
    zport = free_port()
    router = zenoh.open(router_config(zport))
    gws = [GatewayProc(["--simulate", "--no-multicast", "--name", name, "--mode", "client",
                        "--connect", ep(zport)], tmp_path / f"{name}.log")
           for name in ("pit-a", "pit-b")]
    web = Web(zport)
    try:
        browser.get(web.url)
        banner = lambda: browser.find_element(By.ID, "conflict")  # noqa: E731
        wait_for(lambda: banner().is_displayed() and "pit-b" in banner().text
                 and "pit-a" in banner().text, 30, "the banner naming both gateways")
        assert "2 Zenoh sessions publish for team 1234" in banner().text
        buttons = {b.text: b for b in banner().find_elements(By.TAG_NAME, "button")}
        assert set(buttons) == {"pit-a", "pit-b"}
        buttons["pit-a"].click()  # follow one: the server is pinned to it
        wait_for(lambda: "following gateway pit-a only" in banner().text
                 and "ignored" in banner().text, 30, "the pin and what it ignores")
        assert banner().get_attribute("data-state") == "pinned"
        assert not banner().find_elements(By.TAG_NAME, "button")
        wait_for(lambda: state_of(browser) == "live", 20, "live from pit-a")
        wait_for(lambda: text_of(browser, "gw-name") == "pit-a", 10, "the link panel")
    finally:
        for g in gws:
            g.stop()
        web.stop()
        router.close()


def test_network_text_loses_format_and_separator_characters_on_the_page(served, browser
                                                                         ) -> None:
    zport, web = served
    evil = "evil\u202esim\u2028x\u200by\u2066z\x1b[2J"
    with zenoh_session(zport) as s:
        browser.get(web.url)
        wait_for(lambda: state_of(browser) == "live", 30, "the page going live")

        def arrived() -> str | None:
            s.put("ifi/gateway/evil-gw/health", msgpack.packb(health_map(
                "evil-gw", source=evil)))
            return browser.execute_script(
                "const g = gateways.find((g) => g.name === 'evil-gw' && g.health);"
                "if (!g) return null;"
                "text('gw-source', g.health.source);"  # as renderLink draws every field
                "return document.getElementById('gw-source').textContent;")

        drawn = wait_for(arrived, 30, "the forged health at the page")
    assert drawn == "evilsimxyz[2J"
