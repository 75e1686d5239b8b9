"""Kept bundles of ``bench_diagnosis.py`` measured again under other fault-state profiles.

``bench_diagnosis.py --keep DIR`` leaves its trained bundles in ``DIR`` (training is seeded,
so they are the bundles of its results file). This script measures chosen ones on the same
evaluation streams (the same seeds and counts, from ``bench_diagnosis``) with tracker
parameters overridden, so a trade-off such as "the fault transplant with the cautious
profile" is measured without retraining anything. Writes
``benchmarks/results/diagnosis_profiles.json``. Run::

    .venv/bin/python benchmarks/bench_diagnosis.py --keep /tmp/diag
    .venv/bin/python benchmarks/bench_diagnosis_profiles.py /tmp/diag/tsrf-10+30h+aug8 \\
        --profile cautious=evidence_weight:1.0
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from bench_diagnosis import (  # noqa: E402
    ALT_PROFILE,
    EVAL_FAULT_SEED,
    EVAL_HEALTHY_SEED,
    EVAL_UNSEEN_SEED,
    UNSEEN_MODES,
    eval_streams,
    evaluate,
)


def profile_arg(text: str) -> tuple[str, dict[str, float]]:
    """``name=param:value,param:value`` -> (name, overrides): the ``--profile`` of this
    script and of ``bench_false_alarms.py``."""
    name, _, body = text.partition("=")
    if not name or not body:
        raise argparse.ArgumentTypeError(f"--profile wants name=param:value[,...], got {text!r}")
    out: dict[str, float] = {}
    for item in body.split(","):
        key, _, value = item.partition(":")
        try:
            out[key] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--profile {text!r}: {item!r} is not "
                                             "param:number") from None
    return name, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundles", nargs="+", type=Path, help="bundle folders kept by "
                    "bench_diagnosis.py --keep (the folder name is the results key)")
    ap.add_argument("--profile", type=profile_arg, action="append", default=None,
                    help="name=param:value[,...] tracker overrides, or linear_share (the "
                         "bundle's linear evidence weight; repeatable; default: the cautious "
                         f"profile of bench_diagnosis, {ALT_PROFILE})")
    ap.add_argument("--fault-runs", type=int, default=6)
    ap.add_argument("--healthy-runs", type=int, default=620)
    ap.add_argument("--unseen-runs", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).with_name("results") / "diagnosis_profiles.json")
    args = ap.parse_args()
    for b in args.bundles:
        if not (b / "manifest.json").is_file():
            ap.error(f"{b} is not a bundle folder (no manifest.json)")
    profiles = dict(args.profile or [("cautious", dict(ALT_PROFILE))])

    from hexfault.provenance import machine_info

    t_start = time.perf_counter()
    streams = eval_streams(args.fault_runs, args.healthy_runs, args.unseen_runs, args.jobs)
    results: dict[str, Any] = {}
    for b in args.bundles:
        for name, over in profiles.items():
            r = evaluate(b, streams, over)
            results[f"{b.name}, {name}"] = r
            print(f"  {b.name}, {name} {over}: episodes right "
                  f"{r['episodes']['right_share']:.3f}, never {r['episodes']['never_share']:.3f}; "
                  f"false declarations {r['healthy']['false_declarations']} in "
                  f"{r['healthy']['robot_hours']:.1f} h", flush=True)
    doc = {
        "benchmark": "bench_diagnosis_profiles",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "seeds": {"eval_fault": EVAL_FAULT_SEED, "eval_healthy": EVAL_HEALTHY_SEED,
                  "eval_unseen": EVAL_UNSEEN_SEED},
        "unseen_modes": list(UNSEEN_MODES),
        "profiles": profiles,
        "results": results,
        "total_s": time.perf_counter() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, default=float)  # numpy scalars in the metrics
        fh.write("\n")
    print(f"wrote {args.out} ({doc['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
