"""Settings of the stage-1 service."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hexfault.runtime.recovery import DEFAULT_DECISION_CACHE
from hexfault.runtime.zconf import ZenohOptions

DEFAULT_STAGE2_TIMEOUT_S = 0.05
"""Deadline of one escalation, s: after it stage 1 answers alone (degraded)."""


@dataclass
class Stage1Config:
    """Stage-1 service settings.

    Attributes:
        model: model bundle folder (only ``manifest.json`` and ``stage1/`` are read).
        robots: robot ids to serve; empty = every robot (``hexfault/*/features``).
        instance: name in health/liveliness keys (default: the robot id, or a host-pid name).
        zenoh: how to reach the router.
        stage2_timeout_s: escalation deadline, s; a later or missing answer -> degraded.
        expect_within_s: log an ERROR and report ``starved`` when no feature vector arrived
            for this long, s.
        health_period_s: health publication period, s.
        drain_timeout_s: on SIGINT/SIGTERM, wait at most this long for open escalations, s
            (any still open then gets its degraded stage-1 answer).
        cpu_dma_latency_us: CPU wake-up latency limit held while running, µs
            (:mod:`hexfault.runtime.realtime`); None: not held.
        cpu_affinity: CPUs the service's threads run on; None: any.
        decision_cache: decisions kept per robot for recorders to recover after a
            partition (:mod:`hexfault.runtime.recovery`); 0: plain publisher, no recovery.
        diagnosis: fault-state parameters that override the bundle's
            (:class:`hexfault.diagnosis.TrackerParams` names, e.g. ``auto_clear_s``).
    """

    model: str | Path
    robots: list[str] = field(default_factory=list)
    instance: str = "stage1"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    stage2_timeout_s: float = DEFAULT_STAGE2_TIMEOUT_S
    expect_within_s: float = 5.0
    health_period_s: float = 1.0
    drain_timeout_s: float = 1.0
    cpu_dma_latency_us: int | None = None
    cpu_affinity: frozenset[int] | None = None
    decision_cache: int = DEFAULT_DECISION_CACHE
    diagnosis: dict[str, float] = field(default_factory=dict)
