"""A fast, seeded, *synthetic* stand-in for hexapod body-centre logs in the paper's format.

This is NOT a physics simulation (the MuJoCo simulator is ``hexfault.simulator``). It draws
kinematic body-centre trajectories of a tripod-gait walker in the paper frame (``X`` forward-ish
and ``Z`` on the ground, ``Y`` up; m) so tests and ``hexfault demo`` have data with the right
shape and difficulty knobs. Each paused joint ``j`` (leg ``j // 3``, segment ``j % 3``) leaves
a signature that depends on its leg's side and row and on the segment:

- forward speed drops (coxa most: it gives propulsion; tibia least),
- the heading drifts toward the paused leg's side (more for front and rear legs),
- the body sags (femur most) and leans sideways toward that side,
- the step-frequency bob and the lateral sway change amplitude.

Every signature term is jittered per run (10 % relative), gait frequency, speed, heading and
phase vary per run, and the position carries Gaussian sensor noise, so single rows overlap
between classes. The nine paper columns are computed by :func:`hexfault.features.paper.paper_rows`
per run (no row spans two runs), plus ``run``, ``t`` (s) and ``fault_mode`` columns.
"""

from __future__ import annotations

import numpy as np

from hexfault.errors import ConfigError
from hexfault.features.paper import paper_rows
from hexfault.method.dataset import Dataset
from hexfault.vocab import CLASSES

NOMINAL_SPEED = 0.08
"""Healthy forward speed, m/s."""
NOMINAL_GAIT_HZ = 1.0
"""Healthy tripod-gait stride frequency, Hz."""
BODY_HEIGHT = 0.12
"""Healthy body-centre height above ground, m."""
SENSOR_NOISE = 0.0002
"""Standard deviation of the position noise, m."""

_SPEED_LOSS = (0.30, 0.20, 0.12)  # by segment: coxa, femur, tibia
_YAW_RATE = (0.10, 0.06, 0.03)  # rad/s by segment, before the row factor
_ROW_YAW = (1.0, 0.6, 1.4)  # front, middle, rear legs
_SAG = (0.002, 0.008, 0.005)  # m by segment
_ROW_SAG = (1.0, 1.2, 0.8)
_LEAN = (0.002, 0.004, 0.003)  # m sideways toward the paused leg, by segment
_BOB = (1.6, 1.3, 1.1)  # bob amplitude factor by row
_SWAY = (1.5, 1.2, 1.3)  # sway amplitude factor by segment


def _signature(label: int) -> dict[str, float]:
    """Nominal effect of pausing joint ``label`` (healthy for -1)."""
    if label < 0:
        return {"speed": 1.0, "yaw": 0.0, "sag": 0.0, "lean": 0.0, "bob": 1.0, "sway": 1.0}
    leg, seg = divmod(label, 3)
    side = -1.0 if leg < 3 else 1.0  # legs 0-2 left, 3-5 right
    row = leg % 3
    return {
        "speed": 1.0 - _SPEED_LOSS[seg],
        "yaw": side * _YAW_RATE[seg] * _ROW_YAW[row],
        "sag": _SAG[seg] * _ROW_SAG[row],
        "lean": side * _LEAN[seg],
        "bob": _BOB[row],
        "sway": _SWAY[seg],
    }


def trajectory(
    label: int, n_samples: int, sample_interval_s: float, rng: np.random.Generator
) -> np.ndarray:
    """One run's ``(n_samples, 3)`` body-centre positions ``(X, Y, Z)`` in m."""
    sig = _signature(label)
    jitter = {k: v * (1.0 + 0.1 * rng.standard_normal()) for k, v in sig.items()}
    t = np.arange(n_samples) * sample_interval_s
    f = NOMINAL_GAIT_HZ * (1.0 + 0.05 * rng.standard_normal())
    v0 = NOMINAL_SPEED * (1.0 + 0.05 * rng.standard_normal()) * jitter["speed"]
    phase = rng.uniform(0, 2 * np.pi)
    heading0 = 0.05 * rng.standard_normal()
    heading = heading0 + jitter["yaw"] * t
    # Speed surges twice per stride (each tripod's push-off).
    speed = v0 * (1.0 + 0.3 * np.sin(2 * np.pi * 2 * f * t + phase))
    step = speed[:-1] * sample_interval_s
    fwd_x = np.concatenate([[0.0], np.cumsum(step * np.cos(heading[:-1]))])
    fwd_z = np.concatenate([[0.0], np.cumsum(step * np.sin(heading[:-1]))])
    sway = 0.004 * jitter["sway"] * np.sin(2 * np.pi * f * t + phase) + jitter["lean"]
    x = fwd_x - sway * np.sin(heading)
    z = fwd_z + sway * np.cos(heading)
    y = (
        BODY_HEIGHT
        - jitter["sag"]
        + 0.003 * jitter["bob"] * np.cos(2 * np.pi * 2 * f * t + phase)
    )
    pos = np.stack([x, y, z], axis=1)
    return pos + SENSOR_NOISE * rng.standard_normal(pos.shape)


def generate(
    runs_per_class: int = 4,
    duration_s: float = 10.0,
    sample_interval_s: float = 0.05,
    seed: int = 0,
) -> Dataset:
    """A synthetic dataset: ``runs_per_class`` runs of each of the 19 classes.

    Args:
        runs_per_class: runs per class (>= 1).
        duration_s: length of each run, s (>= 2 sample intervals).
        sample_interval_s: fixed sample interval, s.
        seed: the only source of randomness: same seed -> identical dataset.

    Returns:
        A :class:`~hexfault.method.dataset.Dataset` with ``run`` (int), ``t`` (s) and ``fault_mode``
        (``healthy`` / ``paused``); ``sha256`` is empty (nothing was read from a file).
    """
    if runs_per_class < 1:
        raise ConfigError("runs_per_class must be >= 1")
    if not sample_interval_s > 0 or not duration_s >= 2 * sample_interval_s:
        raise ConfigError("need sample_interval_s > 0 and duration_s >= 2 sample intervals")
    n_samples = int(round(duration_s / sample_interval_s)) + 1
    rng = np.random.default_rng(seed)
    labels, blocks, runs, times = [], [], [], []
    run_id = 0
    for label in CLASSES:
        for _ in range(runs_per_class):
            pos = trajectory(label, n_samples, sample_interval_s, rng)
            rows = paper_rows(pos)
            blocks.append(rows)
            labels.append(np.full(rows.shape[0], label, dtype=np.int64))
            runs.append(np.full(rows.shape[0], run_id, dtype=np.int64))
            times.append(np.arange(rows.shape[0]) * sample_interval_s)
            run_id += 1
    lab = np.concatenate(labels)
    return Dataset(
        labels=lab,
        paper=np.vstack(blocks),
        run=np.concatenate(runs),
        t=np.concatenate(times),
        extra={"fault_mode": np.where(lab < 0, "healthy", "paused").astype(str)},
        source=f"synthetic(runs_per_class={runs_per_class}, duration_s={duration_s}, "
        f"sample_interval_s={sample_interval_s}, seed={seed})",
    )
