"""Extended vs paper features under the ``group`` protocol on the realistic simulated preset.

Writes ``benchmarks/results/extended.json``. Run: ``.venv/bin/python benchmarks/bench_extended.py``.

1. Simulate the realistic preset (19 classes x ``--runs-per-class`` runs x ``--duration`` s,
   random heading, gait +-20 %, rough terrain in 40 % of runs, mid-walk ``locked`` onset, sensor
   noise) with its full-rate telemetry, through :func:`hexfault.simulator.dataset.
   simulate_dataset` (so the rows are exactly what ``hexfault simulate`` writes).
2. For each split seed, hold out whole runs with :func:`hexfault.method.evaluation.split`
   (``group``: 20 % of each class's runs) and fit TSRF
   (``hexfault.method.baselines.make_model("TSRF")``) on the ``paper``, ``paper+physics`` and
   ``extended`` features of the training runs; score the held-out
   runs' rows with :func:`hexfault.method.evaluation.metrics`.
3. Detection latency, as the live pipeline would see it: replay every held-out faulty run's
   telemetry through :class:`hexfault.features.streaming.StreamingFeaturizer` and decide at 10 Hz
   with the extended TSRF; the time from onset to the first decision naming the right joint, its
   median over runs (runs never named correctly are counted as missed), and false alarms (decisions
   naming a fault while the robot is healthy) per hour of healthy walking.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _decisions_10hz(block: np.ndarray, model: object, every: int = 5) -> tuple[np.ndarray, ...]:
    from hexfault.features.streaming import StreamingFeaturizer
    from hexfault.telemetry import TelemetrySample

    f = StreamingFeaturizer("extended", 1.0)
    ts, xs = [], []
    for k, row in enumerate(block.tolist()):
        f.push(TelemetrySample("r", row[0], k, *row[1:]))
        if k % every == 0:
            fv = f.features_now()
            if fv is not None:
                ts.append(fv.t)
                xs.append(fv.values)
    pred = model.predict(np.vstack(xs))  # type: ignore[attr-defined]
    return np.asarray(ts), pred


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-per-class", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--split-seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--trees", type=int, default=100, help="trees per forest")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "extended.json"))
    ap.add_argument("--keep", default=None, help="keep the generated CSV and raw .npz here")
    args = ap.parse_args()

    from hexfault.features.extended import EXTENDED_COLUMNS
    from hexfault.method.baselines import make_model
    from hexfault.method.dataset import feature_matrix, write_csv
    from hexfault.method.evaluation import metrics, split
    from hexfault.provenance import machine_info
    from hexfault.simulator.dataset import simulate_dataset

    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hexfault-ext-"))
    workdir.mkdir(parents=True, exist_ok=True)
    raw_path = workdir / "realistic.npz"
    t0 = time.perf_counter()
    ds = simulate_dataset(
        "realistic",
        args.runs_per_class,
        args.duration,
        seed=args.data_seed,
        jobs=args.jobs,
        raw_out=raw_path,
    )
    sim_wall = time.perf_counter() - t0
    write_csv(workdir / "realistic.csv", ds)
    raw = np.load(raw_path)
    onset = ds.extra["onset"]

    result: dict[str, object] = {
        "benchmark": "extended",
        "command": " ".join(["python", *sys.argv]),
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "data": {
            "preset": "realistic",
            "runs_per_class": args.runs_per_class,
            "duration_s": args.duration,
            "seed": args.data_seed,
            "rows": int(ds.n),
            "healthy_rows": int(np.sum(ds.labels == -1)),
            "fault_mode": "locked",
            "simulate_wall_s": round(sim_wall, 1),
        },
        "protocol": "group (hexfault.method.evaluation.split: 20% of each class's runs held out)",
        "model": f"TSRF (hexfault.method.baselines.make_model('TSRF', n_estimators={args.trees}))",
        "n_extended_columns": len(EXTENDED_COLUMNS),
        "results": {},
    }
    per_set: dict[str, list[dict[str, float]]] = {}
    latencies: list[float] = []
    missed = 0
    detected_runs = 0
    false_alarms = 0
    healthy_decisions = 0
    for seed in args.split_seeds:
        sp = split(ds, "group", seed)
        for fs in ("paper", "paper+physics", "extended"):
            x = feature_matrix(ds, fs)
            model = make_model("TSRF", random_state=seed, n_estimators=args.trees, n_jobs=args.jobs)
            t1 = time.perf_counter()
            model.fit(x[sp.train], ds.labels[sp.train])
            fit_s = time.perf_counter() - t1
            pred = model.predict(x[sp.test])
            m = metrics(ds.labels[sp.test], pred)
            on = onset[sp.test]
            t_test = ds.t[sp.test]
            settled = ~(~np.isnan(on) & (t_test >= on) & (t_test < on + 3.0))
            acc_settled = float(np.mean(pred[settled] == ds.labels[sp.test][settled]))
            per_set.setdefault(fs, []).append(
                {
                    "seed": seed,
                    "accuracy": float(m["accuracy"]),
                    "accuracy_excluding_first_3s_after_onset": acc_settled,
                    "detection_sensitivity": float(m["detection_sensitivity"]),
                    "detection_specificity": float(m["detection_specificity"]),
                    "fit_s": round(fit_s, 1),
                }
            )
            print(fs, seed, per_set[fs][-1], file=sys.stderr)
            if fs != "extended":
                continue
            for run in np.unique(ds.run[sp.test]):
                rows = ds.run == run
                block = raw[f"run{int(run)}_block"]
                label = raw[f"run{int(run)}_label"]
                ts, p = _decisions_10hz(block, model)
                truth = label[np.searchsorted(block[:, 0], ts)]
                healthy = truth == -1
                healthy_decisions += int(healthy.sum())
                false_alarms += int(np.sum(healthy & (p != -1)))
                joint = int(label.max())
                if joint < 0:
                    continue
                t_on = float(onset[rows][0])
                hit = np.nonzero((ts >= t_on) & (p == joint))[0]
                if hit.size:
                    latencies.append(float(ts[hit[0]] - t_on))
                    detected_runs += 1
                else:
                    missed += 1
    summary = {}
    for fs, runs in per_set.items():
        acc = [r["accuracy"] for r in runs]
        summary[fs] = {
            "accuracy_mean": float(np.mean(acc)),
            "accuracy_std": float(np.std(acc)),
            "accuracy_excluding_first_3s_after_onset_mean": float(
                np.mean([r["accuracy_excluding_first_3s_after_onset"] for r in runs])
            ),
            "per_seed": runs,
        }
    result["results"] = summary
    hours = healthy_decisions / 10.0 / 3600.0
    result["latency"] = {
        "decision_rate_hz": 10,
        "faulty_test_runs": detected_runs + missed,
        "runs_never_named_correctly": missed,
        "median_onset_to_first_correct_s": float(np.median(latencies)) if latencies else None,
        "p90_onset_to_first_correct_s": float(np.percentile(latencies, 90)) if latencies else None,
        "false_alarm_decisions_per_healthy_hour": (false_alarms / hours) if hours else None,
        "false_alarm_share_of_healthy_decisions": (
            false_alarms / healthy_decisions if healthy_decisions else None
        ),
    }
    result["target"] = "TSRF >= 95% accuracy with extended features under group"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v["accuracy_mean"] for k, v in summary.items()}), file=sys.stderr)
    print(json.dumps(result["latency"]), file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
