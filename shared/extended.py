"""The ``extended`` feature set: features that survive a new run (start point and heading).

The paper's features are absolute positions and heading-dependent slopes, so a model trained on
them recognises runs it has seen. The extended set uses only quantities that do not change when
the same walk starts somewhere else or faces another way:

* attitude: roll and pitch (rad), body rates (rad/s);
* body-frame velocity: forward ``vfwd``, rightward ``vright`` and downward ``vdown`` (m/s);
* height ``h = -z_down`` (m) relative to the local origin;
* gait-phase-locked statistics over a window of **whole gait cycles**: for each signal its mean,
  standard deviation, and the first :data:`N_HARMONICS` harmonics against the gait phase
  ``phi`` (``2 * mean((s - mean) * cos(2 pi k phi))`` and the same with ``sin``, k = 1..4).
  A tripod gait excites mainly the even harmonics (two stance phases per cycle); a faulty leg
  breaks the symmetry between the tripods and shows up in the odd ones, with a phase that
  depends on which leg it is;
* whole-window quantities: yaw rate from the heading change (rad/s), travelled distance per
  second along and across the mean heading (m/s), crab angle (rad), and the gait frequency the
  phase advanced at (Hz).

Body-frame velocity: ``vfwd = cos(yaw) vn + sin(yaw) ve`` (forward), ``vright = -sin(yaw) vn +
cos(yaw) ve`` (to the right), with NED ``vn, ve`` and yaw clockwise from north.

The window is the last ``window_cycles`` whole cycles of the gait phase ending at the newest
sample: every sample whose phase lies less than ``window_cycles`` cycles behind the newest one
(phase differences between consecutive samples are wrapped into [-0.5, 0.5)). Whole cycles make
the harmonics unbiased whatever the gait frequency is.

Input is a telemetry block: a C-contiguous ``(m, len(BLOCK_FIELDS))`` float64 array, one row per
sample, oldest first (see :data:`BLOCK_FIELDS`). :func:`hexfault.featurize.StreamingFeaturizer`
and :func:`hexfault.featurize.offline_rows` both build such blocks and call
:func:`extended_features`, which is why live and training features are identical.
"""

from __future__ import annotations

import numpy as np

BLOCK_FIELDS: tuple[str, ...] = (
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "roll",
    "pitch",
    "yaw",
    "rollspeed",
    "pitchspeed",
    "yawspeed",
    "gait_phase",
)
"""Columns of a telemetry block (units of :class:`hexfault.telemetry.TelemetrySample`)."""

_F = {name: i for i, name in enumerate(BLOCK_FIELDS)}

SIGNALS: tuple[str, ...] = (
    "roll",
    "pitch",
    "height",
    "vfwd",
    "vright",
    "vdown",
    "rollspeed",
    "pitchspeed",
    "yawspeed",
)
"""Signals whose phase-locked statistics are features (rad, m, m/s, rad/s)."""

N_HARMONICS = 4
"""Harmonics of the gait frequency per signal (cosine and sine coefficient each)."""

_STATS: tuple[str, ...] = ("mean", "std") + tuple(
    f"h{k}{cs}" for k in range(1, N_HARMONICS + 1) for cs in ("c", "s")
)

WINDOW_COLUMNS: tuple[str, ...] = (
    "yaw_rate",
    "ground_speed_fwd",
    "ground_speed_right",
    "crab_angle",
    "gait_freq",
)

EXTENDED_COLUMNS: tuple[str, ...] = (
    tuple(f"{sig}_{stat}" for sig in SIGNALS for stat in _STATS) + WINDOW_COLUMNS
)
"""Column names of the extended feature set, in model-input order."""

DEFAULT_WINDOW_CYCLES = 2
"""Whole gait cycles per extended window by default."""


def window_start(phase: np.ndarray, window_cycles: int) -> int | None:
    """Index of the newest sample at least ``window_cycles`` cycles behind the last one (the
    window is every sample after it), or ``None`` when ``phase`` does not cover that many
    cycles (or has NaN inside them).

    Only the trailing samples are looked at, so a longer history gives the same answer.
    """
    n = phase.size
    if n < 2:
        return None
    d = np.diff(phase)
    d = d - np.floor(d + 0.5)  # wrap into [-0.5, 0.5)
    back = np.cumsum(d[::-1])  # back[k] = phase advance from sample n-2-k to the last sample
    if not np.all(np.isfinite(back)):
        # NaN phases: only fail if one lies inside the window we would use.
        bad = np.nonzero(~np.isfinite(back))[0][0]
        back = back[:bad]
    inside = np.nonzero(back >= window_cycles)[0]
    if inside.size == 0:
        return None
    # back[k] >= window_cycles first at k: sample n-2-k is the newest one a whole window (or
    # more) behind; the window is everything after it.
    return n - 2 - int(inside[0])


def extended_features(
    block: np.ndarray, window_cycles: int = DEFAULT_WINDOW_CYCLES
) -> np.ndarray | None:
    """Extended features of the window ending at the last row of ``block``.

    Args:
        block: ``(m, len(BLOCK_FIELDS))`` float64 telemetry, oldest first.
        window_cycles: whole gait cycles in the window.

    Returns:
        ``len(EXTENDED_COLUMNS)`` float64 values, or ``None`` when the block does not hold
        ``window_cycles`` whole cycles of valid gait phase.
    """
    start = window_start(block[:, _F["gait_phase"]], window_cycles)
    if start is None:
        return None
    # The window excludes the sample exactly window_cycles behind: phases cover each value of
    # (phi_now - N, phi_now] once per cycle.
    w = block[start + 1 :]
    return _features_of_window(w, window_cycles)


def _features_of_window(w: np.ndarray, window_cycles: int) -> np.ndarray:
    t = w[:, _F["t"]]
    yaw = w[:, _F["yaw"]]
    yaw_u = np.unwrap(yaw)
    cy, sy = np.cos(yaw), np.sin(yaw)
    vn, ve = w[:, _F["vx"]], w[:, _F["vy"]]
    signals = {
        "roll": w[:, _F["roll"]],
        "pitch": w[:, _F["pitch"]],
        "height": -w[:, _F["z"]],
        "vfwd": cy * vn + sy * ve,
        "vright": -sy * vn + cy * ve,
        "vdown": w[:, _F["vz"]],
        "rollspeed": w[:, _F["rollspeed"]],
        "pitchspeed": w[:, _F["pitchspeed"]],
        "yawspeed": w[:, _F["yawspeed"]],
    }
    ang = 2.0 * np.pi * w[:, _F["gait_phase"]]
    basis = [(np.cos(k * ang), np.sin(k * ang)) for k in range(1, N_HARMONICS + 1)]
    out = np.empty(len(EXTENDED_COLUMNS), dtype=np.float64)
    i = 0
    for name in SIGNALS:
        s = signals[name]
        mean = float(np.mean(s))
        out[i] = mean
        out[i + 1] = float(np.std(s))
        d = s - mean
        i += 2
        for ck, sk in basis:
            out[i] = 2.0 * float(np.mean(d * ck))
            out[i + 1] = 2.0 * float(np.mean(d * sk))
            i += 2
    span = float(t[-1] - t[0])
    span = span if span > 0 else float("nan")
    # Travel over the window, expressed along and across the mean heading (m/s).
    dn = float(w[-1, _F["x"]] - w[0, _F["x"]])
    de = float(w[-1, _F["y"]] - w[0, _F["y"]])
    hm = float(np.arctan2(np.mean(sy), np.mean(cy)))
    fwd = (np.cos(hm) * dn + np.sin(hm) * de) / span
    right = (-np.sin(hm) * dn + np.cos(hm) * de) / span
    out[i] = float(yaw_u[-1] - yaw_u[0]) / span
    out[i + 1] = fwd
    out[i + 2] = right
    out[i + 3] = float(np.arctan2(right, fwd))
    # The window holds just under window_cycles cycles between its first and last sample.
    ph = w[:, _F["gait_phase"]]
    dph = np.diff(ph)
    dph = dph - np.floor(dph + 0.5)
    out[i + 4] = float(np.sum(dph)) / span
    return out
