"""Typed telemetry from ifi-gateway: the message types, and (later) a Zenoh client."""

from ifi_client.messages import (
    FRAME_KINDS,
    MSGPACK_ENCODING,
    AuxFlags,
    ExtendedFrame,
    Frame,
    Health,
    JoystickPort,
    Leds,
    LegacyFrame,
    MessageError,
    OiFrame,
    RawPacket,
    StatusFrame,
    decode_message,
)

__version__ = "0.1.0"

__all__ = [
    "FRAME_KINDS",
    "MSGPACK_ENCODING",
    "AuxFlags",
    "ExtendedFrame",
    "Frame",
    "Health",
    "JoystickPort",
    "Leds",
    "LegacyFrame",
    "MessageError",
    "OiFrame",
    "RawPacket",
    "StatusFrame",
    "decode_message",
]
