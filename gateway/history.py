"""The last minutes of every frame key, kept by the gateway and served to time-range queries.

A page or tool that starts late asks for what happened before it looked:
``get("ifi/1234/status?_time=[now(-2m)..]")`` is answered with every status frame the
gateway published in the last two minutes, oldest first. The time range is Zenoh's selector
parameter ``_time`` (the syntax of Zenoh's ``TimeRange``; ``parse_time_range`` reads it, since
the Python API has no parser of its own).

One entry a packet: (read time, team, kind, frame message, raw message), so the store costs
one append on the live path. Bounded twice: by count (``seconds`` times ``MAX_RATE``, the most
packets a second a 19200-baud line can carry), so a replay at ``--speed max`` or a flood of
teams cannot grow it further, and by age (``seconds``), which ``prune`` applies: the gateway
calls it once a second from its health thread, so the reader pays for nothing but the append.
At 40 packets a second the default 5 minutes hold 12,000 packets (and up to a second more
until the next prune), about 9 MB (a packet's two messages are about 580 bytes); the count
bound caps it near 17 MB whatever arrives.

Pure: no Zenoh, no clock of its own (times come in with each call); the reader and the health
thread may share it.
"""

from __future__ import annotations

import math
import re
import threading
from collections import deque
from collections.abc import Callable, Iterator
from datetime import datetime
from typing import NamedTuple

from ifi_client.protocol import keys

DEFAULT_SECONDS = 300.0
MAX_RATE = 75  # packets a second: 19200 baud, 10 bits a byte, 26 bytes a packet is 73.8
MAX_RANGE_TEXT = 120  # a ``_time`` value longer than this is not a time range
REFILL_S = 15.0  # the reply budget earns back one whole store in this long (ReplyBudget)

_UNITS_NS = {"ns": 1, "n": 1, "u": 1_000, "us": 1_000, "µs": 1_000, "ms": 1_000_000,
             "s": 1_000_000_000, "m": 60_000_000_000, "h": 3_600_000_000_000,
             "d": 86_400_000_000_000, "w": 604_800_000_000_000}
_DURATION = re.compile(r"^([+-]?(?:\d+(?:\.\d*)?|\.\d+))\s*(ns|n|us|u|µs|ms|s|m|h|d|w)$")


class TimeRangeError(ValueError):
    """A ``_time`` parameter that is not a time range."""


class TimeRange(NamedTuple):
    """Inclusive bounds in ns of the wall clock (``time.time_ns``)."""

    start_ns: int
    end_ns: int

    def __contains__(self, t: object) -> bool:
        return isinstance(t, int) and self.start_ns <= t <= self.end_ns


def _duration_ns(text: str) -> int:
    m = _DURATION.match(text.strip())
    if m is None:
        raise TimeRangeError(f"not a duration: {text!r} (a number and ns, u, ms, s, m, h, d or w)")
    value = float(m.group(1)) * _UNITS_NS[m.group(2)]
    if not math.isfinite(value) or abs(value) > 1e20:
        raise TimeRangeError(f"duration out of range: {text!r}")
    return int(value)


def _instant_ns(text: str, now_ns: int, if_empty: int) -> int:
    text = text.strip()
    if not text:
        return if_empty
    if text.startswith("now(") and text.endswith(")"):
        inner = text[4:-1].strip()
        return now_ns + (_duration_ns(inner) if inner else 0)
    try:
        when = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise TimeRangeError(f"not a time: {text!r} (now(-5m), or an RFC 3339 time)") from None
    if when.tzinfo is None:
        raise TimeRangeError(f"a time needs its zone: {text!r}")
    return int(when.timestamp() * 1e9)


def parse_time_range(text: str, now_ns: int) -> TimeRange:
    """Zenoh's time range syntax: ``[start..end]`` with ``[``/``]`` for an inclusive or
    exclusive start and ``]``/``[`` for an inclusive or exclusive end, either bound empty
    (unbounded), ``now(±duration)`` or an RFC 3339 time; or ``[start;duration]``."""
    text = text.strip()
    if len(text) > MAX_RANGE_TEXT or len(text) < 2:
        raise TimeRangeError("not a time range: expected [start..end], e.g. [now(-5m)..]")
    opening, body, closing = text[0], text[1:-1], text[-1]
    if opening not in "[]" or closing not in "[]":
        raise TimeRangeError(f"not a time range: {text[:40]!r} (brackets [ ] around it)")
    if ".." in body:
        first, _, second = body.partition("..")
        start = _instant_ns(first, now_ns, -(2**63))
        end = _instant_ns(second, now_ns, 2**63 - 1)
    elif ";" in body:
        first, _, length = body.partition(";")
        start = _instant_ns(first, now_ns, -(2**63))
        end = start + _duration_ns(length)
    else:
        raise TimeRangeError(f"not a time range: {text[:40]!r} (start..end or start;duration)")
    if opening == "]":
        start += 1
    if closing == "[":
        end -= 1
    return TimeRange(start, end)


class Entry(NamedTuple):
    """One packet as ``between`` reads it (stored as a plain tuple of the same fields)."""

    t_ns: int
    team: int
    kind: str
    frame: bytes
    raw: bytes


class History:
    """The packets published in the last ``seconds``, at most ``seconds * MAX_RATE``, and the
    budget its answers are sent within (``budget``, ``ReplyBudget.for_store``)."""

    def __init__(self, seconds: float = DEFAULT_SECONDS) -> None:
        self.seconds = seconds
        self._window_ns = int(seconds * 1e9)
        self.capacity = max(1, int(seconds * MAX_RATE))
        self._entries: deque[tuple[int, int, str, bytes, bytes]] = deque(maxlen=self.capacity)
        self._prune_lock = threading.Lock()
        self.budget = ReplyBudget.for_store(self)

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, t_ns: int, team: int, kind: str, frame: bytes, raw: bytes) -> None:
        """One packet, on the live path: one append (the count bound drops the oldest)."""
        self._entries.append((t_ns, team, kind, frame, raw))

    def prune(self, now_ns: int) -> int:
        """Drop what is older than the window at ``now_ns``; how many went. Safe beside
        ``add`` on another thread: a deque's append and popleft each hold the GIL."""
        oldest = now_ns - self._window_ns
        entries = self._entries
        dropped = 0
        with self._prune_lock:
            while entries and entries[0][0] < oldest:
                entries.popleft()
                dropped += 1
        return dropped

    def forget(self, team: int) -> None:
        """A team the gateway no longer keeps (``MAX_TEAMS``): its packets go too."""
        with self._prune_lock:  # list() copies in one step, whatever another thread does
            kept = [e for e in list(self._entries) if e[1] != team]
            self._entries = deque(kept, maxlen=self.capacity)

    def between(self, when: TimeRange, wanted: Callable[[str], bool],
                prefix: str) -> Iterator[tuple[str, bytes]]:
        """(key, payload) of every message in ``when`` whose key ``wanted`` accepts, oldest
        first: a packet's frame on ``<prefix>/<team>/<kind>`` and its raw twin on
        ``<prefix>/<team>/raw``."""
        answers: dict[tuple[int, str], tuple[str | None, str | None]] = {}
        for e in map(Entry._make, list(self._entries)):  # a snapshot: the reader appends
            if not when.start_ns <= e.t_ns <= when.end_ns:
                continue
            pair = answers.get((e.team, e.kind))
            if pair is None:
                frame_key = keys.frame_key(prefix, e.kind, e.team)
                raw_key = keys.frame_key(prefix, keys.RAW, e.team)
                pair = (frame_key if wanted(frame_key) else None,
                        raw_key if wanted(raw_key) else None)
                answers[(e.team, e.kind)] = pair
            if pair[0] is not None:
                yield pair[0], e.frame
            if pair[1] is not None:
                yield pair[1], e.raw


class ReplyBudget:
    """How many history replies the gateway sends: a token bucket of ``rate`` replies a
    second, at most ``burst`` at once. A query's answer is taken whole or refused whole, so a
    laptop asking for the whole store again and again costs a bounded share of the gateway's
    time (answering runs under the GIL the reader needs) and never a partial history. Safe
    from several threads (Zenoh answers queries on its own)."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate = rate
        self.burst = burst
        self._tokens = float(burst)
        self._at: float | None = None
        self._lock = threading.Lock()

    @classmethod
    def for_store(cls, store: History) -> ReplyBudget:
        """Two whole stores at once (each packet is two messages), then one every
        ``REFILL_S``: about 3,000 replies a second for the default 5 minutes."""
        whole = 2 * store.capacity
        return cls(whole / REFILL_S, 2 * whole)

    def take(self, n: int, now_s: float) -> bool:
        """Spend ``n`` replies at ``now_s`` (a monotonic clock) if the bucket holds them."""
        with self._lock:
            if self._at is not None:
                self._tokens = min(self.burst, self._tokens + (now_s - self._at) * self.rate)
            self._at = now_s
            if n > self._tokens:
                return False
            self._tokens -= n
            return True
