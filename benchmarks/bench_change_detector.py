"""Would a within-walk change detector catch the faults the forest misses? (issue #10, tried)

The unseen-mode walks the fault state never declares are the ``weak`` ones (a quarter of the
joint's gain), and the locked walks it misses are called healthy. Both look healthy next to
*other* walks, so this script asks whether they differ from *their own* earlier rows:

- the **change score** (:mod:`hexfault.diagnosis.change`, the detector stage 1 runs): the
  mean of the walk's projected features over the last 6 s against their mean over the 20 s
  before, as a Mahalanobis distance under the within-walk covariance of the healthy training
  walks; scaled either as the bundle scales it (``bundle``: the 99.9th percentile on the
  healthy training runs, what ``hexfault train`` stores) or by a quantile of the healthy
  tuning walks;
- weighed by the deployed fault-state filter as evidence against *healthy only*
  (``TrackerParams.change_weight``: above 1, about ``weight * (score - 1)`` nats per
  decision; the known joints and ``unknown-fault`` keep theirs, so the classifier still
  decides which fault it is).

Everything here runs on the **tuning** seeds (never the evaluation seeds of
``bench_diagnosis.py``): training seed 0 (``--runs-per-class``, default 10 runs of 60 s),
locked walks and healthy walks of seed 7, unseen-mode walks of seed 8. Writes
``benchmarks/results/change_detector.json`` (``--out``). Run::

    .venv/bin/python benchmarks/bench_change_detector.py
    .venv/bin/python benchmarks/bench_change_detector.py --runs-per-class 4 \\
        --min-healthy-runs 2 --weights 0,4 --quantiles bundle \\
        --out benchmarks/results/change_detector_4.json
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_diagnosis import (  # noqa: E402
    DURATION_S,
    TRAIN_INTERVAL_S,
    TRAIN_SEED,
    UNSEEN_MODES,
    _classify,
    _streams,
    bundle_scorer,
)

TUNE_FAULT_SEED = 7
TUNE_UNSEEN_SEED = 8


def first_declared(st: dict[str, Any], change: np.ndarray, params: Any) -> Any:
    """The first declaration of the deployed fault-state filter over one stream."""
    from hexfault.diagnosis import first_declaration, replay
    from hexfault.vocab import HEALTHY, N_JOINTS

    changes, _ = replay(st["t"], st["p1"], np.arange(HEALTHY, N_JOINTS), params,
                        novelty=st["nov"], change=change)
    return first_declaration(changes)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--healthy-runs", type=int, default=600,
                    help="healthy tuning walks of 60 s (default 600, about 10 robot-hours)")
    ap.add_argument("--weights", default="0,2,4,8", help="change weights to try (nats)")
    ap.add_argument("--quantiles", default="bundle,0.999,0.99",
                    help="scales to try: 'bundle' (the scale hexfault train calibrated on the "
                         "healthy training runs) or a quantile of the healthy tuning walks")
    ap.add_argument("--runs-per-class", type=int, default=10,
                    help="training runs per class of 60 s (seed 0; default 10)")
    ap.add_argument("--min-healthy-runs", type=int, default=None, metavar="N",
                    help="fit the change detector from N all-healthy runs at the least "
                         "(default: hexfault's CHANGE_MIN_HEALTHY_RUNS)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).parent / "results" / "change_detector.json")
    args = ap.parse_args()
    from hexfault.cli.method import train_bundle
    from hexfault.diagnosis import (
        CHANGE_MIN_HEALTHY_RUNS,
        TrackerParams,
        change_scores,
        fit_change,
    )
    from hexfault.method.dataset import feature_matrix
    from hexfault.provenance import machine_info
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
    from hexfault.simulator.presets import run_specs

    t_start = time.perf_counter()
    joints = tuple(range(18))
    fault = _streams(run_specs("realistic", 3, DURATION_S, TUNE_FAULT_SEED, labels=joints),
                     args.jobs, f"locked (seed {TUNE_FAULT_SEED})")
    healthy = _streams(run_specs("realistic", args.healthy_runs, DURATION_S, TUNE_FAULT_SEED,
                                 labels=(-1,)), args.jobs, f"healthy (seed {TUNE_FAULT_SEED})")
    unseen = _streams(run_specs("realistic", 4, DURATION_S, TUNE_UNSEEN_SEED, UNSEEN_MODES,
                                labels=joints), args.jobs, f"unseen (seed {TUNE_UNSEEN_SEED})")
    specs = run_specs("realistic", args.runs_per_class, DURATION_S, TRAIN_SEED)
    train = simulate_runs(specs, TRAIN_INTERVAL_S, jobs=args.jobs, progress=True)
    path = Path(tempfile.mkdtemp(prefix="hexfault-change-")) / f"tsrf-{args.runs_per_class}"
    ds = rows_to_dataset(train, source=f"simulator realistic seed={TRAIN_SEED}")
    # The fault state on P1 (+ the change score) alone, as when change_detector.json was
    # measured: the linear evidence, on by default since, is left out.
    train_bundle(ds, path, feature_set="extended", seed=0, sample_interval_s=TRAIN_INTERVAL_S,
                 n_jobs=args.jobs, linear_share=0.0)
    sc = bundle_scorer(path)
    dm = sc.dm
    if args.min_healthy_runs is not None:
        # The detector refitted from the same rows with another minimum of healthy runs.
        fit_change(dm, feature_matrix(ds, "extended"), ds.labels, ds.run, ds.t,
                   min_healthy_runs=args.min_healthy_runs)
    if dm.change_precision is None:
        print(f"the bundle has no change detector (fewer than "
              f"{args.min_healthy_runs or CHANGE_MIN_HEALTHY_RUNS} all-healthy runs)")
        return 1

    for st in fault + healthy + unseen:
        st["p1"] = sc.p1(st["x"])
        st["nov"] = dm.novelty_batch(st["x"])
        # The deployed detector (hexfault.diagnosis.change), in the bundle's scale.
        st["chg"] = change_scores(dm, st["t"], st["x"])
    pooled = np.concatenate([st["chg"] for st in healthy])
    pooled = pooled[pooled > 0]
    hours = sum((st["t"][-1] - st["t"][0]) / 3600 for st in healthy)
    rows = []
    for q in args.quantiles.split(","):
        # Divisor on the bundle's scores: 1 for its own scale, else the tuning quantile.
        div = 1.0 if q == "bundle" else float(np.quantile(pooled, float(q)))
        scale = dm.change_scale * div
        for w in (float(v) for v in args.weights.split(",")):
            params = TrackerParams.from_dict({**dm.params, "change_weight": w})
            locked: dict[str, int] = {}
            lat = []
            for st in fault:
                d = first_declared(st, st["chg"] / div, params)
                o = _classify(d, st)
                locked[o] = locked.get(o, 0) + 1
                if o == "right":
                    lat.append(d.t - st["onset"])
            by_mode: dict[str, dict[str, int]] = {}
            for st in unseen:
                o = _classify(first_declared(st, st["chg"] / div, params), st)
                m = by_mode.setdefault(st["mode"], {})
                m[o] = m.get(o, 0) + 1
            good = sum(n for m in by_mode.values() for o, n in m.items()
                       if o in ("unknown", "right", "right-leg")) / max(len(unseen), 1)
            false = sum(first_declared(st, st["chg"] / div, params) is not None
                        for st in healthy)
            row = {"quantile": q, "scale": scale, "weight": w, "locked": locked,
                   "latency_median_s": float(np.median(lat)) if lat else None,
                   "latency_p90_s": float(np.quantile(lat, 0.9)) if lat else None,
                   "unseen_by_mode": by_mode, "unseen_good_share": good,
                   "false_declarations": int(false), "healthy_robot_hours": hours}
            rows.append(row)
            print(f"scale {q} ({scale:.2f}) weight {w:g}: locked {locked}, median "
                  f"{row['latency_median_s']:.2f} s; unseen good {good:.3f} "
                  f"(weak {by_mode.get('weak')}); false {false} in {hours:.1f} h", flush=True)
    out = {"benchmark": "bench_change_detector", "machine": machine_info(),
           "date_utc": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M"),
           "seeds": {"train": TRAIN_SEED, "tune_fault_and_healthy": TUNE_FAULT_SEED,
                     "tune_unseen": TUNE_UNSEEN_SEED},
           "runs_per_class": args.runs_per_class,
           "min_healthy_runs": args.min_healthy_runs or CHANGE_MIN_HEALTHY_RUNS,
           "recent_s": dm.change_recent_s, "baseline_s": dm.change_baseline_s,
           "min_baseline_s": dm.change_min_baseline_s, "bundle_scale": dm.change_scale,
           "results": rows, "total_s": time.perf_counter() - t_start}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
