"""Simulator speed: times real time per core, live path per tick, and a full data set on 2 cores.

Writes ``benchmarks/results/sim.json``. Run: ``.venv/bin/python benchmarks/bench_sim.py``
(``--quick`` for a smaller data set when iterating; the README quotes the full run).

Measured:
* ``per_core``: one 60 s run simulated on one core (``simulate_run``: physics at 2 ms, control
  at 10 ms, 50 Hz telemetry, noise), flat and rough terrain, 3 times, as simulated seconds per
  CPU second of this process and per wall second (target >= 50x);
* ``live_tick``: the live path (``run_live`` at ``--speed 0``, one observe per tick) into a
  MAVLink sender writing a tlog, times real time;
* ``dataset``: ``simulate_dataset`` of 19 classes x 10 runs x 60 s (realistic preset) with 2
  worker processes, wall time (target < 300 s), and the rows it produced.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from hexfault.provenance import machine_info


def machine() -> dict[str, object]:
    """Machine facts stored with the numbers."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {**machine_info(("numpy", "mujoco")), "load_average_at_start": load}


def per_core(duration_s: float, terrain: str, repeats: int = 3) -> dict[str, object]:
    """One run on one core, ``repeats`` times: wall and CPU time per simulated second."""
    from dataclasses import replace

    from hexfault.simulator.presets import run_config
    from hexfault.simulator.sim import simulate_run

    cfg = replace(run_config("realistic", 7, 0, seed=1, duration_s=duration_s), terrain=terrain)
    simulated = duration_s + cfg.settle_s
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate_run(cfg, duration_s)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {
        "terrain": terrain,
        "simulated_s": simulated,
        "repeats": repeats,
        "wall_s": [round(w, 3) for w in walls],
        "cpu_s": [round(c, 3) for c in cpus],
        # CPU time is what one core spends, whatever else shares the machine; wall time on a
        # busy machine is slower.
        "x_real_time_per_cpu_second": round(simulated / float(np.median(cpus)), 1),
        "x_real_time_wall_best": round(simulated / min(walls), 1),
        "x_real_time_wall_median": round(simulated / float(np.median(walls)), 1),
    }


def live_tick(duration_s: float) -> dict[str, float]:
    from hexfault.simulator.config import LiveSimConfig
    from hexfault.simulator.live import run_live
    from hexfault.simulator.mavlink_out import MavlinkSender
    from hexfault.simulator.presets import run_config

    cfg = run_config("realistic", 7, 0, seed=1, duration_s=duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        with MavlinkSender(None, 1, Path(tmp) / "b.tlog") as sender:
            stats = run_live(
                LiveSimConfig(run=cfg, speed=0.0, duration_s=duration_s),
                threading.Event(),
                sender.send_sample,
                heartbeat=sender.heartbeat,
            )
    return {
        "simulated_s": stats.sim_time_s,
        "wall_s": round(stats.wall_time_s, 3),
        "x_real_time": round(stats.sim_time_s / stats.wall_time_s, 1),
        "us_per_tick": round(1e6 * stats.wall_time_s / stats.samples, 1),
    }


def dataset(runs_per_class: int, duration_s: float, jobs: int) -> dict[str, float]:
    from hexfault.simulator.dataset import simulate_dataset

    t0 = time.perf_counter()
    ds = simulate_dataset("realistic", runs_per_class, duration_s, seed=0, jobs=jobs)
    wall = time.perf_counter() - t0
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    simulated = 19 * runs_per_class * duration_s
    return {
        "classes": 19,
        "runs_per_class": runs_per_class,
        "duration_s": duration_s,
        "jobs": jobs,
        "wall_s": round(wall, 1),
        "rows": int(ds.n),
        "aggregate_x_real_time": round(simulated / wall, 1),
        "target_wall_s": 300,
        "load_average_after": load,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 runs per class instead of 10")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "sim.json"))
    args = ap.parse_args()
    result: dict[str, object] = {
        "benchmark": "sim",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "note": (
            "The machine is shared by other work while this runs; load_average_at_start says "
            "how busy it was. Wall times include worker start-up."
        ),
    }
    result["per_core"] = [per_core(60.0, "flat"), per_core(60.0, "rough")]
    print(json.dumps(result["per_core"]), file=sys.stderr)
    result["live_tick"] = live_tick(30.0)
    print(json.dumps(result["live_tick"]), file=sys.stderr)
    result["dataset"] = dataset(2 if args.quick else 10, 60.0, 2)
    print(json.dumps(result["dataset"]), file=sys.stderr)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
