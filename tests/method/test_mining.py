"""Hard healthy rows (hexfault.method.mining) and the trainer's --healthy-pool."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from support import extended_dataset, extended_table, train_cli

from hexfault.errors import DataFormatError
from hexfault.features.extended import EXTENDED_COLUMNS
from hexfault.method.mining import MINED_EVIDENCE_WEIGHT, mine_hard_healthy

D = len(EXTENDED_COLUMNS)


def _pool(seed: int = 1, n: int = 200, burst_col: int = 5, bursts: int = 12) -> np.ndarray:
    """Healthy pool rows of one of extended_table's healthy walks (the same walk offset, new
    noise), ``bursts`` of them moved the way joint ``burst_col`` moves a row there (a healthy
    walk that looks like that fault for a moment)."""
    ds = extended_table()
    walk = np.column_stack([ds.extra[c] for c in EXTENDED_COLUMNS])[ds.run == 0].mean(axis=0)
    rng = np.random.default_rng(seed)
    x = walk + rng.normal(0.0, 0.1, (n, D))
    x[:bursts, burst_col] += 3.0
    return x


def test_keeps_exactly_the_pool_rows_the_first_forest_doubts() -> None:
    ds = extended_table()
    x = np.column_stack([ds.extra[c] for c in EXTENDED_COLUMNS])
    pool = _pool()
    idx, rep = mine_hard_healthy(x, ds.labels, pool, below=0.5, seed=0, n_estimators=30)
    # The same forest, refitted: the kept rows are those below the threshold, no others.
    from sklearn.ensemble import RandomForestClassifier

    f = RandomForestClassifier(30, random_state=0).fit(x, ds.labels)
    p = f.predict_proba(pool)[:, list(f.classes_).index(-1)]
    assert idx.tolist() == np.flatnonzero(p < 0.5).tolist()
    assert rep.rows_added == idx.size and rep.pool_rows == len(pool) and rep.below == 0.5
    # The bursts that look like a fault are what it finds, and no calm row.
    assert idx.tolist() == list(range(12)), idx
    # Same seed, same rows; a higher threshold keeps a superset, a lower one a subset.
    again, _ = mine_hard_healthy(x, ds.labels, pool, below=0.5, seed=0, n_estimators=30)
    assert again.tolist() == idx.tolist()
    more, _ = mine_hard_healthy(x, ds.labels, pool, below=0.9, seed=0, n_estimators=30)
    assert set(idx.tolist()) <= set(more.tolist())
    fewer, _ = mine_hard_healthy(x, ds.labels, pool, below=0.05, seed=0, n_estimators=30)
    assert set(fewer.tolist()) <= set(idx.tolist())


def test_bad_pools_are_refused_and_nan_rows_never_kept() -> None:
    ds = extended_table()
    x = np.column_stack([ds.extra[c] for c in EXTENDED_COLUMNS])
    pool = _pool()
    with pytest.raises(DataFormatError, match="healthy walking only .* 1 of its 200 rows"):
        mine_hard_healthy(x, ds.labels, pool, pool_labels=np.r_[np.full(199, -1), 3],
                          n_estimators=5)
    with pytest.raises(DataFormatError, match="94 feature columns, the training data 95"):
        mine_hard_healthy(x, ds.labels, pool[:, :-1], n_estimators=5)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(DataFormatError, match="--mine-below must be in"):
            mine_hard_healthy(x, ds.labels, pool, below=bad, n_estimators=5)
    with pytest.raises(DataFormatError, match="need a healthy class"):
        mine_hard_healthy(x[ds.labels >= 0], ds.labels[ds.labels >= 0], pool, n_estimators=5)
    nan_pool = pool.copy()
    nan_pool[:6, 0] = np.nan  # half of the very rows that would be kept (0..11)
    idx, rep = mine_hard_healthy(x, ds.labels, nan_pool, below=0.5, n_estimators=30)
    assert idx.tolist() == list(range(6, 12)) and rep.pool_rows == 200


def _pool_dataset(seed: int = 1):  # noqa: ANN202 (a Dataset)
    """Four healthy walks of 50 rows, a few of each looking like joint 5's fault."""
    t = np.arange(50) * 0.1
    runs = []
    for k in range(4):
        x = _pool(seed + k, 50, bursts=4)
        runs.append((x, np.full(50, -1)))
    return extended_dataset(runs, t)


def test_train_cli_healthy_pool(tmp_path) -> None:  # noqa: ANN001
    from hexfault.method.dataset import write_csv

    data = write_csv(tmp_path / "runs.csv", extended_table())
    pool = write_csv(tmp_path / "pool.csv", _pool_dataset())

    def train(out: str, *flags: str) -> subprocess.CompletedProcess[str]:
        return train_cli(data, tmp_path / out, "--features", "extended", *flags)

    ok = train("m", "--healthy-pool", str(pool))
    assert ok.returncode == 0, ok.stderr
    assert "hard healthy rows:" in ok.stdout and "of the pool's 200 rows" in ok.stdout
    man = json.loads((tmp_path / "m" / "manifest.json").read_text())
    mining = man["extra"]["mining"]
    assert mining["pool_rows"] == 200 and mining["pool_runs"] == 4 and mining["rows_added"] > 0
    # A mined bundle's fault state weighs each decision more; a plain one keeps the default.
    assert man["extra"]["diagnosis"]["params"]["evidence_weight"] == MINED_EVIDENCE_WEIGHT
    plain = train("p")
    assert plain.returncode == 0, plain.stderr
    pman = json.loads((tmp_path / "p" / "manifest.json").read_text())
    assert pman["extra"]["mining"] is None
    assert pman["extra"]["diagnosis"]["params"]["evidence_weight"] == 2.0

    # A pool with a fault row, or --mine-below alone, is refused before any fitting.
    faulty = write_csv(tmp_path / "faulty.csv", extended_table())
    refused = train("x", "--healthy-pool", str(faulty))
    assert refused.returncode == 2
    assert "healthy pool must hold healthy walking only" in refused.stderr
    alone = train("y", "--mine-below", "0.4")
    assert alone.returncode == 2 and "--mine-below needs --healthy-pool" in alone.stderr


def _stage1_healthy(path, x: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """P(healthy) of the bundle's shipped stage-1 forest on ``x``."""
    from hexfault.inference.bundle import load_bundle

    b = load_bundle(path)
    return b.stage1.proba(b.stage1.scale(x))[:, list(b.classes).index(-1)]


def test_the_mined_rows_reach_the_forests_and_text_run_ids_work(tmp_path, caplog) -> None:  # noqa: ANN001
    import dataclasses
    import logging

    from hexfault.cli.method import train_bundle

    ds = extended_table()
    pool = _pool_dataset()
    px = np.column_stack([pool.extra[c] for c in EXTENDED_COLUMNS])
    bursts = np.r_[0:4, 50:54, 100:104, 150:154]  # each pool walk's first 4 rows
    kw = {"feature_set": "extended", "n_estimators": 20, "n_jobs": 1}
    plain = train_bundle(ds, tmp_path / "plain", **kw)
    mined = train_bundle(ds, tmp_path / "mined", healthy_pool=pool, **kw)
    assert plain["mining"] is None and mined["mining"]["rows_added"] > 0
    # The forest that learnt them calls the bursts healthy; the one that did not, a fault.
    p_plain = _stage1_healthy(tmp_path / "plain", px[bursts])
    p_mined = _stage1_healthy(tmp_path / "mined", px[bursts])
    assert p_plain.mean() < 0.5 < p_mined.mean(), (p_plain, p_mined)
    # Text run ids (the loader accepts them) mine the same rows.
    text = dataclasses.replace(ds, run=np.array([f"walk{r}" for r in ds.run]))
    again = train_bundle(text, tmp_path / "text", healthy_pool=pool, **kw)
    assert again["mining"]["rows_added"] == mined["mining"]["rows_added"]
    # No row below the threshold: trained as without a pool, evidence weight kept, logged.
    with caplog.at_level(logging.WARNING, logger="hexfault.cli.method"):
        none = train_bundle(ds, tmp_path / "none", healthy_pool=pool, mine_below=1e-9, **kw)
    assert none["mining"]["rows_added"] == 0
    assert "no row below P(healthy)" in caplog.text
    man = json.loads((tmp_path / "none" / "manifest.json").read_text())
    assert man["extra"]["diagnosis"]["params"]["evidence_weight"] == 2.0
