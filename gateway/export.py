"""Offline output formats beyond JSON lines (which ``ifi_client.tools.decode`` writes): CSV."""

from __future__ import annotations

import csv
from typing import Any, TextIO

from ifi_client.protocol.messages import Frame, json_dict


def flatten(d: dict[str, Any]) -> dict[str, Any]:
    """Nested maps become ``parent_key`` columns, lists of numbers ``name1..nameN`` (PWMs,
    user bytes, ports), and the list of tripped breakers one space-separated column."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        if key == "ports":
            for i, port in enumerate(value, 1):
                for k, v in port.items():
                    out[f"port{i}_{k}"] = int(v) if isinstance(v, bool) else v
        elif key == "breakers_tripped":
            out[key] = " ".join(str(b) for b in value)
        elif key == "user_bytes":
            for i, v in enumerate(value, 1):
                out[f"user_byte{i}"] = v
        elif key == "pwm":
            for i, v in enumerate(value, 1):
                out[f"pwm{i}"] = v
        elif isinstance(value, dict):
            for k, v in value.items():
                out[f"{key}_{k}"] = int(v) if isinstance(v, bool) else v
        elif isinstance(value, bool):
            out[key] = int(value)
        else:
            out[key] = value
    return out


class CsvFiles:
    """One CSV file per frame type, opened on first use: ``<prefix>-<frame>.csv``."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self._files: dict[str, tuple[TextIO, csv.DictWriter]] = {}

    @property
    def paths(self) -> list[str]:
        return [f.name for f, _ in self._files.values()]

    def write(self, frame: Frame) -> None:
        row = flatten(json_dict(frame))
        entry = self._files.get(frame.FRAME)
        if entry is None:
            fh = open(f"{self.prefix}-{frame.FRAME}.csv", "w", newline="")
            writer = csv.DictWriter(fh, fieldnames=list(row))
            writer.writeheader()
            entry = self._files[frame.FRAME] = (fh, writer)
        entry[1].writerow(row)

    def close(self) -> None:
        for fh, _ in self._files.values():
            fh.close()
