"""The paper's nine position features, PFRF's five physics features, and feature sets.

Paper features (Fang et al., Processes 2025, 13(9), 2762)
---------------------------------------------------------
The input is the robot body centre in the paper's frame: ``X`` and ``Z`` on the ground plane,
``Y`` up (metres), sampled at a fixed interval. Row ``k`` of the feature table uses positions
``k`` and ``k + 1``. With ``dX = X[k+1] - X[k]`` and ``dZ = Z[k+1] - Z[k]``::

    X, Y, Z      = the position of sample k (m)
    slop(x)      = dX                  (m per sample)
    slop(x/z)    = dX / dZ             (dimensionless)
    slop(1/z)    = 1 / slop(z) = -1/dZ (1/m)
    slop(1/x)    = -1 / dX             (1/m)
    slop(z/x)    = dZ / dX             (dimensionless)
    slop(z)      = -dZ                 (m per sample)

The "slopes" are per-sample differences, not per-second rates, exactly as in the published
log, so a model is tied to the sample interval it was trained at (the bundle records it).
The six slopes carry only two independent numbers (``dX``, ``dZ``); the paper's columns are
kept because they are the input the method is defined on.

Division by zero follows IEEE 754 and is not masked: ``1/0 -> +-inf``, ``0/0 -> nan`` (numpy,
with the warning silenced). Nothing is rounded here (the published log rounds ``slop(1/x)`` to
3 decimals; we do not). The dataset loader rejects non-finite values with row numbers, and the
live featurizer drops and counts such rows, so an exactly stationary step never reaches a model.

Physics features (PFRF, paper Table 1), ``eps = 1e-6``
------------------------------------------------------
======================== ============================================== ================
column                   formula                                        unit
======================== ============================================== ================
kinetic_energy_index     ``0.5 * (slop(x/z)^2 + slop(z/x)^2)``          dimensionless
torque_ratio             ``slop(1/x) / (slop(1/z) + eps)``              dimensionless
trajectory_curvature     ``slop(z/x) * Z / (X^2 + Y^2 + eps)``          1/m
motion_stability         ``exp(-|slop(x) - slop(z)|)``                  dimensionless
spatial_orientation      ``arctan2(Y, sqrt(X^2 + Z^2))``                rad
======================== ============================================== ================

The names are the paper's; the quantities are not physical energies or torques, just the
formulas above.

Online and offline
------------------
:func:`paper_rows` computes a whole trajectory; :class:`OnlinePaperFeaturizer` emits row
``k`` when sample ``k + 1`` arrives. Both call the same vectorised kernel, so their rows are
byte-identical (a test proves it).
"""

from __future__ import annotations

import numpy as np

from hexfault.errors import DataFormatError
from hexfault.features.extended import EXTENDED_COLUMNS

PAPER_COLUMNS: tuple[str, ...] = (
    "X",
    "Y",
    "Z",
    "slop(x)",
    "slop(x/z)",
    "slop(1/z)",
    "slop(1/x)",
    "slop(z/x)",
    "slop(z)",
)
"""The paper's nine feature columns, in the order of its CSV header (after ``Label``)."""

PHYSICS_COLUMNS: tuple[str, ...] = (
    "kinetic_energy_index",
    "torque_ratio",
    "trajectory_curvature",
    "motion_stability",
    "spatial_orientation_angle",
)
"""PFRF's five physics features (paper Table 1), computed by :func:`physics_features`."""

FEATURE_SETS: tuple[str, ...] = ("paper", "paper+physics", "extended")
"""Names accepted by :func:`feature_columns` and :func:`feature_matrix`."""

FEATURE_SCHEMA_VERSION: int = 2
"""Version of the feature definitions above; bump when a formula or column order changes
(model bundles record it and refuse a mismatch). 2: the ``extended`` window is one gait cycle
(was two)."""

PHYSICS_EPS: float = 1e-6
"""The paper's ``eps`` guarding the torque-ratio and curvature denominators."""

# Column indices into a paper row, named so the formulas below read like the paper.
_X, _Y, _Z, _SX, _SXZ, _S1Z, _S1X, _SZX, _SZ = range(9)


def _slope_block(pos0: np.ndarray, pos1: np.ndarray) -> np.ndarray:
    """The kernel shared by offline and online paths: ``(m, 3)``, ``(m, 3)`` -> ``(m, 9)``."""
    dx = pos1[:, 0] - pos0[:, 0]
    dz = pos1[:, 2] - pos0[:, 2]
    out = np.empty((pos0.shape[0], 9), dtype=np.float64)
    out[:, _X] = pos0[:, 0]
    out[:, _Y] = pos0[:, 1]
    out[:, _Z] = pos0[:, 2]
    # IEEE semantics on purpose (see module docstring): division by zero yields inf/nan.
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:, _SX] = dx
        out[:, _SXZ] = dx / dz
        out[:, _S1Z] = 1.0 / (-dz)
        out[:, _S1X] = -1.0 / dx
        out[:, _SZX] = dz / dx
        out[:, _SZ] = -dz
    return out


def _as_positions(positions: np.ndarray) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise DataFormatError(f"positions must have shape (n, 3) (X, Y, Z in m), got {pos.shape}")
    return pos


def paper_rows(positions: np.ndarray) -> np.ndarray:
    """Paper feature rows of a trajectory.

    Args:
        positions: ``(n, 3)`` body-centre positions ``(X, Y, Z)`` in the paper frame (m),
            sampled at a fixed interval.

    Returns:
        ``(n - 1, 9)`` float64 rows in :data:`PAPER_COLUMNS` order; row ``k`` uses positions
        ``k`` and ``k + 1``. An input with fewer than two samples gives ``(0, 9)``.
        Zero differences give ``+-inf``/``nan`` in the ratio columns (IEEE 754).
    """
    pos = _as_positions(positions)
    if pos.shape[0] < 2:
        return np.empty((0, 9), dtype=np.float64)
    return _slope_block(pos[:-1], pos[1:])


def physics_features(paper: np.ndarray) -> np.ndarray:
    """PFRF's five physics features (:data:`PHYSICS_COLUMNS`) from ``(n, 9)`` paper rows.

    Returns an ``(n, 5)`` float64 array; formulas and units are in the module docstring.
    """
    p = np.asarray(paper, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 9:
        raise DataFormatError(f"paper feature rows must have shape (n, 9), got {p.shape}")
    x, y, z = p[:, _X], p[:, _Y], p[:, _Z]
    out = np.empty((p.shape[0], 5), dtype=np.float64)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        out[:, 0] = 0.5 * (p[:, _SXZ] ** 2 + p[:, _SZX] ** 2)
        out[:, 1] = p[:, _S1X] / (p[:, _S1Z] + PHYSICS_EPS)
        out[:, 2] = p[:, _SZX] * z / (x**2 + y**2 + PHYSICS_EPS)
        out[:, 3] = np.exp(-np.abs(p[:, _SX] - p[:, _SZ]))
        out[:, 4] = np.arctan2(y, np.sqrt(x**2 + z**2))
    return out


def paper_plus_physics(paper: np.ndarray) -> np.ndarray:
    """``(n, 9)`` paper rows -> ``(n, 14)``: the rows followed by :func:`physics_features`."""
    p = np.asarray(paper, dtype=np.float64)
    return np.hstack([p, physics_features(p)])


class OnlinePaperFeaturizer:
    """Streaming version of :func:`paper_rows`: one position in, at most one row out.

    ``push(X, Y, Z)`` (m) returns row ``k`` (9 float64 values) when sample ``k + 1`` arrives,
    and ``None`` for the very first sample. The arithmetic is the same kernel as
    :func:`paper_rows`, so the rows are byte-identical to the offline ones. ``reset()`` forgets
    the previous sample (call it on a gap or a new run, so no row spans a boundary).
    """

    def __init__(self) -> None:
        self._prev: np.ndarray | None = None
        self.rows_emitted = 0

    def reset(self) -> None:
        """Forget the previous sample; the next push starts a new trajectory."""
        self._prev = None

    def push(self, X: float, Y: float, Z: float) -> np.ndarray | None:  # noqa: N803 - paper names
        """Add one sample (m); return the row that sample completes, or ``None``."""
        cur = np.array([[X, Y, Z]], dtype=np.float64)
        prev, self._prev = self._prev, cur
        if prev is None:
            return None
        self.rows_emitted += 1
        return _slope_block(prev, cur)[0]


def feature_columns(feature_set: str) -> list[str]:
    """Column names of a feature set (see :data:`FEATURE_SETS`).

    ``"paper"``: the nine paper columns. ``"paper+physics"``: those nine followed by the five
    :data:`PHYSICS_COLUMNS` (14). ``"extended"``:
    :data:`hexfault.features.extended.EXTENDED_COLUMNS` (95).
    """
    if feature_set == "paper":
        return list(PAPER_COLUMNS)
    if feature_set == "paper+physics":
        return list(PAPER_COLUMNS) + list(PHYSICS_COLUMNS)
    if feature_set == "extended":
        return list(EXTENDED_COLUMNS)
    raise DataFormatError(
        f"unknown feature set {feature_set!r}; choose one of {', '.join(FEATURE_SETS)}"
    )
