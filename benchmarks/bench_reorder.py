"""Recovering the time order of shuffled rows in the paper's format (``--reorder``).

Writes ``benchmarks/results/reorder.json``. Run: ``.venv/bin/python benchmarks/bench_reorder.py``
(``--runs-per-class 2 --duration 20`` when iterating).

A realistic MuJoCo data set (19 classes x ``--runs-per-class`` runs x ``--duration`` s, seed
``--seed``) is written with **only the paper's ten columns** (no ``run``, no ``t``), in two
layouts, each shuffled with ``--shuffle-seed``:

* ``separate``: every run's rows as the simulator makes them (no row spans two runs);
* ``concatenated``: the runs' positions laid end to end before the slopes are taken, as in a
  log made by concatenating runs, so each run's last row steps into the next run (the
  boundary rows ``--reorder`` must cut at).

For each, ``load_csv(path, reorder=True)`` is timed (wall, includes parsing the CSV), and the
recovered order is checked against the truth: how many runs come back inside one chain, row
for row in time order (``runs_in_order``), and how many are a chain by themselves
(``runs_alone_in_their_chain``: the chains are the runs). The chain report is stored as is.
A concatenated log is cut into runs only where its boundary steps exceed the loader's rule
(50 x the median step); simulated runs that start a few metres apart (steps ~0.2 m at 1 s)
stay joined: their order is right (the file's), but they are one chain.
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

from hexfault.features.paper import paper_rows
from hexfault.method.dataset import Dataset, load_csv, write_csv
from hexfault.provenance import load_average, machine_info


def _concatenated(ds: Dataset) -> tuple[Dataset, list[np.ndarray]]:
    """The runs end to end: positions of every run (plus its last row's end), slopes taken
    across the joins; returns the table and each run's rows (in time order) in it."""
    positions, labels, rows_of = [], [], []
    k = 0
    for r in np.unique(ds.run):
        p = ds.paper[ds.run == r]
        end = p[-1, :3] + [p[-1, 3], 0.0, -p[-1, 8]]
        positions.append(np.vstack([p[:, :3], end]))
        lab = ds.labels[ds.run == r]
        labels.append(np.append(lab, lab[-1]))
        rows_of.append(np.arange(k, k + len(p) + 1))
        k += len(p) + 1
    rows = paper_rows(np.vstack(positions))
    n = rows.shape[0]
    rows_of[-1] = rows_of[-1][rows_of[-1] < n]
    return Dataset(labels=np.concatenate(labels)[:n], paper=rows), rows_of


def _case(name: str, table: Dataset, runs: list[np.ndarray], shuffle_seed: int,
          tmp: Path) -> dict[str, object]:
    perm = np.random.default_rng(shuffle_seed).permutation(len(table))
    path = write_csv(tmp / f"{name}.csv", table.subset(perm))
    t0 = time.perf_counter()
    back = load_csv(path, reorder=True)
    wall = time.perf_counter() - t0
    rep = back.chain_report
    assert rep is not None
    where = {row.tobytes(): k for k, row in enumerate(back.paper)}
    in_order = alone = 0
    for rows in runs:
        pos = np.array([where[table.paper[i].tobytes()] for i in rows])
        chains = np.unique(back.run[pos])
        in_order += bool(chains.size == 1 and np.all(np.diff(pos) == 1))
        alone += bool(chains.size == 1 and np.count_nonzero(back.run == chains[0]) == len(rows))
    return {"rows": len(table), "runs": len(runs), "runs_in_order": in_order,
            "runs_alone_in_their_chain": alone,
            "load_and_reorder_wall_s": round(wall, 3), "report": rep.as_dict(),
            "summary": rep.summary()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-per-class", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per run")
    ap.add_argument("--seed", type=int, default=0, help="simulator seed")
    ap.add_argument("--shuffle-seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "reorder.json"))
    args = ap.parse_args()
    from hexfault.simulator.dataset import simulate_dataset

    load0 = load_average()
    ds = simulate_dataset("realistic", runs_per_class=args.runs_per_class,
                          duration_s=args.duration, seed=args.seed, jobs=args.jobs)
    bare = Dataset(labels=ds.labels, paper=ds.paper)
    separate = [np.nonzero(ds.run == r)[0] for r in np.unique(ds.run)]
    concat, concat_runs = _concatenated(ds)
    with tempfile.TemporaryDirectory() as tmp:
        cases = {
            "separate": _case("separate", bare, separate, args.shuffle_seed, Path(tmp)),
            "concatenated": _case("concatenated", concat, concat_runs, args.shuffle_seed,
                                  Path(tmp)),
        }
    result = {
        "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "config": {"preset": "realistic", "runs_per_class": args.runs_per_class,
                   "duration_s": args.duration, "sample_interval_s": 1.0, "seed": args.seed,
                   "shuffle_seed": args.shuffle_seed},
        "machine": {**machine_info(), "load_average_at_start": load0},
        "cases": cases,
    }
    for name, c in cases.items():
        print(f"{name}: {c['runs_in_order']}/{c['runs']} runs contiguous and in order, "
              f"{c['runs_alone_in_their_chain']} alone in their chain; {c['summary']}; "
              f"{c['load_and_reorder_wall_s']} s", file=sys.stderr)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
