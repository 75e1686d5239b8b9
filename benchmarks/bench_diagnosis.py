"""The fault-state layer measured as its users live with it: per fault episode, per
robot-hour of healthy walking, on faults it was never trained on, and per decision.

Writes ``benchmarks/results/diagnosis.json``. Run:
``.venv/bin/python benchmarks/bench_diagnosis.py`` (about 15-25 min on 2 cores; ``--quick``
for a small smoke run).

Everything goes through the deployed code: training is ``hexfault train``'s
:func:`hexfault.cli.method.train_bundle` (TSRF + the diagnosis model in the bundle); the
streams are the simulator's runs featurised by :func:`hexfault.features.streaming.offline_rows`
at 10 Hz (the live featurizer's rows, tested equal); P1 comes from the bundle's
:class:`hexfault.inference.bundle.Stage1Model` and the states from
:class:`hexfault.diagnosis.FaultTracker` via :func:`hexfault.diagnosis.replay`, the object
stage 1 runs.

Seeds (fixed here; none of them was used to train or tune anything):

- training: simulator seed ``TRAIN_SEED`` = 0 (the first 10 or 4 runs per class of 60 s);
- the tracker's defaults were tuned on seeds 7 (faulty and healthy) and 8 (passive/weak):
  ``TUNE_SEEDS``, never evaluated here;
- evaluation: ``EVAL_FAULT_SEED`` = 9001 (18 joints x 6 locked-joint walks of 60 s, onset
  mid-walk), ``EVAL_HEALTHY_SEED`` = 9002 (600 healthy walks of 60 s = 10 robot-hours; 60 s
  because the rough height field is 24 m across and longer walks leave it),
  ``EVAL_UNSEEN_SEED`` = 9003 (fault modes never trained on: ``UNSEEN_MODES``, drawn per
  run; a ``double`` or ``short-tibia`` run counts as "right leg" when the declared joint is on
  one of the fault's legs).

All on the ``realistic`` preset (random heading, gait +-20 %, rough terrain in 35 % of runs,
friction, payload, sensor noise).

Models: TSRF on 10 and 4 runs per class (plus the cautious tracker profile), SGRF and LR on
the same rows (``--models``), TSRF with ``--extra-healthy`` more healthy walks, TSRF with those
walks and the fault transplant onto ``--augment`` of them (``hexfault train --augment``), and
the default model of ``hexfault up``. ``--keep DIR`` keeps the bundles;
``bench_diagnosis_profiles.py`` measures kept bundles under other tracker profiles.

``--linear-evidence S`` (default ``LINEAR_SHARE`` = 0.5, ``hexfault train``'s default with
the extended features) trains every TSRF bundle and the default model with the linear
evidence model at weight S, gated by ``--linear-gate G`` (default 1.0, ``off`` = ungated;
``hexfault train --linear-evidence/--linear-gate``; the state then weighs ``(1-S) P1 + S
P_lin`` on steady walks: docs/diagnosis.md#linear-evidence); the SGRF and LR rows always have
it off, so each measures that stage-1 model alone. ``results/diagnosis.json`` is the run at
the defaults; ``results/diagnosis_p1.json`` the run with ``--linear-evidence 0`` (the fault
state on P1 alone, the default until 2026-12-17); ``results/diagnosis_linear.json`` the run
with ``--linear-evidence 0.3 --linear-gate off``.

``--change-weight W`` measures every TSRF bundle and the default model with the tracker's
``change_weight`` at W (the within-walk change score against healthy:
``hexfault.diagnosis.change``; ``hexfault stage1 --diagnosis change_weight=W``); the SGRF and
LR rows keep it off. ``results/diagnosis_change.json`` is the run with ``--change-weight 4
--models TSRF --out benchmarks/results/diagnosis_change.json``.

``--lda-components K`` (default 18) also trains TSRF with K discriminant directions
(``hexfault train --lda-components K``; 0 = not) on 10 and 4 runs per class: rows
``10+lda18`` and ``4+lda18`` beside the paper's method. ``--default-lda-components K``
overrides the default model's recipe value (0 reproduces the runs before 2026-12-17 17:00 UTC,
whose default model had none).

``--mirror`` also trains TSRF with the left-right mirror images (``hexfault train --mirror``,
``hexfault.method.mirror``) on every ``--runs-per-class`` set: rows ``<n>+mirror`` and, with
``--lda-components K``, ``<n>+mirror+lda<K>``; with ``--augment`` also every transplant row
with the mirror and the K directions (``<n>+30h+aug8+mirror+lda<K>``); ``--default-mirror
on|off`` overrides the default model's recipe. ``results/diagnosis_mirror.json`` is
``--models TSRF --extra-healthy 0 --augment 0 --no-default-model --mirror --lda-components 18
--out benchmarks/results/diagnosis_mirror.json``; ``results/diagnosis_mirror_aug.json`` is
``--runs-per-class 4 --models TSRF --no-default-model --mirror --lda-components 18
--mirrored-transplant-only --out benchmarks/results/diagnosis_mirror_aug.json`` (its
unmirrored row ``4+30h+aug8`` is in ``diagnosis.json``).

``--mine N`` also trains TSRF on every ``--runs-per-class`` set with the hard healthy rows
of a pool of N more healthy walks of the training seed (``hexfault train --healthy-pool``,
``hexfault.method.mining``): rows ``<n>+mine<N>``, ``<n>+mine<N>+lda<K>`` and, with
``--mirror``, ``<n>+mine<N>+mirror+lda<K>`` (``--mine-keys`` picks some).
``results/diagnosis_mined.json`` is ``--runs-per-class 10 4 --models TSRF --extra-healthy 0
--augment 0 --lda-components 18 --no-default-model --mine 300 --mined-only --out
benchmarks/results/diagnosis_mined.json``; ``results/diagnosis_mined_mirror.json`` the same
with ``--mirror --mine-keys 10+mine300+mirror+lda18,4+mine300+mirror+lda18``.

``--add-mode MODE`` also trains TSRF on the largest locked set plus ``--add-runs`` walks per
joint of another fault mode (new walks of the training seed): that mode's walks of the
unseen set are then seen, so read its ``by_mode`` figures. ``results/diagnosis_weak.json`` is
``--models TSRF --runs-per-class 10 --extra-healthy 0 --augment 0 --no-default-model
--add-mode weak --add-runs 10 --out benchmarks/results/diagnosis_weak.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

TRAIN_SEED = 0
TUNE_SEEDS = (7, 8)
EVAL_FAULT_SEED = 9001
EVAL_HEALTHY_SEED = 9002
EVAL_UNSEEN_SEED = 9003
UNSEEN_MODES: tuple[str, ...] = ("passive", "weak", "double", "short-tibia")
DURATION_S = 60.0
DECISION_INTERVAL_S = 0.1
TRAIN_INTERVAL_S = 0.5
ALT_PROFILE: dict[str, float] = {"evidence_weight": 1.0}
"""A more cautious alternative to the defaults, measured beside them (the trade-off)."""


def _streams(specs: list, jobs: int, label: str) -> list[dict[str, Any]]:
    from hexfault.simulator.dataset import simulate_runs

    t0 = time.perf_counter()
    res = simulate_runs(specs, DECISION_INTERVAL_S, jobs=jobs, progress=True)
    print(f"  {label}: {len(res)} runs simulated + featurised in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    out = []
    for spec, r in zip(specs, res, strict=True):
        f = spec.config.fault
        out.append({"label": spec.label, "onset": -1.0 if f is None else f.onset_s,
                    "mode": "none" if f is None else f.mode, "t": r.t, "x": r.extended,
                    "y": r.labels, "joints": () if f is None else f.joints,
                    "legs": () if f is None else f.legs, "terrain": spec.config.terrain})
    return out


def eval_streams(fault_runs: int, healthy_runs: int, unseen_runs: int,
                 jobs: int) -> dict[str, list[dict[str, Any]]]:
    """The evaluation streams: ``fault_runs`` locked walks per joint, ``healthy_runs`` healthy
    walks and ``unseen_runs`` unseen-mode walks per joint, each of ``DURATION_S``, on the
    evaluation seeds."""
    from hexfault.simulator.presets import run_specs

    joints = tuple(range(18))
    print("evaluation streams (seeds never used in training or tuning):", flush=True)
    return {
        "fault": _streams(run_specs("realistic", fault_runs, DURATION_S, EVAL_FAULT_SEED,
                                    labels=joints), jobs, f"faulty (seed {EVAL_FAULT_SEED})"),
        "healthy": _streams(run_specs("realistic", healthy_runs, DURATION_S, EVAL_HEALTHY_SEED,
                                      labels=(-1,)), jobs, f"healthy (seed {EVAL_HEALTHY_SEED})"),
        "unseen": _streams(run_specs("realistic", unseen_runs, DURATION_S, EVAL_UNSEEN_SEED,
                                     UNSEEN_MODES, labels=joints), jobs,
                           f"unseen modes {UNSEEN_MODES} (seed {EVAL_UNSEEN_SEED})"),
    }


def _classify(decl: Any, st: dict[str, Any]) -> str:
    """never / false (before the onset or on a healthy walk) / unknown / right (the joint, or
    one of a double fault's two) / right-leg / wrong."""
    label, onset = st["label"], st["onset"]
    if decl is None:
        return "never"
    if label < 0 or decl.t < onset:
        return "false"
    if decl.state == "unknown-fault":
        return "unknown"
    if decl.joint in (st["joints"] or (label,)):
        return "right"
    if decl.joint // 3 in (st["legs"] or (label // 3,)):
        return "right-leg"
    return "wrong"


@dataclass
class Scorer:
    """What the fault state is measured on: a stage-1 model's P1 and its per-decision answers.

    ``p1(x_raw)`` gives the ``(n, 19)`` stage-1 probabilities (columns in ``classes`` order),
    ``predict(x_raw)`` the decision stage 1 (+ stage 2) would publish; ``theta`` is the
    stage-1 gate (None for a one-stage model: no stage-2 share).
    """

    name: str
    classes: np.ndarray
    p1: Callable[[np.ndarray], np.ndarray]
    predict: Callable[[np.ndarray], np.ndarray]
    theta: float | None
    beta: float | None
    dm: Any  # hexfault.diagnosis.DiagnosisModel


def bundle_scorer(bundle_path: Path) -> Scorer:
    """The deployed path: the bundle's compact stage-1 forest, theta and gated decision."""
    from hexfault.diagnosis import DiagnosisModel
    from hexfault.inference.bundle import load_bundle

    bundle = load_bundle(bundle_path)
    s1 = bundle.stage1
    dm = DiagnosisModel.of_manifest(bundle.manifest)
    assert dm is not None, f"{bundle_path} has no diagnosis model"
    return Scorer("TSRF", np.asarray(bundle.classes), lambda x: s1.proba(s1.scale(x)),
                  lambda x: bundle.predict(x)[0], float(s1.theta), bundle.beta, dm)


def pipeline_scorer(name: str, pipeline: Any, dm: Any) -> Scorer:
    """A fitted one-stage :func:`hexfault.method.baselines.make_model` pipeline (SGRF, LR, ...)
    with the diagnosis model of the same training rows (offline only: bundles hold forests)."""
    classes = np.asarray(pipeline.classes_)

    def p1(x: np.ndarray) -> np.ndarray:
        return pipeline.predict_proba(x)

    return Scorer(name, classes, p1, lambda x: classes[np.argmax(p1(x), axis=1)], None, None,
                  dm)


def evaluate(scorer: Scorer | Path, streams: dict[str, list[dict[str, Any]]],
             params_override: dict[str, float] | None = None) -> dict[str, Any]:
    """Every metric of one model (a bundle path or a :class:`Scorer`) on the streams."""
    from hexfault.diagnosis import (
        FAULT,
        SUSPECT,
        UNKNOWN_FAULT,
        TrackerParams,
        first_declaration,
        replay,
    )
    from hexfault.diagnosis.regularity import regularity_scores

    sc = bundle_scorer(scorer) if isinstance(scorer, Path) else scorer
    dm = sc.dm
    pd = dict(dm.params)
    pd.update(params_override or {})
    # ``linear_share`` is the diagnosis model's, not the tracker's: a bundle with a linear
    # evidence model can be measured at another share (0 = P1 alone) without retraining.
    if "linear_share" in pd:
        dm = dataclasses.replace(dm, linear_share=float(pd.pop("linear_share")))
    # So are ``linear_gate`` (the regularity gate of that evidence; 0 = no gate, the blend on
    # every row as in bundles before the gate) and ``linear_novelty_max``.
    if "linear_gate" in pd:
        g = float(pd.pop("linear_gate"))
        dm = (dataclasses.replace(dm, linear_gate=g) if g > 0
              else dataclasses.replace(dm, regularity_ref=None))
    if "linear_novelty_max" in pd:
        dm = dataclasses.replace(dm, linear_novelty_max=float(pd.pop("linear_novelty_max")))
    params = TrackerParams.from_dict(pd)
    out: dict[str, Any] = {"params": params.to_dict(), "model": sc.name,
                           "linear_share": dm.linear_share,
                           "linear_gate": dm.linear_gate if dm.gated else None,
                           "linear_novelty_max": dm.linear_novelty_max if dm.gated else None}
    escalated = rows = 0
    # Per kind of walk, [escalated, decisions]; the shares are taken after the healthy walks,
    # like the overall share (the unseen-mode walks are not in either).
    esc_by: dict[str, list[int]] = {"fault": [0, 0], "healthy": [0, 0], "unseen": [0, 0]}

    def run(stream: dict[str, Any], kind: str) -> tuple[Any, Any, np.ndarray, Any, np.ndarray]:
        p1 = sc.p1(stream["x"])
        # Computed once here, for the tracker and for the evidence accuracy below.
        nov = dm.novelty_batch(stream["x"])
        # The regularity scores a per-robot meter gives (None: the model has no meter).
        reg = (regularity_scores(dm.regularity_meter(), stream["t"], stream["x"])
               if dm.measures_regularity else None)
        changes, tracker = replay(stream["t"], p1, sc.classes, params, dm, stream["x"],
                                  novelty=nov, regularity=reg)
        nonlocal escalated, rows
        if sc.theta is not None:
            low = int(np.sum(p1.max(axis=1) <= sc.theta))
            escalated += low
            esc_by[kind][0] += low
        rows += int(p1.shape[0])
        esc_by[kind][1] += int(p1.shape[0])
        return changes, tracker, p1, reg, nov

    # -- faulty episodes
    outcomes: dict[str, int] = {}
    latency: list[float] = []
    first_raw: list[float] = []
    per_joint: dict[int, dict[str, int]] = {}
    joint_lat: dict[int, list[float]] = {}
    ev_correct = 0
    # [right, decisions] per faulty walk: decisions of one walk are not independent (a walk the
    # forest calls healthy is wrong for all of it), so the interval resamples whole walks.
    walk_counts: list[list[int]] = []
    for st in streams["fault"]:
        changes, _, p1, reg, nov = run(st, "fault")
        d = first_declaration(changes)
        c = _classify(d, st)
        outcomes[c] = outcomes.get(c, 0) + 1
        per_joint.setdefault(st["label"], {}).setdefault(c, 0)
        per_joint[st["label"]][c] += 1
        if c == "right":
            latency.append(d.t - st["onset"])
            joint_lat.setdefault(st["label"], []).append(d.t - st["onset"])
        raw = sc.classes[np.argmax(p1, axis=1)]
        ok = np.flatnonzero((raw == st["label"]) & (st["t"] >= st["onset"]))
        first_raw.append(float(st["t"][ok[0]] - st["onset"]) if ok.size else float("inf"))
        pred = sc.predict(st["x"])
        walk_counts.append([int(np.sum(pred == st["y"])), int(pred.size)])
        ev = sc.classes[np.argmax(dm.evidence(p1, st["x"], reg, nov), axis=1)]
        ev_correct += int(np.sum(ev == st["y"]))
    correct = sum(right for right, _ in walk_counts)
    total = sum(n for _, n in walk_counts)
    n = len(streams["fault"])
    lat = np.asarray(latency)
    out["episodes"] = {
        "n": n, "outcomes": outcomes,
        "right_share": outcomes.get("right", 0) / n,
        "wrong_joint_share": (outcomes.get("wrong", 0) + outcomes.get("right-leg", 0)) / n,
        "unknown_share": outcomes.get("unknown", 0) / n,
        "never_share": outcomes.get("never", 0) / n,
        "false_before_onset": outcomes.get("false", 0),
        "latency_median_s": float(np.median(lat)) if lat.size else None,
        "latency_p90_s": float(np.quantile(lat, 0.9)) if lat.size else None,
        "first_correct_raw_decision_median_s": float(np.median(first_raw)),
        "per_joint": {str(k): v for k, v in sorted(per_joint.items())},
        "per_joint_latency_max_s": {str(k): max(v) for k, v in sorted(joint_lat.items())},
        # Joints whose every walk was declared right within 3 s (the default model's target).
        "joints_all_right_within_3s": sum(
            1 for j, v in per_joint.items()
            if v.get("right", 0) == sum(v.values()) and max(joint_lat.get(j, [99.0])) <= 3.0
        ),
    }
    # -- healthy hours
    false_decl = suspect_eps = 0
    hours = 0.0
    h_correct = h_total = 0
    for st in streams["healthy"]:
        changes, *_ = run(st, "healthy")
        hours += (st["t"][-1] - st["t"][0]) / 3600.0 if st["t"].size else 0.0
        false_decl += sum(c.state in (FAULT, UNKNOWN_FAULT) for c in changes)
        suspect_eps += sum(c.state == SUSPECT for c in changes)
        pred = sc.predict(st["x"])
        h_correct += int(np.sum(pred == st["y"]))
        h_total += int(pred.size)
    out["healthy"] = {
        "robot_hours": hours, "false_declarations": false_decl,
        "false_declarations_per_hour": false_decl / hours if hours else None,
        "suspect_episodes": suspect_eps,
        "suspect_episodes_per_hour": suspect_eps / hours if hours else None,
        "raw_fault_decisions_per_hour": (h_total - h_correct) / hours if hours else None,
    }
    out["per_decision"] = {
        "stage2_share_new_walks": None if sc.theta is None else escalated / max(rows, 1),
        # The share depends on the mix: healthy walking is mostly confident, faults are not.
        "stage2_share_by_walks": None if sc.theta is None else {
            k: esc_by[k][0] / max(esc_by[k][1], 1) for k in ("fault", "healthy")},
        "beta": sc.beta,
        "accuracy_all_streams": (correct + h_correct) / max(total + h_total, 1),
        "accuracy_fault_walks": correct / max(total, 1),
        # ``diagnosis_table.py --intervals`` turns these into a walk-bootstrap interval.
        "fault_walk_decisions": walk_counts,
        # The argmax of what the fault state weighs (P1 blended with the linear evidence
        # model); equal to stage 1's own argmax when the bundle has no linear model.
        "evidence_accuracy_fault_walks": ev_correct / max(total, 1),
        "linear_share": dm.linear_share,
        "healthy_decisions_named_a_fault": (h_total - h_correct) / max(h_total, 1),
    }
    # -- unseen modes
    u: dict[str, int] = {}
    by_mode: dict[str, dict[str, int]] = {}
    for st in streams["unseen"]:
        changes, *_ = run(st, "unseen")
        c = _classify(first_declaration(changes), st)
        u[c] = u.get(c, 0) + 1
        by_mode.setdefault(st["mode"], {}).setdefault(c, 0)
        by_mode[st["mode"]][c] += 1
    nu = max(len(streams["unseen"]), 1)
    out["unseen"] = {
        "n": len(streams["unseen"]), "outcomes": u, "by_mode": by_mode,
        "unknown_or_right_leg_share": (u.get("unknown", 0) + u.get("right", 0)
                                       + u.get("right-leg", 0)) / nu,
        "confident_wrong_joint_share": u.get("wrong", 0) / nu,
        "never_share": u.get("never", 0) / nu,
    }
    return out


def stage2_share(bundle_path: Path, streams: dict[str, list[dict[str, Any]]]) -> float:
    """Share of all evaluation decisions whose stage-1 confidence is at or below theta."""
    sc = bundle_scorer(bundle_path)
    assert sc.theta is not None
    low = n = 0
    for group in streams.values():
        for st in group:
            conf = sc.p1(st["x"]).max(axis=1)
            low += int(np.sum(conf <= sc.theta))
            n += int(conf.size)
    return low / max(n, 1)


def tracker_cost(bundle_path: Path, n: int = 20000) -> dict[str, float]:
    """Cost of one tracker update, one novelty score, one evidence blend and (when the bundle
    has a change detector) one change-score update and (when it gates its linear evidence) one
    regularity-meter update per decision, µs (median of 5)."""
    from hexfault.diagnosis import ChangeDetector, DiagnosisModel, FaultTracker, TrackerParams
    from hexfault.inference.bundle import load_bundle

    b = load_bundle(bundle_path)
    dm = DiagnosisModel.of_manifest(b.manifest)
    assert dm is not None, f"{bundle_path} has no diagnosis model"
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(19), size=256)
    x = dm.healthy_mean + rng.normal(size=(256, len(dm.columns))) * dm.healthy_std
    upd, nov, lin, chg, reg = [], [], [], [], []
    for _ in range(5):
        tr = FaultTracker(b.classes, TrackerParams.from_dict(dm.params), explain=dm.explain)
        t0 = time.perf_counter()
        for k in range(n):
            tr.update(k * 0.1, p[k % 256], 0.5, x[k % 256])
        upd.append((time.perf_counter() - t0) / n * 1e6)
        t0 = time.perf_counter()
        for k in range(n // 4):
            dm.novelty(x[k % 256])
        nov.append((time.perf_counter() - t0) / (n // 4) * 1e6)
        t0 = time.perf_counter()
        for k in range(n // 4):
            # Regularity and novelty 0: a gated blend is measured open, as on a steady walk.
            dm.evidence(p[k % 256], x[k % 256], 0.0, 0.0)
        lin.append((time.perf_counter() - t0) / (n // 4) * 1e6)
        if dm.change_precision is not None:
            det = ChangeDetector(dm)
            t0 = time.perf_counter()
            for k in range(n // 4):
                det.update(k * 0.1, x[k % 256])
            chg.append((time.perf_counter() - t0) / (n // 4) * 1e6)
        if dm.gated:
            meter = dm.regularity_meter()
            t0 = time.perf_counter()
            for k in range(n // 4):
                meter.update(k * 0.1, x[k % 256])
            reg.append((time.perf_counter() - t0) / (n // 4) * 1e6)
    return {"tracker_update_us": float(np.median(upd)), "novelty_us": float(np.median(nov)),
            "evidence_us": float(np.median(lin)), "linear_share": dm.linear_share,
            "change_us": float(np.median(chg)) if chg else None,
            "regularity_us": float(np.median(reg)) if reg else None}


def mined_variants(args: argparse.Namespace) -> list[tuple[str, int, bool, int]]:
    """The ``--mine`` rows these flags train, in order: ``(key, runs per class, mirror,
    discriminant directions)``; the mirrored row only with ``--mirror``."""
    out = []
    for rpc in args.runs_per_class:
        combos = [(False, lda) for lda in sorted({0, args.lda_components})]
        if args.mirror:
            combos.append((True, args.lda_components))
        for mir, lda in combos:
            key = f"{rpc}+mine{args.mine}" + ("+mirror" if mir else "") + (
                f"+lda{lda}" if lda else "")
            out.append((key, rpc, mir, lda))
    return out


def main() -> int:
    from hexfault.argtypes import positive_or_off
    from hexfault.diagnosis.model import LINEAR_SHARE
    from hexfault.diagnosis.regularity import LINEAR_GATE

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-per-class", type=int, nargs="+", default=[10, 4])
    ap.add_argument("--fault-runs", type=int, default=6, help="eval walks per joint")
    ap.add_argument("--healthy-runs", type=int, default=620,
                    help="eval healthy walks of 60 s (620: 10 robot-hours of decisions, the "
                         "first ~2.5 s of each walk filling the feature window)")
    ap.add_argument("--unseen-runs", type=int, default=4, help="unseen-mode walks per joint")
    ap.add_argument("--trees", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="small smoke run (not for the README)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "diagnosis.json"))
    ap.add_argument("--keep", default=None, help="keep the trained bundles here")
    ap.add_argument("--models", default="TSRF,SGRF,LR",
                    help="stage-1 models compared at the state level (TSRF always, through "
                         "its bundle; the others as scikit-learn pipelines on the same rows)")
    ap.add_argument("--compare-at", type=int, nargs="+", default=[10],
                    help="runs-per-class sets on which the other --models are measured")
    ap.add_argument("--extra-healthy", type=int, default=30,
                    help="also train TSRF on the largest runs-per-class set plus this many "
                         "more healthy runs of 60 s (0: skip)")
    ap.add_argument("--augment", type=int, default=8, metavar="K",
                    help="also train TSRF on every runs-per-class set plus the --extra-healthy "
                         "runs with the fault transplant onto K healthy runs (hexfault train "
                         "--augment K; 0: skip)")
    ap.add_argument("--row-split-check", action="store_true",
                    help="also train the largest set with theta calibrated on rows (the old "
                         "default) and measure its stage-2 share on the new walks")
    ap.add_argument("--linear-evidence", type=float, default=LINEAR_SHARE, metavar="S",
                    help="train TSRF and the default model with the linear evidence model at "
                         "weight S (hexfault train --linear-evidence; default %(default)s, "
                         "as hexfault train with the extended features; 0 = off)")
    ap.add_argument("--linear-gate", type=positive_or_off, default=LINEAR_GATE, metavar="G",
                    help="with --linear-evidence: its regularity gate (hexfault train "
                         "--linear-gate; default %(default)s, 'off' = no gate)")
    ap.add_argument("--change-weight", type=float, default=0.0, metavar="W",
                    help="measure TSRF and the default model with the tracker's change_weight "
                         "at W (the within-walk change score; default 0, off)")
    ap.add_argument("--add-mode", default=None, metavar="MODE",
                    help="also train TSRF on the largest runs-per-class set plus --add-runs "
                         "walks per joint of fault mode MODE (e.g. weak; new walks of the "
                         "training seed): does a mode the state misses become nameable once "
                         "it is in the training data? Its walks in the unseen set are then "
                         "seen: read that mode's by_mode figures, not the unseen share")
    ap.add_argument("--add-runs", type=int, default=10, metavar="N",
                    help="walks per joint of --add-mode (default 10)")
    ap.add_argument("--lda-components", type=int, default=18, metavar="K",
                    help="also train TSRF with K discriminant directions on every "
                         "--runs-per-class set (rows '<n>+lda<K>'; default 18, 0 = not)")
    ap.add_argument("--mirror", action="store_true",
                    help="also train TSRF with the left-right mirror augmentation on every "
                         "--runs-per-class set (hexfault train --mirror): rows '<n>+mirror', "
                         "and '<n>+mirror+lda<K>' with --lda-components K")
    ap.add_argument("--mirrored-transplant-only", action="store_true",
                    help="with --mirror and --augment: train and measure only the mirrored "
                         "transplant rows (the others are in an earlier results file)")
    ap.add_argument("--mine", type=int, default=0, metavar="N",
                    help="also train TSRF on every --runs-per-class set with the hard healthy "
                         "rows of a pool of N more healthy walks of the training seed, rows at "
                         "10 Hz (hexfault train --healthy-pool; rows '<n>+mine<N>', "
                         "'<n>+mine<N>+lda<K>' with --lda-components K, and with --mirror "
                         "'<n>+mine<N>+mirror+lda<K>'; 0 = not)")
    ap.add_argument("--mine-keys", default=None, metavar="KEYS",
                    help="with --mine: train and measure only these mined rows, "
                         "comma-separated (e.g. '10+mine300+mirror+lda18', a row --mirror "
                         "adds)")
    ap.add_argument("--mined-only", action="store_true",
                    help="with --mine: train and measure only the mined rows (the others are "
                         "in an earlier results file)")
    ap.add_argument("--default-mirror", choices=("on", "off"), default=None,
                    help="the default model's mirror augmentation instead of its recipe's")
    ap.add_argument("--default-lda-components", type=int, default=None, metavar="K",
                    help="the default model's discriminant directions instead of its "
                         "recipe's (0 before 2026-12-17 17:00 UTC)")
    ap.add_argument("--no-default-model", action="store_true",
                    help="skip training and measuring the default model of hexfault up")
    ap.add_argument("--default-runs-per-class", type=int, default=None, metavar="N",
                    help="train the default model on N runs per class instead of its "
                         "recipe's (the runs of 2026-12-16 and 17 before 14:30 UTC used 12)")
    ap.add_argument("--default-healthy-runs", type=int, default=None, metavar="N",
                    help="healthy runs in all for the default model instead of its recipe's "
                         "(36 with 12 runs per class before 2026-12-17 14:30 UTC)")
    args = ap.parse_args()
    if args.quick:
        args.fault_runs, args.healthy_runs, args.unseen_runs = 1, 10, 1
        args.runs_per_class = [4]
        args.extra_healthy = min(args.extra_healthy, 2)
        args.compare_at = [4]

    from hexfault.cli.method import train_bundle
    from hexfault.method.baselines import MODEL_NAMES, make_model
    from hexfault.method.dataset import feature_matrix
    from hexfault.provenance import machine_info
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
    from hexfault.simulator.presets import run_specs

    others = [m for m in args.models.split(",") if m and m != "TSRF"]
    for m in others:
        if m not in MODEL_NAMES:
            ap.error(f"unknown model {m!r}; choose from {', '.join(MODEL_NAMES)}")
    if args.change_weight < 0:
        ap.error("--change-weight must be >= 0")
    from hexfault.simulator import FAULT_MODES

    if args.add_mode is not None and (args.add_mode not in FAULT_MODES
                                      or args.add_mode == "locked"):
        ap.error(f"--add-mode must be one of {', '.join(m for m in FAULT_MODES if m != 'locked')}")
    if args.add_runs < 1:
        ap.error("--add-runs must be >= 1")
    # --mine's checks before minutes of simulation.
    if args.mine < 0:
        ap.error("--mine must be >= 0")
    if (args.mined_only or args.mine_keys) and not args.mine:
        ap.error("--mined-only and --mine-keys need --mine N")
    if args.mined_only and args.mirror and args.augment and args.extra_healthy:
        ap.error("--mined-only measures the mined rows only: leave out --augment or "
                 "--extra-healthy (the mirrored transplant rows)")
    if args.mine_keys:
        known = {key for key, *_ in mined_variants(args)}
        unknown = sorted(set(args.mine_keys.split(",")) - known)
        if unknown:
            ap.error(f"--mine-keys: no such mined row {', '.join(unknown)}; these flags give "
                     f"{', '.join(sorted(known))}")
    for flag, v in (("--default-runs-per-class", args.default_runs_per_class),
                    ("--default-healthy-runs", args.default_healthy_runs)):
        if v is not None and v < 1:
            ap.error(f"{flag} must be >= 1")
    for flag, v in (("--lda-components", args.lda_components),
                    ("--default-lda-components", args.default_lda_components)):
        if v is not None and not 0 <= v <= 18:
            ap.error(f"{flag} must be 0..18")
    # Tracker overrides of every TSRF and default-model row (the bundle's defaults otherwise).
    tracker: dict[str, float] = {"change_weight": args.change_weight} if args.change_weight \
        else {}
    t_start = time.perf_counter()
    streams = eval_streams(args.fault_runs, args.healthy_runs, args.unseen_runs, args.jobs)
    max_rpc = max(args.runs_per_class)
    t0 = time.perf_counter()
    specs = run_specs("realistic", max_rpc, DURATION_S, TRAIN_SEED)
    train_runs = simulate_runs(specs, TRAIN_INTERVAL_S, jobs=args.jobs, progress=True)
    print(f"training runs (seed {TRAIN_SEED}): {len(train_runs)} in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hexfault-diag-"))
    results: dict[str, Any] = {}
    cost = None

    def locked_runs(rpc: int) -> list[Any]:
        """The first ``rpc`` locked (and healthy) training runs per class."""
        return [r for s, r in zip(specs, train_runs, strict=True) if s.index < rpc]

    def more_walks(n: int, first_id: int, labels: tuple[int, ...],
                   modes: tuple[str, ...] = ("locked",), skip: int = 0,
                   interval_s: float = TRAIN_INTERVAL_S) -> list[Any]:
        """``n`` new walks per label of the training seed (the indices after the largest
        locked set's, and after ``skip`` more), with fresh run ids from ``first_id``, rows
        every ``interval_s``."""
        start = max_rpc + skip
        more = [s for s in run_specs("realistic", start + n, DURATION_S, TRAIN_SEED, modes,
                                     labels=labels) if s.index >= start]
        more = [dataclasses.replace(s, run_id=first_id + k) for k, s in enumerate(more)]
        return simulate_runs(more, interval_s, jobs=args.jobs, progress=True)

    def fit_and_measure(key: str, runs: list[Any], source: str, augment: int = 0,
                        lda: int = 0, mirror: bool = False, pool: Any = None
                        ) -> tuple[dict[str, Any], dict[str, Any], Any, Path]:
        """Train the TSRF bundle ``tsrf-<key>`` on ``runs`` as hexfault train does, measure
        it on the evaluation streams and store the result under ``key``: ``(result, training
        metrics, data set, bundle path)``."""
        ds = rows_to_dataset(runs, source=source)
        path = workdir / f"tsrf-{key}"
        t0 = time.perf_counter()
        m = train_bundle(ds, path, feature_set="extended", seed=0, n_estimators=args.trees,
                         sample_interval_s=TRAIN_INTERVAL_S, n_jobs=args.jobs, augment=augment,
                         linear_share=args.linear_evidence, linear_gate=args.linear_gate,
                         lda_components=lda, mirror=mirror, healthy_pool=pool)
        fit_s = time.perf_counter() - t0
        print(f"trained TSRF on {source} ({len(ds)} rows) in {fit_s:.0f} s", flush=True)
        r = evaluate(path, streams, tracker)
        r["train_s"] = fit_s
        r["theta"] = m["theta"]
        r["lda_components"] = lda
        r["mirror"] = m["mirror"]
        r["mining"] = m["mining"]
        results[key] = r
        return r, m, ds, path

    def print_variant(key: str, r: dict[str, Any]) -> None:
        """One progress line with a variant's headline figures."""
        ep, h, un = r["episodes"], r["healthy"], r["unseen"]
        print(f"  {key}: episodes right {ep['right_share']:.3f}, wrong "
              f"{ep['wrong_joint_share']:.3f}, never {ep['never_share']:.3f}; latency "
              f"median {ep['latency_median_s']} s p90 {ep['latency_p90_s']} s; false "
              f"declarations {h['false_declarations']} in {h['robot_hours']:.1f} h; per "
              f"decision {r['per_decision']['accuracy_fault_walks']:.3f}; unseen good "
              f"{un['unknown_or_right_leg_share']:.3f} wrong "
              f"{un['confident_wrong_joint_share']:.3f}", flush=True)

    only = args.mirrored_transplant_only or args.mined_only
    if args.mirrored_transplant_only and not (args.mirror and args.augment and args.extra_healthy):
        ap.error("--mirrored-transplant-only needs --mirror, --augment K and --extra-healthy N")
    if args.mine:
        # Cheap healthy hours: walks of the training seed after every other training walk's
        # indices, rows at the decision rate (the bursts that become false faults last ~1 s).
        t0 = time.perf_counter()
        pool_ds = rows_to_dataset(more_walks(args.mine, 100000, (-1,), skip=args.extra_healthy,
                                             interval_s=DECISION_INTERVAL_S),
                                  source=f"simulator realistic seed={TRAIN_SEED} healthy pool")
        print(f"healthy pool: {args.mine} walks, {len(pool_ds)} rows in "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        wanted = set(args.mine_keys.split(",")) if args.mine_keys else None
        for key, rpc, mir, lda in mined_variants(args):
            if wanted is not None and key not in wanted:
                continue
            r, m, _, _ = fit_and_measure(
                key, locked_runs(rpc), f"simulator realistic seed={TRAIN_SEED} rpc={rpc}",
                lda=lda, mirror=mir, pool=pool_ds)
            print(f"  {key}: {m['mining']['rows_added']} hard healthy rows", flush=True)
            print_variant(key, r)
    for rpc in [] if only else args.runs_per_class:
        r, _, ds, path = fit_and_measure(
            str(rpc), locked_runs(rpc), f"simulator realistic seed={TRAIN_SEED} rpc={rpc}")
        r["cautious_profile"] = evaluate(path, streams, {**ALT_PROFILE, **tracker})
        ep, h, un = r["episodes"], r["healthy"], r["unseen"]
        print(f"  {rpc} runs/class: episodes right {ep['right_share']:.3f}, wrong "
              f"{ep['wrong_joint_share']:.3f}, never {ep['never_share']:.3f}; latency median "
              f"{ep['latency_median_s']} s p90 {ep['latency_p90_s']} s; false declarations "
              f"{h['false_declarations']} in {h['robot_hours']:.1f} h; unseen good "
              f"{un['unknown_or_right_leg_share']:.3f} wrong "
              f"{un['confident_wrong_joint_share']:.3f}",
              flush=True)
        if cost is None:
            cost = tracker_cost(path)
        if others and rpc in args.compare_at:
            x = feature_matrix(ds, "extended")
            # The same training rows' healthy reference and novelty; without the linear
            # evidence model, so each row measures that stage-1 model alone.
            dm = dataclasses.replace(bundle_scorer(path).dm, linear_share=0.0)
            r["other_models"] = {}
            for name in others:
                t0 = time.perf_counter()
                kw: dict[str, Any] = {"n_estimators": args.trees, "n_jobs": args.jobs} \
                    if name in ("SGRF", "PFRF") else {}
                pipe = make_model(name, random_state=0, **kw).fit(x, ds.labels)
                o = evaluate(pipeline_scorer(name, pipe, dm), streams)
                o["train_s"] = time.perf_counter() - t0
                r["other_models"][name] = o
                print(f"  {name}, {rpc} runs/class: episodes right "
                      f"{o['episodes']['right_share']:.3f}, wrong "
                      f"{o['episodes']['wrong_joint_share']:.3f}, latency median "
                      f"{o['episodes']['latency_median_s']} s; false declarations "
                      f"{o['healthy']['false_declarations']}", flush=True)
    if args.lda_components and not only:
        for rpc in args.runs_per_class:
            key = f"{rpc}+lda{args.lda_components}"
            r, _, _, _ = fit_and_measure(key, locked_runs(rpc),
                                         f"simulator realistic seed={TRAIN_SEED} rpc={rpc}",
                                         lda=args.lda_components)
            print_variant(key, r)
    if args.mirror and not only:
        for rpc in args.runs_per_class:
            for lda in sorted({0, args.lda_components}):
                key = f"{rpc}+mirror" + (f"+lda{lda}" if lda else "")
                r, _, _, _ = fit_and_measure(key, locked_runs(rpc),
                                             f"simulator realistic seed={TRAIN_SEED} rpc={rpc}",
                                             lda=lda, mirror=True)
                print_variant(key, r)
    if args.row_split_check:
        # The stage-2 share on new walks with theta calibrated the old way (a stratified 20 %
        # of the rows of the training runs), beside the whole-run default above.
        ds = rows_to_dataset(locked_runs(max_rpc),
                             source=f"simulator realistic seed={TRAIN_SEED}")
        path = workdir / f"tsrf-{max_rpc}-rows"
        m = train_bundle(ds, path, feature_set="extended", seed=0, n_estimators=args.trees,
                         sample_interval_s=TRAIN_INTERVAL_S, n_jobs=args.jobs,
                         group_validation=False, linear_share=args.linear_evidence,
                         linear_gate=args.linear_gate)
        results[str(max_rpc)]["row_split_theta"] = {
            "theta": m["theta"], "stage2_share_new_walks": stage2_share(path, streams)}
        print(f"  row-split theta {m['theta']:.3f}: stage-2 share on new walks "
              f"{results[str(max_rpc)]['row_split_theta']['stage2_share_new_walks']:.3f}",
              flush=True)
    extra_runs: list[Any] = []
    if args.extra_healthy:
        # Healthy walking is cheap to record: the same fault runs plus more healthy runs (the
        # next indices of the same seeded healthy walks, with fresh run ids).
        extra_runs = more_walks(args.extra_healthy, max(s.run_id for s in specs) + 1, (-1,))
    variants = [(max_rpc, 0)] if extra_runs else []
    if args.augment:
        variants += [(rpc, args.augment) for rpc in args.runs_per_class]
    # With --mirror, every transplant variant also with the mirror (and the directions).
    mirrored = [(rpc, k, True) for rpc, k in variants if k] if args.mirror else []
    for rpc, k, mir in ([] if only else [(rpc, k, False) for rpc, k in variants]) + mirrored:
        lda = args.lda_components if mir else 0
        key = f"{rpc}+{len(extra_runs)}h" + (f"+aug{k}" if k else "") + (
            "+mirror" if mir else "") + (f"+lda{lda}" if lda else "")
        r, m, _, _ = fit_and_measure(key, locked_runs(rpc) + extra_runs,
                                     f"simulator realistic seed={TRAIN_SEED} rpc={rpc} + "
                                     f"{len(extra_runs)} healthy", augment=k, lda=lda,
                                     mirror=mir)
        r["augmentation"] = m["augmentation"]
        print(f"  {key}: episodes right {r['episodes']['right_share']:.3f}, never "
              f"{r['episodes']['never_share']:.3f}; false declarations "
              f"{r['healthy']['false_declarations']} in {r['healthy']['robot_hours']:.1f} h; "
              f"per decision {r['per_decision']['accuracy_fault_walks']:.3f}; unseen good "
              f"{r['unseen']['unknown_or_right_leg_share']:.3f}; trained in "
              f"{r['train_s']:.0f} s", flush=True)
    if args.add_mode is not None:
        # Walks with the added fault mode on top of the largest locked set.
        added = more_walks(args.add_runs, max(s.run_id for s in specs) + len(extra_runs) + 1,
                           tuple(range(18)), (args.add_mode,))
        key = f"{max_rpc}+{args.add_mode}{args.add_runs}"
        r, _, _, _ = fit_and_measure(key, locked_runs(max_rpc) + added,
                                     f"simulator realistic seed={TRAIN_SEED} rpc={max_rpc} + "
                                     f"{len(added)} {args.add_mode} walks")
        r["trained_modes"] = ["locked", args.add_mode]
        print(f"  {key}: episodes right {r['episodes']['right_share']:.3f}, never "
              f"{r['episodes']['never_share']:.3f}; false declarations "
              f"{r['healthy']['false_declarations']} in {r['healthy']['robot_hours']:.1f} h; "
              f"{args.add_mode} walks (now seen) {r['unseen']['by_mode'].get(args.add_mode)}",
              flush=True)
    if not args.no_default_model:
        from hexfault.cli.default_model import RECIPE, train_default_model

        path = workdir / "default-model"
        t0 = time.perf_counter()
        recipe = {**RECIPE, "linear_share": args.linear_evidence}
        if args.default_runs_per_class is not None:
            recipe["runs_per_class"] = args.default_runs_per_class
        if args.default_healthy_runs is not None:
            recipe["healthy_runs"] = args.default_healthy_runs
        if args.default_lda_components is not None:
            recipe["lda_components"] = args.default_lda_components
        if args.default_mirror is not None:
            recipe["mirror"] = args.default_mirror == "on"
        train_default_model(path, recipe, progress=True, jobs=args.jobs)
        fit_s = time.perf_counter() - t0
        print(f"default model (recipe {recipe}) trained in {fit_s:.0f} s", flush=True)
        r = evaluate(path, streams, tracker)
        r["train_s"] = fit_s
        r["recipe"] = recipe
        results["default"] = r
        print(f"  default model: episodes right {r['episodes']['right_share']:.3f}, latency "
              f"median {r['episodes']['latency_median_s']} s; false declarations "
              f"{r['healthy']['false_declarations']} in {r['healthy']['robot_hours']:.1f} h",
              flush=True)
    doc = {
        "benchmark": "bench_diagnosis",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "seeds": {"train": TRAIN_SEED, "tuned_on": list(TUNE_SEEDS),
                  "eval_fault": EVAL_FAULT_SEED, "eval_healthy": EVAL_HEALTHY_SEED,
                  "eval_unseen": EVAL_UNSEEN_SEED},
        "unseen_modes": list(UNSEEN_MODES),
        "cautious_profile": ALT_PROFILE,
        "tracker_overrides": tracker,
        "duration_s": DURATION_S,
        "decision_interval_s": DECISION_INTERVAL_S,
        "quick": bool(args.quick),
        "results": results,
        "cost": cost,
        "total_s": time.perf_counter() - t_start,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, default=float)
        fh.write("\n")
    print(f"wrote {args.out} ({doc['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
