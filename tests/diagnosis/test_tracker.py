"""The fault-state filter on hand-made probability sequences."""

from __future__ import annotations

import numpy as np
import pytest

from hexfault.diagnosis import (
    FAULT,
    OK,
    STALE,
    SUSPECT,
    UNKNOWN_FAULT,
    FaultTracker,
    TrackerParams,
    fit_diagnosis,
    replay,
    transition_matrix,
)
from hexfault.errors import ConfigError

CLASSES = list(range(-1, 18))
DT = 0.1


def proba(label: int, p: float = 0.8) -> np.ndarray:
    """A probability vector with ``p`` on ``label`` and the rest spread evenly."""
    v = np.full(19, (1.0 - p) / 18)
    v[label + 1] = p
    return v


def feed(tr: FaultTracker, seq: list[np.ndarray], t0: float = 0.0,
         steady: list[bool] | None = None) -> list[str]:
    """The state after each decision; ``steady``: per decision, the walk is known to be steady
    (None: never, the tracker's default)."""
    states = []
    for k, p in enumerate(seq):
        tr.update(t0 + k * DT, p, steady=False if steady is None else steady[k])
        states.append(tr.state)
    return states


def test_transition_rows_are_distributions():
    a = transition_matrix(TrackerParams(), DT)
    assert a.shape == (20, 20)
    np.testing.assert_allclose(a.sum(axis=1), 1.0)
    assert np.all(a >= 0)


def test_healthy_stream_stays_ok():
    tr = FaultTracker(CLASSES)
    assert set(feed(tr, [proba(-1)] * 600)) == {OK}


def test_one_odd_decision_is_not_a_fault_but_persistence_is():
    tr = FaultTracker(CLASSES)
    states = feed(tr, [proba(-1)] * 50 + [proba(5, 0.9)] + [proba(-1)] * 50)
    assert FAULT not in states and UNKNOWN_FAULT not in states
    tr = FaultTracker(CLASSES)
    states = feed(tr, [proba(-1)] * 50 + [proba(5, 0.7)] * 40)
    assert FAULT in states
    first = states.index(FAULT)
    assert SUSPECT in states[:first]  # evidence accumulates before the declaration
    snap = tr.snapshot()
    assert (snap.joint, snap.leg, snap.segment, snap.joint_mask) == (5, "L2", "tibia", 1 << 5)
    assert snap.latched and snap.level == "ERROR"
    assert 5.0 <= snap.onset_t <= snap.declared_t
    assert snap.evidence.top_joints[0] == 5 and snap.evidence.leg == "L2"


def _burst(n: int) -> list[np.ndarray]:
    """Healthy, then ``n`` decisions for joint 9 (P 0.7), then healthy again."""
    return [proba(-1)] * 50 + [proba(9, 0.7)] * n + [proba(-1, 0.95)] * 100


def test_declare_hold_lets_a_short_burst_pass_and_delays_a_real_fault():
    # The same burst (1.2 s) latches a fault without a hold (so the test can fail) ...
    assert FAULT in feed(FaultTracker(CLASSES), _burst(12))
    # ... and only goes through suspect with one: the posterior drops back before 1 s.
    held = TrackerParams(declare_hold_s=1.0)
    states = feed(FaultTracker(CLASSES, held), _burst(12))
    assert FAULT not in states and UNKNOWN_FAULT not in states and SUSPECT in states
    assert states[-1] == OK
    # A fault that persists is declared, the same joint, at least the hold later.
    seq = [proba(-1)] * 50 + [proba(9, 0.9)] * 60
    at0 = feed(FaultTracker(CLASSES), seq).index(FAULT)
    tr = FaultTracker(CLASSES, held)
    at1 = feed(tr, seq).index(FAULT)
    assert tr.snapshot().joint == 9
    assert (at1 - at0) * DT >= 1.0 - 1e-9
    # After an operator reset the hold starts again for the next declaration.
    tr.reset("test")
    again = feed(tr, [proba(9, 0.9)] * 60, t0=20.0)
    assert again.index(FAULT) * DT >= 1.0


def test_declare_hold_restarts_when_the_leading_joint_changes():
    # Joint 9 above declare_p, then joint 10 straight after it (no decision with neither:
    # a heavier evidence weight makes the switch one step): together longer than the hold,
    # each alone shorter. The timer must restart at the switch, so nothing is declared.
    seq = [proba(-1)] * 50 + [proba(9, 0.999)] * 10 + [proba(10, 0.999)] * 10 \
        + [proba(-1, 0.999)] * 50
    params = TrackerParams(evidence_weight=3.0, declare_hold_s=1.5)
    tr = FaultTracker(CLASSES, params)
    above: list[int] = []  # per decision, the joint at or above declare_p (-1: none)
    for k, p in enumerate(seq):
        tr.update(k * DT, p)
        b = tr.posterior()[1:19]
        above.append(int(np.argmax(b)) if b.max() >= params.declare_p else -1)
        assert tr.state != FAULT
    run = above[above.index(9):]
    run = run[:run.index(-1)]
    assert set(run) == {9, 10} and len(run) * DT > 1.5  # one unbroken run, both joints
    assert max(run.count(9), run.count(10)) * DT < 1.5
    # Without the hold the same sequence is declared (joint 9).
    assert FAULT in feed(FaultTracker(CLASSES, TrackerParams(evidence_weight=3.0)), seq)


def test_declare_hold_starts_again_after_an_auto_clear():
    # The fault comes back on the very decision after the auto-clear. The hold timer of the
    # first declaration must not carry over, or the second would be declared at once.
    tr = FaultTracker(CLASSES, TrackerParams(evidence_weight=3.0, declare_hold_s=1.0,
                                             auto_clear_s=1.0))
    k = 0
    for p in [proba(-1)] * 20 + [proba(9, 0.999)] * 30:
        tr.update(k * DT, p)
        k += 1
    assert tr.state == FAULT
    while tr.state == FAULT:
        tr.update(k * DT, proba(-1, 0.999))
        k += 1
        assert k < 200, "never auto-cleared"
    cleared = k
    states = []
    for _ in range(30):
        tr.update(k * DT, proba(9, 0.999))
        states.append(tr.state)
        k += 1
    assert tr.posterior()[10] >= 0.99 and FAULT in states
    assert states.index(FAULT) * DT >= 1.0 - 1e-9, (cleared, states)


def test_declare_hold_applies_to_the_unknown_fault_too():
    spread = np.full(19, 0.6 / 17)
    spread[0] = 0.02
    spread[[4, 5, 8]] = [0.15, 0.12, 0.11]
    spread /= spread.sum()
    seq = [proba(-1)] * 20 + [spread] * 100
    t_unknown = []
    # 4 s: longer than unknown_after_s (3 s), which must not cut the hold short.
    for hold in (0.0, 4.0):
        tr = FaultTracker(CLASSES, TrackerParams(declare_hold_s=hold))
        states = feed(tr, seq)
        assert UNKNOWN_FAULT in states and FAULT not in states
        t_unknown.append(states.index(UNKNOWN_FAULT) * DT)
    assert t_unknown[1] - t_unknown[0] >= 4.0 - 1e-9


def test_unsteady_hold_applies_only_while_the_walk_is_not_steady():
    params = TrackerParams(unsteady_hold_s=1.0)
    burst = _burst(12)
    # A burst on a walk not known to be steady (rough ground, or no score yet) waits the hold
    # and passes; the same burst on a steady walk is declared at once, as without the hold.
    unsteady = feed(FaultTracker(CLASSES, params), burst)  # steady defaults to False
    assert FAULT not in unsteady and SUSPECT in unsteady and unsteady[-1] == OK
    assert FAULT in feed(FaultTracker(CLASSES, params), burst, steady=[True] * len(burst))
    # A persisting fault: on a steady walk declared when the posterior gets there; unsteady,
    # the hold later; and if the walk turns steady during the hold, at that decision.
    seq = [proba(-1)] * 50 + [proba(9, 0.9)] * 60
    at0 = feed(FaultTracker(CLASSES), seq).index(FAULT)
    assert feed(FaultTracker(CLASSES, params), seq, steady=[True] * len(seq)).index(FAULT) == at0
    at1 = feed(FaultTracker(CLASSES, params), seq).index(FAULT)
    assert (at1 - at0) * DT >= 1.0 - 1e-9
    turns = [k >= at0 + 3 for k in range(len(seq))]
    assert feed(FaultTracker(CLASSES, params), seq, steady=turns).index(FAULT) == at0 + 3
    # The longer of the two holds applies, and declare_hold_s holds on steady walks too.
    both = TrackerParams(declare_hold_s=1.5, unsteady_hold_s=0.5)
    at2 = feed(FaultTracker(CLASSES, both), seq).index(FAULT)
    assert (at2 - at0) * DT >= 1.5 - 1e-9
    always = TrackerParams(declare_hold_s=1.0)
    assert FAULT not in feed(FaultTracker(CLASSES, always), burst, steady=[True] * len(burst))
    at3 = feed(FaultTracker(CLASSES, always), seq, steady=[True] * len(seq)).index(FAULT)
    assert (at3 - at0) * DT >= 1.0 - 1e-9
    # The unknown fault waits the unsteady hold too, and not on a steady walk.
    spread = np.full(19, 0.6 / 17)
    spread[0] = 0.02
    spread[[4, 5, 8]] = [0.15, 0.12, 0.11]
    spread /= spread.sum()
    useq = [proba(-1)] * 20 + [spread] * 100
    u0 = feed(FaultTracker(CLASSES), useq).index(UNKNOWN_FAULT)
    long_hold = TrackerParams(unsteady_hold_s=4.0)
    u1 = feed(FaultTracker(CLASSES, long_hold), useq).index(UNKNOWN_FAULT)
    assert (u1 - u0) * DT >= 4.0 - 1e-9
    u2 = feed(FaultTracker(CLASSES, long_hold), useq, steady=[True] * len(useq))
    assert u2.index(UNKNOWN_FAULT) == u0
    with pytest.raises(ConfigError):
        TrackerParams(unsteady_hold_s=-0.1)


def test_replay_passes_the_walks_steadiness_to_the_tracker():
    """replay() says a decision is steady when the model's regularity score is below its gate."""

    class Model:  # the part of DiagnosisModel replay() uses here
        measures_regularity = True
        gated = False
        change_precision = None
        explain = None

        def __init__(self, score: float) -> None:
            self.score = score

        def regularity_meter(self):  # a meter that always gives the same score
            score = self.score
            return type("Meter", (), {"update": lambda self, t, x: score})()

        def novelty_batch(self, x: np.ndarray) -> np.ndarray:
            return np.zeros(len(x))

        def evidence(self, p1, x, reg, nov):
            return p1

        def steady(self, r: float) -> bool:
            return bool(r < 1.0)

    seq = [proba(-1)] * 50 + [proba(9, 0.7)] * 12 + [proba(-1, 0.95)] * 100
    t = np.arange(len(seq)) * DT
    x = np.zeros((len(seq), 3))
    params = TrackerParams(unsteady_hold_s=1.0)
    rough = np.full(len(seq), 2.0)
    calm = np.full(len(seq), 0.5)
    for reg, declared in ((rough, False), (calm, True)):
        changes, _ = replay(t, np.vstack(seq), CLASSES, params, Model(0.0), x, regularity=reg)
        assert any(c.state == FAULT for c in changes) is declared
        # Without the scores given, replay() takes them from the model's own meter (a model
        # that measures regularity, gated or not).
        changes, _ = replay(t, np.vstack(seq), CLASSES, params, Model(float(reg[0])), x)
        assert any(c.state == FAULT for c in changes) is declared


def test_a_suspect_names_its_joint_but_sets_no_mask_bit():
    tr = FaultTracker(CLASSES)
    for k in range(200):
        tr.update(k * DT, proba(-1) if k < 50 else proba(5, 0.7))
        s = tr.snapshot()
        if s.state == SUSPECT:
            assert s.joint == 5 and s.joint_mask == 0
            return
    raise AssertionError("never suspect")


def test_declared_fault_latches_until_reset():
    tr = FaultTracker(CLASSES)
    feed(tr, [proba(7, 0.8)] * 40)
    assert tr.state == FAULT
    states = feed(tr, [proba(-1, 0.95)] * 600, t0=4.0)  # a minute of healthy evidence
    assert set(states) == {FAULT}
    assert tr.snapshot().joint == 7
    assert tr.acknowledge("alice") and tr.snapshot().acknowledged
    reason = tr.snapshot().reason
    assert tr.acknowledge("bob") and tr.snapshot().reason == reason  # idempotent
    tr.reset("alice")
    s = tr.snapshot()
    assert s.state == OK and not s.latched and s.joint == -1 and "alice" in s.reason
    assert set(feed(tr, [proba(-1)] * 100, t0=70.0)) == {OK}


def test_auto_clear_after_configured_healthy_time():
    tr = FaultTracker(CLASSES, TrackerParams(auto_clear_s=5.0))
    feed(tr, [proba(7, 0.8)] * 40)
    assert tr.state == FAULT
    states = feed(tr, [proba(-1, 0.95)] * 200, t0=4.0)
    assert states[-1] == OK
    cleared = states.index(OK)
    assert cleared * DT >= 5.0  # not before the healthy period
    assert "auto-cleared" in tr.snapshot().reason


def test_stale_on_silence_then_back():
    tr = FaultTracker(CLASSES, TrackerParams(stale_after_s=2.0))
    feed(tr, [proba(-1)] * 10)
    assert not tr.mark_stale(1.0) and tr.state == OK
    assert tr.mark_stale(2.5) and tr.state == STALE
    assert not tr.mark_stale(3.0)  # reported once
    assert tr.snapshot().level == "STALE"
    assert tr.update(2.0, proba(-1))  # a decision again: a state change back
    assert tr.state == OK


def test_latched_fault_survives_staleness():
    tr = FaultTracker(CLASSES)
    feed(tr, [proba(3, 0.8)] * 40)
    tr.mark_stale(10.0)
    assert tr.state == STALE and tr.snapshot().joint == 3
    tr.update(20.0, proba(-1))
    assert tr.state == FAULT


def test_no_flapping_at_the_boundary():
    """Evidence hovering at the suspect threshold must not toggle the state every decision."""
    tr = FaultTracker(CLASSES)
    # Alternating mildly faulty / healthy decisions for a minute.
    seq = [proba(9, 0.5) if k % 2 else proba(-1, 0.5) for k in range(600)]
    states = feed(tr, seq)
    changes = sum(a != b for a, b in zip(states, states[1:], strict=False))
    assert changes <= 4, changes
    assert FAULT not in states


def test_spread_probabilities_become_unknown_fault():
    tr = FaultTracker(CLASSES)
    spread = np.full(19, 0.6 / 17)
    spread[0] = 0.02  # not healthy ...
    spread[[4, 5, 8]] = [0.15, 0.12, 0.11]  # ... and no joint stands out
    spread /= spread.sum()
    states = feed(tr, [proba(-1)] * 20 + [spread] * 100)
    assert UNKNOWN_FAULT in states and FAULT not in states
    assert tr.snapshot().joint_mask == 0


def test_novelty_turns_a_confident_wrong_joint_into_unknown():
    base = [proba(-1)] * 20
    tr = FaultTracker(CLASSES)
    for k, p in enumerate(base):
        tr.update(k * DT, p)
    for k in range(100):
        tr.update(2.0 + k * DT, proba(11, 0.6), novelty=4.0)
    assert tr.state == UNKNOWN_FAULT


def test_bad_input_is_refused():
    tr = FaultTracker(CLASSES)
    with pytest.raises(ValueError):
        tr.update(0.0, np.ones(5))
    with pytest.raises(ValueError):
        tr.update(0.0, np.full(19, np.nan))
    with pytest.raises(ConfigError):
        FaultTracker([0, 1, 2])
    with pytest.raises(ConfigError):
        TrackerParams(declare_p=0.4, suspect_p=0.5)
    with pytest.raises(ConfigError):
        TrackerParams(declare_hold_s=-0.5)
    with pytest.raises(ConfigError):
        TrackerParams.from_dict({"no_such_thing": 1.0})


def test_diagnosis_model_round_trip_and_evidence():
    rng = np.random.default_rng(0)
    cols = ["pitch_mean", "pitch_h1c", "pitch_h1s", "roll_std"]
    y = np.repeat(np.arange(-1, 18), 40)
    x = rng.normal(size=(y.size, 4))
    x[y == 4, 1] += 6.0  # joint 4 moves the first pitch harmonic
    runs = np.repeat(np.arange(y.size // 10), 10)
    dm = fit_diagnosis(x, y, runs, cols, n_components=3)
    again = type(dm).from_dict(dm.to_dict(), columns=cols)
    row = x[y == 4][0]
    assert again.novelty(row) == pytest.approx(dm.novelty(row))
    names, z, phase = dm.explain(row, top=2)
    assert names[0] == "pitch_h1c" and z[0] > 3
    assert phase[0] in (0.0, 0.5)  # a pure cosine deviation peaks at phase 0 (or 0.5)
    assert dm.novelty(row + 50.0) > 5 * dm.novelty(row)


def test_replay_matches_a_hand_fed_tracker():
    seq = [proba(-1)] * 30 + [proba(2, 0.75)] * 40
    t = np.arange(len(seq)) * DT
    changes, tr = replay(t, np.vstack(seq), CLASSES, TrackerParams())
    hand = FaultTracker(CLASSES)
    feed(hand, seq)
    assert tr.snapshot().declared_t == hand.snapshot().declared_t
    assert [c.state for c in changes][-1] == FAULT


def test_explain_cli_on_a_simulated_run(tmp_path):
    """``hexfault explain`` on a real simulated locked-joint run, with the default model."""
    import subprocess

    from support import PYTHON

    from hexfault.cli.default_model import ensure_default_model
    from hexfault.method.dataset import write_csv
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
    from hexfault.simulator.presets import run_specs

    model = ensure_default_model(progress=False)
    specs = run_specs("realistic", 1, 25.0, 4242, labels=(3,))
    csv = write_csv(tmp_path / "run.csv", rows_to_dataset(simulate_runs(specs, 0.1, jobs=1,
                                                                         progress=False)))
    png = tmp_path / "why.png"
    proc = subprocess.run(
        [PYTHON, "-m", "hexfault", "explain", "--model", str(model), "--data", str(csv),
         "--run", str(specs[0].run_id), "--png", str(png)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "truth J3 L2-coxa" in proc.stdout
    assert png.is_file() and png.stat().st_size > 10_000
    bad = subprocess.run(
        [PYTHON, "-m", "hexfault", "explain", "--model", str(model), "--data", str(csv),
         "--run", "999"], capture_output=True, text=True, timeout=60,
    )
    assert bad.returncode == 2 and "run '999' is not in" in bad.stderr
