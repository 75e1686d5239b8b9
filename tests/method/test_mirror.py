"""Left-right mirror augmentation (hexfault.method.mirror): the map, checked against the real
featurizer and real MuJoCo physics, and the trainer's --mirror."""

from __future__ import annotations

import dataclasses
import json
import subprocess

import numpy as np
import pytest
from support import extended_dataset, extended_table, train_cli

from hexfault.errors import ConfigError
from hexfault.features.extended import EXTENDED_COLUMNS
from hexfault.features.streaming import offline_rows
from hexfault.method.mirror import (
    mirror_joint,
    mirror_labels,
    mirror_rows,
    mirror_signs,
    mirror_telemetry,
)
from hexfault.simulator.dataset import DEFAULT_WINDOW_S, telemetry_block
from hexfault.simulator.presets import run_config
from hexfault.simulator.sim import NoiseParams, simulate_run


def test_joint_map_is_the_mirrored_leg_same_segment() -> None:
    # L1 coxa <-> R1 coxa, L2 femur <-> R2 femur, L3 tibia <-> R3 tibia.
    assert [mirror_joint(j) for j in (0, 4, 8, 9, 13, 17)] == [9, 13, 17, 0, 4, 8]
    assert sorted(mirror_joint(j) for j in range(18)) == list(range(18))
    assert all(mirror_joint(mirror_joint(j)) == j for j in range(18))
    y = np.array([-1, 0, 5, 13, -1])
    assert mirror_labels(y).tolist() == [-1, 9, 14, 4, -1]
    with pytest.raises(ConfigError, match="labels must be -1..17"):
        mirror_labels(np.array([3, 18]))
    with pytest.raises(ConfigError, match="joint must be 0..17"):
        mirror_joint(-1)


def test_signs_by_column() -> None:
    s = dict(zip(EXTENDED_COLUMNS, mirror_signs(EXTENDED_COLUMNS), strict=True))
    assert (s["roll_mean"], s["roll_std"], s["roll_h1c"], s["roll_h2s"]) == (-1, 1, 1, -1)
    assert (s["pitch_mean"], s["pitch_h1s"], s["pitch_h2c"], s["pitch_h3c"]) == (1, -1, 1, -1)
    assert (s["yaw_rate"], s["crab_angle"], s["ground_speed_fwd"], s["gait_freq"]) == (-1, -1,
                                                                                     1, 1)
    with pytest.raises(ConfigError, match="not an extended feature column"):
        mirror_signs(["X"])
    with pytest.raises(ConfigError, match="unknown statistic"):
        mirror_signs(["roll_median"])


def test_sign_map_equals_the_featurizer_on_mirrored_telemetry() -> None:
    """The per-column signs are what the featurizer gives for the mirrored telemetry of a real
    simulated walk (rough ground, noise on, a fault mid-walk)."""
    cfg = run_config("realistic", 4, 0, seed=3, duration_s=8.0, onset_s=4.0)
    block = telemetry_block(simulate_run(dataclasses.replace(cfg, terrain="rough"), 8.0))
    rows, t = offline_rows(block, "extended", 0.5, t0=0.0, window_s=DEFAULT_WINDOW_S)
    mrows, mt = offline_rows(mirror_telemetry(block), "extended", 0.5, t0=0.0,
                             window_s=DEFAULT_WINDOW_S)
    assert len(t) >= 10 and np.array_equal(t, mt)
    xm, _ = mirror_rows(rows, np.full(len(t), 4), EXTENDED_COLUMNS)
    scale = np.abs(rows).max(axis=0) + 1e-12
    assert np.max(np.abs(xm - mrows) / scale) < 1e-9
    # Without the signs the rows are not those of the mirrored walk: the test can fail.
    assert np.max(np.abs(rows - mrows) / scale) > 0.1


@pytest.mark.parametrize("joint", [0, 4, 17])  # L1 coxa, L2 femur, R3 tibia: front, middle, rear
def test_mujoco_walk_mirrored_is_the_mirrored_joints_walk(joint: int) -> None:
    """The premise, in MuJoCo: flat ground, no noise; the run mirrored in the north axis
    (heading, start point, gait phase + 0.5 cycles, the fault on the mirrored joint) gives the
    mirror image of the original telemetry."""
    cfg = dataclasses.replace(run_config("realistic", joint, 1, seed=0, duration_s=8.0,
                                         onset_s=3.0),
                              terrain="flat", noise=NoiseParams(0.0, 0.0, 0.0, 0.0))
    assert cfg.fault is not None

    def mirrored(joint: int):  # noqa: ANN202 (a RunConfig)
        return dataclasses.replace(
            cfg, heading_rad=-cfg.heading_rad, start_xy=(cfg.start_xy[0], -cfg.start_xy[1]),
            gait_phase0=(cfg.gait_phase0 + 0.5) % 1.0,
            fault=dataclasses.replace(cfg.fault, joint=joint))

    a = mirror_telemetry(telemetry_block(simulate_run(cfg, 8.0)))
    b = telemetry_block(simulate_run(mirrored(mirror_joint(joint)), 8.0))
    assert a.shape == b.shape and a.shape[0] >= 350
    assert np.max(np.abs(a - b)) < 1e-5  # float32 telemetry
    # A wrong joint map gives another walk after onset: front and rear swapped (leg k <-> leg
    # 5 - k), or for a middle leg, where that swap is the mirror, the joint not mirrored.
    leg, segment = divmod(joint, 3)
    wrong = 3 * (5 - leg) + segment
    c = telemetry_block(simulate_run(mirrored(joint if wrong == mirror_joint(joint) else wrong),
                                     8.0))
    after = a[:, 0] > 5.0
    assert np.max(np.abs(a[after] - c[after])) > 1e-3


def _one_joint_dataset():  # noqa: ANN202 (a Dataset)
    """Healthy runs and joint-4 runs only; joint 4 raises every column the mirror negates."""
    rng = np.random.default_rng(0)
    t = np.arange(20) * 0.5
    odd = mirror_signs(EXTENDED_COLUMNS) < 0
    runs = []
    for label in [-1] * 4 + [4] * 4:
        x = rng.normal(0.0, 0.1, (len(t), len(EXTENDED_COLUMNS)))
        x[:, odd] += 3.0 * (label == 4)
        runs.append((x, np.full(len(t), label)))
    return extended_dataset(runs, t)


def test_train_bundle_mirror(tmp_path) -> None:  # noqa: ANN001
    from hexfault.cli.method import train_bundle
    from hexfault.inference.bundle import load_bundle

    ds = _one_joint_dataset()
    plain = train_bundle(ds, tmp_path / "plain", feature_set="extended", n_estimators=5)
    res = train_bundle(ds, tmp_path / "m", feature_set="extended", n_estimators=5, mirror=True)
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert plain["mirror"] is None
    assert manifest["extra"]["mirror"] == res["mirror"] == {"rows_added": len(ds)}
    assert res["n_rows"] == len(ds)  # the metrics are on the data set's own rows
    # Only the mirrored model knows joint 13 (R2 femur), from joint 4's (L2 femur) walks.
    assert 13 not in load_bundle(tmp_path / "plain").classes.tolist()
    bundle = load_bundle(tmp_path / "m")
    assert 13 in bundle.classes.tolist()
    row = -3.0 * (mirror_signs(EXTENDED_COLUMNS) < 0)[None, :]  # joint 4's signature, mirrored
    assert bundle.predict(row)[0][0] == 13
    with pytest.raises(ConfigError, match="--mirror needs the extended features"):
        train_bundle(ds, tmp_path / "p", feature_set="paper", n_estimators=3, mirror=True)
    with pytest.raises(ConfigError, match="need 3 labels"):
        mirror_rows(np.zeros((3, len(EXTENDED_COLUMNS))), np.zeros(2), EXTENDED_COLUMNS)


def test_train_bundle_mirror_trains_the_linear_evidence_too(tmp_path) -> None:  # noqa: ANN001
    """With every class present the bundle has its fault-state model; its linear evidence is
    fitted on the rows plus their mirror images, the novelty on the rows alone."""
    from hexfault.cli.method import train_bundle
    from hexfault.diagnosis import TrackerParams, fit_diagnosis
    from hexfault.diagnosis.model import DiagnosisModel
    from hexfault.method.dataset import feature_matrix

    ds = extended_table()
    maps = {}
    for name, mirror in (("plain", False), ("m", True)):
        train_bundle(ds, tmp_path / name, feature_set="extended", n_estimators=3,
                     linear_share=0.5, mirror=mirror)
        manifest = json.loads((tmp_path / name / "manifest.json").read_text())
        maps[name] = DiagnosisModel.from_dict(manifest["extra"]["diagnosis"])
    x = feature_matrix(ds, "extended")
    want = fit_diagnosis(x, ds.labels, ds.run, list(EXTENDED_COLUMNS),
                         params=TrackerParams().to_dict(), seed=0, linear_share=0.5, t=ds.t,
                         linear_extra=mirror_rows(x, ds.labels, EXTENDED_COLUMNS))
    np.testing.assert_allclose(maps["m"].linear_coef, want.linear_coef, atol=1e-9)
    assert not np.allclose(maps["m"].linear_coef, maps["plain"].linear_coef, atol=1e-3)
    np.testing.assert_array_equal(maps["m"].novelty_batch(x), maps["plain"].novelty_batch(x))


def test_train_cli_mirror(tmp_path) -> None:  # noqa: ANN001
    from hexfault.method.dataset import write_csv

    data = write_csv(tmp_path / "runs.csv", _one_joint_dataset())

    def train(*flags: str) -> subprocess.CompletedProcess[str]:
        return train_cli(data, tmp_path / "m", *flags)

    ok = train("--features", "extended", "--mirror")
    assert ok.returncode == 0, ok.stderr
    assert "left-right mirror: 160 rows added" in ok.stdout
    refused = train("--mirror")  # the paper's features
    assert refused.returncode == 2
    assert "--mirror needs the extended features" in refused.stderr
