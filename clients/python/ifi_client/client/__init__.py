"""The Zenoh client: sessions, subscriptions, queries, gateways and health, on top of
``ifi_client.protocol``."""

from ifi_client.client.client import (
    Client,
    Sources,
    Subscription,
    TeamFollower,
    client_for_tool,
    pin_from_args,
)
from ifi_client.client.session import SessionConfigError, SessionOptions

__all__ = ["Client", "SessionConfigError", "SessionOptions", "Sources", "Subscription",
           "TeamFollower", "client_for_tool", "pin_from_args"]
