"""The stage-1 fault-state keeper without the network: every scored vector reaches the tracker
after its decision, changes are published, the 1 Hz repeat and staleness come from the clock,
reset/acknowledge work, and a bundle's diagnosis model and parameter overrides are used.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from hexfault.errors import ConfigError
from hexfault.inference.bundle import load_stage1
from hexfault.runtime.messages import Features, Status
from hexfault.runtime.service import ServiceRuntime
from hexfault.stage1.main import Gate, _robot_of
from hexfault.stage1.status import StatusKeeper, diagnosis_of, tracker_params


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> tuple[Path, np.ndarray, np.ndarray]:
    from hexfault.cli.method import train_bundle
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=2, duration_s=4.0, sample_interval_s=0.05, seed=5)
    out = tmp_path_factory.mktemp("m") / "bundle"
    train_bundle(ds, out, n_estimators=8, seed=0)
    return out, ds.paper, ds.labels


def _rig(model_dir, **overrides):
    model = load_stage1(model_dir[0])
    diag = diagnosis_of(model)
    rt = ServiceRuntime("stage1", "t", session=None, start=False)
    out: list[Status] = []
    keeper = StatusKeeper(model, tracker_params(model, diag, overrides), diag, out.append, rt)
    gate = Gate(model, rt, lambda d: None, lambda *a: None, lambda: False, timeout_s=0.05,
                observe=lambda f, s1, x: keeper.on_decision(f.robot, f.t, s1.p1, x))
    return model, keeper, gate, rt, out


def _feed(gate, rows, t0=0.0):
    for k, row in enumerate(rows):
        f = Features(robot="r1", t=t0 + 0.1 * k, seq=k, feature_set="paper",
                     values=list(map(float, row)), t_ingest_ns=1)
        gate.on_features("hexfault/r1/features", f.to_bytes())


def test_bundle_carries_the_diagnosis_model(model_dir):
    model = load_stage1(model_dir[0])
    diag = diagnosis_of(model)
    assert diag is not None and diag.columns == model.feature_columns
    assert tracker_params(model, diag, {"auto_clear_s": 5.0}).auto_clear_s == 5.0
    with pytest.raises(ConfigError):
        tracker_params(model, diag, {"nonsense": 1.0})


def test_fault_rows_are_declared_and_published(model_dir):
    _, rows, labels = model_dir
    model, keeper, gate, rt, out = _rig(model_dir)
    _feed(gate, rows[labels == -1][:30])
    joint_rows = rows[labels == 5][:60]
    _feed(gate, joint_rows, t0=3.0)
    states = [s.state for s in out]
    assert "fault" in states, states
    st = next(s for s in out if s.state == "fault")
    assert st.change and st.joint == 5 and st.robot == "r1" and st.model == model.model_id
    assert rt.snapshot()["status_declared"] == 1
    # The late-joiner answer is the same state, not a new publication.
    cur = keeper.current("r1")
    assert cur.state == "fault" and not cur.change and cur.seq == out[-1].seq
    # Reset: ok, published; acknowledge with nothing latched changes nothing.
    n = len(out)
    assert keeper.reset("r1", "tester").state == "ok" and len(out) == n + 1
    assert "tester" in out[-1].reason
    assert keeper.acknowledge("r1", "tester").acknowledged is False
    assert keeper.reset("nobody", "tester") is None


def test_repeat_and_stale_from_the_clock(model_dir):
    _, rows, labels = model_dir
    _, keeper, gate, rt, out = _rig(model_dir, stale_after_s=2.0)
    keeper.watch("r2")  # a configured robot that never sends anything
    _feed(gate, rows[labels == -1][:5])
    n = len(out)
    now = time.monotonic()
    keeper.tick(now + 1.1)  # the 1 Hz repeat, unchanged
    rep = out[n:]
    assert rep and all(not s.change for s in rep)
    keeper.tick(now + 2.5)  # silence: both stale, each once
    stale = [s for s in out if s.state == "stale"]
    assert {s.robot for s in stale} == {"r1", "r2"} and all(s.change for s in stale)
    assert all(s.level == "STALE" for s in stale)
    keeper.tick(now + 3.0)
    assert len([s for s in out if s.state == "stale" and s.change]) == 2
    _feed(gate, rows[labels == -1][:1], t0=10.0)  # r1 speaks again
    assert out[-1].robot == "r1" and out[-1].state == "ok" and out[-1].change


def test_operator_keys_need_an_exact_robot():
    assert _robot_of("hexfault/r1/status/reset", "reset") == "r1"
    assert _robot_of("hexfault/*/status/reset", "reset") is None
    assert _robot_of("hexfault/**", "reset") is None
    assert _robot_of("hexfault/r1/status/ack", "reset") is None
    assert _robot_of("hexfault/health/status/reset", "reset") is None


def test_keeper_weighs_the_linear_evidence(tmp_path):
    """With a linear evidence model in the bundle, stage 1's keeper feeds its tracker
    ``(1 - s) * P1 + s * P_lin``: the same posterior as a tracker fed that blend by hand,
    and not the one P1 alone gives."""
    from hexfault.cli.method import train_bundle
    from hexfault.diagnosis import FaultTracker
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=2, duration_s=4.0, sample_interval_s=0.05, seed=5)
    train_bundle(ds, tmp_path / "b", n_estimators=8, seed=0, linear_share=0.6)
    model, keeper, gate, _, _ = _rig((tmp_path / "b", ds.paper, ds.labels))
    diag = diagnosis_of(model)
    assert diag is not None and diag.linear_share == pytest.approx(0.6)
    rows = np.vstack([ds.paper[ds.labels == -1][:20], ds.paper[ds.labels == 7][:20]])
    _feed(gate, rows)
    params = tracker_params(model, diag, {})
    blend, alone = FaultTracker(model.classes, params), FaultTracker(model.classes, params)
    for k, row in enumerate(rows):
        xs = model.scale(row[None, :])
        p1 = model.proba(xs)[0]
        nov = diag.novelty(row)
        blend.update(0.1 * k, diag.evidence(p1, row), nov, row)
        alone.update(0.1 * k, p1, nov, row)
    got = keeper._trackers["r1"].posterior()
    np.testing.assert_allclose(got, blend.posterior(), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, alone.posterior(), rtol=1e-6, atol=1e-9)


def test_keeper_weighs_the_change_score(tmp_path):
    """With a change detector in the bundle and ``change_weight`` > 0, stage 1's keeper feeds
    its tracker the robot's change scores: the same posterior as a tracker fed the
    detector's scores by hand, and not the one without them."""
    from hexfault.cli.method import train_bundle
    from hexfault.diagnosis import CHANGE_MIN_HEALTHY_RUNS, ChangeDetector, FaultTracker
    from hexfault.method.synthetic import generate

    # Enough all-healthy runs to calibrate the detector (CHANGE_MIN_HEALTHY_RUNS).
    ds = generate(runs_per_class=CHANGE_MIN_HEALTHY_RUNS, duration_s=20.0,
                  sample_interval_s=0.5, seed=5)
    train_bundle(ds, tmp_path / "b", n_estimators=8, seed=0)
    model, keeper, gate, _, _ = _rig((tmp_path / "b", ds.paper, ds.labels), change_weight=8.0)
    diag = diagnosis_of(model)
    assert diag is not None and diag.change_precision is not None
    healthy = ds.paper[ds.labels == -1]
    # 6 s of healthy walking, then rows moved by twice their spread: the forest still calls
    # most of them healthy, but they are a change against the walk's own past.
    rows = np.vstack([healthy[:60], healthy[60:120] + 2.0 * healthy[:60].std(axis=0)])
    _feed(gate, rows)
    params = tracker_params(model, diag, {"change_weight": 8.0})
    det = ChangeDetector(diag)
    with_change, without = FaultTracker(model.classes, params), FaultTracker(model.classes, params)
    scores = []
    for k, row in enumerate(rows):
        p1 = model.proba(model.scale(row[None, :]))[0]
        nov = diag.novelty(row)
        scores.append(det.update(0.1 * k, row))
        with_change.update(0.1 * k, p1, nov, row, scores[-1])
        without.update(0.1 * k, p1, nov, row)
    assert max(scores) > 1.0
    got = keeper._trackers["r1"].posterior()
    np.testing.assert_allclose(got, with_change.posterior(), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, without.posterior(), rtol=1e-6, atol=1e-9)


def test_keeper_gates_the_linear_evidence(model_dir):
    """With a gated linear evidence model, stage 1's keeper keeps a regularity meter per robot
    and feeds its tracker the blend only on steady rows: the same posterior as a tracker fed
    by hand through a meter, and not the one the ungated blend gives; the tracker is told
    which rows are steady."""
    import dataclasses

    from hexfault.diagnosis import FaultTracker, TrackerParams, fit_diagnosis
    from hexfault.diagnosis.regularity import REGULARITY_FEATURES

    cols = [*REGULARITY_FEATURES, "pitch_h1c"]
    rng = np.random.default_rng(8)
    y = np.repeat(np.arange(-1, 18), 80)
    x = np.column_stack([rng.normal(scale=0.001, size=(y.size, 3)),
                         rng.normal(size=y.size) + 0.5 * (y + 1)])
    runs = np.repeat(np.arange(y.size // 40), 40)
    t = np.tile(np.arange(40) * 0.1, y.size // 40)
    diag = fit_diagnosis(x, y, runs, cols, n_components=3, linear_share=0.6, t=t)
    assert diag.gated
    model = load_stage1(model_dir[0])
    rt = ServiceRuntime("stage1", "t", session=None, start=False)
    params = TrackerParams()
    keeper = StatusKeeper(model, params, diag, lambda s: None, rt)
    # 12 s steadier than training, then 12 s bumpy: the gate opens once the meter has 9 s of
    # differences and shuts again on the bumps.
    rows = np.column_stack([np.vstack([rng.normal(scale=0.0005, size=(120, 3)),
                                       rng.normal(scale=0.005, size=(120, 3))]),
                            np.full(240, 0.5 * 8)])
    p1 = np.full(19, 1 / 19)
    meter = diag.regularity_meter()
    by_hand = FaultTracker(model.classes, params)
    ungated = FaultTracker(model.classes, params)
    opened, told_steady = [], []
    for k, row in enumerate(rows):
        keeper.on_decision("r1", 0.1 * k, p1, row)
        told_steady.append(keeper._trackers["r1"]._steady)
        reg = meter.update(0.1 * k, row)
        opened.append(reg < diag.linear_gate)
        nov = diag.novelty(row)
        by_hand.update(0.1 * k, diag.evidence(p1, row, reg), nov, row)
        ungated.update(0.1 * k, dataclasses.replace(diag, regularity_ref=None).evidence(p1, row),
                       nov, row)
    assert any(opened[:120]) and not any(opened[-60:])
    # The tracker is told the walk is steady exactly where the gate is open (unsteady_hold_s).
    assert told_steady == [bool(o) for o in opened]
    got = keeper._trackers["r1"].posterior()
    np.testing.assert_allclose(got, by_hand.posterior(), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, ungated.posterior(), rtol=1e-6, atol=1e-9)
    assert rt.counters.get("status_errors", 0) == 0
    # A model that measures regularity without a linear model to gate: the keeper still keeps
    # a meter, and tells the tracker where the walk is steady.
    plain = dataclasses.replace(diag, linear_share=0.0)
    assert plain.measures_regularity and not plain.gated
    keeper2 = StatusKeeper(model, params, plain, lambda s: None, rt)
    told2 = []
    for k, row in enumerate(rows):
        keeper2.on_decision("r1", 0.1 * k, p1, row)
        told2.append(keeper2._trackers["r1"]._steady)
    assert told2 == told_steady
