"""Per-run variation of the simulated data sets, drawn from a seed.

``paper`` reproduces the paper's set-up: the fault is present from the start, the robot walks
straight ahead from the same start point with the nominal gait on flat ground, and the sensors
are nearly perfect (1 mm, 0.1 deg). ``realistic`` is the harder set with per-run variation,
at or beyond every required minimum:

============================ ====================================================
gait frequency               nominal (1 Hz) x U(0.8, 1.2)
stride                       nominal (0.38 rad) x U(0.8, 1.2)
initial heading              U(0, 360 deg)
start point                  U(-2, 2) m each axis (rough: shifted back so the walk
                             stays on the 24 m height field)
terrain                      rough (smooth bumps, 2-3 cm peak to peak) in 35% of the runs,
                             else flat
friction                     1.0 x U(0.7, 1.3)
payload                      U(0, 0.3) x body mass (1 kg)
gait phase at start          U(0, 1) cycles
position noise               sigma 5 mm (each NED axis, every 50 Hz sample)
attitude noise               sigma 0.5 deg (roll, pitch, yaw)
velocity / rate noise        sigma 0.01 m/s, 0.01 rad/s
fault onset                  U(0.2, 0.6) x run duration (mid-walk)
============================ ====================================================

Fault modes: with several ``fault_modes``, each ``realistic`` run draws its mode uniformly
(the draw after the onset's, as it always was, so data sets made before the ``double`` and
``short-tibia`` modes existed are unchanged); a ``paper`` run (nothing random) takes
``fault_modes[(label + 1 + index) % len(fault_modes)]``. A ``double`` run locks the class's
joint and a second joint drawn uniformly from the other 17 (the run's last draw); a
``short-tibia`` run shortens the tibia of the class's leg (its fault joint, and ``Label``, is
that leg's tibia joint).

Every axis varies at least as much as the required minimum (none is narrower), plus a random
start point and start phase. Turning rate and body height stay nominal.

Every run's parameters come from ``SeedSequence([seed, label + 1, run_index])``, so a run does
not depend on how many runs or jobs there are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hexfault.errors import ConfigError
from hexfault.simulator.gait import GaitParams
from hexfault.simulator.sim import (
    DOUBLE,
    FAULT_MODES,
    SHORT_TIBIA,
    TIBIA_SEGMENT,
    FaultSpec,
    NoiseParams,
    RunConfig,
)
from hexfault.vocab import N_JOINTS

PRESETS: tuple[str, ...] = ("paper", "realistic")
NOMINAL = GaitParams()
DEFAULT_RUNS_PER_CLASS = {"paper": 1, "realistic": 10}


@dataclass(frozen=True)
class RunSpec:
    """Which run to simulate: class label, index within the class, and its config."""

    run_id: int
    label: int
    index: int
    config: RunConfig
    duration_s: float


def run_config(
    preset: str,
    label: int,
    index: int,
    seed: int,
    duration_s: float,
    fault_modes: tuple[str, ...] = ("locked",),
    onset_s: float | None = None,
) -> RunConfig:
    """The config of run ``index`` of class ``label`` (-1 healthy, 0..17) under ``preset``.

    ``onset_s`` overrides the preset's onset (s); the fault mode is one of ``fault_modes``
    (module docstring).
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if not fault_modes:
        raise ConfigError("need at least one fault mode")
    for mode in fault_modes:
        if mode not in FAULT_MODES:
            raise ConfigError(f"unknown fault mode {mode!r}; choose from {', '.join(FAULT_MODES)}")
    ss = np.random.SeedSequence([int(seed), label + 1, int(index)])
    run_seed = int(ss.generate_state(1)[0])
    rng = np.random.default_rng(ss)
    if preset == "paper":
        mode = fault_modes[(label + 1 + int(index)) % len(fault_modes)]
        return RunConfig(
            seed=run_seed,
            noise=NoiseParams(
                position_m=0.001,
                velocity_mps=0.005,
                attitude_rad=math.radians(0.1),
                rate_radps=0.005,
            ),
            fault=_fault(label, 0.0 if onset_s is None else onset_s, mode, rng),
        )
    # Draw order is part of the data set's definition: changing it changes every run.
    gait = replace(
        NOMINAL,
        frequency_hz=NOMINAL.frequency_hz * rng.uniform(0.8, 1.2),
        stride_rad=NOMINAL.stride_rad * rng.uniform(0.8, 1.2),
    )
    heading = rng.uniform(0.0, 2 * math.pi)
    rough = rng.random() < 0.35
    start = rng.uniform(-2.0, 2.0, size=2)
    if rough:
        # Start behind the centre so the walk crosses the 24 m height field (at most ~0.25 m/s).
        back = min(0.125 * duration_s, 9.0)
        start = start / 2 - back * np.array([math.cos(heading), math.sin(heading)])
    noise = NoiseParams(
        position_m=0.005,
        velocity_mps=0.01,
        attitude_rad=math.radians(0.5),
        rate_radps=0.01,
    )
    friction = rng.uniform(0.7, 1.3)
    payload = rng.uniform(0.0, 0.3) * 1.0
    bump = rng.uniform(0.02, 0.03)
    phase0 = rng.random()
    onset = rng.uniform(0.2, 0.6) * duration_s if onset_s is None else onset_s
    mode = fault_modes[int(rng.integers(len(fault_modes)))]
    fault = _fault(label, float(onset), mode, rng)
    return RunConfig(
        seed=run_seed,
        gait=gait,
        gait_phase0=float(phase0),
        heading_rad=float(heading),
        start_xy=(float(start[0]), float(start[1])),
        terrain="rough" if rough else "flat",
        bump_height_m=float(bump),
        friction=float(friction),
        payload_kg=float(payload),
        noise=noise,
        fault=fault,
    )


def _fault(label: int, onset_s: float, mode: str, rng: np.random.Generator) -> FaultSpec | None:
    """The fault of a run of class ``label`` in ``mode`` (None for a healthy run).

    Only a ``double`` run draws from ``rng`` (after every other draw of the run, so the walk
    is the same whatever the mode).
    """
    if label < 0:
        return None
    if mode == DOUBLE:
        second = int(rng.integers(N_JOINTS - 1))
        second += second >= label  # uniform over the other 17 joints
        return FaultSpec(label, onset_s, mode, second_joint=second)
    if mode == SHORT_TIBIA:
        return FaultSpec(3 * (label // 3) + TIBIA_SEGMENT, onset_s, mode)
    return FaultSpec(label, onset_s, mode)


def run_specs(
    preset: str,
    runs_per_class: int,
    duration_s: float,
    seed: int,
    fault_modes: tuple[str, ...] = ("locked",),
    labels: tuple[int, ...] = tuple(range(-1, 18)),
) -> list[RunSpec]:
    """All runs of a data set, ordered by class (-1 first) then index.

    Run ids: ``(label + 1) * runs_per_class + index``.
    """
    if runs_per_class < 1:
        raise ConfigError(f"runs per class must be >= 1, got {runs_per_class}")
    specs = []
    for label in labels:
        for index in range(runs_per_class):
            cfg = run_config(preset, label, index, seed, duration_s, fault_modes)
            specs.append(
                RunSpec((label + 1) * runs_per_class + index, label, index, cfg, duration_s)
            )
    return specs
