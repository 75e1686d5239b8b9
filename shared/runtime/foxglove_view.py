"""Foxglove well-known messages derived from hexfault payloads: the fault log and a 3D scene.

The recorder writes them into every recording and ``hexfault foxglove`` publishes them live,
both through :class:`FoxgloveView`, so a recording and the live view have the same channels
and schemas. Two topics, neither a Zenoh key (they exist only in MCAP files and on the
Foxglove WebSocket):

- :data:`LOG_TOPIC` ``hexfault/log``, schema ``foxglove.Log`` (protobuf, as published by
  foxglove-sdk): one entry per fault-state *change* of a robot, from the status topic
  ``hexfault/<robot>/status`` (issue #10, schema ``hexfault/status/v1``): level
  OK -> INFO, WARN -> WARNING, ERROR -> ERROR, STALE -> WARNING; ``message`` = the status'
  ``reason``; ``name`` = the status key. The 1 Hz repeats (``change`` false) are not logged.
- :data:`SCENE_TOPIC` ``hexfault/scene``, schema ``foxglove.SceneUpdate``: one entity per
  robot (id = the robot id, frame ``world``): the body box at the telemetry pose and six legs
  drawn from :mod:`hexfault.geometry` (one line list; a sphere marks each highlighted
  joint). The telemetry carries no joint angles, so the legs are drawn in the model's zero
  pose (coxa and femur outwards, tibia down). The joint named by the
  robot's latest status (``joint`` and every bit of ``joint_mask``) is drawn in the colour of
  its level; before any status arrived, the joint of the latest fault decision is drawn as
  suspected. Robots are placed :data:`ROBOT_SPACING_M` apart sideways (the simulators all
  start at the origin). A scene is emitted per robot at most every ``scene_period_s``.

The status map is decoded generically (a msgpack map, fields named in :data:`STATUS_FIELDS`),
so this needs no class of its own; a map that lacks a field or has a wrong type is refused
with :class:`~hexfault.errors.PayloadError` (the caller counts it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from foxglove.messages import (
    Color,
    CubePrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from hexfault import geometry
from hexfault.errors import PayloadError
from hexfault.runtime import keys
from hexfault.runtime.messages import Decision, Message, Telemetry
from hexfault.vocab import LEG_NAMES, N_JOINTS, SEGMENTS

LOG_TOPIC = "hexfault/log"
SCENE_TOPIC = "hexfault/scene"
SCENE_FRAME = "world"
PROTOBUF = "protobuf"
#: Topic name of the per-robot fault state, ``hexfault/<robot>/status`` (issue #10 adds it to
#: :mod:`hexfault.runtime.keys`; named here until then).
STATUS_TOPIC = "status"
STATUS_SCHEMA_PREFIX = "hexfault/status/"
#: Sideways distance between two robots in the scene, m.
ROBOT_SPACING_M = 1.0
#: The fields of the status map this module reads, and their types.
STATUS_FIELDS: dict[str, tuple[type, ...]] = {
    "robot": (str,), "state": (str,), "level": (str,), "joint": (int,), "joint_mask": (int,),
    "reason": (str,), "change": (bool,), "confidence": (int, float),
}
LOG_LEVELS: dict[str, LogLevel] = {
    "OK": LogLevel.Info, "WARN": LogLevel.Warning, "ERROR": LogLevel.Error,
    "STALE": LogLevel.Warning,
}

_GREY = Color(r=0.6, g=0.6, b=0.65, a=1.0)
_BODY = Color(r=0.2, g=0.4, b=0.8, a=0.9)
_LEVEL_COLORS: dict[str, Color] = {
    "OK": _GREY, "WARN": Color(r=1.0, g=0.65, b=0.0, a=1.0),
    "ERROR": Color(r=0.9, g=0.1, b=0.1, a=1.0), "STALE": Color(r=0.35, g=0.35, b=0.35, a=1.0),
}
_SUSPECT = _LEVEL_COLORS["WARN"]


@dataclass(frozen=True)
class Derived:
    """One Foxglove message to write or publish: topic, schema (name, encoding, bytes), data."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    data: bytes
    message: Any = None  # the foxglove-sdk object (for a typed channel)


def _schema_of(cls: Any) -> tuple[str, str, bytes]:
    s = cls.get_schema()
    return s.name, s.encoding, bytes(s.data)


def is_status_key(key: str) -> bool:
    """Whether ``key`` is a robot's fault-state key ``hexfault/<robot>/status``."""
    parsed = keys.parse_robot_key(key)
    return parsed is not None and parsed[1] == STATUS_TOPIC


def check_status(d: Any) -> dict[str, Any]:
    """``d`` if it is a status map with the fields this module reads, else PayloadError."""
    if not isinstance(d, dict):
        raise PayloadError(f"status payload is not a map (got {type(d).__name__})")
    schema = d.get("schema")
    if not (isinstance(schema, str) and schema.startswith(STATUS_SCHEMA_PREFIX)):
        raise PayloadError(f"expected a {STATUS_SCHEMA_PREFIX}* map, got schema {schema!r}")
    for name, types in STATUS_FIELDS.items():
        value = d.get(name)
        if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
            raise PayloadError(f"{schema}: field {name!r} missing or not "
                               f"{'/'.join(t.__name__ for t in types)}")
    if d["level"] not in LOG_LEVELS:
        raise PayloadError(f"{schema}: level {d['level']!r} is not one of {sorted(LOG_LEVELS)}")
    return d


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def status_log(key: str, status: dict[str, Any], log_time_ns: int) -> Log | None:
    """The ``foxglove.Log`` of one status map, or None for a repeat (``change`` false).

    Raises :class:`PayloadError` for a map :func:`check_status` refuses.
    """
    check_status(status)
    if not status["change"]:
        return None
    return Log(timestamp=_stamp(log_time_ns), level=LOG_LEVELS[status["level"]],
               message=status["reason"], name=key)


_Vec = tuple[float, float, float]
_Quat = tuple[float, float, float, float]  # x, y, z, w


def _quaternion_ned_to_world(roll: float, pitch: float, yaw: float) -> _Quat:
    """Body orientation in the world frame (x north, y west, z up) from NED roll/pitch/yaw.

    NED -> world flips y and z, so in world terms roll stays, pitch and yaw change sign.
    """
    r, p, y = roll / 2, -pitch / 2, -yaw / 2
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), \
        math.sin(y)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _pose(c: _Vec, q: _Quat) -> Pose:
    return Pose(position=Vector3(x=c[0], y=c[1], z=c[2]),
                orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


@dataclass
class _Robot:
    index: int
    telemetry: Telemetry | None = None
    decision: Decision | None = None
    status: dict[str, Any] | None = None
    last_scene_ns: int = -(1 << 62)


def joint_colors(decision: Decision | None, status: dict[str, Any] | None) -> dict[int, Color]:
    """The colour of every highlighted joint: from the status if any, else the decision."""
    if status is not None:
        color = _LEVEL_COLORS[status["level"]]
        if status["level"] == "OK":
            return {}
        joints = {j for j in range(N_JOINTS) if status["joint_mask"] >> j & 1}
        if 0 <= status["joint"] < N_JOINTS:
            joints.add(status["joint"])
        return dict.fromkeys(sorted(joints), color)
    if decision is not None and decision.joint is not None:
        return {decision.joint: _SUSPECT}
    return {}


def _caption(robot: str, decision: Decision | None, status: dict[str, Any] | None) -> str:
    if status is not None:
        j = status["joint"]
        where = f" joint {j} ({LEG_NAMES[j // 3]} {SEGMENTS[j % 3]})" if 0 <= j < N_JOINTS else ""
        return f"{robot}: {status['state']}{where}"
    if decision is None:
        return f"{robot}: no decision yet"
    if decision.joint is None:
        return f"{robot}: healthy ({decision.confidence:.2f})"
    return (f"{robot}: suspect joint {decision.joint} ({LEG_NAMES[decision.leg or 0]} "
            f"{decision.segment}) {decision.confidence:.2f}")


def scene_entity(robot: str, index: int, telemetry: Telemetry | None,
                 decision: Decision | None, status: dict[str, Any] | None,
                 t_ns: int) -> SceneEntity:
    """One robot's entity: body box, the 18 leg segments (one line list, segment ``j`` is
    points ``2j`` and ``2j + 1``), a sphere at each highlighted joint, a caption."""
    if telemetry is not None:
        px, py, pz = telemetry.x, -telemetry.y, -telemetry.z
        q = _quaternion_ned_to_world(telemetry.roll, telemetry.pitch, telemetry.yaw)
    else:
        px, py, pz = 0.0, 0.0, geometry.BODY_START_HEIGHT_M
        q = (0.0, 0.0, 0.0, 1.0)
    centre = (px, py + index * ROBOT_SPACING_M, pz)
    # Points are drawn in the body frame; every primitive carries the body pose.
    pose = _pose(centre, q)
    hx, hy, hz = geometry.BODY_HALF_SIZE_M
    colors = joint_colors(decision, status)
    # One line list for all 18 segments (a colour per point) keeps a scene about 1 KB; only
    # the highlighted joints get a sphere.
    points: list[Point3] = []
    point_colors: list[Color] = []
    spheres = []
    for leg in range(len(geometry.LEG_MOUNTS)):
        pts = geometry.leg_points(leg)
        for seg in range(3):
            j = 3 * leg + seg
            color = colors.get(j, _GREY)
            for p in (pts[seg], pts[seg + 1]):
                points.append(Point3(x=p[0], y=p[1], z=p[2]))
                point_colors.append(color)
            if j in colors:
                spheres.append(SpherePrimitive(
                    pose=_pose(_offset(centre, q, pts[seg]), q),
                    size=Vector3(x=0.035, y=0.035, z=0.035), color=color))
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=pose, thickness=0.012,
                           points=points, colors=point_colors)]
    text = TextPrimitive(pose=_pose(_offset(centre, q, (0.0, 0.0, 0.12)), q), billboard=True,
                         font_size=14.0,
                         scale_invariant=True, color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                         text=_caption(robot, decision, status))
    return SceneEntity(
        timestamp=_stamp(t_ns), frame_id=SCENE_FRAME, id=robot,
        cubes=[CubePrimitive(pose=pose, size=Vector3(x=2 * hx, y=2 * hy, z=2 * hz),
                             color=_BODY)],
        lines=lines, spheres=spheres, texts=[text])


def _offset(c: _Vec, q: _Quat, p: _Vec) -> _Vec:
    """Point ``c`` moved by the body-frame offset ``p`` rotated by ``q``."""
    # v' = v + w t + u x t with t = 2 (u x v), u = (x, y, z) of the unit quaternion.
    ux, uy, uz, w = q
    vx, vy, vz = p
    tx, ty, tz = 2 * (uy * vz - uz * vy), 2 * (uz * vx - ux * vz), 2 * (ux * vy - uy * vx)
    rx = vx + w * tx + (uy * tz - uz * ty)
    ry = vy + w * ty + (uz * tx - ux * tz)
    rz = vz + w * tz + (ux * ty - uy * tx)
    return c[0] + rx, c[1] + ry, c[2] + rz


@dataclass
class FoxgloveView:
    """Turns hexfault samples into :class:`Derived` Foxglove messages (not thread-safe).

    Args:
        robots: robots to draw, in scene order (None: every robot, in order of appearance).
        scene_period_s: at most one scene per robot per this many seconds (log time; a
            status always redraws at once).
    """

    robots: list[str] | None = None
    scene_period_s: float = 0.2
    bad_status: int = 0
    _robots: dict[str, _Robot] = field(default_factory=dict)

    LOG_SCHEMA = _schema_of(Log)
    SCENE_SCHEMA = _schema_of(SceneUpdate)

    def _robot(self, robot: str) -> _Robot | None:
        r = self._robots.get(robot)
        if r is None:
            if self.robots is not None:
                if robot not in self.robots:
                    return None
                index = self.robots.index(robot)
            else:
                index = len(self._robots)
            r = self._robots[robot] = _Robot(index)
        return r

    def feed(self, key: str, decoded: Message | dict[str, Any] | None,
             log_time_ns: int) -> list[Derived]:
        """The Foxglove messages due after one sample on ``key``.

        ``decoded`` is the sample's hexfault message (telemetry, decision...) or, for a status
        key, its decoded msgpack map; anything else is ignored. A bad status map is counted in
        :attr:`bad_status` and yields nothing.
        """
        out: list[Derived] = []
        parsed = keys.parse_robot_key(key)
        if parsed is None:
            return out
        robot_id, topic = parsed
        r = self._robot(robot_id)
        if r is None:
            return out
        if topic == STATUS_TOPIC:
            try:
                entry = status_log(key, decoded, log_time_ns)  # type: ignore[arg-type]
            except PayloadError:
                self.bad_status += 1
                return out
            r.status = decoded  # type: ignore[assignment]
            if entry is not None:
                out.append(Derived(LOG_TOPIC, *self.LOG_SCHEMA, entry.encode(), entry))
        elif isinstance(decoded, Telemetry):
            r.telemetry = decoded
        elif isinstance(decoded, Decision):
            r.decision = decoded
        else:
            return out
        if log_time_ns - r.last_scene_ns >= self.scene_period_s * 1e9 or topic == STATUS_TOPIC:
            r.last_scene_ns = log_time_ns
            update = SceneUpdate(entities=[scene_entity(
                robot_id, r.index, r.telemetry, r.decision, r.status, log_time_ns)])
            out.append(Derived(SCENE_TOPIC, *self.SCENE_SCHEMA, update.encode(), update))
        return out
