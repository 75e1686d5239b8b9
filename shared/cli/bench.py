"""``hexfault bench inference``: the compact forest evaluator's benchmark
(:mod:`hexfault.inference.bench`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from hexfault.argtypes import positive_int as _positive
from hexfault.errors import ConfigError

log = logging.getLogger("hexfault.bench")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench`` with its ``inference`` subcommand to the ``hexfault`` parser."""
    bench = subparsers.add_parser(
        "bench",
        help="benchmarks of this machine (inference speed, size, memory)",
        description="Benchmarks that write machine-stamped JSON results.",
    )
    sub = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    inf = sub.add_parser(
        "inference",
        help="compact forest vs scikit-learn: one-sample latency, batch speed, size, RSS",
        description=(
            "Fit a realistic TSRF (fully grown forests, 19 classes, 9 features, noisy data "
            "generated from --seed), save it as a bundle, then measure in one run: stage-1 "
            "decide_one on one sample (median and p99, microseconds) against scikit-learn's "
            "predict_proba on one row; a batch of 10,000 rows against scikit-learn with "
            "n_jobs=1; the numpy fallback; stage 2; the bundle size against the pickled "
            "scikit-learn forests; and the RSS (/proc/<pid>/status VmRSS) of a separate "
            "process that loads only the stage-1 half and evaluates it in a loop. Takes about "
            "a minute with the defaults on 2 cores (most of it fitting)."
        ),
    )
    inf.add_argument("--trees", type=_positive, default=100,
                     help="trees per forest (default: 100)")
    inf.add_argument("--rows", type=_positive, default=25_000,
                     help="generated rows; 80%% train the model (default: 25000 -> 20000)")
    inf.add_argument("--seed", type=int, default=0, help="data and model seed (default: 0)")
    inf.add_argument("--single-calls", type=_positive, default=3000,
                     help="timed one-sample calls of the compact path (default: 3000)")
    inf.add_argument("--sklearn-calls", type=_positive, default=200,
                     help="timed one-row scikit-learn calls (default: 200)")
    inf.add_argument("--batch-rows", type=_positive, default=10_000,
                     help="rows of the batch timing (default: 10000)")
    inf.add_argument("--no-rss", action="store_true",
                     help="skip the separate-process memory measurement")
    inf.add_argument("--json", action="store_true",
                     help="print the results as one JSON object instead of a table")
    inf.add_argument("--out", metavar="PATH", default=None,
                     help="also write the JSON results here, e.g. "
                          "benchmarks/results/inference.json")
    inf.set_defaults(func=_run_inference)
    bench.set_defaults(func=lambda _args: (bench.print_help(), 2)[1])


def _run_inference(args: argparse.Namespace) -> int:
    from hexfault.inference import bench
    from hexfault.method.baselines import make_model, predict_gated

    if args.batch_rows < 100:
        raise ConfigError("--batch-rows must be at least 100")
    results = bench.run(
        make_model,
        predict_gated,
        trees=args.trees,
        rows=args.rows,
        seed=args.seed,
        single_calls=args.single_calls,
        sklearn_single_calls=args.sklearn_calls,
        batch_rows=args.batch_rows,
        measure_rss=not args.no_rss,
        log=log.info,
    )
    if args.out:
        path = bench.write_results(results, args.out)
        log.info("wrote %s", path)
    if args.json:
        json.dump(results, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(bench.summary(results))
    return 0
