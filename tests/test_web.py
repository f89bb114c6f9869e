"""ifi-web in a real browser: Debian's chromium, headless, driven through chromedriver, on a
gateway running its simulator. The values the page shows must be values that were published;
the alarm the simulator raises must light up; the stale state must appear when data stops."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from gwutil import ENV, Collector, GatewayProc, client, ep, free_port, wait_for
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

from ifi_client.protocol.messages import LegacyFrame, StatusFrame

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

            volts = {f"{f.main_battery_volts:.2f}" for f in got.frames()
                     if isinstance(f, StatusFrame)}
            for _ in range(5):
                v = shown("main-volts")
                volts |= {f"{f.main_battery_volts:.2f}" for f in got.frames()
                          if isinstance(f, StatusFrame)}
                assert v in volts, (v, sorted(volts)[-5:])
                pwm1 = browser.find_element(By.CSS_SELECTOR, "#pwm-1 .value").text
                assert int(pwm1) in {f.pwm[0] for f in got.frames()
                                     if isinstance(f, LegacyFrame)}
                time.sleep(0.3)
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
