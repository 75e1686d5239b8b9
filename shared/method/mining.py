"""Hard healthy rows: what a robot's healthy hours teach the forest about false faults.

Fault runs are expensive; healthy walking is not: a fleet logs hours of it every day. Most of
those rows teach a forest nothing new (it already calls them healthy with confidence), and
adding all of them would bury the few fault rows under one class (measured: more healthy runs
make the forest call faults healthy, benchmarks/results/measurements.md#small-training-sets).
The rows that matter are the few where a forest trained on the data set is unsure a healthy
walk is healthy: the bursts on bumps or in a walk's first seconds that, held for a second,
become false declarations. :func:`mine_hard_healthy` fits a forest on the training rows, scores
a pool of healthy walks and keeps the pool rows whose P(healthy) is below ``below``; those rows
are appended, labelled healthy, to what the forests learn from (hard-negative mining, as
object detectors are trained).

Measured on the tuning seeds (benchmarks/results/measurements.md#hard-healthy-rows): with 10
locked runs per class and 300 healthy pool walks of the training seed, ``below`` = 0.5 kept
1.3 % of the pool rows; healthy decisions named a fault on 0.001 % of the rows instead of
0.13 %, and the fault state made no false declaration in 39.3 robot-hours instead of 6. The
price is in the forest's per-decision answers on fault walks (they say healthy more often near
onset), which is why the fault state of a mined bundle weighs each decision more
(``MINED_EVIDENCE_WEIGHT``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hexfault.errors import DataFormatError
from hexfault.vocab import HEALTHY

DEFAULT_BELOW = 0.5
"""Pool rows whose P(healthy) under the first forest is below this are kept (measured on the
tuning seeds against 0.3 and 0.7)."""
MINED_EVIDENCE_WEIGHT = 3.0
"""The fault state's ``evidence_weight`` a bundle trained with mined rows carries (instead of
the tracker's 2.0): the mined forest's healthy decisions are far cleaner, so each fault vote
can count for more. Chosen on the tuning seeds (measurements.md#hard-healthy-rows)."""
MINING_TREES = 100
"""Trees of the first forest that scores the pool (the paper's forest size)."""


@dataclass(frozen=True)
class MiningReport:
    """What :func:`mine_hard_healthy` did (stored in the bundle as ``extra.mining``).

    Attributes:
        below: the P(healthy) threshold.
        pool_rows: rows of the healthy pool scored.
        pool_runs: runs in the pool (None: the pool has no run column).
        rows_added: pool rows kept (appended, labelled healthy).
        runs_with_rows: pool runs that gave at least one row (None without a run column).
        seed: the first forest's seed.
    """

    below: float
    pool_rows: int
    pool_runs: int | None
    rows_added: int
    runs_with_rows: int | None
    seed: int

    def as_dict(self) -> dict[str, float | int | None]:
        """The report as a JSON-ready dict (the bundle's ``extra.mining``)."""
        return asdict(self)


def mine_hard_healthy(
    x: np.ndarray,
    labels: np.ndarray,
    pool_x: np.ndarray,
    *,
    pool_labels: np.ndarray | None = None,
    pool_run: np.ndarray | None = None,
    below: float = DEFAULT_BELOW,
    seed: int = 0,
    n_estimators: int = MINING_TREES,
    n_jobs: int | None = None,
) -> tuple[np.ndarray, MiningReport]:
    """The indices of the ``pool_x`` rows to add as healthy rows, and a report.

    Args:
        x, labels: the training rows (``(n, d)``) and their classes (-1 healthy).
        pool_x: ``(m, d)`` rows of healthy walking, the same feature columns.
        pool_labels: the pool's labels, if it has any: every one must be healthy.
        pool_run: the pool's run id per row (only counted in the report).
        below: keep pool rows whose P(healthy) is below this (0 < below <= 1).
        seed: seeds the first forest (same seed -> same rows).
        n_estimators, n_jobs: the first forest's size and cores.

    Raises:
        DataFormatError: a pool row that is not healthy, a pool with other columns, no
            healthy class in ``labels``, or ``below`` out of range.
    """
    from sklearn.ensemble import RandomForestClassifier

    x = np.asarray(x, dtype=np.float64)
    labels = np.asarray(labels)
    pool_x = np.asarray(pool_x, dtype=np.float64)
    if not (np.isfinite(below) and 0.0 < below <= 1.0):
        raise DataFormatError(f"--mine-below must be in (0, 1]; got {below}")
    if pool_x.ndim != 2 or pool_x.shape[1] != x.shape[1]:
        raise DataFormatError(
            f"the healthy pool has {pool_x.shape[-1] if pool_x.ndim else 0} feature columns, "
            f"the training data {x.shape[1]}: give both with the same --features")
    if pool_labels is not None:
        bad = np.flatnonzero(np.asarray(pool_labels) != HEALTHY)
        if bad.size:
            raise DataFormatError(
                f"the healthy pool must hold healthy walking only (label {HEALTHY}); "
                f"{bad.size} of its {len(pool_labels)} rows are labelled a fault (first: "
                f"row {int(bad[0])})")
    if not np.any(labels == HEALTHY):
        raise DataFormatError("hard healthy rows need a healthy class in the training data")
    keep_finite = np.all(np.isfinite(pool_x), axis=1)
    forest = RandomForestClassifier(n_estimators=n_estimators, n_jobs=n_jobs,
                                    random_state=seed).fit(x, labels)
    healthy_col = list(forest.classes_).index(HEALTHY)
    p = np.ones(len(pool_x))
    if keep_finite.any():
        p[keep_finite] = forest.predict_proba(pool_x[keep_finite])[:, healthy_col]
    idx = np.flatnonzero(keep_finite & (p < below))
    runs = None if pool_run is None else np.asarray(pool_run)
    report = MiningReport(
        below=float(below), pool_rows=int(len(pool_x)),
        pool_runs=None if runs is None else int(np.unique(runs).size),
        rows_added=int(idx.size),
        runs_with_rows=None if runs is None else int(np.unique(runs[idx]).size),
        seed=int(seed))
    return idx, report
