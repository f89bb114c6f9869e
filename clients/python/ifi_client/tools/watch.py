"""``ifi-watch``: a live terminal view of a robot's telemetry (works over SSH), or JSON lines.

The view redraws in place with plain ANSI escapes (no curses, so it also works in a dumb pipe
to ``less -R``), at most 20 times a second however fast packets arrive, and fits the terminal
it is drawn on: its size is read at every redraw (and a resize redraws at once), the sixteen
PWMs go in two columns where they fit, and every line is cut to the width. Every string that
came over the network goes through ``clean`` first: a health message whose name holds escape
codes must not retitle the window or clear the screen, nor a map's label reverse the line.

What a user must not miss stays on screen, not in a line the next redraw erases: that no
gateway is found, that two Zenoh sessions publish for the team shown (with the ``--gateway``
that pins one), and that the gateway is gone (its line greyed, as the web page does).

``--all`` shows every robot heard instead, one line each (``AllView``, from the same table as
ifi-web's overview, ``follow.Robots``): team, mode, batteries with a short trend, rate, age,
gateway and alarms, the live robots first and the stale ones greyed after them.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import signal
import sys
import threading
import time
import unicodedata
from collections.abc import Sequence
from typing import Any

import zenoh

from ifi_client.client import Client
from ifi_client.client.client import CONFLICT_WINDOW_S
from ifi_client.client.session import add_tool_arguments
from ifi_client.protocol import keys
from ifi_client.protocol.keys import GatewayKey
from ifi_client.protocol.messages import (
    ExtendedFrame,
    Frame,
    Health,
    LegacyFrame,
    Message,
    OiFrame,
    StatusFrame,
    json_dict,
)
from ifi_client.tools.args import OneLineParser, int_range, run
from ifi_client.tools.connect import client_for_tool
from ifi_client.tools.follow import Card, GatewaySeen, Robots
from ifi_client.tools.maparg import add_map_argument, load_map_arg, named_lines, use_maps
from ifi_client.tools.text import clean_text

STALE_AFTER_S = 1.0
HEALTH_STALE_S = 3.0  # health comes once a second: silent this long, the gateway is gone
REDRAW_S = 0.05
MAX_GATEWAYS = 16  # gateways kept (health, clock offsets, liveliness), one per name
DATING_S = 2.0  # at start, how long frames wait for a health message to date them
NOTHING_HEARD_S = 3.0  # no gateway found, said after this long (on stderr with --json)
EXIT_INTERRUPTED = 130
DEFAULT_SIZE = (80, 24)  # where the output is not a terminal

GREY = "\x1b[90m"
RESET = "\x1b[0m"
_ESCAPE = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def clean(value: object) -> str:
    """A string from the network, safe for a terminal: control, format and separator
    characters (ESC, BEL, C1 codes, bidi overrides, U+2028) dropped."""
    return clean_text(str(value))


def _width(c: str) -> int:
    return 2 if unicodedata.east_asian_width(c) in ("W", "F") else 1


def visible_len(line: str) -> int:
    """How many columns ``line`` takes on screen (its escapes take none)."""
    return sum(_width(c) for c in _ESCAPE.sub("", line))


def fit(line: str, width: int) -> str:
    """``line`` cut to ``width`` columns on screen, ending in an ellipsis; escapes kept, and
    closed if it was cut."""
    if visible_len(line) <= width:
        return line
    out: list[str] = []
    used = pos = 0
    for m in [*_ESCAPE.finditer(line), None]:
        for c in line[pos:m.start() if m is not None else len(line)]:
            if used + _width(c) > width - 1:
                return "".join(out) + "…" + RESET
            out.append(c)
            used += _width(c)
        if m is None:
            break
        out.append(m.group())
        pos = m.end()
    return "".join(out)


def to_json(msg: Message) -> str:
    return json.dumps(json_dict(msg), separators=(",", ":"))


def bar(value: int, width: int = 24, centre: bool = True) -> str:
    """A text bar for a 0-255 value; centred on 127 for PWMs and axes."""
    if not centre:
        n = round(value / 255 * width)
        return "#" * n + "." * (width - n)
    half = width // 2
    off = round((value - 127) / 127 * half)
    off = max(-half, min(half, off))
    left = "." * (half + min(off, 0)) + "<" * -min(off, 0)
    right = ">" * max(off, 0) + "." * (half - max(off, 0))
    return left + "|" + right


def led(on: bool, colour: str) -> str:
    codes = {"green": "32", "red": "31"}
    return f"\x1b[{codes[colour]}m●\x1b[0m" if on else "○"


class View:
    """What the screen shows. Ages are wall-clock seconds since a frame was read: a frame
    handed over from a gateway's cache at start counts from when the gateway read it
    (``rx_time_ns`` moved onto our clock by the smallest health-arrival difference seen), so
    old data from a stopped source is STALE from the first screen, not live for a second.

    ``sources`` (the client's ``Sources``) says which Zenoh sessions publish for the team on
    screen, and what a pin refused; ``prefix`` names where gateways are looked for."""

    named_from: Client | None = None  # where named values come from (the team's map)

    def __init__(self, sources: Any = None, prefix: str = keys.DEFAULT_PREFIX) -> None:
        self.latest: dict[str, Frame] = {}
        self.sources = sources
        self.prefix = prefix
        self.healths: dict[str, tuple[Health, float]] = {}  # name: newest, monotonic arrival
        self.alive: dict[str, bool] = {}  # name: its liveliness token is there
        self.last_rx = 0.0  # time.time() the newest frame counts as read
        self.offsets: dict[str, tuple[int, collections.deque[float]]] = {}  # name: team, diffs
        self.lock = threading.Lock()
        self.changed = threading.Event()
        self.started = time.monotonic()

    def _read_at(self, frame: Frame, now: float) -> float:
        diffs = [min(d) for team, d in self.offsets.values() if team == frame.team and d]
        if not diffs or not isinstance(frame.rx_time_ns, int) or frame.rx_time_ns <= 0:
            return now
        return min(now, frame.rx_time_ns / 1e9 + min(diffs))

    def on_frame(self, msg: Message) -> None:
        if isinstance(msg, Frame):
            with self.lock:
                self.latest[msg.FRAME] = msg
                self.last_rx = max(self.last_rx, self._read_at(msg, time.time()))
            self.changed.set()

    def _room_for(self, name: str, table: dict[str, Any]) -> bool:
        return name in table or len(table) < MAX_GATEWAYS

    def on_health(self, h: Health) -> None:
        now = time.time()
        with self.lock:
            if not self._room_for(h.name, self.healths):
                gone = [n for n in self.healths if not self.alive.get(n)]
                if not gone:
                    return
                del self.healths[min(gone, key=lambda n: self.healths[n][1])]
            self.healths[h.name] = (h, time.monotonic())
            if isinstance(h.time_ns, int) and h.time_ns > 0 and isinstance(h.team, int) and (
                    self._room_for(h.name, self.offsets)):
                first = h.name not in self.offsets
                entry = self.offsets.setdefault(h.name, (h.team, collections.deque(maxlen=10)))
                if entry[0] != h.team:
                    entry = self.offsets[h.name] = (h.team, collections.deque(maxlen=10))
                entry[1].append(now - h.time_ns / 1e9)
                if first and self.latest:  # frames came before this health: date them now
                    self.last_rx = min(self.last_rx, max(self._read_at(f, self.last_rx)
                                                         for f in self.latest.values()))
        self.changed.set()

    def on_token(self, name: str, alive: bool) -> None:
        """A gateway's liveliness token came or went."""
        with self.lock:
            if alive and not self._room_for(name, self.alive):
                return
            self.alive[name] = alive
        self.changed.set()

    # -- drawing -------------------------------------------------------------------------------

    def _gateway_for(self, team: int | None) -> tuple[Health, float] | None:
        """The gateway serving the team on screen (its newest health), else the newest."""
        entries = sorted(self.healths.values(), key=lambda e: e[1], reverse=True)
        return next((e for e in entries if e[0].team == team), entries[0] if entries else None)

    def _conflict_lines(self, team: int | None) -> list[str]:
        src = self.sources
        if src is None or team is None:
            return []
        if src.pin is not None:
            ignored = f"; {src.rejected} messages from other sessions ignored" if (
                src.rejected) else ""
            return [f"{GREY}pinned to gateway {clean(src.pin)}{ignored}{RESET}"]
        sessions = src.sessions(team)
        if len(sessions) < 2:
            return []
        now = time.monotonic()
        names = sorted(clean(h.name) for h, at in self.healths.values()
                       if h.team == team and now - at <= CONFLICT_WINDOW_S + HEALTH_STALE_S)
        named = ", ".join(names) if names else "names unknown"
        more = len(sessions) - len(names)
        if more > 0 and names:
            named += f" and {more} session{'s' if more > 1 else ''} with no health"
        return [f"\x1b[43;30m {len(sessions)} Zenoh sessions publish for team {team}: {named} "
                f"\x1b[0m", "  their values mix on this screen: pin one with --gateway NAME"]

    def _gateway_lines(self, team: int | None, age: float | None) -> list[str]:
        entry = self._gateway_for(team)
        if entry is None:
            if time.monotonic() - self.started < NOTHING_HEARD_S:
                return []
            return [f"\x1b[33mno gateway found\x1b[0m (nothing under {clean(self.prefix)}/"
                    f"gateway/ for {NOTHING_HEARD_S:.0f} s): is ifi-gateway running, on this "
                    f"network, with this --prefix?"]
        h, at = entry
        silent = time.monotonic() - at
        gone = self.alive.get(h.name) is False or silent > HEALTH_STALE_S
        rates = " ".join(f"{clean(k)} {v:.1f}/s" for k, v in h.rates_hz.items() if v)
        first = (f"gateway {clean(h.name)}  {clean(h.source)} [{clean(h.source_state)}]  mode "
                 f"{clean(h.detected_mode) or '?'}  {rates or 'no packets'}")
        second = (f"  discarded {h.bytes_discarded} B  resyncs {h.resyncs}  reconnects "
                  f"{h.reconnects}  teams {list(h.teams_seen)}")
        if gone:  # its last word, not the present: greyed, as the web page does
            why = ("its liveliness token went away" if self.alive.get(h.name) is False
                   else "no health")
            return [f"{GREY}{first}{RESET}",
                    f"{GREY}{second}{RESET}  \x1b[31mgone: {why}, last heard {silent:.0f} s "
                    f"ago{RESET}"]
        lines = [first, second]
        if age is None and not self.latest and silent <= HEALTH_STALE_S and (
                time.monotonic() - self.started > NOTHING_HEARD_S):
            lines.append(f"\x1b[33mgateway {clean(h.name)} is up, but no frames arrived"
                         + (f" for team {team}" if team is not None else "") + RESET)
        return lines

    def render(self, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]) -> list[str]:
        """The screen for a terminal of ``width`` x ``height``: at most ``height - 1`` lines
        (the last line stays free, so nothing scrolls), none wider than ``width``."""
        with self.lock:
            latest = dict(self.latest)
            age = max(0.0, time.time() - self.last_rx) if self.last_rx else None
            frame = next(iter(self.latest.values()), None)
            if (age is not None and frame is not None and time.monotonic() - self.started
                    < DATING_S and not any(t == frame.team for t, _ in self.offsets.values())):
                age = None  # cached frames at start: no "live" before they can be dated
            team = frame.team if frame is not None else None
            head = [*self._conflict_lines(team), *self._gateway_lines(team, age)]
        title = "ifi-watch"
        if frame is not None:
            title += f"  team {frame.team}  channel {frame.channel}"
        if age is None:
            title += "  \x1b[33mwaiting for data\x1b[0m"
        elif age > STALE_AFTER_S:
            title += f"  \x1b[41;97m STALE: no data for {age:.0f} s \x1b[0m"
        else:
            title += "  \x1b[32mlive\x1b[0m"
        lines = [title, *head, ""]
        oi = latest.get("oi")
        if isinstance(oi, OiFrame):
            w = 16 if width >= 84 else 12
            for n, p in enumerate(oi.ports, 1):
                buttons = "".join(c if on else "-" for c, on in
                                  zip("TOab", (p.trigger, p.top, p.aux1, p.aux2)))
                lines.append(f"port {n}  x {p.x:3d} {bar(p.x, w)}  y {p.y:3d} {bar(p.y, w)}"
                             f"  wheel {p.wheel:3d}  aux {p.aux:3d}  [{buttons}]")
        leg = latest.get("legacy")
        ext = latest.get("extended")
        st = latest.get("status")
        pwms: list[int] = list(leg.pwm) if isinstance(leg, LegacyFrame) else []
        if isinstance(ext, ExtendedFrame):
            pwms = (pwms or [127] * 14) + [ext.pwm15, ext.pwm16]
        cells = [f"PWM {i:2d} {v:3d} {bar(v)}" for i, v in enumerate(pwms, 1)]
        if cells and width >= 2 * len(cells[0]) + 4:  # two columns: 1-8 beside 9-16
            rows = (len(cells) + 1) // 2
            cells = [cells[i] + ("    " + cells[i + rows] if i + rows < len(cells) else "")
                     for i in range(rows)]
        lines += cells
        rc = st or ext or leg
        if rc is not None and hasattr(rc, "leds"):
            leds = rc.leds  # type: ignore[attr-defined]
            lines.append("")
            lines.append(
                f"PWM1 {led(leds.pwm1_green, 'green')}{led(leds.pwm1_red, 'red')}  "
                f"PWM2 {led(leds.pwm2_green, 'green')}{led(leds.pwm2_red, 'red')}  "
                f"relay1 {led(leds.relay1_green, 'green')}{led(leds.relay1_red, 'red')}  "
                f"relay2 {led(leds.relay2_green, 'green')}{led(leds.relay2_red, 'red')}  "
                f"switches {led(leds.switch1, 'green')}{led(leds.switch2, 'green')}"
                f"{led(leds.switch3, 'green')}")
            flags = rc.aux_flags  # type: ignore[attr-defined]
            alarms = [name for name, on in flags._asdict().items() if on and name != "valid_rx"]
            rx = "valid RX" if flags.valid_rx else "\x1b[31mno RX\x1b[0m"
            lines.append(f"{rx}  " + (" ".join(f"\x1b[41;97m {a.upper()} \x1b[0m"
                                               for a in alarms) or "no alarms"))
        if isinstance(st, StatusFrame):
            lines.append(f"main battery {st.main_battery_volts:5.2f} V ({st.main_battery_raw})  "
                         f"backup {st.backup_battery_volts:5.2f} V  RC version {st.rc_version}")
            lines.append(f"errors: master {st.master_error}  user {st.user_error}  warning "
                         f"{st.user_warning}")
        if isinstance(ext, ExtendedFrame):
            lines.append(f"user bytes {list(ext.user_bytes)}  breakers tripped "
                         f"{list(ext.breakers_tripped) or 'none'}"
                         + ("  \x1b[41;97m BREAKER \x1b[0m" if ext.breaker_alarm else ""))
        if self.named_from is not None:  # the map's named values, beside the raw ones
            lines += [clean(line) for line in named_lines(self.named_from, latest.values())]
        room = max(1, height - 1)
        if len(lines) > room:  # the top matters most: cut the bottom, and say so
            cut = len(lines) - room + 1
            more = f"{GREY}… {cut} more lines: make the terminal taller{RESET}"
            lines = [*lines[:room - 1], more]
        return [fit(line, width) for line in lines]


SPARKS = "▁▂▃▄▅▆▇█"
TREND_POINTS = 8  # the last 16 s of the minute's trend fit one line


def spark(values: Sequence[float], lo: float = 6.0, hi: float = 14.0) -> str:
    """A few volts as block characters, on the battery plot's 6-14 V scale."""
    return "".join(SPARKS[max(0, min(7, int((v - lo) / (hi - lo) * 8)))] for v in values)


class AllView(View):
    """``--all``: every robot heard, one line each, live robots first (``follow.Robots``)."""

    def __init__(self, sources: Any = None, prefix: str = keys.DEFAULT_PREFIX) -> None:
        super().__init__(sources, prefix)
        self.robots = Robots(stale_s=STALE_AFTER_S)

    def on_frame(self, msg: Message) -> None:
        if isinstance(msg, Frame):
            now = time.time()
            with self.lock:
                self.robots.on_frame(msg, self._read_at(msg, now), now)
                self.last_rx = max(self.last_rx, now)
            self.changed.set()

    def cards(self, now: float | None = None) -> list[Card]:
        now = time.time() if now is None else now
        mono = time.monotonic()
        with self.lock:
            self.robots.expire(now)
            seen = [GatewaySeen(h.name, h.team if isinstance(h.team, int) else None,
                                self.alive.get(h.name) is not False
                                and mono - at <= HEALTH_STALE_S,
                                h.source_state, h.detected_mode, at)
                    for h, at in self.healths.values()]
            return self.robots.cards(now, seen)

    def line(self, card: Card, now: float) -> str:
        def volts(v: float | None) -> str:
            return f"{v:5.2f} V" if v is not None else "    - V"

        age = max(0.0, now - card.last_at)
        alarms = " ".join(f"\x1b[41;97m {a.upper()} \x1b[0m" for a in card.alarms)
        gw = (f"{clean(card.gateway)} {card.link}" if card.gateway is not None
              else "no gateway health")
        state = "STALE" if card.stale else "live "
        text = (f"team {card.team:<4d}  {state}  {card.mode:<2}  main {volts(card.main_volts)} "
                f"{spark(card.trend[-TREND_POINTS:]):<{TREND_POINTS}}  backup "
                f"{volts(card.backup_volts)}  {card.rate_hz:5.1f}/s  {age:5.1f} s  ")
        if card.stale:  # its last word, greyed, as the overview page does
            text = f"{GREY}{text}{RESET}"
        # Alarms before the gateway: on a narrow terminal the name is what gets cut.
        return text + (f"{alarms}  " if alarms else "") + (f"{GREY}{gw}{RESET}" if card.stale
                                                           else gw)

    def render(self, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]) -> list[str]:
        now = time.time()
        cards = self.cards(now)
        live = sum(not c.stale for c in cards)
        title = f"ifi-watch --all  {len(cards)} robots, {live} live"
        if not cards:
            title += "  \x1b[33mwaiting for data\x1b[0m"
        lines = [title, ""]
        if not cards and time.monotonic() - self.started > NOTHING_HEARD_S:
            lines.insert(1, f"\x1b[33mno robot heard\x1b[0m (nothing under "
                            f"{clean(self.prefix)}/ for {NOTHING_HEARD_S:.0f} s): is "
                            f"ifi-gateway running, on this network, with this --prefix?")
        rows = [self.line(c, now) for c in cards]
        room = max(1, height - 1) - len(lines)
        if len(rows) > room:  # the live robots come first: cut the bottom, and say so
            cut = len(rows) - room + 1
            rows = [*rows[:room - 1], f"{GREY}… {cut} more robots: make the terminal "
                                      f"taller{RESET}"]
        return [fit(line, width) for line in lines + rows]


def terminal_size(out: Any) -> tuple[int, int]:
    """The terminal's columns and rows, or DEFAULT_SIZE where ``out`` is not one."""
    try:
        size = os.get_terminal_size(out.fileno())
    except (OSError, ValueError, AttributeError):
        return DEFAULT_SIZE
    return (size.columns or DEFAULT_SIZE[0], size.lines or DEFAULT_SIZE[1])


def main(argv: Sequence[str] | None = None) -> int:
    return run("ifi-watch", lambda: _main(argv))


def _main(argv: Sequence[str] | None) -> int:
    ap = OneLineParser(prog="ifi-watch", description="live view of ifi-gateway data")
    ap.add_argument("--json", action="store_true", help="print messages as JSON lines")
    ap.add_argument("--all", action="store_true",
                    help="every robot heard, one line each (not with --json)")
    ap.add_argument("--frames", default="*", choices=("*", "oi", "legacy", "extended", "status",
                                                      "raw"),
                    help="with --json: which messages (default every frame kind)")
    ap.add_argument("--count", type=int_range(0, 2**63 - 1, "--count"), default=0,
                    help="with --json: stop after N messages (Ctrl-C before that exits 130)")
    add_tool_arguments(ap)
    add_map_argument(ap)
    args = ap.parse_args(argv)
    if args.all and args.json:
        ap.error("--all is a view: not with --json")
    team_map = load_map_arg("ifi-watch", args)
    client = client_for_tool("ifi-watch", args)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        use_maps(client, team_map, args.team)
        return _run_json(client, args, stop) if args.json else _run_view(client, args, stop)
    finally:
        client.close()


def _run_json(client: Client, args: argparse.Namespace, stop: threading.Event) -> int:
    sub = client.subscribe(args.frames, team=args.team)
    n = 0
    out = sys.stdout
    started = time.monotonic()
    told = False
    try:
        while not stop.is_set():
            msg = sub.get(timeout=0.2)
            if msg is None:
                if not n and not told and time.monotonic() - started > NOTHING_HEARD_S:
                    told = True
                    _say_nothing_heard(client, args)
                continue
            if told and not n:
                print("ifi-watch: data arrived", file=sys.stderr, flush=True)
            out.write(to_json(msg) + "\n")
            out.flush()
            n += 1
            if args.count and n >= args.count:
                return 0
    except BrokenPipeError:
        return 0
    # Stopped by a signal: short of --count is not the complete answer a script asked for.
    return EXIT_INTERRUPTED if args.count else 0


def _say_nothing_heard(client: Client, args: argparse.Namespace) -> None:
    key = client.key(args.frames, args.team)
    try:
        names = client.gateways(timeout=1.0)
    except Exception:  # a query failing must not stop the wait
        names = []
    if names:
        what = (f"gateway {', '.join(clean(n) for n in names)} is up but nothing arrived on "
                f"{key}")
    else:
        what = f"no gateway found (no liveliness token under {args.prefix}/gateway/)"
    print(f"ifi-watch: {what} after {NOTHING_HEARD_S:.0f} s; still waiting", file=sys.stderr,
          flush=True)


def _run_view(client: Client, args: argparse.Namespace, stop: threading.Event) -> int:
    view = (AllView if args.all else View)(client.sources, client.prefix)
    view.named_from = client
    # The view says a conflict itself, on screen: a line on stderr would be drawn over.
    client.sources.on_conflict = None
    client.subscribe("*", team=args.team, callback=view.on_frame)
    client.subscribe_health(view.on_health)
    prefix = client.prefix

    def on_token(sample: zenoh.Sample) -> None:
        parsed = keys.parse_key(prefix, str(sample.key_expr))
        if isinstance(parsed, GatewayKey) and not parsed.health:
            view.on_token(parsed.name, sample.kind == zenoh.SampleKind.PUT)

    tokens = client.session.liveliness().declare_subscriber(keys.token_key(prefix), on_token,
                                                            history=True)
    resized = threading.Event()
    if hasattr(signal, "SIGWINCH"):  # not on Windows: there the size is read at each redraw
        def on_resize(*_: object) -> None:
            resized.set()
            view.changed.set()

        signal.signal(signal.SIGWINCH, on_resize)
    out = sys.stdout
    out.write("\x1b[?25l\x1b[2J")
    size = terminal_size(out)
    try:
        while not stop.is_set():
            view.changed.wait(0.5)
            view.changed.clear()
            now = terminal_size(out)
            clear = "\x1b[2J" if resized.is_set() or now != size else ""
            resized.clear()
            size = now
            lines = view.render(*size)
            out.write(clear + "\x1b[H" + "\x1b[K\n".join(lines) + "\x1b[K\n\x1b[J")
            out.flush()
            stop.wait(REDRAW_S)
    finally:
        out.write("\x1b[?25h\n")
        out.flush()
        try:
            tokens.undeclare()
        except zenoh.ZError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
