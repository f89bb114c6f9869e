"""``ifi-gateway serve``: own one source, decode it, publish it over Zenoh.

Threads: the reader (read, record, decode, publish: one thread, so a packet goes out the moment
its last byte is read, with no queue in between), the health publisher (once a second), and the
main thread, which only waits for SIGINT/SIGTERM and then shuts everything down in order.
"""

from __future__ import annotations

import argparse
import collections
import errno
import functools
import gc
import logging
import os
import signal
import sys
import tempfile
import threading
import time
from typing import Any, NamedTuple

import zenoh

from gateway import __version__, history
from gateway.control import Controller, Throttle
from gateway.publisher import MAX_TEAMS, Publisher, PublisherError
from gateway.sources import (
    Jumped,
    ReplaySource,
    SerialSource,
    SimulatorSource,
    Source,
    SourceError,
    SourceState,
    default_name,
)
from ifi_client.client.session import (
    SessionConfigError,
    add_session_arguments,
    options_from_args,
)
from ifi_client.protocol import keys, wire
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE, SourceMode
from ifi_client.protocol.messages import Event, Health, RawPacket
from ifi_client.protocol.names import MapError, TeamMap, load_map
from ifi_client.protocol.recording import RESET, RecordingWriter, Reset
from ifi_client.protocol.stream import (
    HOLD_NS,
    SOURCES,
    AlternationDetected,
    PhaseUndecided,
    SourceChanged,
    SourceDetected,
    StreamDecoder,
    SyncAcquired,
    TeamChanged,
    UndefinedFrameReceived,
)
from ifi_client.protocol.validate import MAX_BATTERY_SCALE
from ifi_client.simulator import PACKET_RATE_HZ, Simulator
from ifi_client.tools.args import UsageError, int_range, positive_float

log = logging.getLogger("ifi-gateway")

FLUSH_EVERY_S = 0.5
REPLAY_WAIT_S = 3.0  # longest a replay waits for its first subscriber before it starts
RATE_WINDOW_S = 5.0
# The map goes out again this often while packets flow, and at most this soon after another
# session put a different one on a map key: a forged map lasts that long at most.
MAP_EVERY_S = 2.0
MAP_ANSWER_S = 0.5


def _speed(text: str) -> float:
    if text == "max":
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or max, not {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"speed must be above 0, not {text}")
    return value


def _battery_scale(text: str) -> float:
    value = positive_float(text)
    if value > MAX_BATTERY_SCALE:  # clients refuse such frames as implausible
        raise argparse.ArgumentTypeError(f"must be at most {MAX_BATTERY_SCALE} V a count, "
                                         f"not {text}")
    return value


def _key_chunk(text: str) -> str:
    try:
        return keys.check_chunk(text)
    except keys.KeyExprError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _history_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value <= 86_400:
        raise argparse.ArgumentTypeError(f"seconds from 0 to 86400, not {text!r}")
    return value


def _prefix(text: str) -> str:
    try:
        return keys.check_prefix(text)
    except keys.KeyExprError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_serve_parser(sub: Any) -> None:
    p = sub.add_parser("serve", help="run the gateway: one source, published over Zenoh")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--serial", metavar="URL",
                     help="device path (/dev/ttyUSB0, COM3) or pyserial URL "
                          "(socket://host:port, rfc2217://host:port)")
    src.add_argument("--simulate", action="store_true", help="the built-in simulator")
    src.add_argument("--replay", metavar="FILE", help="a recording (file or folder) or capture")
    p.add_argument("--baud", type=int_range(50, 4_000_000, "baud"), default=19200)
    p.add_argument("--source", choices=SOURCES, default="auto",
                   help="stream mode (default auto-detect); with --simulate, rc or oi")
    p.add_argument("--team", type=int_range(0, 4095, "team"),
                   help="the team to expect: settles phases that fit equally (an OI at rest); "
                        "with --simulate, the simulated team (default 1234)")
    p.add_argument("--channel", type=int_range(0, 63, "channel"),
                   help="the radio channel to expect, with --team; with --simulate, the "
                        "simulated channel (default 7)")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X|max",
                   help="replay speed factor, or max for as fast as possible")
    p.add_argument("--loop", action="store_true", help="replay forever")
    p.add_argument("--control", action="store_true",
                   help="with --replay: take pause, resume, step, seek and speed commands on "
                        "<prefix>/gateway/<name>/control (ifi-gateway replay-control)")
    p.add_argument("--exit-at-end", action="store_true",
                   help="exit when a replay ends (default: keep serving the last values)")
    p.add_argument("--prefix", type=_prefix, default=keys.DEFAULT_PREFIX,
                   help=f"key prefix (default {keys.DEFAULT_PREFIX})")
    p.add_argument("--name", type=_key_chunk,
                   help="gateway name in keys (default host-device, e.g. robot-pc-ttyUSB0)")
    p.add_argument("--record", metavar="DIR", help="record the raw stream with receive times")
    p.add_argument("--record-max-mb", type=positive_float, default=64.0, metavar="MB",
                   help="start a new recording file past this size (default 64)")
    p.add_argument("--battery-scale", type=_battery_scale, default=DEFAULT_BATTERY_SCALE,
                   metavar="VOLTS", help="volts per battery count (default 15.64/256)")
    p.add_argument("--map", metavar="FILE",
                   help="the team's map (TOML: names, units, scales for its bytes), published "
                        "on <prefix>/<team>/map for every team seen")
    p.add_argument("--history-seconds", type=_history_seconds, default=history.DEFAULT_SECONDS,
                   metavar="S",
                   help="keep the last S seconds of every frame key for time-range queries "
                        f"(default {history.DEFAULT_SECONDS:.0f}; 0 turns it off; at most "
                        f"{history.MAX_RATE} packets a second, about 30 kB a second at 40 Hz)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default="info")
    p.add_argument("--confirm", action="store_true",
                   help="publish a packet only once the next one's marker confirms its boundary "
                        "(drops packets that lost a byte; adds one packet gap of latency)")
    add_session_arguments(p)


class Encoded(NamedTuple):
    """What the gateway's decoder makes of each packet: the parts of its keys and both
    messages, encoded from the 26 bytes by ``wire``'s tables (no message object is built:
    on a line where every packet meets cold caches, less code is less time)."""

    team: int
    kind: str
    frame: bytes  # the frame message
    raw: bytes  # the raw message


def encoded_builder(battery_scale: float) -> Any:
    """The decoder's ``build`` for the live path: each packet as an ``Encoded``, both its
    messages made by one call (``wire.packet_encoder``)."""
    encoders = {k: wire.packet_encoder(k, battery_scale) for k in wire.KINDS}
    new = tuple.__new__

    def build(kind: str, raw: bytes, seq: int, rx_time_ns: int) -> Encoded:
        return new(Encoded, encoders[kind](raw, seq, rx_time_ns))

    return build


class Gateway:
    team_map: TeamMap | None = None  # serve --map: published for every team seen, again and
    # again (MAP_EVERY_S), and soon after someone else puts another map on its key
    controller: Controller | None = None  # the control key's queryable (gateway/control.py)

    def __init__(self, source: Source, decoder: StreamDecoder, publisher: Publisher,
                 recorder: RecordingWriter | None, stop: threading.Event,
                 exit_at_end: bool = False) -> None:
        self.source = source
        self.decoder = decoder
        self.publisher = publisher
        self.recorder = recorder
        self.stop = stop
        self.exit_at_end = exit_at_end
        self.prefix = publisher.prefix
        self.started = time.monotonic()
        self.bytes_read = 0
        # The latest teams seen, oldest first, as many as the publisher keeps keys for.
        self.teams_seen: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._team_log = Throttle(1.0)  # a line cycling through teams logs once a second
        self._rates: collections.deque[tuple[float, dict[str, int]]] = collections.deque()
        self._ended = False
        self.exit_code = 0
        self._recording_to: object = None  # the file last said in the log
        self.recording_error = ""
        self.mode_changed_ns = 0
        self._health_at = float("-inf")  # when health last went out (monotonic)
        self._idle_timeout = source.idle_timeout  # what a read may block for, timer aside
        self._maps_due = False  # set by the health thread or a forged map, read by the reader
        self._maps_at = float("-inf")  # when the maps last went out (monotonic)
        self._map_watch: Any = None

    # -- the reader thread ---------------------------------------------------------------------

    def run_reader(self) -> None:
        last_flush = time.monotonic()
        while not self.stop.is_set():
            try:
                self._step()
                if self.recorder is not None and time.monotonic() - last_flush >= FLUSH_EVERY_S:
                    self._record(None, b"")
                    last_flush = time.monotonic()
                if self.exit_at_end and self.source.state is SourceState.FINISHED:
                    log.info("replay finished; exiting")
                    self.stop.set()
            except Exception:  # the gateway must not die; report and go on
                log.exception("unexpected error in the reader; continuing")
                self.stop.wait(0.2)

    def _step(self) -> None:
        t, data = self.source.read()
        if data.__class__ is bytes and data:
            self.bytes_read += len(data)
            if self.recorder is not None:
                self._record(t, data)
            # The live path: a read that is the next packet, in step, is its one item, and
            # the decoder is as steady as before (nothing held, a whole packet wanted), so
            # the source's timeout and read size stand as the last step set them.
            packet = self.decoder.next_packet(data, t)
            if packet is not None:
                if packet.__class__ is Encoded:
                    self.publisher.put_packet(*packet, t)
                    if self._maps_due:
                        self.republish_maps()
                else:
                    self._handle([packet])
                return
            items = self.decoder.receive_data(data, t)
        elif self.source.state is SourceState.FINISHED and not self._ended:
            # A replay ended: nothing more will complete what the decoder holds back.
            self._ended = True
            self._handle(self.decoder.end_of_stream())
            if self.decoder.stats.packets_total == 0:
                scanned = (self.source.bytes_scanned if isinstance(self.source, ReplaySource)
                           else self.bytes_read)
                log.error("%s: no packet in it (%d bytes, none decoded): nothing to serve; "
                          "ifi-gateway inspect FILE says what it holds", self.source.name,
                          scanned)
                self.exit_code = 1
                self.stop.set()
            return
        elif isinstance(data, Jumped):
            # A seek: every read is one whole packet, so no bytes straddle the jump; what the
            # decoder holds is decided now, and a lock is kept (the next packet out is the
            # one sought, at once), while a hunt's partial chain is dropped with a reset.
            self._ended = False
            if self.recorder is not None:
                self._record(t, RESET)
            items = self.decoder.handle_timer(time.time_ns() + HOLD_NS)
            if not self.decoder.locked:
                items += self.decoder.reset()
        elif isinstance(data, Reset):
            if self.recorder is not None:
                self._record(t, data)
            items = self.decoder.reset()
        elif data:  # a read that is not bytes (a bytearray)
            self.bytes_read += len(data)
            if self.recorder is not None:
                self._record(t, data)
            items = self.decoder.receive_data(data, t)
        else:
            items = []
        # The decoder's timer (time.time_ns, the clock reads are stamped with): what it holds
        # is decided by then, and the next read waits no longer than that.
        timer = self.decoder.timer()
        if timer is not None:
            now = time.time_ns()
            if now >= timer:
                items += self.decoder.handle_timer(now)
                timer = self.decoder.timer()
        if items:
            self._handle(items)
        idle = self._idle_timeout
        if timer is not None:
            wait = max(0.0, (timer - time.time_ns()) / 1e9)
            idle = wait if idle is None else min(idle, wait)
        self.source.idle_timeout = idle
        self.source.want(self.decoder.bytes_wanted)

    # -- recording: a side job that must never stop the live path ---------------------------

    def _record(self, t: int | None, data: bytes | Reset) -> None:
        """Write one read (or, with ``t`` None, flush). A failure (disk full, permission, the
        file removed) stops recording with one log line and health's ``recording_error``;
        reading, decoding and publishing go on."""
        rec = self.recorder
        if rec is None:
            return
        try:
            if t is not None:
                rec.write(t, data)
                if rec.path is not self._recording_to:  # a new file: say its real name
                    self._recording_to = rec.path
                    log.info("recording to %s", rec.path)
            else:
                if rec.path is not None and not rec.path.exists():
                    raise FileNotFoundError(errno.ENOENT, "file removed", str(rec.path))
                rec.flush()
        except OSError as e:
            self.recorder = None
            where = e.filename or rec.path or rec.folder
            self.recording_error = f"{where}: {e.strerror or e}; recording stopped"
            log.error("%s", self.recording_error)
            close_quietly(rec)

    def close_recording(self) -> None:
        if self.recorder is not None:
            self._record(None, b"")
        if self.recorder is not None:
            close_quietly(self.recorder)

    def _handle(self, items: list[Event]) -> None:
        for item in items:
            match item:
                case Encoded():
                    self.publish(item)
                case UndefinedFrameReceived(seq=seq, team=team, raw=raw, rx_time_ns=t):
                    self.publisher.put(keys.frame_key(self.prefix, keys.RAW, team),
                                       RawPacket(seq, t, "undefined", team, raw).to_msgpack(),
                                       team)
                case SyncAcquired(team=team):
                    seen = self.teams_seen
                    if team not in seen:
                        self._team_log.log(logging.INFO, "in sync: team %d", team)
                        if self.team_map is not None:  # cached like every key, for late joiners
                            self.publisher.put(keys.map_key(self.prefix, team),
                                               self._map_payload, team)
                        if len(seen) >= MAX_TEAMS:
                            seen.popitem(last=False)
                    else:
                        seen.move_to_end(team)
                    seen[team] = None
                case TeamChanged(old=old, new=new):
                    self._team_log.log(logging.INFO, "team changed from %d to %d", old, new)
                case SourceDetected(source=source):
                    log.info("stream mode: %s", source)
                case SourceChanged(old=old, new=new, offset=offset):
                    self.mode_changed_ns = time.time_ns()
                    log.info("stream mode changed from %s to %s at byte %d (the jumper moved)",
                             old, new, offset)
                case PhaseUndecided(rivals=rivals, offset=offset):
                    log.warning("%d phases fit equally at byte %d: the stream repeats itself "
                                "exactly, as an OI at rest does; publishing nothing until a "
                                "joystick moves, or pass --team", rivals, offset)
                case AlternationDetected(offset=offset):
                    log.warning("packets alternate between the OI and RC layouts from byte %d: "
                                "each published in its own", offset)

    def publish(self, packet: Encoded) -> None:
        # Both encoded first, then put back to back: Zenoh's TX thread, woken by the first,
        # finds the second already queued and sends both in one write (one wake-up, not two).
        self.publisher.put_packet(*packet, time.time_ns())
        if self._maps_due:
            self.republish_maps()

    # -- the map: the gateway's, again and again ----------------------------------------------

    @functools.cached_property
    def _map_payload(self) -> bytes:
        assert self.team_map is not None
        return self.team_map.to_msgpack()

    def republish_maps(self) -> None:
        """Put the map again for every team seen (on the reader thread, which owns the
        publisher's per-team state): whatever another session put on a map key is replaced
        for every subscriber, and a client that dropped the map gets it back."""
        self._maps_due = False
        self._maps_at = time.monotonic()
        for team in list(self.teams_seen):
            self.publisher.put(keys.map_key(self.prefix, team), self._map_payload, team)

    def _due_maps(self) -> None:
        """On the health thread, once a second: the maps are due every MAP_EVERY_S; and once
        the session is open, watch the map keys for another session's map."""
        if self.team_map is None:
            return
        if time.monotonic() - self._maps_at >= MAP_EVERY_S:
            self._maps_due = True
        session = self.publisher.session
        if self._map_watch is None and session is not None:
            def on_map(sample: Any) -> None:  # a Zenoh thread: only set a flag
                team = keys.parse_key(self.prefix, str(sample.key_expr))
                if (isinstance(team, keys.FrameKey) and team.team in self.teams_seen
                        and sample.payload.to_bytes() != self._map_payload
                        and time.monotonic() - self._maps_at >= MAP_ANSWER_S):
                    self._maps_due = True

            try:
                self._map_watch = session.declare_subscriber(
                    keys.map_key(self.prefix, keys.ANY), on_map)
            except Exception:
                log.exception("cannot watch the map keys; the map still goes out every "
                              "%.0f s", MAP_EVERY_S)
                self._map_watch = False

    # -- health ---------------------------------------------------------------------------------

    def health(self) -> Health:
        now = time.monotonic()
        stats = self.decoder.stats
        counts = dict(stats.packets)
        self._rates.append((now, counts))
        while len(self._rates) > 2 and now - self._rates[0][0] > RATE_WINDOW_S:
            self._rates.popleft()
        t0, c0 = self._rates[0]
        dt = now - t0
        rates = {k: round((counts[k] - c0[k]) / dt, 3) if dt > 0 else 0.0
                 for k in ("oi", "legacy", "extended", "status")}
        mode = self.decoder.detected
        if mode is SourceMode.RC:
            expected = {"oi": 0.0, **{k: round(PACKET_RATE_HZ / 3, 3)
                                      for k in ("legacy", "extended", "status")}}
        elif mode is SourceMode.OI:
            expected = {"oi": round(PACKET_RATE_HZ, 3), "legacy": 0.0, "extended": 0.0,
                        "status": 0.0}
        else:
            expected = {}
        recording = ""
        if self.recorder is not None and self.recorder.path is not None:
            recording = str(self.recorder.path)
        return Health(
            name=self.publisher.name, version=__version__, time_ns=time.time_ns(),
            uptime_s=round(now - self.started, 3), source=self.source.name,
            source_state=str(self.source.state), source_error=self.source.error,
            detected_mode=str(mode or ""), locked=self.decoder.locked,
            team=self.decoder.team if self.decoder.team is not None else -1,
            teams_seen=tuple(sorted(self.teams_seen)), bytes_read=self.bytes_read,
            bytes_discarded=stats.bytes_discarded, packets=counts, rates_hz=rates,
            expected_rates_hz=expected, resyncs=stats.resyncs,
            candidates_rejected=stats.candidates_rejected, team_changes=stats.team_changes,
            undefined_frames=counts["undefined"], reconnects=self.source.reconnects,
            published=self.publisher.published, recording=recording,
            extra={"zenoh_state": str(self.publisher.state), "zenoh_error": self.publisher.error,
                   "teams_forgotten": self.publisher.teams_forgotten,
                   "history_refused": self.publisher.history_refused,
                   "layout_doubtful": stats.layout_doubtful, "alternating": stats.alternating,
                   "held_given_up": stats.held_given_up, "held_dropped": stats.held_dropped},
            recording_error=self.recording_error,
            mode_changes=stats.mode_changes, mode_changed_ns=self.mode_changed_ns,
            phase_undecided=self.decoder.phase_undecided,
            serial_low_latency=self.source.low_latency.flag,
            latency_timer_ms=self.source.low_latency.timer_ms,
            replay=self.controller.state() if self.controller is not None else None,
        )

    def publish_health(self, min_gap_s: float = 0.0) -> None:
        """Publish health now, unless it went out less than ``min_gap_s`` ago."""
        now = time.monotonic()
        if now - self._health_at < min_gap_s:
            return
        self._health_at = now
        try:
            self.publisher.put(keys.health_key(self.prefix, self.publisher.name),
                               self.health().to_msgpack())
        except Exception:
            log.exception("unexpected error publishing health; continuing")

    def run_health(self) -> None:
        while True:
            if self.controller is not None:  # once the session is open
                self.controller.declare(self.publisher.session)
            self.publish_health()
            self.publisher.prune_history()
            self._due_maps()
            if self.stop.wait(1.0):
                return


def close_quietly(rec: RecordingWriter) -> None:
    """Close a recording whose disk may be full: what cannot be written is given up."""
    fh, rec._fh = rec._fh, None
    if fh is None:
        return
    try:
        fh.close()
    except OSError:
        try:  # the buffered data could not go out; the descriptor must still be released
            os.close(fh.fileno())
        except (OSError, ValueError):
            pass


def _make_source(args: argparse.Namespace, stop: threading.Event) -> Source:
    if args.simulate:
        mode = args.source if args.source in ("rc", "oi") else "rc"
        team = 1234 if args.team is None else args.team
        channel = 7 if args.channel is None else args.channel
        return SimulatorSource(Simulator(source=mode, team=team, channel=channel), stop)
    if args.replay:
        return ReplaySource(args.replay, args.speed, args.loop, stop, source=args.source,
                            team=args.team, channel=args.channel, confirm=args.confirm)
    return SerialSource(args.serial, args.baud, stop)


def _stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``; the main thread then shuts everything down in order."""
    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def _until_stopped(stop: threading.Event) -> None:
    while not stop.wait(5.0):  # a signal interrupts the wait at once
        pass


def _open_recorder(args: argparse.Namespace, name: str,
                   close: Any) -> RecordingWriter | None:
    """``--record``'s writer, or None; a folder it cannot write calls ``close`` and is a
    usage error."""
    if not args.record:
        return None
    try:
        recorder = RecordingWriter(args.record, int(args.record_max_mb * 2**20), name)
        # A folder that exists but cannot be written is found now, not at the first write.
        with tempfile.TemporaryFile(dir=args.record):
            pass
    except OSError as e:
        close()
        raise UsageError(f"cannot record to {args.record}: {e.strerror}") from None
    return recorder


# Zenoh says who tried to log in, and that a user name or password was wrong, only in these
# two debug targets: the TLS line names the peer's address and certificate, the next one the
# failure. Nothing else of Zenoh's is logged unless RUST_LOG asks for it.
AUTH_LOG = "zenoh_link_tls::unicast=debug,zenoh_transport::unicast::establishment::accept=debug"


def cmd_serve(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="ifi-gateway: %(message)s")
    try:
        zenoh.init_log_from_env_or(AUTH_LOG)
    except Exception:  # already set up in this process (a test calling serve twice)
        pass
    stop = threading.Event()
    try:
        options = options_from_args(args, timestamping=True)
        options.to_config()  # a broken config is a start-up error, before anything opens
        team_map = load_map(args.map) if args.map else None  # whole, or not at all
        if args.control and not args.replay:
            raise UsageError("--control takes commands for a replay: give --replay FILE")
        source = _make_source(args, stop)
    except (SessionConfigError, SourceError, MapError) as e:
        raise UsageError(str(e)) from None
    name = args.name or default_name(source)
    kept = history.History(args.history_seconds) if args.history_seconds > 0 else None
    publisher = Publisher(options, args.prefix, name, stop, kept)
    try:
        publisher.open()
    except PublisherError as e:
        source.close()
        raise UsageError(str(e)) from None
    recorder = _open_recorder(args, name, lambda: (source.close(), publisher.close()))
    if recorder is not None:
        source.idle_timeout = FLUSH_EVERY_S  # the reader flushes the recording when idle too
    decoder = StreamDecoder(source="auto" if args.simulate else args.source,
                            battery_scale=args.battery_scale,
                            build=encoded_builder(args.battery_scale),
                            team=args.team, channel=args.channel)
    # A replay's packets were found by the indexing decoder (with --confirm, if given); the
    # live one, fed whole packets, need not wait for each boundary, so a step is at once.
    decoder.confirm = args.confirm and not args.replay
    gw = Gateway(source, decoder, publisher, recorder, stop, args.exit_at_end)
    gw.team_map = team_map
    controller = Controller(source, keys.control_key(args.prefix, name), args.control)
    gw.controller = controller
    controller.declare(publisher.session)  # now if open; else the health thread, once it is

    _stop_on_signals(stop)
    log.info("gateway %s: %s -> %s/<team>/{oi,legacy,extended,status,raw} (%s mode)", name,
             source.name, args.prefix, options.effective_mode)
    if args.replay and publisher.session is not None:
        # A replay starts the moment it opens: wait (bounded) until a subscriber's declaration
        # has arrived, so the first messages are not published to nobody.
        if not publisher.wait_for_subscriber(REPLAY_WAIT_S):
            log.info("replay: no subscriber after %.0f s; starting anyway", REPLAY_WAIT_S)
    # Everything built so far lives for the whole run: keep the cyclic GC from walking it
    # again and again, which shows up as latency spikes on the live path.
    gc.freeze()
    reader = threading.Thread(target=gw.run_reader, name="reader", daemon=True)
    health = threading.Thread(target=gw.run_health, name="health", daemon=True)
    reader.start()
    health.start()
    _until_stopped(stop)
    source.wake()  # a serial read may be blocked with no timeout
    reader.join(timeout=1.0)
    health.join(timeout=2.0)  # it wakes on stop; a put under way finishes in milliseconds
    gw.close_recording()
    source.close()
    controller.close()
    publisher.close()
    log.info("stopped")
    # A read stuck in a driver must not keep the process alive, and a thread still inside a
    # Zenoh call when the interpreter finalizes aborts the process: leave without finalizing.
    if reader.is_alive() or health.is_alive():
        logging.shutdown()
        os._exit(gw.exit_code)
    return gw.exit_code
