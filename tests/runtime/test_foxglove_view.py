"""Status maps -> foxglove.Log, telemetry/decision/status -> foxglove.SceneUpdate (hand-made
status maps: the status class of issue #10 is not needed to read them)."""

from __future__ import annotations

import pytest
from support import decode_protobuf

from hexfault.errors import PayloadError
from hexfault.runtime import foxglove_view as fv
from hexfault.runtime import messages


def _status(**changes) -> dict:
    d = {"schema": "hexfault/status/v1", "robot": "r1", "seq": 4, "t": 12.5,
         "state": "fault", "level": "ERROR", "joint": 3, "leg": "L-middle",
         "segment": "coxa", "joint_mask": 1 << 3, "confidence": 0.93,
         "reason": "joint 3 (L-middle coxa) faulty for 1.0 s", "change": True}
    d.update(changes)
    return d


def _decode(d: fv.Derived) -> dict:
    return decode_protobuf(d.schema_name, d.schema_data, d.data)


def _log(entry) -> dict:
    name, _enc, data = fv.FoxgloveView.LOG_SCHEMA
    return decode_protobuf(name, data, entry.encode())


@pytest.mark.parametrize("level, expected", [("OK", "INFO"), ("WARN", "WARNING"),
                                             ("ERROR", "ERROR"), ("STALE", "WARNING")])
def test_status_change_becomes_a_log_entry(level, expected):
    log = _log(fv.status_log("hexfault/r1/status", _status(level=level), 1_500_000_000_123))
    assert log["level"] == expected
    assert log["message"] == "joint 3 (L-middle coxa) faulty for 1.0 s"
    assert log["name"] == "hexfault/r1/status"
    assert log["timestamp"] == "1970-01-01T00:25:00.000000123Z"


def test_status_repeat_is_not_logged_and_bad_maps_are_refused():
    assert fv.status_log("hexfault/r1/status", _status(change=False), 0) is None
    for bad in [[1, 2], _status(schema="hexfault/decision/v2"), _status(level="LOUD"),
                _status(change=1), _status(joint="3"), {k: v for k, v in _status().items()
                                                        if k != "reason"}]:
        with pytest.raises(PayloadError):
            fv.status_log("hexfault/r1/status", bad, 0)


def _decision(label: int) -> messages.Decision:
    return messages.decision_for(label, robot="r1", t=1.0, seq=1, confidence=0.8, stage=1,
                                 theta=0.6, model="m", t_ingest_ns=0)


def _entity(d: fv.Derived) -> dict:
    (ent,) = _decode(d)["entities"]
    return ent


def _colored(entity: dict) -> set[int]:
    """Joints drawn in a colour other than the default grey (segment j = points 2j, 2j+1)."""
    grey = (0.6, 0.6, 0.65)
    (line,) = entity["lines"]
    colored = {k // 2 for k, c in enumerate(line["colors"])
               if tuple(round(c[x], 2) for x in "rgb") != grey}
    assert len(entity["spheres"]) == len(colored)  # a sphere marks each highlighted joint
    return colored


def test_view_emits_scene_and_log_and_colours_the_named_joint():
    view = fv.FoxgloveView(scene_period_s=0.1)
    assert fv.FoxgloveView().scene_period_s == 0.2
    tel = messages.Telemetry(robot="r1", t=0.0, seq=0, x=1.0, y=2.0, z=-0.12, vx=0, vy=0, vz=0,
                             roll=0, pitch=0, yaw=0.5, rollspeed=0, pitchspeed=0, yawspeed=0,
                             t_ingest_ns=0)
    out = view.feed("hexfault/r1/telemetry", tel, 1_000_000_000)
    assert [d.topic for d in out] == [fv.SCENE_TOPIC]
    assert out[0].schema_name == "foxglove.SceneUpdate" and out[0].schema_encoding == "protobuf"
    ent = _entity(out[0])
    assert ent["id"] == "r1" and ent["frame_id"] == "world"
    assert len(ent["lines"][0]["points"]) == 36 and len(ent["cubes"]) == 1
    body = ent["cubes"][0]["pose"]["position"]
    assert (body["x"], body["y"], body["z"]) == pytest.approx((1.0, -2.0, 0.12))  # NED -> world
    assert _colored(ent) == set()
    # Within the scene period: no new scene. After it, a fault decision colours its joint.
    assert view.feed("hexfault/r1/fault", _decision(7), 1_050_000_000) == []
    (scene,) = view.feed("hexfault/r1/fault", _decision(7), 1_200_000_000)
    assert _colored(_entity(scene)) == {7}
    # A status overrides the decision: its joint and mask, and a log entry for the change.
    out = view.feed("hexfault/r1/status", _status(joint=3, joint_mask=(1 << 3) | (1 << 4)),
                    1_250_000_000)
    assert [d.topic for d in out] == [fv.LOG_TOPIC, fv.SCENE_TOPIC]
    assert out[0].schema_name == "foxglove.Log" and _decode(out[0])["level"] == "ERROR"
    assert _colored(_entity(out[1])) == {3, 4}
    assert "fault joint 3" in _entity(out[1])["texts"][0]["text"]
    # A repeat draws the scene but logs nothing; a bad status is counted, not raised.
    assert [d.topic for d in view.feed("hexfault/r1/status", _status(change=False),
                                       1_260_000_000)] == [fv.SCENE_TOPIC]
    assert view.feed("hexfault/r1/status", {"schema": "hexfault/status/v1"}, 1) == []
    assert view.bad_status == 1
    # A second robot is drawn beside the first; a robot not asked for is not drawn.
    (s2,) = view.feed("hexfault/r2/fault", _decision(-1), 2_000_000_000)
    assert _entity(s2)["cubes"][0]["pose"]["position"]["y"] == pytest.approx(fv.ROBOT_SPACING_M)
    only = fv.FoxgloveView(robots=["r2"])
    assert only.feed("hexfault/r1/fault", _decision(1), 0) == []
    assert only.feed("hexfault/health/stage1/r1", None, 0) == []


def test_pose_conversion_ned_to_world():
    import math

    # Heading east in NED (yaw +90 deg) is facing -y in the world frame (x north, y west).
    q = fv._quaternion_ned_to_world(0.0, 0.0, math.pi / 2)
    assert fv._offset((0.0, 0.0, 0.0), q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0))
    # Nose up in NED (pitch +) raises the body's front in the world frame.
    q = fv._quaternion_ned_to_world(0.0, 0.3, 0.0)
    assert fv._offset((0.0, 0.0, 0.0), q, (1.0, 0.0, 0.0))[2] > 0.25
