"""Live simulation: the hexapod walks in real time (or faster) and emits telemetry samples.

:func:`run_live` is the Python API (``hexfault up`` calls it); ``hexfault sim`` wraps it with a
MAVLink sender. Telemetry goes to ``sink``; ground truth goes only to ``truth_sink``, a
separate channel, as :class:`TruthRecord`\\ s: one at start, one at every state change (the
fault's onset) and one per second of telemetry time. ``hexfault sim --truth PATH.jsonl`` writes
them as JSON lines (:class:`JsonlTruthWriter`); the launcher can publish them on Zenoh with any
callable of the same signature.

The telemetry is the same as :func:`hexfault.simulator.sim.simulate_run` gives for the same
:class:`RunConfig` (same noise stream, tick by tick), so a live run can be checked against an
offline one.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from hexfault.closing import Closing
from hexfault.errors import ConfigError
from hexfault.shutdown import wait_stop
from hexfault.simulator.config import LiveSimConfig
from hexfault.simulator.sim import HexapodSim, Telemetry, observe
from hexfault.telemetry import TelemetrySample
from hexfault.vocab import HEALTHY

log = logging.getLogger("hexfault.simulator.live")


@dataclass(frozen=True)
class TruthRecord:
    """Ground truth of one robot at one instant.

    Attributes:
        robot: robot id.
        t: telemetry time, s.
        label: -1 healthy, else the faulty joint 0..17 (for ``double`` the first of its two
            joints, for ``short-tibia`` the leg's tibia joint: the nearest of the 19 classes).
        fault_mode: ``none`` or a mode of :data:`hexfault.simulator.sim.FAULT_MODES`
            (``locked``, ``passive``, ``weak``, ``double``, ``short-tibia``): the configured
            fault, also before its onset.
        onset: the fault's onset time, s (``None`` for a healthy run).
        fault_joints: the joints the fault is on, ``"7"`` or ``"3+9"`` (``none`` for a healthy
            run); in the JSON lines of ``--truth``, not (yet) in the ``hexfault/truth/v1``
            payload, which has no such field.
    """

    robot: str
    t: float
    label: int
    fault_mode: str
    onset: float | None
    fault_joints: str = "none"

    def to_json(self) -> str:
        """One JSON object (no NaN: a missing onset is ``null``)."""
        return json.dumps(asdict(self), separators=(",", ":"))


TruthSink = Callable[[TruthRecord], None]
TelemetrySink = Callable[[TelemetrySample], None]


class JsonlTruthWriter(Closing):
    """A truth sink writing one JSON object per line, flushed per record."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: TextIO | None = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        self.records = 0

    def __call__(self, rec: TruthRecord) -> None:
        if self._f is None:
            return
        self._f.write(rec.to_json() + "\n")
        self._f.flush()
        self.records += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class LiveStats:
    """What a live run did."""

    samples: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    late_ticks: int = 0
    terrain_shifts: int = 0  # times the endless rough field moved a period under the robot


_AHEAD = 5  # ticks simulated ahead of emission (100 ms at 50 Hz)


def _samples(tel: Telemetry, robot: str, seq0: int) -> list[TelemetrySample]:
    cols = [tel.t, tel.x, tel.y, tel.z, tel.vx, tel.vy, tel.vz, tel.roll, tel.pitch, tel.yaw,
            tel.rollspeed, tel.pitchspeed, tel.yawspeed, tel.gait_phase]  # fmt: skip
    rows = np.column_stack(cols).tolist()
    return [TelemetrySample(robot, r[0], seq0 + i, *r[1:]) for i, r in enumerate(rows)]


def run_live(
    config: LiveSimConfig,
    stop: threading.Event,
    sink: TelemetrySink,
    truth_sink: TruthSink | None = None,
    heartbeat: Callable[[], None] | None = None,
) -> LiveStats:
    """Walk the robot, calling ``sink`` with each telemetry sample at the configured pace.

    Returns when ``stop`` is set or ``duration_s`` is reached. ``heartbeat`` (optional) is
    called once per second of telemetry time, starting at time 0.
    """
    if not (config.speed >= 0 and math.isfinite(config.speed)):
        raise ConfigError(f"speed must be >= 0 (0 = as fast as possible), got {config.speed}")
    period_ms = config.period_ms()
    run = config.run
    if run.telemetry_period_ms != period_ms:
        from dataclasses import replace

        run = replace(run, telemetry_period_ms=period_ms)
    sim = HexapodSim(run)
    rng = np.random.default_rng([run.seed, 2])
    fault = run.fault
    mode = "none" if fault is None else fault.mode
    onset = None if fault is None else fault.onset_s
    joints = "none" if fault is None else "+".join(str(j) for j in fault.joints)
    stats = LiveStats()
    last_label: int | None = None
    next_truth_s = 0.0
    next_hb_s = 0.0
    n_max = (
        None
        if config.duration_s is None
        else int(math.floor(config.duration_s * 1000 / period_ms + 1e-9)) + 1
    )
    wall0 = time.monotonic()
    k = 0
    pending: list[TelemetrySample] = []
    labels: list[int] = []
    while not stop.is_set() and (n_max is None or k < n_max):
        if not pending:
            # Simulate a short block ahead (the gait is open loop, nothing external steers it)
            # and observe it in one go: far cheaper than tick by tick, same values.
            n = _AHEAD if n_max is None else min(_AHEAD, n_max - k)
            tel = observe([sim.tick() for _ in range(n)], run.noise, rng)
            pending = _samples(tel, config.robot, k)
            labels = tel.label.tolist()
            pending.reverse()
            labels.reverse()
        sample = pending.pop()
        label = int(labels.pop())
        t = sample.t
        if config.speed > 0:
            delay = wall0 + t / config.speed - time.monotonic()
            if delay > 0:
                if wait_stop(stop, delay):  # sliced: see wait_stop
                    break
            elif delay < -0.1:
                stats.late_ticks += 1
        if heartbeat is not None and t >= next_hb_s - 1e-9:
            heartbeat()
            next_hb_s += 1.0
        if truth_sink is not None and (label != last_label or t >= next_truth_s - 1e-9):
            truth_sink(TruthRecord(config.robot, t, label, mode, onset, joints))
            last_label = label
            while next_truth_s <= t + 1e-9:
                next_truth_s += 1.0
        sink(sample)
        stats.samples += 1
        stats.sim_time_s = t
        k += 1
    stats.wall_time_s = time.monotonic() - wall0
    stats.terrain_shifts = sim.terrain_shifts
    if last_label is not None and last_label != HEALTHY:
        log.info("robot %s ended with joint %d faulty (%s)", config.robot, last_label, mode)
    return stats
