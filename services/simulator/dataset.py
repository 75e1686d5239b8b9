"""Simulated data sets in the paper's CSV format, with the extended features alongside.

Each run is simulated at 50 Hz telemetry; rows are taken every ``sample_interval_s`` (default
1 s, as in the paper) by :func:`hexfault.features.streaming.offline_rows`, the same code the live
featurizer runs, for the paper features and the extended ones. A row exists at ``t = k *
sample_interval_s`` once both are computable (the extended window needs a whole gait cycle,
so the first rows of a run start after about 1-2 s). Columns::

    Label, X..slop(z) (paper), run, t, fault_mode, onset, fault_joints, fault_legs,
    <EXTENDED_COLUMNS>

``Label`` is the class at ``t`` (-1 before onset, else the paper's class: the faulty joint; for
the two modes that are not one joint it is the nearest class: the first joint of a ``double``
fault, the leg's tibia joint for ``short-tibia``); ``fault_mode`` is the run's fault (``none``
for healthy runs), ``onset`` its onset time (s; NaN for healthy runs), ``fault_joints`` the
joints it is on (``"7"``, ``"3+9"``; ``none`` for healthy runs) and ``fault_legs`` their legs
(``"2"``, ``"1+3"``; ``none``). These are ground truth for evaluation, never features; for the
modes a model never saw, ``fault_mode``, ``fault_joints`` and ``fault_legs`` are the truth.

Runs are simulated in ``jobs`` worker processes (spawned, so a parent with threads is safe) and
assembled in run order, so the output does not depend on ``jobs``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexfault.errors import ConfigError
from hexfault.features.extended import EXTENDED_COLUMNS
from hexfault.features.streaming import DEFAULT_WINDOW_S, offline_rows
from hexfault.method.dataset import Dataset
from hexfault.progress import Progress
from hexfault.simulator.presets import RunSpec, run_specs
from hexfault.simulator.sim import Telemetry, simulate_run
from hexfault.vocab import N_JOINTS

log = logging.getLogger("hexfault.simulator.dataset")


NO_FAULT = "none"
"""``fault_mode``, ``fault_joints`` and ``fault_legs`` of a healthy run."""


def join_ids(ids: Sequence[int]) -> str:
    """Joints or legs as ground truth text: ``(3, 9)`` -> ``"3+9"``, ``(7,)`` -> ``"7"``."""
    return "+".join(str(int(i)) for i in ids)


def telemetry_block(tel: Telemetry) -> np.ndarray:
    """Telemetry columns -> ``(n, 14)`` block in :data:`hexfault.features.extended.BLOCK_FIELDS`
    order."""
    return np.ascontiguousarray(
        np.column_stack(
            [
                tel.t, tel.x, tel.y, tel.z, tel.vx, tel.vy, tel.vz, tel.roll, tel.pitch,
                tel.yaw, tel.rollspeed, tel.pitchspeed, tel.yawspeed, tel.gait_phase,
            ]
        )
    )  # fmt: skip


@dataclass
class RunRows:
    """The rows of one run (plus its raw telemetry when asked for)."""

    run_id: int
    labels: np.ndarray
    paper: np.ndarray
    extended: np.ndarray
    t: np.ndarray
    fault_mode: str
    onset: float
    fault_joints: str = "none"
    fault_legs: str = "none"
    raw_block: np.ndarray | None = None
    raw_label: np.ndarray | None = None


def _run_rows(args: tuple[RunSpec, float, bool]) -> RunRows:
    spec, interval, keep_raw = args
    tel = simulate_run(spec.config, spec.duration_s)
    block = telemetry_block(tel)
    p_rows, p_t = offline_rows(block, "paper", interval, t0=0.0)
    e_rows, e_t = offline_rows(block, "extended", interval, t0=0.0, window_s=DEFAULT_WINDOW_S)
    common, ip, ie = np.intersect1d(p_t, e_t, assume_unique=True, return_indices=True)
    idx = np.searchsorted(tel.t, common)
    fault = spec.config.fault
    return RunRows(
        run_id=spec.run_id,
        labels=tel.label[idx],
        paper=p_rows[ip],
        extended=e_rows[ie],
        t=common,
        fault_mode="none" if fault is None else fault.mode,
        onset=float("nan") if fault is None else fault.onset_s,
        fault_joints=NO_FAULT if fault is None else join_ids(fault.joints),
        fault_legs=NO_FAULT if fault is None else join_ids(fault.legs),
        raw_block=block if keep_raw else None,
        raw_label=tel.label if keep_raw else None,
    )


def simulate_runs(
    specs: Sequence[RunSpec],
    sample_interval_s: float = 1.0,
    jobs: int = 2,
    progress: bool = True,
    keep_raw: bool = False,
) -> list[RunRows]:
    """Simulate ``specs`` in ``jobs`` processes; results in ``specs`` order."""
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    work = [(s, float(sample_interval_s), keep_raw) for s in specs]
    out: list[RunRows] = []
    with Progress(len(work), "simulate", enabled=progress) as bar:
        if jobs == 1 or len(work) == 1:
            for w in work:
                out.append(_run_rows(w))
                bar.update()
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(jobs, len(work))) as pool:
                for r in pool.imap(_run_rows, work, chunksize=1):
                    out.append(r)
                    bar.update()
    return out


def rows_to_dataset(results: Sequence[RunRows], source: str = "<simulator>") -> Dataset:
    """Concatenate run rows into a :class:`hexfault.method.dataset.Dataset` (extended in
    ``extra``)."""
    if not results:
        raise ConfigError("no runs to assemble")
    n_per = [r.t.size for r in results]
    labels = np.concatenate([r.labels for r in results]).astype(np.int64)
    paper = np.vstack([r.paper for r in results])
    ext = np.vstack([r.extended for r in results])
    extra: dict[str, np.ndarray] = {
        "fault_mode": np.concatenate(
            [np.full(n, r.fault_mode, dtype=object) for r, n in zip(results, n_per, strict=True)]
        ).astype(str),
        "onset": np.concatenate([np.full(n, r.onset) for r, n in zip(results, n_per, strict=True)]),
    }
    for name in ("fault_joints", "fault_legs"):
        extra[name] = np.concatenate(
            [np.full(n, getattr(r, name), dtype=object) for r, n in zip(results, n_per,
                                                                        strict=True)]
        ).astype(str)
    for j, name in enumerate(EXTENDED_COLUMNS):
        extra[name] = ext[:, j]
    return Dataset(
        labels=labels,
        paper=paper,
        run=np.concatenate(
            [np.full(n, r.run_id, dtype=np.int64) for r, n in zip(results, n_per, strict=True)]
        ),
        t=np.concatenate([r.t for r in results]),
        extra=extra,
        source=source,
    )


def simulate_dataset(
    preset: str = "realistic",
    runs_per_class: int = 10,
    duration_s: float = 60.0,
    sample_interval_s: float = 1.0,
    seed: int = 0,
    fault_modes: tuple[str, ...] = ("locked",),
    jobs: int = 2,
    progress: bool = True,
    raw_out: str | Path | None = None,
    healthy: bool = True,
    faults: bool = True,
) -> Dataset:
    """Simulate a whole data set (19 classes x ``runs_per_class`` runs) and return it.

    Same arguments -> the same data, whatever ``jobs`` is. Each run draws one of
    ``fault_modes`` (:mod:`hexfault.simulator.presets`);
    ``fault_modes=UNSEEN_FAULT_MODES, healthy=False`` gives a set of only the modes a
    ``locked``-trained model never saw (open-set evaluation; ``hexfault simulate
    --fault-modes unseen --no-healthy``). ``healthy=False`` leaves out the healthy class
    (18 classes); ``faults=False`` keeps only it (a healthy pool for ``hexfault train
    --healthy-pool``: ``hexfault simulate --healthy-only``). ``raw_out`` saves the full-rate
    telemetry of every run to an ``.npz``
    (``run<id>_block`` in :data:`hexfault.features.extended.BLOCK_FIELDS` order and
    ``run<id>_label``). Run ids are the same with or without the healthy runs.
    """
    if not (sample_interval_s > 0):
        raise ConfigError(f"sample interval must be > 0 s, got {sample_interval_s}")
    if not (healthy or faults):
        raise ConfigError("a data set needs the healthy runs or the fault runs (or both)")
    labels = tuple(range(-1 if healthy else 0, N_JOINTS if faults else 0))
    specs = run_specs(preset, runs_per_class, duration_s, seed, tuple(fault_modes), labels)
    jobs = max(1, min(jobs, os.cpu_count() or 1, len(specs)))
    results = simulate_runs(
        specs, sample_interval_s, jobs=jobs, progress=progress, keep_raw=raw_out is not None
    )
    if raw_out is not None:
        arrays: dict[str, np.ndarray] = {}
        for r in results:
            assert r.raw_block is not None and r.raw_label is not None
            arrays[f"run{r.run_id}_block"] = r.raw_block
            arrays[f"run{r.run_id}_label"] = r.raw_label
        Path(raw_out).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(raw_out, **arrays)
    modes = "" if tuple(fault_modes) == ("locked",) else f" fault_modes={'+'.join(fault_modes)}"
    return rows_to_dataset(results, source=f"simulator preset={preset} seed={seed}{modes}")
