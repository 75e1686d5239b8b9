"""Fault modes beyond the paper's locked joint: two joints at once (``double``), a shortened
tibia (``short-tibia``), per-run modes in data sets, and a data set of only unseen modes."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hexfault.errors import ConfigError
from hexfault.method.dataset import GROUND_TRUTH_COLUMNS, load_csv, unused_columns
from hexfault.simulator.cli import FAULT_MODE_CHOICES, fault_spec
from hexfault.simulator.presets import run_specs
from hexfault.simulator.sim import (
    FAULT_MODES,
    UNSEEN_FAULT_MODES,
    FaultSpec,
    HexapodSim,
    RunConfig,
)


def _angles(cfg: RunConfig, seconds: float) -> np.ndarray:
    sim = HexapodSim(cfg)
    return np.array([sim.joint_angles() for _ in sim.ticks(seconds)])


def test_double_fault_locks_both_joints_at_once() -> None:
    onset = 2.0
    a = _angles(RunConfig(seed=1, fault=FaultSpec(3, onset, "double", second_joint=9)), 5.0)
    before, after = a[: int(onset * 50)], a[int(onset * 50) + 1 :]
    assert np.ptp(before[:, [3, 9]], axis=0).min() > 0.2  # both moved
    assert np.ptp(after[:, [3, 9]], axis=0).max() < 0.005  # both held (rad)
    assert np.delete(np.ptp(after, axis=0), [3, 9]).min() > 0.2  # the other 16 still move
    f = FaultSpec(3, onset, "double", second_joint=9)
    assert f.joints == (3, 9) and f.legs == (1, 3)


def test_short_tibia_halves_the_leg_at_onset_and_lowers_the_body() -> None:
    def run(fault: FaultSpec | None) -> tuple[np.ndarray, np.ndarray]:
        sim = HexapodSim(RunConfig(seed=1, fault=fault))
        m, d = sim.model, sim.data
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"foot{leg}") for leg in range(6)]
        knees = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"tibia{leg}")
                 for leg in range(6)]
        length, height = [], []
        for _ in sim.ticks(5.0):
            length.append([np.linalg.norm(d.geom_xpos[f] - d.xpos[k])
                           for f, k in zip(feet, knees, strict=True)])
            height.append(d.qpos[2])
        return np.array(length), np.array(height)

    healthy_len, healthy_z = run(None)
    length, z = run(FaultSpec(14, 2.0, "short-tibia"))  # leg 4 (R-middle)
    assert np.allclose(length[:100], 0.10) and np.allclose(healthy_len, 0.10)
    assert np.allclose(length[101:, 4], 0.05)  # foot now half as far from the knee
    assert np.allclose(np.delete(length[101:], 4, axis=1), 0.10)  # other legs untouched
    assert z[150:].mean() < healthy_z[150:].mean() - 0.003  # the body sags on that side
    assert FaultSpec(14, 0.0, "short-tibia").legs == (4,)


def test_bad_fault_specs_are_clear_errors() -> None:
    with pytest.raises(ConfigError, match="second joint"):
        FaultSpec(3, mode="double")
    with pytest.raises(ConfigError, match="second joint"):
        FaultSpec(3, mode="double", second_joint=3)
    with pytest.raises(ConfigError, match="double mode"):
        FaultSpec(3, mode="locked", second_joint=9)
    with pytest.raises(ConfigError, match=r"tibia joint \(2, 5, 8, 11, 14, 17\).*joint 5"):
        FaultSpec(4, mode="short-tibia")
    # The CLI's spelling: J1+J2 is double; a single joint is not.
    assert fault_spec("3+9@10s", "locked") == FaultSpec(3, 10.0, "double", second_joint=9)
    assert fault_spec("3+9@10s", "double").joints == (3, 9)
    with pytest.raises(ConfigError, match="two joints"):
        fault_spec("3+9@10s", "passive")
    with pytest.raises(ConfigError, match=r"needs two joints, e.g. --fault 3\+9@1s"):
        fault_spec("3@1s", "double")
    assert FAULT_MODE_CHOICES == FAULT_MODES  # the CLI's copy (no MuJoCo import) agrees


def test_modes_drawn_per_run_leave_the_walk_unchanged() -> None:
    specs = run_specs("realistic", 4, 60.0, seed=7, fault_modes=UNSEEN_FAULT_MODES,
                      labels=tuple(range(18)))
    modes = [s.config.fault.mode for s in specs]
    assert all(modes.count(m) >= 8 for m in UNSEEN_FAULT_MODES), modes  # 72 runs, 4 modes
    for s in specs:
        f, label = s.config.fault, s.label
        if f.mode == "double":
            assert f.joint == label and f.second_joint not in (None, label)
        elif f.mode == "short-tibia":
            assert f.joint == 3 * (label // 3) + 2 and f.legs == (label // 3,)
        else:
            assert f.joints == (label,)
    # The paper preset (nothing random) cycles the modes over the classes instead.
    paper = run_specs("paper", 1, 10.0, seed=0, fault_modes=("passive", "weak"),
                      labels=tuple(range(18)))
    assert [s.config.fault.mode for s in paper] == ["weak", "passive"] * 9
    # A run's walk (heading, gait, terrain, onset, noise seed) does not depend on its mode.
    locked = run_specs("realistic", 4, 60.0, seed=7, labels=tuple(range(18)))
    for a, b in zip(specs, locked, strict=True):
        assert a.run_id == b.run_id and a.config.seed == b.config.seed
        assert a.config.heading_rad == b.config.heading_rad
        assert a.config.fault.onset_s == b.config.fault.onset_s
    # The second joints are drawn from the seed: same seed, same pairs; spread over joints.
    again = run_specs("realistic", 4, 60.0, seed=7, fault_modes=UNSEEN_FAULT_MODES,
                      labels=tuple(range(18)))
    assert [s.config for s in again] == [s.config for s in specs]
    seconds = {s.config.fault.second_joint for s in specs if s.config.fault.mode == "double"}
    assert len(seconds) >= 8


def _simulate(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hexfault", "simulate", "--out", str(out), "--runs-per-class",
         "1", "--duration", "5", "--sample-interval", "0.5", "--fault-modes", "unseen",
         "--no-healthy", *extra],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_unseen_mode_data_set_is_deterministic_and_records_the_truth(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    pa = _simulate(a, "--seed", "3")
    assert pa.returncode == 0, pa.stderr
    assert "simulate [" in pa.stderr and "18/18" in pa.stderr  # progress shown
    counts = re.search(r"18 runs \(passive (\d+), weak (\d+), double (\d+), "
                       r"short-tibia (\d+)\)", pa.stdout)
    assert counts and sum(int(c) for c in counts.groups()) == 18, pa.stdout
    pb = _simulate(b, "--seed", "3", "--jobs", "1", "--no-progress")
    assert pb.returncode == 0, pb.stderr
    assert "simulate [" not in pb.stderr
    assert a.read_bytes() == b.read_bytes()  # same seed, same file, whatever --jobs is
    assert _simulate(c, "--seed", "4", "--no-progress").returncode == 0
    assert c.read_bytes() != a.read_bytes()
    header = a.read_text().splitlines()[0].split(",")
    assert header[12:16] == ["fault_mode", "onset", "fault_joints", "fault_legs"]
    ds = load_csv(a)
    modes = ds.extra["fault_mode"]
    assert set(modes.tolist()) <= set(UNSEEN_FAULT_MODES)  # no healthy (none) runs
    assert np.unique(ds.run).size == 18
    assert ds.extra["fault_joints"].dtype.kind == "U"  # text even where all look numeric
    for r in np.unique(ds.run):
        rows = ds.run == r
        mode = str(modes[rows][0])
        joints = [int(j) for j in str(ds.extra["fault_joints"][rows][0]).split("+")]
        legs = [int(g) for g in str(ds.extra["fault_legs"][rows][0]).split("+")]
        assert len(joints) == (2 if mode == "double" else 1)
        assert legs == sorted({j // 3 for j in joints})
        faulty = ds.labels[rows][ds.labels[rows] >= 0]
        assert faulty.size and np.all(faulty == joints[0])  # Label: the nearest class
        if mode == "short-tibia":
            assert joints[0] % 3 == 2
    truth, other = unused_columns(ds, ())
    assert set(GROUND_TRUTH_COLUMNS) <= set(truth) and "fault_joints" not in other


def test_live_sim_takes_two_joints_and_writes_them_to_truth(tmp_path: Path) -> None:
    truth = tmp_path / "truth.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "hexfault", "sim", "--tlog", str(tmp_path / "x.tlog"),
         "--truth", str(truth), "--speed", "0", "--duration", "2", "--fault", "3+9@1s"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    recs = [json.loads(line) for line in truth.read_text().splitlines()]
    assert {r["fault_mode"] for r in recs} == {"double"}
    assert {r["fault_joints"] for r in recs} == {"3+9"}
    assert [r["label"] for r in recs if r["t"] >= 1.0][0] == 3
    bad = subprocess.run(
        [sys.executable, "-m", "hexfault", "sim", "--tlog", str(tmp_path / "y.tlog"),
         "--fault", "3+9@1s", "--fault-mode", "weak", "--duration", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "double mode" in bad.stderr


def test_healthy_only_data_set_is_a_pool_of_healthy_walks(tmp_path: Path) -> None:
    out = tmp_path / "pool.csv"
    p = subprocess.run(
        [sys.executable, "-m", "hexfault", "simulate", "--out", str(out), "--runs-per-class",
         "3", "--duration", "5", "--sample-interval", "0.5", "--seed", "5", "--healthy-only",
         "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "3 runs (none 3)" in p.stdout, p.stdout
    ds = load_csv(out)
    assert set(ds.labels.tolist()) == {-1} and np.unique(ds.run).size == 3
    both = subprocess.run(
        [sys.executable, "-m", "hexfault", "simulate", "--out", str(tmp_path / "x.csv"),
         "--healthy-only", "--no-healthy"], capture_output=True, text=True, timeout=60)
    assert both.returncode == 2 and "not allowed with argument" in both.stderr
