"""The page and its event stream: the aiohttp application between the hub and the browsers.

``/`` is one robot's page, or, once more than one robot is heard, a redirect to
``/overview``; ``/team/N`` is team N's page. Each page gets a snapshot, then server-sent
events with whatever its ``Page`` holds when it can take more; the gateway table at most every
``GATEWAYS_EVERY_S``, the robots' cards at most every ``ROBOTS_EVERY_S``. ``GET /series`` is
a field's decimated plot series. ``POST /follow`` is the page's choice of a gateway when two
publish for one team; ``POST /control`` a replay command for a gateway (an action: POST with a
JSON body only, which a cross-site form cannot send, behind the same guard and token as
every page; the gateway's answer, or its refusal, is passed back). A stream whose write waits
longer than ``WRITE_TIMEOUT_S`` is reset. Every asset is served from the package: the page
works with no internet access. Every request passes the guard (``guard.Access``) first.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from aiohttp import web

from ifi_client.tools.web.guard import LOOPBACK_NAMES, TOKEN_COOKIE, Access, reset
from ifi_client.tools.web.hub import MAX_NAME, Hub, Page, to_json

STATIC = Path(__file__).with_name("static")
GATEWAYS_EVERY_S = 0.25  # a page gets the gateway table at most this often
ROBOTS_EVERY_S = 0.5  # and the robots' cards
WRITE_TIMEOUT_S = 10.0  # an event stream whose write waits longer than this is closed
KEEPALIVE_S = 10.0


def _event(name: str, data: str) -> bytes:
    return f"event: {name}\ndata: {data}\n\n".encode()


async def events(request: web.Request) -> web.StreamResponse:
    hub: Hub = request.app["hub"]
    loop = asyncio.get_running_loop()
    resp = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                       "Cache-Control": "no-cache"})
    view = request.query.get("view", "")
    team = _team(request.query.get("team", ""))
    if view not in ("", "overview") or (request.query.get("team") and team is None):
        return web.Response(status=400, text="ifi-web: ?view=overview or ?team=N expected\n")
    await resp.prepare(request)
    page = Page(team=team, overview=view == "overview")
    hub.open_page(page)

    async def write(data: bytes) -> None:
        # A browser that stops reading must not hold its buffers, or a connection, forever.
        await asyncio.wait_for(resp.write(data), WRITE_TIMEOUT_S)

    try:
        await write(_event("snapshot", hub.snapshot_json(page)))
        page.gateways_sent = page.robots_sent = loop.time()
        while not hub.closing:
            try:
                await asyncio.wait_for(page.wake.wait(), timeout=KEEPALIVE_S)
            except asyncio.TimeoutError:
                await write(b": keep-alive\n\n")
                continue
            page.wake.clear()
            out = [_event("message", text) for text in page.take().values()]
            if page.gateways_pending:
                wait = page.gateways_sent + GATEWAYS_EVERY_S - loop.time()
                if wait <= 0:
                    page.gateways_pending = False
                    page.gateways_sent = loop.time()
                    out.append(_event("gateways", hub.gateways_json()))
                else:
                    loop.call_later(wait, page.wake.set)
            if page.robots_pending:
                wait = page.robots_sent + ROBOTS_EVERY_S - loop.time()
                if wait <= 0:
                    page.robots_pending = False
                    page.robots_sent = loop.time()
                    out.append(_event("robots", hub.robots_json()))
                else:
                    loop.call_later(wait, page.wake.set)
            if out:
                await write(b"".join(out))
    except (asyncio.TimeoutError, ConnectionError, asyncio.CancelledError, RuntimeError):
        if request.transport is not None:
            reset(request.transport)
    finally:
        hub.close_page(page)
    return resp


def _team(text: str) -> int | None:
    return int(text) if text.isdigit() and len(text) <= 4 and int(text) <= 4095 else None


MAX_FOLLOW_BODY = 1024


async def follow(request: web.Request) -> web.Response:
    """The page's choice of the gateway to follow (``{"gateway": NAME}``): the whole server
    is pinned to it, as ``--gateway NAME`` would."""
    hub: Hub = request.app["hub"]
    if request.content_length is None or request.content_length > MAX_FOLLOW_BODY:
        return web.Response(status=413, text="ifi-web: a short JSON body is expected\n")
    try:
        body = await request.json()
    except ValueError:
        body = None
    name = body.get("gateway") if isinstance(body, dict) else None
    if not isinstance(name, str):
        return web.Response(status=400, text='ifi-web: expected {"gateway": NAME}\n')
    if not hub.pin(name):
        return web.Response(status=404, text="ifi-web: no such live gateway\n")
    return web.Response(status=204)


async def index(request: web.Request) -> web.StreamResponse:
    hub: Hub = request.app["hub"]
    if len(hub.robots) > 1:  # several robots: the front page is the overview
        to = "/overview" + (f"?{request.query_string}" if request.query_string else "")
        return web.Response(status=302, headers={"Location": to})
    return web.FileResponse(STATIC / "index.html")


async def page(request: web.Request) -> web.FileResponse:
    """``/overview`` and ``/team/N``: the same page, which reads its view from the address."""
    if "team" in request.match_info and _team(request.match_info["team"]) is None:
        raise web.HTTPNotFound(text="ifi-web: a team is a number 0-4095\n")
    return web.FileResponse(STATIC / "index.html")


async def series(request: web.Request) -> web.Response:
    """``?team=N&field=KIND/PATH``: the field's decimated series, oldest first."""
    hub: Hub = request.app["hub"]
    team = _team(request.query.get("team", ""))
    path = request.query.get("field", "")
    text = hub.series_json(team, path) if team is not None and len(path) <= 200 else None
    if text is None:
        return web.Response(status=404, text="ifi-web: no such team or field\n")
    return web.Response(text=text, content_type="application/json")


#: Replay commands and what each one's argument must be.
COMMANDS: dict[str, Callable[[Any], bool]] = {
    "pause": lambda a: a is None,
    "resume": lambda a: a is None,
    "step": lambda a: isinstance(a, int) and not isinstance(a, bool) and 1 <= a <= 10_000,
    "seek": lambda a: isinstance(a, (int, float)) and not isinstance(a, bool)
    and math.isfinite(a) and a >= 0,
    "speed": lambda a: isinstance(a, (int, float)) and not isinstance(a, bool)
    and math.isfinite(a) and 0 < a <= 100,
}


async def control(request: web.Request) -> web.Response:
    """``{"gateway": NAME, "command": C, "arg": X}``: a replay command sent to a gateway the
    table knows (``Client.control``); its reply as JSON, or why it was refused."""
    hub: Hub = request.app["hub"]
    send = hub.control
    if request.content_type != "application/json":
        return _said(415, "a JSON body is expected")
    if request.content_length is None or request.content_length > MAX_FOLLOW_BODY:
        return _said(413, "a short JSON body is expected")
    try:
        body = await request.json()
    except ValueError:
        body = None
    if not isinstance(body, dict):
        return _said(400, 'expected {"gateway": NAME, "command": C, "arg": X}')
    name, command, arg = body.get("gateway"), body.get("command"), body.get("arg")
    check = COMMANDS.get(command) if isinstance(command, str) else None
    if check is None or not check(arg):
        return _said(400, "the command is pause, resume, step N (1-10000), seek T (seconds) "
                          "or speed X (above 0, at most 100)")
    if not isinstance(name, str) or len(name) > MAX_NAME or name not in hub.gateways:
        return _said(404, "no such gateway")
    if send is None:
        return _said(503, "not connected yet")
    loop = asyncio.get_running_loop()
    try:
        reply = await loop.run_in_executor(None, send, name, command, arg)
    except Exception as e:  # the gateway refused, or cannot be reached: the page says why
        return _said(409, f"{type(e).__name__}: {e}"[:300])
    answer = dataclasses.asdict(reply) if dataclasses.is_dataclass(reply) and not isinstance(
        reply, type) else {"reply": str(reply)}
    text = to_json({"ok": True, "reply": answer}) or to_json({"ok": True, "reply": None})
    return web.Response(text=text, content_type="application/json")


def _said(status: int, why: str) -> web.Response:
    return web.Response(status=status, text=to_json({"ok": False, "error": why}),
                        content_type="application/json")


def make_app(hub: Hub, access: Access | None = None) -> web.Application:
    access = access or Access(frozenset(LOOPBACK_NAMES))

    @web.middleware
    async def guard(request: web.Request, handler: Callable[..., Any]) -> web.StreamResponse:
        refused = access.refusal(request)
        if refused is not None:
            return refused
        resp = await handler(request)
        if access.token is not None and request.query.get("token"):
            resp.set_cookie(TOKEN_COOKIE, access.token, httponly=True, samesite="Strict")
        return resp

    app = web.Application(middlewares=[guard])
    app["hub"] = hub
    app.router.add_get("/", index)
    app.router.add_get("/overview", page)
    app.router.add_get("/team/{team}", page)
    app.router.add_get("/series", series)
    app.router.add_post("/control", control)
    app.router.add_get("/events", events)
    app.router.add_post("/follow", follow)
    app.router.add_static("/static/", STATIC)
    return app
