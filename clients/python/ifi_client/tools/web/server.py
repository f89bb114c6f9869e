"""``ifi-web``: a live dashboard any browser on the network can open, fed over Zenoh.

The server subscribes like any other client (frames for one team or all, and every gateway's
health) and pushes updates to each page with server-sent events. A page that cannot keep up
never builds a backlog: each connection holds only the newest message of each kind and sends
what is newest when it can, so a slow browser sees fewer updates, never old ones. The last
minutes of battery readings are kept for the plot, so a page opened late starts with history.
Every asset is served from the package: the page works with no internet access.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from aiohttp import web

from ifi_client.client import Client, TeamFollower, client_for_tool
from ifi_client.client.session import add_tool_arguments
from ifi_client.protocol.messages import Frame, Health, StatusFrame, json_dict
from ifi_client.tools.maparg import add_map_argument, load_map_arg, named_payload, use_maps

STATIC = Path(__file__).with_name("static")
BATTERY_HISTORY_S = 300.0


class Hub:
    """The latest state, and the pages listening to it. Runs on the event loop thread."""

    named_from: Client | None = None  # where named values come from (the team's map)

    def __init__(self) -> None:
        self.latest: dict[str, dict[str, Any]] = {}
        self.battery: collections.deque[tuple[float, float, float]] = collections.deque()
        self.pages: set[Page] = set()
        self.closing = False
        self.follower = TeamFollower()

    def close(self) -> None:
        """Let every open event stream end, so shutdown does not wait on browsers."""
        self.closing = True
        for page in self.pages:
            page.wake.set()

    def publish(self, kind: str, payload: dict[str, Any]) -> None:
        self.latest[kind] = payload
        for page in self.pages:
            page.offer(kind, payload)

    def on_frame(self, msg: Frame) -> None:
        previous = self.follower.team
        if not self.follower.accept(msg.team, time.monotonic()):
            return  # another robot's frames, while the one shown is still talking
        if previous is not None and msg.team != previous:  # the view moves to a new robot
            for kind in ("oi", "legacy", "extended", "status"):
                self.latest.pop(kind, None)
            self.battery.clear()
        key = msg.FRAME
        payload = json_dict(msg)
        payload["server_time_ms"] = time.time() * 1000
        if self.named_from is not None:  # the map's named values, beside the raw fields
            payload["named"] = named_payload(self.named_from, msg)
        if isinstance(msg, StatusFrame):
            now = time.time()
            self.battery.append((now, msg.main_battery_volts, msg.backup_battery_volts))
            while self.battery and now - self.battery[0][0] > BATTERY_HISTORY_S:
                self.battery.popleft()
        self.publish(key, payload)

    def on_health(self, msg: Health) -> None:
        payload = json_dict(msg)
        payload["server_time_ms"] = time.time() * 1000
        self.publish("health:" + msg.name, payload)


class Page:
    """One browser connection: the newest message per kind, sent as soon as possible."""

    def __init__(self) -> None:
        self.pending: dict[str, dict[str, Any]] = {}
        self.wake = asyncio.Event()

    def offer(self, kind: str, payload: dict[str, Any]) -> None:
        self.pending[kind] = payload  # replaces anything not yet sent
        self.wake.set()


async def events(request: web.Request) -> web.StreamResponse:
    hub: Hub = request.app["hub"]
    resp = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                       "Cache-Control": "no-cache"})
    await resp.prepare(request)
    page = Page()
    hub.pages.add(page)
    try:
        snapshot = {"latest": hub.latest,
                    "battery": [[t * 1000, m, b] for t, m, b in hub.battery],
                    "server_time_ms": time.time() * 1000}
        await resp.write(f"event: snapshot\ndata: {json.dumps(snapshot)}\n\n".encode())
        while not hub.closing:
            try:
                await asyncio.wait_for(page.wake.wait(), timeout=10)
            except asyncio.TimeoutError:
                await resp.write(b": keep-alive\n\n")
                continue
            page.wake.clear()
            batch, page.pending = page.pending, {}
            for payload in batch.values():
                await resp.write(f"event: message\ndata: {json.dumps(payload)}\n\n".encode())
    except (ConnectionResetError, asyncio.CancelledError):
        pass
    finally:
        hub.pages.discard(page)
    return resp


async def index(request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC / "index.html")


def make_app(hub: Hub) -> web.Application:
    app = web.Application()
    app["hub"] = hub
    app.router.add_get("/", index)
    app.router.add_get("/events", events)
    app.router.add_static("/static/", STATIC)
    return app


def _bind(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, not {text!r}")
    return host or "127.0.0.1", int(port)


async def serve(args: argparse.Namespace, client: Client) -> None:
    loop = asyncio.get_running_loop()
    hub = Hub()
    hub.named_from = client

    def from_zenoh(handler):
        return lambda msg: loop.call_soon_threadsafe(handler, msg)

    team = args.team
    client.subscribe("*", team=team, callback=from_zenoh(hub.on_frame))
    client.subscribe_health(from_zenoh(hub.on_health))
    runner = web.AppRunner(make_app(hub), handle_signals=False)
    await runner.setup()
    host, port = args.bind
    site = web.TCPSite(runner, host, port, shutdown_timeout=1.0)
    try:
        await site.start()
    except OSError as e:
        await runner.cleanup()
        raise SystemExit(f"ifi-web: error: cannot listen on {host}:{port}: {e.strerror}") from None
    print(f"ifi-web: dashboard on http://{host}:{port}/", file=sys.stderr, flush=True)
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    hub.close()
    await runner.cleanup()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ifi-web", description="live web dashboard for ifi-gateway")
    ap.add_argument("--bind", type=_bind, default=("127.0.0.1", 8080), metavar="HOST:PORT",
                    help="where to serve the page (default 127.0.0.1:8080; 0.0.0.0:8080 for "
                         "the whole network)")
    add_tool_arguments(ap)
    add_map_argument(ap)
    args = ap.parse_args(argv)
    team_map = load_map_arg("ifi-web", args)
    client = client_for_tool("ifi-web", args)
    try:
        use_maps(client, team_map, args.team)
        asyncio.run(serve(args, client))
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    finally:
        client.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
