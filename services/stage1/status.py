"""The robot-side fault state: one :class:`~hexfault.diagnosis.FaultTracker` per robot, fed
by stage 1's own probabilities, published on ``hexfault/<robot>/status``.

The state is a function of the robot-local stage-1 stream only (P1 and the feature vector),
never of stage 2's answers, so it is the same whether or not the edge server is reachable, and
it can be recomputed from a recording of the feature vectors. It is updated after the
decision has been published or escalated, so it adds nothing to the decision path.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from hexfault.diagnosis import (
    FAULT,
    STALE,
    UNKNOWN_FAULT,
    ChangeDetector,
    DiagnosisModel,
    FaultTracker,
    RegularityMeter,
    TrackerParams,
)
from hexfault.errors import BundleError, ConfigError
from hexfault.inference.bundle import Stage1Model
from hexfault.runtime.messages import Status
from hexfault.runtime.service import ServiceRuntime

log = logging.getLogger("hexfault.stage1.status")

REPEAT_PERIOD_S = 1.0
"""Period of the unchanged-state repeat on ``hexfault/<robot>/status``, s."""


def diagnosis_of(model: Stage1Model) -> DiagnosisModel | None:
    """The bundle's diagnosis model (``extra.diagnosis``), or None for a bundle without one."""
    return DiagnosisModel.of_manifest(model.manifest)


def tracker_params(model: Stage1Model, diag: DiagnosisModel | None,
                   overrides: dict[str, float]) -> TrackerParams:
    """The bundle's tuned parameters (if any), then ``overrides`` on top."""
    base = dict(diag.params) if diag is not None else {}
    base.update(overrides)
    try:
        return TrackerParams.from_dict(base)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad diagnosis parameter: {exc}") from None


class StatusKeeper:
    """Fault trackers of every robot one stage-1 process serves (thread-safe).

    Args:
        model: the stage-1 model (classes, model id).
        params: the trackers' parameters.
        diag: novelty and evidence model, or None (no novelty, no feature evidence).
        publish: sends one :class:`Status` (to ``hexfault/<robot>/status``).
        runtime: counters.
    """

    def __init__(
        self,
        model: Stage1Model,
        params: TrackerParams,
        diag: DiagnosisModel | None,
        publish: Callable[[Status], None],
        runtime: ServiceRuntime,
    ) -> None:
        self.model = model
        self.params = params
        self.diag = diag
        self.publish = publish
        self.rt = runtime
        self._lock = threading.Lock()
        self._trackers: dict[str, FaultTracker] = {}
        # The change detector per robot, when the bundle has one and the tracker weighs it.
        self._use_change = (diag is not None and diag.change_precision is not None
                            and params.change_weight > 0)
        self._change: dict[str, ChangeDetector] = {}
        # The regularity meter per robot, when the bundle gates its linear evidence.
        self._regularity: dict[str, RegularityMeter] = {}
        self._last_update: dict[str, float] = {}
        self._last_pub: dict[str, float] = {}
        self._seq: dict[str, int] = {}

    def _tracker(self, robot: str) -> FaultTracker:
        tr = self._trackers.get(robot)
        if tr is None:
            tr = FaultTracker(self.model.classes, self.params,
                              explain=None if self.diag is None else self.diag.explain)
            self._trackers[robot] = tr
        return tr

    def watch(self, robot: str) -> None:
        """Track ``robot`` from now on, before its first decision (so silence makes it stale)."""
        with self._lock:
            self._tracker(robot)
            self._last_update.setdefault(robot, time.monotonic())

    def robots(self) -> list[str]:
        """Robots with a tracker (every robot seen so far)."""
        with self._lock:
            return sorted(self._trackers)

    # -- input -------------------------------------------------------------------------------
    def on_decision(self, robot: str, t: float, p1: np.ndarray, x_raw: np.ndarray) -> None:
        """Fold in one stage-1 result; publishes a status if the state changed. Never raises."""
        try:
            novelty = 0.0 if self.diag is None else self.diag.novelty(x_raw)
            with self._lock:
                tr = self._tracker(robot)
                self._last_update[robot] = time.monotonic()
                # The evidence: P1 blended with the bundle's linear model (P1 without one),
                # while the walk is steady if the bundle gates it; the steadiness also sets
                # the declaration hold (unsteady_hold_s).
                reg = None
                if self.diag is not None and self.diag.measures_regularity:
                    meter = self._regularity.get(robot)
                    if meter is None:
                        meter = self._regularity[robot] = self.diag.regularity_meter()
                    reg = meter.update(t, x_raw)
                ev = p1 if self.diag is None else self.diag.evidence(p1, x_raw, reg, novelty)
                change = 0.0
                if self._use_change:
                    det = self._change.get(robot)
                    if det is None:
                        assert self.diag is not None
                        det = self._change[robot] = ChangeDetector(self.diag)
                    change = det.update(t, x_raw)
                steady = self.diag is not None and self.diag.steady(reg)
                changed = tr.update(t, ev, novelty, x_raw, change, steady)
                msg = self._message(robot, tr, change=changed) if changed else None
        except Exception as exc:  # noqa: BLE001 - the fault state must never stop stage 1
            self.rt.incr("status_errors")
            log.warning("fault state of %s not updated: %s", robot, exc)
            return
        if msg is not None:
            self._announce(msg)
            self._send(msg)

    def tick(self, now: float | None = None) -> None:
        """Stale check and the 1 Hz repeat (call from the service loop)."""
        now = time.monotonic() if now is None else now
        out: list[Status] = []
        with self._lock:
            for robot, tr in self._trackers.items():
                silent = now - self._last_update.get(robot, now)
                if tr.mark_stale(silent):
                    out.append(self._message(robot, tr, change=True))
                    self._announce(out[-1])
                elif now - self._last_pub.get(robot, -1e9) >= REPEAT_PERIOD_S:
                    out.append(self._message(robot, tr, change=False))
        for msg in out:
            self._send(msg)

    # -- operator ------------------------------------------------------------------------------
    def reset(self, robot: str, by: str) -> Status | None:
        """Clear ``robot``'s latched state; the new status (also published), None if unknown."""
        with self._lock:
            tr = self._trackers.get(robot)
            if tr is None:
                return None
            tr.reset(by)
            if robot in self._change:
                # The walk's own past now holds the fault: the baseline starts again.
                self._change[robot].reset()
            msg = self._message(robot, tr, change=True)
        self.rt.incr("status_resets")
        log.info("fault state of %s reset by %s", robot, by)
        self._send(msg)
        return msg

    def acknowledge(self, robot: str, by: str) -> Status | None:
        """Acknowledge ``robot``'s latched declaration; the status, None if robot unknown."""
        with self._lock:
            tr = self._trackers.get(robot)
            if tr is None:
                return None
            changed = tr.acknowledge(by)
            msg = self._message(robot, tr, change=changed)
        if changed:
            self.rt.incr("status_acks")
            log.info("fault state of %s acknowledged by %s", robot, by)
            self._send(msg)
        return msg

    def current(self, robot: str) -> Status | None:
        """The current status of ``robot`` (``change: false``), None if never seen."""
        with self._lock:
            tr = self._trackers.get(robot)
            return None if tr is None else self._message(robot, tr, change=False, count=False)

    # -- output --------------------------------------------------------------------------------
    def _message(self, robot: str, tr: FaultTracker, *, change: bool,
                 count: bool = True) -> Status:
        s = tr.snapshot()
        seq = self._seq.get(robot, 0)
        if count:
            self._seq[robot] = seq + 1
            self._last_pub[robot] = time.monotonic()
        else:  # a query reply repeats the latest published state's number
            seq = max(seq - 1, 0)
        ev = s.evidence
        return Status(
            robot=robot, seq=seq, t=s.t, state=s.state, level=s.level, joint=s.joint,
            leg=s.leg, segment=s.segment, joint_mask=s.joint_mask, onset_t=s.onset_t,
            declared_t=s.declared_t, confidence=s.confidence, p_healthy=s.p_healthy,
            latched=s.latched, acknowledged=s.acknowledged,
            auto_clear_s=float(self.params.auto_clear_s), reason=s.reason, change=change,
            novelty=min(s.novelty, 1e6), decisions=s.decisions, top_joints=ev.top_joints,
            top_p=ev.top_p, evidence_leg=ev.leg, evidence_features=ev.features,
            evidence_z=ev.z, evidence_phase=ev.phase, model=self.model.model_id,
            t_pub_ns=time.time_ns(),
        )

    def _announce(self, msg: Status) -> None:
        self.rt.incr("status_changes")
        if msg.state in (FAULT, UNKNOWN_FAULT):
            self.rt.incr("status_declared")
            log.warning("%s: %s (%s)", msg.robot, msg.state, msg.reason)
        elif msg.state == STALE and msg.decisions == 0:
            log.info("%s: no decision yet (waiting for its feature vectors)", msg.robot)
        elif msg.state == STALE:
            log.warning("%s: stale (%s)", msg.robot, msg.reason)
        else:
            log.info("%s: %s (%s)", msg.robot, msg.state, msg.reason)

    def _send(self, msg: Status) -> None:
        try:
            self.publish(msg)
        except Exception as exc:  # noqa: BLE001 - a closing session must not kill stage 1
            self.rt.incr("status_publish_failed")
            log.debug("could not publish a status: %s", exc)
            return
        self.rt.incr("status_published")


def load_diagnosis(model: Stage1Model) -> DiagnosisModel | None:
    """:func:`diagnosis_of` with a clear log line either way."""
    try:
        diag = diagnosis_of(model)
    except BundleError as exc:
        raise ConfigError(f"{model.path}: {exc}") from None
    if diag is None:
        log.info("bundle %s has no diagnosis model: fault state without novelty or feature "
                 "evidence (retrain with this hexfault to add it)", model.model_id)
    return diag
