"""A serial line that cycles through hundreds of team numbers (noise, or an attack on the port)
costs the gateway a bounded amount: the keys of at most ``MAX_TEAMS`` teams are kept, memory
comes back to where honest input left it, a query gets a bounded number of replies, and the
log says so once a second at most."""

from __future__ import annotations

from pathlib import Path

import pytest
from gwutil import Collector, Pty, client, free_port, serve_args, start_gateway, wait_for

from gateway.publisher import MAX_TEAMS
from ifi_client.simulator import Simulator

pytestmark = pytest.mark.e2e

TEAMS = 400
PER_TEAM = 12  # enough for the decoder to lock on each new team


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_a_team_flood_is_bounded(tmp_path, procs) -> None:
    port = free_port()
    pty = Pty()
    gw = start_gateway(procs, tmp_path, serve_args("--serial", pty.device, port=port))
    honest = Simulator(source="rc", team=1234)
    with client(port) as c:
        got = Collector()
        c.subscribe("status", team=1234, callback=got, history=False)
        wait_for(lambda: "test-gw" in c.gateways(timeout=0.5), what="the gateway")
        pty.write_paced([honest.packet(i) for i in range(300)], rate_hz=400)
        wait_for(lambda: len(got) >= 90, what="honest status frames")
        before = rss_mb(gw.proc.pid)

        flood = b"".join(Simulator(source="rc", team=(2000 + t) % 4096).stream(PER_TEAM)
                         for t in range(TEAMS))
        pty.write(flood)
        wait_for(lambda: (h := c.health("test-gw", timeout=0.5)) is not None
                 and h.extra.get("teams_forgotten", 0) >= TEAMS - MAX_TEAMS - 8,
                 timeout=60, what="the flood decoded and its teams forgotten")
        n = len(got)
        pty.write_paced([honest.packet(i) for i in range(300, 600)], rate_hz=400)
        wait_for(lambda: len(got) >= n + 90, what="honest status frames after the flood")

        replies = c.session.get("ifi/**", timeout=2.0)
        keys = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        teams = {k.split("/")[1] for k in keys if k.split("/")[1].isdigit()}
        assert "1234" in teams
        assert len(teams) <= MAX_TEAMS, sorted(teams)
        health = c.health("test-gw")
        assert health is not None and len(health.teams_seen) <= MAX_TEAMS
        after = rss_mb(gw.proc.pid)
    assert after - before < 20, (before, after)
    lines = [ln for ln in gw.text().splitlines() if "team" in ln]
    assert len(lines) < 60, "\n".join(lines[:80])  # about one a second, not one a team
