"""Where the fault state's false declarations come from: many healthy robot-hours of the
**tuning** seed, walk by walk.

``bench_diagnosis.py`` counts false declarations in 10.2 healthy robot-hours of the
evaluation seeds, and ``tune_default_recipe.py`` in 9.8 h of the tuning seed. At about one
false declaration in 5-40 robot-hours neither set can tell two models apart, or say where
the false declarations are. This script replays ``--walks`` healthy walks of 60 s
(default 2400 = 39 robot-hours) through the deployed decision layer and fault state, as
``bench_diagnosis.evaluate`` does, for each given bundle, and records every false
declaration: the walk, its terrain, the time into the walk (the first decision comes about
1 s in), the joint named, the regularity score there (:mod:`hexfault.diagnosis.regularity`;
NaN = not known yet, the first ~10 s), and what the evidence said over the 3 s before. It
also counts, per class, the share of healthy decisions whose evidence names that class and
the class's mean probability on healthy decisions (the forest's confusions, whatever the
state machine makes of them).

Seeds: ``TUNE_SEED`` = 7, the tuning seed of ``tune_default_recipe.py`` (its 600 healthy
walks are the first 600 here). Never the evaluation seeds. Bundles must be trained on other
seeds (``bench_diagnosis.py --keep DIR`` keeps the ones it trains on seed 0; the default
model of ``hexfault up`` is trained on seed 0 too, and is used when no ``--bundle`` is given).

**Long walks on rough ground** (``--minutes M --terrain rough``): a robot that is healthy
for hours does not restart its walk every minute, and the false declarations above come on
rough ground or in a walk's first seconds. With ``--terrain rough`` every walk is on the
endless rough field (``RunConfig.endless``, as ``hexfault up --terrain rough``), ``--minutes``
long. Such walks are new walks, not the 60-s ones lengthened (the endless field has other
bumps), so ``--seed`` may name a seed no tuning used (the README's figure: ``ROUGH_SEED``).

Writes ``benchmarks/results/false_alarms.json``. Run (about 10 min of simulation, then
2-4 min per bundle on 2 cores): ``.venv/bin/python benchmarks/bench_false_alarms.py
--bundle default=~/.cache/hexfault/default-model-<id> --bundle tsrf-10=DIR/tsrf-10``.
``--quick`` is a smoke run (not for the README).
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_diagnosis as bd  # noqa: E402  (the sibling script: same streams and scorer)
from bench_diagnosis_profiles import profile_arg  # noqa: E402  (the same --profile syntax)

TUNE_SEED = 7
ROUGH_SEED = 9004
"""The long rough walks' seed in the README: used by no training, tuning or other evaluation
(the evaluation seeds of ``bench_diagnosis.py`` are 9001-9003)."""
DURATION_S = 60.0
LOOKBACK_S = 3.0
"""Seconds of evidence summarised before each false declaration."""


def healthy_streams(walks: int, jobs: int, seed: int = TUNE_SEED,
                    duration_s: float = DURATION_S, terrain: str = "mixed"
                    ) -> list[dict[str, Any]]:
    """``walks`` healthy walks of ``seed``, ``duration_s`` (s) each, featurised at 10 Hz;
    ``terrain`` ``mixed`` is the realistic preset's (rough in 35 % of the walks, on the fixed
    24-m field), ``rough`` every walk on the endless rough field."""
    import dataclasses

    from hexfault.simulator.presets import run_specs

    specs = run_specs("realistic", walks, duration_s, seed, labels=(-1,))
    if terrain == "rough":
        specs = [dataclasses.replace(s, config=dataclasses.replace(
            s.config, terrain="rough", endless=True)) for s in specs]
    return bd._streams(specs, jobs, f"healthy (seed {seed}, {duration_s:g} s, {terrain})")


def measure(path: Path, streams: list[dict[str, Any]],
            overrides: dict[str, float] | None = None) -> dict[str, Any]:
    """Every false declaration of one bundle on ``streams``, and its per-class confusions;
    ``overrides``: fault-state parameters set over the bundle's own."""
    from hexfault.diagnosis import FAULT, SUSPECT, UNKNOWN_FAULT, TrackerParams, replay
    from hexfault.diagnosis.regularity import regularity_scores

    sc = bd.bundle_scorer(path)
    dm = sc.dm
    params = TrackerParams.from_dict({**dict(dm.params), **(overrides or {})})
    named = np.zeros(len(sc.classes), dtype=np.int64)
    p_sum = np.zeros(len(sc.classes))
    rows = 0
    hours = 0.0
    suspect = 0
    false: list[dict[str, Any]] = []
    for i, st in enumerate(streams):
        t, x = st["t"], st["x"]
        p1 = sc.p1(x)
        nov = dm.novelty_batch(x)
        reg = (regularity_scores(dm.regularity_meter(), t, x) if dm.measures_regularity
               else None)
        ev = dm.evidence(p1, x, reg, nov)
        changes, _ = replay(t, p1, sc.classes, params, dm, x, novelty=nov, regularity=reg)
        named += np.bincount(np.argmax(ev, axis=1), minlength=len(sc.classes))
        p_sum += ev.sum(axis=0)
        rows += len(t)
        hours += (t[-1] - t[0]) / 3600.0 if t.size else 0.0
        suspect += sum(c.state == SUSPECT for c in changes)
        for c in changes:
            if c.state not in (FAULT, UNKNOWN_FAULT):
                continue
            k = min(int(np.searchsorted(t, c.t)), len(t) - 1)  # the declaring decision
            back = (t >= c.t - LOOKBACK_S) & (t <= c.t)
            col = None if c.joint < 0 else int(np.flatnonzero(sc.classes == c.joint)[0])
            r = None if reg is None or not np.isfinite(reg[k]) else float(reg[k])
            false.append({
                "walk": i, "terrain": st.get("terrain", ""), "state": c.state,
                "joint": int(c.joint), "t_s": round(float(c.t), 2),
                "regularity": None if r is None else round(r, 2),
                "mean_p_healthy_3s": round(float(ev[back, 0].mean()), 3),
                "mean_p_joint_3s": None if col is None else round(float(ev[back, col].mean()), 3),
                "decisions_naming_it_3s": None if col is None else int(
                    np.sum(np.argmax(ev[back], axis=1) == col)),
                "decisions_3s": int(back.sum()),
            })
    classes = [int(c) for c in sc.classes]
    return {
        "model_id": json.loads((path / "manifest.json").read_text()).get("model_id"),
        "robot_hours": hours,
        "false_declarations": len(false),
        "false_declarations_per_hour": len(false) / hours if hours else None,
        "suspect_episodes": suspect,
        "false": false,
        "by_joint": {str(j): sum(1 for f in false if f["joint"] == j)
                     for j in sorted({f["joint"] for f in false})},
        "in_first_10s": sum(1 for f in false if f["t_s"] < 10.0),
        "on_rough_ground": sum(1 for f in false if f["terrain"] == "rough"),
        "healthy_decisions": rows,
        "share_named": {str(c): float(n / max(rows, 1)) for c, n in zip(classes, named,
                                                                       strict=True)},
        "mean_p": {str(c): float(s / max(rows, 1)) for c, s in zip(classes, p_sum,
                                                                  strict=True)},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=(
        "Replay many healthy walks of the tuning seed through the deployed fault state and "
        "list every false declaration, per bundle (results: benchmarks/results/"
        "false_alarms.json)."))
    ap.add_argument("--bundle", action="append", default=[], metavar="NAME=PATH",
                    help="a bundle to measure (repeatable; default: hexfault up's default "
                         "model, trained first if it is not cached)")
    ap.add_argument("--walks", type=int, default=2400,
                    help="healthy walks (default 2400 of 60 s = 39 robot-hours)")
    ap.add_argument("--minutes", type=float, default=DURATION_S / 60.0,
                    help="length of each walk, simulated minutes (default 1)")
    ap.add_argument("--terrain", choices=("mixed", "rough"), default="mixed",
                    help="mixed: the realistic preset's (rough in 35 %% of the walks; "
                         "default); rough: every walk on the endless rough field")
    ap.add_argument("--seed", type=int, default=TUNE_SEED,
                    help=f"seed of the walks (default {TUNE_SEED}, the tuning seed; the "
                         f"README's long rough walks: {ROUGH_SEED}, never used elsewhere)")
    ap.add_argument("--jobs", type=int, default=2, help="simulation processes")
    ap.add_argument("--diagnosis", action="append", default=[], metavar="NAME=VALUE",
                    help="a fault-state parameter set over each bundle's own, e.g. "
                         "unsteady_hold_s=0.5 (repeatable; docs/diagnosis.md)")
    ap.add_argument("--profile", type=profile_arg, action="append", default=[],
                    metavar="NAME=K:V[,K:V]",
                    help="also measure every bundle with these fault-state parameters over "
                         "its own (and --diagnosis), on the same walks, as '<bundle> NAME' "
                         "(repeatable; as bench_diagnosis_profiles.py), e.g. "
                         "hold1=unsteady_hold_s:1.0")
    ap.add_argument("--quick", action="store_true", help="small smoke run (not for the README)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"
                                          / "false_alarms.json"),
                    help="results file (default benchmarks/results/false_alarms.json)")
    args = ap.parse_args()
    if args.walks < 1 or args.jobs < 1:
        ap.error("--walks and --jobs must be >= 1")
    if not args.minutes > 0:
        ap.error("--minutes must be > 0")
    if args.seed in (bd.EVAL_FAULT_SEED, bd.EVAL_HEALTHY_SEED, bd.EVAL_UNSEEN_SEED, bd.TRAIN_SEED):
        ap.error(f"--seed {args.seed} is bench_diagnosis.py's training or evaluation seed")
    from hexfault.errors import ConfigError
    from hexfault.stage1.cli import diagnosis_overrides  # the parser of stage 1's own flag

    try:
        overrides = diagnosis_overrides(args)
        profiles: dict[str, dict[str, float]] = {"": overrides}
        for name, over in args.profile:
            if name in profiles or not name.strip():
                raise ConfigError(f"--profile name {name!r}: empty or given twice")
            # The names and ranges stage 1's --diagnosis accepts, checked by its own parser.
            one = argparse.Namespace(diagnosis=[f"{k}={v!r}" for k, v in over.items()])
            profiles[name] = {**overrides, **diagnosis_overrides(one)}
    except ConfigError as exc:
        ap.error(str(exc))
    bundles: dict[str, Path] = {}
    for b in args.bundle:
        name, sep, p = b.partition("=")
        if not sep or not name or not p:
            ap.error(f"--bundle wants NAME=PATH, got {b!r}")
        path = Path(p).expanduser()
        if not (path / "manifest.json").is_file():
            ap.error(f"--bundle {name}: no model bundle at {path} (no manifest.json)")
        bundles[name] = path

    from hexfault.provenance import machine_info

    t_start = time.perf_counter()
    if not bundles:
        from hexfault.cli.default_model import ensure_default_model

        bundles["default-model"] = ensure_default_model(progress=True)
    walks = 4 if args.quick else args.walks
    duration_s = 60.0 * args.minutes
    streams = healthy_streams(walks, args.jobs, args.seed, duration_s, args.terrain)
    results: dict[str, Any] = {}
    for (bname, path), (pname, params) in itertools.product(bundles.items(), profiles.items()):
        name = f"{bname} {pname}" if pname else bname
        t0 = time.perf_counter()
        r = measure(path, streams, params)
        r["path"] = str(path)
        r["diagnosis_overrides"] = params
        results[name] = r
        print(f"  {name}: {r['false_declarations']} false declarations in "
              f"{r['robot_hours']:.1f} h (joints {r['by_joint']}; {r['in_first_10s']} in a "
              f"walk's first 10 s, {r['on_rough_ground']} on rough ground), "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        for f in r["false"]:
            print(f"    walk {f['walk']} ({f['terrain']}): {f['state']} joint {f['joint']} at "
                  f"{f['t_s']:.1f} s, regularity {f['regularity']}, over the 3 s before "
                  f"P(healthy) {f['mean_p_healthy_3s']}, P(joint) {f['mean_p_joint_3s']}, "
                  f"named by {f['decisions_naming_it_3s']} of {f['decisions_3s']} decisions",
                  flush=True)
    out = {
        "benchmark": "bench_false_alarms",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "seed": args.seed,
        "walks": walks,
        "duration_s": duration_s,
        "terrain": args.terrain,
        "quick": bool(args.quick),
        "diagnosis_overrides": overrides,
        "profiles": {k: v for k, v in profiles.items() if k},
        "results": results,
        "total_s": time.perf_counter() - t_start,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out} ({out['total_s']:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
