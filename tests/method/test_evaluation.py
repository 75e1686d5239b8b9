"""Split protocols: random is stratified 4:1, temporal takes the first 80% of each run, group
holds whole runs out."""

from __future__ import annotations

import numpy as np
import pytest

from hexfault.errors import ConfigError, DataFormatError
from hexfault.method.dataset import Dataset
from hexfault.method.evaluation import split
from hexfault.method.synthetic import generate


@pytest.fixture(scope="module")
def ds() -> Dataset:
    return generate(runs_per_class=5, duration_s=1.0, sample_interval_s=0.05, seed=2)


def test_random_split_is_stratified_four_to_one(ds: Dataset) -> None:
    sp = split(ds, "random", 0)
    assert sp.train.size + sp.test.size == len(ds)
    assert np.intersect1d(sp.train, sp.test).size == 0
    assert sp.test.size == pytest.approx(0.2 * len(ds), abs=1)
    counts = np.bincount(ds.labels[sp.test] + 1, minlength=19)
    assert counts.max() - counts.min() <= 1
    assert not np.array_equal(split(ds, "random", 1).test, sp.test)


def test_temporal_split_takes_the_start_of_every_run(ds: Dataset) -> None:
    sp = split(ds, "temporal", 0)
    for r in np.unique(ds.run):
        rows = np.nonzero(ds.run == r)[0]
        tr, te = np.intersect1d(rows, sp.train), np.intersect1d(rows, sp.test)
        assert tr.size == int(0.8 * rows.size) and te.size == rows.size - tr.size
        assert ds.t[tr].max() < ds.t[te].min()


def test_temporal_split_orders_by_t_even_when_rows_are_shuffled(ds: Dataset) -> None:
    perm = np.random.default_rng(0).permutation(len(ds))
    sh = ds.subset(perm)
    sp = split(sh, "temporal", 0)
    for r in np.unique(sh.run):
        rows = np.nonzero(sh.run == r)[0]
        tr, te = np.intersect1d(rows, sp.train), np.intersect1d(rows, sp.test)
        assert sh.t[tr].max() < sh.t[te].min()
    no_t = Dataset(labels=sh.labels, paper=sh.paper, run=sh.run, in_time_order=False)
    with pytest.raises(DataFormatError, match="time order"):
        split(no_t, "temporal", 0)


def test_group_split_holds_whole_runs_out(ds: Dataset) -> None:
    sp = split(ds, "group", 0)
    train_runs, test_runs = set(ds.run[sp.train]), set(ds.run[sp.test])
    assert not train_runs & test_runs
    assert len(test_runs) == 19  # 20% of 5 runs = 1 run of each class
    assert set(ds.labels[sp.test]) == set(range(-1, 18))
    assert set(ds.run[split(ds, "group", 1).test]) != test_runs
    with pytest.raises(DataFormatError, match="run column"):
        split(Dataset(labels=ds.labels, paper=ds.paper), "group", 0)
    with pytest.raises(ConfigError):
        split(ds, "kfold", 0)


def test_synthetic_generator_is_deterministic() -> None:
    a = generate(1, 1.0, 0.05, seed=9)
    b = generate(1, 1.0, 0.05, seed=9)
    c = generate(1, 1.0, 0.05, seed=10)
    assert a.paper.tobytes() == b.paper.tobytes()
    assert a.paper.tobytes() != c.paper.tobytes()
    assert np.all(np.isfinite(a.paper))


def test_group_split_uses_the_fault_label_of_runs_with_a_late_onset(ds: Dataset) -> None:
    labels = ds.labels.copy()
    for r in np.unique(ds.run):
        rows = np.nonzero(ds.run == r)[0]
        labels[rows[:5]] = -1  # healthy until the fault's onset, like the simulator's runs
    late = Dataset(labels=labels, paper=ds.paper, run=ds.run, t=ds.t)
    sp = split(late, "group", 0)
    test_runs = set(late.run[sp.test])
    assert len(test_runs) == 19
    assert set(late.labels[sp.test]) == set(range(-1, 18))
