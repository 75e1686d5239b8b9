"""The MuJoCo hexapod: model, gait, faults, and deterministic data sets."""

from __future__ import annotations

import dataclasses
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
from hexfault.simulator.sim import (
    ENDLESS_PERIOD_CELLS,
    MODEL_PATH,
    FaultSpec,
    HexapodSim,
    NoiseParams,
    RunConfig,
    _terrain,
    simulate_run,
)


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


def test_endless_terrain_repeats_every_period() -> None:
    p = ENDLESS_PERIOD_CELLS
    f = _terrain(np.random.default_rng(3), 401, 401, p)
    assert np.array_equal(f[:, : 401 - p], f[:, p:]) and np.array_equal(f[: 401 - p], f[p:])
    assert f.min() == 0.0 and f.max() == 1.0 and np.ptp(f[:p, :p]) == 1.0
    fixed = _terrain(np.random.default_rng(3), 401, 401)  # the data sets' field: no repeats
    assert not np.allclose(fixed[:, : 401 - p], fixed[:, p:], atol=0.05)
    with pytest.raises(ConfigError, match="multiple of 8"):
        _terrain(np.random.default_rng(3), 401, 401, 100)
    with pytest.raises(ConfigError, match="rough terrain only"):
        RunConfig(endless=True)


def _body_path(cfg: RunConfig, seconds: float, shift_m: float | None = None,
               follow: bool = True) -> tuple[HexapodSim, np.ndarray]:
    """Body positions (m) of a walk; ``shift_m`` replaces the endless field's move, and
    ``follow=False`` never moves it."""
    sim = HexapodSim(cfg)
    if not follow:
        sim._period_m = None
    elif shift_m is not None:
        sim._period_m = (shift_m, shift_m)
    return sim, np.array([t.qpos7[:3] for t in sim.ticks(seconds)])


def test_endless_terrain_moves_without_the_robot_feeling_it() -> None:
    # Starting 5 m north of the field's centre, heading north, the body passes 6 m (half a
    # period) within the walk, and the field moves a period north under it. The ground near
    # the robot is the same, so the walk is the one on the unmoved field (to float rounding).
    cfg = RunConfig(seed=5, terrain="rough", endless=True, start_xy=(5.0, 0.0),
                    noise=NoiseParams(0.0, 0.0, 0.0, 0.0))
    sim, moved = _body_path(cfg, 12.0)
    assert sim.terrain_shifts == 1 and moved[-1, 0] > 6.5
    assert sim.model.geom_pos[sim._rough, 0] == pytest.approx(12.0)
    _, still = _body_path(cfg, 12.0, follow=False)
    assert np.abs(moved - still).max() < 1e-8
    # A move by one cell more than the period puts other bumps under the feet: it can fail.
    _, wrong = _body_path(cfg, 12.0, shift_m=12.06)
    assert np.abs(wrong - still).max() > 1e-3


def test_endless_terrain_keeps_a_long_walk_on_rough_ground() -> None:
    # 1.5 m from the fixed field's edge, heading out: on the data sets' field the robot
    # walks off it and falls; on the endless one it walks on, over bumps, past the edge.
    cfg = RunConfig(seed=5, terrain="rough", start_xy=(10.5, 0.0))
    _, fixed = _body_path(cfg, 30.0)
    assert fixed[:, 2].min() < -0.1  # fell off the world
    sim, path = _body_path(dataclasses.replace(cfg, endless=True), 30.0)
    assert path[-1, 0] > 13.0 and sim.terrain_shifts >= 1
    ground = np.array([sim._ground_height(x, y) for x, y in path[-500:, :2]])
    clearance = path[-500:, 2] - ground
    assert clearance.min() > 0.07 and clearance.max() < 0.2
    assert np.ptp(ground) > 0.005  # still bumps under it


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
