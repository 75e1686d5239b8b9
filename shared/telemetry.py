"""The robot telemetry sample every part of hexfault agrees on.

Frames
------
MAVLink reports body position in a local NED frame (x north, y east, z down; metres) and
attitude as roll/pitch/yaw (rad). The paper's frame has ``Y`` up and ``X``/``Z`` on the ground.
hexfault maps NED to the paper frame as::

    X = x_north      Y = -z_down      Z = y_east

which is right-handed (X × Y = Z). See :func:`ned_to_paper`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """One full-rate telemetry sample of one robot.

    Attributes:
        robot: robot id (``[A-Za-z0-9_-]+``).
        t: source timestamp, s (simulation time or robot clock).
        seq: per-robot sequence number, increasing by 1.
        x, y, z: body-centre position in local NED, m.
        vx, vy, vz: body-centre velocity in local NED, m/s.
        roll, pitch, yaw: attitude, rad.
        rollspeed, pitchspeed, yawspeed: body angular rates, rad/s.
        gait_phase: phase of the gait cycle in [0, 1), or NaN when unknown.
    """

    robot: str
    t: float
    seq: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    gait_phase: float = float("nan")


def ned_to_paper(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Map a NED position (m) to the paper's (X, Y, Z) with Y up (m)."""
    return x, -z, y

