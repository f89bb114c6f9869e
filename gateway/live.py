"""``serve --engine compiled``: the live path in compiled code.

The compiled ``ifi-gateway-live`` (``clients/rust/src/bin``) reads the serial device, decodes
each packet and publishes it, and owns the gateway's only Zenoh session: frames, raw packets,
health, the team map, the liveliness token and the queryable all come from one session, so a
client that pins the gateway accepts all of them. This side opens and configures the port
(the same checks, low-latency request and errors as the Python engine), keeps the port open
so no other program takes it, composes health from the engine's counters as each of its
batches arrives (once a second), writes the recording from the reads it reports, logs its
decoder's events, reopens the port after an unplug, and restarts the engine if it dies.

The engine reports in lines of JSON (see the binary's docs); what it reports is checked like
any input: a line that is not what it should be is logged and skipped.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import IO, Any

from gateway.publisher import TUNED_KEYS, SessionState, _one_line, _tune_for_telemetry
from gateway.sources import SerialSource, SourceState
from ifi_client.client.session import SET_KEYS, SessionOptions
from ifi_client.protocol.layout import SourceMode
from ifi_client.protocol.recording import RESET
from ifi_client.protocol.stream import (
    DecoderStats,
    Event,
    PhaseUndecided,
    SourceChanged,
    SourceDetected,
    SyncAcquired,
    TeamChanged,
)

log = logging.getLogger("ifi-gateway")

ENGINE = "ifi-gateway-live"
ENGINE_ENV = "IFI_GATEWAY_LIVE"  # a path to the binary, before PATH and the build folders
START_WAIT_S = 10.0  # for the engine's first word on its session
RESTART_MAX_S = 5.0
# Health goes out with a batch unless the last went out this recently: once a second from
# batches that come once a second or (recording) twice, and a late batch does not make the
# next one skip.
HEALTH_GAP_S = 0.6
_BUILT = Path(__file__).resolve().parent.parent / "clients" / "rust" / "target"


class EngineError(Exception):
    """The compiled engine cannot run here; one line for the user."""


def find_engine() -> str:
    """The engine binary: $IFI_GATEWAY_LIVE, then PATH, then the checkout's cargo builds."""
    named = os.environ.get(ENGINE_ENV)
    if named:
        if not os.access(named, os.X_OK):
            raise EngineError(f"{ENGINE_ENV}={named} is not an executable file")
        return named
    found = shutil.which(ENGINE)
    if found:
        return found
    for profile in ("release", "debug"):
        built = _BUILT / profile / ENGINE
        if os.access(built, os.X_OK):
            return str(built)
    raise EngineError(f"--engine compiled: {ENGINE} not found; build it with "
                      f"`cargo build --release --bin {ENGINE}` in clients/rust")


class EngineDecoder:
    """What health reads from a decoder, as the engine last reported it."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self.next_seq = 0
        self.detected: SourceMode | None = None
        self.locked = False
        self.team: int | None = None
        self.phase_undecided = False

    def update(self, s: dict[str, Any]) -> None:
        stats = DecoderStats()
        for name in ("bytes_in", "bytes_discarded", "bytes_shared", "locks", "resyncs",
                     "candidates_rejected", "team_changes", "mode_changes", "phases_undecided"):
            setattr(stats, name, _count(s, name))
        packets = s.get("packets")
        if not isinstance(packets, dict):
            raise ValueError("packets is not a map")
        stats.packets = {k: _count(packets, k) for k in stats.packets}
        team = s.get("team")
        detected = s.get("detected")
        if team is not None and not (isinstance(team, int) and 0 <= team <= 4095):
            raise ValueError(f"team {team!r:.20}")
        if detected not in (None, "rc", "oi"):
            raise ValueError(f"detected {detected!r:.20}")
        self.next_seq = _count(s, "next_seq")
        self.stats = stats
        self.team = team
        self.detected = SourceMode(detected) if detected else None
        self.locked = s.get("locked") is True
        self.phase_undecided = s.get("phase_undecided") is True


def _count(d: dict[str, Any], name: str) -> int:
    v = d.get(name)
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise ValueError(f"{name} is not a count: {v!r:.20}")
    return v


def _event(e: dict[str, Any]) -> Event | None:
    """The decoder event the engine named, for the gateway's log and its map."""
    match e.get("event"):
        case "SyncAcquired":
            return SyncAcquired(int(e["team"]), int(e["packets"]))
        case "TeamChanged":
            return TeamChanged(int(e["old"]), int(e["new"]))
        case "SourceDetected":
            return SourceDetected(SourceMode(e["source"]))
        case "SourceChanged":
            return SourceChanged(SourceMode(e["old"]), SourceMode(e["new"]), int(e["offset"]))
        case "PhaseUndecided":
            return PhaseUndecided(int(e["offset"]), int(e["rivals"]))
    return None


def config_line(options: SessionOptions) -> str:
    """The engine's Zenoh config, as its first line: the same config file, then each key this
    side sets over it with the value it has here. Not the config itself: its text leaves out
    secrets (a TLS private key), so the engine reads the file for them."""
    config = options.to_config()
    _tune_for_telemetry(config)
    return json.dumps({
        "file": os.path.abspath(options.config_file) if options.config_file else None,
        "set": {key: config.get_json(key) for key in (*SET_KEYS, *TUNED_KEYS)},
    })


class Engine:
    """The engine process, as the gateway's publisher: ``put`` hands it health and the map
    to publish; ``name``, ``published``, ``state`` and ``error`` are what health reports."""

    def __init__(self, binary: str, options: SessionOptions, source: SerialSource, prefix: str,
                 name: str, mode: str, confirm: bool, battery_scale: float,
                 stop: threading.Event, record: bool = False) -> None:
        self._config_line = config_line(options)
        self._argv = [binary, "--device", source.url, "--prefix", prefix, "--name", name,
                      "--source", mode, "--battery-scale", repr(battery_scale)]
        if confirm:
            self._argv.append("--confirm")
        if record:  # the reads themselves only for a recording; else only how many bytes
            self._argv.append("--reads")
        self.source = source
        self.prefix = prefix
        self.name = name
        self._stop = stop
        self._proc: subprocess.Popen[str] | None = None
        self._stdin_lock = threading.Lock()
        self._latest: dict[str, bytes] = {}  # what was put, for an engine started again
        self.decoder = EngineDecoder()
        self.published = 0
        self.state = SessionState.CONNECTING
        self.error = ""
        self.gateway: Any = None  # the Gateway whose log, recording and health this feeds
        self._first = threading.Event()
        self._fatal = ""
        self._reader: threading.Thread | None = None
        self._reopening = threading.Lock()  # one reopen at a time, whichever engine asked

    # -- the process ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the engine and wait for its first word on the session; raises EngineError
        for a session that can never open (a listener it cannot bind)."""
        self._spawn()
        if not self._first.wait(START_WAIT_S):
            raise EngineError(f"{ENGINE} said nothing within {START_WAIT_S:.0f} s")
        if self._fatal:
            raise EngineError(f"cannot open the Zenoh session: {self._fatal}")
        threading.Thread(target=self._watch, name="engine", daemon=True).start()

    def _spawn(self) -> None:
        # Started again, an engine goes on from the last sequence number it reported.
        argv = [*self._argv, "--first-seq", str(self.decoder.next_seq)]
        try:
            self._proc = subprocess.Popen(argv, stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True, bufsize=1)
        except OSError as e:
            raise EngineError(f"cannot start {self._argv[0]}: {e.strerror}") from None
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._send(self._config_line)
        for key, payload in list(self._latest.items()):
            self._send(f"put {key} {payload.hex()}")
        self._reader = threading.Thread(target=self._read, args=(self._proc.stdout,),
                                        name="engine-out", daemon=True)
        self._reader.start()

    def _watch(self) -> None:
        """An engine that dies is started again (its reads since the last batch are lost)."""
        delay = 0.2
        while not self._stop.is_set():
            proc = self._proc
            if proc is None:
                return
            ran = time.monotonic()
            code = proc.wait()  # no wake-ups while it runs
            if self._stop.is_set() or self._proc is not proc:
                return
            log.error("%s exited with %s; starting it again", ENGINE, code)
            if time.monotonic() - ran > 60:  # it had been running well: no backoff left
                delay = 0.2
            self.state = SessionState.CONNECTING
            if self._stop.wait(delay):
                return
            delay = min(delay * 2, RESTART_MAX_S)
            try:
                self._spawn()
            except EngineError as e:
                log.error("%s", e)

    def close(self) -> None:
        """Stop the engine: it sends what it read since its last batch (recorded here before
        this returns), then exits."""
        proc = self._proc
        if proc is None:
            return
        try:
            with self._stdin_lock:
                assert proc.stdin is not None
                proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=3)
        if self._reader is not None:
            self._reader.join(timeout=2)
        self._proc = None

    def _send(self, line: str) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        with self._stdin_lock:
            try:
                proc.stdin.write(line + "\n")
                proc.stdin.flush()
            except (OSError, ValueError):  # the engine is gone; _watch starts it again
                pass

    # -- the publisher's side ------------------------------------------------------------------

    def put(self, key: str, payload: bytes, live: bool = True) -> None:
        self._latest[key] = payload
        self._send(f"put {key} {payload.hex()}")

    # -- what the engine reports ---------------------------------------------------------------

    def _read(self, out: IO[str]) -> None:
        for line in out:
            try:
                self._on_line(json.loads(line))
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                log.warning("%s: skipped a line that is not what it reports (%s): %.80s",
                            ENGINE, _one_line(e), line.strip())
        self._first.set()

    def _on_line(self, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise TypeError("not an object")
        if "zenoh" in msg:
            self.error = str(msg.get("error") or "")[:300]
            if msg["zenoh"] == "open":
                self.state = SessionState.OPEN
                log.info("zenoh: session open")
            elif self.error:
                log.warning("zenoh: %s; retrying", self.error)
            self._first.set()
        elif "fatal" in msg:
            self._fatal = _one_line(Exception(str(msg["fatal"])))
            self._first.set()
        elif "lost" in msg:
            if self._reopening.acquire(blocking=False):
                threading.Thread(target=self._reopen, args=(str(msg["lost"])[:300],),
                                 name="reopen", daemon=True).start()
        elif "stats" in msg:
            self._on_batch(msg)

    def _on_batch(self, msg: dict[str, Any]) -> None:
        gw = self.gateway
        reads = msg.get("reads", [])
        events = msg.get("events", [])
        if not isinstance(reads, list) or not isinstance(events, list):
            raise ValueError("reads and events are lists")
        read_bytes = _count(msg, "read_bytes")
        chunks = [(t, bytes.fromhex(data)) for t, data in reads]
        if gw is not None:
            gw.bytes_read += read_bytes
            if gw.recorder is not None:
                for t, chunk in chunks:
                    gw._record(int(t), chunk)
                gw._record(None, b"")
        self.decoder.update(msg["stats"])
        published = msg["stats"].get("published")
        if isinstance(published, int) and published >= 0:
            self.published = published
        items = [e for e in map(_event, events) if e is not None]
        if gw is not None:
            if items:
                gw._handle(items)
            gw.publish_health(min_gap_s=HEALTH_GAP_S)

    def _reopen(self, reason: str) -> None:
        """The engine lost the device: reopen it here (backoff, logs, the port's checks),
        then have the engine read it again; the recording marks the gap."""
        try:
            source = self.source
            was_open = source.state is SourceState.OPEN  # else never there: still waiting
            if was_open:
                source._lost(reason)
            while not self._stop.is_set():
                source.read()  # closed: waits its backoff and tries to open
                if source.state is SourceState.OPEN:
                    break
            if self._stop.is_set():
                return
            source.want(1)
            gw = self.gateway
            if was_open and gw is not None and gw.recorder is not None:
                gw._record(time.time_ns(), RESET)
            self._send("open")
        finally:
            self._reopening.release()
