"""TSRF: theta matches beta on held-out data, gating, stage-2 class list, determinism; the other
five models; the bundle round trip and tamper refusal."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier
from sklearn.preprocessing import MinMaxScaler

from hexfault.method.baselines import MODEL_NAMES, PhysicsAppender, make_model, predict_gated
from hexfault.method.evaluation import metrics, split
from hexfault.method.synthetic import generate
from hexfault.method.tsrf import TwoStageRandomForest, kde_threshold


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ds = generate(runs_per_class=3, duration_s=5.0, sample_interval_s=0.05, seed=11)
    sp = split(ds, "random", 0)
    return ds.paper[sp.train], ds.labels[sp.train], ds.paper[sp.test], ds.labels[sp.test]


@pytest.fixture(scope="module")
def fitted(data) -> tuple:
    xtr, ytr, xte, yte = data
    pipe = make_model("TSRF", random_state=3, n_estimators=40, beta=0.2, max_rounds=2)
    pipe.fit(xtr, ytr)
    return pipe, xte, yte


def test_pipeline_shape_and_learned_attributes(fitted) -> None:
    pipe, xte, _ = fitted
    assert [name for name, _ in pipe.steps] == ["scale", "clf"]
    scaler, clf = pipe.steps[0][1], pipe.steps[1][1]
    assert isinstance(scaler, MinMaxScaler) and scaler.feature_range == (-1, 1)
    assert isinstance(clf, TwoStageRandomForest)
    assert clf.classes_.tolist() == list(range(-1, 18))
    assert isinstance(clf.stage1_, RandomForestClassifier)
    assert isinstance(clf.stage2_, RandomForestClassifier)
    assert np.array_equal(clf.stage2_.classes_, clf.classes_)
    assert clf.stage2_.n_features_in_ == 9 + 19
    assert clf.n_features_in_ == 9
    assert 1 <= len(clf.history_) <= 3
    assert 0.0 < clf.theta_ < 1.0
    proba = pipe.predict_proba(xte)
    assert proba.shape == (xte.shape[0], 19)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)


def test_theta_sends_beta_share_of_held_out_rows_to_stage2(fitted) -> None:
    pipe, xte, _ = fitted
    clf = pipe.steps[1][1]
    xs = pipe.steps[0][1].transform(xte)
    share = float(np.mean(clf.stage1_proba(xs).max(axis=1) <= clf.theta_))
    assert abs(share - clf.beta) < 0.05, (share, clf.theta_)
    assert abs(clf.stage2_share_val_ - clf.beta) < 0.05


def test_gated_prediction_uses_stage2_exactly_for_low_confidence(fitted) -> None:
    pipe, xte, _ = fitted
    clf = pipe.steps[1][1]
    xs = pipe.steps[0][1].transform(xte)
    p1 = clf.stage1_proba(xs)
    low = p1.max(axis=1) <= clf.theta_
    assert 0 < low.sum() < low.size
    pred, conf, stage = clf.predict_gated(xs)
    assert np.array_equal(stage == 2, low)
    p2 = clf.stage2_proba(xs[low], p1[low])
    assert np.array_equal(pred[low], clf.classes_[p2.argmax(axis=1)])
    assert np.array_equal(pred[~low], clf.classes_[p1[~low].argmax(axis=1)])
    np.testing.assert_array_equal(conf[low], p2.max(axis=1))
    np.testing.assert_array_equal(conf[~low], p1[~low].max(axis=1))
    assert np.all(conf[~low] > clf.theta_)
    # The pipeline-level helper and predict() agree with the gate.
    pp, pc, ps = predict_gated(pipe, xte)
    assert np.array_equal(pp, pred) and np.array_equal(ps, stage)
    assert np.array_equal(pipe.predict(xte), pred)


def test_stage2_differs_from_stage1_somewhere(fitted) -> None:
    # Otherwise the gate would be untestable: stage 2 must be a different model.
    pipe, xte, _ = fitted
    clf = pipe.steps[1][1]
    xs = pipe.steps[0][1].transform(xte)
    p1 = clf.stage1_proba(xs)
    p2 = clf.stage2_proba(xs, p1)
    assert np.any(p1.argmax(axis=1) != p2.argmax(axis=1))


def test_same_seed_same_model_different_seed_different(data) -> None:
    xtr, ytr, xte, _ = data
    kw = {"n_estimators": 8, "max_rounds": 1}
    a = make_model("TSRF", random_state=5, **kw).fit(xtr, ytr).predict_proba(xte)
    b = make_model("TSRF", random_state=5, **kw).fit(xtr, ytr).predict_proba(xte)
    c = make_model("TSRF", random_state=6, **kw).fit(xtr, ytr).predict_proba(xte)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_resampling_that_drops_classes_keeps_every_class() -> None:
    y = np.repeat(np.arange(-1, 18), 10)
    clf = TwoStageRandomForest(alpha=50.0)
    clf.classes_ = np.unique(y)
    eps = (y == 3).astype(float)  # only class-3 samples are "errors": the draw is ~all class 3
    idx = clf._resample(eps, y, np.random.default_rng(0))
    assert np.array_equal(np.unique(y[idx]), clf.classes_)


def test_heavy_feedback_still_gives_full_stage2_classes(data) -> None:
    xtr, ytr, _, _ = data
    clf = TwoStageRandomForest(n_estimators=5, alpha=40.0, max_rounds=3, patience=10)
    clf.fit(MinMaxScaler((-1, 1)).fit_transform(xtr), ytr)
    assert np.array_equal(clf.stage2_.classes_, clf.classes_)
    assert len(clf.history_) == 4


def test_invalid_parameters_and_inputs_raise(data) -> None:
    xtr, ytr, _, _ = data
    for bad in ({"beta": 0.0}, {"beta": 1.5}, {"n_folds": 1}, {"alpha": -1.0}):
        with pytest.raises(ValueError):
            TwoStageRandomForest(n_estimators=2, **bad).fit(xtr, ytr)
    with pytest.raises(ValueError):
        TwoStageRandomForest(n_estimators=2).fit(xtr[:5], np.array([0, 0, 0, 0, 1]))
    fitted = TwoStageRandomForest(n_estimators=2, max_rounds=0).fit(xtr, ytr)
    with pytest.raises(ValueError):
        fitted.predict(xtr[:, :5])
    with pytest.raises(ValueError):
        fitted.predict(np.full((2, 9), np.nan))


def test_kde_threshold_hits_beta_on_continuous_data() -> None:
    conf = np.random.default_rng(0).beta(5, 2, size=4000)
    theta, kde = kde_threshold(conf, 0.1)
    assert kde is not None
    assert abs(np.mean(conf <= theta) - 0.1) < 0.02
    theta_c, kde_c = kde_threshold(np.full(10, 0.7), 0.1)
    assert kde_c is None and theta_c == pytest.approx(0.7)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_learns_something(data, name: str) -> None:
    xtr, ytr, xte, yte = data
    params = {"n_estimators": 10} if name in ("SGRF", "PFRF", "TSRF") else {}
    pipe = make_model(name, random_state=0, **params).fit(xtr, ytr)
    assert pipe.steps[-2][0] == "scale"
    acc = metrics(yte, pipe.predict(xte))["accuracy"]
    assert acc > 3 / 19, f"{name} at chance: {acc}"  # 19 balanced classes: chance ~0.053
    proba = pipe.predict_proba(xte)
    assert proba.shape[1] == 19


def test_pfrf_appends_five_physics_columns(data) -> None:
    xtr, ytr, _, _ = data
    pipe = make_model("PFRF", n_estimators=3).fit(xtr, ytr)
    assert isinstance(pipe.steps[0][1], PhysicsAppender)
    assert pipe.steps[-1][1].n_features_in_ == 14
    with pytest.raises(ValueError):
        make_model("XGB")


def test_metrics_on_hand_made_predictions() -> None:
    y = np.array([-1, -1, 0, 0, 1, 1])
    p = np.array([-1, 0, 0, 0, 1, -1])
    m = metrics(y, p)
    assert m["accuracy"] == pytest.approx(4 / 6)
    # One-vs-rest: healthy sens 1/2 spec 3/4; class 0 sens 1 spec 3/4; class 1 sens 1/2 spec 1.
    assert m["sensitivity"] == pytest.approx((0.5 + 1 + 0.5) / 3)
    assert m["specificity"] == pytest.approx((0.75 + 0.75 + 1.0) / 3)
    assert m["detection_sensitivity"] == pytest.approx(3 / 4)  # one fault called healthy
    assert m["detection_specificity"] == pytest.approx(1 / 2)  # one healthy called a fault
    assert m["per_class_recall"]["0"] == 1.0 and m["per_class_recall"]["5"] is None
    assert len(m["classes_absent"]) == 16
    assert np.asarray(m["confusion"]).sum() == 6


# ------------------------------------------------------------------------------ bundle
def test_bundle_round_trip_gives_identical_predictions_and_tamper_is_refused(
    tmp_path: Path,
) -> None:
    from hexfault.cli.method import train_bundle
    from hexfault.errors import BundleError
    from hexfault.inference.bundle import load_bundle
    from hexfault.method.dataset import feature_matrix, load_csv, write_csv

    ds = load_csv(write_csv(tmp_path / "d.csv", generate(2, 3.0, 0.05, seed=4)))
    out = tmp_path / "model"
    res = train_bundle(ds, out, seed=1, n_estimators=12)
    assert res["theta"] > 0
    bundle = load_bundle(out)
    assert bundle.feature_set == "paper" and bundle.classes.tolist() == list(range(-1, 18))
    assert bundle.sample_interval_s == 0.05
    assert bundle.manifest["train_data_sha256"] == ds.sha256
    # Refit the same model in memory: same seed and data -> the same forests (train_bundle
    # validates on whole runs and refits stage 1 on all of them).
    pipe = make_model("TSRF", random_state=1, n_estimators=12, refit_stage1=True).fit(
        ds.paper, ds.labels, clf__groups=ds.run)
    x = feature_matrix(generate(1, 3.0, 0.05, seed=99), "paper")
    assert bundle.theta == pipe.steps[-1][1].theta_
    for got, want in zip(bundle.predict(x), predict_gated(pipe, x), strict=True):
        assert np.array_equal(got, want)

    # A flipped byte in a forest file is refused.
    forest_file = sorted((out / "stage2").iterdir())[0]
    raw = bytearray(forest_file.read_bytes())
    raw[-1] ^= 0xFF
    forest_file.write_bytes(bytes(raw))
    with pytest.raises(BundleError):
        load_bundle(out)
    raw[-1] ^= 0xFF
    forest_file.write_bytes(bytes(raw))
    load_bundle(out)
    # An edited manifest (theta lowered to send nothing to stage 2) is refused.
    mpath = out / "manifest.json"
    manifest = json.loads(mpath.read_text())
    manifest["theta"] = 0.0
    mpath.write_text(json.dumps(manifest))
    with pytest.raises(BundleError):
        load_bundle(out)


def test_tsrf_passes_scikit_learn_estimator_checks() -> None:
    import warnings

    from sklearn.utils.estimator_checks import check_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_estimator(TwoStageRandomForest(n_estimators=3, max_rounds=1))


def test_group_validation_holds_out_whole_groups() -> None:
    from hexfault.method.tsrf import _group_validation

    ds = generate(runs_per_class=5, duration_s=1.0, sample_interval_s=0.05, seed=6)
    tr, va = _group_validation(ds.labels, ds.run, 0.2, seed=0)
    assert not set(ds.run[tr]) & set(ds.run[va])
    assert len(set(ds.run[va])) == 19  # one of five runs per class
    assert set(ds.labels[tr]) == set(range(-1, 18))
    # Too few groups (or none) -> None: the caller splits rows instead.
    assert _group_validation(ds.labels, np.zeros(len(ds)), 0.2, 0) is None
    assert _group_validation(ds.labels, None, 0.2, 0) is None


def test_fit_with_groups_uses_them_and_keeps_the_contract(data) -> None:
    ds = generate(runs_per_class=3, duration_s=2.0, sample_interval_s=0.05, seed=12)
    pipe = make_model("TSRF", random_state=0, n_estimators=6, max_rounds=1)
    pipe.fit(ds.paper, ds.labels, clf__groups=ds.run)
    clf = pipe.steps[-1][1]
    assert clf.validation_split_ == "whole groups"
    assert np.array_equal(clf.stage2_.classes_, clf.classes_)
    plain = make_model("TSRF", random_state=0, n_estimators=6, max_rounds=1)
    assert plain.fit(ds.paper, ds.labels).steps[-1][1].validation_split_ == "stratified rows"
    with pytest.raises(ValueError):
        make_model("TSRF", n_estimators=2).fit(ds.paper, ds.labels, clf__groups=ds.run[:5])


def test_refit_stage1_fits_stage1_on_every_row_and_keeps_theta() -> None:
    # The validation runs calibrate theta and pick stage 2's round; with refit_stage1 the
    # stage-1 forest that ships is then fitted on all rows (a bootstrap of n rows has total
    # weight n at every tree's root), theta and stage 2 unchanged.
    ds = generate(runs_per_class=3, duration_s=2.0, sample_interval_s=0.05, seed=12)
    fits = {}
    for refit in (False, True):
        pipe = make_model("TSRF", random_state=0, n_estimators=4, max_rounds=1,
                          refit_stage1=refit)
        fits[refit] = pipe.fit(ds.paper, ds.labels, clf__groups=ds.run).steps[-1][1]
    root = {k: c.stage1_.estimators_[0].tree_.weighted_n_node_samples[0] for k, c in fits.items()}
    assert root[True] == len(ds) > root[False]
    assert fits[True].theta_ == fits[False].theta_
    assert fits[True].best_round_ == fits[False].best_round_


def test_lda_components_add_discriminant_inputs_to_both_stages() -> None:
    # Three classes that differ by 0.3 (a third of the noise) in each of 20 features, with
    # alternating signs: one discriminant direction holds all of it, no single feature does.
    rng = np.random.default_rng(4)
    w = np.where(np.arange(20) % 2 == 0, 0.3, -0.3)

    def draw(n: int) -> tuple[np.ndarray, np.ndarray]:
        y = rng.integers(-1, 2, size=n)
        return rng.normal(size=(n, 20)) + np.outer(y, w), y

    X, y = draw(1200)
    Xte, yte = draw(1200)
    plain = TwoStageRandomForest(n_estimators=30, random_state=0).fit(X, y)
    lda = TwoStageRandomForest(n_estimators=30, random_state=0, lda_components=2).fit(X, y)
    assert plain.projection_coef_ is None and plain.stage1_.n_features_in_ == 20
    assert lda.projection_coef_.shape == (20, 2) and lda.projection_offset_.shape == (2,)
    assert lda.stage1_.n_features_in_ == 22 and lda.stage2_.n_features_in_ == 22 + 3
    assert lda.n_features_in_ == 20  # the caller still passes the 20 features
    # Centred on the training rows: the projected training mean is ~0.
    z = lda._augment(X)[:, 20:]
    assert np.allclose(z.mean(axis=0), 0.0, atol=0.1)
    acc_plain = float(np.mean(plain.predict(Xte) == yte))
    acc_lda = float(np.mean(lda.predict(Xte) == yte))
    # Measured 0.571 against 0.648 (seed 4).
    assert acc_lda > acc_plain + 0.04, (acc_plain, acc_lda)
    again = TwoStageRandomForest(n_estimators=30, random_state=0, lda_components=2).fit(X, y)
    assert np.array_equal(again.predict_proba(Xte), lda.predict_proba(Xte))


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_lda_components_must_be_a_non_negative_int(data, bad) -> None:
    xtr, ytr, _, _ = data
    with pytest.raises(ValueError, match="lda_components must be an int >= 0"):
        TwoStageRandomForest(n_estimators=5, lda_components=bad).fit(xtr, ytr)


def test_lda_components_beyond_the_classes_are_refused() -> None:
    X = np.random.default_rng(0).normal(size=(200, 6))
    y = np.repeat([0, 1, 2, 3], 50)
    with pytest.raises(ValueError, match=r"at most min\(n_classes - 1, n_features\) = 3"):
        TwoStageRandomForest(n_estimators=5, lda_components=4).fit(X, y)


def test_lda_out_of_fold_p1_uses_directions_fitted_without_the_scored_rows(monkeypatch) -> None:
    # Stage 2 learns from out-of-fold P1; if the fold forests split on directions fitted with
    # the held-out rows' labels, that P1 is more confident than P1 on new walks.
    from hexfault.method import tsrf as tsrf_mod

    calls: list[np.ndarray] = []
    real = tsrf_mod._lda_directions

    def spy(x: np.ndarray, y: np.ndarray, k: int):
        calls.append(x.copy())
        return real(x, y, k)

    monkeypatch.setattr(tsrf_mod, "_lda_directions", spy)
    rng = np.random.default_rng(2)
    X = rng.normal(size=(600, 8))
    y = np.repeat([0, 1, 2], 200)
    TwoStageRandomForest(n_estimators=5, max_rounds=0, n_folds=3, random_state=0,
                         lda_components=2).fit(X, y)
    # One fit on the training split, then one per fold on that fold's rows only.
    train, folds = calls[0], calls[1:]
    assert len(folds) == 3
    rows = {r.tobytes() for r in train}
    held_out = 0
    for f in folds:
        assert f.shape[0] < train.shape[0] and {r.tobytes() for r in f} <= rows
        held_out += train.shape[0] - f.shape[0]
    assert held_out == train.shape[0]  # every training row scored by exactly one fold


def test_lda_directions_do_not_depend_on_the_blas_thread_count() -> None:
    # The directions are part of the model's identity (bundle model_id); a threaded BLAS sums
    # in an order that depends on the thread count.
    from threadpoolctl import threadpool_limits

    from hexfault.method.tsrf import _lda_directions

    rng = np.random.default_rng(3)
    X = rng.normal(size=(6000, 100)) @ rng.normal(size=(100, 100))
    y = rng.integers(0, 19, size=6000)
    got = []
    for n in (1, 2):
        with threadpool_limits(limits=n):
            got.append(_lda_directions(X, y, 18))
    assert np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[0][1], got[1][1])
