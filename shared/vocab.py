"""The joint and label vocabulary every part of hexfault speaks, in one place.

19 classes: :data:`HEALTHY` (``-1``) and ``0..17``, the joint whose motor is paused. Joint
``j`` is leg ``j // 3`` and segment ``j % 3``; legs are numbered left front, left middle, left
rear, then right front, right middle, right rear.
"""

from __future__ import annotations

HEALTHY = -1
"""The label of a healthy robot."""
N_JOINTS = 18
"""Joints of the hexapod: six legs of three."""
N_LEGS = 6
CLASSES: tuple[int, ...] = tuple(range(HEALTHY, N_JOINTS))
"""The 19 class labels: -1 healthy, 0..17 the paused joint."""
SEGMENTS: tuple[str, str, str] = ("coxa", "femur", "tibia")
"""Segment ``j % 3`` of joint ``j``, from the body outwards."""
LEGS: tuple[str, ...] = ("L1", "L2", "L3", "R1", "R2", "R3")
"""Short leg names, ``LEGS[j // 3]`` for joint ``j``."""
LEG_NAMES: tuple[str, ...] = ("L-front", "L-middle", "L-rear", "R-front", "R-middle", "R-rear")
"""Long leg names, in the same order as :data:`LEGS`."""


def class_name(label: int) -> str:
    """Human name of a class: ``healthy`` or e.g. ``J4 L2-femur``."""
    if label == HEALTHY:
        return "healthy"
    return f"J{label} {LEGS[label // 3]}-{SEGMENTS[label % 3]}"
