"""Compact forest evaluator vs scikit-learn: latency, batch speed, size, RSS.

Thin wrapper over ``hexfault bench inference`` (the code lives in ``hexfault.inference.bench``,
since ``benchmarks/`` is not installed). Writes ``benchmarks/results/inference.json``::

    .venv/bin/python benchmarks/bench_inference.py [--trees 100] [any other flag of
        hexfault bench inference]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hexfault.cli import bench, setup_logging

RESULTS = Path(__file__).resolve().parent / "results" / "inference.json"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench_inference.py")
    bench.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "inference", "--out", str(RESULTS), *argv])
    setup_logging("INFO")
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
