"""Settings of the featurizer service."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hexfault.runtime.zconf import ZenohOptions

DEFAULT_RATE_HZ = 10.0
"""Feature vectors per second per robot (source time), by default."""


@dataclass
class FeaturizerConfig:
    """Featurizer settings.

    Attributes:
        source: ``zenoh`` (subscribe ``hexfault/<robot>/telemetry``) or ``mavlink:<url>`` with a
            pymavlink URL (``udpin:127.0.0.1:14550``, a serial device, a ``.tlog`` path).
        robots: robot ids; exactly one for a MAVLink source; empty with ``zenoh`` = every robot.
        feature_set: ``paper``, ``paper+physics`` or ``extended`` (from the model if given).
        sample_interval_s: the model's sample interval, s (from the model if given).
        model: a bundle folder; only its manifest is read, for the two settings above.
        rate_hz: feature vectors per second per robot, counted in source time, Hz.
        window_s: longest ``extended`` window, s (None: the featurizer's default).
        publish_telemetry: with a MAVLink source, also publish every sample on
            ``hexfault/<robot>/telemetry`` (so the recorder keeps it and replay can feed it).
        instance: name in health/liveliness keys.
        zenoh: how to reach the router.
        expect_within_s: report ``starved`` when no telemetry arrived for this long, s.
        health_period_s: health publication period, s.
        cpu_dma_latency_us: CPU wake-up latency limit held while running, µs
            (:mod:`hexfault.runtime.realtime`); None: not held.
        cpu_affinity: CPUs the service's threads run on; None: any.
        mavlink_system_id: accept MAVLink only from this system id (None: the first heard).
        mavlink_component_id: accept MAVLink only from this component id (None: any).
        mavlink_signing_key: a MAVLink 2 signing key file: only frames signed with it count.
        mavlink_any_host: let a ``udpin:`` source listen on a non-loopback address.
    """

    source: str = "zenoh"
    robots: list[str] = field(default_factory=list)
    feature_set: str = "paper"
    sample_interval_s: float = 1.0
    model: str | Path | None = None
    rate_hz: float = DEFAULT_RATE_HZ
    window_s: float | None = None
    publish_telemetry: bool = True
    instance: str = "featurizer"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    expect_within_s: float = 5.0
    health_period_s: float = 1.0
    cpu_dma_latency_us: int | None = None
    cpu_affinity: frozenset[int] | None = None
    mavlink_system_id: int | None = None
    mavlink_component_id: int | None = 1
    mavlink_signing_key: str | None = None
    mavlink_any_host: bool = False
