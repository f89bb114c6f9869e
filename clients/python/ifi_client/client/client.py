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

from ifi_client.client.session import SessionConfigError, SessionOptions
from ifi_client.protocol import keys
from ifi_client.protocol.keys import KINDS, FrameKey, GatewayKey
from ifi_client.protocol.messages import (
    Frame,
    Health,
    Message,
    MessageError,
    decode_message,
)
from ifi_client.protocol.names import MapError, NamedValue, TeamMap, map_from_payload

DEFAULT_QUEUE = 1024
#: Teams whose maps a client keeps: the table an outsider could otherwise grow.
MAX_MAPS = 16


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
    """

    def __init__(self, mode: str | None = None, connect: Sequence[str] = (),
                 listen: Sequence[str] = (), multicast: bool | None = None,
                 config_file: str | None = None, prefix: str = "ifi") -> None:
        self.options = SessionOptions(mode=mode, connect=list(connect), listen=list(listen),
                                      multicast=multicast, config_file=config_file)
        self.prefix = keys.check_prefix(prefix)
        self.session = zenoh.open(self.options.to_config())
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
            if frame == "*" and parsed.kind in (keys.RAW, keys.MAP):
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

    # -- the team's map --------------------------------------------------------------------------

    _map_override: TeamMap | None = None
    _received_maps: dict[int, TeamMap] | None = None

    def set_map(self, team_map: TeamMap | None) -> None:
        """Use this map for every team (a tool's ``--map FILE``), over any map received."""
        self._map_override = team_map

    def map_for(self, team: int) -> TeamMap | None:
        """The map that names ``team``'s values: the override, else the one its gateway
        published (once ``follow_maps`` has received it), else None."""
        if self._map_override is not None:
            return self._map_override
        return (self._received_maps or {}).get(team)

    def named(self, frame: Frame) -> list[NamedValue]:
        """The frame's named values by its team's map, in canonical order; empty without a
        map."""
        m = self.map_for(frame.team)
        return m.named(frame) if m is not None else []

    def follow_maps(self, team: int | str = "*",
                    callback: Callable[[int, TeamMap], Any] | None = None) -> Subscription:
        """Receive the maps gateways publish on ``<prefix>/<team>/map`` (the cached one at
        once), so that ``named`` uses them. Each is checked as hostile input (size, msgpack,
        every rule of the schema); a bad one is counted in the subscription's ``errors`` and
        changes nothing. At most MAX_MAPS teams are kept."""
        sub = Subscription(1)
        if self._received_maps is None:
            self._received_maps = {}
        store = self._received_maps
        prefix = self.prefix

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            parsed = keys.parse_key(prefix, key)
            if not isinstance(parsed, FrameKey) or parsed.kind != keys.MAP:
                sub.errors += 1
                sub.last_error = f"not a map key: {key[:100]!r}"
                return
            try:
                m = map_from_payload(sample.payload.to_bytes())
            except MapError as e:
                sub.errors += 1
                sub.last_error = f"{key}: {e}"
                return
            if parsed.team not in store and len(store) >= MAX_MAPS:
                sub.errors += 1
                sub.last_error = f"{key}: more than {MAX_MAPS} teams' maps; ignored"
                return
            store[parsed.team] = m
            if callback is not None:
                callback(parsed.team, m)

        sub._sub = zenoh.ext.declare_advanced_subscriber(
            self.session, keys.map_key(self.prefix, team), on_sample,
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
    ``--prefix``; a bad option or an unreachable router is one line on stderr and exit 2."""
    try:
        return Client(mode=args.mode, connect=args.connect, listen=args.listen,
                      multicast=args.multicast, config_file=args.zenoh_config,
                      prefix=args.prefix)
    except SessionConfigError as e:
        reason = str(e)
    except zenoh.ZError as e:
        reason = "cannot open the Zenoh session: " + " ".join(str(e).split()).split(" at /")[0]
    print(f"{prog}: error: {reason}", file=sys.stderr)
    raise SystemExit(2)
