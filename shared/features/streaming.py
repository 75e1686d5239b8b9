"""One featurizer for training and live use: telemetry samples in, model feature vectors out.

Which instants a row describes
------------------------------
A feature vector is computed *at* a telemetry sample, the newest one used (time ``t_e``, s):

* ``paper`` (and ``paper+physics``): ``X, Y, Z`` are the position of the sample at
  ``t_e - sample_interval_s`` (the newest sample at or before that time), and the slopes are
  the differences from that position to the one at ``t_e``. This is exactly the paper's row
  ``k`` (positions ``k`` and ``k + 1``) with sample ``k + 1`` at ``t_e``. Positions are NED
  mapped to the paper frame by :func:`hexfault.telemetry.ned_to_paper` (``X = north``,
  ``Y = up``, ``Z = east``).
* ``extended``: :func:`hexfault.features.extended.extended_features` over the last whole gait cycles
  ending at ``t_e`` (at most ``window_s`` long).

A dataset row written by the simulator carries ``t = t_e`` and the ground-truth ``Label`` of the
sample at ``t_e`` (the state at the newest instant the row has seen; -1 before onset).

Offline and online
------------------
:class:`StreamingFeaturizer` takes one sample at a time (``push``) and answers ``features_now()``
whenever asked (the live service asks at 10 Hz while telemetry arrives at 50 Hz).
:func:`offline_rows` computes the rows of a whole recording at ``t0 + k * sample_interval_s``. Both
build the same telemetry block (:data:`hexfault.features.extended.BLOCK_FIELDS`) and call the same
code on the same samples, so the rows are identical (a test proves it).

Bad input never raises out of ``push``: a sample with a non-finite position/attitude/velocity,
or one not newer than the previous sample, is dropped and counted in :attr:`StreamingFeaturizer.
counters`; a gap longer than ``max_gap_s`` clears the history (no row spans a gap). A vector
with a non-finite value (for example a zero step in a paper ratio) is not returned and is
counted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hexfault.errors import ConfigError
from hexfault.features.extended import (
    BLOCK_FIELDS,
    DEFAULT_WINDOW_CYCLES,
    EXTENDED_COLUMNS,
    extended_features,
)
from hexfault.features.paper import (
    FEATURE_SETS,
    PAPER_COLUMNS,
    PHYSICS_COLUMNS,
    paper_plus_physics,
    paper_rows,
)
from hexfault.telemetry import TelemetrySample

DEFAULT_WINDOW_S = 5.0
"""Longest extended window accepted by default, s (one cycle of a 0.2 Hz gait)."""
DEFAULT_MAX_GAP_S = 0.5
"""A telemetry gap longer than this (s) clears the history."""
TIME_EPS_S = 1e-6
"""Tolerance when matching sample times to row instants, s."""

_T, _X, _Y, _Z = 0, 1, 2, 3
_N_FIELDS = len(BLOCK_FIELDS)


def columns_of(feature_set: str) -> tuple[str, ...]:
    """Column names of a feature set's vector."""
    if feature_set == "paper":
        return PAPER_COLUMNS
    if feature_set == "paper+physics":
        return PAPER_COLUMNS + PHYSICS_COLUMNS
    if feature_set == "extended":
        return EXTENDED_COLUMNS
    raise ConfigError(
        f"unknown feature set {feature_set!r}; choose one of {', '.join(FEATURE_SETS)}"
    )


@dataclass(frozen=True)
class FeatureVector:
    """One model input.

    Attributes:
        robot: robot id.
        t: time of the newest telemetry sample used, s.
        seq: sequence number of that sample.
        feature_set: ``paper``, ``paper+physics`` or ``extended``.
        values: float64 feature values in ``columns`` order.
        columns: the feature names.
    """

    robot: str
    t: float
    seq: int
    feature_set: str
    values: np.ndarray
    columns: tuple[str, ...]


def _sample_row(s: TelemetrySample) -> tuple[float, ...]:
    """A telemetry sample as one block row (:data:`hexfault.features.extended.BLOCK_FIELDS`
    order)."""
    return (
        s.t, s.x, s.y, s.z, s.vx, s.vy, s.vz, s.roll, s.pitch, s.yaw,
        s.rollspeed, s.pitchspeed, s.yawspeed, s.gait_phase,
    )  # fmt: skip


def _samples_to_block(samples: Sequence[TelemetrySample]) -> tuple[np.ndarray, np.ndarray]:
    """Samples -> ``(block (n, 14) float64, seq (n,) int64)``."""
    block = np.array([_sample_row(s) for s in samples], dtype=np.float64).reshape(-1, _N_FIELDS)
    seq = np.array([s.seq for s in samples], dtype=np.int64)
    return block, seq


class _Params:
    def __init__(
        self,
        feature_set: str,
        sample_interval_s: float,
        window_s: float | None,
        window_cycles: int,
        max_gap_s: float,
    ) -> None:
        self.columns = columns_of(feature_set)
        if not (sample_interval_s > 0 and math.isfinite(sample_interval_s)):
            raise ConfigError(f"sample interval must be > 0 s, got {sample_interval_s}")
        if window_s is not None and not (window_s > 0 and math.isfinite(window_s)):
            raise ConfigError(f"window must be > 0 s, got {window_s}")
        if int(window_cycles) < 1:
            raise ConfigError(f"window must hold at least one gait cycle, got {window_cycles}")
        if not max_gap_s > 0:
            raise ConfigError(f"max gap must be > 0 s, got {max_gap_s}")
        self.feature_set = feature_set
        self.interval = float(sample_interval_s)
        self.window_s = float(window_s) if window_s is not None else DEFAULT_WINDOW_S
        self.window_cycles = int(window_cycles)
        self.max_gap_s = float(max_gap_s)

    @property
    def history_s(self) -> float:
        """How much history (s) a row can need."""
        if self.feature_set == "extended":
            return self.window_s
        return self.interval + self.max_gap_s


def _row_at(block: np.ndarray, end: int, p: _Params) -> np.ndarray | None:
    """The feature row at sample ``end`` of ``block`` (rows oldest first), or ``None``.

    Only samples within ``p.history_s`` before ``block[end]`` are used, so any block holding
    those gives the same answer: this is what makes offline and online rows identical.
    """
    t = block[: end + 1, _T]
    t_e = t[end]
    if p.feature_set == "extended":
        lo = int(np.searchsorted(t, t_e - p.window_s - TIME_EPS_S, side="left"))
        return extended_features(block[lo : end + 1], p.window_cycles)
    i_s = int(np.searchsorted(t, t_e - p.interval + TIME_EPS_S, side="right")) - 1
    if i_s < 0 or i_s >= end or (t_e - p.interval) - t[i_s] > p.max_gap_s:
        return None
    pos = np.array(
        [
            [block[i_s, _X], -block[i_s, _Z], block[i_s, _Y]],
            [block[end, _X], -block[end, _Z], block[end, _Y]],
        ]
    )  # NED -> paper frame (X north, Y up, Z east), as hexfault.telemetry.ned_to_paper
    row = paper_rows(pos)
    if p.feature_set == "paper+physics":
        with np.errstate(all="ignore"):
            row = paper_plus_physics(row)
    return row[0]


class StreamingFeaturizer:
    """Per-robot online featurizer: ``push`` samples, ask ``features_now()`` any time.

    Args:
        feature_set: ``paper``, ``paper+physics`` or ``extended``.
        sample_interval_s: the model's sample interval, s (paper rows span it).
        window_s: longest extended window, s (default :data:`DEFAULT_WINDOW_S`); an extended
            vector needs ``window_cycles`` whole gait cycles within it.
        window_cycles: whole gait cycles per extended window.
        max_gap_s: a gap between samples longer than this (s) clears the history.

    ``counters`` holds ``pushed``, ``dropped_bad`` (non-finite values), ``dropped_order`` (not
    newer than the previous sample), ``gaps`` (history cleared) and ``nonfinite_rows``.
    """

    def __init__(
        self,
        feature_set: str,
        sample_interval_s: float,
        window_s: float | None = None,
        *,
        window_cycles: int = DEFAULT_WINDOW_CYCLES,
        max_gap_s: float = DEFAULT_MAX_GAP_S,
    ) -> None:
        self._p = _Params(feature_set, sample_interval_s, window_s, window_cycles, max_gap_s)
        self.feature_set = feature_set
        self.columns = self._p.columns
        self.counters: dict[str, int] = {
            "pushed": 0,
            "dropped_bad": 0,
            "dropped_order": 0,
            "gaps": 0,
            "nonfinite_rows": 0,
        }
        self._cap = 256
        self._buf = np.empty((self._cap, _N_FIELDS), dtype=np.float64)
        self._seq = np.empty(self._cap, dtype=np.int64)
        self._lo = 0  # first live row
        self._hi = 0  # one past the newest row
        self._robot = ""
        self._cached: tuple[int, FeatureVector | None] | None = None

    @property
    def n_samples(self) -> int:
        """Samples currently held."""
        return self._hi - self._lo

    def reset(self) -> None:
        """Forget all history (a new run, or a gap)."""
        self._lo = self._hi = 0
        self._cached = None

    def push(self, sample: TelemetrySample) -> None:
        """Add one telemetry sample (never raises on bad values: drops and counts)."""
        row = _sample_row(sample)
        # gait_phase may be NaN (unknown); everything else must be finite.
        if not all(map(math.isfinite, row[:-1])):
            self.counters["dropped_bad"] += 1
            return
        if self._hi > self._lo:
            last_t = self._buf[self._hi - 1, _T]
            if row[_T] <= last_t:
                self.counters["dropped_order"] += 1
                return
            if row[_T] - last_t > self._p.max_gap_s:
                self.counters["gaps"] += 1
                self.reset()
        # Trim history no row can need any more, then make room.
        keep_from = row[_T] - self._p.history_s - 1.0
        while self._lo < self._hi and self._buf[self._lo, _T] < keep_from:
            self._lo += 1
        if self._hi == self._cap:
            live = self._hi - self._lo
            if live > self._cap // 2:
                self._cap *= 2
                buf = np.empty((self._cap, _N_FIELDS), dtype=np.float64)
                seq = np.empty(self._cap, dtype=np.int64)
            else:
                buf, seq = self._buf, self._seq
            buf[:live] = self._buf[self._lo : self._hi]
            seq[:live] = self._seq[self._lo : self._hi]
            self._buf, self._seq = buf, seq
            self._lo, self._hi = 0, live
        self._buf[self._hi] = row
        self._seq[self._hi] = sample.seq
        self._hi += 1
        self._robot = sample.robot
        self.counters["pushed"] += 1
        self._cached = None

    def features_now(self) -> FeatureVector | None:
        """The feature vector ending at the newest sample, or ``None`` if not computable yet.

        Repeated calls without a new ``push`` return the same vector (same ``seq``).
        """
        if self._hi == self._lo:
            return None
        if self._cached is not None and self._cached[0] == self._hi:
            return self._cached[1]
        block = self._buf[self._lo : self._hi]
        end = self._hi - self._lo - 1
        values = _row_at(block, end, self._p)
        fv: FeatureVector | None = None
        if values is not None:
            if np.all(np.isfinite(values)):
                fv = FeatureVector(
                    robot=self._robot,
                    t=float(block[end, _T]),
                    seq=int(self._seq[self._hi - 1]),
                    feature_set=self.feature_set,
                    values=values,
                    columns=self.columns,
                )
            else:
                self.counters["nonfinite_rows"] += 1
        self._cached = (self._hi, fv)
        return fv


def offline_rows(
    samples: Sequence[TelemetrySample] | np.ndarray,
    feature_set: str,
    sample_interval_s: float,
    *,
    window_s: float | None = None,
    window_cycles: int = DEFAULT_WINDOW_CYCLES,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    t0: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Feature rows of a whole recording at ``t0 + k * sample_interval_s`` (k = 1, 2, ...).

    Args:
        samples: telemetry of one robot, time-ordered: ``TelemetrySample``\\ s or an ``(n, 14)``
            block (:data:`hexfault.features.extended.BLOCK_FIELDS`).
        feature_set, sample_interval_s, window_s, window_cycles, max_gap_s: as
            :class:`StreamingFeaturizer`.
        t0: time of the first instant's origin, s (default: the first sample's time).

    Returns:
        ``(rows (k, d) float64, t (k,) float64)``: one row per instant at which a sample
        exists (within :data:`TIME_EPS_S`) and the features are computable and finite; ``t``
        is the row's newest sample time. The rows equal what a :class:`StreamingFeaturizer`
        fed the same samples returns from ``features_now()`` at those samples.
    """
    p = _Params(feature_set, sample_interval_s, window_s, window_cycles, max_gap_s)
    if isinstance(samples, np.ndarray):
        block = np.ascontiguousarray(samples, dtype=np.float64)
        if block.ndim != 2 or block.shape[1] != _N_FIELDS:
            raise ConfigError(
                f"telemetry block must have shape (n, {_N_FIELDS}), got {block.shape}"
            )
    else:
        block, _ = _samples_to_block(samples)
    d = len(p.columns)
    if block.shape[0] == 0:
        return np.empty((0, d)), np.empty(0)
    t = block[:, _T]
    if np.any(np.diff(t) <= 0):
        raise ConfigError("telemetry times must be strictly increasing")
    origin = float(t[0]) if t0 is None else float(t0)
    n_inst = int(math.floor((t[-1] - origin) / p.interval + 1e-9))
    rows: list[np.ndarray] = []
    times: list[float] = []
    # Gaps clear the streaming history; mirror that by never looking across one.
    gap_after = np.nonzero(np.diff(t) > p.max_gap_s)[0]
    seg_start = np.zeros(block.shape[0], dtype=np.int64)
    for g in gap_after:
        seg_start[g + 1 :] = g + 1
    for k in range(1, n_inst + 1):
        t_k = origin + k * p.interval
        end = int(np.searchsorted(t, t_k + TIME_EPS_S, side="right")) - 1
        if end < 0 or abs(t[end] - t_k) > TIME_EPS_S:
            continue
        s0 = int(seg_start[end])
        values = _row_at(block[s0:], end - s0, p)
        if values is None or not np.all(np.isfinite(values)):
            continue
        rows.append(values)
        times.append(float(t[end]))
    if not rows:
        return np.empty((0, d)), np.empty(0)
    return np.vstack(rows), np.asarray(times)
