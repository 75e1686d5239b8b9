"""Versioned msgpack payloads of the hexfault pipeline.

Every payload is one msgpack map. It carries its schema name and version in the key
``"schema"`` (e.g. ``"hexfault/decision/v1"``) and the same string travels in the Zenoh
encoding: ``application/msgpack;hexfault/decision/v1`` (see :meth:`Message.encoding`). A plain
``zenoh`` + ``msgpack`` program can therefore read every topic without this package.

Rules of :meth:`Message.from_bytes` (all violations raise :class:`PayloadError`):

- the bytes must be one complete msgpack map with string keys;
- ``schema`` must name this class's schema; another version of the same name is an
  "unknown schema version";
- every field must be present, with its type (ints are accepted for floats; bools are not ints);
- no unknown keys (a new field means a new schema version);
- floats must be finite;
- "none" values travel as sentinels, never as null or NaN (:attr:`Message.WIRE_NONE`): every
  field has exactly one JSON type, which is what Foxglove/Lichtblick's JSON-Schema parser
  requires (a type list such as ``["integer", "null"]`` makes it drop the topic). In Python
  the field is still ``None`` (or NaN for ``Telemetry.gait_phase``); the sentinel exists only
  on the wire, identically in the msgpack map and in its JSON copy.

Version 2 of telemetry, decision and truth introduced the sentinels; their version-1 maps
(null/NaN on the wire) are still decoded (:attr:`Message.LEGACY`), so old recordings replay
and score. The JSON Schemas for the same maps live in ``hexfault/schemas/<name>-<version>.json``
(:func:`json_schema`); a test checks they agree with these classes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import time
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, ClassVar, TypeVar

import msgpack
import zenoh

from hexfault.errors import PayloadError
from hexfault.telemetry import TelemetrySample
from hexfault.vocab import HEALTHY, N_JOINTS, SEGMENTS

MSGPACK = "application/msgpack"
REASONS: tuple[str, ...] = ("", "no-stage2-worker", "stage2-timeout", "stage2-error")
HEALTH_STATES: tuple[str, ...] = ("starting", "ok", "degraded", "starved", "stopping", "stopped")

# Field kinds (see _VALIDATORS): "float?" allows NaN; "opt_*" allows None.

M = TypeVar("M", bound="Message")
_ROBOT_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _fail(schema: str, name: str, why: str) -> PayloadError:
    return PayloadError(f"{schema}: field {name!r} {why}")


def _tname(value: Any) -> str:
    return type(value).__name__


def _v_str(schema: str, name: str, value: Any) -> Any:
    if type(value) is not str and not isinstance(value, str):
        raise _fail(schema, name, f"must be a string, got {_tname(value)}")
    return value


def _v_bool(schema: str, name: str, value: Any) -> Any:
    if type(value) is not bool:
        raise _fail(schema, name, f"must be a bool, got {_tname(value)}")
    return value


def _v_int(schema: str, name: str, value: Any) -> Any:
    if type(value) is not int and (isinstance(value, bool) or not isinstance(value, int)):
        raise _fail(schema, name, f"must be an integer, got {_tname(value)}")
    return value


def _to_float(schema: str, name: str, value: Any) -> float:
    if type(value) is float:  # the common case, checked first for speed
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(schema, name, f"must be a number, got {_tname(value)}")
    return float(value)


def _v_float(schema: str, name: str, value: Any) -> Any:
    if type(value) is float and _isfinite(value):  # the common case, in one call
        return value
    v = _to_float(schema, name, value)
    if not _isfinite(v):
        raise _fail(schema, name, f"must be finite, got {v}")
    return v


def _v_float_nan(schema: str, name: str, value: Any) -> Any:
    v = _to_float(schema, name, value)
    if _isinf(v):
        raise _fail(schema, name, f"must be finite or NaN, got {v}")
    return v


def _v_floats(schema: str, name: str, value: Any) -> Any:
    if hasattr(value, "tolist") and not isinstance(value, (list, tuple)):
        value = value.tolist()  # numpy arrays from the featurizer / bundle
    if not isinstance(value, (list, tuple)):
        raise _fail(schema, name, f"must be a list of numbers, got {_tname(value)}")
    # Fast path for the common case, all C loops (a feature vector has ~90 items): only
    # floats, and a finite sum, which implies every item is finite (a NaN or an infinity
    # makes the sum non-finite). A sum that overflows falls through to the item-wise check.
    if set(map(type, value)) <= _ONLY_FLOAT and _isfinite(sum(value)):
        return value if type(value) is list else list(value)
    out = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise _fail(schema, name, f"item {i} must be a number")
        v = float(item)
        if not _isfinite(v):
            raise _fail(schema, name, f"item {i} must be finite, got {v}")
        out.append(v)
    return out


def _v_counters(schema: str, name: str, value: Any) -> Any:
    if not isinstance(value, dict):
        raise _fail(schema, name, "must be a map of string to integer")
    for k, v in value.items():
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, int):
            raise _fail(schema, name, "must be a map of string to integer")
    return dict(value)


def _v_ints(schema: str, name: str, value: Any) -> Any:
    if not isinstance(value, (list, tuple)) or any(
        isinstance(v, bool) or not isinstance(v, int) for v in value
    ):
        raise _fail(schema, name, "must be a list of integers")
    return list(value)


def _v_strs(schema: str, name: str, value: Any) -> Any:
    if not isinstance(value, (list, tuple)) or any(not isinstance(v, str) for v in value):
        raise _fail(schema, name, "must be a list of strings")
    return list(value)


def _optional(check: Any) -> Any:
    def v(schema: str, name: str, value: Any) -> Any:
        return None if value is None else check(schema, name, value)

    return v


_isfinite = math.isfinite
#: The Python value of "none" per field kind (a wire sentinel decodes to it).
_NONE_OF: dict[str, Any] = {"opt_int": None, "opt_float": None, "opt_str": None,
                            "float?": math.nan}
_isinf = math.isinf
_ONLY_FLOAT = frozenset({float})
_VALIDATORS: dict[str, Any] = {
    "str": _v_str, "int": _v_int, "float": _v_float, "float?": _v_float_nan, "bool": _v_bool,
    "floats": _v_floats, "counters": _v_counters, "ints": _v_ints, "strs": _v_strs,
    "opt_int": _optional(_v_int), "opt_float": _optional(_v_float),
    "opt_str": _optional(_v_str),
}


# Types whose values a kind accepts exactly as they are, with no further check. A float must
# still be checked for finiteness, so no float kind has one; everything else goes through the
# kind's validator, which accepts, normalises or raises exactly as before.
_EXACT_TYPES: dict[str, frozenset[type]] = {
    "str": frozenset({str}), "int": frozenset({int}), "bool": frozenset({bool}),
    "opt_int": frozenset({int, type(None)}), "opt_str": frozenset({str, type(None)}),
}
_PLANS: dict[type, tuple[tuple[str, Any, frozenset[type], bool], ...]] = {}
_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _plan(cls: type[Message]) -> tuple[tuple[str, Any, frozenset[type], bool], ...]:
    """Per field of ``cls``: ``(name, validator, types accepted as they are, whether a finite
    float is accepted as it is)``, cached."""
    plan = _PLANS.get(cls)
    if plan is None:
        plan = tuple(
            (name, _VALIDATORS[kind], _EXACT_TYPES.get(kind, frozenset()),
             kind in ("float", "float?"))
            for name, kind in cls.KINDS.items()
        )
        _PLANS[cls] = plan
    return plan


def _field_names(cls: type) -> tuple[str, ...]:
    """Dataclass field names of ``cls`` in declaration order, cached."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = tuple(f.name for f in dataclasses.fields(cls))
        _FIELD_NAMES[cls] = names
    return names


_KIND_KEYS: dict[type, frozenset[str]] = {}


def _kind_keys(cls: type[Message]) -> frozenset[str]:
    """The field names of ``cls.KINDS`` as a set, cached."""
    keys = _KIND_KEYS.get(cls)
    if keys is None:
        keys = _KIND_KEYS[cls] = frozenset(cls.KINDS)
    return keys


def _check(schema: str, name: str, kind: str, value: Any) -> Any:
    """Validate one field value of ``kind`` and return it normalised (ints to float etc.)."""
    return _VALIDATORS[kind](schema, name, value)


class Message:
    """Base of every payload: a frozen dataclass with a schema name and field kinds.

    Subclasses set ``SCHEMA`` (``hexfault/<name>/v<version>``) and ``KINDS`` (field name ->
    kind). Construction validates, so an invalid message can neither be built nor decoded.
    """

    SCHEMA: ClassVar[str]
    KINDS: ClassVar[dict[str, str]]
    #: Field -> its wire value for "none" (Python ``None``, or NaN for a ``float?`` field).
    WIRE_NONE: ClassVar[dict[str, Any]] = {}
    #: Older schema names of this payload that :meth:`from_dict` still decodes (null/NaN on
    #: the wire where the current version has a sentinel).
    LEGACY: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        schema = self.SCHEMA
        for name, validator, exact, finite_float in _plan(type(self)):
            value = getattr(self, name)
            if type(value) in exact:  # already valid as it is (the common case): no call
                continue
            # A finite float is valid as it is for "float" and "float?": ``v - v`` is 0.0
            # exactly when v is finite (NaN and infinities give NaN).
            if finite_float and type(value) is float and value - value == 0.0:
                continue
            checked = validator(schema, name, value)
            if checked is not value:  # normalised (int -> float, array -> list)
                object.__setattr__(self, name, checked)
        robot = getattr(self, "robot", None)
        if robot is not None and not _ROBOT_RE.fullmatch(robot):
            raise _fail(self.SCHEMA, "robot", f"must match [A-Za-z0-9_-]{{1,64}}, got {robot!r}")
        self._validate()

    def _validate(self) -> None:
        """Cross-field checks of a subclass (ranges, consistency)."""

    @classmethod
    def encoding(cls) -> zenoh.Encoding:
        """The Zenoh encoding of this payload: ``application/msgpack;<SCHEMA>``."""
        return zenoh.Encoding(MSGPACK).with_schema(cls.SCHEMA)

    def to_dict(self) -> dict[str, Any]:
        """The msgpack map: ``schema`` plus every field."""
        d: dict[str, Any] = {"schema": self.SCHEMA}
        for name in _field_names(type(self)):
            d[name] = getattr(self, name)
        for name, sentinel in self.WIRE_NONE.items():
            value = d[name]
            if value is None or (type(value) is float and value != value):  # None or NaN
                d[name] = sentinel
        return d

    def to_bytes(self) -> bytes:
        """Serialise to msgpack bytes."""
        return msgpack.packb(self.to_dict(), use_bin_type=True)

    @classmethod
    def from_dict(cls: type[M], d: Any) -> M:
        """Build from a decoded map, enforcing the rules in the module docstring."""
        if not isinstance(d, dict):
            raise PayloadError(f"{cls.SCHEMA}: payload is not a map (got {type(d).__name__})")
        schema = d.get("schema")
        legacy = schema in cls.LEGACY
        if schema != cls.SCHEMA and not legacy:
            if isinstance(schema, str) and schema.rsplit("/", 1)[0] == cls.SCHEMA.rsplit("/", 1)[0]:
                raise PayloadError(f"unknown schema version {schema!r} (expected {cls.SCHEMA!r})")
            raise PayloadError(f"expected schema {cls.SCHEMA!r}, got {schema!r}")
        fields = dict(d)
        del fields["schema"]
        if cls.WIRE_NONE and not legacy:
            for name, sentinel in cls.WIRE_NONE.items():
                value = fields.get(name, sentinel)
                if value is None or (type(value) is float and value != value):
                    raise _fail(cls.SCHEMA, name, f"must not be null or NaN ({sentinel!r} "
                                "stands for none)")
                if value == sentinel and type(value) is not bool:
                    fields[name] = _NONE_OF[cls.KINDS[name]]
        # One set comparison in C for the common case; the lists below only name the culprits.
        if fields.keys() != _kind_keys(cls):
            missing = [n for n in cls.KINDS if n not in d]
            if missing:
                raise PayloadError(f"{cls.SCHEMA}: missing field(s) {', '.join(missing)}")
            extra = [str(k) for k in d if k != "schema" and k not in cls.KINDS]
            raise PayloadError(f"{cls.SCHEMA}: unknown field(s) {', '.join(sorted(extra))}")
        try:
            return cls(**fields)
        except TypeError as exc:  # pragma: no cover - KINDS and fields disagree
            raise PayloadError(f"{cls.SCHEMA}: {exc}") from exc

    @classmethod
    def from_bytes(cls: type[M], payload: Any) -> M:
        """Decode msgpack bytes (or a ``zenoh.ZBytes``); raises :class:`PayloadError`."""
        return cls.from_dict(unpack(payload))

    def to_json_dict(self) -> dict[str, Any]:
        """The map for JSON: exactly the msgpack map (no null or NaN is ever in it)."""
        return self.to_dict()


def _to_bytes_like(payload: Any) -> bytes:
    """Bytes of ``payload``: ``bytes``/``bytearray``/``memoryview`` or a ``zenoh.ZBytes``."""
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, (bytearray, memoryview)):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)
    if callable(to_bytes):
        return to_bytes()
    raise PayloadError(f"payload must be bytes, got {type(payload).__name__}")


def unpack(payload: Any) -> Any:
    """msgpack-decode one complete object; raises :class:`PayloadError` on any failure."""
    data = _to_bytes_like(payload)
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types (ExtraData, ValueError...)
        raise PayloadError(f"payload is not msgpack: {type(exc).__name__}: {exc}") from exc


@dataclass(frozen=True, slots=True)
class Telemetry(TelemetrySample, Message):
    """One telemetry sample: the fields of :class:`~hexfault.telemetry.TelemetrySample` (which
    this extends) plus ``t_ingest_ns``.

    Units: ``t`` s (source clock), positions m (NED), velocities m/s, angles rad, rates rad/s,
    ``gait_phase`` in [0, 1) or NaN (-1.0 on the wire), ``t_ingest_ns`` wall-clock ns when it
    entered hexfault.
    """

    SCHEMA: ClassVar[str] = "hexfault/telemetry/v2"
    WIRE_NONE: ClassVar[dict[str, Any]] = {"gait_phase": -1.0}
    LEGACY: ClassVar[tuple[str, ...]] = ("hexfault/telemetry/v1",)
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "t": "float", "seq": "int",
        "x": "float", "y": "float", "z": "float",
        "vx": "float", "vy": "float", "vz": "float",
        "roll": "float", "pitch": "float", "yaw": "float",
        "rollspeed": "float", "pitchspeed": "float", "yawspeed": "float",
        "gait_phase": "float?", "t_ingest_ns": "int",
    }

    # Keyword-only: it follows the sample's fields, the last of which has a default.
    t_ingest_ns: int = field(kw_only=True)

    @classmethod
    def from_sample(cls, sample: TelemetrySample, t_ingest_ns: int | None = None) -> Telemetry:
        """Wrap a :class:`TelemetrySample`; ``t_ingest_ns`` defaults to now (wall clock, ns)."""
        values = {n: getattr(sample, n) for n in _field_names(TelemetrySample)}
        return cls(**values, t_ingest_ns=time.time_ns() if t_ingest_ns is None else t_ingest_ns)

    def to_sample(self) -> TelemetrySample:
        """The :class:`TelemetrySample` carried by this message."""
        return TelemetrySample(**{n: getattr(self, n) for n in _field_names(TelemetrySample)})


@dataclass(frozen=True, slots=True)
class Features(Message):
    """One feature vector: ``t`` s source time of the window's end, ``values`` in model order."""

    SCHEMA: ClassVar[str] = "hexfault/features/v1"
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "t": "float", "seq": "int", "feature_set": "str",
        "values": "floats", "t_ingest_ns": "int",
    }

    robot: str
    t: float
    seq: int
    feature_set: str
    values: list[float]
    t_ingest_ns: int


@dataclass(frozen=True, slots=True)
class Escalation(Message):
    """Stage 1 -> stage 2 query payload: scaled features ``xs`` and stage-1 probabilities ``p1``."""

    SCHEMA: ClassVar[str] = "hexfault/escalation/v1"
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "t": "float", "seq": "int", "model": "str",
        "xs": "floats", "p1": "floats", "t_ingest_ns": "int",
    }

    robot: str
    t: float
    seq: int
    model: str
    xs: list[float]
    p1: list[float]
    t_ingest_ns: int


@dataclass(frozen=True, slots=True)
class Stage2Reply(Message):
    """Stage 2 -> stage 1 reply: final ``label`` (-1..17) and its ``confidence`` in [0, 1]."""

    SCHEMA: ClassVar[str] = "hexfault/stage2-reply/v1"
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "seq": "int", "label": "int", "confidence": "float",
        "model": "str", "worker": "str",
    }

    robot: str
    seq: int
    label: int
    confidence: float
    model: str
    worker: str

    def _validate(self) -> None:
        _check_label(self.SCHEMA, self.label)
        _check_unit(self.SCHEMA, "confidence", self.confidence)


def _check_label(schema: str, label: int) -> None:
    if not HEALTHY <= label < N_JOINTS:
        raise _fail(schema, "label", f"must be in -1..17, got {label}")


def _check_unit(schema: str, name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise _fail(schema, name, f"must be in [0, 1], got {value}")


@dataclass(frozen=True, slots=True)
class Decision(Message):
    """The final decision for one feature vector: the product's main output (``.../fault``).

    ``label`` -1 (healthy) or the paused joint 0..17; ``joint``/``leg``/``segment`` derive from
    it (joint j = leg j//3, segment j%3) and are None when healthy (on the wire: -1, -1 and
    ``""``). ``t`` s source time;
    ``t_ingest_ns``/``t_decided_ns`` wall-clock ns. ``degraded`` is true when stage 1 answered
    alone although it wanted stage 2 (``reason`` says why).
    """

    SCHEMA: ClassVar[str] = "hexfault/decision/v2"
    WIRE_NONE: ClassVar[dict[str, Any]] = {"joint": -1, "leg": -1, "segment": ""}
    LEGACY: ClassVar[tuple[str, ...]] = ("hexfault/decision/v1",)
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "t": "float", "seq": "int", "label": "int",
        "joint": "opt_int", "leg": "opt_int", "segment": "opt_str", "fault": "bool",
        "confidence": "float", "stage": "int", "theta": "float", "model": "str",
        "degraded": "bool", "reason": "str", "t_ingest_ns": "int", "t_decided_ns": "int",
    }

    robot: str
    t: float
    seq: int
    label: int
    joint: int | None
    leg: int | None
    segment: str | None
    fault: bool
    confidence: float
    stage: int
    theta: float
    model: str
    degraded: bool
    reason: str
    t_ingest_ns: int
    t_decided_ns: int

    def _validate(self) -> None:
        s = self.SCHEMA
        _check_label(s, self.label)
        _check_unit(s, "confidence", self.confidence)
        if self.stage not in (1, 2):
            raise _fail(s, "stage", f"must be 1 or 2, got {self.stage}")
        if self.reason not in REASONS:
            raise _fail(s, "reason", f"must be one of {REASONS}, got {self.reason!r}")
        expected = _joint_fields(self.label)
        if (self.joint, self.leg, self.segment, self.fault) != expected:
            raise _fail(
                s, "label", f"{self.label} disagrees with joint/leg/segment/fault "
                f"{(self.joint, self.leg, self.segment, self.fault)} (expected {expected})"
            )


def _joint_fields(label: int) -> tuple[int | None, int | None, str | None, bool]:
    if label == HEALTHY:
        return None, None, None, False
    return label, label // 3, SEGMENTS[label % 3], True


def decision_for(
    label: int,
    *,
    robot: str,
    t: float,
    seq: int,
    confidence: float,
    stage: int,
    theta: float,
    model: str,
    t_ingest_ns: int,
    degraded: bool = False,
    reason: str = "",
    t_decided_ns: int | None = None,
) -> Decision:
    """Build a :class:`Decision`, deriving joint/leg/segment/fault from ``label``.

    ``t_decided_ns`` defaults to now (wall clock, ns).
    """
    label = int(label)
    if not HEALTHY <= label < N_JOINTS:
        raise PayloadError(f"{Decision.SCHEMA}: field 'label' must be in -1..17, got {label}")
    joint, leg, segment, is_fault = _joint_fields(label)
    return Decision(
        robot=robot, t=t, seq=seq, label=label, joint=joint, leg=leg, segment=segment,
        fault=is_fault, confidence=float(confidence), stage=stage, theta=float(theta),
        model=model, degraded=degraded, reason=reason, t_ingest_ns=t_ingest_ns,
        t_decided_ns=time.time_ns() if t_decided_ns is None else t_decided_ns,
    )


@dataclass(frozen=True, slots=True)
class Truth(Message):
    """Simulator ground truth: ``label`` -1..17 now, ``fault_mode`` (``locked``...), ``onset`` s
    (None when healthy: -1.0 on the wire)."""

    SCHEMA: ClassVar[str] = "hexfault/truth/v2"
    WIRE_NONE: ClassVar[dict[str, Any]] = {"onset": -1.0}
    LEGACY: ClassVar[tuple[str, ...]] = ("hexfault/truth/v1",)
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "t": "float", "label": "int", "fault_mode": "str", "onset": "opt_float",
    }

    robot: str
    t: float
    label: int
    fault_mode: str
    onset: float | None

    def _validate(self) -> None:
        _check_label(self.SCHEMA, self.label)


@dataclass(frozen=True, slots=True)
class Health(Message):
    """Periodic health of one service instance: ``t_ns`` wall clock, ``state``, counters."""

    SCHEMA: ClassVar[str] = "hexfault/health/v1"
    KINDS: ClassVar[dict[str, str]] = {
        "service": "str", "instance": "str", "t_ns": "int", "state": "str",
        "counters": "counters",
    }

    service: str
    instance: str
    t_ns: int
    state: str
    counters: dict[str, int] = field(default_factory=dict)

    def _validate(self) -> None:
        if self.state not in HEALTH_STATES:
            raise _fail(self.SCHEMA, "state", f"must be one of {HEALTH_STATES}")


STATUS_STATES: tuple[str, ...] = ("ok", "suspect", "fault", "unknown-fault", "stale")
STATUS_LEVELS: dict[str, str] = {"ok": "OK", "suspect": "WARN", "fault": "ERROR",
                                 "unknown-fault": "ERROR", "stale": "STALE"}


@dataclass(frozen=True, slots=True)
class Status(Message):
    """The latched fault state of one robot (``hexfault/<robot>/status``), on every change
    (``change: true``) and once a second.

    ``state`` is ``ok``/``suspect``/``fault``/``unknown-fault``/``stale`` with the ROS 2
    diagnostics ``level`` OK/WARN/ERROR/ERROR/STALE. ``joint`` is the declared joint (``fault``)
    or the leading suspect (``suspect``), -1 for none; ``leg``/``segment`` follow it ("" for
    none) and ``joint_mask`` has bit ``joint`` set for a declared fault. Times are the robot's
    clock in s, -1.0 for none: ``t`` the latest decision, ``onset_t`` the estimated onset (when
    the evidence started), ``declared_t`` the declaration. ``confidence`` is the posterior of the
    state's hypothesis, ``p_healthy`` that of healthy, ``novelty`` the latest novelty score (1.0 =
    the calibrated healthy 99.9th percentile). The evidence of a declaration: ``top_joints`` /
    ``top_p`` (the three most likely joints), ``evidence_leg``, and the features furthest from
    the healthy reference: ``evidence_features`` (names), ``evidence_z`` (z-scores),
    ``evidence_phase`` (gait phase 0..1 of the peak deviation, -1.0 for a non-harmonic
    feature). ``t_pub_ns`` wall clock ns. No field is optional (Foxglove-friendly: one type
    per property).
    """

    SCHEMA: ClassVar[str] = "hexfault/status/v1"
    KINDS: ClassVar[dict[str, str]] = {
        "robot": "str", "seq": "int", "t": "float", "state": "str", "level": "str",
        "joint": "int", "leg": "str", "segment": "str", "joint_mask": "int",
        "onset_t": "float", "declared_t": "float", "confidence": "float",
        "p_healthy": "float", "latched": "bool", "acknowledged": "bool",
        "auto_clear_s": "float", "reason": "str", "change": "bool", "novelty": "float",
        "decisions": "int", "top_joints": "ints", "top_p": "floats", "evidence_leg": "str",
        "evidence_features": "strs", "evidence_z": "floats", "evidence_phase": "floats",
        "model": "str", "t_pub_ns": "int",
    }

    robot: str
    seq: int
    t: float
    state: str
    level: str
    joint: int
    leg: str
    segment: str
    joint_mask: int
    onset_t: float
    declared_t: float
    confidence: float
    p_healthy: float
    latched: bool
    acknowledged: bool
    auto_clear_s: float
    reason: str
    change: bool
    novelty: float
    decisions: int
    top_joints: list[int]
    top_p: list[float]
    evidence_leg: str
    evidence_features: list[str]
    evidence_z: list[float]
    evidence_phase: list[float]
    model: str
    t_pub_ns: int

    def _validate(self) -> None:
        s = self.SCHEMA
        if self.state not in STATUS_STATES:
            raise _fail(s, "state", f"must be one of {STATUS_STATES}, got {self.state!r}")
        if self.level != STATUS_LEVELS[self.state]:
            raise _fail(s, "level", f"must be {STATUS_LEVELS[self.state]!r} for state "
                        f"{self.state!r}, got {self.level!r}")
        if not -1 <= self.joint < N_JOINTS:
            raise _fail(s, "joint", f"must be in -1..17, got {self.joint}")
        if not 0 <= self.joint_mask < (1 << N_JOINTS):
            raise _fail(s, "joint_mask", "must be an 18-bit mask")
        _check_unit(s, "confidence", self.confidence)
        _check_unit(s, "p_healthy", self.p_healthy)
        if len(self.top_joints) != len(self.top_p):
            raise _fail(s, "top_p", "must have one probability per top joint")
        if not len(self.evidence_features) == len(self.evidence_z) == len(self.evidence_phase):
            raise _fail(s, "evidence_z", "evidence lists must have the same length")


SCHEMAS: dict[str, type[Message]] = {
    cls.SCHEMA: cls
    for cls in (Telemetry, Features, Escalation, Stage2Reply, Decision, Truth, Health, Status)
}
#: Older schema names still decoded (by the class that replaced them): old recordings.
LEGACY_SCHEMAS: dict[str, type[Message]] = {
    old: cls for cls in SCHEMAS.values() for old in cls.LEGACY
}


def schema_of_encoding(encoding: Any) -> str | None:
    """The schema part of a Zenoh encoding (``application/msgpack;<schema>``), or None."""
    text = str(encoding) if encoding is not None else ""
    mime, sep, schema = text.partition(";")
    return schema if sep and schema else None


def decode(payload: Any, schema: str | None = None) -> Message:
    """Decode any hexfault payload, choosing the class by ``schema`` or the map's own field."""
    d = unpack(payload)
    if not isinstance(d, dict):
        raise PayloadError(f"payload is not a map (got {type(d).__name__})")
    name = schema if schema is not None else d.get("schema")
    cls = (SCHEMAS.get(name) or LEGACY_SCHEMAS.get(name)) if isinstance(name, str) else None
    if cls is None:
        raise PayloadError(f"unknown schema {name!r}")
    return cls.from_dict(d)


def json_schema(schema: str) -> dict[str, Any]:
    """The packaged JSON Schema (a dict) for ``schema`` (``hexfault/<name>/v1``)."""
    if schema not in SCHEMAS:
        raise PayloadError(f"unknown schema {schema!r}")
    return json.loads(json_schema_bytes(schema))


def json_schema_bytes(schema: str) -> bytes:
    """The packaged JSON Schema file's bytes for ``schema``."""
    if schema not in SCHEMAS:
        raise PayloadError(f"unknown schema {schema!r}")
    _, name, version = schema.split("/")
    return resources.files("hexfault").joinpath("schemas", f"{name}-{version}.json").read_bytes()
