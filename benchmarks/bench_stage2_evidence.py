"""Should the fault state also fold in stage 2's answers? Measured on the tuning seeds.

Stage 1 keeps the fault state from its own probabilities P1 only (docs/diagnosis.md), so the
state is the same whether or not the edge server answers. This benchmark measures what that
choice costs or saves: the same tracker, the same streams, with three evidence policies for
the decisions stage 1 escalates (max P1 <= θ):

- ``p1``: P1 only (what stage 1 runs);
- ``p2``: stage 2's probabilities P2 replace P1 (the decision the pipeline publishes);
- ``p1_sqrt_p2``: P1 · P2^0.5, renormalised (stage 2 as extra, down-weighted evidence).

It is a design choice, so it is measured on the tuning seeds (``TUNE_SEED`` = 7, the seed the
tracker's defaults were chosen on), never on the evaluation seeds of bench_diagnosis. Training:
TSRF on ``TRAIN_SEED`` = 0, 10 runs per class of 60 s, through ``hexfault train``'s
:func:`hexfault.cli.method.train_bundle`. Writes ``benchmarks/results/stage2_evidence.json``.
Run: ``.venv/bin/python benchmarks/bench_stage2_evidence.py`` (about 15 min on 2 cores).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_diagnosis import DURATION_S, TRAIN_INTERVAL_S, TRAIN_SEED, _classify, _streams  # noqa: E402

TUNE_SEED = 7
POLICIES: tuple[str, ...] = ("p1", "p2", "p1_sqrt_p2")


def evidence(policy: str, p1: np.ndarray, p2: np.ndarray, theta: float) -> np.ndarray:
    """The probabilities the tracker sees under ``policy`` (rows: decisions)."""
    if policy == "p1":
        return p1
    gated = p1.max(axis=1) <= theta
    out = p1.copy()
    if policy == "p2":
        out[gated] = p2[gated]
    elif policy == "p1_sqrt_p2":
        q = p1[gated] * np.sqrt(p2[gated]) + 1e-12
        out[gated] = q / q.sum(axis=1, keepdims=True)
    else:
        raise ValueError(f"unknown policy {policy!r}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fault-runs", type=int, default=3, help="tuning walks per joint")
    ap.add_argument("--healthy-runs", type=int, default=300, help="tuning healthy walks of 60 s")
    ap.add_argument("--runs-per-class", type=int, default=10)
    ap.add_argument("--trees", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--model", default=None,
                    help="use this trained bundle instead of training one (its recipe is "
                         "recorded as given)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results")
                                         / "stage2_evidence.json"))
    args = ap.parse_args()

    from hexfault.cli.method import train_bundle
    from hexfault.diagnosis import DiagnosisModel, TrackerParams, first_declaration, replay
    from hexfault.inference.bench import write_results
    from hexfault.inference.bundle import load_bundle
    from hexfault.provenance import machine_info
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
    from hexfault.simulator.presets import run_specs

    t_start = time.perf_counter()
    joints = tuple(range(18))
    streams = {
        "fault": _streams(run_specs("realistic", args.fault_runs, DURATION_S, TUNE_SEED,
                                    labels=joints), args.jobs, f"faulty (seed {TUNE_SEED})"),
        "healthy": _streams(run_specs("realistic", args.healthy_runs, DURATION_S, TUNE_SEED,
                                      labels=(-1,)), args.jobs, f"healthy (seed {TUNE_SEED})"),
    }
    if args.model:
        path = Path(args.model)
    else:
        specs = run_specs("realistic", args.runs_per_class, DURATION_S, TRAIN_SEED)
        runs = simulate_runs(specs, TRAIN_INTERVAL_S, jobs=args.jobs, progress=True)
        ds = rows_to_dataset(runs, source=f"simulator realistic seed={TRAIN_SEED}")
        path = Path(tempfile.mkdtemp(prefix="hexfault-s2ev-")) / "tsrf"
        # P1 vs P2 as the state's evidence: without the linear evidence (on by default since
        # stage2_evidence.json was measured), so the two differ only there.
        train_bundle(ds, path, feature_set="extended", seed=0, n_estimators=args.trees,
                     sample_interval_s=TRAIN_INTERVAL_S, n_jobs=args.jobs, linear_share=0.0)
    bundle = load_bundle(path)
    s1 = bundle.stage1
    dm = DiagnosisModel.of_manifest(bundle.manifest)
    params = TrackerParams.from_dict(dict(dm.params)) if dm else TrackerParams()
    pre = {kind: [(st, *bundle.predict_proba_stages(st["x"]),
                   dm.novelty_batch(st["x"]) if dm else np.zeros(len(st["t"])))
                  for st in sts] for kind, sts in streams.items()}
    gated = np.concatenate([p1.max(axis=1) <= s1.theta
                            for kind in pre for _, p1, _, _ in pre[kind]])
    results: dict[str, Any] = {"stage2_share": float(gated.mean())}
    for policy in POLICIES:
        outcomes: dict[str, int] = {}
        latency: list[float] = []
        for st, p1, p2, nov in pre["fault"]:
            changes, _ = replay(st["t"], evidence(policy, p1, p2, s1.theta), bundle.classes,
                                params, novelty=nov)
            d = first_declaration(changes)
            c = _classify(d, st)
            outcomes[c] = outcomes.get(c, 0) + 1
            if c == "right":
                latency.append(d.t - st["onset"])
        false_decl = 0
        hours = 0.0
        for st, p1, p2, nov in pre["healthy"]:
            changes, _ = replay(st["t"], evidence(policy, p1, p2, s1.theta), bundle.classes,
                                params, novelty=nov)
            false_decl += first_declaration(changes) is not None
            hours += (st["t"][-1] - st["t"][0]) / 3600.0 if st["t"].size else 0.0
        lat = np.asarray(latency)
        results[policy] = {
            "episodes": len(pre["fault"]), "outcomes": outcomes,
            "latency_median_s": float(np.median(lat)) if lat.size else None,
            "latency_p90_s": float(np.quantile(lat, 0.9)) if lat.size else None,
            "false_declarations": false_decl, "robot_hours": hours,
        }
        print(f"{policy:>11}: {outcomes}, latency median {results[policy]['latency_median_s']}"
              f" s p90 {results[policy]['latency_p90_s']} s, false declarations {false_decl} "
              f"in {hours:.2f} h", flush=True)
    doc = {
        "benchmark": "bench_stage2_evidence",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "seeds": {"train": TRAIN_SEED, "tune": TUNE_SEED},
        "model": str(path) if args.model else f"TSRF {args.runs_per_class} runs/class",
        "params": params.to_dict(),
        "results": results,
        "total_s": time.perf_counter() - t_start,
    }
    print(f"wrote {write_results(doc, args.out)} ({doc['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
