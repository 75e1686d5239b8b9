"""Fault transplant (hexfault.method.augment) on hand-made rows."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from support import extended_table, train_cli

from hexfault.errors import DataFormatError
from hexfault.method.augment import transplant_faults


def _table() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run 0: fault on joint 5 at t = 5 s, walk offset 10, signature +1 on column 0.
    Runs 1-3: healthy walks with offsets 100, 200, 300. Run 4: fault from the first row."""
    t = np.arange(0.0, 10.0, 0.5)
    xs, ys, rs, ts = [], [], [], []
    for run, offset in ((0, 10.0), (1, 100.0), (2, 200.0), (3, 300.0)):
        x = np.full((len(t), 2), offset)
        y = np.full(len(t), -1)
        if run == 0:
            y[t >= 5.0] = 5
            x[t >= 5.0, 0] += 1.0
        xs.append(x)
        ys.append(y)
        rs.append(np.full(len(t), run))
        ts.append(t)
    xs.append(np.full((len(t), 2), 50.0))
    ys.append(np.full(len(t), 7))
    rs.append(np.full(len(t), 4))
    ts.append(t)
    return np.vstack(xs), np.concatenate(ys), np.concatenate(rs), np.concatenate(ts)


def test_signature_moves_to_the_donor_walks() -> None:
    x, y, run, t = _table()
    xa, ya, ra, rep = transplant_faults(x, y, run, t, copies=3, thin=1, skip_s=1.5, seed=0)
    # Faulty rows at t >= 6.5 s: 7 rows per copy, onto the three healthy walks.
    assert (rep.fault_runs, rep.skipped_runs, rep.donor_runs) == (1, 1, 3)
    assert rep.rows_added == len(ya) == 3 * 7
    assert set(ya) == {5}
    assert set(ra) == {0}  # copies keep the source run's id: a run split keeps them together
    assert sorted(set(xa[:, 0])) == [101.0, 201.0, 301.0]
    assert sorted(set(xa[:, 1])) == [100.0, 200.0, 300.0]


def test_thin_and_seed() -> None:
    x, y, run, t = _table()
    _, ya, _, _ = transplant_faults(x, y, run, t, copies=3, thin=3, skip_s=0.0, seed=1)
    assert len(ya) == 10 // 3 + 1 + 10 // 3 + 10 // 3  # offsets 0, 1, 2 of 10 rows
    a = transplant_faults(x, y, run, t, copies=2, thin=1, seed=4)[0]
    b = transplant_faults(x, y, run, t, copies=2, thin=1, seed=4)[0]
    assert np.array_equal(a, b)


def test_refusals() -> None:
    x, y, run, t = _table()
    with pytest.raises(DataFormatError, match="run and a time column"):
        transplant_faults(x, y, run, None)
    with pytest.raises(DataFormatError, match="copies >= 1"):
        transplant_faults(x, y, run, t, copies=0)
    only_faulty = run == 4
    with pytest.raises(DataFormatError, match="all-healthy runs"):
        transplant_faults(x[only_faulty], y[only_faulty], run[only_faulty], t[only_faulty])


def test_train_bundle_records_the_transplant(tmp_path) -> None:  # noqa: ANN001
    import json

    from hexfault.cli.method import train_bundle
    from hexfault.errors import ConfigError

    ds = extended_table()
    res = train_bundle(ds, tmp_path / "m", feature_set="extended", n_estimators=3, augment=2)
    aug = json.loads((tmp_path / "m" / "manifest.json").read_text())["extra"]["augmentation"]
    # 54 fault runs, each onto 2 of the 3 healthy runs, rows from t >= 5.5 s thinned by 3.
    assert aug == res["augmentation"]
    assert (aug["fault_runs"], aug["donor_runs"], aug["copies"]) == (54, 3, 2)
    assert aug["rows_added"] == 54 * (3 + 3)  # 9 rows per copy, thinned by 3 (offsets 0, 1)
    assert res["n_rows"] == len(ds)  # the metrics are on the data set's own rows
    with pytest.raises(ConfigError, match="extended features"):
        train_bundle(ds, tmp_path / "p", feature_set="paper", n_estimators=3, augment=2)


def test_train_cli_augment(tmp_path) -> None:  # noqa: ANN001
    from hexfault.method.dataset import write_csv

    data = write_csv(tmp_path / "runs.csv", extended_table())

    def train(*flags: str) -> subprocess.CompletedProcess[str]:
        return train_cli(data, tmp_path / "m", *flags)

    ok = train("--features", "extended", "--augment", "5")
    assert ok.returncode == 0, ok.stderr
    assert "fault transplant: 54 fault runs onto 3 healthy runs each (of 3)" in ok.stdout
    refused = train("--augment", "2")  # the paper's features
    assert refused.returncode == 2
    assert "--augment needs the extended features" in refused.stderr
