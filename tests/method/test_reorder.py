"""Putting shuffled rows in the paper's format back in time order by chaining positions
(``hexfault.method.dataset.reorder``, ``--reorder``), on real MuJoCo runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hexfault.features.paper import paper_rows
from hexfault.method.dataset import Dataset, load_csv, reorder, write_csv
from hexfault.method.evaluation import split
from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
from hexfault.simulator.presets import run_specs

INTERVAL_S = 0.2


@pytest.fixture(scope="module")
def sim() -> Dataset:
    """Six realistic 20 s MuJoCo runs (two each: healthy, joint 4, joint 9), 0.2 s per row."""
    specs = run_specs("realistic", 2, 20.0, seed=31, labels=(-1, 4, 9))
    return rows_to_dataset(simulate_runs(specs, INTERVAL_S, jobs=1, progress=False))


def _paper_only(ds: Dataset) -> Dataset:
    """Exactly the paper's ten columns: no run, no t (like the published log)."""
    return Dataset(labels=ds.labels, paper=ds.paper)


def test_shuffled_simulated_runs_come_back_in_exact_time_order(sim: Dataset,
                                                               tmp_path: Path) -> None:
    perm = np.random.default_rng(3).permutation(len(sim))
    path = write_csv(tmp_path / "shuffled.csv", _paper_only(sim).subset(perm))
    shuffled = load_csv(path)
    assert not shuffled.in_time_order and shuffled.run is None and shuffled.t is None
    back, rep = reorder(shuffled)
    assert rep.n_chains == 6 and rep.chained_rows == len(sim) and rep.single_rows == 0
    assert rep.ambiguous == rep.contested == rep.cycles == rep.boundary_cuts == 0
    assert rep.chains_are_runs and back.in_time_order
    # Every chain is one simulated run, row for row in time order.
    assert sorted(np.bincount(back.run).tolist()) == sorted(np.bincount(
        np.unique(sim.run, return_inverse=True)[1]).tolist())
    for c in np.unique(back.run):
        rows = back.paper[back.run == c]
        r = sim.run[np.nonzero((sim.paper == rows[0]).all(axis=1))[0][0]]
        assert rows.tobytes() == sim.paper[sim.run == r].tobytes()
    # The same through load_csv(reorder=True); the temporal protocol then splits each chain.
    loaded = load_csv(path, reorder=True)
    assert loaded.chain_report == rep and loaded.paper.tobytes() == back.paper.tobytes()
    sp = split(loaded, "temporal")
    for c in np.unique(loaded.run):
        rows = np.nonzero(loaded.run == c)[0]
        k = int(np.floor(0.8 * rows.size))
        assert set(sp.train.tolist()) >= set(rows[:k].tolist())
        assert set(sp.test.tolist()) >= set(rows[k:].tolist())
    # Chains are runs for the group protocol too: one of each class's two chains held out.
    g = split(loaded, "group", 0)
    assert np.unique(loaded.run[g.test]).size == 3
    assert not set(loaded.run[g.test].tolist()) & set(loaded.run[g.train].tolist())


def test_concatenated_log_is_cut_at_run_boundaries(sim: Dataset) -> None:
    """A log made by concatenating runs: each run's last row steps into the next run."""
    positions = []
    labels = []
    for r in np.unique(sim.run):
        p = sim.paper[sim.run == r]
        pos = np.vstack([p[:, :3], p[-1, :3] + [p[-1, 3], 0.0, -p[-1, 8]]])
        positions.append(pos)
        labels.append(np.append(sim.labels[sim.run == r], sim.labels[sim.run == r][-1]))
    rows = paper_rows(np.vstack(positions))
    log_ds = Dataset(labels=np.concatenate(labels)[:-1], paper=rows)
    perm = np.random.default_rng(5).permutation(len(log_ds))
    back, rep = reorder(log_ds.subset(perm))
    assert rep.boundary_cuts == 5 and rep.n_chains == 6 and rep.single_rows == 0
    assert "5 cut after run-boundary rows" in rep.summary()
    assert back.run is not None and np.unique(back.run).size == 6


def test_ambiguous_and_broken_chains_are_reported_not_guessed(sim: Dataset) -> None:
    one = sim.subset(np.nonzero(sim.run == sim.run[0])[0])
    n = len(one)
    # Row 10 appears twice (two rows start where row 9 ends) and row 30 is missing.
    idx = np.r_[np.arange(0, 11), 10, np.arange(11, 30), np.arange(31, n)]
    broken = _paper_only(one).subset(np.random.default_rng(2).permutation(idx))
    back, rep = reorder(broken)
    assert len(back) == len(broken)  # nothing dropped
    assert rep.ambiguous == 1  # row 9's successor: two identical candidates
    assert rep.contested >= 1  # both copies of row 10 claim row 11
    assert rep.n_chains >= 3 and rep.n_links == len(broken) - rep.n_chains
    assert rep.longest < n
    text = rep.summary()
    assert f"of {len(broken)} rows chained into" in text and "ambiguous" in text
    # The pieces that did chain are in time order.
    order = {row.tobytes(): k for k, row in enumerate(one.paper)}
    for c in np.unique(back.run):
        ks = [order[row.tobytes()] for row in back.paper[back.run == c]]
        assert ks == sorted(ks) and np.all(np.diff(ks) == 1), ks
