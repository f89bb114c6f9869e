"""Typed telemetry from ifi-gateway.

Three layers, each importing only the ones above it in this list:

* ``ifi_client.protocol``: the wire contract, pure (layouts, messages, ``decode_packet``,
  ``StreamDecoder``, recordings, the simulator, key expressions);
* ``ifi_client.client``: the Zenoh client (``Client``, ``Subscription``);
* ``ifi_client.tools``: ``ifi-watch``, ``ifi-pty``, ``ifi-decode``, ``ifi-web``.

Every name below is loaded from its module on first use: importing any part of the package
(``ifi_client._version``, ``ifi_client.tools.decode``) runs this file first, so a command that
decodes a file pays for the modules it uses and no others (Zenoh least of all).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from ifi_client._version import __version__

if TYPE_CHECKING:
    from ifi_client.client import (
        ConnectError,
        ControlError,
        ControlRefused,
        ControlReply,
        GatewayNotFound,
        HistoryRefused,
        SessionConfigError,
        Subscription,
    )
    from ifi_client.client.client import Client
    from ifi_client.errors import ArgumentError, IfiError
    from ifi_client.protocol.keys import KINDS, KeyExprError
    from ifi_client.protocol.layout import AuxFlags, JoystickPort, Leds, SourceMode
    from ifi_client.protocol.messages import (
        FRAME_KINDS,
        MSGPACK_ENCODING,
        Event,
        ExtendedFrame,
        Frame,
        Health,
        LegacyFrame,
        OiFrame,
        RawPacket,
        StatusFrame,
    )
    from ifi_client.protocol.names import MapError
    from ifi_client.protocol.packet import decode_packet
    from ifi_client.protocol.recording import CaptureError, read_chunks
    from ifi_client.protocol.stream import StreamDecoder
    from ifi_client.protocol.validate import MessageError, decode_message

#: Each exported name's module (``ifi_client.client`` loads Zenoh).
_HOMES = {
    "ArgumentError": "ifi_client.errors",
    "IfiError": "ifi_client.errors",
    "KINDS": "ifi_client.protocol.keys",
    "KeyExprError": "ifi_client.protocol.keys",
    "AuxFlags": "ifi_client.protocol.layout",
    "JoystickPort": "ifi_client.protocol.layout",
    "Leds": "ifi_client.protocol.layout",
    "SourceMode": "ifi_client.protocol.layout",
    "FRAME_KINDS": "ifi_client.protocol.messages",
    "MSGPACK_ENCODING": "ifi_client.protocol.messages",
    "Event": "ifi_client.protocol.messages",
    "ExtendedFrame": "ifi_client.protocol.messages",
    "Frame": "ifi_client.protocol.messages",
    "Health": "ifi_client.protocol.messages",
    "LegacyFrame": "ifi_client.protocol.messages",
    "OiFrame": "ifi_client.protocol.messages",
    "RawPacket": "ifi_client.protocol.messages",
    "StatusFrame": "ifi_client.protocol.messages",
    "MapError": "ifi_client.protocol.names",
    "decode_packet": "ifi_client.protocol.packet",
    "CaptureError": "ifi_client.protocol.recording",
    "read_chunks": "ifi_client.protocol.recording",
    "StreamDecoder": "ifi_client.protocol.stream",
    "MessageError": "ifi_client.protocol.validate",
    "decode_message": "ifi_client.protocol.validate",
    "Client": "ifi_client.client",
    "Subscription": "ifi_client.client",
    "ConnectError": "ifi_client.client",
    "ControlError": "ifi_client.client",
    "ControlRefused": "ifi_client.client",
    "ControlReply": "ifi_client.client",
    "GatewayNotFound": "ifi_client.client",
    "HistoryRefused": "ifi_client.client",
    "SessionConfigError": "ifi_client.client",
}


def __getattr__(name: str) -> object:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'ifi_client' has no attribute {name!r}")
    value = getattr(import_module(home), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_HOMES})


__all__ = [
    "FRAME_KINDS",
    "KINDS",
    "MSGPACK_ENCODING",
    "ArgumentError",
    "AuxFlags",
    "CaptureError",
    "Client",
    "ConnectError",
    "ControlError",
    "ControlRefused",
    "ControlReply",
    "Event",
    "ExtendedFrame",
    "Frame",
    "GatewayNotFound",
    "Health",
    "HistoryRefused",
    "IfiError",
    "JoystickPort",
    "KeyExprError",
    "Leds",
    "LegacyFrame",
    "MapError",
    "MessageError",
    "OiFrame",
    "RawPacket",
    "SessionConfigError",
    "SourceMode",
    "StatusFrame",
    "StreamDecoder",
    "Subscription",
    "__version__",
    "decode_message",
    "decode_packet",
    "read_chunks",
]
