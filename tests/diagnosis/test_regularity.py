"""The gate of the linear evidence: the walk's cycle-to-cycle steadiness and the row's novelty
decide whether the tracker weighs ``(1 - s) * P1 + s * P_lin`` or P1 alone.

Checked: the meter's score (about 1 on walks like the healthy training walks, several times
that on bumpy ones, NaN until 9 s of differences, unmoved by a single step such as a fault's
onset, restarted by a row older than the last), the batch form equals the live meter row by
row, the gate opens only on steady rows that are not novel (and stays shut while the score is
unknown), the fit
stores it and the manifest map round-trips it (version-3 maps stay ungated), malformed maps are
refused, and :func:`replay` declares a fault the linear model alone sees on a steady walk and
not on a bumpy one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexfault.diagnosis import FAULT, DiagnosisModel, TrackerParams, fit_diagnosis, replay
from hexfault.diagnosis.regularity import (
    LINEAR_GATE,
    LINEAR_NOVELTY_MAX,
    REGULARITY_FEATURES,
    RegularityMeter,
    fit_reference,
    regularity_scores,
)
from hexfault.errors import BundleError

COLS = [*REGULARITY_FEATURES, "pitch_h1c", "roll_std"]
CLASSES = np.arange(-1, 18)
STEP_S = 0.1
STEADY = 0.001  # noise of the regularity features on a steady walk (rad, rad, m)


def _walk(n: int, sigma: float, seed: int) -> np.ndarray:
    """``n`` rows at 10 Hz of a walk whose slow features jitter by ``sigma`` per row."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, len(COLS)))
    x[:, :3] = rng.normal(scale=sigma, size=(n, 3)) + [0.01, -0.02, 0.12]
    x[:, 3:] = rng.normal(size=(n, 2))
    return x


def _data() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steady training runs of 4 s, two per class; class ``c`` shifts ``pitch_h1c``, class 4
    also ``roll_std``."""
    xs, ys, gs, ts = [], [], [], []
    run = 0
    for c in CLASSES:
        for _ in range(2):
            x = _walk(40, STEADY, seed=run)
            x[:, 3] += 0.5 * (c + 1)
            x[:, 4] += 6.0 * (c == 4)
            xs.append(x)
            ys.append(np.full(40, c))
            gs.append(np.full(40, run))
            ts.append(np.arange(40) * STEP_S)
            run += 1
    return np.vstack(xs), np.concatenate(ys), np.concatenate(gs), np.concatenate(ts)


@pytest.fixture(scope="module")
def dm() -> DiagnosisModel:
    x, y, g, t = _data()
    return fit_diagnosis(x, y, g, COLS, n_components=3, linear_share=0.5, t=t)


def _score(dm: DiagnosisModel, x: np.ndarray, t0: float = 0.0) -> np.ndarray:
    return regularity_scores(dm.regularity_meter(), t0 + np.arange(len(x)) * STEP_S, x)


def test_the_fit_stores_a_gate(dm):
    assert dm.gated and dm.linear_gate == LINEAR_GATE
    # The median |difference| of N(0, s) rows is about 0.95 s.
    np.testing.assert_allclose(dm.regularity_ref, 0.95 * STEADY, rtol=0.2)
    x, y, g, t = _data()
    assert not fit_diagnosis(x, y, g, COLS, n_components=3, linear_share=0.5).gated  # no t
    assert not fit_diagnosis(x, y, g, COLS, n_components=3, linear_share=0.5, t=t,
                             linear_gate=None).gated
    assert not fit_diagnosis(x, y, g, COLS, n_components=3, t=t).gated  # no linear model
    # Without the three columns there is nothing to measure steadiness with.
    other = ["a", "b", "c", "d", "e"]
    assert not fit_diagnosis(x, y, g, other, n_components=3, linear_share=0.5, t=t).gated


def test_meter_scores_steady_and_bumpy_walks(dm):
    steady = _score(dm, _walk(300, STEADY, seed=100))
    bumpy = _score(dm, _walk(300, 4 * STEADY, seed=101))
    # 1 s to the first difference, then 9 s of differences before the first score.
    first = int(np.flatnonzero(np.isfinite(steady))[0])
    assert 95 <= first <= 101 and np.all(np.isnan(steady[:first]))
    assert np.all(steady[first:] < 1.4) and np.all(steady[first:] > 0.6)
    assert np.all(bumpy[first:] > 2.5)


def test_a_single_step_does_not_open_or_shut_anything(dm):
    """A fault's onset moves the slow features once: the median ignores one cycle of it."""
    x = _walk(300, STEADY, seed=102)
    x[150:, :3] += 20 * STEADY
    s = _score(dm, x)
    assert np.nanmax(s) < 1.6


def test_batch_equals_the_meter_and_old_rows_restart_it(dm):
    x = _walk(200, 2 * STEADY, seed=103)
    t = np.arange(200) * STEP_S
    meter = dm.regularity_meter()
    live = np.array([meter.update(float(t[k]), x[k]) for k in range(200)])
    np.testing.assert_array_equal(live, _score(dm, x))
    assert np.isfinite(live[-1])
    assert np.isnan(meter.update(1.0, x[0]))  # older than the last row: history starts again
    assert np.isnan(meter.update(float("nan"), x[1]))
    with pytest.raises(ValueError, match="positive"):
        RegularityMeter([0, 1, 2], np.array([1.0, 0.0, 1.0]))


def test_a_gap_leaves_no_difference_across_it(dm):
    """Rows more than 1.5 s apart are not compared: after a 20 s gap (longer than the 10-s
    window) the first difference comes 1 s after the gap and the score 9 s after that."""
    x = _walk(300, STEADY, seed=104)
    t = np.arange(300) * STEP_S
    t[150:] += 20.0
    s = regularity_scores(dm.regularity_meter(), t, x)
    assert np.isfinite(s[149]) and np.isnan(s[150:250]).all() and np.isfinite(s[250])


def test_the_gate_opens_on_steady_rows_only(dm):
    x = _walk(4, STEADY, seed=105)
    p1 = np.full((4, 19), 1 / 19)
    reg = np.array([0.5, 1.5, np.nan, LINEAR_GATE])
    ev = dm.evidence(p1, x, reg)
    blend = 0.5 * p1 + 0.5 * dm.linear_proba(x)
    np.testing.assert_allclose(ev[0], blend[0])
    np.testing.assert_array_equal(ev[1:], p1[1:])
    np.testing.assert_allclose(dm.evidence(p1[0], x[0], 0.5), blend[0])
    np.testing.assert_array_equal(dm.evidence(p1[0], x[0], None), p1[0])
    np.testing.assert_array_equal(dm.evidence(p1, x), p1)  # scores unknown: shut
    # A novel row (novelty >= linear_novelty_max) keeps P1 even on a steady walk.
    assert dm.linear_novelty_max == LINEAR_NOVELTY_MAX
    nov = np.array([0.5, LINEAR_NOVELTY_MAX, 0.0, 2.0])
    ev = dm.evidence(p1, x, np.full(4, 0.5), nov)
    np.testing.assert_allclose(ev[[0, 2]], blend[[0, 2]])
    np.testing.assert_array_equal(ev[[1, 3]], p1[[1, 3]])
    np.testing.assert_array_equal(dm.evidence(p1[0], x[0], 0.5, 2.0), p1[0])
    # Without a novelty the model computes it from the row (these rows are not novel).
    assert np.all(dm.novelty_batch(x) < LINEAR_NOVELTY_MAX)
    np.testing.assert_allclose(dm.evidence(p1, x, np.full(4, 0.5)), blend)
    ungated = dataclasses.replace(dm, regularity_ref=None)
    assert not ungated.gated
    np.testing.assert_allclose(ungated.evidence(p1, x), blend)


def test_round_trip_version_three_and_refusals(dm):
    d = dm.to_dict()
    assert d["regularity"]["features"] == list(REGULARITY_FEATURES)
    again = DiagnosisModel.from_dict(d, columns=COLS)
    assert again.gated and again.linear_gate == dm.linear_gate
    assert again.linear_novelty_max == dm.linear_novelty_max
    np.testing.assert_array_equal(again.regularity_ref, dm.regularity_ref)
    x = _walk(200, STEADY, seed=106)
    np.testing.assert_array_equal(_score(again, x), _score(dm, x))
    v3 = DiagnosisModel.from_dict({k: v for k, v in d.items() if k != "regularity"}
                                  | {"version": 3}, columns=COLS)
    assert not v3.gated and v3.linear_share == 0.5  # as version 3 read it: always blended
    bad = [
        ({"features": ["roll_mean"], "ref": [1.0], "linear_gate": 1.0}, "regularity features"),
        ({"features": list(REGULARITY_FEATURES), "ref": [1.0, -1.0, 1.0], "linear_gate": 1.0},
         "regularity_ref"),
        ({"features": list(REGULARITY_FEATURES), "ref": [1.0, 1.0, 1.0], "linear_gate": 0.0},
         "linear_gate"),
        ({"features": list(REGULARITY_FEATURES), "ref": [1.0, 1.0, 1.0], "linear_gate": 1.0,
          "novelty_max": float("nan")}, "linear_novelty_max"),
        ({"features": list(REGULARITY_FEATURES)}, "malformed"),
    ]
    for reg, match in bad:
        with pytest.raises(BundleError, match=match):
            DiagnosisModel.from_dict(d | {"regularity": reg}, columns=COLS)
    with pytest.raises(BundleError, match="needs the columns"):
        DiagnosisModel.from_dict(d | {"columns": ["a", "b", "c", "d", "e"]})


@pytest.mark.parametrize("sigma, declared", [(STEADY, True), (4 * STEADY, False)])
def test_replay_weighs_the_linear_evidence_only_on_a_steady_walk(dm, sigma, declared):
    """P1 says healthy throughout; the linear model, at share 1, is sure of joint 4 on every
    row. The tracker declares joint 4 on the steady walk, once the gate has a score, and
    nothing on the bumpy walk, where the gate stays shut."""
    x = _walk(300, sigma, seed=107)
    x[:, 3:] = [0.5 * 5, 6.0]  # class 4's
    sure = dataclasses.replace(dm, linear_share=1.0)
    assert np.all(np.argmax(sure.linear_proba(x), axis=1) == 5)
    p1 = np.tile(np.eye(19)[0] * 0.9 + 0.1 / 19, (300, 1))
    t = np.arange(300) * STEP_S
    changes = replay(t, p1, CLASSES, TrackerParams(), sure, x, novelty=np.zeros(300))[0]
    faults = [c for c in changes if c.state == FAULT]
    if declared:
        assert [c.joint for c in faults] == [4] and faults[0].t >= 10.0
    else:
        assert faults == []
    # The same rows with the gate taken out: declared either way (what the gate prevents).
    open_ = dataclasses.replace(sure, regularity_ref=None)
    changes = replay(t, p1, CLASSES, TrackerParams(), open_, x, novelty=np.zeros(300))[0]
    assert [c.joint for c in changes if c.state == FAULT] == [4]


def test_fit_reference_needs_pairs():
    t = np.array([0.0, 0.1, 0.2])
    x = np.zeros((3, 3))
    assert fit_reference([0, 1, 2], x, t, np.zeros(3), np.ones(3, bool)) is None
