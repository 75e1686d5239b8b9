"""Settings of ``hexfault sim``: one simulated robot walking live and sending MAVLink 2."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hexfault.errors import ConfigError
from hexfault.simulator.sim import RunConfig


@dataclass
class LiveSimConfig:
    """Configuration of one live simulated robot.

    Attributes:
        run: the robot, its variation and its fault (:class:`RunConfig`); its
            ``telemetry_period_ms`` is set from ``rate_hz``.
        robot: robot id put into samples and truth records.
        rate_hz: telemetry rate, Hz (the period must be a whole multiple of 2 ms: 50, 100,
            125, 250, 25 ... Hz).
        speed: simulated seconds per wall-clock second (1 = real time); 0 = as fast as possible.
        duration_s: stop after this much telemetry time, s (``None``: until ``stop`` is set).
    """

    run: RunConfig = field(default_factory=RunConfig)
    robot: str = "robot1"
    rate_hz: float = 50.0
    speed: float = 1.0
    duration_s: float | None = None

    def period_ms(self) -> int:
        """Telemetry period, ms."""
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ConfigError(f"telemetry rate must be > 0 Hz, got {self.rate_hz}")
        period = 1000.0 / self.rate_hz
        if abs(period - round(period)) > 1e-9 or round(period) % 2:
            raise ConfigError(
                f"telemetry rate {self.rate_hz} Hz gives a {period:g} ms period; it must be a "
                "whole, even number of ms (the physics step is 2 ms): e.g. 25, 50, 100, 125, 250"
            )
        return int(round(period))


@dataclass
class SimConfig:
    """One live robot and where its telemetry goes.

    Attributes:
        live: the robot, its fault, rate, pace and duration.
        mavlink: pymavlink URL to send to (``udpout:127.0.0.1:14550``, a serial device), or
            None.
        tlog: also write every packet to this ``.tlog`` (None: no file).
        truth: write ground truth to this ``.jsonl`` (None: nowhere).
        truth_zenoh: also publish ground truth on ``hexfault/<robot>/truth`` through a Zenoh
            router at these endpoints (None: not), so a pipeline assembled by hand (MAVProxy
            in between, say) can be recorded and scored by ``hexfault eval``.
        system_id: MAVLink system id of the robot, 1..255.
        baud: baud rate of a serial ``mavlink``.
        signing_key: a MAVLink 2 signing key file (64 hex digits); None: unsigned frames.
    """

    live: LiveSimConfig = field(default_factory=LiveSimConfig)
    mavlink: str | None = None
    tlog: str | None = None
    truth: str | None = None
    truth_zenoh: list[str] | None = None
    system_id: int = 1
    baud: int = 115200
    signing_key: str | None = None

    def validate(self) -> None:
        """Raise :class:`ConfigError` before anything is opened."""
        if self.mavlink is None and self.tlog is None:
            raise ConfigError("give --mavlink URL and/or --tlog PATH (where should telemetry go?)")
        if self.live.speed < 0:
            raise ConfigError(f"--speed must be >= 0, got {self.live.speed}")
        self.live.period_ms()
        if self.truth_zenoh:
            from hexfault.runtime.keys import validate_robot_id

            validate_robot_id(self.live.robot)
