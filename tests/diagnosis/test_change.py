"""The within-walk change score (:mod:`hexfault.diagnosis.change`) and its use by the tracker.

Checked: the streaming detector equals the window means computed directly (also past the
running sums' periodic recomputation), it is silent until the baseline spans its minimum and
starts again when time goes back; :func:`fit_diagnosis` calibrates it so the healthy training
runs' 99.9th percentile is 1.0, and fits none from fewer than ``CHANGE_MIN_HEALTHY_RUNS``
runs; it is stored in a version-3 map (older maps load without it; malformed ones are
refused); the tracker weighs it against healthy alone, only above 1 and only with
``change_weight`` > 0; ``replay`` and stage 1's keeper feed the tracker the detector's scores.
"""

from __future__ import annotations

import numpy as np
import pytest

from hexfault.diagnosis import (
    CHANGE_MIN_HEALTHY_RUNS,
    CHANGE_QUANTILE,
    FAULT,
    OK,
    UNKNOWN_FAULT,
    ChangeDetector,
    DiagnosisModel,
    FaultTracker,
    TrackerParams,
    change_scores,
    fit_change,
    fit_diagnosis,
)
from hexfault.diagnosis.model import DIAGNOSIS_VERSION
from hexfault.errors import BundleError

COLS = ["pitch_mean", "pitch_h1c", "pitch_h1s", "roll_std"]
CLASSES = np.arange(-1, 18)
DT = 0.5  # s between training rows


def _data(seed: int = 0, healthy_runs: int = CHANGE_MIN_HEALTHY_RUNS,
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows, labels, run ids and times (s): ``healthy_runs`` healthy runs of 60 s and 2 per
    fault class, every row of a run its class, each run with its own offset (walks differ)
    and noise around it."""
    rng = np.random.default_rng(seed)
    xs, ys, gs, ts = [], [], [], []
    labels = np.r_[np.full(healthy_runs, -1), np.repeat(CLASSES[1:], 2)]
    for run, c in enumerate(labels):
        n = int(60 / DT)
        x = rng.normal(size=(n, len(COLS))) + rng.normal(scale=3.0, size=len(COLS))
        x[:, 1] += 0.5 * (c + 1)
        xs.append(x)
        ys.append(np.full(n, c))
        gs.append(np.full(n, run))
        ts.append(np.arange(n) * DT)
    return np.vstack(xs), np.concatenate(ys), np.concatenate(gs), np.concatenate(ts)


@pytest.fixture(scope="module")
def dm() -> DiagnosisModel:
    x, y, g, t = _data()
    return fit_diagnosis(x, y, g, COLS, n_components=3, t=t)


def _direct(model: DiagnosisModel, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The score from its definition, window by window."""
    z = model.project(x)
    r, b = model.change_recent_s, model.change_baseline_s
    out = np.zeros(len(t))
    for i, ti in enumerate(t):
        recent = (t > ti - r) & (t <= ti)
        base = (t >= ti - r - b) & (t <= ti - r)
        if base.sum() < 2 or t[base].max() - t[base].min() < model.change_min_baseline_s:
            continue
        d = z[recent].mean(axis=0) - z[base].mean(axis=0)
        out[i] = np.sqrt(d @ model.change_precision @ d) / model.change_scale
    return out


def test_streaming_scores_equal_the_window_means(dm):
    rng = np.random.default_rng(1)
    t = np.arange(5000) * 0.1  # past the running sums' recomputation (every 4096 updates)
    x = rng.normal(size=(t.size, len(COLS)))
    x[3000:] += 1.0  # a change at 300 s
    got = change_scores(dm, t, x)
    want = _direct(dm, t, x)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    first = np.flatnonzero(got > 0)[0]
    assert t[first] == pytest.approx(dm.change_recent_s + dm.change_min_baseline_s, abs=0.11)
    assert got[3000 + 60] > 3 * np.quantile(got[200:2900], 0.99)  # 6 s after the change


def test_silent_until_the_baseline_and_restarts_when_time_goes_back(dm):
    det = ChangeDetector(dm)
    row = np.ones(len(COLS))
    span = dm.change_recent_s + dm.change_min_baseline_s
    assert [det.update(0.1 * k, row) for k in range(int(span / 0.1) - 1)] == [0.0] * int(
        span / 0.1 - 1)
    scores = [det.update(0.1 * k, row + (k > 150)) for k in range(int(span / 0.1) - 1, 200)]
    assert max(scores) > 1.0
    assert det.update(1.0, row) == 0.0  # a robot clock reset: the windows start again
    with pytest.raises(ValueError, match="finite"):
        det.update(float("nan"), row)


def test_fit_calibrates_on_the_healthy_runs(dm):
    x, y, g, t = _data()
    assert dm.change_precision is not None and dm.change_precision.shape == (3, 3)
    healthy = [np.flatnonzero(g == run) for run in np.unique(g[y == -1])]
    s = np.concatenate([change_scores(dm, t[i], x[i]) for i in healthy])
    assert np.quantile(s[s > 0], CHANGE_QUANTILE) == pytest.approx(1.0)
    # Without times, or with too few all-healthy runs to calibrate, there is no detector.
    assert fit_diagnosis(x, y, g, COLS, n_components=3).change_precision is None
    few = (y != -1) | (g > 0)
    assert fit_diagnosis(x[few], y[few], g[few], COLS, n_components=3,
                         t=t[few]).change_precision is None
    fit_change(dm_few := fit_diagnosis(x[few], y[few], g[few], COLS, n_components=3),
               x[few], y[few], g[few], t[few], min_healthy_runs=2)
    assert dm_few.change_precision is not None
    t_nan = t.copy()
    t_nan[5] = np.nan
    assert fit_diagnosis(x, y, g, COLS, n_components=3, t=t_nan).change_precision is None


def test_round_trip_older_maps_and_refusals(dm):
    d = dm.to_dict()
    assert d["version"] == DIAGNOSIS_VERSION == 4
    again = DiagnosisModel.from_dict(d, columns=COLS)
    t = np.arange(300) * 0.1
    x = np.random.default_rng(2).normal(size=(300, len(COLS)))
    np.testing.assert_allclose(change_scores(again, t, x), change_scores(dm, t, x), rtol=1e-12)
    v2 = DiagnosisModel.from_dict({k: v for k, v in d.items() if k != "change"}
                                  | {"version": 2}, columns=COLS)
    assert v2.change_precision is None
    with pytest.raises(ValueError, match="no change detector"):
        ChangeDetector(v2)
    for bad, match in [({"precision": [[1.0]]}, "change precision has shape"),
                       ({"scale": -1.0}, "change_scale"),
                       ({"precision": [[float("nan")] * 3] * 3}, "non-finite"),
                       ({"recent_s": "x"}, "malformed")]:
        with pytest.raises(BundleError, match=match):
            DiagnosisModel.from_dict(d | {"change": d["change"] | bad}, columns=COLS)


def test_tracker_weighs_change_against_healthy_alone():
    """P1 sure of healthy; a sustained change score of 3 moves the belief to unknown-fault
    (no joint is named) only with a change weight; a score of at most 1 changes nothing."""
    p = np.full(19, 0.05 / 18)
    p[0] = 0.95
    states = {}
    for w in (0.0, 8.0):
        params = TrackerParams(change_weight=w)
        tr = FaultTracker(CLASSES, params)
        for k in range(100):
            tr.update(0.1 * k, p, 0.0, None, 3.0)
        states[w] = tr.snapshot().state
    assert states == {0.0: OK, 8.0: UNKNOWN_FAULT}
    a, b = FaultTracker(CLASSES, TrackerParams(change_weight=8.0)), FaultTracker(CLASSES)
    for k in range(50):
        a.update(0.1 * k, p, 0.0, None, 1.0)
        b.update(0.1 * k, p, 0.0, None, 0.0)
    np.testing.assert_array_equal(a.posterior(), b.posterior())
    # With the classifier naming joint 5, the change only speeds the same declaration.
    q = np.full(19, 0.4 / 18)
    q[6] = 0.6
    fast, slow = (FaultTracker(CLASSES, TrackerParams(change_weight=w)) for w in (8.0, 0.0))
    for k in range(100):
        fast.update(0.1 * k, q, 0.0, None, 2.0)
        slow.update(0.1 * k, q, 0.0, None, 2.0)
    assert fast.snapshot().state == slow.snapshot().state == FAULT
    assert fast.snapshot().joint == slow.snapshot().joint == 5
    assert fast.snapshot().declared_t <= slow.snapshot().declared_t
    with pytest.raises(ValueError, match="finite"):
        fast.update(20.0, q, 0.0, None, float("inf"))


def test_replay_runs_the_models_detector_when_weighed(dm):
    """``replay`` with the model and rows computes the same change scores stage 1 does (and
    none when the weight is 0)."""
    from hexfault.diagnosis import replay

    rng = np.random.default_rng(3)
    t = np.arange(400) * 0.1
    x = rng.normal(size=(400, len(COLS)))
    x[200:] += 1.5
    p = np.tile(np.r_[0.95, np.full(18, 0.05 / 18)], (400, 1))
    params = TrackerParams(change_weight=8.0)
    _, auto = replay(t, p, CLASSES, params, dm, x)
    _, given = replay(t, p, CLASSES, params, dm, x, change=change_scores(dm, t, x))
    _, off = replay(t, p, CLASSES, TrackerParams(), dm, x)
    np.testing.assert_array_equal(auto.posterior(), given.posterior())
    assert auto.snapshot().state == UNKNOWN_FAULT and off.snapshot().state == OK
