"""Publishing decoded packets over Zenoh.

Key expressions: ``<prefix>/<team>/<frame>`` for each frame kind, ``<prefix>/<team>/raw`` for
every accepted packet, ``<prefix>/gateway/<name>/health`` once a second, and a liveliness token
``<prefix>/gateway/<name>`` while the gateway runs.

Every key has its own zenoh-ext AdvancedPublisher with a one-sample cache and publisher
detection, so a subscriber that asks for history gets the latest value of every key the moment
it joins. Congestion control is *drop*: a slow or stuck subscriber loses samples instead of
stalling the gateway, and everyone else is unaffected. Frames and raw packets go out at
interactive priority, health and maps at data priority: ``priority_of`` is the one rule.
They are not sent express: measured with ``bench/latency.py``, batching lets a frame and its
raw twin share one write and was no slower (median 0.72-0.83 ms against 0.95-1.0 ms express).
A queryable answers ``latest()`` queries from the same last values, and a query with a time
range (``?_time=[now(-2m)..]``) from the last minutes of every frame key (``history``).

Per-team state is bounded: the keys of at most ``MAX_TEAMS`` teams are kept (publishers, their
caches, the queryable's latest values); a team that has not been published for longest is
forgotten when another arrives, so a line cycling through thousands of team numbers (noise, or
an attack) costs a fixed amount of memory and a fixed number of ``get`` replies.

The session may not be open yet (a client whose router is down retries by itself in the
background); until it is, the last value of each key is kept and published as soon as it opens.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from enum import Enum
from typing import Any

import zenoh
import zenoh.ext

from gateway.control import Throttle
from gateway.history import History, ReplyBudget, TimeRangeError, parse_time_range
from ifi_client.client.session import DIAGNOSE_EVERY_S, SessionOptions, describe, diagnose
from ifi_client.protocol import keys
from ifi_client.protocol.messages import MSGPACK_ENCODING

log = logging.getLogger("ifi-gateway")

RETRY_MAX_S = 1.0
MAX_TEAMS = 16  # teams whose keys are kept; a pit has a handful of robots


# Zenoh waits this long (µs) for room in a full link queue before dropping a sample. Its
# default, 1000, would let every stuck subscriber cost the publishing thread up to 1 ms a put.
WAIT_BEFORE_DROP_US = 50
_WAIT_KEY = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"


# A burst (a resync releases up to 8 packets, 16 samples, at once) and a stuck subscriber's
# full socket need more than Zenoh's default 2 batches of queue at the frames' priority.
QUEUE_BATCHES = 16
_QUEUE_KEY = "transport/link/tx/queue/size/interactive_high"
TUNED_KEYS = (_WAIT_KEY, _QUEUE_KEY)  # what _tune_for_telemetry may set


def _tune_for_telemetry(config: zenoh.Config) -> None:
    """Shorten the drop wait and deepen the frames' queue, unless a config file chose."""
    if config.get_json(_WAIT_KEY) == "1000":
        config.insert_json5(_WAIT_KEY, str(WAIT_BEFORE_DROP_US))
    if config.get_json(_QUEUE_KEY) == "2":
        config.insert_json5(_QUEUE_KEY, str(QUEUE_BATCHES))


LIVE_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
OTHER_PRIORITY = zenoh.Priority.DATA


def priority_of(key: str) -> zenoh.Priority:
    """What a live path waits on (``<prefix>/<team>/<frame kind or raw>``) goes first; health
    and maps, which nobody waits on packet by packet, after."""
    return LIVE_PRIORITY if key.rsplit("/", 1)[-1] in keys.KINDS else OTHER_PRIORITY


class SessionState(str, Enum):
    """Health's ``extra.zenoh_state``."""

    CONNECTING = "connecting"  # a client whose router is not reachable yet
    OPEN = "open"

    def __str__(self) -> str:
        return self.value


def declare_publisher(session: zenoh.Session, key: str) -> Any:
    """The publisher of one key, as the gateway declares it (see the module's words): the
    benchmarks' bare loops put through the same."""
    return zenoh.ext.declare_advanced_publisher(
        session, key,
        encoding=MSGPACK_ENCODING,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=priority_of(key),
        cache=zenoh.ext.CacheConfig(max_samples=1),
        publisher_detection=True,
    )


class PublisherError(Exception):
    """The session cannot be opened as configured; one line for the user."""


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split()).split(" at /")[0][:300]


class Publisher:
    def __init__(self, options: SessionOptions, prefix: str, name: str,
                 stop: threading.Event, history: History | None = None) -> None:
        self.options = options
        self.prefix = prefix
        self.name = name
        self._stop = stop
        self._config = options.to_config()
        _tune_for_telemetry(self._config)
        self.session: zenoh.Session | None = None
        self._pubs: dict[str, Any] = {}
        self._latest: dict[str, bytes] = {}  # the last payload put on each key
        self._teams: OrderedDict[int, set[str]] = OrderedDict()  # its keys, oldest team first
        self._last_team = -1  # the team last touched: most packets are the same team's
        # (team, kind) -> (frame key, raw key, the frame's put, the raw's put): a packet's two
        # puts without building a key or looking a publisher up (put_packet)
        self._pairs: dict[tuple[int, str], tuple[str, str, Any, Any]] = {}
        self.history = history  # what time-range queries are answered from; None: off
        self.history_refused = 0  # time-range queries refused by the budget
        self._refused_log = Throttle(10.0)
        self.teams_forgotten = 0
        self._lock = threading.Lock()  # declarations come from the reader and health threads
        self._token: Any = None
        self._queryable: Any = None
        self._opener: threading.Thread | None = None
        self._warm = False
        self.published = 0
        self.state = SessionState.CONNECTING
        self.error = ""
        self._failed_text = ""  # Zenoh's own text of the last failed open
        self._cause: tuple[object, ...] | None = None  # the cause last said, diagnosed

    # -- session ------------------------------------------------------------------------------

    def open(self) -> None:
        """Open now, or (a client whose router is not there yet) keep trying in the
        background. Raises PublisherError for a configuration that can never work."""
        if self._try_open(first=True):
            return
        self._opener = threading.Thread(target=self._open_loop, name="zenoh-open", daemon=True)
        self._opener.start()

    def _try_open(self, first: bool = False) -> bool:
        try:
            session = zenoh.open(self._config)
        except zenoh.ZError as e:
            text = _one_line(e)
            # Zenoh has one error type. The config was checked before: a client's open fails
            # only while its router is unreachable (retry); a peer or router retries its
            # connects itself, so its open fails only for a listener it cannot bind (fatal).
            retryable = self.options.effective_mode == "client"
            if first and not retryable:
                raise PublisherError(f"cannot open the Zenoh session: {text}") from None
            if first or text != self._failed_text:
                log.warning("zenoh: %s; retrying", text)
            self._failed_text = text
            if self._cause is None:  # health says the diagnosed cause once there is one
                self.error = text
            return False
        self.session = session
        self._token = session.liveliness().declare_token(keys.token_key(self.prefix, self.name))
        self._queryable = session.declare_queryable(f"{self.prefix}/**", self._on_query)
        self.state = SessionState.OPEN
        self.error = ""
        if not first:
            log.info("zenoh: session open")
        return True

    def _open_loop(self) -> None:
        delay = 0.1
        next_look = 0.0
        while not self._stop.wait(delay):
            if self._try_open():
                return
            if time.monotonic() >= next_look:
                self._say_why()
                next_look = time.monotonic() + DIAGNOSE_EVERY_S
            delay = min(delay * 2, RETRY_MAX_S)

    def _say_why(self) -> None:
        """Why the router cannot be reached, from Zenoh's own log (``session.diagnose``): said
        once, and again when it changes, as the tools say it."""
        causes = diagnose(self.options, self._stop)
        key = tuple((c.endpoint, c.failure) for c in causes)
        if causes and key != self._cause:
            self._cause = key
            self.error = describe(causes)
            log.warning("zenoh: %s", self.options.waiting_for(self.error))

    def close(self) -> None:
        session, self.session = self.session, None
        if session is None:
            return
        with self._lock:
            self._pairs.clear()
            for pub in self._pubs.values():
                try:
                    pub.undeclare()
                except zenoh.ZError:
                    pass
            self._pubs.clear()
        try:
            if self._token is not None:
                self._token.undeclare()
            session.close()
        except zenoh.ZError as e:
            log.warning("zenoh: closing: %s", _one_line(e))

    # -- publishing ---------------------------------------------------------------------------

    def _publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            with self._lock:
                pub = self._pubs.get(key)
                if pub is None and self.session is not None:
                    pub = declare_publisher(self.session, key)
                    self._pubs[key] = pub
        return pub

    def put(self, key: str, payload: bytes, team: int | None = None) -> None:
        """Publish one message; never blocks on subscribers, never raises for the network.
        ``team``: the key is that team's (bounded by ``MAX_TEAMS``)."""
        if team is not None:
            if team != self._last_team:
                self._touch(team)
            if key not in self._latest:
                self._teams[team].add(key)
        if self.session is None:
            self._latest[key] = payload
            return
        if not self._warm:
            self._warm_up()
        self._latest[key] = payload
        try:
            self._publisher(key).put(payload)
            self.published += 1
        except zenoh.ZError as e:  # e.g. the session closing under us at shutdown
            if self.error != _one_line(e):
                self.error = _one_line(e)
                log.warning("zenoh: put %s: %s", key, self.error)

    def put_packet(self, team: int, kind: str, frame: bytes, raw: bytes, t_ns: int) -> None:
        """A packet's frame and raw message, back to back: ``put`` of each on
        ``<prefix>/<team>/<kind>`` and ``<prefix>/<team>/raw``, the live path's one call a
        packet; ``t_ns`` (its read time, the messages' ``rx_time_ns``) stamps it in the
        history. After a team and kind's first packet, both puts go straight to their
        publishers, and the bookkeeping (latest values, history) follows them: on a line
        where every packet meets cold caches, each line of Python a packet runs is time."""
        pair = self._pairs.get((team, kind))
        if pair is None:
            self._first_packet(team, kind, frame, raw)
        else:
            if team != self._last_team:
                self._touch(team)
            frame_key, raw_key, put_frame, put_raw = pair
            try:
                put_frame(frame)
                put_raw(raw)
                self.published += 2
            except zenoh.ZError as e:  # e.g. the session closing under us at shutdown
                if self.error != _one_line(e):
                    self.error = _one_line(e)
                    log.warning("zenoh: put %s: %s", frame_key, self.error)
            latest = self._latest
            latest[frame_key] = frame
            latest[raw_key] = raw
        if self.history is not None:
            self.history.add(t_ns, team, kind, frame, raw)

    def prune_history(self) -> None:
        """Drop what has aged out of the history (the health thread, once a second)."""
        if self.history is not None:
            self.history.prune(time.time_ns())

    def _first_packet(self, team: int, kind: str, frame: bytes, raw: bytes) -> None:
        base = f"{self.prefix}/{team}/"  # keys.frame_key's form
        frame_key, raw_key = base + kind, base + keys.RAW
        self.put(frame_key, frame, team)
        self.put(raw_key, raw, team)
        with self._lock:
            pubs = self._pubs.get(frame_key), self._pubs.get(raw_key)
            if self.session is not None and None not in pubs and team in self._teams:
                self._pairs[(team, kind)] = (frame_key, raw_key, pubs[0].put, pubs[1].put)

    def _touch(self, team: int) -> None:
        """``team`` becomes the most recent; a team past ``MAX_TEAMS`` is forgotten."""
        self._last_team = team
        teams = self._teams
        if team in teams:
            teams.move_to_end(team)
            return
        teams[team] = set()
        if len(teams) > MAX_TEAMS:
            self._forget(next(iter(teams)))

    def _forget(self, team: int) -> None:
        """Drop a team's keys: their publishers (and caches) and their latest values."""
        keys_of = self._teams.pop(team)
        self.teams_forgotten += 1
        with self._lock:
            for pair in [p for p in self._pairs if p[0] == team]:
                del self._pairs[pair]
            pubs = [self._pubs.pop(k) for k in keys_of if k in self._pubs]
        for k in keys_of:
            self._latest.pop(k, None)
        if self.history is not None:
            self.history.forget(team)
        for pub in pubs:
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass

    def _warm_up(self) -> None:
        """The session just opened: publish what was decoded while it was not, so late
        joiners and caches start from the latest values."""
        self._warm = True
        for key, payload in list(self._latest.items()):
            self.put(key, payload)

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Wait until some subscriber matches ``<prefix>/**`` (Zenoh's matching status on a
        probe publisher), at most ``timeout`` seconds or until stopped; True if one did."""
        if self.session is None:
            return False
        matched = threading.Event()
        probe = self.session.declare_publisher(f"{self.prefix}/**")
        try:
            listener = probe.declare_matching_listener(
                lambda status: matched.set() if status.matching else None)
            if probe.matching_status.matching:
                matched.set()
            deadline = time.monotonic() + timeout
            while not matched.is_set() and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                matched.wait(min(left, 0.1))
            listener.undeclare()
        finally:
            probe.undeclare()
        return matched.is_set()

    def _refuse(self, query: zenoh.Query, n: int, budget: ReplyBudget) -> None:
        """A time-range query over the reply budget: an error reply that says so, counted
        in health and logged at most once every 10 s (the asker's words are not)."""
        self.history_refused += 1
        self._refused_log.log(logging.WARNING, "history: refused a time-range query for %d "
                              "replies (the budget: %.0f a second after %d at once; %d refused "
                              "so far)", n, budget.rate, budget.burst, self.history_refused)
        query.reply_err(f"busy: history answers at most {budget.rate:.0f} replies a second "
                        f"after {budget.burst} at once, and this query asks for {n}; retry "
                        f"later or ask for a shorter range")

    def _on_query(self, query: zenoh.Query) -> None:
        """Latest values, or with ``_time`` in the selector, the history in that range."""
        try:
            time_param = query.parameters.get("_time")
            history = self.history
            if time_param is not None and history is not None:
                try:
                    when = parse_time_range(time_param, time.time_ns())
                except TimeRangeError as e:
                    query.reply_err(str(e))
                    return
                answer = list(history.between(when, query.key_expr.intersects, self.prefix))
                if not history.budget.take(len(answer), time.monotonic()):
                    self._refuse(query, len(answer), history.budget)
                    return
                for key, payload in answer:
                    query.reply(key, payload, encoding=MSGPACK_ENCODING)
                return
            for key, payload in list(self._latest.items()):
                if query.key_expr.intersects(key):
                    query.reply(key, payload, encoding=MSGPACK_ENCODING)
        except zenoh.ZError:  # the querier went away, or the session is closing
            return
