"""The shared vectors in schemas/: checked against their own schema, the message schemas, and
the Python decoder and codec. The Rust crate's tests read the same files."""

from __future__ import annotations

import json
from typing import Any

import msgpack
import pytest
from conftest import SCHEMAS, VECTOR_FILES, VECTORS, chunk_sizes, feed, load_vectors, vector_params
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

from ifi_client.protocol import keys
from ifi_client.protocol.messages import Frame, json_dict
from ifi_client.protocol.packet import decode_packet
from ifi_client.protocol.stream import Event, StreamDecoder, UndefinedFrameReceived
from ifi_client.protocol.validate import MessageError, decode_message, unpack

MESSAGE_KINDS = ("oi", "legacy", "extended", "status", "raw", "health")


def _registry() -> Registry:
    resources = []
    for path in sorted((SCHEMAS / "messages").glob("*.json")):
        schema = json.loads(path.read_text())
        resources.append((path.name, Resource.from_contents(schema)))  # as $ref names it
    return Registry().with_resources(resources)


REGISTRY = _registry()


def validator(kind: str) -> Draft202012Validator:
    schema = json.loads((SCHEMAS / "messages" / f"{kind}.json").read_text())
    return Draft202012Validator(schema, registry=REGISTRY)


def test_vector_folder_has_every_file() -> None:
    assert VECTORS.is_dir(), f"missing vector folder {VECTORS}"
    for name in VECTOR_FILES:
        assert (VECTORS / f"{name}.json").is_file(), name


@pytest.mark.parametrize("name", VECTOR_FILES)
def test_vector_file_matches_its_schema(name: str) -> None:
    schema = json.loads((SCHEMAS / "vectors.schema.json").read_text())
    Draft202012Validator.check_schema(schema)
    doc = json.loads((VECTORS / f"{name}.json").read_text())
    errors = sorted(Draft202012Validator(schema).iter_errors(doc), key=str)
    assert not errors, errors[0].message
    names = [c["name"] for c in doc["cases"]]
    assert len(names) == len(set(names)), "case names must be unique"


@pytest.mark.parametrize("kind", MESSAGE_KINDS)
def test_message_schemas_are_valid_schemas(kind: str) -> None:
    Draft202012Validator.check_schema(json.loads((SCHEMAS / "messages" / f"{kind}.json")
                                                 .read_text()))


def _frame_cases() -> list[Any]:
    return [p for kind in ("oi", "legacy", "extended", "status") for p in vector_params(kind)]


@pytest.mark.parametrize("case", _frame_cases())
def test_frame_vector(case: dict[str, Any]) -> None:
    raw = bytes.fromhex(case["raw"])
    frame = decode_packet(raw, case["source"] == "oi", case["seq"], case["rx_time_ns"])
    assert frame is not None
    assert json_dict(frame) == case["message"]
    assert frame.to_msgpack().hex() == case["msgpack"]
    assert decode_message(bytes.fromhex(case["msgpack"]), frame.FRAME) == frame
    errors = list(validator(frame.FRAME).iter_errors(case["message"]))
    assert not errors, errors[0].message


@pytest.mark.parametrize("case", vector_params("raw") + vector_params("health"))
def test_message_vector(case: dict[str, Any]) -> None:
    payload = bytes.fromhex(case["msgpack"])
    kind = "raw" if "raw" in case["message"] else "health"
    msg = decode_message(payload, kind)
    expected = dict(case["message"])
    if kind == "raw":
        expected["raw"] = bytes.fromhex(expected["raw"])
    assert unpack(payload) == expected
    assert msg.to_msgpack() == payload
    errors = list(validator(kind).iter_errors(case["message"]))
    assert not errors, errors[0].message


def _outputs(items: list) -> list[dict[str, Any]]:
    out = []
    for i in items:
        if isinstance(i, Frame):
            out.append({"frame": i.FRAME, "seq": i.seq, "raw": i.raw.hex()})
        elif isinstance(i, UndefinedFrameReceived):
            out.append({"frame": "undefined", "seq": i.seq, "raw": i.raw.hex()})
    return out


@pytest.mark.parametrize("case", vector_params("stream"))
def test_stream_vector(case: dict[str, Any]) -> None:
    chunks = [bytes.fromhex(c) for c in case["chunks"]]
    d = StreamDecoder(source=case["source"], confirm=case.get("confirm", False),
                      team=case.get("team"), channel=case.get("channel"))
    items: list = []
    for c in chunks:
        items += d.receive_data(c)
    items += d.end_of_stream()
    assert _outputs(items) == case["frames"]
    names = [type(i).__name__ for i in items if isinstance(i, Event) and not isinstance(i, Frame)
             and type(i).__name__ != "BytesDiscarded"]
    assert names == case["events"]
    s = d.stats
    assert {"bytes_in": s.bytes_in, "bytes_discarded": s.bytes_discarded,
            "bytes_shared": s.bytes_shared, "packets": s.packets, "resyncs": s.resyncs,
            "team_changes": s.team_changes, "mode_changes": s.mode_changes,
            "phases_undecided": s.phases_undecided} == case["stats"]
    assert (d.detected or "") == case["detected"]


# Rival phases make every read of phase-undecided rescan them: 0.1 s a chunk size.
@pytest.mark.parametrize("case", vector_params("stream", slow=["phase-undecided"]))
def test_stream_vector_at_every_chunk_size(case: dict[str, Any]) -> None:
    data = b"".join(bytes.fromhex(c) for c in case["chunks"])
    for size in chunk_sizes(data):
        d = StreamDecoder(source=case["source"], confirm=case.get("confirm", False),
                          team=case.get("team"), channel=case.get("channel"))
        items = feed(d, data, max(size, 1)) + d.end_of_stream()
        assert _outputs(items) == case["frames"], f"chunk size {size}"


@pytest.mark.parametrize("case", vector_params("invalid"))
def test_invalid_payload_rejected(case: dict[str, Any]) -> None:
    with pytest.raises(MessageError) as e:
        decode_message(bytes.fromhex(case["msgpack"]), case["kind"], case.get("team"),
                       case.get("gateway"))
    assert case["fault"] in str(e.value), "the error must name what is wrong"


def test_missing_vector_file_fails_loudly(tmp_path: Any, monkeypatch: Any) -> None:
    import conftest

    monkeypatch.setattr(conftest, "VECTORS", tmp_path / "nope")
    with pytest.raises(FileNotFoundError):
        conftest.load_vectors("legacy")


def test_msgpack_is_maps_with_string_keys() -> None:
    case = load_vectors("status")[0]
    payload = bytes.fromhex(case["msgpack"])
    assert payload[0] & 0xF0 == 0x80 or payload[0] == 0xDE  # fixmap or map16
    d = msgpack.unpackb(payload, raw=False)
    assert all(isinstance(k, str) for k in d)
    assert isinstance(d["raw"], bytes) and len(d["raw"]) == 26


@pytest.mark.parametrize("case", vector_params("keys"))
def test_key_vector(case: dict[str, Any]) -> None:
    build = case.get("build")
    if build is not None:
        what = build["what"]
        if what == "frame":
            built = keys.frame_key(case["prefix"], build["kind"], build["team"])
        elif what == "health":
            built = keys.health_key(case["prefix"], build["name"])
        elif what == "map":
            built = keys.map_key(case["prefix"], build["team"])
        else:
            built = keys.token_key(case["prefix"], build["name"])
        assert built == case["key"]
    parsed = keys.parse_key(case["prefix"], case["key"])
    want = case["parsed"]
    if want is None:
        assert parsed is None
    elif "kind" in want:
        assert parsed == keys.FrameKey(want["team"], want["kind"])
    else:
        assert parsed == keys.GatewayKey(want["gateway"], want["health"])


@pytest.mark.parametrize(("prefix", "kind", "team"), [
    ("ifi", "bogus", 1), ("ifi", "status", 4096), ("ifi", "status", -1), ("ifi", "status", True),
])
def test_frame_key_refuses_what_no_gateway_publishes(prefix: str, kind: str, team: Any) -> None:
    with pytest.raises(keys.KeyExprError):
        keys.frame_key(prefix, kind, team)


@pytest.mark.parametrize("prefix", ["", "a/*", "a b", "@x", "gateway", "a/$b"])
def test_bad_prefixes_are_refused(prefix: str) -> None:
    with pytest.raises(keys.KeyExprError):
        keys.check_prefix(prefix)


@pytest.mark.parametrize("case", vector_params("status") + vector_params("oi"))
def test_a_valid_frame_in_another_encoding_takes_the_long_check_and_passes(
        case: dict[str, Any]) -> None:
    """The fast check compares canonical bytes; a valid frame that a different encoder wrote
    (keys in another order, ints in wider formats) is still accepted, field by field."""
    from ifi_client.protocol.validate import _as_the_gateway_sent_it

    payload = bytes.fromhex(case["msgpack"])
    d = unpack(payload)
    kind = case["message"]["frame"]
    assert _as_the_gateway_sent_it(payload, kind) is not None  # the gateway's own bytes
    other = msgpack.packb(dict(reversed(list(d.items()))), use_bin_type=True)
    assert other != payload and _as_the_gateway_sent_it(other, kind) is None
    assert decode_message(other, kind) == decode_message(payload, kind)


def test_a_status_frame_at_another_battery_scale_takes_the_long_check_and_passes() -> None:
    """The fast check encodes at IFI's scale only: a gateway run with --battery-scale is
    checked field by field, and passes."""
    from ifi_client.protocol.validate import _as_the_gateway_sent_it

    case = load_vectors("status")[0]
    raw = bytes.fromhex(case["raw"])
    other = decode_packet(raw, False, 1, case["rx_time_ns"], 0.07)
    assert _as_the_gateway_sent_it(other.to_msgpack(), "status") is None
    assert decode_message(other.to_msgpack(), "status") == other
    usual = decode_packet(raw, False, 2, case["rx_time_ns"])
    assert _as_the_gateway_sent_it(usual.to_msgpack(), "status") == usual


@pytest.mark.parametrize(("kind", "bound"), [("health", 16384), ("status", 2048), ("raw", 256)])
def test_a_payload_nested_as_deep_as_its_bound_allows_is_refused(kind: str, bound: int) -> None:
    """One byte a level ({"extra": {"a": [[[...]]]}}), just inside the size bound: refused as
    a MessageError, never a RecursionError (the Rust twin is in tests/vectors.rs)."""
    head = bytes([0x81, 0xa5]) + b"extra" + bytes([0x81, 0xa1]) + b"a"
    payload = head + bytes([0x91]) * (bound - len(head) - 1) + bytes([0xc0])
    with pytest.raises(MessageError):
        decode_message(payload, kind)


def test_health_from_an_older_gateway_reads_the_serial_fields_as_nil() -> None:
    """``serial_low_latency`` and ``latency_timer_ms`` came after the first release: absent
    reads as None, nil is allowed, and they are written after ``phase_undecided`` (and before
    ``replay``, which came later still)."""
    message = load_vectors("health")[0]["message"]
    assert list(message)[-4:] == ["phase_undecided", "serial_low_latency", "latency_timer_ms",
                                  "replay"]
    assert (message["serial_low_latency"], message["latency_timer_ms"]) == (True, 1)
    old = {k: v for k, v in message.items()
           if k not in ("serial_low_latency", "latency_timer_ms")}
    h = decode_message(msgpack.packb(old, use_bin_type=True), "health")
    assert (h.serial_low_latency, h.latency_timer_ms) == (None, None)
    nil = decode_message(msgpack.packb({**message, "serial_low_latency": None,
                                        "latency_timer_ms": None}, use_bin_type=True), "health")
    assert (nil.serial_low_latency, nil.latency_timer_ms) == (None, None)
