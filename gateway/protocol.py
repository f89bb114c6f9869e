"""The Dashboard port's packet layouts, and the pure function that turns 26 bytes into a frame.

Offsets are 0-based (PROTOCOL.md numbers bytes 1-26: offset = byte - 1). Nothing here looks at
sync or at more than one packet; that is the job of ``gateway.decoder``.
"""

from __future__ import annotations

from operator import itemgetter

from ifi_client.messages import (
    AUX_TABLE,
    DEFAULT_BATTERY_SCALE,
    LEDS_TABLE,
    ExtendedFrame,
    Frame,
    JoystickPort,
    LegacyFrame,
    OiFrame,
    StatusFrame,
)

PACKET_SIZE = 26
SYNC = b"\xff\xff"

# Bytes every packet has, whatever the mode.
CTRL_A_OFFSET = 7
CTRL_B_OFFSET = 9
CTRL_C_OFFSET = 11
PACKET_NUMBER_OFFSET = 13
CHECKSUM_A_OFFSET = 15
CHECKSUM_B_OFFSET = 17

# Frame-type bits: (CTRL_C bit 7) << 1 | (CTRL_A bit 4).
TYPE_LEGACY = 0b00
TYPE_EXTENDED = 0b01
TYPE_UNDEFINED = 0b10
TYPE_STATUS = 0b11
TYPE_NAMES = {TYPE_LEGACY: "legacy", TYPE_EXTENDED: "extended", TYPE_STATUS: "status",
              TYPE_UNDEFINED: "undefined"}

# OI -> RC: (x, y, wheel, aux) offsets of ports 1-4, and the switch bytes.
OI_PORT_OFFSETS = ((4, 12, 19, 23), (2, 10, 18, 22), (8, 16, 21, 25), (6, 14, 20, 24))
SWITCHES_A_OFFSET = 3  # bits 0-3 port 1, bits 4-7 port 3 (trigger, top, aux1, aux2)
SWITCHES_B_OFFSET = 5  # bits 0-3 port 2, bits 4-7 port 4

# RC -> OI, bytes shared by the three frames.
LED2_OFFSET = 3
USER_BYTE2_OFFSET = 5
LED1_OFFSET = 19
AUX_OFFSET = 25

LEGACY_PWM_OFFSETS = (2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 21, 22, 23, 24)  # PWM 1-14

EXT_PWM15_OFFSET = 2
EXT_PWM16_OFFSET = 4
EXT_USER_BYTE_OFFSETS = (16, 5, 8, 10, 12, 14)  # user bytes 1-6
EXT_CONFIG1_OFFSET = 22
EXT_USER_CMD_OFFSET = 23
EXT_CONFIG2_OFFSET = 24

STATUS_RC_VERSION_OFFSET = 6
STATUS_MAIN_BATTERY_OFFSET = 16
STATUS_BACKUP_BATTERY_OFFSET = 18
STATUS_MASTER_ERROR_OFFSET = 22
STATUS_USER_ERROR_OFFSET = 23
STATUS_USER_WARNING_OFFSET = 24


def frame_type(packet: bytes | bytearray, start: int = 0) -> int:
    """The two frame-type bits of the packet at ``start`` as one of the ``TYPE_*`` codes."""
    return (packet[start + CTRL_C_OFFSET] >> 6 & 2) | (packet[start + CTRL_A_OFFSET] >> 4 & 1)


def team_of(packet: bytes | bytearray, start: int = 0) -> int:
    return (packet[start + CTRL_A_OFFSET] & 0x0F) << 8 | packet[start + CTRL_B_OFFSET]


def breakers_from_panel(d1: int, d2: int, d3: int, d4: int) -> tuple[int, ...]:
    """Tripped breaker numbers: 1-8 are D4 bits 0-7, 9-16 D3, 17-24 D2, 25-28 D1 bits 0-3."""
    return _BREAKERS[d4] + _BREAKERS_9[d3] + _BREAKERS_17[d2] + _BREAKERS_25[d1 & 0x0F]


def _set_bits(value: int, first: int) -> tuple[int, ...]:
    return tuple(first + b for b in range(8) if value >> b & 1)


_BREAKERS = tuple(_set_bits(v, 1) for v in range(256))
_BREAKERS_9 = tuple(_set_bits(v, 9) for v in range(256))
_BREAKERS_17 = tuple(_set_bits(v, 17) for v in range(256))
_BREAKERS_25 = tuple(_set_bits(v, 25) for v in range(256))

# Button groups of a switch nibble: (trigger, top, aux1, aux2).
_NIBBLE = tuple(tuple(bool(v >> b & 1) for b in range(4)) for v in range(16))

_common = itemgetter(CTRL_A_OFFSET, CTRL_B_OFFSET, CTRL_C_OFFSET, PACKET_NUMBER_OFFSET,
                     CHECKSUM_A_OFFSET, CHECKSUM_B_OFFSET)
_legacy_pwm = itemgetter(*LEGACY_PWM_OFFSETS)
_ext_user = itemgetter(*EXT_USER_BYTE_OFFSETS)


_new_tuple = tuple.__new__  # builds a JoystickPort without the Python-level __new__
_p1 = itemgetter(*OI_PORT_OFFSETS[0])
_p2 = itemgetter(*OI_PORT_OFFSETS[1])
_p3 = itemgetter(*OI_PORT_OFFSETS[2])
_p4 = itemgetter(*OI_PORT_OFFSETS[3])


def decode_packet(
    raw: bytes,
    oi: bool = False,
    seq: int = 0,
    rx_time_ns: int = 0,
    battery_scale: float = DEFAULT_BATTERY_SCALE,
) -> Frame | None:
    """Decode one 26-byte packet. ``oi`` selects the OI -> RC layout; otherwise the frame-type
    bits choose Legacy, Extended or Status. Returns None for the undefined frame type. The
    caller has checked the length and the sync marker."""
    ctrl_a, ctrl_b, ctrl_c, pn, csa, csb = _common(raw)
    team = (ctrl_a & 0x0F) << 8 | ctrl_b
    channel = ctrl_c & 0x3F
    if oi:
        sa = raw[SWITCHES_A_OFFSET]
        sb = raw[SWITCHES_B_OFFSET]
        ports = (_new_tuple(JoystickPort, _p1(raw) + _NIBBLE[sa & 15]),
                 _new_tuple(JoystickPort, _p2(raw) + _NIBBLE[sb & 15]),
                 _new_tuple(JoystickPort, _p3(raw) + _NIBBLE[sa >> 4]),
                 _new_tuple(JoystickPort, _p4(raw) + _NIBBLE[sb >> 4]))
        return OiFrame(seq, rx_time_ns, team, channel, pn, ctrl_a, ctrl_b, ctrl_c, csa, csb,
                       raw, ports, sa, sb)
    kind = (ctrl_c >> 6 & 2) | (ctrl_a >> 4 & 1)
    led1 = raw[LED1_OFFSET]
    led2 = raw[LED2_OFFSET]
    aux = raw[AUX_OFFSET]
    leds = LEDS_TABLE[(led2 & 7) << 8 | led1]
    flags = AUX_TABLE[aux]
    if kind == TYPE_LEGACY:
        return LegacyFrame(seq, rx_time_ns, team, channel, pn, ctrl_a, ctrl_b, ctrl_c, csa, csb,
                           raw, led1, led2, leds, aux, flags, _legacy_pwm(raw),
                           raw[USER_BYTE2_OFFSET])
    if kind == TYPE_EXTENDED:
        ub = _ext_user(raw)
        d1 = ub[2]
        return ExtendedFrame(seq, rx_time_ns, team, channel, pn, ctrl_a, ctrl_b, ctrl_c, csa,
                             csb, raw, led1, led2, leds, aux, flags, raw[EXT_PWM15_OFFSET],
                             raw[EXT_PWM16_OFFSET], ub, raw[EXT_CONFIG1_OFFSET],
                             raw[EXT_CONFIG2_OFFSET], raw[EXT_USER_CMD_OFFSET],
                             breakers_from_panel(d1, ub[3], ub[4], ub[5]), d1 >= 0x80)
    if kind == TYPE_STATUS:
        main = raw[STATUS_MAIN_BATTERY_OFFSET]
        backup = raw[STATUS_BACKUP_BATTERY_OFFSET]
        return StatusFrame(seq, rx_time_ns, team, channel, pn, ctrl_a, ctrl_b, ctrl_c, csa, csb,
                           raw, led1, led2, leds, aux, flags, raw[USER_BYTE2_OFFSET],
                           raw[STATUS_RC_VERSION_OFFSET], main, main * battery_scale, backup,
                           backup * battery_scale, raw[STATUS_MASTER_ERROR_OFFSET],
                           raw[STATUS_USER_ERROR_OFFSET], raw[STATUS_USER_WARNING_OFFSET])
    return None
