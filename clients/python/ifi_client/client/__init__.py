"""The Zenoh client: sessions, subscriptions, queries, gateways and health, on top of
``ifi_client.protocol``. Every error it raises derives from ``ifi_client.IfiError``:
``SessionConfigError`` for bad options, ``ConnectError`` for what Zenoh refuses."""

from ifi_client.client.client import (
    Client,
    ControlError,
    ControlRefused,
    ControlReply,
    GatewayNotFound,
    HistoryRefused,
    Sources,
    Subscription,
)
from ifi_client.client.session import ConnectError, SessionConfigError, SessionOptions
from ifi_client.errors import IfiError

__all__ = ["Client", "ConnectError", "ControlError", "ControlRefused", "ControlReply",
           "GatewayNotFound", "HistoryRefused", "IfiError", "SessionConfigError",
           "SessionOptions", "Sources", "Subscription"]
