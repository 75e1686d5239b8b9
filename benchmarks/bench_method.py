"""Speed of the method's pieces: fitting each model, batch and single-row prediction, and the
online featurizer, on the synthetic stand-in data.

Writes ``benchmarks/results/method.json`` (machine info and date included). Run::

    .venv/bin/python benchmarks/bench_method.py [--quick]

Numbers are wall-clock on this machine, single-threaded forests (``n_jobs=1``), and depend on
load from other processes; the JSON records the CPU count and platform.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import resource
import time
from pathlib import Path

import numpy as np

from hexfault.features.paper import OnlinePaperFeaturizer
from hexfault.method.baselines import MODEL_NAMES, make_model, predict_gated
from hexfault.method.evaluation import split
from hexfault.method.synthetic import generate
from hexfault.provenance import machine_info

RESULTS = Path(__file__).resolve().parent / "results" / "method.json"


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {
        "median_us": float(np.median(a)),
        "p90_us": float(np.percentile(a, 90)),
        "p99_us": float(np.percentile(a, 99)),
        "n": int(a.size),
    }


def main(quick: bool) -> dict:
    """Run every measurement and return the results dict (also written to RESULTS)."""
    runs_per_class, duration = (2, 5.0) if quick else (4, 10.0)
    n_estimators = 20 if quick else 100
    ds = generate(runs_per_class=runs_per_class, duration_s=duration, seed=0)
    sp = split(ds, "random", 0)
    xtr, ytr, xte = ds.paper[sp.train], ds.labels[sp.train], ds.paper[sp.test]
    out: dict = {
        "benchmark": "method",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "data": {"rows_train": int(xtr.shape[0]), "rows_test": int(xte.shape[0]),
                 "synthetic": True, "n_estimators": n_estimators},
        "models": {},
    }
    for name in MODEL_NAMES:
        params = {"n_estimators": n_estimators, "n_jobs": 1} if name in (
            "SGRF", "PFRF", "TSRF") else {}
        model = make_model(name, random_state=0, **params)
        t0 = time.perf_counter()
        model.fit(xtr, ytr)
        fit_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        model.predict(xte)
        batch_s = time.perf_counter() - t0
        single: list[float] = []
        for k in range(200 if quick else 1000):
            row = xte[k % xte.shape[0] : k % xte.shape[0] + 1]
            t0 = time.perf_counter()
            predict_gated(model, row)
            single.append(time.perf_counter() - t0)
        out["models"][name] = {
            "fit_s": fit_s,
            "batch_predict_rows_per_s": float(xte.shape[0] / batch_s),
            "single_row_predict_sklearn": _percentiles(single),
        }
        print(f"{name:5s} fit {fit_s:7.2f} s  batch {xte.shape[0] / batch_s:10.0f} rows/s  "
              f"single-row median {np.median(single) * 1e6:8.0f} us", flush=True)
    pos = np.cumsum(np.random.default_rng(0).normal(0.004, 0.001, size=(20000, 3)), axis=0)
    f = OnlinePaperFeaturizer()
    times = []
    for p in pos:
        t0 = time.perf_counter()
        f.push(float(p[0]), float(p[1]), float(p[2]))
        times.append(time.perf_counter() - t0)
    out["online_featurizer_push"] = _percentiles(times[1:])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(f"online featurizer push median {out['online_featurizer_push']['median_us']:.1f} us; "
          f"wrote {RESULTS}")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small data, 20 trees")
    main(parser.parse_args().quick)
