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


def __getattr__(name: str) -> object:
    # The Zenoh client is imported on first use, so the message types load without Zenoh.
    if name in ("Client", "Subscription"):
        from ifi_client import client

        return getattr(client, name)
    raise AttributeError(name)


__all__ = [
    "FRAME_KINDS",
    "MSGPACK_ENCODING",
    "AuxFlags",
    "Client",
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
    "Subscription",
    "decode_message",
]
