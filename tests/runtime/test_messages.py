"""Keys and payloads: round trips, every rejection rule, JSON Schemas agree with the classes."""

from __future__ import annotations

import dataclasses
import json
import math

import msgpack
import pytest

from hexfault.errors import ConfigError, PayloadError
from hexfault.runtime import keys, messages
from hexfault.runtime.jsonschema_rules import foxglove_schema_problems
from hexfault.telemetry import TelemetrySample


def _examples() -> list[messages.Message]:
    tel = TelemetrySample("r1", 1.5, 7, 0.1, 0.2, -0.3, 0.0, 0.1, 0.0, 0.01, 0.02, 1.0,
                          0.0, 0.0, 0.1)  # gait_phase left NaN: allowed here
    return [
        messages.Telemetry.from_sample(tel, t_ingest_ns=123),
        messages.Features(robot="r1", t=1.5, seq=7, feature_set="paper", values=[1.0, 2, 3.5],
                          t_ingest_ns=5),
        messages.Escalation(robot="r-2", t=2.0, seq=1, model="m1", xs=[0.1] * 4,
                            p1=[0.5, 0.5], t_ingest_ns=9),
        messages.Stage2Reply(robot="r1", seq=1, label=17, confidence=0.75, model="m1",
                             worker="w1"),
        messages.decision_for(-1, robot="r1", t=1.0, seq=2, confidence=0.9, stage=1, theta=0.6,
                              model="m1", t_ingest_ns=1, t_decided_ns=2),
        messages.decision_for(7, robot="r1", t=1.0, seq=3, confidence=0.4, stage=1, theta=0.6,
                              model="m1", t_ingest_ns=1, degraded=True,
                              reason="no-stage2-worker"),
        messages.Truth(robot="r1", t=3.0, label=4, fault_mode="locked", onset=2.5),
        messages.Truth(robot="r1", t=3.0, label=-1, fault_mode="none", onset=None),
        messages.Health(service="stage1", instance="r1", t_ns=10, state="ok",
                        counters={"received": 3}),
        _status(),
    ]


def _status(**kw) -> messages.Status:
    fields = dict(
        robot="r1", seq=3, t=12.5, state="fault", level="ERROR", joint=4, leg="L2",
        segment="femur", joint_mask=1 << 4, onset_t=11.0, declared_t=12.4, confidence=0.995,
        p_healthy=0.001, latched=True, acknowledged=False, auto_clear_s=0.0,
        reason="declared joint 4", change=True, novelty=0.7, decisions=125,
        top_joints=[4, 5, 3], top_p=[0.99, 0.006, 0.004], evidence_leg="L2",
        evidence_features=["pitch_h2c", "roll_mean"], evidence_z=[5.2, -3.1],
        evidence_phase=[0.25, -1.0], model="m1", t_pub_ns=99,
    )
    fields.update(kw)
    return messages.Status(**fields)


@pytest.mark.parametrize("bad", [
    {"state": "broken"},
    {"level": "OK"},  # disagrees with state fault
    {"joint": 18},
    {"joint_mask": 1 << 18},
    {"confidence": 1.5},
    {"top_p": [0.9]},
    {"evidence_z": [1.0]},
    {"top_joints": [1, "2", 3]},
    {"evidence_features": ["a", 2]},
])
def test_status_rejects_inconsistent_fields(bad):
    with pytest.raises(PayloadError):
        _status(**bad)


def test_status_round_trips_and_has_one_json_type_per_property():
    s = _status()
    assert messages.Status.from_bytes(s.to_bytes()) == s
    doc = messages.json_schema(messages.Status.SCHEMA)
    for name, prop in doc["properties"].items():
        assert isinstance(prop.get("type"), str), name  # Foxglove needs a single type


def _same(a: messages.Message, b: messages.Message) -> bool:
    da, db = a.to_dict(), b.to_dict()
    return da.keys() == db.keys() and all(
        (isinstance(v, float) and math.isnan(v) and math.isnan(db[k])) or v == db[k]
        for k, v in da.items()
    )


def test_keys_layout_and_validation():
    assert keys.telemetry("r1") == "hexfault/r1/telemetry"
    assert keys.fault("robot_A-2") == "hexfault/robot_A-2/fault"
    assert keys.escalation("r1") == "hexfault/r1/escalation"
    assert keys.health("stage2", "w1") == "hexfault/health/stage2/w1"
    assert keys.alive("stage2", "w1") == "hexfault/alive/stage2/w1"
    assert keys.ALL == "hexfault/**"
    for bad in ["", "health", "alive", "a/b", "a*", "x" * 65, "é"]:
        with pytest.raises(ConfigError):
            keys.telemetry(bad)
    assert keys.parse_robot_key("hexfault/r1/fault") == ("r1", "fault")
    assert keys.parse_robot_key("hexfault/health/stage1") is None
    assert keys.parse_service_key("hexfault/alive/stage2/w1") == ("alive", "stage2", "w1")


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_round_trip_and_encoding(msg):
    cls = type(msg)
    back = cls.from_bytes(msg.to_bytes())
    assert _same(back, msg)
    assert messages.decode(msg.to_bytes()).__class__ is cls
    assert str(cls.encoding()) == f"application/msgpack;{cls.SCHEMA}"
    assert messages.schema_of_encoding(cls.encoding()) == cls.SCHEMA
    assert messages.SCHEMAS[cls.SCHEMA] is cls


def test_decision_for_fills_joint_fields():
    d = messages.decision_for(14, robot="r", t=0.0, seq=0, confidence=1.0, stage=2, theta=0.5,
                              model="m", t_ingest_ns=0)
    assert (d.joint, d.leg, d.segment, d.fault) == (14, 4, "tibia", True)
    h = messages.decision_for(-1, robot="r", t=0.0, seq=0, confidence=1.0, stage=1, theta=0.5,
                              model="m", t_ingest_ns=0)
    assert (h.joint, h.leg, h.segment, h.fault) == (None, None, None, False)
    with pytest.raises(PayloadError):
        messages.decision_for(18, robot="r", t=0.0, seq=0, confidence=1.0, stage=1, theta=0.5,
                              model="m", t_ingest_ns=0)


def _packed_decision(**changes) -> bytes:
    d = _examples()[5].to_dict()
    d.update(changes)
    return msgpack.packb({k: v for k, v in d.items() if v is not _DROP})


_DROP = object()


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"\xc1garbage", "not msgpack"),
        (b"", "not msgpack"),
        (msgpack.packb([1, 2]), "not a map"),
        (msgpack.packb({"a": 1}) + b"\x01", "not msgpack"),  # trailing bytes
        (_packed_decision(schema="hexfault/decision/v9"), "unknown schema version"),
        (_packed_decision(schema="hexfault/health/v1"), "expected schema"),
        (_packed_decision(seq=_DROP), "missing"),
        (_packed_decision(extra=1), "unknown field"),
        (_packed_decision(seq="3"), "integer"),
        (_packed_decision(seq=True), "integer"),
        (_packed_decision(fault=1), "bool"),
        (_packed_decision(confidence=float("nan")), "finite"),
        (_packed_decision(t=float("inf")), "finite"),
        (_packed_decision(confidence=1.5), r"\[0, 1\]"),
        (_packed_decision(label=18), "-1..17"),
        (_packed_decision(joint=3), "disagrees"),
        (_packed_decision(stage=3), "1 or 2"),
        (_packed_decision(reason="because"), "reason"),
        (_packed_decision(robot="a/b"), "robot"),
    ],
)
def test_decision_rejects_bad_payloads(payload, match):
    with pytest.raises(PayloadError, match=match):
        messages.Decision.from_bytes(payload)


def test_nan_rules():
    tel = _examples()[0]
    assert math.isnan(messages.Telemetry.from_bytes(tel.to_bytes()).gait_phase)
    d = tel.to_dict()
    d["x"] = float("nan")
    with pytest.raises(PayloadError, match="finite"):
        messages.Telemetry.from_bytes(msgpack.packb(d))
    f = _examples()[1].to_dict()
    f["values"] = [1.0, float("nan")]
    with pytest.raises(PayloadError, match="item 1"):
        messages.Features.from_bytes(msgpack.packb(f))
    # NaN never reaches the wire: an unknown phase travels as -1.0, in msgpack and JSON alike.
    assert tel.to_dict()["gait_phase"] == -1.0
    assert json.loads(json.dumps(tel.to_json_dict(), allow_nan=False)) == tel.to_dict()
    d = tel.to_dict()
    d["gait_phase"] = float("nan")  # NaN on a v2 wire is a sender's bug
    with pytest.raises(PayloadError, match="null or NaN"):
        messages.Telemetry.from_bytes(msgpack.packb(d))


def test_none_travels_as_a_sentinel_and_v1_still_decodes():
    healthy, fault = _examples()[4], _examples()[5]
    wire = msgpack.unpackb(healthy.to_bytes())
    assert (wire["joint"], wire["leg"], wire["segment"]) == (-1, -1, "")
    back = messages.Decision.from_bytes(healthy.to_bytes())
    assert (back.joint, back.leg, back.segment) == (None, None, None)
    assert messages.Decision.from_bytes(fault.to_bytes()).joint == 7
    truth = msgpack.unpackb(_examples()[7].to_bytes())
    assert truth["onset"] == -1.0
    assert messages.Truth.from_bytes(_examples()[7].to_bytes()).onset is None
    bad = dict(wire, joint=None)
    with pytest.raises(PayloadError, match="null or NaN"):
        messages.Decision.from_bytes(msgpack.packb(bad))
    # Version-1 maps (null/NaN on the wire) from old recordings still decode.
    v1 = dict(wire, schema="hexfault/decision/v1", joint=None, leg=None, segment=None)
    old = messages.decode(msgpack.packb(v1))
    assert isinstance(old, messages.Decision) and old.joint is None
    tv1 = dict(truth, schema="hexfault/truth/v1", onset=None)
    assert messages.Truth.from_bytes(msgpack.packb(tv1)).onset is None
    tel = dict(_examples()[0].to_dict(), schema="hexfault/telemetry/v1", gait_phase=float("nan"))
    assert math.isnan(messages.Telemetry.from_bytes(msgpack.packb(tel)).gait_phase)


def test_numpy_values_accepted():
    np = pytest.importorskip("numpy")
    f = messages.Features(robot="r1", t=0.0, seq=0, feature_set="paper",
                          values=np.arange(3, dtype=np.float32), t_ingest_ns=0)
    assert f.values == [0.0, 1.0, 2.0] and all(type(v) is float for v in f.values)
    assert messages.Features.from_bytes(f.to_bytes()) == f


def test_telemetry_sample_round_trip():
    tel = _examples()[0]
    s = tel.to_sample()
    assert isinstance(s, TelemetrySample) and s.seq == 7 and s.robot == "r1"


_JSON_TYPES = {"str": "string", "int": "integer", "float": "number", "bool": "boolean",
               "float?": "number", "opt_int": "integer",
               "opt_float": "number", "opt_str": "string",
               "floats": "array", "counters": "object", "ints": "array", "strs": "array"}


@pytest.mark.parametrize("name", sorted(messages.SCHEMAS))
def test_json_schema_matches_dataclass(name):
    cls = messages.SCHEMAS[name]
    doc = messages.json_schema(name)
    assert doc["$id"] == name
    assert doc["additionalProperties"] is False
    props = doc["properties"]
    assert set(props) == {"schema", *cls.KINDS}
    assert set(doc["required"]) == {"schema", *cls.KINDS}
    assert props["schema"]["const"] == name
    assert set(cls.KINDS) == {f.name for f in dataclasses.fields(cls)}
    assert foxglove_schema_problems(doc, name) == []
    for field_name, kind in cls.KINDS.items():
        assert props[field_name]["type"] == _JSON_TYPES[kind], field_name
    # Every example instance of this schema satisfies the JSON Schema's types and enums.
    for msg in _examples():
        if msg.SCHEMA != name:
            continue
        for k, v in msg.to_json_dict().items():
            p = props[k]
            if "enum" in p:
                assert v in p["enum"], k
            if "minimum" in p:
                assert p["minimum"] <= v <= p["maximum"], k


@pytest.mark.parametrize(
    "values, ok",
    [
        ([1.0, 2.0, 3.0], True),
        ([], True),
        ([1e308, 1e308, -1e308], True),  # finite items whose sum overflows: still accepted
        ([1.0, float("inf")], False),
        ([float("-inf"), float("inf")], False),  # the sum is NaN
        ([1.0, float("nan"), 2.0], False),
        ([1.0, True], False),  # a bool is not a number here
        ([1.0, "2"], False),
        ([1.0, None], False),
    ],
)
def test_float_lists_fast_path_keeps_every_rule(values, ok):
    make = lambda: messages.Features(  # noqa: E731
        robot="r1", t=0.0, seq=0, feature_set="extended", values=values, t_ingest_ns=0)
    if ok:
        f = make()
        assert f.values == values and messages.Features.from_bytes(f.to_bytes()) == f
    else:
        with pytest.raises(PayloadError):
            make()
        with pytest.raises(PayloadError):
            d = {"schema": messages.Features.SCHEMA, "robot": "r1", "t": 0.0, "seq": 0,
                 "feature_set": "extended", "values": values, "t_ingest_ns": 0}
            messages.Features.from_bytes(msgpack.packb(d))


def test_ints_become_floats_and_field_types_are_enforced():
    f = messages.Features(robot="r1", t=1, seq=0, feature_set="x", values=[1, 2.5],
                          t_ingest_ns=0)
    assert type(f.t) is float and [type(v) for v in f.values] == [float, float]
    for bad in ({"seq": True}, {"seq": 1.0}, {"robot": 5}, {"t": float("nan")},
                {"t_ingest_ns": "1"}):
        kw = {"robot": "r1", "t": 0.0, "seq": 0, "feature_set": "x", "values": [1.0],
              "t_ingest_ns": 0, **bad}
        with pytest.raises(PayloadError):
            messages.Features(**kw)
    with pytest.raises(PayloadError):
        messages.decision_for(3, robot="r1", t=0.0, seq=0, confidence=0.5, stage=1, theta=0.5,
                              model="m", t_ingest_ns=0, degraded="yes")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "field, value, ok",
    [("x", math.inf, False), ("x", math.nan, False), ("x", True, False), ("x", 1, True),
     ("x", 1e308, True), ("gait_phase", math.nan, True), ("gait_phase", math.inf, False),
     ("gait_phase", -math.inf, False), ("seq", 3.0, False), ("robot", "bad id", False)],
)
def test_scalar_fields_fast_path_keeps_every_rule(field, value, ok):
    kw = _examples()[0].to_dict()
    del kw["schema"]
    kw[field] = value
    if ok:
        t = messages.Telemetry(**kw)
        assert type(getattr(t, field)) is type(value if field != "x" else 1.0)
    else:
        with pytest.raises(PayloadError):
            messages.Telemetry(**kw)


@pytest.mark.parametrize(
    "prop, problem",
    [
        ({"const": "x"}, "unsupported type undefined"),
        ({"type": ["integer", "null"]}, "unsupported type"),
        ({"type": "null"}, "unsupported type"),
        ({"type": "object", "additionalProperties": {"type": "integer"}}, "properties map"),
        ({"type": "array", "items": {"type": ["number", "null"]}}, "array item"),
        ({"type": "string", "contentEncoding": "hex"}, "contentEncoding"),
        ({"oneOf": [{"const": "a"}]}, "oneOf"),
    ],
)
def test_foxglove_rules_reject_what_foxglove_rejects(prop, problem):
    doc = {"type": "object", "properties": {"ok": {"type": "integer"}, "f": prop}}
    problems = foxglove_schema_problems(doc, "T")
    assert len(problems) == 1 and problem in problems[0].replace('"', ""), problems
    assert foxglove_schema_problems({"properties": {}}) != []  # the root must be an object
    assert foxglove_schema_problems({"type": "object", "properties": {
        "o": {"type": "object", "properties": {"a": {"type": "array", "items": {
            "type": "object", "properties": {"b": {"type": "string"}}}}}},
        "e": {"oneOf": [{"const": 1, "title": "A"}]}}}) == []
