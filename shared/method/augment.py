"""Fault-signature transplant: more faulty walks from the fault runs you have and cheap
healthy walking.

Real fault runs are expensive (a robot walking with a broken joint); healthy walking is not.
A fault run whose fault starts mid-walk carries its own healthy reference: the rows before
onset. Its *signature* is each faulty row minus the mean of the run's own healthy rows, which
removes what is particular to that walk (gait frequency and stride, payload, friction,
terrain). Adding the signature to the mean of another, all-healthy run gives the same fault
seen from another walk. :func:`transplant_faults` does that for every fault run onto
``copies`` healthy runs drawn from the same data set.

Why it is sound for the ``extended`` features: they are means, spreads and gait-phase
harmonics over one gait cycle, so a walk's own variation is to first order an offset that is
the same before and after onset. It is not sound for the paper's nine columns (absolute
positions: an offset means another place, not another walk), so the trainer refuses it there.

Choices (measured on the tuning seeds, benchmarks/results/measurements.md#fault-transplant):

* rows within ``skip_s`` of onset are not transplanted: their one-cycle window still holds
  mostly healthy samples, so their signature is near zero and a copy of it is a healthy-looking
  row labelled faulty (raw fault decisions on healthy walks: 0.30 % without the skip, 0.23 %
  with it, at the same recall);
* each copy keeps every ``thin``-th faulty row (a different offset per copy), so ``copies``
  walks add ``copies / thin`` times the fault rows instead of ``copies`` times. With 8 copies,
  every row gave 93.7 % of the faulty rows right and 0.55 % raw fault decisions on healthy
  walks; every 3rd row 92.1 % and 0.23 %; no transplant 87.4 % and 0.01 %;
* a copy keeps its source run's id, so a split by whole runs keeps a run and its copies on one
  side and the held-out runs stay unseen.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hexfault.errors import DataFormatError
from hexfault.method.dataset import _group_slices
from hexfault.vocab import HEALTHY

DEFAULT_COPIES = 8
"""Healthy walks each fault run is transplanted onto (``hexfault train --augment``)."""
DEFAULT_THIN = 3
"""Each copy keeps every this-many-th faulty row."""
DEFAULT_SKIP_S = 1.5
"""Faulty rows closer than this to onset (s) are not transplanted (about one gait cycle at
the slowest gait, 0.8 Hz)."""
MIN_BASELINE_ROWS = 4
"""A fault run needs at least this many healthy rows before onset to give a signature."""


@dataclass(frozen=True)
class TransplantReport:
    """What :func:`transplant_faults` did (stored in the bundle as ``extra.augmentation``).

    Attributes:
        copies, thin, skip_s, seed: the parameters (skip in s).
        fault_runs: fault runs transplanted.
        skipped_runs: fault runs without a healthy stretch before onset (fault from the start,
            as in the paper's data), left as they are.
        donor_runs: all-healthy runs the signatures were added to.
        rows_added: rows appended to the training set.
    """

    copies: int
    thin: int
    skip_s: float
    seed: int
    fault_runs: int
    skipped_runs: int
    donor_runs: int
    rows_added: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def transplant_faults(
    x: np.ndarray,
    labels: np.ndarray,
    run: np.ndarray | None,
    t: np.ndarray | None,
    *,
    copies: int = DEFAULT_COPIES,
    thin: int = DEFAULT_THIN,
    skip_s: float = DEFAULT_SKIP_S,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, TransplantReport]:
    """The transplanted rows ``(x_new, labels_new, run_new, report)`` (to append to the data).

    Args:
        x: ``(n, d)`` feature rows (``extended``).
        labels: ``(n,)`` class per row (-1 healthy).
        run: ``(n,)`` run id per row (required: a signature is per run).
        t: ``(n,)`` time of each row within its run, s (required: ``skip_s`` is a time).
        copies: healthy runs per fault run (at most the number of all-healthy runs).
        thin: keep every ``thin``-th faulty row per copy.
        skip_s: rows closer than this to onset are not transplanted, s.
        seed: seeds the choice of donor runs (same seed -> same rows).

    Raises:
        DataFormatError: no run or time column, no all-healthy run, or bad parameters.
    """
    if run is None or t is None:
        raise DataFormatError(
            "fault transplant needs a run and a time column (t): the signature of a fault is "
            "taken against the same run's healthy rows before onset"
        )
    if copies < 1 or thin < 1 or not np.isfinite(skip_s) or skip_s < 0:
        raise DataFormatError(
            f"fault transplant needs copies >= 1, thin >= 1 and skip >= 0 s; got copies={copies}, "
            f"thin={thin}, skip={skip_s}"
        )
    x = np.asarray(x, dtype=np.float64)
    labels = np.asarray(labels)
    run = np.asarray(run)
    t = np.asarray(t, dtype=np.float64)
    members = _group_slices(run)
    donors = [m for m in members if np.all(labels[m] == HEALTHY)]
    if not donors:
        raise DataFormatError("fault transplant needs all-healthy runs to transplant onto; "
                              "the data set has none")
    donor_means = np.vstack([x[m].mean(axis=0) for m in donors])
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    rs: list[np.ndarray] = []
    n_fault = n_skipped = 0
    for m in members:
        y = labels[m]
        faulty = y != HEALTHY
        if not faulty.any():
            continue
        tm = t[m]
        onset = tm[faulty].min()
        before = (~faulty) & (tm < onset)
        if before.sum() < MIN_BASELINE_ROWS:
            n_skipped += 1
            continue
        n_fault += 1
        xm = x[m]
        keep = faulty & (tm >= onset + skip_s)
        sig = xm[keep] - xm[before].mean(axis=0)
        ysig = y[keep]
        chosen = rng.choice(len(donors), size=min(copies, len(donors)), replace=False)
        for i, k in enumerate(chosen):
            part = slice(i % thin, None, thin)
            xs.append(sig[part] + donor_means[k])
            ys.append(ysig[part])
            rs.append(np.full(len(ys[-1]), run[m[0]], dtype=run.dtype))
    d = x.shape[1] if x.ndim == 2 else 0
    x_new = np.vstack(xs) if xs else np.empty((0, d))
    y_new = np.concatenate(ys) if ys else np.empty(0, dtype=labels.dtype)
    r_new = np.concatenate(rs) if rs else np.empty(0, dtype=run.dtype)
    report = TransplantReport(copies, thin, float(skip_s), int(seed), n_fault, n_skipped,
                              len(donors), len(y_new))
    return x_new, y_new.astype(labels.dtype), r_new, report
