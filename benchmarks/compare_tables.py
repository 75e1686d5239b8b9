"""Compare two ``hexfault benchmark`` results (``results.json``): are they the same run?

Used to check that a change of code structure changed no number: run ``hexfault benchmark``
with the same data, seeds and flags before and after, then::

    .venv/bin/python benchmarks/compare_tables.py BEFORE/results.json AFTER/results.json

It prints whether every per-run result is identical once the fields that are expected to
differ between two runs are left out (wall-clock times ``*_s``, ``created_utc``, ``machine``,
the data file's ``source`` path), and a table of test accuracy, mean ± standard deviation over
seeds, per protocol and model, with the difference. Exit code 0 when identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

VOLATILE = ("created_utc", "machine", "source")


def stable(d: Any) -> Any:
    """``d`` without the fields that differ between two runs of the same computation."""
    if isinstance(d, dict):
        return {k: stable(v) for k, v in d.items() if k not in VOLATILE and not k.endswith("_s")}
    if isinstance(d, list):
        return [stable(x) for x in d]
    return d


def accuracy_table(d: dict[str, Any]) -> dict[tuple[str, str], tuple[float, float]]:
    """``{(protocol, model): (mean, std)}`` of test accuracy over seeds."""
    by: dict[tuple[str, str], list[float]] = {}
    for protocol, p in d["protocols"].items():
        for r in p["runs"]:
            by.setdefault((protocol, r["model"]), []).append(r["test"]["accuracy"])
    return {k: (statistics.mean(v), statistics.pstdev(v)) for k, v in by.items()}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    a = json.loads(args.before.read_text())
    b = json.loads(args.after.read_text())
    same = stable(a) == stable(b)
    runs = sum(len(p["runs"]) for p in b["protocols"].values())
    print(f"{args.after}: {runs} runs; identical to {args.before} except timing, machine and "
          f"path: {'yes' if same else 'NO'}")
    ta, tb = accuracy_table(a), accuracy_table(b)
    print("\n| protocol | model | before | after | difference |\n|---|---|---|---|---|")
    for key in sorted(set(ta) | set(tb)):
        (ma, sa), (mb, sb) = ta.get(key, (float("nan"), 0.0)), tb.get(key, (float("nan"), 0.0))
        print(f"| {key[0]} | {key[1]} | {ma:.3f} ± {sa:.3f} | {mb:.3f} ± {sb:.3f} | "
              f"{mb - ma:+.3f} |")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
