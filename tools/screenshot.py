"""Take a screenshot of the web dashboard on the simulator: docs/dashboard.png by default.

    python tools/screenshot.py [OUT.png] [--wait SECONDS]

Starts a gateway on its simulator and ifi-web on free loopback ports, opens the page in
headless chromium (Debian's chromium and chromium-driver) and saves the picture.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=str(ROOT / "docs" / "dashboard.png"))
    ap.add_argument("--wait", type=float, default=6.5,
                    help="seconds after start (the simulator's battery sags at about 5 s)")
    ap.add_argument("--source", choices=("rc", "oi"), default="rc")
    args = ap.parse_args()
    zport, http = free_port(), free_port()
    gw = subprocess.Popen([sys.executable, "-m", "gateway", "serve", "--simulate", "--source",
                           args.source, "--no-multicast", "--listen",
                           f"tcp/127.0.0.1:{zport}", "--log-level", "warning"], env=ENV)
    time.sleep(1.5)
    web = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.web",
                            "--bind", f"127.0.0.1:{http}",
                            "--mode", "client", "--connect", f"tcp/127.0.0.1:{zport}",
                            "--no-multicast"], env=ENV)
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1280,980"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
    try:
        time.sleep(1.0)
        driver.get(f"http://127.0.0.1:{http}/")
        time.sleep(max(0.0, args.wait - 2.5))
        driver.save_screenshot(args.out)
        print(f"wrote {args.out}")
    finally:
        driver.quit()
        web.terminate()
        gw.terminate()
        web.wait(timeout=10)
        gw.wait(timeout=10)


if __name__ == "__main__":
    main()
