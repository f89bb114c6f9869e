"""History on open: a real gateway keeps the last minutes of every frame key and answers
time-range queries with them; the Python client reads them back checked and in order."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh
from gwutil import (
    Collector,
    client,
    free_port,
    serve_args,
    start_gateway,
    wait_for,
    zenoh_session,
)

from ifi_client.client import HistoryRefused
from ifi_client.protocol.messages import RawPacket, StatusFrame

pytestmark = pytest.mark.e2e

CAPTURES = Path(__file__).parent / "captures"
CAPTURE = CAPTURES / "rc-frame-order-legacy-extended-legacy-status"


def _expected() -> list[dict]:
    lines = CAPTURE.with_suffix(".expected.jsonl").read_text().splitlines()
    return [d for d in map(json.loads, lines) if "frame" in d]  # the last line: counters


def _replaying(procs: list, tmp_path: Path, *extra: str) -> tuple[int, object]:
    port = free_port()
    start_gateway(procs, tmp_path, serve_args(
        "--replay", str(CAPTURE.with_suffix(".bin")), "--speed", "max", *extra, port=port))
    c = client(port)
    got = Collector()
    c.subscribe("raw", callback=got)  # the replay starts once a subscriber is there
    last = _expected()[-1]["seq"]

    def ended() -> bool:  # at --speed max a subscriber may drop samples: ask the gateway
        m = c.latest("raw", 1234, timeout=1)
        return m is not None and m.seq == last

    wait_for(ended, 20, "the whole replay")
    return port, c


def test_a_late_client_gets_every_packet_of_the_last_minutes_at_once(procs, tmp_path) -> None:
    expected = _expected()
    _, late = _replaying(procs, tmp_path)
    raws = late.history("raw", 1234, since=600)
    assert [r.seq for r in raws] == [e["seq"] for e in expected]
    assert all(isinstance(r, RawPacket) for r in raws)
    assert [r.raw.hex() for r in raws] == [e["raw"] for e in expected]
    status = late.history("status", 1234, since=600)
    assert [s.seq for s in status] == [e["seq"] for e in expected if e["frame"] == "status"]
    assert all(isinstance(s, StatusFrame) for s in status)
    assert [s.rx_time_ns for s in status] == sorted(s.rx_time_ns for s in status)
    # A range that ends before the replay began holds nothing; another team has nothing.
    assert late.history("status", 1234, since=600, until=300) == []
    assert late.history("status", 4000, since=600) == []


def test_history_off_answers_the_latest_value_only(procs, tmp_path) -> None:
    expected = _expected()
    _, late = _replaying(procs, tmp_path, "--history-seconds", "0")
    raws = late.history("raw", 1234, since=600)
    assert [r.seq for r in raws] == [expected[-1]["seq"]]


def test_a_pinned_client_takes_no_history_from_another_session(procs, tmp_path) -> None:
    port, honest = _replaying(procs, tmp_path)
    real = honest.history("status", 1234, since=600)
    assert real
    forged_payload = threading.Event()
    forger = zenoh_session(port, timestamping=True)
    payload = real[0].to_msgpack()  # a valid message: only its session gives it away

    def answer(query: zenoh.Query) -> None:
        for _ in range(50):
            query.reply("ifi/1234/status", payload)
        forged_payload.set()

    q = forger.declare_queryable("ifi/1234/status", answer)
    try:
        pinned = client(port)
        assert pinned.pin_gateway("test-gw", timeout=10)
        got = pinned.history("status", 1234, since=600)
        assert forged_payload.is_set()  # the forger was asked and answered
        assert [m.seq for m in got] == [m.seq for m in real]
        # Unpinned, the session the team's frames come from wins over the louder one.
        unpinned = client(port)
        frames = Collector()
        unpinned.subscribe("status", 1234, callback=frames)  # history: the latest at once
        wait_for(lambda: len(frames) >= 1, 10, "the latest status")
        assert [m.seq for m in unpinned.history("status", 1234, since=600)] == \
            [m.seq for m in real]
        assert unpinned.sources.conflicts >= 1
    finally:
        q.undeclare()
        forger.close()


def test_a_laptop_asking_for_the_whole_store_again_and_again_is_refused_in_words(
        procs, tmp_path) -> None:
    # 2 s of history keep the replay's last 150 packets: 300 replies a whole answer, a
    # budget of 600 at once and 20 a second after.
    port, c = _replaying(procs, tmp_path, "--history-seconds", "2")
    s = zenoh_session(port)
    try:
        answers = []
        for _ in range(3):  # back to back: the budget earns back a few replies meanwhile
            replies = list(s.get("ifi/1234/**?_time=[..]", timeout=10))
            answers.append(([r.ok.payload.to_bytes() for r in replies if r.ok is not None],
                            [r.err.payload.to_string() for r in replies if r.err is not None]))
        assert [len(ok) for ok, _ in answers[:2]] == [300, 300]
        assert answers[:2] == [(answers[0][0], []), (answers[1][0], [])]
        ok, errors = answers[2]
        assert ok == [] and len(errors) == 1
        assert errors[0].startswith("busy: history answers at most 20 replies a second after "
                                    "600 at once, and this query asks for 300")
        # The client says so, rather than handing back an empty history.
        with pytest.raises(HistoryRefused, match=r"^the gateway refused the history query for "
                           r"ifi/1234/raw: busy: history answers at most 20 replies"):
            c.history("raw", 1234, since=600)
        # The budget earns back (20 a second: the last 38 status frames in about 2 s), the
        # latest values are not budgeted, and health counts the refusals.
        status = wait_for(lambda: [r.ok.payload.to_bytes() for r in
                                   s.get("ifi/1234/status?_time=[..]", timeout=10)
                                   if r.ok is not None], 10, "the status history, later")
        assert len(status) == len([e for e in _expected()[-150:] if e["frame"] == "status"])
        assert c.latest("raw", 1234, timeout=2) is not None
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.extra.get("history_refused", 0) >= 1, 10, "history_refused in health")
    finally:
        s.close()
    text = procs[0].text()
    assert "history: refused a time-range query for 300 replies" in text
