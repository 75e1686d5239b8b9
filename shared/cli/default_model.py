"""The default model of ``hexfault up``: trained once on simulated data, then cached.

With no ``--model``, ``hexfault up`` needs a bundle that matches the simulator it starts. This
module simulates a small ``realistic`` data set with the MuJoCo hexapod (19 classes, locked
faults with mid-walk onset), trains TSRF on the ``extended`` features and saves the bundle
under the cache folder: ``$HEXFAULT_CACHE`` if set, else ``~/.cache/hexfault``. The folder
name carries a hash of the recipe, the package version and the simulator's
``DATA_VERSION``, so a change of any of them trains a fresh model; a file lock keeps two
processes from training the same one at once. A progress bar shows the simulation; the job
runs once per recipe, later starts load the cached bundle (time of the job measured:
benchmarks/results/measurements.md#cli-default-model).

The recipe is deliberately small (the point is a working live demo, not the best accuracy):
see :data:`RECIPE`. ``hexfault train`` on a bigger ``hexfault simulate`` data set gives a
better model for ``--model``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hexfault import __version__
from hexfault.errors import BundleError

log = logging.getLogger("hexfault.cli.default_model")

RECIPE: dict[str, Any] = {
    "preset": "realistic",
    "runs_per_class": 6,
    "duration_s": 60.0,
    "sample_interval_s": 0.5,
    "seed": 0,
    "fault_modes": ["locked"],
    "feature_set": "extended",
    "n_estimators": 60,
}
"""What the default model is trained on and with (seeded: same recipe -> same model)."""


def cache_root() -> Path:
    """``$HEXFAULT_CACHE``, else ``~/.cache/hexfault``."""
    env = os.environ.get("HEXFAULT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hexfault"


def recipe_id(recipe: dict[str, Any] | None = None) -> str:
    """A short hash of the recipe, package version and simulator data version (folder suffix)."""
    # DATA_VERSION changes whenever the simulator would give other data for the same seed, so
    # a model trained on an older simulator is never reused.
    from hexfault.diagnosis import DIAGNOSIS_VERSION
    from hexfault.features.paper import FEATURE_SCHEMA_VERSION
    from hexfault.features.streaming import columns_of
    from hexfault.simulator import DATA_VERSION

    r = recipe or RECIPE
    # The diagnosis model (novelty, healthy reference) is part of the bundle: a new version
    # of it needs a new model too.
    text = json.dumps({"recipe": r, "version": __version__, "simulator_data": DATA_VERSION,
                       "columns": list(columns_of(r["feature_set"])),
                       "diagnosis": DIAGNOSIS_VERSION,
                       "feature_schema": FEATURE_SCHEMA_VERSION}, sort_keys=True)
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


def train_default_model(
    out: Path, recipe: dict[str, Any] | None = None, progress: bool = True, jobs: int = 2
) -> dict[str, Any]:
    """Simulate the recipe's data set and train/save the bundle at ``out``; return metrics."""
    from hexfault.cli.method import train_bundle
    from hexfault.simulator.dataset import simulate_dataset

    r = dict(recipe or RECIPE)
    t0 = time.monotonic()
    ds = simulate_dataset(
        preset=r["preset"], runs_per_class=int(r["runs_per_class"]),
        duration_s=float(r["duration_s"]), sample_interval_s=float(r["sample_interval_s"]),
        seed=int(r["seed"]), fault_modes=tuple(r["fault_modes"]), jobs=jobs, progress=progress,
    )
    t_sim = time.monotonic() - t0
    log.info("simulated %d rows in %.1f s; training TSRF (%d trees, %s features)", len(ds),
             t_sim, r["n_estimators"], r["feature_set"])
    metrics = train_bundle(
        ds, out, feature_set=r["feature_set"], seed=int(r["seed"]),
        n_estimators=int(r["n_estimators"]), sample_interval_s=float(r["sample_interval_s"]),
        n_jobs=jobs,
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
        log.info("no cached default model: training one at %s (about a minute, once)", path)
        train_default_model(path, recipe, progress=progress, jobs=jobs)
    return path
