"""The model bundle: round trip with identical predictions, halves, refusal of bad bundles."""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexfault.errors import BundleError
from hexfault.inference import bundle as bundle_mod
from hexfault.inference.bundle import (
    BUNDLE_SCHEMA,
    BUNDLE_VERSION,
    PLAIN_VERSION,
    Stage1Decision,
    load_bundle,
    load_stage1,
    load_stage2,
    save_bundle,
)
from hexfault.inference.forest import NUMBA_AVAILABLE
from hexfault.method.baselines import make_model, predict_gated
from hexfault.method.tsrf import TwoStageRandomForest

COLUMNS = [f"f{i}" for i in range(6)]


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 6)) * np.array([1, 10, 0.1, 100, 1, 5]) + 3.0
    score = X[:, 0] + X[:, 1] / 10 + rng.normal(scale=0.8, size=n)
    y = np.digitize(score, np.quantile(score, np.linspace(0, 1, 8)[1:-1])) - 1  # -1..5
    return X, y


@pytest.fixture(scope="module")
def pipeline():
    X, y = _data(900, 0)
    model = make_model("TSRF", random_state=0, n_estimators=8, max_rounds=1, n_folds=2,
                       beta=0.3)
    return model.fit(X, y)


@pytest.fixture(scope="module")
def saved(pipeline, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("b") / "model"
    return save_bundle(path, pipeline, feature_set="test", feature_columns=COLUMNS,
                       sample_interval_s=0.02, train_data_sha256="ab" * 32,
                       metrics={"accuracy": np.float64(0.5), "nan": float("nan")},
                       extra={"note": "unit test"})


def _copy(saved: Path, tmp_path: Path, parts: tuple[str, ...] = ("stage1", "stage2")) -> Path:
    dst = tmp_path / "copy"
    dst.mkdir()
    shutil.copy(saved / "manifest.json", dst / "manifest.json")
    for part in parts:
        shutil.copytree(saved / part, dst / part)
    return dst


def test_manifest_contents(saved: Path, pipeline) -> None:
    m = json.loads((saved / "manifest.json").read_text())
    clf = pipeline.named_steps["clf"]
    # Without a discriminant projection a bundle stays version 2 (older releases read it).
    assert m["schema"] == BUNDLE_SCHEMA and m["version"] == PLAIN_VERSION == 2
    assert "projection" not in m
    assert m["classes"] == [int(c) for c in clf.classes_]
    assert m["theta"] == float(clf.theta_) and m["beta"] == 0.3
    assert m["feature_columns"] == COLUMNS and m["feature_set"] == "test"
    assert m["scaler"]["min"] == list(pipeline.named_steps["scale"].min_)
    assert m["sample_interval_s"] == 0.02 and m["train_data_sha256"] == "ab" * 32
    assert {"hexfault", "scikit-learn", "numpy", "python"} <= set(m["library_versions"])
    assert m["metrics"] == {"accuracy": 0.5, "nan": None}
    assert len(m["model_id"]) == 16 and m["created_utc"]
    assert all(k.startswith(("stage1/", "stage2/")) for k in m["files"])
    # no pickles anywhere: only JSON and .npy written with allow_pickle=False
    for p in saved.rglob("*"):
        if p.suffix == ".npy":
            np.load(p, allow_pickle=False)
        elif p.is_file():
            assert p.suffix == ".json"


def test_round_trip_identical_predictions(saved: Path, pipeline) -> None:
    b = load_bundle(saved)
    X, _ = _data(600, 1)
    ref_pred, ref_conf, ref_stage = predict_gated(pipeline, X)
    pred, conf, stage = b.predict(X)
    assert np.array_equal(pred, ref_pred)
    assert np.array_equal(stage, ref_stage)
    assert np.max(np.abs(conf - ref_conf)) <= 1e-12
    assert 0 < (stage == 2).mean() < 1  # both stages exercised
    clf = pipeline.named_steps["clf"]
    xs = pipeline.named_steps["scale"].transform(X)
    p1_ref = clf.stage1_proba(xs)
    assert np.array_equal(b.stage1.scale(X), xs)  # bitwise, same arithmetic as the scaler
    assert np.max(np.abs(b.stage1.proba(xs) - p1_ref)) <= 1e-12
    assert np.max(np.abs(b.stage2.proba(xs, p1_ref) - clf.stage2_proba(xs, p1_ref))) <= 1e-12
    assert b.model_id == json.loads((saved / "manifest.json").read_text())["model_id"]
    assert b.sample_interval_s == 0.02 and b.feature_columns == COLUMNS


@pytest.mark.parametrize("backend", ["numpy"] + (["numba"] if NUMBA_AVAILABLE else []))
def test_decide_one_matches_batch(saved: Path, pipeline, monkeypatch, backend: str) -> None:
    monkeypatch.setenv("HEXFAULT_FOREST_BACKEND", backend)
    s1, s2 = load_stage1(saved), load_stage2(saved)
    assert s1.forest.backend == backend and s2.forest.backend == backend
    X, _ = _data(120, 2)
    ref_pred, ref_conf, ref_stage = predict_gated(pipeline, X)
    for i in range(X.shape[0]):
        d = s1.decide_one(X[i])
        assert isinstance(d, Stage1Decision)
        assert d.escalate == (ref_stage[i] == 2)
        if d.escalate:
            label, conf = s2.decide_one(d.xs, d.p1)
        else:
            label, conf = d.label, d.confidence
        assert label == ref_pred[i] and abs(conf - ref_conf[i]) <= 1e-12


def test_halves_load_alone(saved: Path, tmp_path: Path) -> None:
    only1 = _copy(saved, tmp_path, ("stage1",))
    s1 = load_stage1(only1)
    assert s1.decide_one(np.zeros(6)).p1.shape == (7,)
    with pytest.raises(BundleError, match=r"stage2.*missing"):
        load_stage2(only1)
    with pytest.raises(BundleError, match="missing"):
        load_bundle(only1)
    shutil.rmtree(only1)
    only2 = _copy(saved, tmp_path, ("stage2",))
    s2 = load_stage2(only2)
    assert s2.decide_one(np.zeros(6), np.full(7, 1 / 7))[0] in s2.classes
    with pytest.raises(BundleError, match=r"stage1.*missing"):
        load_stage1(only2)


def test_hot_path_bad_input_value_errors(saved: Path) -> None:
    s1, s2 = load_stage1(saved), load_stage2(saved)
    for bad in (np.zeros(5), np.zeros((1, 6)), np.zeros(7)):
        with pytest.raises(ValueError, match="shape"):
            s1.decide_one(bad)
    for v in (np.nan, np.inf, -np.inf):
        x = np.zeros(6)
        x[3] = v
        with pytest.raises(ValueError, match="non-finite"):
            s1.decide_one(x)
    with pytest.raises(ValueError, match="non-finite"):
        s1.decide_one(np.full(6, 1e308))  # finite raw value, infinite after scaling
    with pytest.raises(ValueError, match="non-finite"):
        s2.decide_one(np.zeros(6), np.array([np.nan] + [0.0] * 6))
    with pytest.raises(ValueError, match="shape"):
        s2.decide_one(np.zeros(6), np.zeros(6))
    b = load_bundle(saved)
    with pytest.raises(ValueError, match="NaN"):
        b.predict(np.full((2, 6), np.nan))


def _edit_manifest(path: Path, **changes) -> None:
    m = json.loads((path / "manifest.json").read_text())
    m.update(changes)
    (path / "manifest.json").write_text(json.dumps(m))


def test_tampered_or_unknown_bundles_refused(saved: Path, tmp_path: Path) -> None:
    b = _copy(saved, tmp_path)
    _edit_manifest(b, theta=0.01)  # a quiet change of the gate
    with pytest.raises(BundleError, match="model_id"):
        load_stage1(b)
    _edit_manifest(b, version=BUNDLE_VERSION + 1)
    with pytest.raises(BundleError, match=f"unsupported bundle version {BUNDLE_VERSION + 1}"):
        load_bundle(b)
    _edit_manifest(b, schema="other", version=BUNDLE_VERSION)
    with pytest.raises(BundleError, match="not a hexfault-bundle"):
        load_bundle(b)
    (b / "manifest.json").write_text('{"schema": "hexfault-bundle", ')
    with pytest.raises(BundleError, match="unreadable"):
        load_bundle(b)
    (b / "manifest.json").unlink()
    with pytest.raises(BundleError, match=r"manifest\.json is missing"):
        load_bundle(b)


def test_feature_schema_mismatch_refused(saved: Path, tmp_path: Path) -> None:
    b = _copy(saved, tmp_path)
    m = json.loads((b / "manifest.json").read_text())
    m["feature_schema_version"] = 999
    m["model_id"] = bundle_mod._content_id(m)  # consistent manifest, other feature schema
    (b / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="feature schema version 999"):
        load_bundle(b)


@pytest.mark.parametrize("victim", ["stage1/forest.nodes.npy", "stage2/forest.json",
                                    "stage1/forest.leaf_prob.npy"])
def test_corrupted_or_truncated_files_refused(saved: Path, tmp_path: Path, victim: str) -> None:
    b = _copy(saved, tmp_path)
    p = b / victim
    raw = bytearray(p.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    p.write_bytes(bytes(raw))
    with pytest.raises(BundleError, match=victim.replace(".", r"\.") + ".*SHA-256"):
        load_bundle(b)
    p.write_bytes(bytes(raw[: len(raw) // 3]))
    with pytest.raises(BundleError, match=victim.replace(".", r"\.")):
        load_bundle(b)


def test_save_refuses_wrong_inputs_and_foreign_folder(pipeline, tmp_path: Path) -> None:
    kw = dict(feature_set="t", feature_columns=COLUMNS, sample_interval_s=0.02,
              train_data_sha256="0", metrics={})
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(BundleError, match="refusing to overwrite"):
        save_bundle(foreign, pipeline, **kw)
    assert (foreign / "keep.txt").read_text() == "mine"
    with pytest.raises(BundleError, match="feature columns"):
        save_bundle(tmp_path / "x", pipeline, **{**kw, "feature_columns": ["a"]})
    with pytest.raises(BundleError, match="sample_interval_s"):
        save_bundle(tmp_path / "x", pipeline, **{**kw, "sample_interval_s": 0})
    with pytest.raises(BundleError, match="MinMaxScaler"):
        save_bundle(tmp_path / "x", make_model("SGRF"), **kw)
    # an existing bundle is replaced atomically
    p = save_bundle(tmp_path / "b", pipeline, **kw)
    p2 = save_bundle(tmp_path / "b", pipeline, **kw)
    assert p == p2 and load_bundle(p2).theta == float(pipeline.named_steps["clf"].theta_)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b", "foreign"]


def test_same_model_same_model_id(pipeline, tmp_path: Path) -> None:
    kw = dict(feature_set="t", feature_columns=COLUMNS, sample_interval_s=0.02,
              train_data_sha256="0", metrics={"a": 1})
    a = load_bundle(save_bundle(tmp_path / "a", pipeline, **kw)).model_id
    b = load_bundle(save_bundle(tmp_path / "b", pipeline, **kw)).model_id
    c = load_bundle(save_bundle(tmp_path / "c", pipeline, **{**kw, "metrics": {"a": 2}})).model_id
    assert a == b != c


def test_bundle_small_against_pickle(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(3000, 9))
    y = rng.integers(-1, 18, 3000)  # pure noise: fully grown trees, many leaves
    X[:, 0] += y * 0.3
    model = make_model("TSRF", random_state=0, n_estimators=10, max_rounds=0, n_folds=2)
    model.fit(X, y)
    clf: TwoStageRandomForest = model.named_steps["clf"]
    path = save_bundle(tmp_path / "m", model, feature_set="t",
                       feature_columns=[f"c{i}" for i in range(9)], sample_interval_s=0.1,
                       train_data_sha256="0", metrics={})
    bundle_bytes = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    pickle_bytes = len(pickle.dumps((clf.stage1_, clf.stage2_), protocol=5))
    assert bundle_bytes <= 0.10 * pickle_bytes, (bundle_bytes, pickle_bytes)


def test_fallback_when_numba_cannot_import(saved: Path, pipeline, tmp_path: Path) -> None:
    """A fresh interpreter in which ``import numba`` fails still loads and predicts correctly."""
    X, _ = _data(50, 5)
    np.save(tmp_path / "x.npy", X)
    ref = predict_gated(pipeline, X)
    np.save(tmp_path / "ref.npy", np.stack([ref[0], ref[2]]).astype(np.float64))
    np.save(tmp_path / "refc.npy", ref[1])
    code = f"""
import sys
sys.modules["numba"] = None  # makes "import numba" raise ImportError
import numpy as np
from hexfault.inference import forest
from hexfault.inference.bundle import load_bundle, load_stage1
assert not forest.NUMBA_AVAILABLE and forest.default_backend() == "numpy"
b = load_bundle({str(saved)!r})
X = np.load({str(tmp_path / 'x.npy')!r})
pred, conf, stage = b.predict(X)
ref = np.load({str(tmp_path / 'ref.npy')!r}); refc = np.load({str(tmp_path / 'refc.npy')!r})
assert np.array_equal(pred, ref[0]) and np.array_equal(stage, ref[1])
assert np.max(np.abs(conf - refc)) <= 1e-12
d = load_stage1({str(saved)!r}).decide_one(X[0])
assert d.escalate == (stage[0] == 2)
print("fallback-ok", b.stage1.forest.backend)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "fallback-ok numpy" in out.stdout


class _FakeTSRF:
    """The attributes save_bundle reads, with a stage-1 forest that never saw one class."""

    def __init__(self, stage1, stage2, classes, theta: float) -> None:
        self.stage1_, self.stage2_, self.classes_, self.theta_ = stage1, stage2, classes, theta
        self.beta = 0.2


def test_stage_forest_fitted_on_a_subset_of_classes(tmp_path: Path) -> None:
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import MinMaxScaler

    X, y = _data(600, 4)
    scaler = MinMaxScaler(feature_range=(-1, 1)).fit(X)
    xs = scaler.transform(X)
    classes = np.unique(y)
    keep = y != classes[2]  # stage 1 never sees the third class
    s1 = RandomForestClassifier(n_estimators=5, random_state=0).fit(xs[keep], y[keep])
    p1 = np.zeros((xs.shape[0], classes.shape[0]))
    p1[:, np.searchsorted(classes, s1.classes_)] = s1.predict_proba(xs)
    s2 = RandomForestClassifier(n_estimators=5, random_state=0).fit(np.hstack([xs, p1]), y)
    pipe = Pipeline([("scale", scaler), ("clf", _FakeTSRF(s1, s2, classes, 0.5))])
    path = save_bundle(tmp_path / "m", pipe, feature_set="t", feature_columns=COLUMNS,
                       sample_interval_s=0.02, train_data_sha256="0", metrics={})
    b = load_bundle(path)
    got = b.stage1.proba(xs)
    assert got.shape == p1.shape and np.all(got[:, 2] == 0.0)
    assert np.max(np.abs(got - p1)) <= 1e-12
    assert np.max(np.abs(b.stage2.proba(xs, p1) - s2.predict_proba(np.hstack([xs, p1])))) <= 1e-12


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba path only")
def test_hot_path_takes_readonly_and_strided_rows_without_recompiling(saved: Path) -> None:
    from hexfault.inference import _kernel

    s1, s2 = load_stage1(saved), load_stage2(saved)  # loading warms the kernels
    n1 = len(_kernel.scaled_proba_one.signatures)
    n2 = len(_kernel.stacked_proba_one.signatures)
    X, _ = _data(20, 6)
    ref = [s1.decide_one(x.copy()) for x in X]
    for i, x in enumerate(X):
        ro = np.frombuffer(x.tobytes(), dtype=np.float64)  # read-only, like a decoded payload
        strided = np.repeat(x, 2)[::2]
        for row in (ro, strided, x.astype(np.float32).astype(np.float64)):
            d = s1.decide_one(row)
            assert (d.label, d.confidence) == (ref[i].label, ref[i].confidence)
        ro_xs = np.frombuffer(d.xs.tobytes(), dtype=np.float64)
        ro_p1 = np.frombuffer(d.p1.tobytes(), dtype=np.float64)
        assert s2.decide_one(ro_xs, ro_p1) == s2.decide_one(d.xs, d.p1)
    assert len(_kernel.scaled_proba_one.signatures) == n1
    assert len(_kernel.stacked_proba_one.signatures) == n2


def test_decide_one_is_thread_safe(saved: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    s1 = load_stage1(saved)
    X, _ = _data(400, 7)
    ref = [(d.label, d.confidence) for d in map(s1.decide_one, X)]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda x: (lambda d: (d.label, d.confidence))(s1.decide_one(x)), X))
    assert got == ref


def test_manifest_file_paths_must_stay_inside(saved: Path, tmp_path: Path) -> None:
    b = _copy(saved, tmp_path)
    m = json.loads((b / "manifest.json").read_text())
    m["files"]["stage1/../../outside"] = "0" * 64
    m["model_id"] = bundle_mod._content_id(m)
    (b / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="relative paths inside"):
        load_stage1(b)


def test_stage1_needs_neither_sklearn_nor_scipy(saved: Path) -> None:
    """The robot side loads and runs stage 1 with only numpy (+ numba) installed."""
    code = f"""
import sys
for name in ("sklearn", "scipy"):
    sys.modules[name] = None  # any import of them now fails
import numpy as np
from hexfault.inference.bundle import load_stage1, load_stage2
d = load_stage1({str(saved)!r}).decide_one(np.ones(6))
label, conf = load_stage2({str(saved)!r}).decide_one(d.xs, d.p1)
assert not any(m.startswith(("sklearn", "scipy")) and sys.modules[m] is not None
               for m in sys.modules)
print("ok", d.label, label)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")


def test_unknown_sample_interval_recorded_and_older_bundles_still_load(
    pipeline, saved: Path, tmp_path: Path
) -> None:
    unknown = save_bundle(tmp_path / "unknown", pipeline, feature_set="test",
                          feature_columns=COLUMNS, sample_interval_s=None,
                          train_data_sha256="0", metrics={})
    m = json.loads((unknown / "manifest.json").read_text())
    assert m["version"] == PLAIN_VERSION == 2 and m["sample_interval_s"] is None
    b = load_bundle(unknown)
    assert b.sample_interval_s is None and load_stage1(unknown).sample_interval_s is None
    x = np.random.default_rng(0).normal(size=(5, 6))
    assert b.predict(x)[0].shape == (5,)  # predicting needs no interval
    # A version 1 bundle (written before "unknown" existed) still loads, with its number ...
    old = _copy(saved, tmp_path)
    m1 = json.loads((old / "manifest.json").read_text())
    m1["version"] = 1
    m1["model_id"] = bundle_mod._content_id(m1)
    (old / "manifest.json").write_text(json.dumps(m1))
    assert load_bundle(old).sample_interval_s == 0.02
    # ... but version 1 never said "unknown": a null there is a damaged manifest.
    m1["sample_interval_s"] = None
    m1["model_id"] = bundle_mod._content_id(m1)
    (old / "manifest.json").write_text(json.dumps(m1))
    with pytest.raises(BundleError, match="sample_interval_s must be a positive number"):
        load_bundle(old)


# ---------------------------------------------------------------- discriminant projection
@pytest.fixture(scope="module")
def projected(tmp_path_factory) -> tuple[object, Path]:
    X, y = _data(900, 0)
    model = make_model("TSRF", random_state=0, n_estimators=8, max_rounds=1, n_folds=2,
                       beta=0.3, lda_components=4).fit(X, y)
    path = tmp_path_factory.mktemp("p") / "model"
    save_bundle(path, model, feature_set="test", feature_columns=COLUMNS,
                sample_interval_s=0.02, train_data_sha256="ab" * 32, metrics={})
    return model, path


def test_projected_bundle_is_version_3_and_predicts_like_the_pipeline(projected) -> None:
    model, path = projected
    m = json.loads((path / "manifest.json").read_text())
    assert m["version"] == BUNDLE_VERSION == 3
    assert m["projection"]["components"] == 4 and len(m["projection"]["coef"]) == 6
    assert m["stage1"]["n_features"] == 10 and m["stage2"]["n_features"] == 10 + 7
    clf = model.named_steps["clf"]
    # JSON keeps every float64 of the projection exactly.
    assert np.array_equal(np.asarray(m["projection"]["coef"]), clf.projection_coef_)
    b = load_bundle(path)
    X, _ = _data(400, 5)
    ref, got = predict_gated(model, X), b.predict(X)
    assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[2], got[2])
    assert np.array_equal(ref[1], got[1])
    xs = model.named_steps["scale"].transform(X)
    assert np.array_equal(clf.stage1_proba(xs), b.stage1.proba(b.stage1.scale(X)))


def test_projected_one_row_paths_equal_the_batch_bit_for_bit(projected) -> None:
    # The compiled one-row projection sums in the same order as the batch one; a different
    # order (a BLAS product) would move z by an ulp and could flip a split near a threshold.
    _, path = projected
    b = load_bundle(path)
    X, _ = _data(300, 6)
    xs = b.stage1.scale(X)
    p1 = b.stage1.proba(xs)
    p2 = b.stage2.proba(xs, p1)
    for i in range(X.shape[0]):
        dec = b.stage1.decide_one(X[i])
        assert np.array_equal(dec.p1, p1[i]) and np.array_equal(dec.xs, xs[i])
        label, conf = b.stage2.decide_one(dec.xs, dec.p1)
        assert conf == p2[i].max() and label == b.classes[np.argmax(p2[i])]


def test_projected_bundle_refuses_bad_projection_entries(projected, tmp_path: Path) -> None:
    _, path = projected

    def edited(name: str, **changes) -> Path:
        dst = tmp_path / name
        shutil.copytree(path, dst)
        m = json.loads((dst / "manifest.json").read_text())
        for k, v in changes.items():
            if v is None:
                m.pop(k)
            else:
                m[k] = v
        m["model_id"] = bundle_mod._content_id(m)  # a consistent manifest, bad content
        (dst / "manifest.json").write_text(json.dumps(m))
        return dst

    m = json.loads((path / "manifest.json").read_text())
    proj = m["projection"]
    with pytest.raises(BundleError, match="needs 3"):
        load_stage1(edited("v2", version=2))
    with pytest.raises(BundleError, match="expected 6 x components"):
        load_stage1(edited("shape", projection={**proj, "coef": proj["coef"][:5]}))
    with pytest.raises(BundleError, match="unknown type"):
        load_stage2(edited("type", projection={**proj, "type": "pca"}))
    # Standard JSON has no NaN, but Python's json reads the NaN literal: refused as well.
    nan = tmp_path / "nan"
    shutil.copytree(path, nan)
    (nan / "manifest.json").write_text(json.dumps({**m, "projection": {
        **proj, "offset": [float("nan")] * 4}}))
    with pytest.raises(BundleError, match="not plain JSON"):
        load_stage1(nan)
    # numpy would read the string "0.5" (or "nan") as a number: refused, not converted.
    with pytest.raises(BundleError, match="expected numbers"):
        load_stage1(edited("str", projection={**proj, "offset": ["0.5"] * 4}))
    for bad in (4.0, True, "4"):
        with pytest.raises(BundleError, match="components must be an integer"):
            load_stage2(edited(f"k{bad}", projection={**proj, "components": bad}))
    # A projection dropped from the manifest leaves forests one projection too wide.
    with pytest.raises(BundleError, match="forest width"):
        load_stage1(edited("none", projection=None))


def test_projected_features_that_overflow_are_refused_on_every_path(projected) -> None:
    # Finite scaled features can still overflow z; a forest would route the NaN or inf as a
    # missing value and answer, so every path must refuse instead.
    _, path = projected
    b = load_bundle(path)
    huge = np.full(6, 1e308)
    p1 = np.full(b.n_classes, 1.0 / b.n_classes)
    for call in (lambda: b.stage1.proba(huge), lambda: b.stage1.proba(huge[None, :]),
                 lambda: b.stage2.proba(huge, p1), lambda: b.stage2.decide_one(huge, p1)):
        with pytest.raises(ValueError, match="non-finite"):
            call()
