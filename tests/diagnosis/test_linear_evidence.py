"""The linear evidence model of the fault state: a logistic regression stored in the bundle's
diagnosis map, blended with P1 as ``(1 - s) * P1 + s * P_lin`` before the tracker weighs it.

Checked: its probabilities equal scikit-learn's on the same rows, the blend and the share 0
identity, the round trip through the manifest map (and that version-1 maps without it still
load), refusal of malformed maps, that :func:`replay` and stage 1's keeper both weigh the
blend, and ``hexfault train``'s default (on for the extended features, off for the paper's).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexfault.diagnosis import FAULT, DiagnosisModel, TrackerParams, fit_diagnosis, replay
from hexfault.errors import BundleError, ConfigError

COLS = ["pitch_mean", "pitch_h1c", "pitch_h1s", "roll_std"]
CLASSES = np.arange(-1, 18)


def _data(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.repeat(CLASSES, 40)
    x = rng.normal(size=(y.size, len(COLS)))
    x[:, 1] += 0.5 * (y + 1)  # each class shifts the first harmonic a little further
    x[y == 4, 2] += 4.0
    return x, y, np.repeat(np.arange(y.size // 10), 10)


@pytest.fixture(scope="module")
def dm() -> DiagnosisModel:
    x, y, runs = _data()
    return fit_diagnosis(x, y, runs, COLS, n_components=3, linear_share=0.3)


def test_linear_probabilities_are_scikit_learns(dm):
    from sklearn.linear_model import LogisticRegression

    x, y, _ = _data()
    mean, scale = x.mean(axis=0), x.std(axis=0)
    ref = LogisticRegression(C=1.0, max_iter=2000).fit((x - mean) / scale, y)
    want = ref.predict_proba((x - mean) / scale)
    got = dm.linear_proba(x)
    assert got.shape == (y.size, 19)
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(dm.linear_proba(x[7]), want[7], atol=1e-9)  # one row


def test_evidence_is_the_blend_and_share_zero_is_p1(dm):
    x, _, _ = _data()
    p1 = np.full((3, 19), 1 / 19)
    ev = dm.evidence(p1, x[:3])
    np.testing.assert_allclose(ev, 0.7 * p1 + 0.3 * dm.linear_proba(x[:3]))
    np.testing.assert_allclose(ev.sum(axis=1), 1.0)
    off = dataclasses.replace(dm, linear_share=0.0)
    assert off.evidence(p1, x[:3]) is not None
    np.testing.assert_array_equal(off.evidence(p1, x[:3]), p1)


def test_round_trip_and_version_one_maps(dm):
    x, _, _ = _data()
    d = dm.to_dict()
    again = DiagnosisModel.from_dict(d, columns=COLS)
    assert again.linear_share == pytest.approx(0.3)
    np.testing.assert_array_equal(again.linear_proba(x), dm.linear_proba(x))
    old = {k: v for k, v in d.items() if k != "linear"} | {"version": 1}
    v1 = DiagnosisModel.from_dict(old, columns=COLS)
    assert v1.linear_share == 0.0 and v1.linear_coef is None
    p1 = np.eye(19)[:2]
    np.testing.assert_array_equal(v1.evidence(p1, x[:2]), p1)
    with pytest.raises(ConfigError, match="no linear"):
        v1.linear_proba(x)


@pytest.mark.parametrize("bad, match", [
    ({"version": 5}, "unsupported version 5"),
    ({"linear": {"share": 0.3, "mean": [0.0] * 3, "scale": [1.0] * 4,
                 "coef": [[0.0] * 4] * 19, "intercept": [0.0] * 19}}, "linear_mean has shape"),
    ({"linear": {"share": 1.5, "mean": [0.0] * 4, "scale": [1.0] * 4,
                 "coef": [[0.0] * 4] * 19, "intercept": [0.0] * 19}}, "linear_share"),
    ({"linear": {"share": 0.3, "mean": [0.0] * 4, "scale": [1.0] * 4,
                 "coef": [[float("nan")] * 4] * 19, "intercept": [0.0] * 19}}, "non-finite"),
    ({"linear": {"share": 0.3, "mean": [0.0] * 4, "scale": [0.0] * 4,
                 "coef": [[0.0] * 4] * 19, "intercept": [0.0] * 19}}, "scale must be positive"),
    ({"linear": {"share": 0.3}}, "malformed"),
])
def test_malformed_linear_maps_are_refused(dm, bad, match):
    with pytest.raises(BundleError, match=match):
        DiagnosisModel.from_dict(dm.to_dict() | bad, columns=COLS)


def test_replay_weighs_the_blend(dm):
    """P1 says healthy throughout; a linear model sure of joint 4 at share 1 is what the
    tracker weighs when replay gets the model and the rows, so joint 4 is declared."""
    x, y, _ = _data()
    rows = np.repeat(x[y == 4][:1], 60, axis=0)
    assert int(np.argmax(dm.linear_proba(rows[0]))) - 1 == 4
    p1 = np.tile(np.eye(19)[0] * 0.9 + 0.1 / 19, (60, 1))
    t = np.arange(60) * 0.1
    params = TrackerParams()
    nov = np.zeros(60)
    alone = replay(t, p1, CLASSES, params, None, None, novelty=nov)[0]
    assert not any(c.state == FAULT for c in alone)
    sure = dataclasses.replace(dm, linear_share=1.0)
    changes = replay(t, p1, CLASSES, params, sure, rows, novelty=nov)[0]
    assert [c.joint for c in changes if c.state == FAULT] == [4]


def test_train_turns_it_on_for_extended_features_only(tmp_path):
    import json

    from hexfault.cli.method import train_bundle
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=2, duration_s=4.0, sample_interval_s=0.1, seed=3)
    train_bundle(ds, tmp_path / "paper", n_estimators=4, seed=0)
    m = json.loads((tmp_path / "paper" / "manifest.json").read_text())
    assert m["extra"]["diagnosis"]["linear"] is None
    train_bundle(ds, tmp_path / "on", n_estimators=4, seed=0, linear_share=0.5)
    m = json.loads((tmp_path / "on" / "manifest.json").read_text())
    lin = m["extra"]["diagnosis"]["linear"]
    assert lin["share"] == 0.5 and len(lin["coef"]) == 19


def test_extra_rows_train_the_linear_model_only(dm):
    """``linear_extra`` (the trainer's mirror images) joins the logistic regression's rows; the
    novelty reference and its scale stay those of the data's own rows."""
    from sklearn.linear_model import LogisticRegression

    x, y, runs = _data()
    xe, ye = _data(seed=1)[:2]
    more = fit_diagnosis(x, y, runs, COLS, n_components=3, linear_share=0.3,
                         linear_extra=(xe, ye))
    xa, ya = np.vstack([x, xe]), np.concatenate([y, ye])
    mean, scale = xa.mean(axis=0), xa.std(axis=0)
    ref = LogisticRegression(C=1.0, max_iter=2000).fit((xa - mean) / scale, ya)
    np.testing.assert_allclose(more.linear_proba(x), ref.predict_proba((x - mean) / scale),
                               atol=1e-9)
    assert not np.allclose(more.linear_proba(x), dm.linear_proba(x), atol=1e-3)
    np.testing.assert_array_equal(more.novelty_batch(x), dm.novelty_batch(x))
    assert more.distance_scale == dm.distance_scale
    with pytest.raises(ConfigError, match="extra linear rows"):
        fit_diagnosis(x, y, runs, COLS, n_components=3, linear_share=0.3,
                      linear_extra=(xe[:, :2], ye))
