"""Choose the default model's recipe on the tuning seeds (never on the evaluation seeds).

``hexfault up`` trains its default model on first use from ``RECIPE``
(``shared/cli/default_model.py``), within 3 minutes on 2 cores. This script trains each
candidate recipe as ``hexfault up`` does (``train_default_model``) and measures it with
``bench_diagnosis.py``'s ``evaluate`` on walks of the **tuning** seeds only:

- ``TUNE_LOCKED_SEED`` = 7: 13 locked walks per joint (234) with the fault mid-walk, and 3 per
  joint (54) with the fault at ``EARLY_ONSET_S`` = 5 s, as the README's ``hexfault up --fault
  7@5s`` and ``bench_default_live.py`` run it (run indices from ``EARLY_INDEX``, so they are
  other walks than the mid-walk ones);
- ``TUNE_LOCKED_SEED``: 600 healthy walks of 60 s (9.8 robot-hours of decisions;
  ``--healthy-walks`` for more: at about one false declaration in 8-40 robot-hours, 9.8 h
  cannot tell recipes apart on false alarms, ``bench_false_alarms.py``);
- ``TUNE_UNSEEN_SEED`` = 8: 4 walks per joint of the fault modes never trained on.

The evaluation seeds of ``bench_diagnosis.py`` (9001-9003) and ``bench_default_live.py``
(4200+, 4300) are not used here. Writes ``benchmarks/results/default_recipe.json``; the
README and ``measurements.md#default-model-16`` quote it. Run: ``.venv/bin/python
benchmarks/tune_default_recipe.py`` (about 8-11 min per recipe on 2 cores;
``--quick`` is a smoke run, not for the README). ``--keep DIR`` keeps the trained bundles.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_diagnosis as bd  # noqa: E402  (the sibling script: same evaluation code)

TUNE_LOCKED_SEED = 7
TUNE_UNSEEN_SEED = 8
EARLY_ONSET_S = 5.0
EARLY_INDEX = 100
"""Run index of the first early-onset walk per joint (after every mid-walk index)."""
DURATION_S = 60.0
N_JOINTS = 18

VARIANTS: dict[str, dict[str, Any]] = {
    "12x30s": {"runs_per_class": 12, "duration_s": 30.0, "healthy_runs": 36,
               "lda_components": 0},
    "16x30s": {"runs_per_class": 16, "duration_s": 30.0, "healthy_runs": 48,
               "lda_components": 0},
    "12x30s+transplant4": {"runs_per_class": 12, "duration_s": 30.0, "healthy_runs": 36,
                           "augment": 4, "lda_components": 0},
    "20x20s": {"runs_per_class": 20, "duration_s": 20.0, "healthy_runs": 54,
               "lda_components": 0},
    "16x30s+lda18": {"runs_per_class": 16, "duration_s": 30.0, "healthy_runs": 48,
                     "lda_components": 18},
    "20x30s+lda18": {"runs_per_class": 20, "duration_s": 30.0, "healthy_runs": 60,
                     "lda_components": 18},
    "24x30s+lda18": {"runs_per_class": 24, "duration_s": 30.0, "healthy_runs": 72,
                     "lda_components": 18},
    "12x30s+lda18+mirror": {"runs_per_class": 12, "duration_s": 30.0, "healthy_runs": 36,
                            "lda_components": 18, "mirror": True},
    "16x30s+lda18+mirror": {"runs_per_class": 16, "duration_s": 30.0, "healthy_runs": 48,
                            "lda_components": 18, "mirror": True},
    "20x30s+lda18+mirror": {"runs_per_class": 20, "duration_s": 30.0, "healthy_runs": 60,
                            "lda_components": 18, "mirror": True},
    "20x30s+lda18+pool60": {"runs_per_class": 20, "duration_s": 30.0, "healthy_runs": 60,
                            "lda_components": 18, "pool_runs": 60,
                            "pool_sample_interval_s": 0.1},
    "20x30s+lda18+pool120": {"runs_per_class": 20, "duration_s": 30.0, "healthy_runs": 60,
                             "lda_components": 18, "pool_runs": 120,
                             "pool_sample_interval_s": 0.1},
    "20x30s+lda18+h20+pool80": {"runs_per_class": 20, "duration_s": 30.0, "healthy_runs": 20,
                                "lda_components": 18, "pool_runs": 80,
                                "pool_sample_interval_s": 0.1},
}
"""Candidate recipes: each overrides ``RECIPE``. The 12-run one was the default until
2026-12-17 14:30 UTC, the 16-run one until 17:30 UTC, then the 16-run one with 18
discriminant directions (``16x30s+lda18``) until 2026-12-17 20:52 UTC, then
``20x30s+lda18``; the first four have no directions, as when they were measured. The
``+mirror`` ones add the left-right mirror images (``hexfault train --mirror``). The
``+poolN`` ones mine the hard healthy rows (``hexfault train --healthy-pool``) from N more
healthy walks of the training seed sampled at 10 Hz; ``h20`` trains on no extra healthy walks
(20, the healthy class's), so its pool replaces them. Since 2026-12-18 ``RECIPE`` caps stage 2
at 2 feedback rounds (``max_rounds``), so every variant re-run now has that cap too; the
results files before it were measured with TSRF's 5 (stage 1, theta and the fault state do not
depend on it)."""


def tuning_streams(locked_per_joint: int, early_per_joint: int, healthy: int,
                   unseen_per_joint: int, jobs: int) -> dict[str, list[dict[str, Any]]]:
    """The tuning walks, simulated and featurised as ``bench_diagnosis.py`` does."""
    from hexfault.simulator.presets import RunSpec, run_config, run_specs

    joints = tuple(range(N_JOINTS))
    early = [RunSpec(k, j, EARLY_INDEX + i,
                     run_config("realistic", j, EARLY_INDEX + i, TUNE_LOCKED_SEED, DURATION_S,
                                onset_s=EARLY_ONSET_S), DURATION_S)
             for k, (j, i) in enumerate((j, i) for j in joints for i in range(early_per_joint))]
    print("tuning streams (seeds 7 and 8; never the evaluation seeds):", flush=True)
    return {
        "mid": bd._streams(run_specs("realistic", locked_per_joint, DURATION_S,
                                     TUNE_LOCKED_SEED, labels=joints), jobs,
                           f"locked, onset mid-walk (seed {TUNE_LOCKED_SEED})"),
        "early": bd._streams(early, jobs, f"locked, onset at {EARLY_ONSET_S:g} s "
                                          f"(seed {TUNE_LOCKED_SEED})"),
        "healthy": bd._streams(run_specs("realistic", healthy, DURATION_S, TUNE_LOCKED_SEED,
                                         labels=(-1,)), jobs,
                               f"healthy (seed {TUNE_LOCKED_SEED})"),
        "unseen": bd._streams(run_specs("realistic", unseen_per_joint, DURATION_S,
                                        TUNE_UNSEEN_SEED, bd.UNSEEN_MODES, labels=joints),
                              jobs, f"unseen modes (seed {TUNE_UNSEEN_SEED})"),
    }


def summary(mid: dict[str, Any], early: dict[str, Any]) -> dict[str, Any]:
    """The figures the recipe is chosen on, from two ``bench_diagnosis.evaluate`` results."""
    e, ee = mid["episodes"], early["episodes"]
    return {
        "mid_walk": {"n": e["n"], "outcomes": e["outcomes"],
                     "latency_median_s": e["latency_median_s"],
                     "latency_p90_s": e["latency_p90_s"]},
        "onset_5s": {"n": ee["n"], "outcomes": ee["outcomes"],
                     "latency_median_s": ee["latency_median_s"],
                     "latency_p90_s": ee["latency_p90_s"],
                     "joints_all_right_within_3s": ee["joints_all_right_within_3s"]},
        "healthy": {k: mid["healthy"][k] for k in
                    ("robot_hours", "false_declarations", "suspect_episodes")},
        "per_decision_fault_walks": mid["per_decision"]["accuracy_fault_walks"],
        "unseen": {"n": mid["unseen"]["n"], "outcomes": mid["unseen"]["outcomes"]},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma list of recipes to train and measure (default all: "
                         f"{', '.join(VARIANTS)})")
    ap.add_argument("--jobs", type=int, default=2, help="simulation/training processes")
    ap.add_argument("--quick", action="store_true", help="small smoke run (not for the README)")
    ap.add_argument("--keep", default=None, help="keep the trained bundles here")
    ap.add_argument("--healthy-walks", type=int, default=600,
                    help="healthy walks of 60 s of the tuning seed (default 600 = 9.8 "
                         "robot-hours, as every default_recipe*.json so far; 2400 = 39 h, "
                         "about 8 min more: bench_false_alarms.py found 0-5 false "
                         "declarations there where 600 walks showed none)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"
                                          / "default_recipe.json"))
    args = ap.parse_args()
    names = [v for v in args.variants.split(",") if v]
    for v in names:
        if v not in VARIANTS:
            ap.error(f"unknown recipe {v!r}; choose from {', '.join(VARIANTS)}")
    if args.jobs < 1 or args.healthy_walks < 1:
        ap.error("--jobs and --healthy-walks must be >= 1")

    from hexfault.cli.default_model import RECIPE, train_default_model
    from hexfault.provenance import machine_info

    t_start = time.perf_counter()
    if args.quick:
        streams = tuning_streams(1, 1, 4, 1, args.jobs)
    else:
        streams = tuning_streams(13, 3, args.healthy_walks, 4, args.jobs)
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hexfault-recipe-"))
    results: dict[str, Any] = {}
    for name in names:
        recipe = {**RECIPE, **VARIANTS[name]}
        if args.quick:  # a smoke run: tiny data sets, the same code path
            recipe.update(runs_per_class=1, duration_s=8.0, healthy_runs=2, n_estimators=5)
            if recipe.get("pool_runs"):
                recipe["pool_runs"] = 2
        path = workdir / name
        t0 = time.perf_counter()
        metrics = train_default_model(path, recipe, progress=True, jobs=args.jobs)
        train_s = time.perf_counter() - t0
        mid = bd.evaluate(path, {"fault": streams["mid"], "healthy": streams["healthy"],
                                 "unseen": streams["unseen"]})
        early = bd.evaluate(path, {"fault": streams["early"], "healthy": [], "unseen": []})
        results[name] = {"recipe": recipe, "train_s": train_s, **summary(mid, early),
                         "mining": metrics.get("mining")}
        r = results[name]
        print(f"  {name}: trained in {train_s:.0f} s; mid-walk {r['mid_walk']['outcomes']}, "
              f"onset 5 s {r['onset_5s']['outcomes']} "
              f"({r['onset_5s']['joints_all_right_within_3s']} joints within 3 s), "
              f"false declarations {r['healthy']['false_declarations']} in "
              f"{r['healthy']['robot_hours']:.1f} h", flush=True)
    out = {
        "benchmark": "tune_default_recipe",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "seeds": {"tune_locked_and_healthy": TUNE_LOCKED_SEED, "tune_unseen": TUNE_UNSEEN_SEED,
                  "train": int(RECIPE["seed"])},
        "early_onset_s": EARLY_ONSET_S,
        "healthy_walks": 4 if args.quick else args.healthy_walks,
        "quick": bool(args.quick),
        "results": results,
        "total_s": time.perf_counter() - t_start,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out} ({out['total_s']:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
