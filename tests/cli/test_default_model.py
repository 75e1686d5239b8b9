"""The default model's training set: fault runs plus extra healthy walks with their own runs."""

from __future__ import annotations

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
