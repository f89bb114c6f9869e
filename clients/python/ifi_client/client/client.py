"""Subscribe to ifi-gateway telemetry over Zenoh and get typed messages.

    from ifi_client import Client

    with Client(mode="client", connect=["tcp/robot-pc:7447"], wait=True) as c:
        for status in c.subscribe("status", team=1234):
            volts = status.main_battery_volts

A router that is not up makes ``Client`` raise ``ConnectError`` (one line), or with
``wait=True`` wait for it, saying why (from Zenoh's log: refused, TLS, password...) on the
``ifi_client.client.session`` logger, and again when the cause changes. Every
error raised here derives from ``ifi_client.IfiError``. Ctrl-C inside a ``with`` block closes
the session and leaves the block quietly.

Subscriptions use zenoh-ext's AdvancedSubscriber: with ``history=True`` the gateway's cache
hands over the latest message of every matching key the moment you join, and gateways that
start later are found by themselves.

Every sample, cached sample and reply is checked before it is delivered (``decode_message``:
what the gateway would have sent, under its own key); the rest is dropped and counted. A client
pinned to one gateway (``pin_gateway``) also drops whatever does not come from that gateway's
Zenoh session. Session ids are not signatures: the pin guards against mistakes and a second
gateway, not an attacker (that is the secure profile's job, ``deploy/``).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import msgpack
import zenoh
import zenoh.ext

from ifi_client.client.session import (
    ConnectError,
    SessionOptions,
    one_line,
    open_session,
)
from ifi_client.errors import ArgumentError, IfiError
from ifi_client.protocol import keys
from ifi_client.protocol.keys import KINDS, FrameKey, GatewayKey
from ifi_client.protocol.messages import MSGPACK_ENCODING, Frame, Health, Message, ReplayState
from ifi_client.protocol.names import MapError, NamedValue, TeamMap, map_from_payload
from ifi_client.protocol.validate import MessageError, decode_message, replay_from_dict

DEFAULT_QUEUE = 1024
#: A pinned gateway's session that has sent no health this long may be replaced by a new
#: one under the same name (the gateway restarted).
PIN_SILENT_S = 3.0
#: Two sessions heard for one team within this window are reported.
CONFLICT_WINDOW_S = 3.0
NOTE_EVERY_S = 0.5  # how often a team's steady session refreshes its time in the window
MAX_SESSIONS_PER_TEAM = 8
MAX_TEAMS_NOTED = 4096  # teams whose latest frame's session is remembered (all there are)
# Queries take every reply: Zenoh's default consolidation keeps one reply per key, so any
# session's answer could hide the gateway's.
_ALL_REPLIES = zenoh.ConsolidationMode.NONE
#: Closing is tried again this many times when Ctrl-C is pressed again while it runs.
CLOSE_TRIES = 3

log = logging.getLogger(__name__)

#: Replay commands ``Client.control`` sends (``gateway/control.py`` checks them on arrival).
CONTROL_COMMANDS = ("pause", "resume", "step", "seek", "seek_packet", "speed")
MAX_CONTROL_REPLY = 4096  # a gateway's answer is ~200 bytes


class HistoryRefused(IfiError):
    """The gateway refused a history query with an error reply (its reply budget spent, say;
    ``Client.history`` says whose refusal counts): ``str()`` is its reason, made safe to
    show."""


MAX_REFUSAL_TEXT = 300


def refusal_text(payload: bytes) -> str:
    """An error reply's text from the network: at most ``MAX_REFUSAL_TEXT`` characters, none
    a terminal or a page would act on (control, format or separator characters)."""
    text = payload[:4 * MAX_REFUSAL_TEXT].decode("utf-8", "replace")[:MAX_REFUSAL_TEXT]
    return "".join(c if c.isprintable() else "?" for c in text)


def standing_refusal(speaker: str | None, answered: bool,
                     refusals: dict[str, str]) -> str | None:
    """The refusal a history query ends in, if any: the speaker's (whatever others sent),
    or, with no history from anyone, the first refusal heard. A refusal from another
    session is not the gateway's word while some session answered."""
    if speaker is not None and speaker in refusals:
        return refusals[speaker]
    if not answered and refusals:
        return next(iter(refusals.values()))
    return None


class ControlError(IfiError):
    """A replay command that did not go through; the text is one line for a user."""


class GatewayNotFound(ControlError, LookupError):
    """No gateway of that name answered the command in time: it is not running, or (the
    secure profile) this session may not send commands."""


class ControlRefused(ControlError):
    """The gateway answered and refused the command; ``reply`` is its answer."""

    def __init__(self, reply: ControlReply) -> None:
        super().__init__(reply.message)
        self.reply = reply


@dataclass(frozen=True, slots=True)
class ControlReply:
    """A gateway's answer to a replay command: whether it was carried out, what it says, and
    where the replay is after it (None from a gateway that is not replaying)."""

    accepted: bool
    message: str
    replay: ReplayState | None


def control_reply_from_payload(payload: bytes) -> ControlReply:
    """A control reply, checked as anything from the network is; MessageError if it is not
    one."""
    if len(payload) > MAX_CONTROL_REPLY:
        raise MessageError(f"control reply: {len(payload)} bytes, over {MAX_CONTROL_REPLY}")
    try:
        d = msgpack.unpackb(payload, raw=False, max_str_len=MAX_CONTROL_REPLY,
                            max_bin_len=0, max_array_len=0, max_map_len=16, max_ext_len=0)
    except Exception:  # msgpack's several error types for garbage
        raise MessageError("control reply: not msgpack") from None
    if not isinstance(d, dict) or set(d) != {"accepted", "message", "replay"}:
        raise MessageError("control reply: not a map of accepted, message and replay")
    if not isinstance(d["accepted"], bool) or not isinstance(d["message"], str):
        raise MessageError("control reply: field 'accepted' or 'message' is ill-typed")
    replay = None if d["replay"] is None else replay_from_dict(d["replay"], "control reply")
    return ControlReply(d["accepted"], d["message"][:300], replay)


@contextlib.contextmanager
def _zenoh_errors(what: str) -> Iterator[None]:
    """Zenoh's one error type, as the package's own: one line, no source locations."""
    try:
        yield
    except zenoh.ZError as e:
        raise ConnectError(f"{what}: {one_line(str(e))}") from None


def sample_session(sample: Any) -> str | None:
    """The id of the Zenoh session that stamped a sample (the gateway stamps its own), or
    None for an unstamped one."""
    ts = sample.timestamp
    return str(ts.get_id()) if ts is not None else None


def reply_session(reply: Any) -> str | None:
    """The id of the Zenoh session that sent a reply, or None."""
    rid = reply.replier_id
    return str(rid.zid) if rid is not None else None


def _received_order(msg: Message) -> tuple[int, int]:
    return msg.rx_time_ns, msg.seq  # type: ignore[union-attr]


class Sources:
    """Which Zenoh sessions speak for the gateways a client hears.

    Pinned (``pin``, a gateway name), only the session that publishes that gateway's health
    is accepted; it is learned from the first health heard under the name and replaced only
    once it has been silent ``PIN_SILENT_S`` or its liveliness token is gone. Unpinned,
    every session is accepted, and a second session publishing for a team within
    ``CONFLICT_WINDOW_S`` is counted in ``conflicts`` and passed to ``on_conflict(team,
    sessions)`` (on a Zenoh thread), so tools can say so. Either way the session of each
    team's latest valid frame is remembered (``speaker``): a team's map is taken only from
    it. Tables are bounded (4096 teams, ``MAX_SESSIONS_PER_TEAM`` each).

    The session id is whatever the sample's timestamp says. It is not a signature: any
    session can claim any id, and a gateway that is itself the router stamps what clients
    send through it with its own id. This guards against mistakes and a second gateway, not
    an attacker.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.pin: str | None = None
        self.session: str | None = None  # the pinned gateway's session, once heard
        self.rejected = 0  # samples and replies refused by the pin
        self.conflicts = 0
        self.on_conflict: Callable[[int, list[str]], Any] | None = None
        self._clock = clock
        self._heard = 0.0
        self._teams: dict[int, dict[str, float]] = {}
        self._last: dict[int, tuple[str, float]] = {}  # team: (session, time) last noted
        self._lock = threading.Lock()

    def learn(self, name: str, session: str | None) -> bool:
        """A valid health message of ``name`` from ``session``: whether it is the pinned
        gateway's (learning the session if none is known, or the known one fell silent)."""
        if self.pin is None or name != self.pin or session is None:
            return False
        now = self._clock()
        with self._lock:
            if (self.session is None or session == self.session
                    or now - self._heard > PIN_SILENT_S):
                self.session, self._heard = session, now
                return True
            self.rejected += 1
            return False

    def forget(self, name: str) -> None:
        """The pinned gateway's liveliness token went away: its next session may take over."""
        if name == self.pin:
            with self._lock:
                self.session = None

    def accept(self, session: str | None, team: int | None = None) -> bool:
        """Whether a sample or reply from ``session`` is let through (pinned: only the
        pinned gateway's). With ``team``, it is also noted as a valid frame of that team
        from ``session`` (see ``heard``)."""
        if self.pin is not None:
            if session is not None and session == self.session:
                if team is not None:
                    self.heard(team, session)
                return True
            with self._lock:
                self.rejected += 1
            return False
        if session is not None and team is not None:
            self.heard(team, session)
        return True

    def heard(self, team: int, session: str | None) -> None:
        """A valid frame of ``team`` came from ``session``: that session now speaks for the
        team (``speaker``), and unpinned, a second one within the window is a conflict."""
        if session is None:
            return
        now = self._clock()
        last = self._last.get(team)
        if last is not None and last[0] == session and now - last[1] < NOTE_EVERY_S:
            return  # the same session again: its time in the window is fresh enough
        with self._lock:
            if team not in self._last and len(self._last) >= MAX_TEAMS_NOTED:
                del self._last[min(self._last, key=lambda t: self._last[t][1])]
            self._last[team] = (session, now)
        if self.pin is None:
            self._note(team, session, now)

    def speaker(self, team: int) -> str | None:
        """The session the team's latest valid frame came from (pinned: the pinned
        gateway's session), or None before any."""
        if self.pin is not None:
            return self.session
        last = self._last.get(team)
        return last[0] if last is not None else None

    def live(self, team: int) -> bool:
        """Whether some session published a valid frame of ``team`` within the window."""
        last = self._last.get(team)
        return last is not None and self._clock() - last[1] <= CONFLICT_WINDOW_S

    def report(self, team: int, sessions: list[str]) -> None:
        """Count and pass on a conflict found elsewhere (a map from another session)."""
        with self._lock:
            self.conflicts += 1
        if self.on_conflict is not None:
            self.on_conflict(team, sorted(sessions))

    def _note(self, team: int, session: str, now: float) -> None:
        report: list[str] | None = None
        with self._lock:
            seen = self._teams.setdefault(team, {})
            if session not in seen:
                for s, t in list(seen.items()):
                    if now - t > CONFLICT_WINDOW_S:
                        del seen[s]
                if len(seen) >= MAX_SESSIONS_PER_TEAM:
                    del seen[min(seen, key=seen.__getitem__)]
                if seen:
                    self.conflicts += 1
                    report = sorted([*seen, session])
            seen[session] = now
        if report is not None and self.on_conflict is not None:
            self.on_conflict(team, report)

    def sessions(self, team: int) -> list[str]:
        """The sessions heard publishing for ``team`` within the window (unpinned only)."""
        now = self._clock()
        with self._lock:
            return sorted(s for s, t in self._teams.get(team, {}).items()
                          if now - t <= CONFLICT_WINDOW_S)
#: Keys a subscription remembers the parse of (cleared when full: keys come from the network).
MAX_KEYS_REMEMBERED = 256

#: Teams whose maps a client keeps: the table an outsider could otherwise grow.
MAX_MAPS = 16
MAX_MAP_SESSIONS = 4  # sessions whose maps are kept for one team


class Maps:
    """Teams' maps, each kept under the Zenoh session that sent it, so that a team's values
    are named only by the map of the gateway that publishes its frames.

    Any session can put a valid map on ``<prefix>/<team>/map``, or serve one from a cache;
    the checks cannot tell it from the gateway's. So a map is kept per (team, session) and
    ``current(team)`` is the one from ``sources.speaker(team)``: the pinned gateway's session,
    or unpinned, the session the team's latest valid frame came from (until a frame has been
    heard, the map of the only session that sent one). Pinned, a map from any other session
    is refused outright; unpinned, a map from a session other than the one publishing the
    team's frames is kept aside and reported as a conflict.

    Bounded: ``MAX_MAPS`` teams, ``MAX_MAP_SESSIONS`` sessions each. A full table makes room
    by forgetting a team no session publishes frames for now (``sources.live``), so maps for
    teams nobody is publishing cannot push out the one a robot on the network is using.
    """

    def __init__(self, sources: Sources) -> None:
        self._sources = sources
        self._teams: dict[int, dict[str, TeamMap]] = {}  # insertion order: oldest first
        self._lock = threading.Lock()

    def offer(self, team: int, session: str | None, team_map: TeamMap) -> str | None:
        """Keep a valid map of ``team`` from ``session``; returns why it was refused, or
        None when it was kept."""
        sources = self._sources
        if session is None:
            return "an unstamped map (gateways stamp theirs); ignored"
        if sources.pin is not None and session != sources.session:
            with sources._lock:
                sources.rejected += 1
            return f"not from gateway {sources.pin!r}'s session; ignored"
        speaker = sources.speaker(team)
        if sources.pin is None and speaker is not None and speaker != session \
                and sources.live(team):
            sources.report(team, [speaker, session])
        with self._lock:
            teams = self._teams
            if team not in teams and len(teams) >= MAX_MAPS:
                idle = next((t for t in teams if not sources.live(t)), None)
                if idle is None:
                    return f"{MAX_MAPS} teams with live frames have maps already; ignored"
                del teams[idle]
            by_session = teams.pop(team, {})
            by_session.pop(session, None)
            by_session[session] = team_map
            while len(by_session) > MAX_MAP_SESSIONS:
                del by_session[next(s for s in by_session if s != speaker)]
            teams[team] = by_session  # the most recent team last
        return None

    def current(self, team: int) -> TeamMap | None:
        """The map of the session that speaks for ``team``, or None."""
        with self._lock:
            by_session = self._teams.get(team)
            if not by_session:
                return None
            speaker = self._sources.speaker(team)
            if speaker is not None:
                return by_session.get(speaker)
            if self._sources.pin is None and len(by_session) == 1:
                return next(iter(by_session.values()))
            return None

    def teams(self) -> list[int]:
        """The teams with a map kept, oldest first."""
        with self._lock:
            return list(self._teams)


class Subscription:
    """A live subscription. Iterate it for messages (it keeps the newest ``queue_size`` when
    you fall behind, and counts what it dropped), or give ``subscribe`` a callback."""

    def __init__(self, queue_size: int) -> None:
        self._queue: collections.deque[Message] = collections.deque(maxlen=queue_size)
        self._ready = threading.Condition()
        self._closed = False
        self._sub: Any = None
        self.dropped = 0
        self.errors = 0  # payloads that failed the checks
        self.rejected = 0  # samples not from the pinned gateway's session
        self.last_error = ""

    def _error(self, text: str) -> None:
        self.errors += 1
        self.last_error = text[:300]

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

    Bad options raise ``SessionConfigError``. In client mode a router that is not up raises
    ``ConnectError`` at once; with ``wait=True`` the client waits for it instead (what the
    tools do), saying why the attempts fail, at once and again when the cause changes: to
    ``on_wait`` (called with one line, ``session.diagnose``'s) if given, else as a warning on
    the ``ifi_client.client.session`` logger. Setting ``stop`` ends the wait with
    ``ConnectError``; Ctrl-C ends it with KeyboardInterrupt.

    Ctrl-C inside a ``with Client(...)`` block closes the session and leaves the block
    quietly: the KeyboardInterrupt goes no further, and the program carries on after the block.
    """

    def __init__(self, mode: str | None = None, connect: Sequence[str] = (),
                 listen: Sequence[str] = (), multicast: bool | None = None,
                 config_file: str | None = None, prefix: str = keys.DEFAULT_PREFIX,
                 wait: bool = False, on_wait: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None) -> None:
        self.options = SessionOptions(mode=mode, connect=list(connect), listen=list(listen),
                                      multicast=multicast, config_file=config_file)
        self.prefix = keys.check_prefix(prefix)
        self.session = open_session(self.options, wait=wait, on_wait=on_wait, stop=stop)
        self._subs: list[Subscription] = []

    def close(self) -> None:
        """Undeclare every subscription and close the session; never raises for Zenoh."""
        while self._subs:
            self._subs.pop().close()
        try:
            self.session.close()
        except zenoh.ZError as e:
            log.debug("closing the session: %s", one_line(str(e)))

    def __enter__(self) -> Client:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> bool:
        interrupted = exc_type is not None and issubclass(exc_type, KeyboardInterrupt)
        for _ in range(CLOSE_TRIES):
            try:
                self.close()
                break
            except KeyboardInterrupt:  # pressed again while closing: finish closing
                interrupted = True
        return interrupted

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
        sources = self.sources

        parsed_keys: dict[str, Any] = {}  # a handful of keys repeat; bounded, as keys are input

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            parsed = parsed_keys.get(key)
            if parsed is None:
                parsed = keys.parse_key(prefix, key)
                if len(parsed_keys) >= MAX_KEYS_REMEMBERED:
                    parsed_keys.clear()
                parsed_keys[key] = parsed
            if not isinstance(parsed, FrameKey):
                sub._error(f"not a telemetry key: {key!r}")
                return
            if frame == "*" and parsed.kind in (keys.RAW, keys.MAP):
                return
            session = sample_session(sample)
            if not sources.accept(session):
                sub.rejected += 1
                return
            try:
                msg = decode_message(sample.payload.to_bytes(), parsed.kind, parsed.team)
            except MessageError as e:
                sub._error(f"{key}: {e}")
                return
            # Only a valid frame makes its session the team's speaker (whose map is used).
            sources.heard(parsed.team, session)
            deliver(msg)

        key = self.key(frame, team)
        with _zenoh_errors(f"cannot subscribe to {key}"):
            if history:
                sub._sub = zenoh.ext.declare_advanced_subscriber(
                    self.session, key, on_sample,
                    # Every gateway key caches its last sample; no max_samples here, which
                    # would cap the reply to a wildcard query as a whole and lose keys.
                    history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
            else:
                sub._sub = self.session.declare_subscriber(key, on_sample)
        self._subs.append(sub)
        return sub

    @cached_property
    def sources(self) -> Sources:
        """Which sessions speak for the gateways: the pin, conflicts between sessions."""
        return Sources()

    def pin_gateway(self, name: str, timeout: float = 2.0) -> bool:
        """Accept only what the Zenoh session of gateway ``name`` sends: its samples,
        replies and health; every other session's are dropped and counted in
        ``sources.rejected``. Call before subscribing. Returns whether that gateway's
        session was heard within ``timeout`` (until it is, nothing is delivered)."""
        sources = self.sources
        sources.pin = keys.check_chunk(name, "gateway name")
        heard = threading.Event()

        def on_health(sample: zenoh.Sample) -> None:
            try:
                decode_message(sample.payload.to_bytes(), "health", name=name)
            except MessageError:
                return
            if sources.learn(name, sample_session(sample)):
                heard.set()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                sources.forget(name)

        health = Subscription(1)
        token = Subscription(1)
        self._subs += [health, token]
        with _zenoh_errors(f"cannot follow gateway {name!r}"):
            health._sub = zenoh.ext.declare_advanced_subscriber(
                self.session, keys.health_key(self.prefix, name), on_health,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
            token._sub = self.session.liveliness().declare_subscriber(
                keys.token_key(self.prefix, name), on_token)
        return heard.wait(timeout)

    def latest(self, frame: str, team: int | str = "*", timeout: float = 2.0) -> Message | None:
        """The current value of one frame kind (or ``raw``) by query, or None if no gateway
        answered. With ``team="*"``, the first team to answer. Replies that fail the checks
        (or, pinned, come from another session) are skipped: the first valid one wins."""
        if frame not in KINDS:
            raise keys.KeyExprError(f"frame must be one of {', '.join(KINDS)}, not {frame!r}")
        key = self.key(frame, team)
        for msg, session in self._frame_replies(key, key, frame, timeout):
            self.sources.heard(msg.team, session)  # type: ignore[union-attr]
            return msg
        return None

    def _frame_replies(self, selector: str, key: str, frame: str, timeout: float,
                       refusals: dict[str, str] | None = None
                       ) -> Iterator[tuple[Message, str | None]]:
        """The replies to ``selector`` that pass the checks, each with the session it came
        from: under a key of ``frame``'s kind, from a session the pin accepts, a valid
        message (the rest are skipped). Error replies from sessions the pin accepts go in
        ``refusals`` (the last one a session sent), when given; Zenoh's own time-out answer
        is this session's, not one."""
        sources = self.sources
        own = str(self.session.zid()) if refusals is not None else None
        with _zenoh_errors(f"cannot query {key}"):
            for reply in self.session.get(selector, timeout=timeout,
                                          consolidation=_ALL_REPLIES):
                if reply.ok is None:
                    session = reply_session(reply)
                    if (refusals is not None and session not in (None, own)
                            and reply.err is not None and sources.accept(session)):
                        refusals[session] = refusal_text(reply.err.payload.to_bytes())
                    continue
                parsed = keys.parse_key(self.prefix, str(reply.ok.key_expr))
                if not isinstance(parsed, FrameKey) or parsed.kind != frame:
                    continue
                session = reply_session(reply)
                if not sources.accept(session):
                    continue
                try:
                    msg = decode_message(reply.ok.payload.to_bytes(), parsed.kind, parsed.team)
                except MessageError:
                    continue
                yield msg, session

    def history(self, frame: str, team: int, since: float = 300.0, until: float | None = None,
                timeout: float = 10.0) -> list[Message]:
        """What the gateway published for one frame kind (or ``raw``) of ``team`` from
        ``since`` seconds ago until ``until`` seconds ago (None: now), oldest first, by a
        query with Zenoh's ``_time`` range (the gateway's ``--history-seconds``, 5 minutes by
        default, is as far back as it goes). Every reply is checked as ``latest()`` checks
        one; those that fail are skipped. One gateway's history is returned: pinned, the
        pinned gateway's; unpinned, the session the team's frames come from (``speaker``),
        or before any frame, the session that answered most (the others counted as a
        conflict). Sorted by receive time, then sequence number.

        Raises ``HistoryRefused`` when the gateway refused the query (an error reply, as a
        gateway whose reply budget is spent sends): from the session that speaks for the
        team, or, with no history from any session, from one the pin accepts."""
        if frame not in KINDS:
            raise keys.KeyExprError(f"frame must be one of {', '.join(KINDS)}, not {frame!r}")
        for what, value in (("since", since), ("until", until)):
            if value is not None and not (isinstance(value, (int, float))
                                          and 0 <= value <= 1e7):
                raise ArgumentError(f"{what} must be seconds ago from 0 to 1e7, not {value!r}")
        if not isinstance(team, int) or isinstance(team, bool):
            raise ArgumentError(f"team must be a team number, not {team!r}")
        end = "" if until is None else f"now(-{until:.3f}s)"
        key = self.key(frame, team)
        selector = f"{key}?_time=[now(-{since:.3f}s)..{end}]"
        sources = self.sources
        by_session: dict[str | None, list[Message]] = {}
        refusals: dict[str, str] = {}
        for msg, session in self._frame_replies(selector, key, frame, timeout, refusals):
            if msg.team == team:  # type: ignore[union-attr]
                by_session.setdefault(session, []).append(msg)
        chosen = sources.speaker(team)
        refused = standing_refusal(chosen, bool(by_session), refusals)
        if refused is not None:
            raise HistoryRefused(f"the gateway refused the history query for {key}: {refused}")
        if not by_session:
            return []
        if chosen not in by_session:
            chosen = max(by_session, key=lambda s: len(by_session[s]))
        if len(by_session) > 1 and sources.pin is None:
            sources.report(team, sorted(s for s in by_session if s is not None))
        found = by_session[chosen]
        found.sort(key=_received_order)
        return found

    def control(self, gateway: str, command: str, arg: float | int | None = None,
                timeout: float = 2.0) -> ControlReply:
        """Send a replay command to gateway ``gateway`` (``serve --replay FILE --control``):
        ``pause``, ``resume``, ``step`` N packets, ``seek`` T seconds from the file's start,
        ``seek_packet`` to index I, ``speed`` X. Returns the gateway's answer once it carried
        the command out; raises ``ControlRefused`` (with the answer) when it refused,
        ``GatewayNotFound`` when no gateway of that name answered within ``timeout``, and
        ``ConnectError`` when the session fails. Answers that fail the checks, or (pinned)
        come from another session, are skipped."""
        name = keys.check_chunk(gateway, "gateway name")
        if command not in CONTROL_COMMANDS:
            raise ArgumentError(f"command must be one of {', '.join(CONTROL_COMMANDS)}, not "
                                f"{command!r}")
        key = keys.control_key(self.prefix, name)
        body: dict[str, Any] = {"command": command}
        if arg is not None:
            body["arg"] = arg
        sources = self.sources
        with _zenoh_errors(f"cannot send {command} to {key}"):
            replies = self.session.get(key, payload=msgpack.packb(body, use_bin_type=True),
                                       encoding=MSGPACK_ENCODING, timeout=timeout,
                                       target=zenoh.QueryTarget.ALL,
                                       consolidation=_ALL_REPLIES)
            for reply in replies:
                if not sources.accept(reply_session(reply)):
                    continue
                ok, err = reply.ok, reply.err
                if ok is not None and str(ok.key_expr) != key:
                    continue
                result = ok if ok is not None else err
                if result is None:
                    continue
                try:
                    answer = control_reply_from_payload(result.payload.to_bytes())
                except MessageError:
                    continue  # Zenoh's own timeout answer, or anyone's garbage
                if ok is not None and answer.accepted:
                    return answer
                raise ControlRefused(answer)
        raise GatewayNotFound(f"no answer from gateway {name!r} within {timeout:g} s: is it "
                              f"running serve --replay? (the secure profile may also refuse "
                              f"this session's commands)")

    def _health_replies(self, name: str, timeout: float) -> Iterator[Health]:
        """Valid health replies for ``name`` (or ``*``), each under its own gateway's key."""
        sources = self.sources
        key = keys.health_key(self.prefix, name)
        with _zenoh_errors(f"cannot query {key}"):
            replies = self.session.get(key, timeout=timeout, consolidation=_ALL_REPLIES)
            for reply in replies:
                if reply.ok is None:
                    continue
                parsed = keys.parse_key(self.prefix, str(reply.ok.key_expr))
                if not isinstance(parsed, GatewayKey) or not parsed.health:
                    continue
                if not sources.accept(reply_session(reply)):
                    continue
                try:
                    msg = decode_message(reply.ok.payload.to_bytes(), "health",
                                         name=parsed.name)
                except MessageError:
                    continue
                assert isinstance(msg, Health)
                yield msg

    def gateways(self, timeout: float = 2.0) -> list[str]:
        """Names of the gateways alive now: a liveliness token and a valid health answer
        under the same name (a token alone is anyone's to declare). Pinned, only the pinned
        gateway, and only if its own session answers."""
        sources = self.sources
        name = sources.pin or keys.ANY
        key = keys.token_key(self.prefix, name)
        with _zenoh_errors(f"cannot query {key}"):
            tokens = self.session.liveliness().get(key, timeout=timeout)
            answered = {h.name for h in self._health_replies(name, timeout)}
            names = set()
            for reply in tokens:
                if reply.ok is not None:
                    parsed = keys.parse_key(self.prefix, str(reply.ok.key_expr))
                    if isinstance(parsed, GatewayKey) and not parsed.health:
                        names.add(parsed.name)
        return sorted(names & answered)

    def health(self, name: str = "*", timeout: float = 2.0) -> Health | None:
        """The latest health message of a gateway (or of any, with ``*``); invalid replies
        are skipped."""
        return next(self._health_replies(name, timeout), None)

    def subscribe_health(self, callback: Callable[[Health], Any] | None = None,
                         name: str = "*", queue_size: int = 64) -> Subscription:
        """Health messages of one gateway or all, once a second each; each must be valid and
        carry the name of the gateway whose key it came under."""
        sub = Subscription(queue_size)
        deliver = callback if callback is not None else sub._push
        prefix = self.prefix
        sources = self.sources

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            parsed = keys.parse_key(prefix, key)
            if not isinstance(parsed, GatewayKey) or not parsed.health:
                sub._error(f"not a health key: {key!r}")
                return
            if not sources.accept(sample_session(sample)):
                sub.rejected += 1
                return
            try:
                msg = decode_message(sample.payload.to_bytes(), "health", name=parsed.name)
            except MessageError as e:
                sub._error(f"{key}: {e}")
                return
            deliver(msg)  # type: ignore[arg-type]

        key = keys.health_key(self.prefix, name)
        with _zenoh_errors(f"cannot subscribe to {key}"):
            sub._sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key, on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        self._subs.append(sub)
        return sub

    # -- the team's map --------------------------------------------------------------------------

    _map_override: TeamMap | None = None

    def set_map(self, team_map: TeamMap | None) -> None:
        """Use this map for every team (a tool's ``--map FILE``), over any map received."""
        self._map_override = team_map

    @cached_property
    def maps(self) -> Maps:
        """The maps received by ``follow_maps``, each kept under the session that sent it."""
        return Maps(self.sources)

    def map_for(self, team: int) -> TeamMap | None:
        """The map that names ``team``'s values: the override, else the one published by the
        session that publishes the team's frames (``Maps.current``), else None."""
        if self._map_override is not None:
            return self._map_override
        return self.maps.current(team)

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
        changes nothing. A map counts only from the gateway that publishes the team's frames
        (``Maps``): pinned, the pinned gateway's session; unpinned, the session its frames
        come from, another one being reported as a conflict. Refused maps are counted in
        ``rejected``. ``callback(team, map)`` is called (on a Zenoh thread) when a map
        becomes the team's."""
        sub = Subscription(1)
        maps = self.maps
        prefix = self.prefix

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            parsed = keys.parse_key(prefix, key)
            if not isinstance(parsed, FrameKey) or parsed.kind != keys.MAP:
                sub._error(f"not a map key: {key[:100]!r}")
                return
            try:
                m = map_from_payload(sample.payload.to_bytes())
            except MapError as e:
                sub._error(f"{key}: {e}")
                return
            why = maps.offer(parsed.team, sample_session(sample), m)
            if why is not None:
                sub.rejected += 1
                sub.last_error = f"{key}: {why}"
                return
            if callback is not None and maps.current(parsed.team) is m:
                callback(parsed.team, m)

        key = keys.map_key(self.prefix, team)
        with _zenoh_errors(f"cannot subscribe to {key}"):
            sub._sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key, on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True))
        self._subs.append(sub)
        return sub
