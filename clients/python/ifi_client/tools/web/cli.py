"""``ifi-web``: a live dashboard any browser on the network can open, fed over Zenoh.

The command line and the process: it serves the page at once (``app``, behind ``guard``),
opens the Zenoh session on a worker thread (a client waits for its router while the page
says so), then subscribes like any other client (frames for one team or all, every
gateway's health and liveliness) and hands each message to the ``hub`` on the event loop,
which turns it into what the pages are told.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

import zenoh
from aiohttp import web

from ifi_client.client import Client, ConnectError, SessionConfigError, SessionOptions
from ifi_client.client.session import add_tool_arguments
from ifi_client.protocol import keys
from ifi_client.protocol.keys import GatewayKey
from ifi_client.tools.args import OneLineParser, UsageError, run
from ifi_client.tools.connect import pin_from_args
from ifi_client.tools.maparg import add_map_argument, load_map_arg, use_maps
from ifi_client.tools.web.app import make_app
from ifi_client.tools.web.guard import (
    IDLE_TIMEOUT_S,
    Connections,
    GuardedConnection,
    access_for,
    hostname,
    is_loopback,
    quiet_aiohttp,
)
from ifi_client.tools.web.hub import HISTORY_S, Hub


def _bind(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"must be HOST:PORT, e.g. 127.0.0.1:8080, not {text!r}")
    return host.strip("[]") or "127.0.0.1", int(port)


def _allowed_host(text: str) -> str:
    name = hostname(text)
    if not name or any(c in name for c in "/ ?#@"):
        raise argparse.ArgumentTypeError(f"must be a host name or address, not {text!r}")
    return name


def read_token(path: str) -> str:
    """The first line of a token file, without its line end."""
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.readline().rstrip("\r\n")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"cannot read the token from {path}: "
                         f"{getattr(e, 'strerror', None) or e}") from None


def _open_client(args: argparse.Namespace, hub: Hub, loop: asyncio.AbstractEventLoop,
                 stop: threading.Event) -> Client:
    """The Zenoh session, on a worker thread: in client mode it waits for its router while
    the page is already served (and says what it waits for, there and on stderr)."""
    options = SessionOptions(mode=args.mode, connect=args.connect,
                             config_file=args.zenoh_config)

    def on_wait(reason: str) -> None:
        what = options.waiting_for(reason)
        print(f"ifi-web: {what}; Ctrl-C to stop", file=sys.stderr, flush=True)
        loop.call_soon_threadsafe(hub.set_status, what)

    client = Client(mode=args.mode, connect=args.connect, listen=args.listen,
                    multicast=args.multicast, config_file=args.zenoh_config,
                    prefix=args.prefix, wait=True, on_wait=on_wait, stop=stop)
    pin_from_args("ifi-web", client, args)
    if hub.status:
        print(f"ifi-web: connected to {options.describe_router()}", file=sys.stderr,
              flush=True)
        loop.call_soon_threadsafe(hub.set_status, "")
    return client


async def serve(args: argparse.Namespace) -> int:
    loop = asyncio.get_running_loop()
    hub = Hub()
    host, port = args.bind
    access = access_for(host, args.allow_host, args.token)
    quiet_aiohttp(access.token)
    conns = Connections()
    app = make_app(hub, access)
    app.middlewares.insert(0, conns.middleware(access))  # outermost: it sees every refusal
    # No access log: it would hold every URL, and so the token of a ?token= link.
    runner = web.AppRunner(app, handle_signals=False, keepalive_timeout=IDLE_TIMEOUT_S,
                           access_log=None)
    await runner.setup()
    try:
        server = await loop.create_server(
            lambda: GuardedConnection(runner.server(), conns), host, port)  # type: ignore[misc]
    except OSError as e:
        await runner.cleanup()
        raise UsageError(f"cannot listen on {host}:{port}: {e.strerror}") from None
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{port}/"
    if access.token:  # said in full only if it was on the command line (and so in ps) anyway
        url += f"?token={access.token}" if args.token_from == "--token" else (
            f"?token=<the token in {args.token_from}>")
    print(f"ifi-web: dashboard on {url}", file=sys.stderr, flush=True)
    if not is_loopback(host) and not access.token:
        print("ifi-web: anyone who can reach this address can open the dashboard; give "
              "--token to require one", file=sys.stderr, flush=True)
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        # Windows' event loop has no add_signal_handler: a plain handler hands the stop to
        # the loop, which works on both.
        signal.signal(sig, lambda *_: loop.call_soon_threadsafe(stop.set))
    stop_waiting = threading.Event()
    opening = loop.run_in_executor(None, _open_client, args, hub, loop, stop_waiting)
    stopping = asyncio.ensure_future(stop.wait())
    await asyncio.wait({opening, stopping}, return_when=asyncio.FIRST_COMPLETED)
    client: Client | None = None
    code = 0
    try:
        if not opening.done():  # Ctrl-C while waiting for the router
            stop_waiting.set()
        try:
            client = await opening
        except ConnectError as e:
            if stop.is_set():
                print(f"ifi-web: {e}", file=sys.stderr)
                return 130
            raise UsageError(str(e)) from None
        except (SessionConfigError, keys.KeyExprError) as e:
            raise UsageError(str(e)) from None
        if not stop.is_set():
            await _run(args, hub, client, stop)
    finally:
        stopping.cancel()
        hub.close()
        server.close()
        await runner.cleanup()
        if client is not None:
            client.close()
    return code


async def _run(args: argparse.Namespace, hub: Hub, client: Client,
               stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    hub.named_from = client
    use_maps(client, args.team_map, args.team)

    def from_zenoh(handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def contained(msg: Any) -> None:
            try:
                handler(msg)
            except Exception as e:  # one bad message never stops the next
                hub.drop(f"{type(e).__name__}: {e}"[:200])

        return lambda msg: loop.call_soon_threadsafe(contained, msg)

    hub.sources = client.sources  # two sessions for one team: the page's banner
    hub.pin_to = lambda name: client.pin_gateway(name, timeout=0)
    hub.control = lambda name, command, arg: client.control(name, command, arg)

    def ask_history(team: int, kind: str) -> None:
        """One history query, on a worker thread; its answer handed to the hub."""
        def done(fut: asyncio.Future[Any]) -> None:
            try:
                msgs = fut.result()
            except Exception as e:  # no history (an older gateway, a timeout): plots fill live
                hub.drop(f"history of team {team} {kind}: {type(e).__name__}: {e}"[:200])
                msgs = []
            hub.on_history(team, kind, msgs)

        fut = loop.run_in_executor(None, lambda: client.history(kind, team,
                                                                since=HISTORY_S))
        fut.add_done_callback(done)

    hub.history_from(ask_history)
    client.subscribe("*", team=args.team, callback=from_zenoh(hub.on_frame))
    client.subscribe_health(from_zenoh(hub.on_health))
    prefix = client.prefix

    def on_token(sample: zenoh.Sample) -> None:
        parsed = keys.parse_key(prefix, str(sample.key_expr))
        if isinstance(parsed, GatewayKey) and not parsed.health:
            alive = sample.kind == zenoh.SampleKind.PUT
            loop.call_soon_threadsafe(hub.on_token, parsed.name, alive)

    tokens = client.session.liveliness().declare_subscriber(
        keys.token_key(prefix), on_token, history=True)

    async def expire() -> None:
        while True:
            await asyncio.sleep(1.0)
            hub.expire()

    expiry = asyncio.create_task(expire())
    try:
        await stop.wait()
    finally:
        expiry.cancel()
        try:
            tokens.undeclare()
        except zenoh.ZError:
            pass


def main(argv: Sequence[str] | None = None) -> int:
    return run("ifi-web", lambda: _main(argv))


def _main(argv: Sequence[str] | None) -> int:
    ap = OneLineParser(prog="ifi-web", description="live web dashboard for ifi-gateway")
    ap.add_argument("--bind", type=_bind, default=("127.0.0.1", 8080), metavar="HOST:PORT",
                    help="where to serve the page (default 127.0.0.1:8080; 0.0.0.0:8080 for "
                         "the whole network)")
    ap.add_argument("--allow-host", type=_allowed_host, action="append", default=[],
                    metavar="NAME",
                    help="a host name the page may be opened by (Host header) besides the "
                         "loopback names and the --bind address; repeatable")
    tokens = ap.add_mutually_exclusive_group()
    tokens.add_argument("--token-file", metavar="FILE",
                        help="require the access token in FILE (its first line; ?token=, then "
                             "a cookie); or set $IFI_WEB_TOKEN")
    tokens.add_argument("--token",
                        help="the access token itself (other users see it in ps: prefer "
                             "--token-file or $IFI_WEB_TOKEN)")
    add_tool_arguments(ap)
    add_map_argument(ap)
    args = ap.parse_args(argv)
    args.token_from = "--token"
    if args.token_file:
        args.token, args.token_from = read_token(args.token_file), args.token_file
    elif args.token is None and os.environ.get("IFI_WEB_TOKEN"):
        args.token, args.token_from = os.environ["IFI_WEB_TOKEN"], "$IFI_WEB_TOKEN"
    if args.token is not None and (len(args.token) < 8 or not args.token.isprintable()
                                   or any(c in args.token for c in " ;&#?")):
        raise UsageError(f"the token ({args.token_from}) must be at least 8 printable "
                         f"characters without spaces, ';', '&', '#' or '?'")
    try:  # bad session options are usage errors before anything is served
        SessionOptions(mode=args.mode, connect=args.connect, listen=args.listen,
                       multicast=args.multicast, config_file=args.zenoh_config).to_config()
        keys.check_prefix(args.prefix)
    except (SessionConfigError, keys.KeyExprError) as e:
        raise UsageError(str(e)) from None
    args.team_map = load_map_arg("ifi-web", args)
    return asyncio.run(serve(args))


if __name__ == "__main__":
    sys.exit(main())
