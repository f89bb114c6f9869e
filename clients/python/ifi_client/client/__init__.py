"""The Zenoh client: sessions, subscriptions, queries, gateways and health, on top of
``ifi_client.protocol``."""

from ifi_client.client.client import Client, Subscription, TeamFollower, client_for_tool
from ifi_client.client.session import SessionConfigError, SessionOptions

__all__ = ["Client", "SessionConfigError", "SessionOptions", "Subscription", "TeamFollower",
           "client_for_tool"]
