"""Key expressions: the one place that builds and parses them.

    <prefix>/<team>/<kind>           kind: oi, legacy, extended, status, raw
    <prefix>/<team>/map              the team's map (names for its bytes), cached
    <prefix>/gateway/<name>/health   once a second per gateway
    <prefix>/gateway/<name>          the gateway's liveliness token

``<prefix>`` is one or more chunks (default ``ifi``); a team is 0-4095 in decimal. The gateway,
the client and every tool build keys here, and the Rust crate's ``keys`` module mirrors it;
``schemas/vectors/keys.json`` holds the cases both are tested against.
"""

from __future__ import annotations

from dataclasses import dataclass

from ifi_client.errors import IfiError
from ifi_client.protocol.messages import FRAME_KINDS

DEFAULT_PREFIX = "ifi"
RAW = "raw"
KINDS = (*FRAME_KINDS, RAW)
MAP = "map"
#: Every per-team kind: what ``subscribe`` delivers (KINDS), then the team's map.
TEAM_KINDS = (*KINDS, MAP)
GATEWAY = "gateway"
HEALTH = "health"
ANY = "*"

_FORBIDDEN = set("*$?#/ ")


class KeyExprError(IfiError, ValueError):
    """A prefix, name or kind that cannot be used in a key; the text is one line."""


def check_chunk(text: str, what: str = "name") -> str:
    """``text`` if it is usable as one chunk of a key (no wildcards, no ``/``)."""
    if not text or any(c in _FORBIDDEN for c in text) or text.startswith("@"):
        raise KeyExprError(f"{what} not usable in a key expression: {text!r}")
    return text


def check_prefix(text: str) -> str:
    """A prefix without leading or trailing ``/``, each chunk checked."""
    parts = text.strip("/").split("/")
    for part in parts:
        check_chunk(part, "prefix")
    if parts[0] == GATEWAY and len(parts) == 1:
        raise KeyExprError("prefix must not be 'gateway'")
    return "/".join(parts)


def frame_key(prefix: str, kind: str, team: int | str = ANY) -> str:
    """``<prefix>/<team>/<kind>``; ``kind`` may be ``*`` (every frame kind and raw) and
    ``team`` may be ``*`` (every team)."""
    if kind != ANY and kind not in KINDS:
        raise KeyExprError(f"kind must be one of {', '.join(KINDS)} or *, not {kind!r}")
    if team != ANY and not (isinstance(team, int) and not isinstance(team, bool)
                            and 0 <= team <= 4095):
        raise KeyExprError(f"team must be 0-4095 or *, not {team!r}")
    return f"{prefix}/{team}/{kind}"


def map_key(prefix: str, team: int | str = ANY) -> str:
    """``<prefix>/<team>/map``, where a gateway given ``--map`` publishes the team's map."""
    return frame_key(prefix, ANY, team)[:-1] + MAP


def health_key(prefix: str, name: str = ANY) -> str:
    return f"{prefix}/{GATEWAY}/{name}/{HEALTH}"


def token_key(prefix: str, name: str = ANY) -> str:
    return f"{prefix}/{GATEWAY}/{name}"


CONTROL = "control"


def control_key(prefix: str, name: str) -> str:
    """``<prefix>/gateway/<name>/control``: where a replaying gateway takes commands."""
    return f"{prefix}/{GATEWAY}/{name}/{CONTROL}"


@dataclass(frozen=True, slots=True)
class FrameKey:
    """A parsed ``<prefix>/<team>/<kind>`` (``kind`` may be ``map``)."""

    team: int
    kind: str


@dataclass(frozen=True, slots=True)
class GatewayKey:
    """A parsed ``<prefix>/gateway/<name>`` (``health`` False) or ``.../<name>/health``."""

    name: str
    health: bool


def parse_key(prefix: str, key: str) -> FrameKey | GatewayKey | None:
    """What a concrete key names, or None when it is not one of this prefix's keys.
    Strict: a team must be decimal 0-4095 without leading zeros, as the gateway writes it."""
    if not key.startswith(prefix + "/"):
        return None
    rest = key[len(prefix) + 1:].split("/")
    if len(rest) == 2 and rest[0] == GATEWAY:
        name = rest[1]
        return GatewayKey(name, False) if _is_name(name) else None
    if len(rest) == 3 and rest[0] == GATEWAY and rest[2] == HEALTH:
        return GatewayKey(rest[1], True) if _is_name(rest[1]) else None
    if len(rest) != 2:
        return None
    team_text, kind = rest
    if kind not in TEAM_KINDS or not _is_team(team_text):
        return None
    return FrameKey(int(team_text), kind)


def _is_name(text: str) -> bool:
    return bool(text) and not any(c in _FORBIDDEN for c in text) and not text.startswith("@")


def _is_team(text: str) -> bool:
    return (text.isascii() and text.isdigit() and (text == "0" or not text.startswith("0"))
            and int(text) <= 4095)
