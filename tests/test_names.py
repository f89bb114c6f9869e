"""The team's map: the shared vectors (also read by the Rust crate), the schema agreeing with
the reader, the arithmetic pinned by hand, hostile payloads, bad files on the command line,
and the map travelling from ``serve --map`` to a client that joins late."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest
import zenoh
from conftest import SCHEMAS, VECTORS
from jsonschema import Draft202012Validator

from ifi_client.protocol import keys
from ifi_client.protocol.layout import DEFAULT_BATTERY_SCALE
from ifi_client.protocol.names import (
    BUTTON,
    MAX_MAP_BYTES,
    SOURCES,
    MapError,
    load_map,
    map_from_dict,
    map_from_payload,
    map_from_toml,
)
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.validate import frame_from_dict

DOC = json.loads((VECTORS / "map.json").read_text())
SCHEMA = json.loads((SCHEMAS / "map.schema.json").read_text())
VALID = DOC["valid"]
INVALID = DOC["invalid"]


def schema_errors(doc: object) -> list[str]:
    return [e.message for e in Draft202012Validator(SCHEMA).iter_errors(doc)]


def test_the_map_schema_is_a_schema_naming_every_source() -> None:
    Draft202012Validator.check_schema(SCHEMA)
    props = SCHEMA["properties"]
    assert set(props) == {"version", *SOURCES}
    for source, (kind, _) in SOURCES.items():
        assert props[source] == {"$ref": f"#/$defs/{kind}_entry"}, source


def test_vector_file_has_cases() -> None:
    assert len(VALID) >= 3 and len(INVALID) >= 20
    names = [c["name"] for c in VALID + INVALID]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("case", VALID, ids=[c["name"] for c in VALID])
def test_valid_vectors(case: dict) -> None:
    m = map_from_toml(case["toml"])
    assert m.doc == case["map"], "TOML reads as the JSON form"
    assert not schema_errors(case["map"])
    assert m.to_msgpack().hex() == case["msgpack"]
    assert map_from_payload(bytes.fromhex(case["msgpack"])) == m
    for f in case["frames"]:
        frame = frame_from_dict({**f["message"], "raw": bytes.fromhex(f["message"]["raw"])})
        assert [v.to_dict() for v in m.named(frame)] == f["named"]


@pytest.mark.parametrize("case", INVALID, ids=[c["name"] for c in INVALID])
def test_invalid_vectors(case: dict) -> None:
    with pytest.raises(MapError) as err:
        if "map" in case:
            map_from_dict(case["map"])
        else:
            map_from_toml(case["toml"])
    assert err.value.entry == case["entry"]
    text = str(err.value)
    assert "\n" not in text and len(text) < 400
    if case["entry"] is not None:
        assert text.startswith(f"entry {case['entry']}: ")
    if "map" in case:
        # What the schema can say it says too; the rest is the readers' extra rules.
        assert bool(schema_errors(case["map"])) == case["schema_refuses"], case["name"]
        payload = msgpack.packb(case["map"])
        with pytest.raises(MapError):
            map_from_payload(payload)


def frame(kind: str, body: dict[int, int]):
    p = bytearray(26)
    p[0] = p[1] = 0xFF
    bit_a, bit_c = {"legacy": (0, 0), "extended": (1, 0), "status": (1, 1), "oi": (0, 0)}[kind]
    p[7] = bit_a << 4 | 4
    p[9] = 0xD2
    p[11] = bit_c << 7 | 7
    for off, v in body.items():
        p[off] = v
    f = decode_packet(bytes(p), kind == "oi")
    assert f is not None and f.FRAME == kind
    return f


def test_arithmetic_by_hand() -> None:
    m = map_from_toml("""
[user_byte1]
name = "arm"
signed = true
scale = 0.5
offset = 10
[user_byte3]
name = "plain"
[user_byte4]
name = "neg"
signed = true
[main_battery]
scale = 0.0637
offset = 0.4
[backup_battery]
""")
    ext = frame("extended", {16: 0xFF, 8: 0x80, 10: 0x80})
    got = {v.key: (v.raw, v.value) for v in m.named(ext)}
    assert got == {"arm": (-1, 9.5), "plain": (128, 128), "neg": (-128, -128)}
    assert isinstance(got["plain"][1], int)
    st = frame("status", {16: 100, 18: 10})
    got = {v.key: v for v in m.named(st)}
    assert got["main_battery"].value == pytest.approx(100 * 0.0637 + 0.4)
    assert got["main_battery"].unit == "V"
    assert got["backup_battery"].value == 10 * DEFAULT_BATTERY_SCALE  # IFI's formula by default
    assert m.named(frame("oi", {})) == []


def test_relay_button_and_labels() -> None:
    m = map_from_toml("""
[relay2]
name = "winch"
labels = { -1 = "down", 0 = "stop", 1 = "up" }
[port2_aux2]
name = "brake"
[user_byte2]
name = "step"
labels = { 3 = "score" }
""")
    # LED byte 1 bit 6 relay 2 reverse (red), bit 7 forward (green).
    fwd = {v.key: v for v in m.named(frame("legacy", {19: 0x80, 5: 3}))}
    assert (fwd["winch"].raw, fwd["winch"].label) == (1, "up")
    assert (fwd["step"].label, fwd["step"].text) == ("score", "score")
    rev = {v.key: v for v in m.named(frame("status", {19: 0x40, 5: 4}))}
    assert (rev["winch"].raw, rev["winch"].label) == (-1, "down")
    assert (rev["step"].label, rev["step"].text) == (None, "4")
    # SWITCHES_B bits 0-3 are port 2: bit 3 aux2.
    oi = {v.key: v for v in m.named(frame("oi", {5: 0x08}))}
    assert oi["brake"].value is True and SOURCES["port2_aux2"][0] == BUTTON


def test_hostile_payloads_are_refused_whole() -> None:
    with pytest.raises(MapError, match="more than"):
        map_from_payload(b"\x80" * (MAX_MAP_BYTES + 1))
    with pytest.raises(MapError, match="not msgpack"):
        map_from_payload(b"\xc1")
    for deep in (b"\x91" * 60_000 + b"\x00", b"\x81\xa1a" * 20_000 + b"\x00"):
        with pytest.raises(MapError):  # nesting within the size bound: refused, no crash
            map_from_payload(deep)
    with pytest.raises(MapError, match="table of entries"):
        map_from_payload(msgpack.packb([1, 2]))
    with pytest.raises(MapError):
        map_from_payload(msgpack.packb({1: {}}))
    good = {"pwm1": {"name": "ok"}}
    with pytest.raises(MapError) as err:
        map_from_payload(msgpack.packb({**good, "pwm2": {"name": "x" * 10_000}}))
    assert len(str(err.value)) < 400  # a long hostile string is not echoed whole


def test_a_bad_file_names_the_file_and_the_entry(tmp_path: Path) -> None:
    bad = tmp_path / "robot.toml"
    bad.write_text('[pwm3]\nname = "left drive"\n')
    with pytest.raises(MapError, match=r"^.*robot\.toml: entry pwm3: name must be"):
        load_map(str(bad))
    with pytest.raises(MapError, match="cannot read"):
        load_map(str(tmp_path / "missing.toml"))
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(MapError, match="not UTF-8"):
        load_map(str(bad))


def test_map_key() -> None:
    assert keys.map_key("ifi", 1234) == "ifi/1234/map"
    assert keys.map_key("a/b") == "a/b/*/map"
    assert keys.parse_key("ifi", "ifi/1234/map") == keys.FrameKey(1234, keys.MAP)
    assert keys.KINDS == ("oi", "legacy", "extended", "status", "raw")


@pytest.mark.e2e  # `python -m gateway` subprocesses
@pytest.mark.parametrize("command", [["serve", "--simulate", "--no-multicast"],
                                     ["decode", "CAPTURE"]])
def test_cli_refuses_a_bad_map_in_one_line(tmp_path: Path, command: list[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[user_byte1]\nscale = 'big'\n")
    capture = tmp_path / "c.bin"
    capture.write_bytes(b"")
    argv = [a if a != "CAPTURE" else str(capture) for a in command]
    r = subprocess.run([sys.executable, "-m", "gateway", *argv, "--map", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "entry user_byte1: scale must be a finite number" in lines[0]


@pytest.mark.e2e
def test_the_map_reaches_a_late_client_and_hostile_maps_change_nothing(tmp_path: Path) -> None:
    import threading

    from gwutil import (
        GatewayProc,
        client,
        free_port,
        serve_args,
        wait_for,
        wait_matching,
        zenoh_session,
    )

    from ifi_client.protocol.messages import Frame

    robot = tmp_path / "robot.toml"
    robot.write_text(VALID[0]["toml"])
    port = free_port()
    gw = GatewayProc(serve_args("--simulate", "--map", str(robot), port=port),
                     tmp_path / "gw.log")
    try:
        with client(port) as early:
            wait_for(lambda: "test-gw" in early.gateways(timeout=0.5), what="the gateway")
            wait_for(lambda: early.latest("status", 1234, timeout=0.5), what="a frame")
        with client(port) as c:  # joins after the map was published: gets it from the cache
            got: list[tuple[int, object]] = []
            lock = threading.Lock()

            def on_map(team: int, m: object) -> None:
                with lock:
                    got.append((team, m))

            maps = c.follow_maps(callback=on_map)
            wait_for(lambda: got, what="the cached map")
            assert got[0] == (1234, load_map(str(robot)))
            frames = c.subscribe("*", team=1234)
            f = wait_for(lambda: next((m for m in [frames.get(0.2)] if isinstance(m, Frame)),
                                      None), what="a frame")
            assert c.named(f) == load_map(str(robot)).named(f) and c.named(f)
            # Someone else publishes garbage on the map key: refused, counted, nothing changes.
            with zenoh_session(port) as evil:
                key = keys.map_key("ifi", 1234)
                # A session just opened drops its puts until it has heard who subscribes, and
                # Zenoh's default congestion control may drop the oversized (fragmented) one on
                # a loaded machine: the attacker blocks, so all three arrive to be refused. An
                # advanced subscriber holds live samples while a history query of its own is
                # unanswered, up to Zenoh's 10 s query timeout: hence the longer wait.
                wait_matching(evil, key)
                for payload in (b"\xc1", msgpack.packb({"pwm1": {"name": "bad name"}}),
                                b"\x00" * (MAX_MAP_BYTES + 10)):
                    evil.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                wait_for(lambda: maps.errors >= 3, timeout=30,
                         what=lambda: f"three refused maps, not {maps.errors}: {maps.last_error!r}")
            assert "entry pwm1" in maps.last_error or "more than" in maps.last_error
            assert c.map_for(1234) == load_map(str(robot))
            assert frames.errors == 0, frames.last_error  # "*" never mistakes the map for a frame
            override = map_from_toml('[pwm1]\nname = "only"\n')
            c.set_map(override)
            assert c.map_for(1234) is override
    finally:
        gw.stop()


def test_watch_view_block_groups_named_values() -> None:
    from types import SimpleNamespace

    from ifi_client.tools.maparg import named_lines

    m = map_from_toml(VALID[0]["toml"])
    ext = frame("extended", {16: 0xC8, 5: 1})
    st = frame("status", {16: 200, 22: 3})
    lines = named_lines(SimpleNamespace(named=m.named), [ext, st])
    assert lines[0] == ""
    assert "arm: arm_angle -174 deg" in lines
    assert "auto: auto_step drive out" in lines  # the first frame carrying a key wins
    named = next(line for line in lines if line.startswith("named: "))
    assert "main_battery 12.94 V" in named and "master_error bad SPI mode" in named
    assert named_lines(SimpleNamespace(named=lambda f: []), [ext]) == []


@pytest.mark.e2e
def test_web_page_shows_named_values_beside_raw_ones(tmp_path: Path) -> None:
    import shutil

    from gwutil import ENV, GatewayProc, ep, free_port, wait_for
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    driver_path = shutil.which("chromedriver") or "/usr/bin/chromedriver"
    assert Path(chromium).exists() and Path(driver_path).exists(), "chromium is needed"
    robot = tmp_path / "robot.toml"
    robot.write_text(VALID[0]["toml"])
    zport, http = free_port(), free_port()
    gw = GatewayProc(serve_args_map(robot, zport), tmp_path / "gw.log")
    web = None
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", f"--user-data-dir={tmp_path / 'c'}"):
        opts.add_argument(flag)
    browser = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        web = subprocess.Popen([sys.executable, "-m", "ifi_client.tools.web", "--bind",
                                f"127.0.0.1:{http}", "--mode", "client", "--connect",
                                ep(zport), "--no-multicast"], env=ENV, stderr=subprocess.PIPE,
                               text=True)
        assert web.stderr is not None and "dashboard on" in web.stderr.readline()
        browser.get(f"http://127.0.0.1:{http}/")

        def row(key: str) -> list[str]:
            cells = browser.find_elements(By.CSS_SELECTOR, f'#named tr[data-key="{key}"] > *')
            return [c.text for c in cells]

        wait_for(lambda: len(row("arm/arm_angle")) == 3 and row("arm/arm_angle")[1],
                 timeout=30, what="the named-values table")
        arm = row("arm/arm_angle")
        assert arm[1].endswith(" deg") and arm[2].startswith("raw ")
        assert row("main_battery")[1].endswith(" V")
        assert browser.find_element(By.ID, "main-volts").text != "-"  # raw values stay
    finally:
        browser.quit()
        if web is not None:
            web.terminate()
            web.wait(timeout=10)
        gw.stop()


def serve_args_map(robot: Path, port: int) -> list[str]:
    from gwutil import serve_args

    return serve_args("--simulate", "--map", str(robot), port=port)
