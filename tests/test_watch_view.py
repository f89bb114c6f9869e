"""ifi-watch's live view as a user sees it: on a pseudo-terminal whose size the test sets
(``TIOCSWINSZ``), reading what it draws. The view fits 80x24 and follows a resize; says when
no gateway is found; greys the gateway's line once it is gone; keeps on screen that two
gateways publish for the team, with the ``--gateway`` that pins one; and sends the terminal no
control, format or separator character from the network."""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Callable

import pytest
import zenoh
from gwutil import ENV, GatewayProc, ep, free_port, router_config, wait_for

from ifi_client.protocol.names import NamedValue
from ifi_client.protocol.packet import decode_packet
from ifi_client.simulator import Simulator
from ifi_client.tools.watch import GREY, View, clean, visible_len

fcntl = pytest.importorskip("fcntl")
termios = pytest.importorskip("termios")

WATCH = [sys.executable, "-m", "ifi_client.tools.watch"]
ESCAPE = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


class Terminal:
    """ifi-watch on a pseudo-terminal of a given size; ``screens`` are what it drew, each
    as its lines (escapes kept)."""

    def __init__(self, args: list[str], cols: int = 80, rows: int = 24) -> None:
        self.master, slave = os.openpty()
        self.resize(cols, rows, signal_it=False)
        self.proc = subprocess.Popen(WATCH + args, stdin=slave, stdout=slave, stderr=slave,
                                     env=ENV, start_new_session=True)
        os.close(slave)
        self._data = bytearray()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:  # EIO: the other side closed
                return
            if not chunk:
                return
            with self._lock:
                self._data += chunk

    def resize(self, cols: int, rows: int, signal_it: bool = True) -> None:
        fcntl.ioctl(self.master, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        if signal_it:  # what the terminal's kernel side sends its foreground process
            self.proc.send_signal(signal.SIGWINCH)

    def text(self) -> str:
        with self._lock:
            return self._data.decode(errors="replace")

    def screens(self) -> list[list[str]]:
        """Every whole screen drawn so far (the last, still being drawn, left out)."""
        parts = self.text().split("\x1b[H")[1:-1]
        out = []
        for part in parts:
            part = part.replace("\r", "").split("\x1b[J")[0]
            out.append([line.replace("\x1b[K", "") for line in part.split("\n")][:-1])
        return out

    def wait_screen(self, test: Callable[[str], bool], what: str,
                    timeout: float = 30.0) -> list[str]:
        def found() -> list[str] | None:
            return next((s for s in reversed(self.screens()) if test("\n".join(s))), None)

        try:
            return wait_for(found, timeout, what)
        except AssertionError:
            last = self.screens()[-1:] or [[self.text()[-2000:]]]
            raise AssertionError(f"{what}; last screen:\n" + "\n".join(last[0])) from None

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(timeout=5)
        self._reader.join(timeout=5)
        os.close(self.master)
        return rc


def plain(line: str) -> str:
    return ESCAPE.sub("", line)


def assert_fits(screen: list[str], cols: int, rows: int) -> None:
    assert len(screen) <= rows - 1, f"{len(screen)} lines on {rows} rows"
    for line in screen:
        assert len(plain(line)) <= cols, (len(plain(line)), plain(line))


def client_args(port: int) -> list[str]:
    return ["--mode", "client", "--connect", ep(port), "--no-multicast"]


def gateway(tmp_path, port: int, name: str) -> GatewayProc:
    return GatewayProc(["--simulate", "--no-multicast", "--name", name, "--mode", "client",
                        "--connect", ep(port)], tmp_path / f"{name}.log")


@pytest.mark.e2e
def test_the_view_fits_80x24_follows_a_resize_and_greys_a_gone_gateway(tmp_path) -> None:
    port = free_port()
    router = zenoh.open(router_config(port))
    gw = gateway(tmp_path, port, "fit-gw")
    term = Terminal(client_args(port), 80, 24)
    try:
        screen = term.wait_screen(lambda s: "live" in s and "main battery" in s
                                  and "PWM 16" in s, "a live RC screen")
        assert_fits(screen, 80, 24)
        assert any("PWM  1" in line and "PWM  9" in line for line in screen)  # two columns
        term.resize(60, 16)
        screen = term.wait_screen(lambda s: "make the terminal taller" in s, "a cut screen")
        assert_fits(screen, 60, 16)
        term.resize(100, 40)
        screen = term.wait_screen(lambda s: "errors: master" in s and "taller" not in s,
                                  "the whole screen again")
        assert_fits(screen, 100, 40)
        gw.stop()
        screen = term.wait_screen(lambda s: "gone" in s and "STALE" in s, "the gateway gone")
        line = next(x for x in screen if plain(x).startswith("gateway fit-gw"))
        assert line.startswith(GREY), repr(line)  # state and rates: history, greyed
        assert "[open]" in plain(line)
    finally:
        gw.stop()
        rc = term.stop()
        router.close()
    assert rc == 0
    assert "Traceback" not in term.text()


@pytest.mark.e2e
def test_the_view_says_no_gateway_found() -> None:
    term = Terminal(["--listen", ep(free_port()), "--no-multicast"], 80, 24)
    try:
        screen = term.wait_screen(lambda s: "no gateway found" in s, "no gateway found")
        assert_fits(screen, 80, 24)
        assert "waiting for data" in plain(screen[0])
    finally:
        term.stop()


@pytest.mark.e2e
def test_two_gateways_for_one_team_stay_on_screen_with_the_pin_to_use(tmp_path) -> None:
    port = free_port()
    router = zenoh.open(router_config(port))
    gws = [gateway(tmp_path, port, name) for name in ("pit-a", "pit-b")]
    term = pinned = None
    try:
        term = Terminal(client_args(port), 80, 24)
        screen = term.wait_screen(
            lambda s: "2 Zenoh sessions publish for team 1234" in s and "pit-a" in s
            and "pit-b" in s, "the conflict on screen")
        at = next(i for i, x in enumerate(screen) if "Zenoh sessions publish" in x)
        assert "pin one with --gateway NAME" in screen[at + 1]
        assert_fits(screen, 80, 24)
        # It stays: screens drawn later still say it.
        n = len(term.screens())
        wait_for(lambda: len(term.screens()) > n + 20, 30, "twenty more screens")
        assert all("Zenoh sessions publish" in "\n".join(s) for s in term.screens()[n:]
                   if any("main battery" in x for x in s))
        pinned = Terminal([*client_args(port), "--gateway", "pit-a"], 80, 24)
        screen = pinned.wait_screen(
            lambda s: re.search(r"pinned to gateway pit-a; [1-9]\d* messages from other "
                                r"sessions ignored", s) is not None, "the pin and its count")
        assert not any("Zenoh sessions publish" in x for x in screen)
        assert any(plain(x).startswith("gateway pit-a") for x in screen)
    finally:
        for g in gws:
            g.stop()
        for t in (term, pinned):
            if t is not None:
                t.stop()
        router.close()


# -- what reaches the terminal ---------------------------------------------------------------

UNSAFE_TEXT = "a\u202eb\u200bc\u2028d\u2029e\x1b[2Jf\x9bg\u2066h"


def test_clean_drops_format_separator_and_control_characters() -> None:
    assert clean(UNSAFE_TEXT) == "a" + "bc" + "d" + "e[2Jf" + "g" + "h"
    assert clean("ünïcödé 日本 ok") == "ünïcödé 日本 ok"


class LabelsFrom:
    """What the view asks a Client for (``named``): here, one value whose label holds what a
    map's text rules may let through, or a forged map may carry."""

    def named(self, frame: object) -> list[NamedValue]:
        return [NamedValue("auto/mode", "user_byte1", "mode", "auto", "", 0, 0,
                           "auto\u202eevil\u2028x\u200by")]


def test_named_values_are_cleaned_and_the_screen_fits() -> None:
    view = View()
    view.named_from = LabelsFrom()  # type: ignore[assignment]
    sim = Simulator()
    for i in range(6):
        f = decode_packet(sim.packet(i))
        if f is not None:
            view.on_frame(f)
    lines = view.render(80, 24)
    text = "\n".join(lines)
    assert "auto: mode autoevilxy" in text
    assert not any(c in text for c in "\u202e\u2028\u2029\u200b")
    assert len(lines) <= 23 and all(visible_len(x) <= 80 for x in lines)
