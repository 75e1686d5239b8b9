"""Settings of a stage-2 worker."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hexfault.runtime.zconf import ZenohOptions


@dataclass
class Stage2Config:
    """Stage-2 worker settings.

    Attributes:
        model: model bundle folder (only ``manifest.json`` and ``stage2/`` are read).
        instance: worker name in health/liveliness keys and in every reply's ``worker`` field.
        zenoh: how to reach the router.
        health_period_s: health publication period, s.
        drain_timeout_s: on SIGINT/SIGTERM, wait at most this long for queries in progress, s.
        cpu_dma_latency_us: CPU wake-up latency limit held while running, µs
            (:mod:`hexfault.runtime.realtime`); None: not held.
        cpu_affinity: CPUs the service's threads run on; None: any.
    """

    model: str | Path
    instance: str
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    health_period_s: float = 1.0
    drain_timeout_s: float = 2.0
    cpu_dma_latency_us: int | None = None
    cpu_affinity: frozenset[int] | None = None
