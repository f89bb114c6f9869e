"""``--map FILE`` for the subscribing tools: a local map overrides what gateways publish.

Without ``--map`` a tool follows the maps gateways publish on ``<prefix>/<team>/map``; with
it, that file names every team's values (offline work, or trying a new map before the robot
PC has it). A bad file is one line and exit 2, before anything is shown.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ifi_client.protocol.names import MapError, TeamMap, load_map
from ifi_client.tools.args import EXIT_USAGE


def add_map_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", metavar="FILE",
                        help="name values with this map (TOML) instead of the one the "
                             "gateway publishes")


def load_map_arg(prog: str, args: argparse.Namespace) -> TeamMap | None:
    """The ``--map`` file, or None; a bad one exits 2 with one line."""
    path = getattr(args, "map", None)
    if not path:
        return None
    try:
        return load_map(path)
    except MapError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None


def use_maps(client: Any, team_map: TeamMap | None, team: int | str = "*") -> None:
    """Name values with ``team_map`` if given, else with the maps the gateways publish."""
    if team_map is not None:
        client.set_map(team_map)
    else:
        client.follow_maps(team)


def named_lines(client: Any, frames: Any) -> list[str]:
    """The watch view's block: the named values of the latest frames, one line per group.
    Names, units and labels passed the map's rules (letters, digits, ``_``; printable text
    without control characters), so they are safe on a terminal."""
    groups: dict[str, list[str]] = {}
    seen: set[str] = set()
    for frame in frames:
        for v in client.named(frame):
            if v.key not in seen:
                seen.add(v.key)
                groups.setdefault(v.group, []).append(f"{v.name} {v.text}")
    if not groups:
        return []
    lines = [""]
    for group in sorted(groups):
        lines.append(f"{group or 'named'}: " + "  ".join(groups[group]))
    return lines


def named_payload(client: Any, frame: Any) -> list[dict[str, Any]]:
    """A frame's named values as the web snapshot carries them (``NamedValue.to_dict``)."""
    return [v.to_dict() for v in client.named(frame)]
