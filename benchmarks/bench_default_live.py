"""The default model in the live pipeline, as the README's examples run it.

Issue #10's target for the model ``hexfault up`` trains on first use: it names every one of
the 18 joints in a live locked-joint run within 3 s of onset, and raises no false ``fault``
in a 10-minute healthy run. ``bench_diagnosis.py`` measures the same model offline on 6
walks per joint; this script runs the real thing: ``hexfault up`` (router, MuJoCo robots
sending MAVLink over UDP, a featurizer and stage 1 per robot, stage 2, the MCAP recorder, each
its own process) and then ``hexfault eval`` on the recording, whose status and truth topics
give the time from onset to declaration per robot.

- faults: the 18 joints in groups of ``--robots`` robots per ``hexfault up``; joint ``j``
  fails at ``ONSET_S`` (the README's ``--fault 7@5s``) on a robot of base seed
  ``LIVE_SEED + group`` (robots get base + 1, + 2, ...; the default model trains on seed 0's
  data set, whose walks come from other seed sequences);
- healthy: ``--healthy-robots`` robots walk ``--healthy-minutes`` simulated minutes each at
  ``--speed`` simulated seconds per wall second, base seed ``HEALTHY_SEED``, on
  ``--healthy-terrain`` (flat, as the README's example, or the endless rough ground where
  healthy walks look most like faults). ``--joints`` with no joint runs the healthy part only,
  ``--healthy-minutes 0`` the fault runs only; ``--fault-terrain`` is the fault runs' ground.

Writes ``benchmarks/results/default_live.json``. Run: ``.venv/bin/python
benchmarks/bench_default_live.py`` (about 6 min on 2 cores once the default model is cached;
training it first takes about 2 min more).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

LIVE_SEED = 4200
HEALTHY_SEED = 4300
ONSET_S = 5.0
TARGET_S = 3.0
N_JOINTS = 18


def _up(args: list[str], rec: Path, duration_s: float) -> dict[str, Any]:
    """One ``hexfault up ... --record rec`` then ``hexfault eval rec``; the eval JSON."""
    exe = [sys.executable, "-m", "hexfault"]
    cmd = exe + ["up", "--no-view", "--duration", f"{duration_s:g}", "--record", str(rec), *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 300)
    if r.returncode != 0:
        raise SystemExit(f"hexfault up failed ({r.returncode}): {' '.join(cmd)}\n"
                         f"{r.stderr[-3000:]}")
    out = rec / "eval.json"
    r = subprocess.run(exe + ["eval", str(rec), "--json", str(out)], capture_output=True,
                       text=True, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"hexfault eval failed ({r.returncode}) on {rec}\n{r.stderr[-3000:]}")
    return json.loads(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=3, help="faulty robots per run (default 3)")
    ap.add_argument("--fault-duration", type=float, default=25.0,
                    help="wall seconds per faulty run, start-up included (default 25)")
    ap.add_argument("--healthy-robots", type=int, default=2)
    ap.add_argument("--healthy-minutes", type=float, default=10.0,
                    help="simulated minutes per healthy robot (default 10; 0: no healthy run)")
    ap.add_argument("--speed", type=float, default=4.0,
                    help="simulated s per wall s of the healthy run (default 4)")
    ap.add_argument("--fault-terrain", choices=("flat", "rough"), default="flat",
                    help="ground of the fault runs (default flat, as the README's example)")
    ap.add_argument("--healthy-terrain", choices=("flat", "rough"), default="flat",
                    help="ground of the healthy run (default flat; rough: hexfault up "
                    "--terrain rough, endless 2-3 cm bumps)")
    ap.add_argument("--joints", type=int, nargs="*", default=list(range(N_JOINTS)),
                    help="joints of the fault runs (default all 18; none: healthy run only)")
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).parent / "results" / "default_live.json")
    a = ap.parse_args()
    if a.healthy_minutes < 0:
        ap.error("--healthy-minutes must be >= 0")
    if not a.joints and a.healthy_minutes == 0:
        ap.error("nothing to run: no --joints and --healthy-minutes 0")

    from hexfault.cli.default_model import RECIPE, ensure_default_model
    from hexfault.provenance import machine_info

    t0 = time.perf_counter()
    model = ensure_default_model()
    print(f"default model: {model} ({time.perf_counter() - t0:.0f} s)", flush=True)
    joints: list[dict[str, Any]] = []
    groups = [a.joints[i:i + a.robots] for i in range(0, len(a.joints), a.robots)]
    with tempfile.TemporaryDirectory(prefix="hexfault-live-") as tmp:
        for g, js in enumerate(groups):
            faults = [x for j in js for x in ("--fault", f"{j}@{ONSET_S:g}s")]
            rec = Path(tmp) / f"faults-{g}"
            ev = _up(["--robots", str(len(js)), "--seed", str(LIVE_SEED + g),
                      "--terrain", a.fault_terrain, *faults], rec, a.fault_duration)
            for j, rb in zip(js, ev["robots"], strict=True):
                on = rb["onsets"][0] if rb["onsets"] else {}
                row = {"joint": j, "robot": rb["robot"], "seed": LIVE_SEED + g,
                       "declared": on.get("declared"), "declared_joint": on.get("declared_joint"),
                       "time_to_declare_s": on.get("time_to_declare_s"),
                       "time_to_detect_s": on.get("time_to_detect_s"),
                       "false_declarations_before_onset": rb["false_declarations"],
                       "decision_accuracy": rb["accuracy"]}
                joints.append(row)
                print(f"  J{j:<2} {rb['robot']}: {row['declared']} "
                      f"{row['time_to_declare_s']} s", flush=True)
        hev = None
        if a.healthy_minutes > 0:
            hrec = Path(tmp) / "healthy"
            wall = a.healthy_minutes * 60.0 / a.speed + 15.0  # + start-up
            hev = _up(["--robots", str(a.healthy_robots), "--seed", str(HEALTHY_SEED),
                       "--speed", f"{a.speed:g}", "--terrain", a.healthy_terrain], hrec, wall)
    ok = [r for r in joints if r["declared"] == "right" and r["time_to_declare_s"] is not None
          and r["time_to_declare_s"] <= TARGET_S]
    lat = sorted(r["time_to_declare_s"] for r in joints if r["time_to_declare_s"] is not None)
    healthy = None if hev is None else {
        "robots": a.healthy_robots, "simulated_s": hev["healthy_time_s"],
        "false_declarations": hev["false_declarations"],
        "false_alarm_episodes": hev["false_alarm_episodes"],
        "suspect_episodes": sum(r["suspect_episodes"] for r in hev["robots"]),
        "specificity": hev["specificity"], "speed": a.speed, "terrain": a.healthy_terrain}
    res = {
        "benchmark": "bench_default_live",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(), "recipe": RECIPE, "onset_s": ONSET_S, "target_s": TARGET_S,
        "seeds": {"live": LIVE_SEED, "healthy": HEALTHY_SEED},
        "fault_terrain": a.fault_terrain,
        "joints": joints,
        "joints_right_within_target": len(ok), "joints_measured": len(joints),
        "time_to_declare_s": lat,
        "healthy": healthy, "total_s": time.perf_counter() - t0,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2) + "\n")
    h = ("no healthy run" if healthy is None else
         f"healthy: {healthy['false_declarations']} false declarations in "
         f"{healthy['simulated_s'] / 60:.1f} robot-min")
    print(f"{len(ok)} of {len(joints)} joints declared right within {TARGET_S:g} s; {h}; "
          f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
