"""CompactForest gives scikit-learn's predict_proba on forests of many shapes."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier
from sklearn.tree import DecisionTreeClassifier

from hexfault.inference import forest as forest_mod
from hexfault.inference.forest import CompactForest, round_down_float32

BACKENDS = ["numpy"] + (["numba"] if forest_mod.NUMBA_AVAILABLE else [])
TOL = 1e-12  # documented bound; in practice the results are bitwise equal


def _data(n: int, d: int, n_classes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    # Labels depend on the features plus noise, so trees are deep and leaves impure.
    score = X[:, 0] + 0.5 * X[:, 1 % d] ** 2 + rng.normal(scale=0.7, size=n)
    y = np.digitize(score, np.quantile(score, np.linspace(0, 1, n_classes + 1)[1:-1])) - 1
    return X, y


def _assert_same(cf: CompactForest, model: object, X: np.ndarray) -> None:
    ref = model.predict_proba(X)
    for backend in BACKENDS:
        cf.backend = backend
        got = cf.predict_proba(X)
        assert got.shape == ref.shape
        assert np.array_equal(np.argmax(got, axis=1), np.argmax(ref, axis=1)), backend
        assert np.max(np.abs(got - ref)) <= TOL, backend
        # one-row path == batch path, row by row
        for i in range(0, X.shape[0], max(1, X.shape[0] // 25)):
            assert np.array_equal(cf.predict_proba_one(X[i]), got[i]), (backend, i)


SHAPES = [
    dict(n_estimators=7, random_state=0),  # fully grown
    dict(n_estimators=5, max_depth=3, random_state=1),
    dict(n_estimators=5, max_depth=1, random_state=2),  # stumps
    dict(n_estimators=4, max_leaf_nodes=9, random_state=3),  # best-first builder
    dict(n_estimators=4, min_samples_leaf=7, max_features=None, random_state=4),
    dict(n_estimators=4, min_samples_split=10**6, random_state=5),  # single-node trees
    dict(n_estimators=4, bootstrap=False, random_state=6),
]


@pytest.mark.parametrize("n_classes", [2, 5, 19])
@pytest.mark.parametrize("params", SHAPES, ids=lambda p: ",".join(f"{k}={v}" for k, v in p.items()))
def test_random_forest_shapes(n_classes: int, params: dict) -> None:
    X, y = _data(400, 6, n_classes, seed=n_classes)
    y = y - 1  # labels -1..n-2 like the project's (-1 healthy)
    rf = RandomForestClassifier(**params).fit(X, y)
    cf = CompactForest.from_sklearn(rf)
    assert list(cf.classes) == list(rf.classes_)
    assert cf.n_trees == len(rf.estimators_) and cf.n_features == 6
    Xt, _ = _data(300, 6, n_classes, seed=99)
    _assert_same(cf, rf, Xt)
    if params.get("min_samples_split") == 10**6:
        assert np.all(cf.kind != 0)  # every tree is one leaf


def test_classes_missing_from_bootstrap_and_sample_weights() -> None:
    rng = np.random.default_rng(7)
    X = rng.normal(size=(300, 4))
    y = rng.integers(0, 4, 300)
    y[:3] = [10, 11, 12]  # three one-sample classes: absent from most bootstrap samples
    w = rng.uniform(0.1, 3.0, 300)
    rf = RandomForestClassifier(n_estimators=9, random_state=0).fit(X, y, sample_weight=w)
    cf = CompactForest.from_sklearn(rf)
    assert cf.n_classes == 7
    _assert_same(cf, rf, rng.normal(size=(200, 4)))
    _assert_same(cf, rf, X[:10])  # the rare classes' own rows


def test_extra_trees_and_class_weight() -> None:
    X, y = _data(300, 5, 6, seed=3)
    et = ExtraTreesClassifier(n_estimators=6, class_weight="balanced", random_state=0).fit(X, y)
    _assert_same(CompactForest.from_sklearn(et), et, _data(200, 5, 6, seed=4)[0])


def test_values_at_and_around_thresholds() -> None:
    X, y = _data(500, 4, 5, seed=11)
    rf = RandomForestClassifier(n_estimators=6, random_state=0).fit(X, y)
    cf = CompactForest.from_sklearn(rf)
    rows = []
    base = np.zeros(4)
    for est in rf.estimators_:
        t = est.tree_
        for node in np.flatnonzero(t.children_left != -1)[:40]:
            t64 = float(t.threshold[node])
            t32 = np.float32(t64)
            for v in (
                t64,
                np.nextafter(t64, np.inf),
                np.nextafter(t64, -np.inf),
                float(t32),
                float(np.nextafter(t32, np.float32(np.inf))),
                float(np.nextafter(t32, np.float32(-np.inf))),
                # float64 values whose float32 rounding lands on the other side of t64
                float(round_down_float32(np.array([t64]))[0]) + 1e-12,
            ):
                r = base.copy()
                r[t.feature[node]] = v
                rows.append(r)
    Xt = np.array(rows)
    _assert_same(cf, rf, Xt)
    # the rounding rule itself: x32 <= t64 iff x32 <= round_down(t64)
    t64 = np.random.default_rng(0).normal(size=10_000)
    t32 = round_down_float32(t64)
    assert np.all(t32.astype(np.float64) <= t64)
    assert np.all(np.nextafter(t32, np.float32(np.inf)).astype(np.float64) > t64)


def test_nan_routed_like_sklearn_with_and_without_missing_at_fit() -> None:
    rng = np.random.default_rng(5)
    X, y = _data(400, 5, 4, seed=5)
    Xt = rng.normal(size=(300, 5))
    Xt[rng.random(Xt.shape) < 0.25] = np.nan
    Xt[0] = np.nan
    # Trained without missing values: NaN goes to the child with more training samples.
    rf = RandomForestClassifier(n_estimators=6, random_state=0).fit(X, y)
    _assert_same(CompactForest.from_sklearn(rf), rf, Xt)
    # Trained with missing values: NaN follows the side learned at fit time.
    Xm = X.copy()
    Xm[rng.random(Xm.shape) < 0.2] = np.nan
    rfm = RandomForestClassifier(n_estimators=6, random_state=0).fit(Xm, y)
    cfm = CompactForest.from_sklearn(rfm)
    assert cfm.missing_left.any() and not cfm.missing_left.all()
    _assert_same(cfm, rfm, Xt)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_input_is_a_clear_value_error(backend: str) -> None:
    X, y = _data(100, 3, 3, seed=0)
    cf = CompactForest.from_sklearn(
        RandomForestClassifier(n_estimators=2, random_state=0).fit(X, y), backend=backend
    )
    with pytest.raises(ValueError, match="inf"):
        cf.predict_proba(np.array([[0.0, np.inf, 0.0]]))
    with pytest.raises(ValueError, match="inf"):
        cf.predict_proba_one(np.array([0.0, -np.inf, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        cf.predict_proba(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="shape"):
        cf.predict_proba_one(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="numeric"):
        cf.predict_proba(np.array([["a", "b", "c"]]))
    assert cf.predict_proba(np.zeros((0, 3))).shape == (0, 3)
    # float32 and int inputs are accepted and give scikit-learn's answer
    Xi = np.arange(12).reshape(4, 3)
    assert np.array_equal(cf.predict_proba(Xi), cf.predict_proba(Xi.astype(np.float32)))


def test_list_of_trees_with_different_classes() -> None:
    rng = np.random.default_rng(2)
    X = rng.normal(size=(200, 3))
    t1 = DecisionTreeClassifier(random_state=0).fit(X, rng.integers(0, 3, 200))
    t2 = DecisionTreeClassifier(max_depth=4, random_state=0).fit(X, rng.integers(1, 5, 200))
    cf = CompactForest.from_sklearn([t1, t2])
    assert list(cf.classes) == [0, 1, 2, 3, 4]
    Xt = rng.normal(size=(100, 3))
    expected = np.zeros((100, 5))
    expected[:, 0:3] += t1.predict_proba(Xt)
    expected[:, 1:5] += t2.predict_proba(Xt)
    expected /= 2
    for backend in BACKENDS:
        cf.backend = backend
        assert np.max(np.abs(cf.predict_proba(Xt) - expected)) <= TOL


def test_leaves_are_compact() -> None:
    X, y = _data(2000, 6, 19, seed=1)
    rf = RandomForestClassifier(n_estimators=5, random_state=0).fit(X, y)
    cf = CompactForest.from_sklearn(rf)
    n_leaves = sum(int(e.tree_.n_leaves) for e in rf.estimators_)
    assert cf.n_nodes == sum(int(e.tree_.node_count) for e in rf.estimators_)
    assert int((cf.kind == 1).sum()) + cf.leaf_ptr.shape[0] - 1 == n_leaves
    dense_value_bytes = sum(e.tree_.value.nbytes for e in rf.estimators_)
    assert cf.nbytes < 0.15 * dense_value_bytes
