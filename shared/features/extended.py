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
sample, oldest first (see :data:`BLOCK_FIELDS`). :class:`~hexfault.features.streaming.
StreamingFeaturizer` and :func:`~hexfault.features.streaming.offline_rows` both build such blocks
and call :func:`extended_features`, which is why live and training features are identical.
"""

from __future__ import annotations

import numpy as np

try:  # the compiled kernel; without numba the numpy code gives the same bits, more slowly
    from hexfault.features import _extended_kernel as _nb
except ImportError:  # pragma: no cover - numba is a declared dependency
    _nb = None  # type: ignore[assignment]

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

DEFAULT_WINDOW_CYCLES = 1
"""Whole gait cycles per extended window by default. One cycle (feature schema 2; it was two
in schema 1): a locked joint fills half of a one-cycle window twice as fast, so the classifier
names it about 0.3 s sooner after the onset with the same accuracy on new walks
(benchmarks/results/measurements.md#features-window)."""


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now, not on the first live window."""
    w = np.zeros((3, len(BLOCK_FIELDS)), dtype=np.float64)
    w[:, _F["t"]] = (0.0, 0.02, 0.04)
    _features_of_window(w, DEFAULT_WINDOW_CYCLES)
    window_start(w[:, _F["gait_phase"]], DEFAULT_WINDOW_CYCLES)  # a column: a strided view


def window_start(phase: np.ndarray, window_cycles: int) -> int | None:
    """Index of the newest sample at least ``window_cycles`` cycles behind the last one (the
    window is every sample after it), or ``None`` when ``phase`` does not cover that many
    cycles (or has NaN inside them).

    Only the trailing samples are looked at, so a longer history gives the same answer. The compiled
    kernel (:func:`hexfault.features._extended_kernel.window_start`) walks back only as far as it
    must; :func:`_window_start_numpy` is the same rule in numpy and gives the same index.
    """
    if _nb is not None and phase.dtype == np.float64:
        k = _nb.window_start(phase, float(window_cycles))
        return None if k < 0 else int(k)
    return _window_start_numpy(phase, window_cycles)


def _window_start_numpy(phase: np.ndarray, window_cycles: int) -> int | None:
    """:func:`window_start` in numpy (the reference, and the fallback without numba)."""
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


_TWO_PI = 2.0 * np.pi
_HALF_PERIOD = np.pi
_K = np.arange(1, N_HARMONICS + 1, dtype=np.float64)[:, None]  # harmonic numbers, column
_N_SIG = len(SIGNALS)
_N_BASIS = 2 * N_HARMONICS
_N_STATS = len(_STATS)
# Signals that are telemetry columns as they are: (row in SIGNALS, column of the block).
_COPIED: tuple[tuple[int, int], ...] = tuple(
    (SIGNALS.index(sig), _F[col])
    for sig, col in (("roll", "roll"), ("pitch", "pitch"), ("vdown", "vz"),
                     ("rollspeed", "rollspeed"), ("pitchspeed", "pitchspeed"),
                     ("yawspeed", "yawspeed"))
)
_ROW_HEIGHT = SIGNALS.index("height")
_ROW_VFWD = SIGNALS.index("vfwd")
_ROW_VRIGHT = SIGNALS.index("vright")
if _nb is not None and (
    (_nb.COL_YAW, _nb.COL_PHASE, _nb.COL_VZ) != (_F["yaw"], _F["gait_phase"], _F["vz"])
    or SIGNALS != ("roll", "pitch", "height", "vfwd", "vright", "vdown", "rollspeed",
                   "pitchspeed", "yawspeed") or _N_STATS != 10
):  # pragma: no cover - a layout change must be made in both places
    raise ImportError(
        "hexfault.features._extended_kernel disagrees with the block or signal layout"
    )


def _yaw_change(yaw: np.ndarray) -> float:
    """``np.unwrap(yaw)[-1] - np.unwrap(yaw)[0]`` (rad), with the very same operations.

    ``np.unwrap`` builds the whole unwrapped series, work the live featurizer would pay on
    every vector, yet only its end points are needed
    (measured: benchmarks/results/measurements.md#features-extended). Each step below is the one
    ``np.unwrap`` (numpy 2.x, default ``period = 2 pi``) performs, so the result is
    bit-identical.
    """
    dd = yaw[1:] - yaw[:-1]
    big = np.abs(dd) >= _HALF_PERIOD
    if not big.any():
        # Every correction is zeroed by unwrap's ``abs(dd) < discont`` rule: cumsum is +0.0.
        return float((yaw[-1] + 0.0) - yaw[0])
    ddmod = np.mod(dd + _HALF_PERIOD, _TWO_PI) - _HALF_PERIOD
    np.copyto(ddmod, _HALF_PERIOD, where=(ddmod == -_HALF_PERIOD) & (dd > 0))
    ph_correct = ddmod - dd
    np.copyto(ph_correct, 0, where=~big)
    return float((yaw[-1] + ph_correct.cumsum()[-1]) - yaw[0])


def _features_of_window(w: np.ndarray, window_cycles: int) -> np.ndarray:
    """Features of window ``w`` (rows oldest first): the compiled kernel when it can run, else
    :func:`_features_of_window_numpy`; both give the very same bits."""
    m = w.shape[0]
    if _nb is None or w.dtype != np.float64 or m > _nb.MAX_SAMPLES or m < 1:
        return _features_of_window_numpy(w, window_cycles)
    out = np.empty(len(EXTENDED_COLUMNS), dtype=np.float64)
    cy = np.empty(m, dtype=np.float64)
    sy = np.empty(m, dtype=np.float64)
    _nb.signal_stats(w, out, cy, sy)
    return _window_quantities(w, out, cy, sy)


def _features_of_window_numpy(w: np.ndarray, window_cycles: int) -> np.ndarray:
    """Features of window ``w`` (rows oldest first), all 9 signals at once.

    The statistics are computed on one ``(9, m)`` signal array with ``np.add.reduce`` along
    the sample axis, which is the pairwise summation ``np.mean`` and ``np.std`` use on each
    1-D signal; the harmonics reduce the elementwise products ``(s - mean) * cos(k phi)`` the
    same way. The result is therefore bit-identical to computing every statistic one signal at
    a time (checked over realistic runs by ``tests/features/test_streaming.py``), with one
    numpy call per statistic instead of one per signal and statistic
    (measured: benchmarks/results/measurements.md#features-extended). A BLAS matrix
    product would be a little faster still, but its summation order depends on the kernel
    and on memory alignment, and online and offline rows must stay bit-identical.
    """
    m = w.shape[0]
    yaw = w[:, _F["yaw"]]
    cy, sy = np.cos(yaw), np.sin(yaw)
    vn, ve = w[:, _F["vx"]], w[:, _F["vy"]]
    sig = np.empty((_N_SIG, m), dtype=np.float64)  # rows in SIGNALS order
    for row, col in _COPIED:
        sig[row] = w[:, col]
    np.negative(w[:, _F["z"]], out=sig[_ROW_HEIGHT])
    sig[_ROW_VFWD] = cy * vn + sy * ve
    sig[_ROW_VRIGHT] = -sy * vn + cy * ve
    # Basis rows cos(k phi), sin(k phi) for k = 1..N_HARMONICS, in _STATS order.
    kang = _K * (_TWO_PI * w[:, _F["gait_phase"]])
    basis = np.empty((_N_BASIS, m), dtype=np.float64)
    np.cos(kang, out=basis[0::2])
    np.sin(kang, out=basis[1::2])
    out = np.empty(len(EXTENDED_COLUMNS), dtype=np.float64)
    stats = out[: _N_SIG * _N_STATS].reshape(_N_SIG, _N_STATS)  # a view: writes fill ``out``
    mean = np.add.reduce(sig, axis=1) / m
    stats[:, 0] = mean
    d = sig - mean[:, None]
    stats[:, 1] = np.sqrt(np.add.reduce(d * d, axis=1) / m)
    stats[:, 2:] = 2.0 * (np.add.reduce(d[:, None, :] * basis[None, :, :], axis=2) / m)
    return _window_quantities(w, out, cy, sy)


def _window_quantities(
    w: np.ndarray, out: np.ndarray, cy: np.ndarray, sy: np.ndarray
) -> np.ndarray:
    """Fill the whole-window columns of ``out`` (``cy, sy``: cos and sin of the yaw); return it."""
    m = w.shape[0]
    t = w[:, _F["t"]]
    yaw = w[:, _F["yaw"]]
    i = _N_SIG * _N_STATS
    span = float(t[-1] - t[0])
    span = span if span > 0 else float("nan")
    # Travel over the window, expressed along and across the mean heading (m/s).
    dn = float(w[-1, _F["x"]] - w[0, _F["x"]])
    de = float(w[-1, _F["y"]] - w[0, _F["y"]])
    hm = float(np.arctan2(np.add.reduce(sy) / m, np.add.reduce(cy) / m))
    fwd = (np.cos(hm) * dn + np.sin(hm) * de) / span
    right = (-np.sin(hm) * dn + np.cos(hm) * de) / span
    out[i] = _yaw_change(yaw) / span
    out[i + 1] = fwd
    out[i + 2] = right
    out[i + 3] = float(np.arctan2(right, fwd))
    # The window holds just under window_cycles cycles between its first and last sample.
    ph = w[:, _F["gait_phase"]]
    dph = ph[1:] - ph[:-1]
    dph -= np.floor(dph + 0.5)
    out[i + 4] = float(np.add.reduce(dph)) / span
    return out
