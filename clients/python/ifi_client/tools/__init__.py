"""Command-line tools built on the client: ``ifi-watch``, ``ifi-pty``, ``ifi-decode`` and,
with the ``web`` extra, ``ifi-web``."""
