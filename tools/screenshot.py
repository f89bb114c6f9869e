"""Take a screenshot of the web dashboard on the simulator: docs/dashboard.png by default.

    python tools/screenshot.py [OUT.png] [--source rc|oi] [--view dashboard|overview|timeline]
                               [--timeout SECONDS]

Starts gateways and ifi-web on free loopback ports, opens the page in headless chromium
(Debian's chromium and chromium-driver) and saves the picture once what the README's caption
promises is on screen:

* ``dashboard`` (one gateway on its simulator): in RC mode the low-battery alarm the simulator
  raises about 5 s after it starts, in OI mode the joystick view;
* ``overview`` (three gateways of three teams behind one router, one stopped once all three
  are live): three cards, the stopped robot greyed and last (docs/overview.png);
* ``timeline`` (a gateway replaying a simulated recording, with ``--control``): the timeline,
  paused from the page (docs/timeline.png).

If it does not appear within ``--timeout`` seconds, the picture is still saved but the tool
says so and exits 1.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from selenium import webdriver
from selenium.common.exceptions import StaleElementReferenceException, WebDriverException
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

# What the caption promises, per source: a CSS selector that must be displayed.
PROMISE = {"rc": ("#alarm-low_main_battery.active", "the low-battery alarm"),
           "oi": ("#oi-view:not([hidden]) #port-1 .dot", "the joystick view")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_line(proc: subprocess.Popen, needle: str, timeout: float) -> bool:
    """Read the process's stderr until a line holds ``needle`` (or it ends, or time is up)."""
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            return False
        if needle in line:
            return True
    return False


def shown(driver: webdriver.Chrome, selector: str, bright: bool) -> bool:
    """Whether ``selector`` is displayed now (and, ``bright``, in the bright half of its
    blink). The element may come and go between two calls: only ``find_elements``, which
    returns nothing rather than raising, looks for it."""
    for e in driver.find_elements(By.CSS_SELECTOR, selector):
        try:
            if e.is_displayed() and (not bright or driver.execute_script(
                    "return getComputedStyle(arguments[0]).opacity === '1'", e)):
                return True
        except StaleElementReferenceException:  # gone since it was found
            continue
    return False


OVERVIEW_TEAMS = (254, 1114, 2056)
#: The three robots live, then the last one stopped: greyed, sorted last.
OVERVIEW_LIVE = "#cards .card[data-state=live] ~ .card[data-state=live] ~ .card[data-state=live]"
OVERVIEW_STOPPED = ("#cards .card[data-state=live] ~ .card[data-state=live] ~ "
                    f".card[data-state=stale][data-team='{OVERVIEW_TEAMS[-1]}']")
TIMELINE_PAUSED = "#timeline:not([hidden]) #tl-state[data-state=paused]"
SIZES = {"dashboard": "1280,980", "overview": "1100,400", "timeline": "1280,980"}


def gateway(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--no-multicast", *args],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


def wait_shown(driver: webdriver.Chrome, selector: str, until: float,
               bright: bool = False) -> bool:
    while time.monotonic() < until:
        if shown(driver, selector, bright):
            return True
        time.sleep(0.05)
    return False


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?")
    ap.add_argument("--source", choices=("rc", "oi"), default="rc")
    ap.add_argument("--view", choices=("dashboard", "overview", "timeline"),
                    default="dashboard")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="seconds to wait for what the picture must show (default 30)")
    args = ap.parse_args()
    args.out = args.out or str(ROOT / "docs" / {"dashboard": "dashboard.png",
                                                "overview": "overview.png",
                                                "timeline": "timeline.png"}[args.view])
    zport, http = free_port(), free_port()
    here = f"tcp/127.0.0.1:{zport}"
    tmp = tempfile.TemporaryDirectory()
    gws: list[subprocess.Popen] = []
    if args.view == "dashboard":
        gws.append(gateway(["--simulate", "--source", args.source, "--listen", here]))
    elif args.view == "overview":  # the first listens, the others connect to it
        gws.append(gateway(["--simulate", "--team", str(OVERVIEW_TEAMS[0]), "--name",
                            "pit-a", "--listen", here]))
        for team, name in zip(OVERVIEW_TEAMS[1:], ("pit-b", "pit-c")):
            gws.append(gateway(["--simulate", "--team", str(team), "--name", name,
                                "--mode", "client", "--connect", here]))
    else:
        from ifi_client.simulator import Simulator

        recording = Path(tmp.name) / "practice.bin"
        recording.write_bytes(Simulator().stream(6000))
        gws.append(gateway(["--replay", str(recording), "--control", "--name", "replay",
                            "--listen", here]))
    web = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.web",
                            "--bind", f"127.0.0.1:{http}",
                            "--mode", "client", "--connect", here,
                            "--no-multicast"], env=ENV, stderr=subprocess.PIPE, text=True)
    driver = None
    try:
        if not all(wait_line(gw, "gateway ", 30) for gw in gws) or not wait_line(
                web, "dashboard on", 30):
            print("screenshot: the gateway or ifi-web did not start", file=sys.stderr)
            return 1
        opts = webdriver.ChromeOptions()
        opts.binary_location = "/usr/bin/chromium"
        for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                     "--no-first-run", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync",
                     f"--window-size={SIZES[args.view]}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
        deadline = time.monotonic() + args.timeout
        if args.view == "overview":
            what = "three robots with their alarms, the stopped one greyed and last"
            driver.get(f"http://127.0.0.1:{http}/overview")
            # Live, with the low-battery alarm the simulators raise after about 5 s.
            ok = wait_shown(driver, OVERVIEW_LIVE, deadline) and wait_shown(
                driver, "#cards .card[data-state=live] .chip", deadline)
            if ok:
                gws[-1].terminate()
                ok = wait_shown(driver, OVERVIEW_STOPPED, deadline)
        elif args.view == "timeline":
            what = "the replay timeline, paused"
            driver.get(f"http://127.0.0.1:{http}/")
            ok = wait_shown(driver, "#timeline:not([hidden]) #tl-pause", deadline)
            if ok:
                time.sleep(3)  # some of the replay played, so the slider is along the line
                driver.find_element(By.ID, "tl-pause").click()
                ok = wait_shown(driver, TIMELINE_PAUSED, deadline)
        else:
            selector, what = PROMISE[args.source]
            driver.get(f"http://127.0.0.1:{http}/")
            # The alarm blinks, and may go off again before it is caught: wait until it is
            # on and bright in the same look.
            ok = wait_shown(driver, selector, deadline, bright=args.source == "rc")
        driver.save_screenshot(args.out)
        if not ok:
            print(f"screenshot: {what} did not appear within {args.timeout:.0f} s; wrote "
                  f"{args.out} anyway", file=sys.stderr)
            return 1
        print(f"wrote {args.out} (showing {what})")
        return 0
    except WebDriverException as e:  # the browser itself failed: one line, not its stack
        print(f"screenshot: the browser failed: {e.msg or type(e).__name__}", file=sys.stderr)
        return 1
    finally:
        if driver is not None:
            driver.quit()
        for p in (web, *gws):
            p.terminate()
        for p in (web, *gws):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
