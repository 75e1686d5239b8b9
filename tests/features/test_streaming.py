"""The streaming featurizer equals the offline one; extended features are invariant."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hexfault.errors import ConfigError
from hexfault.features.extended import (
    BLOCK_FIELDS,
    EXTENDED_COLUMNS,
    extended_features,
    window_start,
)
from hexfault.features.streaming import StreamingFeaturizer, offline_rows
from hexfault.simulator.dataset import telemetry_block
from hexfault.simulator.presets import run_config
from hexfault.simulator.sim import simulate_run
from hexfault.telemetry import TelemetrySample


@pytest.fixture(scope="module")
def block() -> np.ndarray:
    cfg = run_config("realistic", 4, 0, seed=5, duration_s=12.0)
    return telemetry_block(simulate_run(cfg, 12.0))


def _samples(block: np.ndarray, robot: str = "r1") -> list[TelemetrySample]:
    return [
        TelemetrySample(robot, *row[:1], k, *row[1:])  # type: ignore[misc]
        for k, row in enumerate(block.tolist())
    ]


@pytest.mark.parametrize("feature_set", ["paper", "paper+physics", "extended"])
@pytest.mark.parametrize("interval", [1.0, 0.5])
def test_online_equals_offline(block, feature_set: str, interval: float) -> None:
    rows, t = offline_rows(block, feature_set, interval, t0=0.0)
    assert rows.shape[0] >= 8
    f = StreamingFeaturizer(feature_set, interval)
    online: dict[float, np.ndarray] = {}
    calls = 0
    for s in _samples(block):
        f.push(s)
        if s.seq % 5 == 0:  # the live service asks at 10 Hz while samples come at 50 Hz
            calls += 1
            fv = f.features_now()
            if fv is not None:
                online[fv.t] = fv.values
                assert fv.columns == tuple(f.columns)
                assert fv.seq == s.seq
    assert calls > 0
    for row, tk in zip(rows, t, strict=True):
        assert tk in online, f"no online vector at t={tk}"
        # identical, not merely close
        assert np.array_equal(online[tk], row)


def test_offline_rows_from_samples_equal_block(block) -> None:
    a, ta = offline_rows(block, "extended", 1.0)
    b, tb = offline_rows(_samples(block), "extended", 1.0)
    assert np.array_equal(a, b) and np.array_equal(ta, tb)
    assert a.shape[1] == len(EXTENDED_COLUMNS)


def _transform(block: np.ndarray, yaw_offset: float, dn: float, de: float) -> np.ndarray:
    """The same walk started elsewhere and facing another way (NED, yaw clockwise)."""
    out = block.copy()
    f = {n: i for i, n in enumerate(BLOCK_FIELDS)}
    c, s = math.cos(yaw_offset), math.sin(yaw_offset)
    x, y = block[:, f["x"]], block[:, f["y"]]
    out[:, f["x"]] = c * x - s * y + dn
    out[:, f["y"]] = s * x + c * y + de
    vx, vy = block[:, f["vx"]], block[:, f["vy"]]
    out[:, f["vx"]] = c * vx - s * vy
    out[:, f["vy"]] = s * vx + c * vy
    out[:, f["yaw"]] = np.mod(block[:, f["yaw"]] + yaw_offset + math.pi, 2 * math.pi) - math.pi
    return out


def test_extended_is_invariant_to_start_and_heading(block) -> None:
    moved = _transform(block, 2.1, 37.0, -12.0)
    a, _ = offline_rows(block, "extended", 1.0)
    b, _ = offline_rows(moved, "extended", 1.0)
    np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    # while the paper's features are not
    pa, _ = offline_rows(block, "paper", 1.0)
    pb, _ = offline_rows(moved, "paper", 1.0)
    assert not np.allclose(pa, pb)


def test_window_is_whole_cycles() -> None:
    phase = np.mod(np.arange(0, 400) * 0.0173, 1.0)
    start = window_start(phase, 2)
    assert start is not None
    advance = (len(phase) - 1 - start) * 0.0173
    assert advance >= 2 and advance - 0.0173 < 2
    assert window_start(phase[:100], 2) is None  # 1.7 cycles only
    with_nan = phase.copy()
    with_nan[-20] = np.nan
    assert window_start(with_nan, 2) is None


def test_extended_needs_gait_phase(block) -> None:
    f = {n: i for i, n in enumerate(BLOCK_FIELDS)}
    nophase = block.copy()
    nophase[:, f["gait_phase"]] = np.nan
    assert extended_features(nophase) is None
    fz = StreamingFeaturizer("extended", 1.0)
    for s in _samples(nophase):
        fz.push(s)
    assert fz.features_now() is None
    # the paper set does not need it
    fp = StreamingFeaturizer("paper", 1.0)
    for s in _samples(nophase):
        fp.push(s)
    assert fp.features_now() is not None


def test_bad_samples_are_dropped_and_counted(block) -> None:
    samples = _samples(block[:300])
    f = StreamingFeaturizer("paper", 1.0)
    for s in samples[:200]:
        f.push(s)
    good = f.features_now()
    assert good is not None
    f.push(replace(samples[200], x=float("nan")))
    f.push(replace(samples[200], roll=float("inf")))
    f.push(samples[150])  # older than the newest
    assert f.counters["dropped_bad"] == 2
    assert f.counters["dropped_order"] == 1
    again = f.features_now()
    assert again is not None and again.seq == good.seq and np.array_equal(again.values, good.values)
    # a gap clears the history: nothing computable until a whole interval has passed again
    f.push(replace(samples[299], t=samples[199].t + 5.0))
    assert f.counters["gaps"] == 1
    assert f.features_now() is None


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError):
        StreamingFeaturizer("pixels", 1.0)
    with pytest.raises(ConfigError):
        StreamingFeaturizer("paper", 0.0)
    with pytest.raises(ConfigError):
        offline_rows(np.zeros((5, 3)), "paper", 1.0)


def _reference_window_features(w: np.ndarray) -> np.ndarray:
    """The extended features one signal and one statistic at a time (the original code)."""
    f = {name: i for i, name in enumerate(BLOCK_FIELDS)}
    t, yaw = w[:, f["t"]], w[:, f["yaw"]]
    cy, sy = np.cos(yaw), np.sin(yaw)
    vn, ve = w[:, f["vx"]], w[:, f["vy"]]
    signals = [w[:, f["roll"]], w[:, f["pitch"]], -w[:, f["z"]], cy * vn + sy * ve,
               -sy * vn + cy * ve, w[:, f["vz"]], w[:, f["rollspeed"]], w[:, f["pitchspeed"]],
               w[:, f["yawspeed"]]]
    ang = 2.0 * np.pi * w[:, f["gait_phase"]]
    out: list[float] = []
    for s in signals:
        mean = float(np.mean(s))
        out += [mean, float(np.std(s))]
        for k in range(1, 5):
            out += [2.0 * float(np.mean((s - mean) * np.cos(k * ang))),
                    2.0 * float(np.mean((s - mean) * np.sin(k * ang)))]
    span = float(t[-1] - t[0])
    dn = float(w[-1, f["x"]] - w[0, f["x"]])
    de = float(w[-1, f["y"]] - w[0, f["y"]])
    hm = float(np.arctan2(np.mean(sy), np.mean(cy)))
    fwd = (np.cos(hm) * dn + np.sin(hm) * de) / span
    right = (-np.sin(hm) * dn + np.cos(hm) * de) / span
    yu = np.unwrap(yaw)
    dph = np.diff(w[:, f["gait_phase"]])
    dph = dph - np.floor(dph + 0.5)
    out += [float(yu[-1] - yu[0]) / span, fwd, right, float(np.arctan2(right, fwd)),
            float(np.sum(dph)) / span]
    return np.asarray(out)


@pytest.mark.parametrize("cross_pi", [False, True])
def test_vectorised_features_equal_the_per_signal_reference_bit_for_bit(
    block, cross_pi: bool
) -> None:
    # The fast all-signals-at-once code must not change a single bit of any training row.
    yaw0 = block[:, BLOCK_FIELDS.index("yaw")]
    # cross_pi: turn the walk so that its median heading is +-pi, where yaw wraps.
    b = _transform(block, math.pi - float(np.median(yaw0)) if cross_pi else 0.0, 0.0, 0.0)
    phase = b[:, BLOCK_FIELDS.index("gait_phase")]
    checked = wrapped = 0
    for end in range(60, b.shape[0], 7):
        lo = max(0, end - 250)
        start = window_start(phase[lo : end + 1], 2)
        if start is None:
            continue
        w = b[lo + start + 1 : end + 1]
        got = extended_features(b[lo : end + 1], 2)
        want = _reference_window_features(w)
        assert got is not None and got.shape == want.shape == (len(EXTENDED_COLUMNS),)
        assert np.array_equal(got, want), np.max(np.abs(got - want))
        yaw = w[:, BLOCK_FIELDS.index("yaw")]
        wrapped += bool(np.any(np.abs(np.diff(yaw)) >= np.pi))
        checked += 1
    assert checked > 50
    if cross_pi:
        assert wrapped > 0  # the unwrap branch was exercised


def test_compiled_sums_equal_numpy_pairwise_summation_bit_for_bit() -> None:
    nb = pytest.importorskip("hexfault.features._extended_kernel")
    rng = np.random.default_rng(3)
    sizes = list(range(1, 300)) + [511, 512, 513, 1000, 1024, 1031, 4099, nb.MAX_SAMPLES]
    for n in sizes:
        a = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, size=n)
        assert nb._sum(a) == np.add.reduce(a), n


@pytest.mark.parametrize("m", [1, 2, 7, 90, 129, 300, 1500])
def test_compiled_window_equals_numpy_window_bit_for_bit(block, m: int) -> None:
    from hexfault.features import extended

    if extended._nb is None:
        pytest.skip("numba not installed")
    # Windows longer than 128 samples go through the split sums (a slow gait or fast telemetry).
    w = np.ascontiguousarray(np.tile(block, (m // block.shape[0] + 1, 1))[:m])
    w[:, 0] = np.arange(m) * 0.02
    got = extended._features_of_window(w, 2)
    want = extended._features_of_window_numpy(w, 2)
    assert np.array_equal(got, want, equal_nan=True)


def test_compiled_window_start_equals_numpy_reference() -> None:
    """The compiled window start walks back only as far as needed; numpy takes every step.

    Same index (or None) on real gait phases of every class, on strided column views as the
    live featurizer passes them, and on phases with NaN, infinities and jumps.
    """
    from hexfault.features import extended

    if extended._nb is None:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(0)
    cases: list[np.ndarray] = []
    for _ in range(200):
        n = int(rng.integers(0, 400))
        ph = np.cumsum(rng.uniform(0.0, 0.05, n)) % 1.0
        if n and rng.random() < 0.3:
            ph[rng.integers(0, n)] = rng.choice([np.nan, np.inf, -np.inf])
        if n and rng.random() < 0.2:
            ph[rng.integers(0, n):] += rng.uniform(-3, 3)  # a jump
        cases.append(ph)
    block = np.zeros((500, len(extended.BLOCK_FIELDS)))
    block[:, extended._F["gait_phase"]] = (np.arange(500) * 0.013) % 1.0
    cases += [block[:k, extended._F["gait_phase"]] for k in (0, 1, 2, 100, 200, 500)]
    found = 0
    for ph in cases:
        for cycles in (1, 2, 3):
            got = extended.window_start(ph, cycles)
            with np.errstate(invalid="ignore"):
                want = extended._window_start_numpy(ph, cycles)
            assert got == want, (ph, cycles)
            found += got is not None
    assert found > 100  # most cases do hold a window: the test compares real indices
