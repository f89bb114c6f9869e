"""Shared helpers: the vector folder (a missing one fails the run), chunked feeding, and the
tiers. ``scripts/dev test --fast`` runs ``-m "not e2e and not slow"`` in seconds: ``e2e`` marks
tests with processes or Zenoh sessions, ``slow`` the statistical and bulk-random runs and the
parameters whose input dwarfs their siblings'. ``scripts/dev test`` runs them all."""

from __future__ import annotations

import json
import os
from collections.abc import Collection, Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest

# Hypothesis imports every package that registers a plugin with it at its own import; here that
# is trio (a selenium dependency, which no test here runs under), 0.7 s of every run.
os.environ.setdefault("HYPOTHESIS_NO_PLUGINS", "1")

ROOT = Path(__file__).resolve().parent.parent
SCHEMAS = ROOT / "schemas"
VECTORS = SCHEMAS / "vectors"
VECTOR_FILES = ("oi", "legacy", "extended", "status", "raw", "health", "stream", "invalid",
                "keys")

# Examples a Hypothesis property tries: the full count in every run that includes the slow
# tier, a sample in the fast one. `--hypothesis-profile` chooses either by name.
HYPOTHESIS_EXAMPLES = {"full": 300, "fast": 40}


@pytest.hookimpl(tryfirst=True)  # before Hypothesis' own plugin loads a profile by name
def pytest_configure(config: pytest.Config) -> None:
    from hypothesis import settings

    for name, count in HYPOTHESIS_EXAMPLES.items():
        settings.register_profile(name, max_examples=count)
    # bench/fuzz.py's longer run: as many examples as it asks for.
    settings.register_profile("fuzz", max_examples=int(os.environ.get("IFI_FUZZ_EXAMPLES",
                                                                      "20000")))
    if config.getoption("hypothesis_profile", None) is None:  # chosen on the command line
        fast = "not slow" in (config.getoption("markexpr") or "")
        settings.load_profile("fast" if fast else "full")


def slow_for(values: Iterable[Any], slow: Collection[Any]) -> list[Any]:
    """``values`` to parametrize over, those in ``slow`` marked slow."""
    return [pytest.param(v, marks=pytest.mark.slow) if v in slow else v for v in values]


def load_vectors(name: str) -> list[dict[str, Any]]:
    path = VECTORS / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"vector file missing: {path}")
    return json.loads(path.read_text())["cases"]


def vector_params(name: str, slow: Collection[str] = ()) -> list[Any]:
    """Parametrize over a vector file; a missing file makes collection fail, not skip. The
    cases named in ``slow`` are marked slow."""
    return [pytest.param(c, id=c["name"], marks=[pytest.mark.slow] if c["name"] in slow else [])
            for c in load_vectors(name)]


def feed(decoder: Any, data: bytes, chunk: int) -> list:
    out: list = []
    for i in range(0, len(data), chunk):
        out += decoder.receive_data(data[i:i + chunk])
    return out


def chunk_sizes(data: bytes) -> Iterable[int]:
    """Every chunk size from 1 to 60, then a few larger, then the whole input. Past 4 kB
    (a decoder comparing rival phases for 200 packets rescans them on every read, five
    seconds at one byte a read), a few primes and the sizes around one and two packets."""
    if len(data) <= 4096:
        yield from range(1, 61)
    else:
        yield from (3, 7, 25, 26, 27, 51, 53)
    yield from (97, 255, 1024)
    yield len(data)


@pytest.fixture
def router() -> Iterator[int]:
    """A Zenoh router hosted in this process on a free loopback port (the port is yielded);
    gateways and subscribers connect to it."""
    import zenoh
    from gwutil import free_port, router_config

    port = free_port()
    session = zenoh.open(router_config(port))
    try:
        yield port
    finally:
        session.close()


@pytest.fixture
def procs() -> Iterator[list[Any]]:
    """Gateway subprocesses a test started (gwutil.start_gateway), stopped after it."""
    started: list[Any] = []
    yield started
    for p in started:
        p.stop()


# -- ifi-web's hub on a clock the test turns (test_web_hub.py, test_web_robots.py) -------------

NOW_S = 1_765_000_100.0  # the vectors' frames were read 100 s before this


class Clock:
    def __init__(self) -> None:
        self.wall = NOW_S
        self.mono = 1000.0

    def advance(self, seconds: float) -> None:
        self.wall += seconds
        self.mono += seconds


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def hub(clock: Clock) -> Any:
    """A hub whose wall and monotonic clocks are ``clock``'s."""
    from ifi_client.tools.web.hub import Hub

    return Hub(wall=lambda: clock.wall, mono=lambda: clock.mono)
