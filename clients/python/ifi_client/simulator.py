"""A synthetic Dashboard-port stream that behaves like a robot on the field.

Packet ``i`` is a pure function of ``i`` and the seed, so a stream can be regenerated for
comparison and the simulator itself holds no clock (the gateway paces it). What it models:

* RC mode: Status, Extended and Legacy frames interlaced in that order, the packet number
  advancing by one per packet. PWMs 1-4 follow two sweeping joysticks (arcade drive), PWMs
  5-8 follow slower mechanisms, PWM 11 and 12 are pinned at 255 and PWM 13 at 0 (so every
  Legacy frame carries ``FF FF`` in its data), the rest idle at 127. LEDs follow PWM 1, 2 and the
  relays. The main battery sags with the drive load and recovers, the low-battery flag and a
  user warning follow it; a breaker trips every ~40 s for ~3 s (breaker panel bytes in user
  bytes 3-6, its number in user byte 1).
* OI mode: ports 1 and 2 sweep with buttons pressed now and then; ports 3 and 4 are unplugged
  and read 255 on every axis, which puts ``FF FF`` at fixed offsets in every packet.
* Checksum bytes are random: IFI's algorithm is proprietary and nothing checks them.
* The open points of the protocol, as options: ``packet_numbers`` (increment, constant,
  decrement, shared-by-triplet, random), ``order`` (any RC frame order, or Legacy alone),
  ``unplugged`` (which OI ports read 255), ``jumper`` (moves between layouts at given packets).

``FaultInjector`` damages a stream the way a radio link and a serial line do (noise bursts,
mostly-``FF`` bursts, lost bytes, flipped bits, damaged markers) and records which packets went
out intact, so tests can score a decoder against the truth.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterator
from dataclasses import dataclass, field

from ifi_client.errors import ArgumentError
from ifi_client.protocol.layout import (
    AUX_OFFSET,
    CHECKSUM_A_OFFSET,
    CHECKSUM_B_OFFSET,
    CTRL_A_OFFSET,
    CTRL_B_OFFSET,
    CTRL_C_OFFSET,
    DEFAULT_BATTERY_SCALE,
    EXT_CONFIG1_OFFSET,
    EXT_CONFIG2_OFFSET,
    EXT_PWM15_OFFSET,
    EXT_PWM16_OFFSET,
    EXT_USER_BYTE_OFFSETS,
    EXT_USER_CMD_OFFSET,
    LED1_OFFSET,
    LED2_OFFSET,
    LEGACY_PWM_OFFSETS,
    OI_PORT_OFFSETS,
    PACKET_NUMBER_OFFSET,
    PACKET_SIZE,
    STATUS_BACKUP_BATTERY_OFFSET,
    STATUS_MAIN_BATTERY_OFFSET,
    STATUS_MASTER_ERROR_OFFSET,
    STATUS_RC_VERSION_OFFSET,
    STATUS_USER_ERROR_OFFSET,
    STATUS_USER_WARNING_OFFSET,
    SWITCHES_A_OFFSET,
    SWITCHES_B_OFFSET,
    USER_BYTE2_OFFSET,
)

PACKET_PERIOD_S = 0.0262  # one controller loop
PACKET_RATE_HZ = 1 / PACKET_PERIOD_S

# Frame-type bits to set: (CTRL_A bit 4, CTRL_C bit 7).
_TYPE_BITS = {"status": (1, 1), "extended": (1, 0), "legacy": (0, 0)}
PACKET_NUMBERS = ("increment", "constant", "decrement", "shared-by-triplet", "random")
_BREAKER_PERIOD = 1500  # packets, ~40 s
_BREAKER_LENGTH = 120  # ~3 s


def _clamp(v: float) -> int:
    return max(0, min(254, round(v)))


def _axis(t: float, period: float, phase: float = 0.0) -> int:
    return _clamp(127 + 127 * math.sin(2 * math.pi * t / period + phase))


@dataclass
class Simulator:
    """Generates packet ``i`` of a synthetic stream; see the module docstring."""

    source: str = "rc"
    team: int = 1234
    channel: int = 7
    seed: int = 0
    first_packet_number: int = 0
    battery_scale: float = DEFAULT_BATTERY_SCALE
    #: how the packet number behaves: one of ``PACKET_NUMBERS``
    packet_numbers: str = "increment"
    #: RC frame order, repeating (``("legacy",)``: RC firmware before 2004)
    order: tuple[str, ...] = ("status", "extended", "legacy")
    #: OI ports with nothing plugged in: every axis reads 255
    unplugged: tuple[int, ...] = (3, 4)
    #: jumper moves: ``(packet index, "rc" | "oi")``, in order
    jumper: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        if self.source not in ("rc", "oi"):
            raise ArgumentError(f"simulator source must be rc or oi, not {self.source!r}")
        if self.packet_numbers not in PACKET_NUMBERS:
            raise ArgumentError(f"packet_numbers must be one of {', '.join(PACKET_NUMBERS)}, "
                             f"not {self.packet_numbers!r}")
        if not self.order or any(k not in _TYPE_BITS for k in self.order):
            raise ArgumentError(f"order must name status, extended or legacy frames: {self.order}")
        if any(m not in ("rc", "oi") for _, m in self.jumper):
            raise ArgumentError(f"jumper moves must be to rc or oi: {self.jumper}")
        if not 0 <= self.team <= 4095:
            raise ArgumentError(f"team must be 0-4095, not {self.team}")
        if not 0 <= self.channel <= 63:
            raise ArgumentError(f"channel must be 0-63, not {self.channel}")

    def packets(self, count: int | None = None, start: int = 0) -> Iterator[bytes]:
        i = start
        while count is None or i < start + count:
            yield self.packet(i)
            i += 1

    def stream(self, count: int, start: int = 0) -> bytes:
        return b"".join(self.packets(count, start))

    def packet(self, i: int) -> bytes:
        p = bytearray(PACKET_SIZE)
        p[0] = p[1] = 0xFF
        rng = random.Random(self.seed * 1_000_003 + i)
        t = i * PACKET_PERIOD_S
        if self.mode_at(i) == "rc":
            kind = self.order[i % len(self.order)]
            bit_a, bit_c = _TYPE_BITS[kind]
            getattr(self, "_" + kind)(p, i, t, rng)
            self._rc_common(p, i, t)
        else:
            bit_a, bit_c = 0, 0
            self._oi(p, i, t)
        p[CTRL_A_OFFSET] = bit_a << 4 | self.team >> 8
        p[CTRL_B_OFFSET] = self.team & 0xFF
        p[CTRL_C_OFFSET] = bit_c << 7 | self.channel
        p[PACKET_NUMBER_OFFSET] = self.packet_number(i, rng)
        p[CHECKSUM_A_OFFSET] = rng.randrange(256)
        p[CHECKSUM_B_OFFSET] = rng.randrange(256)
        return bytes(p)

    def mode_at(self, i: int) -> str:
        """The layout packet ``i`` is sent in (where the jumper is)."""
        mode = self.source
        for at, m in self.jumper:
            if at <= i:
                mode = m
        return mode

    def packet_number(self, i: int, rng: random.Random) -> int:
        how = self.packet_numbers
        first = self.first_packet_number
        if how == "constant":
            return first & 0xFF
        if how == "decrement":
            return (first - i) & 0xFF
        if how == "shared-by-triplet":
            return (first + i // 3) & 0xFF
        if how == "random":
            return random.Random(self.seed * 7919 + i * 31 + 5).randrange(256)
        return (first + i) & 0xFF

    # -- the robot ----------------------------------------------------------------------------

    def drive(self, t: float) -> tuple[int, int]:
        """Left and right drive PWMs from an arcade mix of the sweeping joystick."""
        y = _axis(t, 9.0) - 127
        x = _axis(t, 5.3, 1.0) - 127
        return _clamp(127 + y + x / 2), _clamp(127 + y - x / 2)

    def main_battery_volts(self, t: float) -> float:
        """12.8 V at rest, sagging with the drive load, down to ~10.5 V on hard pushes."""
        left, right = self.drive(t)
        load = (abs(left - 127) + abs(right - 127)) / 254
        push = max(0.0, math.sin(2 * math.pi * t / 23.0)) ** 8  # a shove every ~23 s
        return 12.8 - 1.2 * load - 1.4 * push - 0.002 * t % 0.3

    def breaker(self, i: int) -> int:
        """Number of the breaker tripped at packet ``i`` (1-28), or 0."""
        k, phase = divmod(i, _BREAKER_PERIOD)
        if _BREAKER_PERIOD // 2 <= phase < _BREAKER_PERIOD // 2 + _BREAKER_LENGTH:
            return 1 + (k * 11) % 28
        return 0

    def _rc_common(self, p: bytearray, i: int, t: float) -> None:
        left, right = self.drive(t)
        led1 = 0
        led1 |= 0b01 if left > 137 else 0b10 if left < 117 else 0
        led1 |= (0b01 if right > 137 else 0b10 if right < 117 else 0) << 2
        led1 |= 0x20 if (i // 80) % 2 else 0x10  # relay 1 forward / reverse
        led1 |= 0x80 if (i // 200) % 3 == 0 else 0
        p[LED1_OFFSET] = led1
        p[LED2_OFFSET] = (i // 40) % 8
        p[USER_BYTE2_OFFSET] = (i // 4) & 0xFF
        volts = self.main_battery_volts(t)
        aux = 0x04  # valid RX
        if volts < 11.0:
            aux |= 0x10
        p[AUX_OFFSET] = aux

    def _legacy(self, p: bytearray, i: int, t: float, rng: random.Random) -> None:
        left, right = self.drive(t)
        pwm = [127] * 14
        pwm[0], pwm[1] = left, right
        pwm[2], pwm[3] = left, right
        pwm[4] = _axis(t, 14.0)
        pwm[5] = _axis(t, 3.1, 0.5)
        pwm[6] = 254 if (i // 100) % 2 else 0
        pwm[7] = _axis(t, 30.0, 2.0)
        pwm[10] = pwm[11] = 255
        pwm[12] = 0
        for off, v in zip(LEGACY_PWM_OFFSETS, pwm):
            p[off] = v

    def _extended(self, p: bytearray, i: int, t: float, rng: random.Random) -> None:
        p[EXT_PWM15_OFFSET] = _axis(t, 7.0, 0.3)
        p[EXT_PWM16_OFFSET] = 127
        b = self.breaker(i)
        d = [0, 0, 0, 0]  # D1..D4
        if b:
            d[3 - (b - 1) // 8] |= 1 << ((b - 1) % 8)
            d[0] |= 0x80
        user = [b, (i // 4) & 0xFF, *d]
        for off, v in zip(EXT_USER_BYTE_OFFSETS, user):
            p[off] = v
        p[EXT_CONFIG1_OFFSET] = 0x01
        p[EXT_USER_CMD_OFFSET] = 0
        p[EXT_CONFIG2_OFFSET] = 0x00

    def _status(self, p: bytearray, i: int, t: float, rng: random.Random) -> None:
        volts = self.main_battery_volts(t)
        p[STATUS_RC_VERSION_OFFSET] = 0x20
        p[STATUS_MAIN_BATTERY_OFFSET] = max(0, min(255, round(volts / self.battery_scale)))
        p[STATUS_BACKUP_BATTERY_OFFSET] = round(8.9 / self.battery_scale)
        p[STATUS_MASTER_ERROR_OFFSET] = 0
        p[STATUS_USER_ERROR_OFFSET] = 0
        p[STATUS_USER_WARNING_OFFSET] = 3 if volts < 11.0 else 0

    def _oi(self, p: bytearray, i: int, t: float) -> None:
        axes = [
            (_axis(t, 5.3, 1.0), _axis(t, 9.0), _axis(t, 17.0), _axis(t, 29.0)),
            (_axis(t, 6.1), _axis(t, 4.4, 2.0), 127, _axis(t, 41.0, 1.0)),
            (_axis(t, 7.7, 0.4), _axis(t, 11.0), 127, 127),
            (_axis(t, 8.3, 2.2), _axis(t, 13.0), 127, 127),
        ]
        for port in self.unplugged:
            axes[port - 1] = (255, 255, 255, 255)
        for offsets, values in zip(OI_PORT_OFFSETS, axes):
            for off, v in zip(offsets, values):
                p[off] = v
        port1 = (1 if (i // 30) % 4 == 0 else 0) | (2 if (i // 70) % 5 == 0 else 0)
        port2 = 4 if (i // 50) % 3 == 0 else 0
        p[SWITCHES_A_OFFSET] = port1  # ports 3 (high nibble) unplugged: no buttons
        p[SWITCHES_B_OFFSET] = port2


FAULT_KINDS = ("noise", "drop", "flip", "marker")  # what ``all=`` sets
HARD_FAULT_KINDS = ("burst", "lose")  # harder damage, named one by one


@dataclass
class Faults:
    """Per-packet probabilities of each kind of damage."""

    noise: float = 0.0  # a burst of FF-heavy noise between two packets
    drop: float = 0.0  # one byte of the packet lost
    flip: float = 0.0  # one bit of one data byte flipped
    marker: float = 0.0  # one byte of the FF FF marker damaged
    burst: float = 0.0  # a burst of 3-60 noise bytes, mostly FF, before the packet
    lose: float = 0.0  # 1-3 bytes lost inside the packet

    @classmethod
    def parse(cls, text: str) -> Faults:
        """``noise=0.01,drop=0.005`` or ``all=0.01``; a bare kind means 1%."""
        faults = cls()
        for part in filter(None, (s.strip() for s in text.split(","))):
            name, _, value = part.partition("=")
            try:
                rate = float(value) if value else 0.01
            except ValueError:
                raise ArgumentError(f"fault rate must be a number: {part!r}") from None
            if not 0 <= rate <= 1:
                raise ArgumentError(f"fault rate must be between 0 and 1: {part!r}")
            names = FAULT_KINDS if name == "all" else (name,)
            for n in names:
                if n not in FAULT_KINDS + HARD_FAULT_KINDS:
                    raise ArgumentError(f"unknown fault {n!r} (known: "
                                     f"{', '.join(FAULT_KINDS + HARD_FAULT_KINDS)}, all)")
                setattr(faults, n, rate)
        return faults

    @property
    def any(self) -> bool:
        return any(getattr(self, k) for k in FAULT_KINDS + HARD_FAULT_KINDS)


@dataclass
class FaultInjector:
    """Damages packets one at a time; ``intact`` lists the packets that went out untouched."""

    faults: Faults
    seed: int = 1
    intact: list[bytes] = field(default_factory=list)
    damaged: int = 0
    #: packets whose only damage is a flipped data bit, as sent: no decoder can tell them
    flipped: list[bytes] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def noise(self, length: int) -> bytes:
        rng = self._rng
        return bytes(0xFF if rng.random() < 0.4 else rng.randrange(256) for _ in range(length))

    def apply(self, packet: bytes) -> bytes:
        rng = self._rng
        f = self.faults
        out = bytearray(packet)
        hurt = False
        if rng.random() < f.marker:
            out[rng.randrange(2)] ^= 1 << rng.randrange(8)
            hurt = True
        flipped = False
        if rng.random() < f.flip:
            out[rng.randrange(2, PACKET_SIZE)] ^= 1 << rng.randrange(8)
            flipped = not hurt
            hurt = True
        if rng.random() < f.drop:
            del out[rng.randrange(PACKET_SIZE)]
            hurt = True
            flipped = False
        # The later kinds draw from the generator only when asked for, so the streams of the
        # first four stay what they were for a given seed.
        if f.lose and rng.random() < f.lose:
            k = rng.randint(1, 3)
            at = rng.randrange(2, PACKET_SIZE - k + 1)
            del out[at:at + k]
            hurt = True
            flipped = False
        if flipped:
            self.flipped.append(bytes(out))
        if hurt:
            self.damaged += 1
        else:
            self.intact.append(packet)
        prefix = self.noise(rng.randrange(1, 40)) if rng.random() < f.noise else b""
        if f.burst and rng.random() < f.burst:
            prefix += bytes(0xFF if rng.random() < 0.8 else rng.randrange(256)
                            for _ in range(rng.randint(3, 60)))
        return prefix + bytes(out)
