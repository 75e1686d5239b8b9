"""The paper's slope formulas on a hand-checked trajectory, the physics features, offline ==
online, and feature sets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexfault.errors import DataFormatError
from hexfault.features.paper import (
    PAPER_COLUMNS,
    PHYSICS_COLUMNS,
    OnlinePaperFeaturizer,
    feature_columns,
    paper_rows,
    physics_features,
)
from hexfault.method.dataset import Dataset, feature_matrix

# Three positions (X, Y, Z) in m, differences chosen to be exact in binary.
POS = np.array([[1.0, 0.5, 2.0], [1.5, 0.75, 2.25], [1.5, 0.5, 3.0]])


def test_slopes_match_hand_computation() -> None:
    rows = paper_rows(POS)
    assert rows.shape == (2, 9)
    # Row 0: dX = 0.5, dZ = 0.25.
    expected0 = [1.0, 0.5, 2.0, 0.5, 2.0, -4.0, -2.0, 0.5, -0.25]
    assert rows[0].tolist() == expected0
    # Row 1: dX = 0, dZ = 0.75 -> slop(1/x) = -1/0 = -inf, slop(z/x) = 0.75/0 = +inf.
    r1 = rows[1]
    assert r1[:4].tolist() == [1.5, 0.75, 2.25, 0.0]
    assert r1[4] == 0.0  # dX / dZ
    assert r1[5] == pytest.approx(-1 / 0.75)
    assert r1[6] == -math.inf
    assert r1[7] == math.inf
    assert r1[8] == -0.75


def test_zero_over_zero_is_nan() -> None:
    rows = paper_rows(np.array([[0.0, 0.1, 0.0], [0.0, 0.2, 0.0]]))
    assert math.isnan(rows[0, PAPER_COLUMNS.index("slop(x/z)")])
    assert math.isnan(rows[0, PAPER_COLUMNS.index("slop(z/x)")])


def test_physics_features_match_table1_formulas() -> None:
    row = paper_rows(POS)[:1]
    phys = physics_features(row)
    assert phys.shape == (1, 5)
    x, y, z, sx, sxz, s1z, s1x, szx, sz = row[0]
    eps = 1e-6
    assert phys[0, 0] == pytest.approx(0.5 * (2.0**2 + 0.5**2))  # 2.125
    assert phys[0, 1] == pytest.approx(-2.0 / (-4.0 + eps))
    assert phys[0, 2] == pytest.approx(0.5 * 2.0 / (1.0 + 0.25 + eps))
    assert phys[0, 3] == pytest.approx(math.exp(-abs(0.5 - (-0.25))))
    assert phys[0, 4] == pytest.approx(math.atan2(0.5, math.sqrt(1.0 + 4.0)))


def test_online_equals_offline_byte_for_byte() -> None:
    rng = np.random.default_rng(42)
    pos = np.cumsum(rng.normal(0.004, 0.003, size=(500, 3)), axis=0)
    pos[100] = pos[99]  # a stationary step: infinities must match too
    offline = paper_rows(pos)
    f = OnlinePaperFeaturizer()
    out = [f.push(*p) for p in pos]
    assert out[0] is None
    online = np.vstack(out[1:])
    assert online.tobytes() == offline.tobytes()
    assert f.rows_emitted == 499
    f.reset()
    assert f.push(*pos[0]) is None


def test_bad_shapes_raise() -> None:
    with pytest.raises(DataFormatError):
        paper_rows(np.zeros((4, 2)))
    with pytest.raises(DataFormatError):
        physics_features(np.zeros((4, 8)))
    assert paper_rows(np.zeros((1, 3))).shape == (0, 9)


def test_feature_sets() -> None:
    ds = Dataset(labels=[-1, 0, 1], paper=paper_rows(np.vstack([POS, [[2.0, 0.5, 3.5]]])))
    assert feature_columns("paper") == list(PAPER_COLUMNS)
    assert feature_columns("paper+physics") == list(PAPER_COLUMNS) + list(PHYSICS_COLUMNS)
    assert feature_matrix(ds, "paper").shape == (3, 9)
    both = feature_matrix(ds, "paper+physics")
    assert both.shape == (3, 14)
    assert both[:, 9:].tobytes() == physics_features(ds.paper).tobytes()
    with pytest.raises(DataFormatError, match="unknown feature set"):
        feature_columns("nope")
    # The paper-only table has no extended columns: a clear error, not a crash.
    with pytest.raises(DataFormatError):
        feature_matrix(ds, "extended")
