"""Both directions of the contract across languages, with the real Rust crate.

Python gateway -> Zenoh -> Rust client: the Rust `watch` example receives every message of a
known replayed stream exactly once, with fields equal to the Python client's view of the same
run. Rust -> Python: frames the Rust decoder builds and encodes decode in Python to the values
the Python decoder gives for the same packets.

Cargo is required: without it these tests fail (they do not skip).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT
from gwutil import (
    Collector,
    GatewayProc,
    client,
    ep,
    free_port,
    router_config,
    wait_for,
    wait_matching,
)

from ifi_client.protocol.messages import Frame, json_dict
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.stream import StreamDecoder
from ifi_client.protocol.validate import decode_message
from ifi_client.simulator import FaultInjector, Faults, Simulator

pytestmark = [pytest.mark.e2e,  # real processes or Zenoh sessions
              pytest.mark.timeout(2400)]  # a cold cargo build may take 1800 s

CRATE = ROOT / "clients" / "rust"
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", CRATE / "target"))


@pytest.fixture(scope="module")
def examples() -> Path:
    cargo = shutil.which("cargo")
    assert cargo, "cargo is needed for the cross-language tests (install Rust with rustup)"
    p = subprocess.run([cargo, "build", "--quiet", "--examples"], cwd=CRATE,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    return TARGET / "debug" / "examples"


def test_rust_encodes_what_python_decodes_to_the_same_values(examples: Path) -> None:
    rng = random.Random(9)
    lines, expected = [], []
    for source in ("rc", "oi"):
        sim = Simulator(source=source)
        packets = [sim.packet(i) for i in range(0, 3000, 7)]
        for _ in range(200):  # arbitrary bytes behind a marker too
            p = bytearray(rng.randrange(256) for _ in range(26))
            p[0] = p[1] = 0xFF
            packets.append(bytes(p))
        for i, raw in enumerate(packets):
            f = decode_packet(raw, source == "oi", seq=i * 1_000_003, rx_time_ns=1 << 62 | i)
            lines.append(f"{source} {raw.hex()} {i * 1_000_003} {1 << 62 | i}")
            expected.append(f)
    p = subprocess.run([str(examples / "encode")], input="\n".join(lines) + "\n",
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = p.stdout.splitlines()
    assert len(out) == len(expected)
    for line, want in zip(out, expected):
        if want is None:  # undefined frame type: Rust refuses it too
            assert line.startswith("error: undefined frame type"), line
            continue
        payload = bytes.fromhex(line)
        assert decode_message(payload, want.FRAME) == want
        assert payload == want.to_msgpack()  # and byte for byte


def test_python_gateway_to_rust_client_over_zenoh(examples: Path, tmp_path: Path) -> None:
    rng_faults = FaultInjector(Faults(noise=0.03, drop=0.01), seed=2)
    rc = Simulator(source="rc", team=2468)
    capture = tmp_path / "match.bin"
    capture.write_bytes(b"".join(rng_faults.apply(rc.packet(i)) for i in range(240)))
    port = free_port()
    router = zenoh.open(router_config(port))
    watch = None
    gw = None
    try:
        with client(port) as c:
            py = Collector()
            watch = subprocess.Popen(
                [str(examples / "watch"), "--mode", "client", "--connect", ep(port),
                 "--no-multicast", "--no-history", "--team", "2468"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            assert watch.stderr is not None and "subscribed" in watch.stderr.readline()
            rust_lines: list[str] = []
            reader = threading.Thread(
                target=lambda: rust_lines.extend(iter(watch.stdout.readline, "")), daemon=True)
            reader.start()
            wait_matching(router, "ifi/2468/status")  # the Rust subscription reached the router
            c.subscribe("*", callback=py, history=False)
            wait_matching(router, "ifi/1/status")  # and the Python one (every team)
            gw = GatewayProc(["--replay", str(capture), "--speed", "8", "--no-multicast",
                              "--name", "xlang", "--mode", "client", "--connect", ep(port)],
                             tmp_path / "gw.log")
            want = [f for f in StreamDecoder().receive_data(capture.read_bytes())
                    if hasattr(f, "FRAME")]
            assert len(want) > 200
            # Both hear the replay in order: once its last frame is in on each side, anything
            # extra would have arrived before it.
            last = want[-1].seq
            wait_for(lambda: any(f.seq == last for f in py.frames())
                     and any(json.loads(x)["seq"] == last for x in rust_lines),
                     timeout=60, what=f"frame {last} on both sides")
            rust = [json.loads(x) for x in rust_lines]
            python = [json_dict(f) for f in py.frames()]
            assert [m["seq"] for m in rust] == [f.seq for f in want]  # each exactly once
            assert rust == python  # every field, receive times included
            assert {m["team"] for m in rust} == {2468}
    finally:
        if watch is not None:
            watch.terminate()
            watch.wait(timeout=10)
        if gw is not None:
            gw.stop()
        router.close()


def test_rust_latest_gateways_and_health_against_the_python_gateway(examples: Path,
                                                                    tmp_path: Path) -> None:
    port = free_port()
    gw = GatewayProc(["--simulate", "--team", "1357", "--no-multicast", "--name", "rs-gw",
                      "--listen", ep(port)], tmp_path / "gw.log")
    try:
        with client(port) as c:
            wait_for(lambda: "rs-gw" in c.gateways(timeout=0.5), what="gateway")
            wait_for(lambda: c.latest("status", 1357, timeout=0.5) is not None, what="status")

            def rust(*args: str) -> object:
                p = subprocess.run([str(examples / "watch"), "--mode", "client", "--connect",
                                    ep(port), "--no-multicast", *args], capture_output=True,
                                   text=True, timeout=60)
                assert p.returncode == 0, p.stderr
                return json.loads(p.stdout)

            assert rust("--gateways") == ["rs-gw"]
            h = wait_for(lambda: (x := rust("--health", "rs-gw")) and x["team"] == 1357 and x,
                         what="a health message after the first lock")  # health: once a second
            assert isinstance(h, dict) and h["name"] == "rs-gw"
            assert h["source"] == "simulate:rc" and h["detected_mode"] == "rc"
            st = rust("--latest", "status", "--team", "1357")
            assert isinstance(st, dict) and st["frame"] == "status" and st["team"] == 1357
            py = c.latest("status", 1357)
            assert py is not None and abs(py.seq - st["seq"]) <= 30  # both recent: 38 a second
            assert rust("--latest", "status", "--team", "999") is None
    finally:
        gw.stop()


def _gateway_keeps_history() -> bool:
    """Whether this checkout's gateway has ``serve --history-seconds``."""
    p = subprocess.run([sys.executable, "-m", "gateway", "serve", "--help"],
                       capture_output=True, text=True, timeout=60)
    return "--history-seconds" in p.stdout


def test_rust_history_reads_what_the_python_gateway_kept(examples: Path,
                                                         tmp_path: Path) -> None:
    if not _gateway_keeps_history():
        pytest.skip("this gateway has no serve --history-seconds yet")
    port = free_port()
    gw = GatewayProc(["--simulate", "--team", "1357", "--no-multicast", "--name", "rs-hist",
                      "--listen", ep(port), "--history-seconds", "60"], tmp_path / "gw.log")
    try:
        with client(port) as c:
            wait_for(lambda: "rs-hist" in c.gateways(timeout=0.5), what="gateway")

            def rust(since: str = "60") -> list[dict]:
                p = subprocess.run([str(examples / "watch"), "--mode", "client", "--connect",
                                    ep(port), "--no-multicast", "--history", "status",
                                    "--team", "1357", "--since", since],
                                   capture_output=True, text=True, timeout=60)
                assert p.returncode == 0, p.stderr
                out = json.loads(p.stdout)
                assert isinstance(out, list)
                return out

            wait_for(lambda: len(rust()) >= 40, timeout=60, what="40 status frames kept")
            # Nothing ages out of 60 s in this test: what Python reads first, Rust reads after
            # it as the start of its own list, field for field.
            python = [json_dict(f) for f in c.history("status", 1357, since=60.0)]
            frames = rust()
            assert len(python) >= 40 and len(frames) >= len(python)
            assert frames[:len(python)] == python
            assert [(f["rx_time_ns"], f["seq"]) for f in frames] == sorted(
                (f["rx_time_ns"], f["seq"]) for f in frames)
            assert len({f["seq"] for f in frames}) == len(frames)
            assert {(f["frame"], f["team"]) for f in frames} == {("status", 1357)}
            recent = rust("1")
            assert len(recent) < len(frames)
            assert all(f["seq"] > frames[0]["seq"] for f in recent)
    finally:
        gw.stop()


@pytest.mark.parametrize("confirm", [False, True], ids=["live", "confirm"])
@pytest.mark.parametrize("source", ["rc", "oi"])
def test_rust_stream_decoder_matches_python_on_damaged_streams(examples: Path, tmp_path: Path,
                                                               source: str,
                                                               confirm: bool) -> None:
    from ifi_client.protocol.stream import StreamDecoder

    for seed in range(6):
        sim = Simulator(source=source, seed=seed)
        inj = FaultInjector(Faults(noise=0.03, drop=0.02, flip=0.02, marker=0.02), seed=seed)
        stream = b"".join(inj.apply(sim.packet(i)) for i in range(1500))
        capture = tmp_path / f"cap{seed}.bin"
        capture.write_bytes(stream)
        chunk = 1 + seed * 37
        d = StreamDecoder(confirm=confirm)
        items: list = []
        for i in range(0, len(stream), chunk):
            items += d.receive_data(stream[i:i + chunk])
        items += d.end_of_stream()
        want = [{"frame": f.FRAME, "seq": f.seq, "raw": f.raw.hex()} for f in items
                if hasattr(f, "FRAME")]
        p = subprocess.run([str(examples / "decode"), "--stats",
                            *(["--confirm"] if confirm else []), str(capture), "auto", str(chunk)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        lines = [json.loads(x) for x in p.stdout.splitlines()]
        stats = lines.pop()["stats"]
        assert [{k: x[k] for k in ("frame", "seq", "raw")} for x in lines] == want, f"seed {seed}"
        assert stats == _decode_stats(d), f"seed {seed}"


def _decode_stats(d: StreamDecoder) -> dict[str, int]:
    """The counters the Rust ``decode`` example prints, from the Python decoder."""
    s = d.stats
    return {k: getattr(s, k) for k in (
        "bytes_in", "bytes_discarded", "bytes_shared", "resyncs", "candidates_rejected",
        "team_changes", "locks", "mode_changes", "phases_undecided", "layout_doubtful",
        "alternating", "held_given_up", "held_dropped")}


def _live_rule_streams() -> dict[str, tuple[bytes, int | None]]:
    """Streams the holding rule and the team hint decide (issue 20): name -> (bytes, team)."""
    rng = random.Random(4)
    by_kind = {k: Simulator(order=(k,)) for k in ("status", "extended", "legacy")}

    def irregular(order: tuple[str, ...], count: int) -> bytes:
        kinds = [order[i % len(order)] if i < 12 or rng.random() >= 0.1
                 else rng.choice([k for k in by_kind if k != order[i % len(order)]])
                 for i in range(count)]
        return b"".join(by_kind[k].packet(i) for i, k in enumerate(kinds))

    moves = tuple((60 * k + k % 4, "oi" if k % 2 else "rc") for k in range(1, 9))
    oi, rc = Simulator(source="oi"), Simulator(source="rc")
    resting = Simulator(source="oi", unplugged=(1, 2, 3, 4), packet_numbers="constant")
    hard = FaultInjector(Faults(burst=0.03, lose=0.02, marker=0.01), seed=3)
    ff = Simulator(source="oi", team=4095, channel=63)
    return {
        "order-l-e-l-s-irregular": (irregular(("legacy", "extended", "legacy", "status"), 600),
                                    None),
        "order-l-l-e-s-irregular": (irregular(("legacy", "legacy", "extended", "status"), 600),
                                    None),
        "jumper-l-l-e-s-both-ways": (Simulator(order=("legacy", "legacy", "extended", "status"),
                                               jumper=moves).stream(560), None),
        "alternating": (b"".join(oi.packet(i) if i % 2 == 0 else rc.packet(i)
                                 for i in range(400)), None),
        "resting-oi-undecided": (resting.packet(0) * 200, None),
        "resting-oi-team-1234": (resting.packet(0) * 200, 1234),
        "hard-damage-team-4095": (b"".join(hard.apply(ff.packet(i)) for i in range(1500)), None),
    }


@pytest.mark.parametrize("confirm", [False, True], ids=["live", "confirm"])
@pytest.mark.parametrize("name", list(_live_rule_streams()))
def test_rust_stream_decoder_matches_python_on_the_live_rules(examples: Path, tmp_path: Path,
                                                             name: str, confirm: bool) -> None:
    stream, team = _live_rule_streams()[name]
    capture = tmp_path / f"{name}.bin"
    capture.write_bytes(stream)
    chunk = 1 + len(name) * 7
    d = StreamDecoder(confirm=confirm, team=team)
    items: list = []
    for i in range(0, len(stream), chunk):
        items += d.receive_data(stream[i:i + chunk])
    items += d.end_of_stream()
    want = [{"frame": f.FRAME, "seq": f.seq, "raw": f.raw.hex()} for f in items
            if hasattr(f, "FRAME")]
    hint = ["--team", str(team)] if team is not None else []
    p = subprocess.run([str(examples / "decode"), "--stats",
                        *(["--confirm"] if confirm else []), *hint, str(capture), "auto",
                        str(chunk)],
                       capture_output=True, text=True, timeout=120)
    undecided = d.stats.phases_undecided > 0 and not d.stats.packets_total
    assert p.returncode == (1 if undecided else 0), p.stderr
    assert ("phases fit equally" in p.stderr) == (d.stats.phases_undecided > 0), p.stderr
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    stats = lines.pop()["stats"]
    assert [{k: x[k] for k in ("frame", "seq", "raw")} for x in lines] == want
    assert stats == _decode_stats(d)


def test_history_on_a_wildcard_gives_the_latest_of_every_key_in_both_languages(
        examples: Path, tmp_path: Path) -> None:
    """The contract of schemas/CLIENT.md: a late joiner on ``ifi/*/*`` gets the latest message
    of every key at once, from Python and from Rust alike."""
    first, second = Simulator(source="rc", team=2468), Simulator(source="rc", team=1357)
    capture = tmp_path / "two-teams.bin"
    capture.write_bytes(b"".join(first.packet(i) for i in range(60))
                        + b"".join(second.packet(i) for i in range(60, 120)))
    decoder = StreamDecoder()
    frames = [f for f in decoder.receive_data(capture.read_bytes()) + decoder.end_of_stream()
              if isinstance(f, Frame)]
    latest = {(f.team, f.FRAME): f.seq for f in frames}
    assert len(frames) >= 110 and set(latest) == {(t, k) for t in (2468, 1357)
                                                   for k in ("legacy", "extended", "status")}
    port = free_port()
    gw = GatewayProc(["--replay", str(capture), "--speed", "max", "--no-multicast",
                      "--name", "hist", "--listen", ep(port)], tmp_path / "gw.log")
    try:
        with client(port) as c:
            wait_for(lambda: (h := c.health("hist", timeout=0.5)) is not None
                     and h.source_state == "finished" and h.packets["status"] > 0,
                     timeout=30, what="the replay to finish")
            py = Collector()
            c.subscribe("*", callback=py)  # history on
            wait_for(lambda: len(py) >= len(latest), what="history from Python")
            got_py = {(f.team, f.FRAME): f.seq for f in py.frames()}
            p = subprocess.run([str(examples / "watch"), "--mode", "client", "--connect",
                                ep(port), "--no-multicast", "--count", str(len(latest))],
                               capture_output=True, text=True, timeout=60)
            assert p.returncode == 0, p.stderr
            got_rust = {(m["team"], m["frame"]): m["seq"]
                        for m in map(json.loads, p.stdout.splitlines())}
        assert got_py == latest
        assert got_rust == latest
        assert len(py) == len(latest)  # one message a key, nothing older
    finally:
        gw.stop()
