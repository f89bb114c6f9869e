"""The publisher against real loopback Zenoh sessions: each put arrives once, and values
decoded before the session opened are published the moment it does."""

from __future__ import annotations

import threading

import pytest
import zenoh
from gwutil import ep, free_port, wait_for, wait_matching, zenoh_session

from gateway.publisher import LIVE_PRIORITY, OTHER_PRIORITY, Publisher, priority_of
from ifi_client.client.session import SessionOptions

pytestmark = pytest.mark.e2e  # real processes or Zenoh sessions


def _listener(port: int, got: list) -> zenoh.Session:
    s = zenoh_session(port)
    s.declare_subscriber("t/**", lambda x: got.append((str(x.key_expr), x.payload.to_bytes())))
    return s


def _publisher(port: int) -> Publisher:
    options = SessionOptions(mode="peer", listen=[ep(port)], multicast=False, timestamping=True)
    return Publisher(options, "t", "gw", threading.Event())


def test_first_put_arrives_exactly_once_and_latest_answers_queries() -> None:
    port = free_port()
    pub = _publisher(port)
    pub.open()
    got: list = []
    sub = _listener(port, got)
    try:
        wait_matching(pub.session, "t/1/status")  # the listener's declaration has arrived
        pub.put("t/1/status", b"one")
        pub.put("t/1/legacy", b"two")
        pub.put("t/1/end", b"")  # in order behind the others: a second copy would come first
        wait_for(lambda: ("t/1/end", b"") in got, what="the two samples and the last")
        assert got == [("t/1/status", b"one"), ("t/1/legacy", b"two"), ("t/1/end", b"")]
        replies = [r.ok.payload.to_bytes() for r in sub.get("t/1/status") if r.ok]
        assert replies == [b"one"]
    finally:
        sub.close()
        pub.close()


def test_values_from_before_the_session_opened_are_published_once_it_does() -> None:
    port = free_port()
    pub = _publisher(port)
    pub.put("t/1/status", b"early")  # no session yet: kept
    pub.put("t/1/status", b"latest")
    pub.open()
    got: list = []
    sub = _listener(port, got)
    try:
        wait_for(lambda: pub.session is not None, what="the session")
        wait_matching(pub.session, "t/1/legacy")
        pub.put("t/1/legacy", b"now")
        pub.put("t/1/end", b"")  # in order behind the others: a second copy would come first
        wait_for(lambda: ("t/1/end", b"") in got, what="warm-up, the new sample and the last")
        assert got == [("t/1/status", b"latest"), ("t/1/legacy", b"now"), ("t/1/end", b"")]
    finally:
        sub.close()
        pub.close()


def test_priority_follows_the_key_kind() -> None:
    for kind in ("oi", "legacy", "extended", "status", "raw"):
        assert priority_of(f"ifi/1234/{kind}") == LIVE_PRIORITY
        assert priority_of(f"pit/a/7/{kind}") == LIVE_PRIORITY
    for key in ("ifi/1234/map", "ifi/gateway/raw/health", "ifi/gateway/status/health"):
        assert priority_of(key) == OTHER_PRIORITY
