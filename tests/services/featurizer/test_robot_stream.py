"""The featurizer without the network: per-robot emission in source time, bad samples,
restarts, and per-robot counters.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexfault.featurizer.main import JUMP_CONFIRM, RobotStream
from hexfault.runtime.service import ServiceRuntime
from hexfault.telemetry import TelemetrySample


def _walk(n: int, dt: float = 0.02, t0: float = 0.0, robot: str = "r1") -> list[TelemetrySample]:
    out = []
    for i in range(n):
        t = t0 + i * dt
        out.append(TelemetrySample(robot, t, i, 0.1 * t, 0.03 * math.sin(t), -0.12, 0.1, 0.0,
                                   0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, (t % 1.0)))
    return out


def test_robot_stream_emits_at_rate_in_source_time():
    rs = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    out = [rs.push(s, 1) for s in _walk(251)]
    feats = [f for f, ok in out if f is not None]
    assert all(ok for _, ok in out)
    # 5 s of 50 Hz telemetry: a vector every 0.1 s once 0.1 s of history exists.
    assert len(feats) == 50
    ts = np.array([f.t for f in feats])
    assert np.allclose(np.diff(ts), 0.1, atol=1e-6) and ts[0] == pytest.approx(0.1)
    assert all(len(f.values) == 9 and f.feature_set == "paper" for f in feats)
    # Same samples, same vectors (deterministic).
    rs2 = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    again = [f for f, _ in (rs2.push(s, 1) for s in _walk(251)) if f is not None]
    assert [f.values for f in again] == [f.values for f in feats]


def test_robot_stream_rejects_bad_samples_and_restarts():
    rs = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    walk = _walk(20)
    for s in walk:
        rs.push(s, 1)
    nan = TelemetrySample("r1", 1.0, 99, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert rs.push(nan, 1) == (None, False)
    assert rs.push(walk[-1], 1) == (None, False)  # not newer
    # A new run from t=0 (time went back more than a second) starts over once JUMP_CONFIRM
    # samples agree on it, and none of them is dropped.
    for s in _walk(20, t0=5.0):
        rs.push(s, 1)
    new_run = _walk(JUMP_CONFIRM)
    for s in new_run[:-1]:
        assert rs.push(s, 1) == (None, True) and rs.restarts == 0  # held, not believed yet
    f, ok = rs.push(new_run[-1], 1)
    assert ok and f is None and rs.restarts == 1 and rs.rejected_jumps == 0


def test_a_single_bad_timestamp_does_not_restart_the_history():
    """Spoofed or corrupt timestamps far ahead or behind cost only their own samples."""
    rs = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    walk = _walk(200)
    feats = []
    for i, s in enumerate(walk):
        f, _ = rs.push(s, 1)
        feats += [f] if f is not None else []
        if i % 20 == 10:  # a far-future sample, then one from long ago
            rs.push(TelemetrySample("r1", s.t + 1e5, 0, *[0.0] * 13), 1)
        if i % 20 == 15:
            rs.push(TelemetrySample("r1", s.t - 100.0, 0, *[0.0] * 13), 1)
    assert rs.restarts == 0 and rs.rejected_jumps == 20
    clean = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    want = [f for f, _ in (clean.push(s, 1) for s in walk) if f is not None]
    assert [f.values for f in feats] == [f.values for f in want]  # same vectors as unspoofed


def test_a_featurizer_for_several_robots_counts_each_robot():
    """The featurizer's per-robot counters, on a real (peer, listen-only) Zenoh session."""
    from support import free_port

    from hexfault.featurizer.config import FeaturizerConfig
    from hexfault.featurizer.main import Featurizer
    from hexfault.runtime import zconf

    cfg = FeaturizerConfig(feature_set="paper", sample_interval_s=0.1, rate_hz=10.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zconf.open_session(zconf.make_config(mode="peer", listen=[ep])) as session:
        rt = ServiceRuntime("featurizer", "t", session, start=False)
        fz = Featurizer(cfg, session, rt)
        for s in _walk(51):
            fz.on_sample(s, 1, "test")
        for s in _walk(26, robot="r2"):
            fz.on_sample(s, 1, "test")
        c = dict(rt.counters)
        rt.close()
    assert (c["received:r1"], c["received:r2"]) == (51, 26)
    assert c["published:r1"] == 10 and c["published:r2"] == 5
    assert c["published"] == c["published:r1"] + c["published:r2"]
