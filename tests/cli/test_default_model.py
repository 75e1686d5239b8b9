"""The default model's training set: fault runs plus extra healthy walks with their own runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def test_recipe_adds_healthy_runs_with_fresh_run_ids() -> None:
    from hexfault.cli.default_model import simulate_recipe

    recipe = {"preset": "realistic", "runs_per_class": 1, "duration_s": 4.0, "healthy_runs": 3,
              "sample_interval_s": 0.5, "seed": 0, "fault_modes": ["locked"]}
    ds = simulate_recipe(recipe, progress=False, jobs=1)
    runs = np.unique(ds.run)
    assert runs.size == 19 + 2  # one run per class, two more healthy walks
    healthy_runs = {int(r) for r in runs if np.all(ds.labels[ds.run == r] == -1)}
    # Each fault run is healthy before its onset; a 4 s run may not reach it, so count the
    # runs whose class is known from the spec instead: the extra ones come after every class.
    assert {19, 20} <= healthy_runs
    assert "healthy=3" in ds.source


def test_recipe_id_changes_with_the_tracker_defaults(monkeypatch) -> None:
    """A bundle stores the tracker parameters it was trained with and stage 1 runs with them,
    so new tracker defaults must not reuse a cached default model trained under the old ones."""
    from hexfault.cli.default_model import recipe_id
    from hexfault.diagnosis import TrackerParams

    before = recipe_id()
    assert recipe_id() == before  # stable for the same code
    old = TrackerParams.to_dict
    monkeypatch.setattr(TrackerParams, "to_dict",
                        lambda self: {**old(self), "evidence_weight": 2.25})
    assert recipe_id() != before


def test_recipe_weighs_the_measured_linear_evidence() -> None:
    """The default model carries the gated linear evidence at the measured default weight,
    and that weight is in the recipe, so changing it trains a new model."""
    from hexfault.cli.default_model import RECIPE, recipe_id
    from hexfault.cli.method import default_linear_share
    from hexfault.diagnosis.model import LINEAR_SHARE

    assert RECIPE["feature_set"] == "extended"
    assert RECIPE["linear_share"] == LINEAR_SHARE == default_linear_share("extended")
    assert default_linear_share("paper") == default_linear_share("paper+physics") == 0.0
    assert recipe_id({**RECIPE, "linear_share": 0.3}) != recipe_id()


_TINY = {"preset": "realistic", "runs_per_class": 1, "duration_s": 4.0, "healthy_runs": 2,
         "sample_interval_s": 0.5, "seed": 0, "fault_modes": ["locked"]}


def test_pool_is_other_healthy_walks_at_its_own_interval() -> None:
    """The recipe's healthy pool is the walks after its healthy runs (never a training walk),
    sampled at ``pool_sample_interval_s``; no ``pool_runs``, no pool."""
    from hexfault.cli.default_model import simulate_pool, simulate_recipe
    from hexfault.features.extended import EXTENDED_COLUMNS

    assert simulate_pool(_TINY, progress=False, jobs=1) is None
    recipe = {**_TINY, "pool_runs": 2, "pool_sample_interval_s": 0.1}
    pool = simulate_pool(recipe, progress=False, jobs=1)
    ds = simulate_recipe(recipe, progress=False, jobs=1)
    assert np.all(pool.labels == -1) and np.unique(pool.run).size == 2
    assert "runs 2-3" in pool.source
    # Five times the rows per walk of the 0.5-s training rows (same walk length).
    per_walk = len(pool) / 2
    train_per_walk = np.mean([np.sum(ds.run == r) for r in np.unique(ds.run)])
    assert per_walk > 3 * train_per_walk
    px = np.column_stack([pool.extra[c] for c in EXTENDED_COLUMNS])
    tx = np.column_stack([ds.extra[c] for c in EXTENDED_COLUMNS])
    finite = np.isfinite(px).all(axis=1)
    # Other walks: no pool row is a training row.
    assert not (px[finite][:, None, :] == tx[None, :, :]).all(axis=2).any()


def test_pool_recipe_id_follows_the_miner_and_leaves_poolless_recipes_alone(monkeypatch) -> None:
    """A pool recipe's cache folder changes with the miner's constants (they shape the
    model); a recipe without a pool, as ``RECIPE``, keeps the folder it had before pools."""
    from hexfault.cli.default_model import RECIPE, recipe_id
    from hexfault.method import mining

    pooled = {**RECIPE, "pool_runs": 60, "pool_sample_interval_s": 0.1}
    before, plain = recipe_id(pooled), recipe_id()
    for name, value in (("MINING_TREES", 50), ("MINED_EVIDENCE_WEIGHT", 2.5),
                        ("DEFAULT_BELOW", 0.4)):
        with monkeypatch.context() as m:
            m.setattr(mining, name, value)
            assert recipe_id(pooled) != before, name
            assert recipe_id() == plain, name
    assert recipe_id(pooled) == before


def test_pool_recipe_trains_a_mined_bundle(tmp_path: Path) -> None:
    import json

    from hexfault.cli.default_model import train_default_model
    from hexfault.method.mining import MINED_EVIDENCE_WEIGHT

    recipe = {**_TINY, "feature_set": "extended", "n_estimators": 5, "duration_s": 8.0,
              "pool_runs": 3, "pool_sample_interval_s": 0.1, "mine_below": 0.9}
    train_default_model(tmp_path / "m", recipe, progress=False, jobs=1)
    man = json.loads((tmp_path / "m" / "manifest.json").read_text())
    mining = man["extra"]["mining"]
    assert mining["below"] == 0.9 and mining["pool_runs"] == 3
    assert "healthy pool runs 2-4" in mining["pool_source"]
    # The miner (always MINING_TREES trees) trained on 19 walks of 8 s doubts many healthy
    # rows at mine_below 0.9: some are added, so the bundle's evidence weight is raised.
    assert 0 < mining["rows_added"] < mining["pool_rows"]
    assert man["extra"]["diagnosis"]["params"]["evidence_weight"] == MINED_EVIDENCE_WEIGHT


def test_training_shows_the_fit_phases_and_the_same_model_either_way(tmp_path: Path,
                                                                     caplog) -> None:
    """After the simulation's progress bar, the first start's forests take 1-2 minutes:
    with ``progress`` each phase of TSRF's fit is logged, and the bundle is byte-for-byte the
    bundle trained quietly (verbosity is not part of the model)."""
    import json
    import logging

    from hexfault.cli.default_model import train_default_model

    recipe = {**_TINY, "feature_set": "extended", "n_estimators": 5, "duration_s": 8.0,
              "max_rounds": 1}
    with caplog.at_level(logging.INFO, logger="hexfault"):
        train_default_model(tmp_path / "loud", recipe, progress=True, jobs=1)
    # The recipe's cap on stage 2's feedback rounds reaches TSRF (RECIPE has 2).
    man = json.loads((tmp_path / "loud" / "manifest.json").read_text())
    assert man["extra"]["tsrf_params"]["max_rounds"] == 1
    assert len(man["metrics"]["history"]) <= 2
    phases = [r.getMessage() for r in caplog.records if r.name == "hexfault.method.tsrf"]
    assert any("fitting stage 1" in m for m in phases), phases
    assert any("stage-2 round 1" in m for m in phases), phases
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="hexfault"):
        train_default_model(tmp_path / "quiet", recipe, progress=False, jobs=1)
    assert not [r for r in caplog.records if r.name == "hexfault.method.tsrf"]
    for part in ("stage1", "stage2"):
        for f in sorted((tmp_path / "loud" / part).iterdir()):
            assert f.read_bytes() == (tmp_path / "quiet" / part / f.name).read_bytes(), f
