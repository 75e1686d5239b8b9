"""Command line of the simulator: ``hexfault simulate`` (data sets) and ``hexfault sim`` (live
MAVLink telemetry; settings :class:`~hexfault.simulator.config.SimConfig`, run by
:func:`hexfault.simulator.main.main`)."""

from __future__ import annotations

import argparse
import logging
import re
from dataclasses import replace
from typing import TYPE_CHECKING

from hexfault.argtypes import non_negative_int
from hexfault.errors import ConfigError

if TYPE_CHECKING:  # the config imports MuJoCo; `hexfault up` and --help must not pay for it
    from hexfault.simulator.config import SimConfig
    from hexfault.simulator.sim import FaultSpec

log = logging.getLogger("hexfault.simulator")

_FAULT_RE = re.compile(
    r"^\s*(\d+)\s*(?:\+\s*(\d+)\s*)?(?:@\s*([0-9]*\.?[0-9]+)\s*s?)?\s*$"
)
FAULT_MODE_CHOICES: tuple[str, ...] = ("locked", "passive", "weak", "double", "short-tibia")
"""``--fault-mode`` values (the same as :data:`hexfault.simulator.sim.FAULT_MODES`, kept here so
``--help`` does not import MuJoCo; a test checks they agree)."""
UNSEEN = "unseen"
"""``--fault-modes unseen``: every mode but the paper's ``locked``."""


def parse_fault(text: str) -> tuple[tuple[int, ...], float]:
    """``"7@5s"`` -> ((7,), 5.0 s); ``"3+9@10s"`` -> ((3, 9), 10.0 s), two joints at once;
    ``"7"`` -> onset 0 (faulty from the start)."""
    m = _FAULT_RE.match(text)
    if not m:
        raise ConfigError(
            f"--fault must look like J@Ts (e.g. 7@5s), J1+J2@Ts (two joints, e.g. 3+9@10s) or "
            f"J, got {text!r}"
        )
    joints = tuple(int(g) for g in m.group(1, 2) if g is not None)
    for joint in joints:
        if not 0 <= joint <= 17:
            raise ConfigError(f"--fault joint must be 0..17, got {joint}")
    if len(joints) == 2 and joints[0] == joints[1]:
        raise ConfigError(f"--fault {text!r} names joint {joints[0]} twice")
    return joints, float(m.group(3)) if m.group(3) else 0.0


def fault_spec(text: str, mode: str) -> FaultSpec:
    """The :class:`~hexfault.simulator.sim.FaultSpec` of ``--fault TEXT --fault-mode MODE``.

    Two joints (``3+9@10s``) are the ``double`` mode (both locked); ``--fault-mode double``
    needs them, every other mode takes one joint.
    """
    from hexfault.simulator.sim import DOUBLE, FaultSpec

    joints, onset = parse_fault(text)
    if len(joints) == 2:
        if mode not in ("locked", DOUBLE):
            raise ConfigError(
                f"--fault {text} names two joints: that is the double mode (both locked), "
                f"not --fault-mode {mode}"
            )
        return FaultSpec(joints[0], onset, DOUBLE, second_joint=joints[1])
    if mode == DOUBLE:
        raise ConfigError(f"--fault-mode double needs two joints, e.g. --fault "
                          f"{joints[0]}+{(joints[0] + 6) % 18}@{onset:g}s")
    return FaultSpec(joints[0], onset, mode)


def _positive(kind: type) -> object:
    def conv(text: str) -> object:
        try:
            v = kind(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v

    return conv


def _modes(text: str) -> tuple[str, ...]:
    if text.strip() == UNSEEN:
        return tuple(m for m in FAULT_MODE_CHOICES if m != "locked")
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in modes if m not in FAULT_MODE_CHOICES]
    if not modes or bad or len(set(modes)) != len(modes):
        raise argparse.ArgumentTypeError(
            f"fault modes must be a comma list of distinct {', '.join(FAULT_MODE_CHOICES)} "
            f"(or {UNSEEN}), got {text!r}"
        )
    return modes


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``sim`` to the ``hexfault`` command."""
    p = subparsers.add_parser(
        "simulate",
        help="generate a fault data set with the MuJoCo hexapod (paper CSV + extended features)",
        description=(
            "Simulate the 18-joint hexapod walking with a tripod gait, one class per joint fault "
            "plus healthy, and write the paper's CSV format (Label, X..slop(z)) followed by run, "
            "t, fault_mode, onset and the extended feature columns. Rows are every "
            "--sample-interval seconds of 50 Hz telemetry, computed by the same featurizer the "
            "live pipeline uses. --preset paper: fault from the start, straight walk, nominal "
            "gait, near-perfect sensors, one run per class. --preset realistic: random heading, "
            "gait frequency/stride +-20%, rough terrain in 35% of runs, payload, friction, "
            "sensor noise 5 mm / 0.5 deg, mid-walk onset. Same --seed, same file, byte for "
            "byte, whatever --jobs is. --fault-modes: each run draws one of the given modes "
            "(each run's mode is in fault_mode, its joints and legs in fault_joints and "
            "fault_legs); --fault-modes unseen --no-healthy writes a set of only the faults a "
            "locked-trained model never saw, for open-set evaluation."
        ),
    )
    p.add_argument(
        "--out", required=True,
        help="output CSV file (checked before simulating; a missing parent folder is created)",
    )  # fmt: skip
    p.add_argument(
        "--preset", choices=["paper", "realistic"], default="realistic",
        help="variation of the runs (default realistic): paper = the paper's set-up, "
        "realistic = varied walks with mid-walk onset (both described above)",
    )  # fmt: skip
    p.add_argument(
        "--runs-per-class",
        type=_positive(int),
        default=None,
        help="runs per class (19 classes; default: 1 for paper, 10 for realistic)",
    )
    p.add_argument(
        "--duration", type=_positive(float), default=60.0, help="seconds per run (default 60)"
    )
    p.add_argument(
        "--sample-interval",
        type=_positive(float),
        default=1.0,
        help="seconds between rows (default 1, as in the paper)",
    )
    p.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed of everything, >= 0 (default 0)"
    )
    p.add_argument(
        "--fault-modes",
        type=_modes,
        default=("locked",),
        help="comma list of locked,passive,weak,double,short-tibia, one drawn per run from "
        "the seed (default locked, the paper's); 'unseen' = passive,weak,double,short-tibia. "
        "double: the class's joint and a second one drawn from the seed, both locked; "
        "short-tibia: the class's leg gets a tibia half as long (Label = that leg's tibia)",
    )
    only = p.add_mutually_exclusive_group()
    only.add_argument(
        "--no-healthy", action="store_true",
        help="leave out the healthy runs (class -1): 18 classes, e.g. for an unseen-mode set",
    )  # fmt: skip
    only.add_argument(
        "--healthy-only", action="store_true",
        help="only the healthy runs (class -1), e.g. a pool for hexfault train --healthy-pool "
        "(use another --seed than the training data's, so the walks are new)",
    )
    p.add_argument("--jobs", type=_positive(int), default=2, help="worker processes (default 2)")
    p.add_argument(
        "--raw", default=None, help="also save full-rate telemetry of every run to this .npz"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    s = subparsers.add_parser(
        "sim",
        help="run the hexapod live and send MAVLink 2 telemetry (UDP/serial and/or .tlog)",
        description=(
            "Walk one simulated hexapod in real time (or --speed times faster) and send MAVLink "
            "2: HEARTBEAT at 1 Hz, and per sample NAMED_VALUE_FLOAT 'gait_ph' (gait phase), "
            "ATTITUDE and LOCAL_POSITION_NED at --rate Hz. Ground truth never goes into the "
            "telemetry: --truth writes it as JSON lines (robot, t, label, fault_mode, onset, "
            "fault_joints) at start, at the fault's onset and every second. Stops on "
            "Ctrl-C/SIGTERM or after --duration."
        ),
    )
    s.add_argument("--mavlink", default=None, help="pymavlink URL, e.g. udpout:127.0.0.1:14550")
    s.add_argument("--baud", type=int, default=115200, help="baud rate for a serial --mavlink")
    s.add_argument("--tlog", default=None, help="also write the packets to this .tlog")
    s.add_argument("--truth", default=None, help="write ground truth to this .jsonl")
    s.add_argument(
        "--truth-zenoh", action="append", default=None, metavar="ENDPOINT",
        help="also publish ground truth (hexfault/<robot>/truth, schema hexfault/truth/v2) "
        "through the Zenoh router at ENDPOINT (e.g. tcp/127.0.0.1:7447; repeatable), so a "
        "pipeline assembled by hand can be recorded and scored with hexfault eval. The truth "
        "never enters the MAVLink telemetry",
    )
    s.add_argument("--rate", type=_positive(float), default=50.0, help="telemetry Hz (default 50)")
    s.add_argument(
        "--fault", default=None, metavar="J@Ts",
        help="J@Ts: joint J (0..17) fails at T s (J alone: from 0); J1+J2@Ts: two joints "
        "locked at once (the double mode)",
    )  # fmt: skip
    s.add_argument(
        "--fault-mode", choices=FAULT_MODE_CHOICES, default="locked",
        help="fault kind (default locked, the paper's): passive (no torque), weak (a quarter "
        "of the gain), double (two joints locked; given by J1+J2), short-tibia (J must be a "
        "tibia: 2, 5, 8, 11, 14, 17; that leg's tibia is halved at T)",
    )  # fmt: skip
    s.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulated seconds per wall second (default 1; 0 = as fast as possible)",
    )
    s.add_argument(
        "--duration", type=_positive(float), default=None, metavar="S",
        help="stop after S simulated seconds (default: run until Ctrl-C/SIGTERM)",
    )  # fmt: skip
    s.add_argument("--robot-id", type=int, default=1, help="MAVLink system id 1..255 (default 1)")
    s.add_argument("--mavlink-signing-key", default=None, metavar="FILE",
                   help="sign every MAVLink 2 frame with this key (64 hex digits; the "
                   "featurizer's --mavlink-signing-key)")
    s.add_argument("--robot", default=None, help="robot name in truth records (robot<id>)")
    s.add_argument(
        "--seed", type=non_negative_int, default=0,
        help="seed of the robot's variation and sensor noise, >= 0 (default 0)",
    )  # fmt: skip
    s.add_argument(
        "--preset",
        choices=["paper", "realistic"],
        default="realistic",
        help="variation of gait, heading, payload, friction, noise (default realistic)",
    )
    s.add_argument(
        "--terrain", choices=["flat", "rough"], default="flat",
        help="ground (default flat). rough: smooth 2-3 cm bumps on a height field that "
        "repeats every 12 m and moves with the robot, so a run of any length stays on it",
    )  # fmt: skip
    s.set_defaults(func=_cmd_sim)


def _cmd_simulate(args: argparse.Namespace) -> int:
    """Generate a data set."""
    from hexfault.method.dataset import check_output_file, write_csv
    from hexfault.simulator.dataset import simulate_dataset
    from hexfault.simulator.presets import DEFAULT_RUNS_PER_CLASS

    # Minutes of simulation must not end in "cannot write": check the outputs first.
    check_output_file(args.out, "--out")
    if args.raw is not None:
        check_output_file(_npz_path(args.raw), "--raw")
    rpc = args.runs_per_class or DEFAULT_RUNS_PER_CLASS[args.preset]
    ds = simulate_dataset(
        preset=args.preset,
        runs_per_class=rpc,
        duration_s=args.duration,
        sample_interval_s=args.sample_interval,
        seed=args.seed,
        fault_modes=args.fault_modes,
        jobs=args.jobs,
        progress=not args.no_progress,
        raw_out=args.raw,
        healthy=not args.no_healthy,
        faults=not args.healthy_only,
    )
    path = write_csv(args.out, ds)
    n_classes = 18 if args.no_healthy else 1 if args.healthy_only else 19
    run_modes = {}
    for r, mode in zip(ds.run.tolist(), ds.extra["fault_mode"].tolist(), strict=True):
        run_modes[r] = mode
    modes = list(run_modes.values())
    counts = ", ".join(f"{m} {modes.count(m)}" for m in ("none", *args.fault_modes)
                       if m in modes)
    log.info("wrote %d rows (%d runs x %d classes) to %s", ds.n, rpc, n_classes, path)
    print(f"{path}: {ds.n} rows, {rpc * n_classes} runs ({counts}), preset {args.preset}, "
          f"seed {args.seed}")
    return 0


def _npz_path(path: str) -> str:
    """The file ``numpy.savez_compressed(path)`` writes: it appends ``.npz`` when missing."""
    return path if path.endswith(".npz") else path + ".npz"


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """Build the :class:`~hexfault.simulator.config.SimConfig` of ``hexfault sim``."""
    from hexfault.simulator.config import LiveSimConfig, SimConfig
    from hexfault.simulator.presets import run_config

    fault = None
    label = -1
    if args.fault is not None:
        fault = fault_spec(args.fault, args.fault_mode)
        label = fault.joint
    run = run_config(args.preset, label, 0, args.seed, args.duration or 60.0)
    run = replace(run, fault=fault, terrain=args.terrain,
                  endless=args.terrain == "rough")  # a live run has no set end
    live = LiveSimConfig(
        run=run, robot=args.robot or f"robot{args.robot_id}", rate_hz=args.rate,
        speed=args.speed, duration_s=args.duration,
    )
    return SimConfig(live=live, mavlink=args.mavlink, tlog=args.tlog, truth=args.truth,
                     truth_zenoh=args.truth_zenoh, system_id=args.robot_id, baud=args.baud,
                     signing_key=args.mavlink_signing_key)


def _cmd_sim(args: argparse.Namespace) -> int:
    """Run one robot live."""
    from hexfault.simulator.main import main

    return main(config_from_args(args))
