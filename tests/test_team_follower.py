"""TeamFollower: tools given no team show one robot at a time."""

from __future__ import annotations

from ifi_client.client import TeamFollower


def test_keeps_the_first_team_until_it_falls_silent() -> None:
    f = TeamFollower(switch_after=3.0)
    assert f.accept(1234, now=0.0)
    assert not f.accept(321, now=0.5)  # a second robot while the first still talks
    assert f.accept(1234, now=1.0)
    assert not f.accept(321, now=3.9)  # 2.9 s of silence: not yet
    assert f.accept(321, now=4.1)  # 3.1 s: the view moves
    assert f.team == 321
    assert not f.accept(1234, now=4.2)
