"""What a client does where no wire vector looks (schemas/CLIENT.md): the subscription queue
and team following. Pure, no session: the Rust crate's unit tests pin the same rules."""

from __future__ import annotations

from ifi_client.client import Subscription, TeamFollower
from ifi_client.protocol.messages import RawPacket


def _raw(seq: int) -> RawPacket:
    return RawPacket(seq, 0, "legacy", 1, bytes(26))


def test_a_full_queue_drops_the_oldest_and_counts_it() -> None:
    sub = Subscription(queue_size=4)
    for seq in range(7):
        sub._push(_raw(seq))
    assert sub.dropped == 3
    assert [m.seq for m in iter(lambda: sub.get(timeout=0), None)] == [3, 4, 5, 6]


def test_a_closed_subscription_still_hands_over_what_it_queued_then_ends() -> None:
    sub = Subscription(queue_size=8)
    sub._push(_raw(1))
    sub._push(_raw(2))
    sub._closed = True  # as close() leaves it, without a Zenoh subscriber to undeclare
    assert [m.seq for m in sub] == [1, 2]


def test_keeps_the_first_team_until_it_falls_silent() -> None:
    f = TeamFollower(switch_after=3.0)
    assert f.accept(1234, now=0.0)
    assert not f.accept(321, now=0.5)  # a second robot while the first still talks
    assert f.accept(1234, now=1.0)
    assert not f.accept(321, now=3.9)  # 2.9 s of silence: not yet
    assert f.accept(321, now=4.1)  # 3.1 s: the view moves
    assert f.team == 321
    assert not f.accept(1234, now=4.2)


def test_the_mode_comes_from_a_config_file_when_no_option_gives_it(tmp_path) -> None:
    from ifi_client.client.session import SessionOptions

    conf = tmp_path / "laptop.json5"
    conf.write_text('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:7447"]}}')
    options = SessionOptions(config_file=str(conf))
    assert options.effective_mode == "client"
    options.to_config()  # a client whose file names its router needs no --connect
    assert SessionOptions(mode="router", config_file=str(conf)).effective_mode == "router"
    assert SessionOptions().effective_mode == "peer"


def test_every_session_turns_zenoh_shared_memory_off(tmp_path) -> None:
    # Its handoff reactor wakes a session 20 times a second while any peer is connected.
    from ifi_client.client.session import SHM_KEY, SessionOptions

    assert SessionOptions().to_config().get_json(SHM_KEY) == "false"
    conf = tmp_path / "z.json5"
    conf.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    assert SessionOptions(config_file=str(conf)).to_config().get_json(SHM_KEY) == "false"
