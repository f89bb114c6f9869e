"""ifi-gateway: decode an IFI Operator Interface's Dashboard port and publish it over Zenoh."""

__version__ = "0.1.0"
