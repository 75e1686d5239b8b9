"""The MuJoCo hexapod: model, gait, faults, and deterministic data sets."""

from __future__ import annotations

import math
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from hexfault.errors import ConfigError
from hexfault.features.extended import EXTENDED_COLUMNS
from hexfault.method.dataset import load_csv, write_csv
from hexfault.simulator.dataset import simulate_dataset
from hexfault.simulator.sim import MODEL_PATH, FaultSpec, HexapodSim, RunConfig, simulate_run


def test_model_loads_with_18_actuated_joints() -> None:
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    assert m.nu == 18
    # 18 hinges + the free joint of the body.
    assert m.njnt == 19
    hinge = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinge) == 18
    # Actuator j drives joint "j<j>": the label numbering.
    for j in range(18):
        jid = m.actuator_trnid[j, 0]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, jid) == f"j{j}"
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    assert m.body_mass[torso] == pytest.approx(1.0)


def _walk(cfg: RunConfig, seconds: float) -> tuple[HexapodSim, np.ndarray, np.ndarray]:
    sim = HexapodSim(cfg)
    pos, angles = [], []
    for _ in sim.ticks(seconds):
        pos.append(sim.data.qpos[0:7].copy())
        angles.append(sim.joint_angles())
    return sim, np.array(pos), np.array(angles)


def test_healthy_tripod_walks_forward_stably() -> None:
    heading = 0.7
    _, pos, angles = _walk(RunConfig(seed=3, heading_rad=heading), 10.0)
    # Every joint moves (a joint that holds still would hide its own fault).
    assert np.all(np.ptp(angles, axis=0) > 0.2)
    # The body never falls: stays well above the ground, upright.
    assert pos[:, 2].min() > 0.08
    x, y = pos[:, 4], pos[:, 5]
    up_z = 1 - 2 * (x * x + y * y)  # z component of the body's up axis
    assert up_z.min() > math.cos(math.radians(20))
    # It walks forward along its heading, at least half a metre in 10 s.
    d = pos[-1, :2] - pos[0, :2]
    along = d @ np.array([math.cos(heading), math.sin(heading)])
    assert along > 0.5
    assert abs(d @ np.array([-math.sin(heading), math.cos(heading)])) < 0.5 * along


def test_rough_terrain_carries_the_robot() -> None:
    # A regression test: a height field switched on after compiling never collides, and the
    # robot fell through the ground in every rough run.
    cfg = RunConfig(seed=4, terrain="rough", bump_height_m=0.03, heading_rad=1.0)
    sim, pos, _ = _walk(cfg, 8.0)
    assert sim.data.ncon >= 3  # feet on the height field
    ground = np.array([sim._ground_height(x, y) for x, y in pos[:, :2]])
    clearance = pos[:, 2] - ground
    assert clearance.min() > 0.07 and clearance.max() < 0.2
    assert np.hypot(*(pos[-1, :2] - pos[0, :2])) > 0.4
    # and the ground is not flat under it
    assert np.ptp(ground) > 0.005


@pytest.mark.parametrize("joint", [1, 9, 17])
def test_locked_joint_holds_its_angle_while_others_move(joint: int) -> None:
    onset = 2.0
    _, _, angles = _walk(RunConfig(seed=1, fault=FaultSpec(joint, onset, "locked")), 6.0)
    before = angles[: int(onset * 50)]
    after = angles[int(onset * 50) + 1 :]
    assert np.ptp(before[:, joint]) > 0.2  # it was moving
    assert np.ptp(after[:, joint]) < 0.005  # then held (rad)
    others = np.delete(np.ptp(after, axis=0), joint)
    assert others.min() > 0.2


def test_passive_joint_gets_zero_actuator_force() -> None:
    joint, onset = 7, 1.0
    sim = HexapodSim(RunConfig(seed=2, fault=FaultSpec(joint, onset, "passive")))
    forces, moving = [], []
    for tk in sim.ticks(4.0):
        if tk.t_ms > onset * 1000:
            forces.append(sim.data.actuator_force.copy())
            moving.append(sim.joint_angles()[joint])
    f = np.array(forces)
    assert np.all(f[:, joint] == 0.0)
    assert np.abs(np.delete(f, joint, axis=1)).max() > 0.05  # the others still push
    assert np.ptp(moving) > 0.05  # and it swings freely


def test_weak_joint_force_is_scaled() -> None:
    sim = HexapodSim(RunConfig(seed=2, fault=FaultSpec(4, 0.0, "weak", strength=0.2)))
    kp = 12.0
    list(sim.ticks(0.5))
    assert sim.model.actuator_gainprm[4, 0] == pytest.approx(0.2 * kp)
    assert sim.model.actuator_gainprm[3, 0] == pytest.approx(kp)


def test_labels_follow_onset() -> None:
    tel = simulate_run(RunConfig(seed=0, fault=FaultSpec(5, 1.5)), 3.0)
    assert np.all(tel.label[tel.t < 1.5] == -1)
    assert np.all(tel.label[tel.t >= 1.5] == 5)


def test_bad_config_is_a_clear_error() -> None:
    with pytest.raises(ConfigError):
        FaultSpec(18)
    with pytest.raises(ConfigError):
        FaultSpec(3, mode="broken")
    with pytest.raises(ConfigError):
        RunConfig(terrain="lava")
    with pytest.raises(ConfigError):
        RunConfig(telemetry_period_ms=3)


def test_same_seed_same_csv_byte_for_byte(tmp_path) -> None:
    kw = dict(preset="realistic", runs_per_class=1, duration_s=5.0, progress=False)
    a = write_csv(tmp_path / "a.csv", simulate_dataset(seed=11, jobs=2, **kw))
    b = write_csv(tmp_path / "b.csv", simulate_dataset(seed=11, jobs=1, **kw))
    c = write_csv(tmp_path / "c.csv", simulate_dataset(seed=12, jobs=1, **kw))
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    ds = load_csv(a)
    header = a.read_text().splitlines()[0].split(",")
    assert header[:16] == [
        "Label", "X", "Y", "Z", "slop(x)", "slop(x/z)", "slop(1/z)", "slop(1/x)", "slop(z/x)",
        "slop(z)", "run", "t", "fault_mode", "onset", "fault_joints", "fault_legs",
    ]  # fmt: skip
    assert header[16:] == list(EXTENDED_COLUMNS)
    assert set(np.unique(ds.labels)) <= set(range(-1, 18))
    assert len(np.unique(ds.run)) == 19


def test_simulate_command_writes_the_paper_format(tmp_path) -> None:
    out = tmp_path / "paper.csv"
    proc = subprocess.run(
        [
            sys.executable, "-m", "hexfault.simulator", "simulate", "--preset", "paper",
            "--duration", "4", "--out", str(out), "--no-progress", "--seed", "3",
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    ds = load_csv(out)
    # paper preset: the fault is there from the start, so every faulty run is labelled so.
    for run in np.unique(ds.run):
        labels = np.unique(ds.labels[ds.run == run])
        assert labels.size == 1
    assert sorted(np.unique(ds.labels)) == list(range(-1, 18))
    assert np.all(np.diff(ds.t[ds.run == ds.run[0]]) == 1.0)
    # bad flags are refused with exit code 2 and a message
    bad = subprocess.run(
        [sys.executable, "-m", "hexfault.simulator", "simulate", "--out", str(out),
         "--duration", "-3"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2
    assert "must be > 0" in bad.stderr
