"""Seed ``tests/captures/`` with simulated captures, one for each case the decoder must hold
on (issue 8, sections 1-3), each named after what it shows, and write their expected output.

Real captures sent by users go in the same folder (``scripts/dev accept-capture FILE``); this
script only rewrites the simulated ones.

    python tools/make_captures.py
"""

from __future__ import annotations

from pathlib import Path

from gateway.capture_cmd import accept_capture
from ifi_client.simulator import FaultInjector, Faults, Simulator

OUT = Path(__file__).resolve().parent.parent / "tests" / "captures"
NOISY = Faults(noise=0.01, drop=0.005, flip=0.005, marker=0.003)


def clean(count: int, **kw: object) -> bytes:
    return Simulator(**kw).stream(count)  # type: ignore[arg-type]


def noisy(count: int, seed: int, **kw: object) -> bytes:
    sim = Simulator(seed=seed, **kw)  # type: ignore[arg-type]
    inj = FaultInjector(NOISY, seed=seed)
    return b"".join(inj.apply(sim.packet(i)) for i in range(count))


#: An OI at rest: every port unplugged (every axis 255), checksums that follow the data and a
#: packet number that does not change, so every packet is the same and several phases fit.
RESTING = Simulator(source="oi", unplugged=(1, 2, 3, 4), packet_numbers="constant").packet(0)

#: name: (bytes, source[, team hint]).
CAPTURES: dict[str, tuple[bytes, str] | tuple[bytes, str, int]] = {
    "rc-packet-number-counts": (clean(300), "auto"),
    "rc-packet-number-constant": (clean(300, packet_numbers="constant"), "auto"),
    "rc-packet-number-counts-down": (clean(300, packet_numbers="decrement"), "auto"),
    "rc-packet-number-shared-by-triplet": (clean(300, packet_numbers="shared-by-triplet"),
                                           "auto"),
    "rc-packet-number-random": (clean(300, packet_numbers="random"), "auto"),
    "oi-ports-3-4-unplugged-packet-number-constant": (
        clean(300, source="oi", packet_numbers="constant"), "auto"),
    "oi-every-port-unplugged": (clean(300, source="oi", unplugged=(1, 2, 3, 4)), "auto"),
    "oi-idle-packet-number-constant-undecided": (
        Simulator(source="oi", packet_numbers="constant").packet(0) * 200, "auto"),
    "rc-team-4095-channel-63": (clean(300, team=4095, channel=63), "auto"),
    "rc-frame-order-status-legacy-extended": (
        clean(300, order=("status", "legacy", "extended")), "auto"),
    "rc-frame-order-legacy-extended-status": (
        clean(300, order=("legacy", "extended", "status")), "auto"),
    "rc-legacy-only-firmware-before-2004": (clean(300, order=("legacy",)), "rc"),
    "jumper-rc-to-oi-and-back": (clean(600, jumper=((200, "oi"), (400, "rc"))), "auto"),
    "jumper-oi-to-rc-twice": (
        clean(600, source="oi", jumper=((150, "rc"), (300, "oi"), (450, "rc"))), "auto"),
    "rc-noisy-bursts-lost-bytes-flips-markers": (noisy(1000, 21), "auto"),
    "oi-noisy-bursts-lost-bytes-flips-markers": (noisy(1000, 22, source="oi"), "auto"),
    "rc-noisy-packet-number-constant": (noisy(1000, 23, packet_numbers="constant"), "auto"),
    "rc-noisy-team-4095-channel-63": (noisy(1000, 24, team=4095, channel=63), "auto"),
    "jumper-noisy-rc-to-oi-and-back": (
        noisy(900, 25, jumper=((300, "oi"), (600, "rc"))), "auto"),
    "oi-at-rest-every-port-unplugged-undecided": (RESTING * 200, "auto"),
    "oi-at-rest-every-port-unplugged-team-1234": (RESTING * 200, "auto", 1234),
    "rc-frame-order-legacy-extended-legacy-status": (
        clean(300, order=("legacy", "extended", "legacy", "status")), "auto"),
    "rc-frame-order-legacy-legacy-extended-status": (
        clean(300, order=("legacy", "legacy", "extended", "status")), "auto"),
    "oi-and-rc-alternating-every-packet": (
        b"".join(Simulator(source="oi").packet(i) if i % 2 == 0 else Simulator().packet(i)
                 for i in range(300)), "auto"),
}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, (data, source, *team) in CAPTURES.items():
        path = OUT / f"{name}.bin"
        path.write_bytes(data)
        accept_capture(str(path), source, team=team[0] if team else None)


if __name__ == "__main__":
    main()
