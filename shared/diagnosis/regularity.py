"""How steady is this robot's walk right now? The gate of the linear evidence model.

The linear evidence model (:mod:`hexfault.diagnosis.model`, ``linear_share``) names locked
joints the forest calls healthy, but it is over-confident on healthy walks that change their
way of moving. On the tuning seeds every walk it gained was on flat ground, and every false
declaration it added was on rough ground (``benchmarks/results/measurements.md#regularity-gate``).
Rough ground shows in the body's motion as the *cycle-to-cycle* change of slow quantities:
the mean roll, pitch and height of one gait cycle's window barely change from one cycle to the
next on flat ground and jump on bumps.

For a decision at time ``t`` (s), :class:`RegularityMeter` takes, for each feature of
``REGULARITY_FEATURES``, the absolute difference between the row at ``t`` and the newest row at
least ``REGULARITY_LAG_S`` older, and the median of those differences over the rows of the last
``REGULARITY_WINDOW_S``; each median is divided by the same quantity's median over the healthy
training walks (``regularity_ref``), and the score is the mean of the three ratios. So 1.0 is
"as unsteady as the typical healthy training walk", and a score below the model's
``linear_gate`` lets the linear evidence in. The median ignores the one-cycle step a fault's
onset makes; many bumps move it. Until the differences span ``REGULARITY_MIN_SPAN_S`` the score
is NaN (gate closed: the forest alone).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

REGULARITY_FEATURES: tuple[str, ...] = ("roll_mean", "pitch_mean", "height_mean")
"""Columns whose cycle-to-cycle change measures how steady the walk is (rad, rad, m)."""
REGULARITY_LAG_S = 1.0
"""A row is compared with the newest row at least this much older, s (about one gait cycle,
so the two one-cycle windows barely overlap)."""
REGULARITY_MAX_LAG_S = 1.5
"""No difference for a row whose partner is older than this (a gap in the stream), s."""
REGULARITY_WINDOW_S = 10.0
"""The median is over the differences of the rows in the last this many seconds, s."""
REGULARITY_MIN_SPAN_S = 9.0
"""The differences must span this long before the score is defined, s."""
LINEAR_GATE = 1.0
"""Default gate: the linear evidence counts while the score is below this (the walk steadier
than the typical healthy training walk). Measured on the tuning seeds (measurements.md)."""
LINEAR_NOVELTY_MAX = 1.0
"""The linear evidence counts only on rows whose novelty (1.0 = the held-out healthy 99.9th
percentile of the distance to the nearest class) is below this: on fault modes it was never
trained on, the linear model names a joint where the forest leaves the belief to
``unknown-fault``. Measured on the tuning seeds (measurements.md)."""

_CAPACITY = 256
"""Initial room for differences (rows at 10 Hz fill 100 per window; it grows if needed)."""


def valid_reference(ref: np.ndarray, n: int = len(REGULARITY_FEATURES)) -> bool:
    """True if ``ref`` is ``n`` finite, positive numbers (a usable ``regularity_ref``: one per
    feature of :data:`REGULARITY_FEATURES` by default)."""
    ref = np.asarray(ref, dtype=np.float64)
    return ref.shape == (n,) and bool(np.all(np.isfinite(ref))) and bool(np.all(ref > 0))


def feature_index(columns: list[str] | tuple[str, ...]) -> list[int] | None:
    """Indices of :data:`REGULARITY_FEATURES` in ``columns``, or None if one is missing."""
    cols = list(columns)
    try:
        return [cols.index(c) for c in REGULARITY_FEATURES]
    except ValueError:
        return None


class RegularityMeter:
    """The regularity score of one robot's stream of raw feature rows (not thread-safe: one per
    robot, under its keeper's lock). Rows must come in time order; an older row (a replayed log,
    a clock reset) starts the history again."""

    def __init__(self, index: list[int], ref: np.ndarray) -> None:
        ref = np.asarray(ref, dtype=np.float64)
        if not valid_reference(ref, len(index)):
            raise ValueError(f"regularity reference must be {len(index)} positive numbers")
        self._index = list(index)
        self._ref = ref
        self.reset()

    def reset(self) -> None:
        """Forget the history (after a gap in time order or an operator reset)."""
        self._rows: deque[tuple[float, np.ndarray]] = deque()
        # The differences in the window, as rows [lo, hi) of preallocated arrays: one median
        # over a contiguous block per decision, no per-decision stacking of small arrays.
        self._dt = np.empty(_CAPACITY)
        self._dv = np.empty((_CAPACITY, len(self._index)))
        self._lo = self._hi = 0
        self._last_t = -math.inf

    def _push(self, t: float, d: np.ndarray) -> None:
        if self._hi == self._dt.shape[0]:
            n = self._hi - self._lo
            if n * 2 > self._dt.shape[0]:  # more than half full of live rows: grow
                self._dt = np.concatenate([self._dt, np.empty_like(self._dt)])
                self._dv = np.concatenate([self._dv, np.empty_like(self._dv)])
            self._dt[:n] = self._dt[self._lo:self._hi]
            self._dv[:n] = self._dv[self._lo:self._hi]
            self._lo, self._hi = 0, n
        self._dt[self._hi] = t
        self._dv[self._hi] = d
        self._hi += 1

    def update(self, t: float, x_raw: np.ndarray) -> float:
        """Fold in the row at time ``t`` (s); the score, or NaN while it is undefined."""
        if not math.isfinite(t):
            return math.nan
        if t < self._last_t:
            self.reset()
        self._last_t = t
        v = np.asarray(x_raw, dtype=np.float64)[self._index]
        # The partner: the newest kept row at least LAG older. Rows older than it can never be
        # a later row's partner (later rows look further back), so they are dropped.
        lag_t = t - REGULARITY_LAG_S
        while len(self._rows) > 1 and self._rows[1][0] <= lag_t:
            self._rows.popleft()
        partner = self._rows[0] if self._rows and self._rows[0][0] <= lag_t else None
        self._rows.append((t, v))
        if partner is not None and t - partner[0] <= REGULARITY_MAX_LAG_S \
                and np.all(np.isfinite(v)) and np.all(np.isfinite(partner[1])):
            self._push(t, np.abs(v - partner[1]))
        start = t - REGULARITY_WINDOW_S
        while self._lo < self._hi and self._dt[self._lo] <= start:
            self._lo += 1
        if self._lo == self._hi or t - self._dt[self._lo] < REGULARITY_MIN_SPAN_S:
            return math.nan
        med = _column_median(self._dv[self._lo:self._hi])
        return float(np.mean(med / self._ref))


def _column_median(block: np.ndarray) -> np.ndarray:
    """``np.median(block, axis=0)`` (the same values), by partition: 4x faster on 100 x 3."""
    n = block.shape[0]
    h = n // 2
    if n % 2:
        return np.partition(block, h, axis=0)[h]
    q = np.partition(block, (h - 1, h), axis=0)
    return 0.5 * (q[h - 1] + q[h])


def regularity_scores(meter: RegularityMeter, t: np.ndarray, x_raw: np.ndarray) -> np.ndarray:
    """``meter``'s score at every row of one stream (rows in time order; NaN where undefined),
    row by row as the live meter gives it (pass a fresh meter for a whole walk)."""
    x = np.asarray(x_raw, dtype=np.float64)
    return np.array([meter.update(float(tk), x[k]) for k, tk in enumerate(np.asarray(t))],
                    dtype=np.float64)


def fit_reference(index: list[int], x: np.ndarray, t: np.ndarray, groups: np.ndarray,
                  healthy: np.ndarray) -> np.ndarray | None:
    """Median over the healthy training rows of each feature's difference to the row at least
    ``REGULARITY_LAG_S`` older in the same run (both rows healthy, at most
    ``REGULARITY_MAX_LAG_S`` apart); None if there are no such pairs or a median is 0."""
    diffs = []
    for g in np.unique(groups):
        idx = np.flatnonzero((groups == g) & healthy)
        if idx.size < 2:
            continue
        idx = idx[np.argsort(t[idx], kind="stable")]
        tt, xx = t[idx], x[np.ix_(idx, index)]
        j = np.searchsorted(tt, tt - REGULARITY_LAG_S, side="right") - 1
        ok = (j >= 0) & (tt - tt[np.maximum(j, 0)] <= REGULARITY_MAX_LAG_S)
        if ok.any():
            diffs.append(np.abs(xx[ok] - xx[j[ok]]))
    if not diffs:
        return None
    ref = np.median(np.vstack(diffs), axis=0)
    return ref if valid_reference(ref, len(index)) else None
