"""The simulated hexapod's geometry, for drawing it (the Foxglove 3D scene).

A copy of the few numbers of ``services/simulator/hexapod.xml`` a viewer needs, so a viewer
does not load MuJoCo or import the simulator; ``tests/test_geometry.py`` checks every value
against the XML. Frame: body x forward, y left, z up (metres, radians). Leg ``k`` is mounted at
``LEG_MOUNTS[k]`` = (x, y, yaw of the leg's outward axis); its coxa turns about z, femur and
tibia about the leg's y axis (a positive angle turns the tip downwards); at zero angles the
coxa and femur point outwards and the tibia straight down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Half extents of the body box, m (x, y, z).
BODY_HALF_SIZE_M: tuple[float, float, float] = (0.12, 0.10, 0.02)
#: Height of the body centre above the ground at the start, m.
BODY_START_HEIGHT_M = 0.12
#: (x, y, yaw) of each leg's mount in the body frame: m, m, rad; leg order of hexfault.vocab.
LEG_MOUNTS: tuple[tuple[float, float, float], ...] = (
    (0.11, 0.09, 0.7854), (0.0, 0.10, 1.5708), (-0.11, 0.09, 2.3562),
    (0.11, -0.09, -0.7854), (0.0, -0.10, -1.5708), (-0.11, -0.09, -2.3562),
)
COXA_M = 0.045
FEMUR_M = 0.08
TIBIA_M = 0.10
FOOT_RADIUS_M = 0.01


def leg_points(leg: int, angles: Sequence[float] = (0.0, 0.0, 0.0)
               ) -> list[tuple[float, float, float]]:
    """The four points of leg ``leg`` in the body frame, m: mount (coxa joint), femur joint,
    tibia joint, foot; ``angles`` are the coxa, femur and tibia angles, rad."""
    x0, y0, yaw0 = LEG_MOUNTS[leg]
    q0, q1, q2 = angles
    yaw = yaw0 + q0
    c, s = math.cos(yaw), math.sin(yaw)

    def out(r: float) -> tuple[float, float]:
        return x0 + c * r, y0 + s * r

    # In the leg's vertical plane: r outwards from the mount, z up.
    r1, z1 = COXA_M, 0.0
    r2, z2 = r1 + FEMUR_M * math.cos(q1), z1 - FEMUR_M * math.sin(q1)
    # The tibia hangs down at zero angle; femur and tibia pitch add up.
    r3, z3 = r2 - TIBIA_M * math.sin(q1 + q2), z2 - TIBIA_M * math.cos(q1 + q2)
    pts = [(x0, y0, 0.0)]
    for r, z in ((r1, z1), (r2, z2), (r3, z3)):
        x, y = out(r)
        pts.append((x, y, z))
    return pts
