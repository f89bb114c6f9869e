"""``schemas/vectors/fields.json`` is what ``tools/make_vectors.py`` makes of the Python client
today: the Rust crate's ``protocol/fields.rs`` is tested against that file, so a change to
``fields.FIELDS`` or ``fields.values`` that is not regenerated would leave the two languages
held to a stale list."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

from ifi_client.protocol import fields

ROOT = Path(__file__).resolve().parent.parent
VECTOR = ROOT / "schemas" / "vectors" / "fields.json"


def _make_vectors() -> ModuleType:
    path = ROOT / "tools" / "make_vectors.py"
    spec = importlib.util.spec_from_file_location("make_vectors", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_fields_vector_is_what_the_python_client_makes_now() -> None:
    committed = json.loads(VECTOR.read_text())
    assert committed == _make_vectors().fields_doc(), (
        "schemas/vectors/fields.json is stale: run python tools/make_vectors.py")


def test_the_fields_vector_covers_every_kind_and_values_of_each() -> None:
    committed = json.loads(VECTOR.read_text())
    assert list(committed["fields"]) == list(fields.FIELDS)
    kinds = {case["kind"] for case in committed["values"]}
    assert kinds == set(fields.FIELDS)
    for case in committed["values"]:
        assert len(case["values"]) == len(committed["fields"][case["kind"]]), case["name"]
    # A non-empty int[] is among them, so a list is compared as a list, not only as empty.
    at = [path for path, _ in committed["fields"]["extended"]].index("breakers_tripped")
    assert any(case["values"][at] for case in committed["values"] if case["kind"] == "extended")
