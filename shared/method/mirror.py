"""Left-right mirror augmentation: every training walk also seen as its mirror image.

The hexapod is left-right symmetric (``hexapod.xml``: leg ``k`` and leg ``k + 3`` are mounted
at mirrored points, and the gait drives them with mirrored waves). So the mirror image of a
walk in the robot's own sagittal plane is another walk the robot can make. In it the left legs
do what the right legs did, so a fault of joint ``j`` becomes a fault of the same segment of
the mirrored leg: joint ``(j + 9) mod 18``. In the leg order of :mod:`hexfault.vocab`, leg
``k`` (L1 L2 L3) mirrors leg ``k + 3`` (R1 R2 R3).

In telemetry (NED position and velocity, roll/pitch/yaw, body rates) the mirror in the
north-down plane changes the sign of ``y``, ``vy``, ``roll``, ``yaw``, ``rollspeed`` and
``yawspeed``. It also moves the gait phase half a cycle: the phase is tripod A's (legs 0, 2,
4), and the mirror swaps the tripods.

For the ``extended`` features this is one sign per column (:func:`mirror_signs`):

* a signal that is odd under the mirror (``roll``, ``vright``, ``rollspeed``, ``yawspeed``)
  changes the sign of its mean; an even one (``pitch``, ``height``, ``vfwd``, ``vdown``,
  ``pitchspeed``) keeps it;
* a standard deviation keeps its sign;
* the ``k``-th harmonic against the gait phase takes the signal's sign times ``(-1)^k``,
  because the half-cycle phase shift multiplies ``cos(2 pi k phi)`` and ``sin(2 pi k phi)``
  by ``(-1)^k``;
* of the whole-window columns, ``yaw_rate``, ``ground_speed_right`` and ``crab_angle`` change
  sign.

Two tests check this against real parts. The sign map applied to a simulated run's features
equals the featurizer run on the mirrored telemetry. And in MuJoCo a mirrored run
configuration gives the mirrored telemetry: flat ground, no noise, the fault on the mirrored
joint, to the float32 telemetry's precision.

Why it earns its place: fault runs are the expensive data. The mirror doubles them at no
cost, and every joint's class then also learns from its mirror joint's walks. Measured:
``benchmarks/results/measurements.md#mirror``.

Only the ``extended`` features are mirrored. The paper's nine columns are absolute positions
and slopes: a mirrored position is another place, not another walk, so the trainer refuses
the mirror there, as it refuses the fault transplant.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hexfault.errors import ConfigError
from hexfault.features.extended import BLOCK_FIELDS, SIGNALS, WINDOW_COLUMNS
from hexfault.vocab import HEALTHY, N_JOINTS, N_LEGS

JOINTS_PER_LEG = N_JOINTS // N_LEGS

ODD_SIGNALS: frozenset[str] = frozenset({"roll", "vright", "rollspeed", "yawspeed"})
"""Signals of the extended features whose sign the mirror changes (the others keep it)."""
ODD_WINDOW_COLUMNS: frozenset[str] = frozenset({"yaw_rate", "ground_speed_right",
                                                "crab_angle"})
"""Whole-window extended columns whose sign the mirror changes."""
ODD_TELEMETRY_FIELDS: tuple[str, ...] = ("y", "vy", "roll", "yaw", "rollspeed", "yawspeed")
"""Telemetry fields (:data:`hexfault.features.extended.BLOCK_FIELDS`) whose sign it changes."""
PHASE_SHIFT_CYCLES = 0.5
"""The mirror's shift of the gait phase, cycles (it swaps the two tripods)."""

if not (ODD_SIGNALS <= set(SIGNALS)
        and ODD_WINDOW_COLUMNS <= set(WINDOW_COLUMNS)):  # pragma: no cover - a renamed signal
    raise ImportError("hexfault.method.mirror names signals the extended features do not have")


def _mirrored_joints(joints: np.ndarray) -> np.ndarray:
    """The same segment of the mirrored leg, for joints 0..17 (already checked)."""
    leg, segment = np.divmod(joints, JOINTS_PER_LEG)
    return ((leg + N_LEGS // 2) % N_LEGS) * JOINTS_PER_LEG + segment


def mirror_joint(joint: int) -> int:
    """The joint that plays ``joint``'s part in the mirrored walk: the same segment of the
    mirrored leg, ``(joint + 9) mod 18``."""
    if not 0 <= joint < N_JOINTS:
        raise ConfigError(f"joint must be 0..{N_JOINTS - 1}, got {joint}")
    return int(_mirrored_joints(np.asarray(joint)))


def mirror_labels(labels: np.ndarray) -> np.ndarray:
    """Class labels of the mirrored rows: healthy stays healthy, joint ``j`` becomes
    :func:`mirror_joint` ``(j)``.

    Raises:
        ConfigError: a label outside -1..17.
    """
    y = np.asarray(labels)
    bad = (y < HEALTHY) | (y >= N_JOINTS)
    if bad.any():
        raise ConfigError(f"cannot mirror label {y[bad][0]}: labels must be -1..{N_JOINTS - 1}")
    out = y.copy()
    fault = y != HEALTHY
    out[fault] = _mirrored_joints(y[fault])
    return out


def mirror_telemetry(block: np.ndarray) -> np.ndarray:
    """The mirror image of a telemetry block (``(m, 14)``, :data:`BLOCK_FIELDS` order): a new
    array, the odd fields negated and the gait phase moved half a cycle (kept in [0, 1))."""
    b = np.asarray(block, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != len(BLOCK_FIELDS):
        raise ConfigError(f"telemetry block must have shape (m, {len(BLOCK_FIELDS)}), "
                          f"got {b.shape}")
    out = b.copy()
    for name in ODD_TELEMETRY_FIELDS:
        i = BLOCK_FIELDS.index(name)
        out[:, i] = -out[:, i]
    i = BLOCK_FIELDS.index("gait_phase")
    out[:, i] = np.mod(out[:, i] + PHASE_SHIFT_CYCLES, 1.0)
    return out


def _column_sign(name: str) -> float:
    if name in WINDOW_COLUMNS:
        return -1.0 if name in ODD_WINDOW_COLUMNS else 1.0
    signal, _, stat = name.rpartition("_")
    if signal not in SIGNALS:
        raise ConfigError(f"cannot mirror column {name!r}: not an extended feature column")
    sign = -1.0 if signal in ODD_SIGNALS else 1.0
    if stat == "mean":
        return sign
    if stat == "std":
        return 1.0
    if len(stat) >= 3 and stat[0] == "h" and stat[-1] in "cs" and stat[1:-1].isdigit():
        return sign * (-1.0) ** int(stat[1:-1])
    raise ConfigError(f"cannot mirror column {name!r}: unknown statistic {stat!r}")


def mirror_signs(columns: Sequence[str]) -> np.ndarray:
    """Per-column sign (+1 or -1) that maps an ``extended`` feature row to its mirror image.

    Raises:
        ConfigError: a column that is not an extended feature column.
    """
    return np.array([_column_sign(c) for c in columns], dtype=np.float64)


def mirror_rows(x: np.ndarray, labels: np.ndarray,
                columns: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """The mirror images ``(x_mirrored, labels_mirrored)`` of feature rows ``x`` (``(n, d)``,
    columns ``columns`` of the extended set) and their labels (to append to the data)."""
    x = np.asarray(x, dtype=np.float64)
    labels = np.asarray(labels)
    if x.ndim != 2 or x.shape[1] != len(columns):
        raise ConfigError(f"rows must have shape (n, {len(columns)}), got {x.shape}")
    if labels.shape != (x.shape[0],):
        raise ConfigError(f"{x.shape[0]} rows need {x.shape[0]} labels, got shape {labels.shape}")
    return x * mirror_signs(columns), mirror_labels(labels)
