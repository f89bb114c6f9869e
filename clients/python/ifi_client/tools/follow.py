"""Which robots are on the network, and which one a tool follows: pure, no session, so the
web hub, ifi-watch and their tests use it without Zenoh.

``TeamFollower`` is for a tool given no team that shows one robot (ifi-web's front page,
ifi-watch; ifi-pty's own gate follows the same rule). ``Robots`` is the table behind the
overview (ifi-web's ``/overview``, ``ifi-watch --all``): one entry per team heard, its newest
frames, a short battery trend and its frame rate, turned into one ``Card`` per robot with its
gateway's state and its alarms. Anyone on the network can publish frames for any team, so the
table is bounded: at most ``MAX_TEAMS`` robots, a robot silent for ``TEAM_KEEP_S`` is
forgotten, and at the cap room is made only from a stale robot, never from a live one.
Clocks are passed in.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from ifi_client.protocol.messages import ExtendedFrame, Frame, OiFrame, StatusFrame

MAX_TEAMS = 16  # robots in the table; a pit or an event's practice field
TEAM_KEEP_S = 600.0  # a robot silent this long is forgotten
STALE_S = 1.5  # no frame for this long: the robot is stale (greyed, sorted last)
TREND_S = 60.0  # the overview's battery trend: the last minute,
TREND_STEP_S = 2.0  # one point every 2 s (30 points)
RATE_WINDOW_S = 2.0  # frames counted over this long for the rate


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


@dataclass(frozen=True)
class GatewaySeen:
    """What the overview needs of a gateway: from its health and its liveliness token."""

    name: str
    team: int | None
    alive: bool
    source_state: str = ""
    detected_mode: str = ""
    heard_at: float = 0.0  # when its newest health arrived (any clock: only compared)


@dataclass
class Robot:
    team: int
    frames: dict[str, Frame] = field(default_factory=dict)  # newest of each kind
    last_at: float = 0.0  # wall seconds the newest frame counts as read
    trend: collections.deque[tuple[float, float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=int(TREND_S / TREND_STEP_S) + 1))
    arrivals: collections.deque[float] = field(default_factory=collections.deque)


@dataclass(frozen=True)
class Card:
    """One robot as the overview shows it. ``stale`` robots come after the live ones."""

    team: int
    channel: int | None
    stale: bool
    last_at: float  # wall seconds its newest frame counts as read
    mode: str  # "RC", "OI" or "?"
    main_volts: float | None
    backup_volts: float | None
    trend: tuple[float, ...]  # main volts over the last minute, oldest first
    alarms: tuple[str, ...]
    rate_hz: float
    gateway: str | None
    link: str  # "connected", "gone" or "no health"
    source_state: str

    def as_dict(self) -> dict[str, Any]:
        return {"team": self.team, "channel": self.channel, "stale": self.stale,
                "last_ms": self.last_at * 1000, "mode": self.mode,
                "main_volts": self.main_volts, "backup_volts": self.backup_volts,
                "trend": list(self.trend), "alarms": list(self.alarms),
                "rate_hz": self.rate_hz, "gateway": self.gateway, "link": self.link,
                "source_state": self.source_state}


def alarms_of(frames: dict[str, Frame]) -> tuple[str, ...]:
    """The alarms a robot's newest frames raise, in a fixed order: low battery, breaker,
    code error, no RX (the same AUX flags the team page lights)."""
    rc = [f for k, f in frames.items() if k != "oi" and hasattr(f, "aux_flags")]
    rc.sort(key=lambda f: f.rx_time_ns)
    flags = rc[-1].aux_flags if rc else None  # type: ignore[attr-defined]
    st = frames.get("status")
    ext = frames.get("extended")
    out = []
    if flags is not None and (flags.dead_main_battery or flags.low_main_battery
                              or flags.low_backup_battery):
        out.append("low battery")
    if isinstance(ext, ExtendedFrame) and (ext.breaker_alarm or ext.breakers_tripped):
        out.append("breaker")
    if (flags is not None and flags.code_violation) or (
            isinstance(st, StatusFrame) and (st.master_error or st.user_error)):
        out.append("code error")
    if flags is not None and not flags.valid_rx:
        out.append("no RX")
    return tuple(out)


def _finite(v: float) -> float | None:
    return v if isinstance(v, float) and math.isfinite(v) else None


class Robots:
    """The robots heard, bounded; see the module's opening for the rules."""

    def __init__(self, limit: int = MAX_TEAMS, keep_s: float = TEAM_KEEP_S,
                 stale_s: float = STALE_S) -> None:
        self.limit = limit
        self.keep_s = keep_s
        self.stale_s = stale_s
        self.robots: dict[int, Robot] = {}
        self.refused = 0  # frames of a new team refused while every robot kept was live

    def __len__(self) -> int:
        return len(self.robots)

    def __contains__(self, team: object) -> bool:
        return team in self.robots

    def teams(self) -> list[int]:
        return sorted(self.robots)

    def on_frame(self, frame: Frame, at: float, now: float) -> Robot | None:
        """A frame read at ``at`` arrived at ``now`` (wall seconds): its robot, or None if it
        was refused (a new team while the table is full of live robots)."""
        robot = self.robots.get(frame.team)
        if robot is None:
            if len(self.robots) >= self.limit:
                stale = [r for r in self.robots.values() if now - r.last_at > self.stale_s]
                if not stale:
                    self.refused += 1
                    return None
                del self.robots[min(stale, key=lambda r: r.last_at).team]
            robot = self.robots[frame.team] = Robot(frame.team)
        robot.frames[frame.FRAME] = frame
        robot.last_at = max(robot.last_at, at)
        robot.arrivals.append(now)
        while robot.arrivals and now - robot.arrivals[0] > RATE_WINDOW_S:
            robot.arrivals.popleft()
        if isinstance(frame, StatusFrame):
            main, backup = frame.main_battery_volts, frame.backup_battery_volts
            if math.isfinite(main) and math.isfinite(backup) and (
                    not robot.trend or at - robot.trend[-1][0] >= TREND_STEP_S):
                robot.trend.append((at, main, backup))
        return robot

    def seed_trend(self, team: int, points: Iterable[tuple[float, float, float]]) -> bool:
        """Fill the robot's trend from before it was first seen here (the gateway's history:
        ``(read at, main, backup)``, wall seconds): points older than its first, one every
        ``TREND_STEP_S``. Whether any was added."""
        robot = self.robots.get(team)
        if robot is None:
            return False
        first = robot.trend[0][0] if robot.trend else math.inf
        older: list[tuple[float, float, float]] = []
        for p in sorted(points):
            if p[0] <= first - TREND_STEP_S and (not older or p[0] - older[-1][0] >= TREND_STEP_S):
                older.append(p)
        if older:
            robot.trend = collections.deque([*older, *robot.trend], maxlen=robot.trend.maxlen)
        return bool(older)

    def expire(self, now: float) -> list[int]:
        """Forget robots silent for ``keep_s`` (``now`` in wall seconds): their teams."""
        old = [t for t, r in self.robots.items() if now - r.last_at > self.keep_s]
        for team in old:
            del self.robots[team]
        return old

    def cards(self, now: float, gateways: Iterable[GatewaySeen] = ()) -> list[Card]:
        """Every robot's card: the live ones first, then the stale, each by team number."""
        by_team: dict[int, list[GatewaySeen]] = {}
        for g in gateways:
            if g.team is not None:
                by_team.setdefault(g.team, []).append(g)
        cards = [self._card(r, now, by_team.get(r.team, [])) for r in self.robots.values()]
        cards.sort(key=lambda c: (c.stale, c.team))
        return cards

    def _card(self, r: Robot, now: float, gateways: list[GatewaySeen]) -> Card:
        # The gateway serving it: a live one first, then the one heard last.
        gw = max(gateways, key=lambda g: (g.alive, g.heard_at), default=None)
        st = r.frames.get("status")
        newest = max(r.frames.values(), key=lambda f: f.rx_time_ns, default=None)
        mode = (gw.detected_mode.upper() if gw is not None and gw.detected_mode in ("rc", "oi")
                else "OI" if isinstance(newest, OiFrame) else "RC" if newest is not None
                else "?")
        stale = now - r.last_at > self.stale_s
        # Stale, the rate is 0 now, whatever the last window held.
        recent = [t for t in r.arrivals if now - t <= RATE_WINDOW_S] if not stale else []
        return Card(
            team=r.team, channel=newest.channel if newest is not None else None,
            stale=stale, last_at=r.last_at, mode=mode,
            main_volts=_finite(st.main_battery_volts) if isinstance(st, StatusFrame) else None,
            backup_volts=(_finite(st.backup_battery_volts) if isinstance(st, StatusFrame)
                          else None),
            trend=tuple(m for t, m, _ in r.trend if now - t <= TREND_S),
            alarms=alarms_of(r.frames), rate_hz=len(recent) / RATE_WINDOW_S,
            gateway=gw.name if gw is not None else None,
            link="no health" if gw is None else "connected" if gw.alive else "gone",
            source_state=gw.source_state if gw is not None else "")
