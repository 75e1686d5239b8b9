"""The default model of ``hexfault up``: trained once on simulated data, then cached.

With no ``--model``, ``hexfault up`` needs a bundle that matches the simulator it starts. This
module simulates a small ``realistic`` data set with the MuJoCo hexapod (19 classes, locked
faults with mid-walk onset, extra healthy walks), trains TSRF on the ``extended`` features
and saves the bundle under the cache folder: ``$HEXFAULT_CACHE`` if set, else
``~/.cache/hexfault``. The folder name carries a hash of the recipe, the package version and
the simulator's ``DATA_VERSION``, so a change of any of them trains a fresh model; a file
lock keeps two processes from training the same one at once. A progress bar shows the
simulation; the job runs once per recipe, later starts load the cached bundle (time of the
job measured: benchmarks/results/measurements.md#cli-default-model).

The recipe is deliberately small (the point is a working live demo, not the best accuracy):
see :data:`RECIPE`. ``hexfault train`` on a bigger ``hexfault simulate`` data set gives a
better model for ``--model``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hexfault import __version__
from hexfault.diagnosis.model import LINEAR_SHARE
from hexfault.errors import BundleError

if TYPE_CHECKING:
    from hexfault.method.dataset import Dataset

log = logging.getLogger("hexfault.cli.default_model")

RECIPE: dict[str, Any] = {
    "preset": "realistic",
    "runs_per_class": 20,
    "duration_s": 30.0,
    "healthy_runs": 60,
    "sample_interval_s": 0.5,
    "seed": 0,
    "fault_modes": ["locked"],
    "feature_set": "extended",
    "n_estimators": 60,
    # The linear evidence weight, gated by the walk's regularity: in the recipe, so a new
    # default weight trains a new model.
    "linear_share": LINEAR_SHARE,
    # Both forests also split on the 18 discriminant directions (TSRF's lda_components).
    "lda_components": 18,
    # At most 2 feedback rounds for stage 2 (TSRF's default is 5), so at most 3 stage-2 fits
    # of about 10 s each on the 2-core AMD EPYC VM, where the training job otherwise took 190 s.
    "max_rounds": 2,
}
"""What the default model is trained on and with (seeded: same recipe -> same model).

Walks of 30 s rather than 60 s (for the same simulated time, more walks, each shorter,
generalise better to new walks), 20 per class, and 40 more healthy walks of 30 s (healthy
walking is the cheap data; it halves the raw false fault decisions). The forests also see the
18 linear discriminant directions of the features. Each step was chosen on the tuning seeds
(never the evaluation seeds) within the training budget of 3 min on 2 cores: 16 rather than 12
runs per class (more walks named, sooner, no false declaration), the directions (229 instead
of 227 of 234 walks named right, sooner), then 20 rather than 16 runs per class (231 instead
of 229, and 17 instead of 14 of the 18 joints right within 3 s on every walk with the fault at
5 s, no false declaration in 9.8 h; 124 s instead of 102 s to train on the 2-core Intel Xeon
VM). 24 runs per class took 172 s there and was no better. Stage 2 has at most 2 feedback
rounds instead of TSRF's 5 (since 2026-12-18), so at most 3 stage-2 fits: on the AMD EPYC VM
the training job took 190 s, over the 3-minute budget; it made 5 stage-2 fits (patience 2
stopped it) and kept the third, so with the cap its forests and fault-state model are byte
for byte the same (the manifest differs: the cap, the round history, fit time, model id and
creation time), in 162 s. Stage 2 does not feed the fault state (P1 and the linear evidence
do), only the published decisions of low-confidence rows.

Optional keys, measured but not in the recipe: ``pool_runs`` (healthy walks whose hard rows
are mined, :func:`simulate_pool`), ``pool_sample_interval_s`` (their row interval, s; default
``sample_interval_s``) and ``mine_below`` (default
:data:`hexfault.method.mining.DEFAULT_BELOW`), as ``hexfault train --healthy-pool``; also
``augment`` and ``mirror``. Hard healthy rows from a pool of
60-120 more healthy walks (``pool_runs``, :func:`simulate_pool`) made as many or more false
declarations in 39.3 tuning hours and took 153-197 s, so the recipe has no pool. Measured:
benchmarks/results/measurements.md#default-model-recipe, #default-model-16,
#discriminant-directions, #default-model-20 and #default-model-pool."""


def cache_root() -> Path:
    """``$HEXFAULT_CACHE``, else ``~/.cache/hexfault``."""
    env = os.environ.get("HEXFAULT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hexfault"


def recipe_id(recipe: dict[str, Any] | None = None) -> str:
    """A short hash of the recipe, package version and simulator data version (folder suffix)."""
    # DATA_VERSION changes whenever the simulator would give other data for the same seed, so
    # a model trained on an older simulator is never reused.
    from hexfault.diagnosis import DIAGNOSIS_VERSION, TrackerParams
    from hexfault.features.paper import FEATURE_SCHEMA_VERSION
    from hexfault.features.streaming import columns_of
    from hexfault.method import mining
    from hexfault.simulator import DATA_VERSION

    r = recipe or RECIPE
    # The diagnosis model (novelty, healthy reference) is part of the bundle: a new version
    # of it needs a new model too. So do new tracker defaults: the bundle stores the ones it
    # was trained with, and stage 1 runs with those.
    key: dict[str, Any] = {"recipe": r, "version": __version__, "simulator_data": DATA_VERSION,
                           "columns": list(columns_of(r["feature_set"])),
                           "diagnosis": DIAGNOSIS_VERSION,
                           "tracker": TrackerParams().to_dict(),
                           "feature_schema": FEATURE_SCHEMA_VERSION}
    if r.get("pool_runs"):
        # The miner's forest and a mined bundle's evidence weight shape the model too (only
        # then: a recipe without a pool keeps the folder it had).
        key["mining"] = [mining.MINING_TREES, mining.MINED_EVIDENCE_WEIGHT,
                         float(r.get("mine_below", mining.DEFAULT_BELOW))]
    text = json.dumps(key, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_model_path(recipe: dict[str, Any] | None = None) -> Path:
    """Where the default model for ``recipe`` lives (it may not exist yet)."""
    return cache_root() / f"default-model-{recipe_id(recipe)}"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _usable(path: Path) -> bool:
    from hexfault.inference.bundle import load_bundle

    if not (path / "manifest.json").is_file():
        return False
    from hexfault.features.streaming import columns_of

    try:
        bundle = load_bundle(path)
    except BundleError as exc:
        log.warning("cached default model at %s is unusable (%s): training a new one", path, exc)
        return False
    if tuple(bundle.feature_columns) != tuple(columns_of(bundle.feature_set)):
        log.warning("cached default model at %s was trained on other %s feature columns than "
                    "this featurizer computes: training a new one", path, bundle.feature_set)
        return False
    return True


def _healthy_specs(r: dict[str, Any], start: int, stop: int) -> list[Any]:
    """The recipe's seeded healthy walks with indices ``start`` .. ``stop - 1`` (RunSpecs)."""
    from hexfault.simulator.presets import run_specs

    return [s for s in run_specs(r["preset"], stop, float(r["duration_s"]), int(r["seed"]),
                                 tuple(r["fault_modes"]), labels=(-1,)) if s.index >= start]


def _simulate(specs: list[Any], interval_s: float, source: str, progress: bool, jobs: int
              ) -> Dataset:
    """Simulate ``specs`` on at most ``jobs`` processes (no more than cores or runs), rows every
    ``interval_s`` (s), as one data set named ``source``."""
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs

    jobs = max(1, min(jobs, os.cpu_count() or 1, len(specs)))
    return rows_to_dataset(simulate_runs(specs, interval_s, jobs=jobs, progress=progress),
                           source=source)


def simulate_recipe(r: dict[str, Any], progress: bool = True, jobs: int = 2) -> Dataset:
    """The recipe's training data set: 19 classes x ``runs_per_class`` runs, plus healthy runs
    up to ``healthy_runs`` in all (the next indices of the same seeded healthy walks, with run
    ids after every class's: a user has far more healthy walking than fault runs)."""
    from hexfault.simulator.presets import run_specs

    rpc, dur, seed = int(r["runs_per_class"]), float(r["duration_s"]), int(r["seed"])
    specs = run_specs(r["preset"], rpc, dur, seed, tuple(r["fault_modes"]))
    n_healthy = int(r.get("healthy_runs", rpc))
    if n_healthy > rpc:
        extra = _healthy_specs(r, rpc, n_healthy)
        first = max(s.run_id for s in specs) + 1
        specs += [dataclasses.replace(s, run_id=first + k) for k, s in enumerate(extra)]
    return _simulate(specs, float(r["sample_interval_s"]),
                     f"simulator {r['preset']} seed={seed} rpc={rpc} "
                     f"healthy={max(n_healthy, rpc)}", progress, jobs)


def simulate_pool(
    r: dict[str, Any], progress: bool = True, jobs: int = 2
) -> Dataset | None:
    """The recipe's healthy pool for the hard healthy rows (None if ``pool_runs`` is 0).

    ``pool_runs`` healthy walks of ``duration_s``, the indices after the recipe's healthy
    runs (other walks than the training ones, same seed), sampled every
    ``pool_sample_interval_s``: the simulation costs the same per walk whatever the row
    interval, and a denser pool gives the first forest more of the short bursts to find."""
    n_pool = int(r.get("pool_runs", 0))
    if n_pool <= 0:
        return None
    rpc, seed = int(r["runs_per_class"]), int(r["seed"])
    first = max(int(r.get("healthy_runs", rpc)), rpc)
    specs = _healthy_specs(r, first, first + n_pool)
    interval = float(r.get("pool_sample_interval_s", r["sample_interval_s"]))
    return _simulate(specs, interval, f"simulator {r['preset']} seed={seed} healthy pool "
                                      f"runs {first}-{first + n_pool - 1}", progress, jobs)


def train_default_model(
    out: Path, recipe: dict[str, Any] | None = None, progress: bool = True, jobs: int = 2
) -> dict[str, Any]:
    """Simulate the recipe's data set (and its healthy pool, if it has ``pool_runs``) and
    train/save the bundle at ``out``; return the training metrics."""
    from hexfault.cli.method import train_bundle

    r = dict(recipe or RECIPE)
    t0 = time.monotonic()
    ds = simulate_recipe(r, progress=progress, jobs=jobs)
    pool = simulate_pool(r, progress=progress, jobs=jobs)
    t_sim = time.monotonic() - t0
    log.info("simulated %d rows%s in %.1f s; training TSRF (%d trees, %s features)", len(ds),
             "" if pool is None else f" and a healthy pool of {len(pool)}", t_sim,
             r["n_estimators"], r["feature_set"])
    metrics = train_bundle(
        ds, out, feature_set=r["feature_set"], seed=int(r["seed"]),
        n_estimators=int(r["n_estimators"]), sample_interval_s=float(r["sample_interval_s"]),
        n_jobs=jobs, augment=int(r.get("augment", 0)),
        linear_share=float(r.get("linear_share", 0.0)),
        lda_components=int(r.get("lda_components", 0)),
        mirror=bool(r.get("mirror", False)),
        max_rounds=None if r.get("max_rounds") is None else int(r["max_rounds"]),
        # Without a pool a mine_below is refused by train_bundle, as by hexfault train.
        healthy_pool=pool, mine_below=r.get("mine_below"),
        # The fit's phases at INFO (stage 1, the out-of-fold P1, each stage-2 round): after the
        # simulation's bar, the forests take 1-2 minutes on 2 cores. Verbosity is not part of
        # the model (TSRF's params hash leaves it out), so the bundle is the same.
        progress=progress,
    )
    log.info("default model trained in %.1f s total (validation gated accuracy %.3f)",
             time.monotonic() - t0, metrics["validation"]["gated_accuracy"])
    return metrics


def ensure_default_model(
    recipe: dict[str, Any] | None = None, progress: bool = True, jobs: int = 2
) -> Path:
    """The cached default model's folder, training it first if it is missing or unusable."""
    path = default_model_path(recipe)
    if _usable(path):
        return path
    with _locked(cache_root() / ".default-model.lock"):
        if _usable(path):  # another process trained it while we waited for the lock
            return path
        log.info("no cached default model: training one at %s (2-3 minutes on 2 cores, once)", path)
        train_default_model(path, recipe, progress=progress, jobs=jobs)
    return path
