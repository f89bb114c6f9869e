"""Regenerate ``schemas/vectors/map.json``: team maps, frames and the named values both
languages must make of them, and invalid maps each named after its one fault.

Run ``python tools/make_map_vectors.py`` and review the diff; ``tests/test_names.py`` pins the
arithmetic by hand, so the vectors do not merely agree with the code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgpack

from ifi_client.protocol.messages import json_dict
from ifi_client.protocol.names import MapError, map_from_dict, map_from_toml
from ifi_client.protocol.packet import decode_packet

OUT = Path(__file__).resolve().parent.parent / "schemas" / "vectors" / "map.json"
T0 = 1_765_000_000_000_000_000
KIND_BITS = {"legacy": (0, 0), "extended": (1, 0), "status": (1, 1), "oi": (0, 0)}


def packet(kind: str, body: dict[int, int], team: int = 1234) -> bytes:
    """A packet from scratch; ``body`` maps 0-based offsets to values."""
    p = bytearray(26)
    p[0] = p[1] = 0xFF
    bit_a, bit_c = KIND_BITS[kind]
    p[7] = bit_a << 4 | team >> 8
    p[9] = team & 0xFF
    p[11] = bit_c << 7 | 7
    for off, v in body.items():
        p[off] = v
    return bytes(p)


ROBOT = """\
version = 1

[user_byte1]
name = "arm_angle"
unit = "deg"
scale = 1.5
offset = -90
signed = true
group = "arm"

[user_byte2]
name = "auto_step"
group = "auto"
labels = { 0 = "idle", 1 = "drive out", 2 = "score" }

[user_byte3]
name = "gyro"
unit = "deg/s"
signed = true

[pwm1]
name = "left_drive"
group = "drive"

[pwm15]
name = "shooter"
offset = -127
unit = "%"

[relay1]
name = "compressor"
labels = { -1 = "reverse", 0 = "off", 1 = "on" }

[port1_y]
name = "throttle"
group = "driver"
scale = 0.0078125
offset = -0.9921875

[port1_trigger]
name = "shoot"
group = "driver"
labels = { 0 = "released", 1 = "pressed" }

[port3_top]
name = "climb"

[master_error]
labels = { 0 = "none", 3 = "bad SPI mode" }

[user_error]
name = "user_error"

[main_battery]
scale = 0.0637
offset = 0.2

[backup_battery]
name = "backup"
"""

FRAMES = [
    ("extended", {16: 0xC8, 5: 1, 8: 0xFE, 2: 200, 19: 0x20, 23: 2}),
    ("extended", {16: 0x10, 5: 7, 8: 0x05, 2: 0, 19: 0x10}),
    ("legacy", {2: 255, 5: 2, 19: 0x30}),
    ("status", {16: 200, 18: 150, 22: 3, 23: 9, 5: 0}),
    ("oi", {12: 255, 3: 0x61, 4: 127}),
    ("oi", {12: 0, 3: 0x00}),
]


def valid_case(name: str, toml_text: str, note: str) -> dict[str, Any]:
    m = map_from_toml(toml_text)
    frames = []
    for i, (kind, body) in enumerate(FRAMES):
        raw = packet(kind, body)
        frame = decode_packet(raw, kind == "oi", i, T0 + i)
        assert frame is not None and frame.FRAME == kind
        frames.append({"message": json_dict(frame),
                       "named": [v.to_dict() for v in m.named(frame)]})
    return {"name": name, "note": note, "toml": toml_text, "map": m.doc,
            "msgpack": m.to_msgpack().hex(), "frames": frames}


INVALID: list[tuple[str, Any, str | None, bool, str]] = [
    # (name, map document, entry named in the error, the schema refuses it too, note)
    ("unknown-source", {"user_byte7": {"name": "x"}}, "'user_byte7'", True,
     "there is no user byte 7"),
    ("unknown-setting", {"pwm2": {"name": "x", "units": "V"}}, "pwm2", True,
     "a misspelt setting is refused, not ignored"),
    ("name-with-space", {"pwm2": {"name": "left drive"}}, "pwm2", True,
     "names become topic and column names"),
    ("name-too-long", {"pwm2": {"name": "a" * 49}}, "pwm2", True, ""),
    ("group-bad", {"pwm2": {"group": "../x"}}, "pwm2", True, ""),
    ("scale-not-number", {"user_byte1": {"scale": "1.5"}}, "user_byte1", True, ""),
    ("scale-bool", {"user_byte1": {"scale": True}}, "user_byte1", True,
     "true is not a number in either language"),
    ("signed-not-bool", {"user_byte1": {"signed": 1}}, "user_byte1", True, ""),
    ("unit-control-char", {"user_byte1": {"unit": "V\u001b[2J"}}, "user_byte1", True,
     "strings from the network never carry terminal escapes"),
    ("unit-too-long", {"user_byte1": {"unit": "x" * 17}}, "user_byte1", True, ""),
    ("label-key-not-integer", {"user_byte2": {"labels": {"one": "x"}}}, "user_byte2", True, ""),
    ("label-empty", {"user_byte2": {"labels": {"1": ""}}}, "user_byte2", True, ""),
    ("label-too-long", {"user_byte2": {"labels": {"1": "y" * 49}}}, "user_byte2", True, ""),
    ("labels-not-table", {"user_byte2": {"labels": ["idle"]}}, "user_byte2", True, ""),
    ("entry-not-table", {"user_byte2": "auto_step"}, "user_byte2", True, ""),
    ("scale-on-button", {"port1_trigger": {"scale": 2}}, "port1_trigger", True,
     "a button is true or false"),
    ("signed-on-battery", {"main_battery": {"signed": True}}, "main_battery", True, ""),
    ("version-2", {"version": 2, "pwm1": {}}, None, True, "a newer map is refused whole"),
    ("label-key-out-of-range", {"user_byte2": {"labels": {"256": "x"}}}, "user_byte2", False,
     "a byte is 0-255"),
    ("label-key-negative-unsigned", {"user_byte2": {"labels": {"-1": "x"}}}, "user_byte2",
     False, "negative values only on signed entries"),
    ("label-key-signed-range", {"user_byte2": {"signed": True, "labels": {"128": "x"}}},
     "user_byte2", False, "signed bytes are -128..127"),
    ("button-label-2", {"port1_top": {"labels": {"2": "x"}}}, "port1_top", False, ""),
    ("duplicate-name", {"pwm1": {"name": "drive"}, "pwm2": {"name": "drive"}}, "pwm2", False,
     "two entries may not share one group/name"),
    ("duplicate-default-name", {"pwm1": {"name": "pwm2"}, "pwm2": {}}, "pwm2", False,
     "an entry without a name is named after its source"),
]

TOML_ONLY: list[tuple[str, str, str | None, str]] = [
    ("toml-syntax", "[pwm1\nname = 'x'\n", None, "not TOML at all"),
    ("toml-infinite-scale", "[pwm1]\nscale = inf\n", "pwm1", "TOML has inf; a map may not"),
    ("toml-nan-offset", "[pwm1]\noffset = nan\n", "pwm1", ""),
    ("toml-date", "[pwm1]\nscale = 1979-05-27\n", "pwm1", "TOML dates are not numbers"),
]


def invalid_cases() -> list[dict[str, Any]]:
    out = []
    for name, doc, entry, schema, note in INVALID:
        try:
            map_from_dict(doc)
        except MapError as e:
            assert e.entry == entry, (name, e.entry, entry)
        else:
            raise AssertionError(f"{name} was accepted")
        case = {"name": name, "map": doc, "entry": entry, "schema_refuses": schema}
        if note:
            case["note"] = note
        out.append(case)
    for name, text, entry, note in TOML_ONLY:
        try:
            map_from_toml(text)
        except MapError as e:
            assert e.entry == entry, (name, e.entry, entry)
        else:
            raise AssertionError(f"{name} was accepted")
        case = {"name": name, "toml": text, "entry": entry}
        if note:
            case["note"] = note
        out.append(case)
    return out


def main() -> None:
    doc = {
        "description": "Team maps (TOML and the JSON/msgpack form on <prefix>/<team>/map), "
                       "frames, and the named values made from them; invalid maps name the "
                       "entry their one fault is in (null: the map as a whole).",
        "valid": [
            valid_case("robot", ROBOT, "every kind of source, signed and scaled bytes, "
                                       "labels, battery scale and offset"),
            valid_case("empty", "", "an empty map names nothing"),
            valid_case("defaults", "[pwm16]\n[user_display]\n[main_battery]\n[port2_wheel]\n",
                       "entries with no settings: named after the source, battery in volts "
                       "by IFI's formula"),
        ],
        "invalid": invalid_cases(),
    }
    OUT.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    assert msgpack  # the payload form is in each valid case's "msgpack"
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
