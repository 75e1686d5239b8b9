"""Settings of the router service."""

from __future__ import annotations

from dataclasses import dataclass, field

from hexfault.runtime.zconf import ZenohOptions


@dataclass
class RouterConfig:
    """Router settings.

    Attributes:
        zenoh: listen endpoints (default ``tcp/127.0.0.1:7447``), other routers to link to
            (``connect``: a mesh) and an optional Zenoh json5 file (the flags override it);
            the mode is always ``router``.
        name: instance name in health/liveliness keys.
        health_period_s: health publication period, s.
        cpu_dma_latency_us: CPU wake-up latency limit held while running, µs
            (:mod:`hexfault.runtime.realtime`); None: not held.
        cpu_affinity: CPUs the router's threads run on; None: any.
    """

    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    name: str = "edge"
    health_period_s: float = 1.0
    cpu_dma_latency_us: int | None = None
    cpu_affinity: frozenset[int] | None = None
