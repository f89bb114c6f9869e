"""Subscribe to ifi-gateway telemetry over Zenoh and get typed messages.

    from ifi_client import Client

    with Client(mode="client", connect=["tcp/robot-pc:7447"]) as c:
        for status in c.subscribe("status", team=1234):
            print(status.main_battery_volts)

Subscriptions use zenoh-ext's AdvancedSubscriber: with ``history=True`` the gateway's cache
hands over the latest message of every matching key the moment you join, and gateways that
start later are found by themselves.
"""

from __future__ import annotations

import collections
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import zenoh
import zenoh.ext

from ifi_client.client.session import (
    SessionConfigError,
    SessionOptions,
    one_line,
    open_session,
)
from ifi_client.protocol import keys
from ifi_client.protocol.keys import KINDS, FrameKey, GatewayKey
from ifi_client.protocol.messages import Health, Message, MessageError, decode_message

DEFAULT_QUEUE = 1024


class Subscription:
    """A live subscription. Iterate it for messages (it keeps the newest ``queue_size`` when
    you fall behind, and counts what it dropped), or give ``subscribe`` a callback."""

    def __init__(self, queue_size: int) -> None:
        self._queue: collections.deque[Message] = collections.deque(maxlen=queue_size)
        self._ready = threading.Condition()
        self._closed = False
        self._sub: Any = None
        self.dropped = 0
        self.errors = 0
        self.last_error = ""

    def _push(self, msg: Message) -> None:
        with self._ready:
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append(msg)
            self._ready.notify()

    def get(self, timeout: float | None = None) -> Message | None:
        """The next message, or None after ``timeout`` seconds or once closed."""
        with self._ready:
            if not self._queue and not self._closed:
                self._ready.wait(timeout)
            return self._queue.popleft() if self._queue else None

    def __iter__(self) -> Iterator[Message]:
        while True:
            msg = self.get(timeout=0.5)
            if msg is not None:
                yield msg
            elif self._closed:
                return

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify_all()
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except zenoh.ZError:
                pass
            self._sub = None

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Client:
    """A Zenoh session to one or more gateways.

    Options are those of every ifi tool: ``mode`` (``peer``, ``client``, ``router``),
    ``connect`` and ``listen`` endpoint lists, ``multicast`` scouting on/off, and a Zenoh
    ``config_file`` for TLS, user/password or access control. ``prefix`` must match the
    gateway's ``--prefix``. Use it as a context manager, or call ``close()``.

    In client mode a router that is not up makes the open fail at once; give ``on_wait``
    (called once with the reason) to wait for it instead, until ``stop`` is set.
    """

    def __init__(self, mode: str | None = None, connect: Sequence[str] = (),
                 listen: Sequence[str] = (), multicast: bool | None = None,
                 config_file: str | None = None, prefix: str = "ifi",
                 on_wait: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None) -> None:
        self.options = SessionOptions(mode=mode, connect=list(connect), listen=list(listen),
                                      multicast=multicast, config_file=config_file)
        self.prefix = keys.check_prefix(prefix)
        self.session = open_session(self.options, on_wait=on_wait, stop=stop)
        self._subs: list[Subscription] = []

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self._subs.clear()
        self.session.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def key(self, frame: str, team: int | str = "*") -> str:
        """The key expression of a frame kind (or ``raw``, or ``*`` for all) for a team."""
        return keys.frame_key(self.prefix, frame, team)

    def subscribe(self, frame: str, team: int | str = "*",
                  callback: Callable[[Message], Any] | None = None, history: bool = True,
                  queue_size: int = DEFAULT_QUEUE) -> Subscription:
        """Typed messages of one frame kind (``oi``, ``legacy``, ``extended``, ``status``,
        ``raw``, or ``*`` for every frame kind) for one team or all (``"*"``).

        With a callback, it is called on a Zenoh thread for each message: keep it short.
        Without one, iterate the returned Subscription. With ``history``, the latest message
        of each matching key arrives at once."""
        sub = Subscription(queue_size)
        deliver = callback if callback is not None else sub._push
        prefix = self.prefix

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            parsed = keys.parse_key(prefix, key)
            if not isinstance(parsed, FrameKey):
                sub.errors += 1
                sub.last_error = f"not a telemetry key: {key!r}"
                return
            if frame == "*" and parsed.kind == keys.RAW:
                return
            try:
                msg = decode_message(sample.payload.to_bytes(), parsed.kind)
            except MessageError as e:
                sub.errors += 1
                sub.last_error = f"{key}: {e}"
                return
            deliver(msg)

        key = self.key(frame, team)
        if history:
            sub._sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key, on_sample,
                # Every gateway key caches its last sample; no max_samples here, which would cap
                # the reply to a wildcard query as a whole and lose keys.
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        else:
            sub._sub = self.session.declare_subscriber(key, on_sample)
        self._subs.append(sub)
        return sub

    def latest(self, frame: str, team: int | str = "*", timeout: float = 2.0) -> Message | None:
        """The current value of one frame kind (or ``raw``) by query, or None if no gateway
        answered. With ``team="*"``, the first team to answer."""
        if frame not in KINDS:
            raise ValueError(f"frame must be one of {', '.join(KINDS)}, not {frame!r}")
        for reply in self.session.get(self.key(frame, team), timeout=timeout):
            if reply.ok is not None:
                parsed = keys.parse_key(self.prefix, str(reply.ok.key_expr))
                if isinstance(parsed, FrameKey) and parsed.kind == frame:
                    return decode_message(reply.ok.payload.to_bytes(), parsed.kind)
        return None

    def gateways(self, timeout: float = 2.0) -> list[str]:
        """Names of the gateways alive now (from their liveliness tokens)."""
        names = []
        for reply in self.session.liveliness().get(keys.token_key(self.prefix),
                                                   timeout=timeout):
            if reply.ok is not None:
                parsed = keys.parse_key(self.prefix, str(reply.ok.key_expr))
                if isinstance(parsed, GatewayKey) and not parsed.health:
                    names.append(parsed.name)
        return sorted(set(names))

    def health(self, name: str = "*", timeout: float = 2.0) -> Health | None:
        """The latest health message of a gateway (or of any, with ``*``)."""
        for reply in self.session.get(keys.health_key(self.prefix, name), timeout=timeout):
            if reply.ok is not None:
                msg = decode_message(reply.ok.payload.to_bytes(), "health")
                assert isinstance(msg, Health)
                return msg
        return None

    def subscribe_health(self, callback: Callable[[Health], Any] | None = None,
                         name: str = "*", queue_size: int = 64) -> Subscription:
        """Health messages of one gateway or all, once a second each."""
        sub = Subscription(queue_size)
        deliver = callback if callback is not None else sub._push

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = decode_message(sample.payload.to_bytes(), "health")
            except MessageError as e:
                sub.errors += 1
                sub.last_error = str(e)
                return
            deliver(msg)  # type: ignore[arg-type]

        sub._sub = zenoh.ext.declare_advanced_subscriber(
            self.session, keys.health_key(self.prefix, name), on_sample,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        self._subs.append(sub)
        return sub


class TeamFollower:
    """For a tool given no team: follow one robot at a time, so two robots on the network
    never mix in one view or one byte stream. The first team seen is kept until it has been
    silent for ``switch_after`` seconds; then the next team heard takes over."""

    def __init__(self, switch_after: float = 3.0) -> None:
        self.switch_after = switch_after
        self.team: int | None = None
        self._last = 0.0

    def accept(self, team: int, now: float) -> bool:
        """Whether a message of ``team`` arriving at ``now`` (monotonic seconds) is shown."""
        if self.team is None or (team != self.team and now - self._last > self.switch_after):
            self.team = team
        if team == self.team:
            self._last = now
            return True
        return False


def client_for_tool(prog: str, args: Any) -> Client:
    """The Client a command-line tool asked for with the shared session options and
    ``--prefix``. In client mode it waits for a router that is not up yet, saying so once on
    stderr, and says when it is connected; a bad option is one line on stderr and exit 2;
    Ctrl-C while waiting exits 130."""
    options = SessionOptions(mode=args.mode, connect=args.connect,
                             config_file=args.zenoh_config)
    waited = False

    def on_wait(reason: str) -> None:
        nonlocal waited
        waited = True
        why = "" if reason.startswith("Unable to connect") else f" ({reason})"
        print(f"{prog}: waiting for {options.describe_router()}{why}; Ctrl-C to stop",
              file=sys.stderr, flush=True)

    try:
        client = Client(mode=args.mode, connect=args.connect, listen=args.listen,
                        multicast=args.multicast, config_file=args.zenoh_config,
                        prefix=args.prefix, on_wait=on_wait)
    except SessionConfigError as e:
        reason = str(e)
    except zenoh.ZError as e:
        reason = "cannot open the Zenoh session: " + one_line(str(e))
    except keys.KeyExprError as e:
        reason = str(e)
    except KeyboardInterrupt:
        print(f"{prog}: stopped while waiting for {options.describe_router()}",
              file=sys.stderr)
        raise SystemExit(130) from None
    else:
        if waited:
            print(f"{prog}: connected to {options.describe_router()}", file=sys.stderr,
                  flush=True)
        return client
    print(f"{prog}: error: {reason}", file=sys.stderr)
    raise SystemExit(2)
