"""The within-walk change score: has this robot's motion moved away from its own recent past?

A fault the classifier does not know (a weak joint, two joints, a short tibia) can look
healthy next to *other* walks, because healthy walks differ from each other (terrain, robot
build). It can still differ from *the same walk a few seconds ago*. For each decision at time
``t`` (s), :class:`ChangeDetector` compares the mean of the robot's projected features (the
diagnosis model's principal axes) over the recent window ``(t - recent_s, t]`` with their mean
over the baseline ``[t - recent_s - baseline_s, t - recent_s]``, as a Mahalanobis distance
under the *within-walk* covariance of the healthy training walks, divided by the
``CHANGE_QUANTILE`` of the same score on those walks (1.0 = as large as the largest healthy
change in a thousand). The score is 0 until the baseline spans ``min_baseline_s``.

The tracker weighs it as evidence against *healthy only*
(:attr:`~hexfault.diagnosis.tracker.TrackerParams.change_weight`): the classifier still says
which fault it is, and with no known joint named the belief goes to ``unknown-fault``.
Measured: ``benchmarks/bench_change_detector.py`` (tuning seeds) and README section 7.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Protocol

import numpy as np

CHANGE_RECENT_S = 6.0
"""Length of the recent window, s."""
CHANGE_BASELINE_S = 20.0
"""Length of the baseline window that ends where the recent one starts, s."""
CHANGE_MIN_BASELINE_S = 5.0
"""Shortest baseline span that gives a score, s (before that: 0)."""
CHANGE_QUANTILE = 0.999
"""Quantile of the healthy training walks' change scores that 1.0 stands for."""
CHANGE_MIN_HEALTHY_RUNS = 10
"""All-healthy training runs needed to fit the detector (fewer: none is fitted). Calibrated
on 10 healthy runs of 60 s it made no false declaration in 10 robot-hours; on 4, 36 on the
tuning seeds (benchmarks/results/measurements.md#change-score)."""
_RESUM_EVERY = 4096
"""Updates between recomputing the running sums from the windows (no float drift over days)."""


class ChangeModel(Protocol):
    """What the detector needs of a :class:`~hexfault.diagnosis.model.DiagnosisModel` (a
    protocol, so this module does not import the model module that imports it)."""

    change_precision: np.ndarray | None
    change_scale: float
    change_recent_s: float
    change_baseline_s: float
    change_min_baseline_s: float

    def project(self, x_raw: np.ndarray) -> np.ndarray: ...


class ChangeDetector:
    """The change score of one robot's stream of feature rows (not thread-safe: one per
    robot, called under its keeper's lock). Rows must come in time order; a row older than
    the last one (a replayed log, a robot clock reset) starts the windows again."""

    def __init__(self, model: ChangeModel) -> None:
        if model.change_precision is None:
            raise ValueError("this diagnosis model has no change detector")
        self.model = model
        self.recent_s = model.change_recent_s
        self.baseline_s = model.change_baseline_s
        self.min_baseline_s = model.change_min_baseline_s
        self._prec = model.change_precision
        self._scale = model.change_scale
        self.reset()

    def reset(self) -> None:
        """Forget the windows (after an operator reset: the baseline starts again)."""
        k = self._prec.shape[0]
        self._recent: deque[tuple[float, np.ndarray]] = deque()
        self._base: deque[tuple[float, np.ndarray]] = deque()
        self._sum_recent = np.zeros(k)
        self._sum_base = np.zeros(k)
        self._last_t = -math.inf
        self._updates = 0

    def update(self, t: float, x_raw: np.ndarray) -> float:
        """Fold in the feature row of the decision at robot time ``t`` (s); its score."""
        if not math.isfinite(t):
            raise ValueError("t must be finite")
        if t < self._last_t:
            self.reset()
        self._last_t = t
        z = self.model.project(x_raw)
        self._recent.append((t, z))
        self._sum_recent += z
        while self._recent[0][0] <= t - self.recent_s:
            tz = self._recent.popleft()
            self._sum_recent -= tz[1]
            self._base.append(tz)
            self._sum_base += tz[1]
        while self._base and self._base[0][0] < t - self.recent_s - self.baseline_s:
            self._sum_base -= self._base.popleft()[1]
        self._updates += 1
        if self._updates % _RESUM_EVERY == 0:
            self._sum_recent = np.sum([z for _, z in self._recent], axis=0)
            self._sum_base = (np.sum([z for _, z in self._base], axis=0) if self._base
                              else np.zeros_like(self._sum_recent))
        if len(self._base) < 2 or self._base[-1][0] - self._base[0][0] < self.min_baseline_s:
            return 0.0
        d = self._sum_recent / len(self._recent) - self._sum_base / len(self._base)
        return math.sqrt(max(float(d @ self._prec @ d), 0.0)) / self._scale


def change_scores(model: ChangeModel, t: np.ndarray, x_raw: np.ndarray) -> np.ndarray:
    """:meth:`ChangeDetector.update` over one stream (times ``t`` s, rows ``x_raw``): the same
    code the service runs, one score per row."""
    det = ChangeDetector(model)
    return np.array([det.update(float(t[k]), x_raw[k]) for k in range(len(t))])
