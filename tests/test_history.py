"""The gateway's history store and Zenoh's time-range syntax, as pure functions."""

from __future__ import annotations

import threading
from datetime import datetime, timezone

import pytest

from gateway.history import (
    MAX_RATE,
    REFILL_S,
    History,
    ReplyBudget,
    TimeRange,
    TimeRangeError,
    parse_time_range,
)

S = 1_000_000_000
NOW = 1_800_000_000 * S


@pytest.mark.parametrize(("text", "start", "end"), [
    ("[now(-5m)..]", NOW - 300 * S, 2**63 - 1),
    ("[now(-2m)..now(-30s)]", NOW - 120 * S, NOW - 30 * S),
    ("[now(-1.5h)..now()]", NOW - 5400 * S, NOW),
    ("]now(-10s)..now(-5s)[", NOW - 10 * S + 1, NOW - 5 * S - 1),
    ("[..now(-250ms)]", -(2**63), NOW - 250_000_000),
    ("[now(-1m);30s]", NOW - 60 * S, NOW - 30 * S),
    ("[now(-7u)..]", NOW - 7_000, 2**63 - 1),
    ("[2027-01-15T08:00:00Z..2027-01-15T08:00:01+00:00]",
     int(datetime(2027, 1, 15, 8, tzinfo=timezone.utc).timestamp()) * S,
     int(datetime(2027, 1, 15, 8, tzinfo=timezone.utc).timestamp()) * S + S),
])
def test_time_ranges_read_as_zenoh_writes_them(text: str, start: int, end: int) -> None:
    assert parse_time_range(text, NOW) == TimeRange(start, end)


@pytest.mark.parametrize("text", [
    "", "now(-5m)", "[now(-5m)", "(now(-5m)..)", "[now(-5x)..]", "[yesterday..]",
    "[now(-nan s)..]", "[now(-1e400s)..]", "[now(-99999999999999999999999w)..]",
    "[2027-01-15T08:00:00..]",  # no zone: whose 08:00?
    "[now(-5m)," + "9" * 200 + "]", "[now(-5m)]",
])
def test_anything_else_is_refused_in_words(text: str) -> None:
    with pytest.raises(TimeRangeError):
        parse_time_range(text, NOW)


def _fill(h: History, n: int, every_ns: int, teams: tuple[int, ...] = (1234,)) -> None:
    for i in range(n):
        team = teams[i % len(teams)]
        h.add(i * every_ns, team, "status", b"f%d" % i, b"r%d" % i)


def test_what_ages_out_is_dropped_at_each_prune() -> None:
    h = History(seconds=10)
    _fill(h, 400, S // 40)  # 10 s at 40 Hz
    assert h.prune(10 * S) == 0
    assert len(h) == 400
    h.add(20 * S, 1234, "status", b"late", b"r")
    assert len(h) == 401  # adding drops only what the count bound must
    assert h.prune(20 * S) == 400
    assert [p for _, p in h.between(TimeRange(0, 2**62), lambda k: True, "ifi")] == [
        b"late", b"r"]


def test_the_count_bound_holds_whatever_the_rate() -> None:
    h = History(seconds=2)
    _fill(h, 10_000, 1)  # a replay at top speed: 10,000 packets in 10 µs
    assert len(h) == h.capacity == 2 * MAX_RATE
    got = list(h.between(TimeRange(0, 2**62), lambda k: True, "ifi"))
    assert got[0] == ("ifi/1234/status", b"f%d" % (10_000 - 2 * MAX_RATE))  # the newest kept


def test_between_answers_the_range_and_the_keys_asked_oldest_first() -> None:
    h = History(seconds=60)
    for i, kind in enumerate(["status", "legacy", "extended", "status"]):
        h.add(i * S, 1234, kind, b"f%d" % i, b"r%d" % i)
    h.add(4 * S, 99, "status", b"other", b"other-raw")
    status = list(h.between(TimeRange(0, 10 * S), lambda k: k == "ifi/1234/status", "ifi"))
    assert status == [("ifi/1234/status", b"f0"), ("ifi/1234/status", b"f3")]
    raw = list(h.between(TimeRange(1 * S, 2 * S), lambda k: k.endswith("/raw"), "ifi"))
    assert raw == [("ifi/1234/raw", b"r1"), ("ifi/1234/raw", b"r2")]
    assert list(h.between(TimeRange(5 * S, 9 * S), lambda k: True, "ifi")) == []


def test_a_forgotten_team_leaves_the_history_too() -> None:
    h = History(seconds=60)
    _fill(h, 30, S // 40, teams=(1, 2, 3))
    h.forget(2)
    teams = {k.split("/")[1] for k, _ in h.between(TimeRange(0, S), lambda k: True, "ifi")}
    assert teams == {"1", "3"}
    assert len(h) == 20


def test_pruning_on_another_thread_beside_the_reader_keeps_the_whole_window() -> None:
    """The health thread prunes while the reader adds and forgets: nothing raises, and what
    is left is exactly the window's packets."""
    h = History(seconds=5)  # 40 Hz: the window holds 200 packets, the count bound 375
    step = S // 40
    newest = [0]
    done = threading.Event()
    errors: list[BaseException] = []

    def health() -> None:
        try:
            for _ in range(1_000_000):  # bounded; ends when the reader is done
                if done.is_set():
                    return
                h.prune(newest[0])
        except BaseException as e:  # reported by the assertion below
            errors.append(e)

    thread = threading.Thread(target=health)
    thread.start()
    for i in range(4_000):  # 100 s of packets
        h.add(i * step, 1234, "status", b"f%d" % i, b"r")
        newest[0] = i * step
        if i % 500 == 0:
            h.forget(99)  # copies the store while the other thread prunes
    done.set()
    thread.join(timeout=10)
    assert not errors and not thread.is_alive()
    h.prune(newest[0])
    frames = [p for k, p in h.between(TimeRange(0, 2**62), lambda k: True, "ifi") if p != b"r"]
    assert frames == [b"f%d" % i for i in range(3_999 - 200, 4_000)]


def test_the_reply_budget_takes_whole_answers_and_earns_back_at_its_rate() -> None:
    b = ReplyBudget(rate=100.0, burst=500)
    assert b.take(300, 0.0) and b.take(200, 0.0)
    assert not b.take(1, 0.0)  # spent
    assert not b.take(300, 2.0)  # 200 earned back: a 300-reply answer waits whole
    assert b.take(200, 2.0)
    assert b.take(500, 100.0) and not b.take(1, 100.0)  # never more than the burst


def test_the_budget_for_a_store_allows_two_whole_stores_then_one_every_refill() -> None:
    h = History(seconds=2)  # 150 packets: a whole answer is 300 replies
    b = ReplyBudget.for_store(h)
    assert (b.burst, b.rate) == (600, 300 / REFILL_S)
    assert b.take(300, 0.0) and b.take(300, 0.0) and not b.take(300, 0.0)
    assert b.take(300, REFILL_S)
