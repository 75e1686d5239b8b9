"""Open set: a fault mode the default model was never trained on (two joints of one leg locked
at once; the model knows only single locked joints) must end in ``unknown-fault`` or on the
right leg, never confidently on a joint of another leg. Fixed seed; the margin is measured:
the highest posterior any joint of another leg reached stays below ``declare_p``.
"""

from __future__ import annotations

import numpy as np

from hexfault.diagnosis import (
    FAULT,
    UNKNOWN_FAULT,
    DiagnosisModel,
    FaultTracker,
    TrackerParams,
)
from hexfault.diagnosis.model import LINEAR_SHARE
from hexfault.diagnosis.regularity import regularity_scores

SEED = 5150
RUN_ID = 14  # double fault: joints 6 and 7 (leg L3 coxa + femur), onset mid-walk


def test_unseen_double_fault_is_not_named_as_another_legs_joint():
    from hexfault.cli.default_model import ensure_default_model
    from hexfault.inference.bundle import load_bundle
    from hexfault.simulator.dataset import simulate_runs
    from hexfault.simulator.presets import run_specs

    bundle = load_bundle(ensure_default_model(progress=False))
    s1 = bundle.stage1
    dm = DiagnosisModel.of_manifest(bundle.manifest)
    assert dm is not None
    # The default model's fault state weighs P1 blended with the linear evidence model on
    # steady walks (hexfault train's default with the extended features).
    assert dm.linear_share == LINEAR_SHARE and dm.gated
    params = TrackerParams.from_dict(dm.params)
    specs = run_specs("realistic", 2, 40.0, SEED, ("passive", "double"),
                      labels=tuple(range(0, 18, 3)))
    (spec,) = [s for s in specs if s.run_id == RUN_ID]
    fault = spec.config.fault
    assert fault.mode == "double" and fault.joints == (6, 7) and fault.legs == (2,)
    (run,) = simulate_runs([spec], 0.1, jobs=1, progress=False)
    p1 = s1.proba(s1.scale(run.extended))
    nov = dm.novelty_batch(run.extended)
    # What stage 1's keeper weighs: the gated blend, with a regularity meter per robot.
    reg = regularity_scores(dm.regularity_meter(), run.t, run.extended)
    ev = dm.evidence(p1, run.extended, reg, nov)
    tracker = FaultTracker(bundle.classes, params, explain=dm.explain)
    other_legs = [j for j in range(18) if j // 3 not in fault.legs]
    worst_other = 0.0
    first = None
    for k in range(len(run.t)):
        tracker.update(float(run.t[k]), ev[k], float(nov[k]), run.extended[k])
        post = tracker.posterior()
        worst_other = max(worst_other, float(post[1:19][other_legs].max()))
        if first is None and tracker.state in (FAULT, UNKNOWN_FAULT):
            first = tracker.snapshot()
    assert first is not None, "the double fault was never declared"
    assert first.declared_t >= fault.onset_s
    assert first.state == UNKNOWN_FAULT or first.joint // 3 in fault.legs, first
    margin = params.declare_p - worst_other
    print(f"declared {first.state} joint {first.joint} {first.declared_t - fault.onset_s:.2f} s "
          f"after onset; highest other-leg joint posterior {worst_other:.4f} (margin "
          f"{margin:.4f} below declare_p {params.declare_p})")
    assert margin > 0.5, worst_other  # not even close to naming another leg's joint
    assert np.isfinite(nov).all()
