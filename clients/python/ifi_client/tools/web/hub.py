"""What the dashboard pages are told: every robot's newest frames, the overview's cards, plot
series, the gateway table. Pure state, with no HTTP and no Zenoh, so it is tested by calling
it.

Messages come from a network anyone on the pit Wi-Fi can write to, so each is turned into
JSON once, on arrival, and a message that cannot be (bytes, NaN, a huge map) is dropped and
counted here: it never reaches, let alone breaks, a page. Every table is capped: the robots
(``follow.Robots``: ``MAX_TEAMS``, forgotten after ``TEAM_KEEP_S`` of silence, room made only
from a stale one), the gateways (following their liveliness), the plot series (kept for at
most ``MAX_SERIES_TEAMS`` teams, those pages look at, each ``HISTORY_S`` long at one row per
``PLOT_STEP_MS``). A page that cannot keep up never builds a backlog: each ``Page`` holds only
the newest text of each kind, so a slow browser sees fewer updates, never old ones. Clocks
are passed in; everything runs on one thread (the server's event loop).

A page looks at one team (``/team/N``), at the overview, or, on the front page, at the robot
``TeamFollower`` follows. Plots are decimated: a row is kept when it is at least
``PLOT_STEP_MS`` after the last row kept (2 a second, 600 over five minutes: about a point per
pixel of a plot, whatever the packet rate). A team's series are filled from the gateway's
history (``ask_history``, once per team and frame kind) the first time a page wants them, so
a page opened late shows the last minutes at once.

Two Zenoh sessions publishing for the team shown mix their values on one page, so the page is
told (``conflict``): the sessions, the gateways whose health names that team, and the pin a
user can choose there (``pin_to``, the page's ``--gateway``), or, pinned, what it ignored.
"""

from __future__ import annotations

import array
import asyncio
import collections
import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from ifi_client.protocol.fields import BOOLEAN, DOUBLE, FIELDS, INT, values
from ifi_client.protocol.messages import Frame, Health, StatusFrame, json_dict
from ifi_client.tools.follow import GatewaySeen, Robots, TeamFollower
from ifi_client.tools.maparg import named_payload

HISTORY_S = 300.0  # what plots show, and what is asked of the gateway's history
BATTERY_HISTORY_S = HISTORY_S
PLOT_STEP_MS = 500.0  # one plot row per half second at most
MAX_ROWS = int(HISTORY_S * 1000 / PLOT_STEP_MS) + 8  # the count bound beside the time bound
MAX_SERIES_TEAMS = 4  # teams whose plot series are kept (the ones looked at lately)
MAX_HISTORY_PENDING = 8  # history queries in flight; more wait for the next second
STALE_MS = 1500  # the page's stale limit; sent with every snapshot
MAX_MESSAGE_JSON = 64 * 1024  # a real health message is ~1.5 kB, a frame ~1 kB
MAX_GATEWAYS = 16  # gateways kept in the table; beyond that the longest gone is forgotten
GONE_KEEP_S = 600.0  # a gateway whose token went away is forgotten after this long
NO_TOKEN_KEEP_S = 30.0  # health from a name that never had a liveliness token
MAX_NAME = 200  # a gateway name longer than this is refused
MAX_NAMED = 64  # named values kept per plot row

_SKIPPED = {"seq", "rx_time_ns", "team"}
#: Each frame kind's plottable fields (``fields.FIELDS`` paths): (path, index in ``values``).
PLOT_FIELDS: dict[str, tuple[tuple[str, int], ...]] = {
    kind: tuple((path, i) for i, (path, kind_type) in enumerate(fields)
                if kind_type in (INT, DOUBLE, BOOLEAN) and path not in _SKIPPED)
    for kind, fields in FIELDS.items()
}
_MAIN = next(n for n, (p, _) in enumerate(PLOT_FIELDS["status"]) if p == "main_battery_volts")
_BACKUP = next(n for n, (p, _) in enumerate(PLOT_FIELDS["status"])
               if p == "backup_battery_volts")


def to_json(obj: Any) -> str | None:
    """Strict JSON (no NaN or infinity, no bytes), or None when the object has none."""
    try:
        text = json.dumps(obj, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError, RecursionError):
        return None
    return text if len(text) <= MAX_MESSAGE_JSON else None


@dataclass
class GatewayState:
    name: str
    alive: bool = False
    ever_alive: bool = False  # had a liveliness token: kept longer once gone
    health: str | None = None  # JSON text of the newest health message
    health_at_ms: float = 0.0  # server time it arrived
    team: int | None = None  # the team its health says it serves
    source_state: str = ""
    detected_mode: str = ""
    # Our clock minus the gateway's, plus the delay: arrival - time_ns over recent health,
    # the smallest being the least delayed. Lets a frame from a cache (a late join) count its
    # age from when the gateway read it, not from when it reached us.
    offsets: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=10))
    changed_at: float = 0.0  # monotonic time of the last health, token or loss


Row = tuple[float, "array.array[float]", dict[str, float] | None]  # server ms, fields, named


def plot_row(frame: Frame) -> array.array[float]:
    """The frame's plottable values, in the order of ``PLOT_FIELDS[kind]`` (booleans 0/1):
    8 bytes a value, where a tuple of floats takes 32."""
    v = values(frame)
    return array.array("d", [v[i] for _, i in PLOT_FIELDS[frame.FRAME]])


def named_numbers(named: list[dict[str, Any]]) -> dict[str, float] | None:
    out = {}
    for v in named[:MAX_NAMED]:
        x = v.get("value")
        if isinstance(x, bool) or isinstance(x, (int, float)):
            x = float(x)
            if math.isfinite(x):
                out[str(v.get("key"))] = x
    return out or None


class Series:
    """One team's rows of one frame kind, decimated, bounded by time and by count."""

    def __init__(self) -> None:
        self.rows: collections.deque[Row] = collections.deque(maxlen=MAX_ROWS)

    def add(self, row: Row) -> None:
        if self.rows and row[0] - self.rows[-1][0] < PLOT_STEP_MS:
            return
        self.rows.append(row)
        while self.rows and row[0] - self.rows[0][0] > HISTORY_S * 1000:
            self.rows.popleft()

    def prepend(self, rows: Iterable[Row], now_ms: float) -> int:
        """Rows from history older than the first kept here, decimated by the same rule;
        how many were added."""
        first = self.rows[0][0] if self.rows else math.inf
        older: list[Row] = []
        for row in sorted(rows, key=lambda r: r[0]):
            if row[0] > first - PLOT_STEP_MS or now_ms - row[0] > HISTORY_S * 1000:
                continue
            if older and row[0] - older[-1][0] < PLOT_STEP_MS:
                continue
            older.append(row)
        room = MAX_ROWS - len(self.rows)
        older = older[len(older) - room:] if len(older) > room else older
        self.rows.extendleft(reversed(older))
        return len(older)

    def points(self, column: int | None, named: str | None = None) -> list[list[float]]:
        if column is not None:
            return [[t, v[column]] for t, v, _ in self.rows]
        return [[t, n[named]] for t, _, n in self.rows if n and named in n]


@dataclass
class TeamPage:
    """What a page of one team starts from: the newest of each frame, as JSON."""

    latest: dict[str, str] = field(default_factory=dict)
    latest_obj: dict[str, dict[str, Any]] = field(default_factory=dict)


class Page:
    """One browser connection: the newest text per kind, waiting to be sent. ``team`` is the
    team it looks at (None: the robot followed), ``overview`` the overview page."""

    def __init__(self, team: int | None = None, overview: bool = False) -> None:
        self.team = team
        self.overview = overview
        self.pending: dict[str, str] = {}
        self.gateways_pending = False
        self.gateways_sent = 0.0
        self.robots_pending = False
        self.robots_sent = 0.0
        self.wake = asyncio.Event()

    def offer(self, kind: str, text: str) -> None:
        self.pending[kind] = text  # replaces anything not yet sent
        self.wake.set()

    def offer_gateways(self) -> None:
        self.gateways_pending = True
        self.wake.set()

    def offer_robots(self) -> None:
        self.robots_pending = True
        self.wake.set()

    def take(self) -> dict[str, str]:
        """What is waiting, newest per kind; the page is empty afterwards."""
        batch, self.pending = self.pending, {}
        return batch


class Hub:
    """The latest state, and the pages listening to it.

    ``wall`` is the clock pages show ages by (Unix seconds, as the gateways stamp), ``mono``
    the one the table expires by. ``named_from`` (a Client) names values by the team's map.
    """

    named_from: Any = None
    #: The client's ``Sources`` (the sessions heard per team, the pin, what it refused).
    sources: Any = None
    #: Pins the client to a gateway by name (set once the session is open), for the page.
    pin_to: Callable[[str], Any] | None = None
    #: Sends a replay command (``Client.control(gateway, command, arg)``; it blocks).
    control: Callable[[str, str, Any], Any] | None = None

    def __init__(self, wall: Callable[[], float] = time.time,
                 mono: Callable[[], float] = time.monotonic) -> None:
        self._wall = wall
        self._mono = mono
        self.teams: dict[int, TeamPage] = {}
        self.robots = Robots()
        self.series: collections.OrderedDict[int, dict[str, Series]] = (
            collections.OrderedDict())
        self._ask_history: Callable[[int, str], Any] | None = None
        self._asked: set[tuple[int, str]] = set()
        self._trend_asked: set[int] = set()  # robots whose overview trend history was asked
        self.history_pending = 0  # queries asked and not answered yet
        self.gateways: dict[str, GatewayState] = {}
        self._gateways_json: str | None = None
        self._robots_json: str | None = None
        self.pages: set[Page] = set()
        self.closing = False
        self.follower = TeamFollower()
        self.dropped = 0  # messages refused here: not JSON-able, too big, or no room
        self.last_drop = ""
        self.status = ""  # what the server itself waits for ("waiting for a router at ...")
        self._conflict_json: dict[int | None, str] = {}

    # -- the robot the front page follows (what a page with no team shows) ---------------------

    @property
    def latest(self) -> dict[str, str]:
        """The followed robot's newest frames, as JSON text by kind."""
        team = self.follower.team
        return self.teams[team].latest if team in self.teams else {}

    @property
    def battery(self) -> list[list[float]]:
        """The followed robot's battery plot: [server ms, main V, backup V]."""
        return self.battery_of(self.follower.team)

    def battery_of(self, team: int | None) -> list[list[float]]:
        s = self.series.get(team) if team is not None else None
        if s is None:
            return []
        return [[t, v[_MAIN], v[_BACKUP]] for t, v, _ in s["status"].rows]

    def set_status(self, text: str) -> None:
        self.status = text
        self._offer("status", json.dumps({"status": text}))

    def close(self) -> None:
        """Let every open event stream end, so shutdown does not wait on browsers."""
        self.closing = True
        for page in self.pages:
            page.wake.set()

    def drop(self, why: str) -> None:
        self.dropped += 1
        self.last_drop = why

    def _offer(self, kind: str, text: str) -> None:
        for page in self.pages:
            page.offer(kind, text)

    def _shows(self, page: Page, team: int) -> bool:
        if page.overview:
            return False
        return page.team == team or (page.team is None and self.follower.team == team)

    def _offer_team(self, team: int, kind: str, text: str) -> None:
        for page in self.pages:
            if self._shows(page, team):
                page.offer(kind, text)

    def open_page(self, page: Page) -> None:
        """A page starts listening: its team's plot series are kept from now on."""
        self.pages.add(page)
        if page.team is not None:
            self.want_series(page.team)

    def close_page(self, page: Page) -> None:
        self.pages.discard(page)

    # -- plot series and history ---------------------------------------------------------------

    def history_from(self, ask: Callable[[int, str], Any]) -> None:
        """Where history is asked for (``ask(team, kind)``, which must not block: the answer
        comes back through ``on_history``); asks at once for series already kept."""
        self._ask_history = ask
        for team in self.series:
            self._ask(team)

    def _ask(self, team: int) -> None:
        """Ask the history of each of the team's kinds not asked yet, while fewer than
        ``MAX_HISTORY_PENDING`` are in flight (the rest at the next ``expire``)."""
        if self._ask_history is None:
            return
        for kind in PLOT_FIELDS:
            if (team, kind) not in self._asked and self.history_pending < MAX_HISTORY_PENDING:
                self._asked.add((team, kind))
                self.history_pending += 1
                self._ask_history(team, kind)

    def _ask_trend(self, team: int) -> None:
        """A robot just seen: its overview trend from the gateway's history of status frames
        (once per robot, within the same ``MAX_HISTORY_PENDING``; the rest at ``expire``)."""
        if (self._ask_history is None or team in self._trend_asked
                or self.history_pending >= MAX_HISTORY_PENDING):
            return
        self._trend_asked.add(team)
        if (team, "status") not in self._asked:  # else the series' answer fills it too
            self.history_pending += 1
            self._ask_history(team, "status")

    def want_series(self, team: int) -> dict[str, Series]:
        """The team's series, kept from now on (the least lately wanted make room)."""
        s = self.series.get(team)
        if s is not None:
            self.series.move_to_end(team)
            return s
        while len(self.series) >= MAX_SERIES_TEAMS:
            old, _ = self.series.popitem(last=False)
            self._asked = {a for a in self._asked if a[0] != old}
        s = self.series[team] = {kind: Series() for kind in PLOT_FIELDS}
        self._ask(team)
        return s

    def _history_ms(self, team: int, rx_time_ns: int) -> float:
        """When a frame from history was read, on our clock (the gateway's, if no health
        has told us the difference yet)."""
        offset = self._offset(team)
        return rx_time_ns / 1e6 + (offset if offset is not None else 0.0)

    def on_history(self, team: int, kind: str, messages: Iterable[Any]) -> None:
        """The gateway's history of ``team``'s ``kind`` frames (the answer to one
        ``ask_history``; empty if it failed): the series get what came before their first
        row, and the pages of that team are told."""
        self.history_pending = max(0, self.history_pending - 1)
        messages = list(messages)
        if kind == "status" and self.robots.seed_trend(team, (
                (self._history_ms(team, m.rx_time_ns) / 1000, m.main_battery_volts,
                 m.backup_battery_volts) for m in messages
                if isinstance(m, StatusFrame) and m.team == team
                and math.isfinite(m.main_battery_volts)
                and math.isfinite(m.backup_battery_volts))):
            self._robots_changed()
        series = self.series.get(team)
        if series is None or kind not in series:
            return
        rows: list[Row] = []
        for msg in messages:
            if not isinstance(msg, Frame) or msg.FRAME != kind or msg.team != team:
                continue
            named = None
            if self.named_from is not None:
                named = named_numbers(named_payload(self.named_from, msg))
            row = plot_row(msg)
            if all(math.isfinite(x) for x in row):
                rows.append((self._history_ms(team, msg.rx_time_ns), row, named))
        added = series[kind].prepend(rows, self._wall() * 1000)
        if added:
            told = {"team": team, "kind": kind}
            if kind == "status":
                told["battery"] = self.battery_of(team)  # type: ignore[assignment]
            text = to_json({"history": told})
            if text is not None:
                self._offer_team(team, f"history/{kind}", text)

    def series_json(self, team: int, path: str) -> str | None:
        """A field's decimated series (``kind/path`` of ``PLOT_FIELDS``, or
        ``kind/named/KEY``) as JSON, or None for no such field."""
        kind, _, rest = path.partition("/")
        if kind not in PLOT_FIELDS:
            return None
        column = next((n for n, (p, _) in enumerate(PLOT_FIELDS[kind]) if p == rest), None)
        named = rest[len("named/"):] if rest.startswith("named/") else None
        if column is None and not named:
            return None
        s = self.want_series(team)[kind]
        return to_json({"team": team, "field": path, "step_ms": PLOT_STEP_MS,
                        "points": s.points(column, named)})

    # -- from Zenoh (each call contained by the caller: one bad message never stops the next) --

    def on_frame(self, msg: Frame) -> None:
        team = msg.team
        now_ms = self._wall() * 1000
        at_ms = self._received_ms(team, msg.rx_time_ns, now_ms)
        payload = json_dict(msg)
        payload["server_time_ms"] = at_ms
        named = None
        if self.named_from is not None:  # the map's named values, beside the raw fields
            payload["named"] = named_payload(self.named_from, msg)
            named = named_numbers(payload["named"])
        text = to_json(payload)
        if text is None:
            self.drop(f"{msg.FRAME} frame not representable as JSON")
            return
        if self.robots.on_frame(msg, at_ms / 1000, now_ms / 1000) is None:
            self.drop(f"more than {self.robots.limit} robots live; ignoring team {team}")
            return
        if team not in self.teams:  # a stale robot may have made room for this one
            for gone in [t for t in self.teams if t not in self.robots]:
                del self.teams[gone]
        previous = self.follower.team
        followed = self.follower.accept(team, self._mono())
        if followed and team != previous:
            self.want_series(team)
        self._ask_trend(team)
        tp = self.teams.setdefault(team, TeamPage())
        tp.latest[msg.FRAME] = text
        tp.latest_obj[msg.FRAME] = payload
        series = self.series.get(team)
        if series is not None and msg.FRAME in series:
            row = plot_row(msg)
            if all(math.isfinite(x) for x in row):
                series[msg.FRAME].add((at_ms, row, named))
        self._offer_team(team, msg.FRAME, text)
        self._robots_changed()

    def _offset(self, team: int) -> float | None:
        best = [min(g.offsets) for g in self.gateways.values()
                if g.alive and g.team == team and g.offsets]
        return min(best) if best else None

    def _received_ms(self, team: int, rx_time_ns: int, now_ms: float) -> float:
        """When a frame counts as received: now, or earlier if the gateway read it earlier
        (a cached frame handed over on joining, from a source that has stopped since)."""
        offset = self._offset(team)
        if offset is None or not isinstance(rx_time_ns, int) or rx_time_ns <= 0:
            return now_ms
        return min(now_ms, rx_time_ns / 1e6 + offset)

    def _restamp(self, team: int) -> None:
        """Frames that arrived before their gateway's first health: date them now."""
        tp = self.teams.get(team)
        if tp is None:
            return
        for kind, payload in list(tp.latest_obj.items()):
            when = self._received_ms(team, payload.get("rx_time_ns", 0),
                                     payload["server_time_ms"])
            if when < payload["server_time_ms"]:
                payload["server_time_ms"] = when
                text = to_json(payload)
                if text is not None:
                    tp.latest[kind] = text
                    self._offer_team(team, kind, text)
        robot = self.robots.robots.get(team)
        if robot is not None and tp.latest_obj:
            robot.last_at = max(p["server_time_ms"] for p in tp.latest_obj.values()) / 1000
            self._robots_changed()

    def on_health(self, msg: Health) -> None:
        payload = json_dict(msg)
        now_ms = self._wall() * 1000
        payload["server_time_ms"] = now_ms
        text = to_json(payload)
        name = msg.name if isinstance(msg.name, str) else ""
        if text is None or not name or len(name) > MAX_NAME:
            self.drop("health message not representable as JSON")
            return
        gw = self._gateway(name)
        if gw is None:
            return
        gw.health, gw.health_at_ms, gw.changed_at = text, now_ms, self._mono()
        gw.source_state = msg.source_state if isinstance(msg.source_state, str) else ""
        gw.detected_mode = msg.detected_mode if isinstance(msg.detected_mode, str) else ""
        first = not gw.offsets
        if isinstance(msg.time_ns, int) and msg.time_ns > 0 and isinstance(msg.team, int):
            gw.team = msg.team
            gw.offsets.append(now_ms - msg.time_ns / 1e6)
            if first and gw.alive:
                self._restamp(msg.team)
        self._gateways_changed()

    def on_token(self, name: str, alive: bool) -> None:
        gw = self.gateways.get(name) if not alive else self._gateway(name)
        if gw is None:
            return
        was_alive = gw.alive
        gw.alive, gw.changed_at = alive, self._mono()
        gw.ever_alive |= alive
        if alive and not was_alive and gw.offsets and gw.team is not None:
            self._restamp(gw.team)
        self._gateways_changed()

    def _gateway(self, name: str) -> GatewayState | None:
        gw = self.gateways.get(name)
        if gw is not None:
            return gw
        if len(self.gateways) >= MAX_GATEWAYS:
            # Room is made by the longest gone, else by a token that never sent health (what
            # a flood of invented tokens looks like); a live gateway with health stays.
            spare = ([g for g in self.gateways.values() if not g.alive]
                     or [g for g in self.gateways.values() if g.health is None])
            if not spare:
                self.drop(f"more than {MAX_GATEWAYS} gateways alive; ignoring {name[:40]!r}")
                return None
            del self.gateways[min(spare, key=lambda g: g.changed_at).name]
        gw = self.gateways[name] = GatewayState(name, changed_at=self._mono())
        return gw

    def expire(self, now: float | None = None) -> None:
        """Forget gateways that are gone, or that never had a liveliness token (``now`` on
        the ``mono`` clock), and robots long silent; tell every page the robots' cards (a
        robot turns stale with no message to say so). Called every second."""
        now = self._mono() if now is None else now
        old = [g.name for g in self.gateways.values() if not g.alive and now - g.changed_at > (
            GONE_KEEP_S if g.ever_alive else NO_TOKEN_KEEP_S)]
        for name in old:
            del self.gateways[name]
        if old:
            self._gateways_changed()
        for team in self.robots.expire(self._wall()):
            self.teams.pop(team, None)
        for team in list(self.series):  # history that could not be asked yet
            self._ask(team)
        self._trend_asked &= set(self.robots.teams())
        for team in self.robots.teams():
            self._ask_trend(team)
        self._robots_changed()
        self.refresh_conflict()

    # -- the overview ----------------------------------------------------------------------------

    def _robots_changed(self) -> None:
        self._robots_json = None
        for page in self.pages:
            page.offer_robots()

    def cards(self) -> list[dict[str, Any]]:
        """The overview: one card per robot, live ones first, each by team number."""
        seen = [GatewaySeen(g.name, g.team, g.alive, g.source_state, g.detected_mode,
                            g.changed_at) for g in self.gateways.values() if g.health]
        return [c.as_dict() for c in self.robots.cards(self._wall(), seen)]

    def robots_json(self) -> str:
        if self._robots_json is None:
            self._robots_json = to_json(self.cards()) or "[]"
        return self._robots_json

    # -- two sessions for one team, and the pin ------------------------------------------------

    def conflict(self, team: int | None = None) -> dict[str, Any] | None:
        """What the page's banner says, or None: the sessions publishing for the team shown
        (``team``, else the one followed) and the gateways whose health names it; pinned, the
        pin and what it ignored."""
        src = self.sources
        team = self.follower.team if team is None else team
        if src is None:
            return None
        if src.pin is not None:
            return {"pinned": src.pin, "ignored": src.rejected, "team": team}
        if team is None:
            return None
        sessions = src.sessions(team)
        if len(sessions) < 2:
            return None
        names = sorted(g.name for g in self.gateways.values()
                       if g.alive and g.team == team and g.health is not None)
        return {"team": team, "sessions": len(sessions), "gateways": names, "pinned": None}

    def _conflict_text(self, team: int | None) -> str:
        return to_json(self.conflict(team)) or "null"

    def refresh_conflict(self) -> None:
        """Tell the pages when the banner changes (called every second, and after a pin)."""
        views = {None} | {p.team for p in self.pages if not p.overview}
        for view in views:
            text = self._conflict_text(view)
            if text != self._conflict_json.get(view, "null"):
                self._conflict_json[view] = text
                for page in self.pages:
                    if not page.overview and page.team == view:
                        page.offer("conflict", f'{{"conflict":{text}}}')
        for view in [v for v in self._conflict_json if v not in views]:
            del self._conflict_json[view]

    def pin(self, name: str) -> bool:
        """Follow only gateway ``name`` from now on (the page's choice): what the pages show
        starts again from that gateway's frames. False if the name is no live gateway."""
        gw = self.gateways.get(name)
        if self.pin_to is None or gw is None or not gw.alive or gw.health is None:
            return False
        self.pin_to(name)
        self.teams.clear()
        for series in self.series.values():
            for s in series.values():
                s.rows.clear()
        self.refresh_conflict()
        return True

    def _gateways_changed(self) -> None:
        self._gateways_json = None
        for page in self.pages:
            page.offer_gateways()

    def gateways_json(self) -> str:
        if self._gateways_json is None:
            parts = [
                f'{{"name":{json.dumps(g.name)},"alive":{"true" if g.alive else "false"},'
                f'"health_at_ms":{json.dumps(g.health_at_ms)},"health":{g.health or "null"}}}'
                for g in self.gateways.values()]
            self._gateways_json = "[" + ",".join(parts) + "]"
        return self._gateways_json

    def snapshot_json(self, page: Page | None = None) -> str:
        """Everything a page opened now starts from (``page``: which team it looks at)."""
        overview = page is not None and page.overview
        team = page.team if page is not None and page.team is not None else (
            None if overview else self.follower.team)
        tp = self.teams.get(team) if team is not None and not overview else None
        latest = ",".join(f"{json.dumps(k)}:{v}" for k, v in tp.latest.items()) if tp else ""
        battery = json.dumps(self.battery_of(team) if not overview else [], allow_nan=False)
        view = None if page is None or page.team is None else page.team
        conflict = self._conflict_json.get(view) or self._conflict_text(view)
        fields = {k: [p for p, _ in v] for k, v in PLOT_FIELDS.items()}
        return (f'{{"latest":{{{latest}}},"gateways":{self.gateways_json()},'
                f'"battery":{battery},"server_time_ms":{self._wall() * 1000},'
                f'"stale_ms":{STALE_MS},"status":{json.dumps(self.status)},'
                f'"conflict":{conflict},"team":{json.dumps(team)},'
                f'"overview":{"true" if overview else "false"},'
                f'"robots":{self.robots_json()},"fields":{json.dumps(fields)},'
                f'"history_s":{HISTORY_S},"step_ms":{PLOT_STEP_MS}}}')
