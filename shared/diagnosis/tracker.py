"""The latched per-robot fault state: a sequential filter over stage-1 probabilities.

A robot's decisions arrive at about 10 Hz. Instead of reporting each one, :class:`FaultTracker`
keeps a posterior over 20 hypotheses: healthy (``H``), "joint j is paused" (``J0..J17``) and
"a fault that is none of the 18 known ones" (``U``), updated by a hidden-Markov forward
filter at every decision:

- **transition** (per decision, ``dt`` s apart): a healthy robot develops a known fault at the
  rate ``fault_rate_per_h`` (shared out over the 18 joints, with a share ``unknown_share`` for
  ``U``); a fault hypothesis falls back to healthy at ``recovery_per_s`` (so transient,
  unconfirmed evidence fades) and moves to another fault at ``switch_per_s`` (so an early lean
  towards a neighbour joint can still be corrected). The persistence prior is what makes one
  odd decision cheap and ten consistent ones decisive;
- **evidence**: the classifier's probabilities turned into scaled likelihoods
  ``(eps/19 + (1-eps) P_c) / (1/19)``, raised to the power ``evidence_weight`` (consecutive
  feature windows overlap, so each decision is worth less than an independent sample). ``U``
  has the flat likelihood ``unknown_likelihood`` for every decision, so it wins only when the
  classifier spreads its belief over several classes, or when the **novelty score** (the
  feature vector's distance from every class seen in training, 1.0 = the calibrated healthy
  99.9th percentile) exceeds 1: every known class then loses ``novelty_weight * (novelty - 1)``
  nats; and the **change score** (the walk against its own recent past,
  :mod:`hexfault.diagnosis.change`), when ``change_weight`` > 0, above 1 scales the healthy
  class's probability by ``exp(-change_weight * (change - 1) / evidence_weight)``: about
  ``change_weight`` nats per unit against healthy alone, until P(healthy) reaches the floor.

States, from that posterior (``b``):

=============== ======================================================= ========
state           condition                                               level
=============== ======================================================= ========
``ok``          ``1 - b(H) < suspect_p``                                OK
``suspect``     ``1 - b(H) >= suspect_p``, nothing declared yet         WARN
``fault``       ``b(J_j) >= declare_p`` (for ``declare_hold_s``;        ERROR
                latched: joint j, since t)
``unknown-fault`` ``b(U) >= declare_p`` (for ``declare_hold_s``), or     ERROR
                faulty (``1 - b(H) >= declare_p``) for ``unknown_after_s``
                with no hypothesis at ``declare_p`` (latched)
``stale``       no decision for ``stale_after_s`` (service clock)       STALE
=============== ======================================================= ========

A declaration latches until :meth:`FaultTracker.reset` (operator) or, if ``auto_clear_s > 0``,
until the posterior has said healthy for that long. The filter never stops: after a latch it
keeps running, and its current belief is still reported (``p_healthy``, the top joints).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from hexfault.errors import ConfigError
from hexfault.vocab import HEALTHY, LEGS, N_JOINTS, SEGMENTS

OK = "ok"
SUSPECT = "suspect"
FAULT = "fault"
UNKNOWN_FAULT = "unknown-fault"
STALE = "stale"
STATES: tuple[str, ...] = (OK, SUSPECT, FAULT, UNKNOWN_FAULT, STALE)
"""Every fault state, in order of appearance."""

LEVELS: dict[str, str] = {OK: "OK", SUSPECT: "WARN", FAULT: "ERROR", UNKNOWN_FAULT: "ERROR",
                          STALE: "STALE"}
"""The ROS 2 diagnostics level of each state."""

_N_STATES = N_JOINTS + 2  # H, J0..J17, U
ONSET_P = 0.01
"""P(not healthy) at which an excursion starts: the estimated onset of a declared fault."""
_U = N_JOINTS + 1


@dataclass(frozen=True)
class TrackerParams:
    """Every tunable of the fault-state filter (defaults: benchmarks/bench_diagnosis.py).

    Raise ``declare_p`` / lower ``evidence_weight`` for fewer false alarms and slower
    declarations; the reverse for faster ones.
    """

    evidence_weight: float = 2.0
    """Exponent on each decision's likelihood ratio (0 < w). Above 1 because a forest's vote
    shares are shrunk towards uniform; 2 was chosen on the tuning seeds (no false declaration
    in 4.9 h, declared 0.17 s sooner than 1.0). 2.25 declares 0.02-0.06 s sooner but made
    more false declarations on the evaluation seeds for five of eight models, the default
    model among them, so it is a choice, not the default
    (benchmarks/results/measurements.md#diagnosis-defaults)."""
    prob_floor: float = 0.02
    """Share of a uniform distribution mixed into P (a forest's hard 0 is not certainty)."""
    fault_rate_per_h: float = 3.6
    """Prior rate at which a healthy robot develops a fault, per hour."""
    unknown_share: float = 0.05
    """Share of that rate that goes to the unknown-fault hypothesis."""
    recovery_per_s: float = 0.02
    """Rate at which an undeclared fault hypothesis falls back to healthy, 1/s."""
    switch_per_s: float = 0.01
    """Rate at which a fault hypothesis moves to another fault, 1/s."""
    unknown_likelihood: float = 0.2
    """Flat likelihood of the unknown-fault hypothesis (a known class needs a larger P)."""
    novelty_weight: float = 2.0
    """Nats every known class loses per unit of novelty above 1."""
    change_weight: float = 0.0
    """Nats (about) that healthy loses per unit of change score above 1 (0: the change score
    is not used; 4 chosen on the tuning seeds: benchmarks/bench_change_detector.py)."""
    declare_p: float = 0.99
    """Posterior at which a fault (or unknown fault) is declared and latched."""
    declare_hold_s: float = 0.0
    """How long the same hypothesis (one joint, or the unknown fault) must stay at or above
    ``declare_p`` before it is declared, s of robot time (0: at once). Like PX4's
    ``FD_FAIL_R_TTRI``: a burst of evidence shorter than this does not latch, and such a
    declaration comes this much later. (A walk that stays faulty for ``unknown_after_s``
    while no hypothesis is above ``declare_p`` is still declared ``unknown-fault`` then.)
    The false declarations left are such bursts; on the tuning seeds 1.0 s removed both of
    the default model's in 39 robot-hours, for a median time to declare of 1.8 instead of
    0.8 s (benchmarks/results/measurements.md#false-alarms)."""
    unsteady_hold_s: float = 0.0
    """The hold (as ``declare_hold_s``, the longer of the two applies) while the walk is not
    known to be steady, s of robot time (0: none). Steady: the diagnosis model's regularity
    score (:mod:`hexfault.diagnosis.regularity`) is defined and below its ``linear_gate``;
    not known to be steady: rough ground, a walk's first ~10 s (no score yet), a model
    without a regularity reference or no diagnosis model (then the hold always applies). Of
    the false declarations of TSRF with 10 runs per class in 39 robot-hours of the tuning
    seed, all five came on rough ground or in a walk's first 6.4 s; 0.5 s here removed four
    of them, as ``declare_hold_s`` 0.5 did, but held up the declarations of mid-walk faults by
    0.17 s at the median instead of 0.50 s (benchmarks/results/measurements.md#unsteady-hold)."""
    suspect_p: float = 0.5
    """Posterior of "not healthy" at which the state becomes ``suspect``."""
    unknown_after_s: float = 3.0
    """Time faulty without any joint reaching ``declare_p`` before ``unknown-fault``, s."""
    stale_after_s: float = 2.0
    """No decision for this long (service clock) makes the state ``stale``, s."""
    auto_clear_s: float = 0.0
    """Healthy this long clears a latched fault by itself, s (0: only a reset clears it)."""
    decision_interval_s: float = 0.1
    """Nominal time between decisions, s (used when a decision's time step is unknown)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError(f"diagnosis parameter {f.name} must be a finite number, got "
                                  f"{v!r}")
        if self.evidence_weight <= 0:
            raise ConfigError("evidence_weight must be > 0")
        if not 0 < self.prob_floor < 1:
            raise ConfigError("prob_floor must be in (0, 1)")
        for name in ("declare_p", "suspect_p", "unknown_share", "unknown_likelihood"):
            if not 0 < getattr(self, name) < 1:
                raise ConfigError(f"{name} must be in (0, 1)")
        if self.suspect_p >= self.declare_p:
            raise ConfigError("suspect_p must be below declare_p")
        for name in ("fault_rate_per_h", "recovery_per_s", "switch_per_s", "novelty_weight",
                     "change_weight", "unknown_after_s", "auto_clear_s", "declare_hold_s",
                     "unsteady_hold_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if self.stale_after_s <= 0 or self.decision_interval_s <= 0:
            raise ConfigError("stale_after_s and decision_interval_s must be > 0")

    def to_dict(self) -> dict[str, float]:
        """The parameters as a plain map (for the bundle and the results files)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> TrackerParams:
        """Parameters from a map; unknown names are an error, missing ones keep defaults."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown diagnosis parameter(s): {', '.join(unknown)}")
        return cls(**{k: float(v) for k, v in d.items()})  # type: ignore[arg-type]


@dataclass
class Evidence:
    """Why a state was declared: the filter's top joints and the features that moved most."""

    top_joints: list[int] = field(default_factory=list)
    top_p: list[float] = field(default_factory=list)
    leg: str = ""
    features: list[str] = field(default_factory=list)
    z: list[float] = field(default_factory=list)
    phase: list[float] = field(default_factory=list)


@dataclass
class Snapshot:
    """The tracker's current state (everything :class:`~hexfault.runtime.messages.Status`
    carries). Times ``t``, ``onset_t``, ``declared_t`` are the robot's clock, s (-1.0: none)."""

    state: str
    level: str
    joint: int
    leg: str
    segment: str
    joint_mask: int
    t: float
    onset_t: float
    declared_t: float
    confidence: float
    p_healthy: float
    latched: bool
    acknowledged: bool
    reason: str
    novelty: float
    decisions: int
    evidence: Evidence


def joint_fields(joint: int) -> tuple[str, str, int]:
    """``(leg, segment, mask)`` of a joint, or ``("", "", 0)`` for none (-1)."""
    if joint < 0:
        return "", "", 0
    return LEGS[joint // 3], SEGMENTS[joint % 3], 1 << joint


def transition_matrix(p: TrackerParams, dt: float) -> np.ndarray:
    """The filter's transition matrix for one step of ``dt`` s (rows: from, columns: to)."""
    hf = min(p.fault_rate_per_h / 3600.0 * dt, 0.5)
    r = min(p.recovery_per_s * dt, 0.5)
    s = min(p.switch_per_s * dt, 0.4)
    a = np.zeros((_N_STATES, _N_STATES))
    a[0, 0] = 1.0 - hf
    a[0, 1:_U] = hf * (1.0 - p.unknown_share) / N_JOINTS
    a[0, _U] = hf * p.unknown_share
    for j in range(1, _N_STATES):
        a[j, 1:] = s / (_N_STATES - 2)
        a[j, j] = 1.0 - r - s
        a[j, 0] = r
    return a


class FaultTracker:
    """The fault state of one robot (not thread-safe: one caller, or hold a lock).

    Args:
        classes: the columns of the probability vectors (the bundle's ``classes``: -1..17).
        params: the filter's parameters.
        explain: optional callable ``(x_mean_raw) -> (names, z, phase, leg)`` giving the
            features behind a declaration (see :class:`~hexfault.diagnosis.reference.
            HealthyReference`).
    """

    def __init__(
        self,
        classes: np.ndarray | list[int],
        params: TrackerParams | None = None,
        explain: object | None = None,
    ) -> None:
        cl = [int(c) for c in classes]
        if cl != list(range(HEALTHY, N_JOINTS)):
            raise ConfigError(f"the fault tracker needs the 19 classes -1..17 in order, got {cl}")
        self.params = params or TrackerParams()
        self._explain = explain
        self._dt_cache: dict[float, np.ndarray] = {}
        self._recent: deque[tuple[float, np.ndarray]] = deque(maxlen=20)
        self._ph_hist: deque[tuple[float, float]] = deque(maxlen=100)
        self.reset_filter()
        self._state = OK
        self._latched_joint = -1
        self._latched = False
        self._acknowledged = False
        self._onset_t = -1.0
        self._declared_t = -1.0
        self._reason = "started"
        self._stale = False
        self._evidence = Evidence()
        self._healthy_since: float | None = None
        self._faulty_since: float | None = None
        self._early_since: float | None = None
        self._last_seen_t = -1.0
        self.decisions = 0

    # -- the filter --------------------------------------------------------------------------
    def reset_filter(self) -> None:
        """Start the posterior afresh at "healthy" (start-up and operator reset)."""
        b = np.full(_N_STATES, 1e-6 / (_N_STATES - 1))
        b[0] = 1.0 - 1e-6
        self._log_b = np.log(b)
        self._t_last: float | None = None
        self._nov = 0.0
        self._chg = 0.0
        self._steady = False
        self._recent.clear()
        self._ph_hist.clear()
        # The hypothesis at or above declare_p (a joint, or _U) and since when (robot time,
        # s): what ``declare_hold_s`` waits on.
        self._cand = -1
        self._cand_since = 0.0

    def _log_transition(self, dt: float) -> np.ndarray:
        key = round(dt, 3)
        m = self._dt_cache.get(key)
        if m is None:
            if len(self._dt_cache) > 64:
                self._dt_cache.clear()
            m = np.log(np.maximum(transition_matrix(self.params, key), 1e-300))
            self._dt_cache[key] = m
        return m

    def posterior(self) -> np.ndarray:
        """The current posterior over ``[H, J0..J17, U]``."""
        return np.exp(self._log_b)

    def update(
        self, t: float, proba: np.ndarray, novelty: float = 0.0,
        x_raw: np.ndarray | None = None, change: float = 0.0, steady: bool = False,
    ) -> bool:
        """Fold in one decision (robot time ``t`` s, class probabilities ``proba`` in
        ``classes`` order, ``novelty`` and ``change`` scores, ``steady``: the walk is known to
        be steady, :meth:`hexfault.diagnosis.model.DiagnosisModel.steady`); return True if the
        state changed."""
        p = self.params
        proba = np.asarray(proba, dtype=np.float64)
        if proba.shape != (N_JOINTS + 1,) or not np.all(np.isfinite(proba)):
            raise ValueError(f"probabilities must be 19 finite values, got shape {proba.shape}")
        if not (math.isfinite(t) and math.isfinite(novelty) and math.isfinite(change)):
            raise ValueError("t, novelty and change must be finite")
        dt = p.decision_interval_s
        if self._t_last is not None and t > self._t_last:
            # A gap (lost decisions) is one longer step: the prior decays for the real time.
            dt = min(t - self._t_last, 10.0)
        self._t_last = t
        lb = self._log_b
        pred = lb[:, None] + self._log_transition(dt)
        m = pred.max(axis=0)
        lp = m + np.log(np.exp(pred - m).sum(axis=0))
        n = N_JOINTS + 1
        w = p.evidence_weight
        e = np.empty(_N_STATES)
        # Likelihood ratios against a uniform classifier (1/19 per class).
        p_healthy = float(proba[0])
        if change > 1.0 and p.change_weight > 0:
            # Evidence against healthy alone; the classifier still says which fault it is.
            proba = proba.copy()
            proba[0] *= math.exp(-p.change_weight * (change - 1.0) / w)
        e[:n] = w * (np.log(p.prob_floor / n + (1.0 - p.prob_floor) * proba) + math.log(n))
        e[_U] = w * (math.log(p.unknown_likelihood) + math.log(n))
        if novelty > 1.0:
            e[:n] -= p.novelty_weight * (novelty - 1.0)
        lp += e
        lp -= lp.max()
        lp -= math.log(np.exp(lp).sum())
        self._log_b = lp
        self._nov = float(novelty)
        self._chg = float(change)
        self._steady = bool(steady)
        self._ph_hist.append((t, p_healthy))
        self.decisions += 1
        if x_raw is not None:
            self._recent.append((t, np.asarray(x_raw, dtype=np.float64)))
        self._last_seen_t = float(t)
        was_stale = self._stale
        self._stale = False
        return self._step(t) or was_stale

    def _step(self, t: float) -> bool:
        p = self.params
        b = np.exp(self._log_b)
        faulty = 1.0 - b[0]
        before = self._state
        # The onset estimate: when the current excursion away from healthy began (the first
        # decision with P(not healthy) >= ONSET_P), earlier than the suspect threshold.
        if faulty >= ONSET_P:
            if self._early_since is None:
                self._early_since = t
        else:
            self._early_since = None
        if faulty >= p.suspect_p:
            if self._faulty_since is None:
                self._faulty_since = t
            self._healthy_since = None
        else:
            self._faulty_since = None
            if self._healthy_since is None:
                self._healthy_since = t
        if not self._latched:
            j = int(np.argmax(b[1:_U]))
            cand = 1 + j if b[1 + j] >= p.declare_p else _U if b[_U] >= p.declare_p else -1
            if cand != self._cand:
                self._cand, self._cand_since = cand, t
            hold = p.declare_hold_s if self._steady else max(p.declare_hold_s,
                                                              p.unsteady_hold_s)
            held = cand >= 0 and t - self._cand_since >= hold - 1e-9
            if cand == 1 + j and held:
                self._declare(FAULT, j, t, b, f"declared {_joint_text(j)}: posterior "
                              f"{b[1 + j]:.3f} after {self._since_text(t)}")
            elif (cand == _U and held) or (
                cand < 0 and faulty >= p.declare_p and self._faulty_since is not None
                and t - self._faulty_since >= p.unknown_after_s
            ):
                self._declare(UNKNOWN_FAULT, -1, t, b, "declared an unknown fault: "
                              f"P(not healthy) {faulty:.3f}, no known joint above "
                              f"{p.declare_p:g} after {self._since_text(t)}, novelty "
                              f"{self._nov:.2f}, change {self._chg:.2f}")
            elif faulty >= p.suspect_p:
                if self._state != SUSPECT:
                    self._onset_t = self._onset_estimate(t)
                    self._state = SUSPECT
                    self._reason = f"evidence accumulating: P(not healthy) {faulty:.2f}"
            elif self._state != OK:
                self._state = OK
                self._onset_t = -1.0
                self._reason = "evidence faded: healthy"
        elif (p.auto_clear_s > 0 and self._healthy_since is not None
              and t - self._healthy_since >= p.auto_clear_s):
            self._clear(f"auto-cleared after {p.auto_clear_s:g} s healthy")
        return self._state != before

    def _onset_estimate(self, t: float) -> float:
        """The start of the latest unbroken run of decisions whose P(healthy) < 0.5 (the
        classifier's own onset), else the start of the posterior's excursion."""
        start = None
        for tk, ph in reversed(self._ph_hist):
            if ph >= 0.5:
                break
            start = tk
        for since in (start, self._early_since, self._faulty_since):
            if since is not None:
                return since
        return t

    def _since_text(self, t: float) -> str:
        if self._faulty_since is None:
            return "0.0 s"
        return f"{t - self._faulty_since:.1f} s"

    def _declare(self, state: str, joint: int, t: float, b: np.ndarray, reason: str) -> None:
        self._state = state
        self._latched = True
        self._acknowledged = False
        self._latched_joint = joint
        self._declared_t = t
        if self._onset_t < 0:
            self._onset_t = self._onset_estimate(t)
        self._reason = reason
        self._evidence = self._make_evidence(b)

    def _make_evidence(self, b: np.ndarray) -> Evidence:
        pj = b[1:_U] / max(b[1:_U].sum(), 1e-300)
        top = np.argsort(-pj)[:3]
        ev = Evidence(top_joints=[int(j) for j in top], top_p=[round(float(pj[j]), 4)
                                                               for j in top])
        legs = pj.reshape(6, 3).sum(axis=1)
        ev.leg = LEGS[int(np.argmax(legs))]
        if self._explain is not None and self._recent:
            # The windows since the evidence started (at least the last 3, at most 2 s):
            # what moved, not the healthy time before it.
            since = self._faulty_since if self._faulty_since is not None else -math.inf
            rows = [x for (tk, x) in self._recent if tk >= since] or []
            if len(rows) < 3:
                rows = [x for (_, x) in list(self._recent)[-3:]]
            x = np.mean(np.vstack(rows), axis=0)
            names, z, phase = self._explain(x)  # type: ignore[operator]
            ev.features, ev.z, ev.phase = list(names), list(z), list(phase)
        return ev

    def _clear(self, reason: str) -> None:
        self._state = OK
        self._cand = -1  # a new declaration waits its own hold
        self._latched = False
        self._acknowledged = False
        self._latched_joint = -1
        self._onset_t = -1.0
        self._declared_t = -1.0
        self._evidence = Evidence()
        self._reason = reason

    # -- operator and clock --------------------------------------------------------------------
    def reset(self, by: str = "operator") -> None:
        """Clear a latched state and restart the filter at healthy (the fault, if it is still
        there, is declared again once its evidence accumulates again)."""
        self.reset_filter()
        self._faulty_since = None
        self._healthy_since = None
        self._early_since = None
        self._clear(f"reset by {by}")

    def acknowledge(self, by: str = "operator") -> bool:
        """Mark a latched declaration as seen (it stays latched); False if nothing is latched.
        Idempotent: a second acknowledgement keeps the first one's name in the reason."""
        if not self._latched:
            return False
        if self._acknowledged:
            return True
        self._acknowledged = True
        self._reason = f"acknowledged by {by}; {self._reason}"
        return True

    def mark_stale(self, silent_s: float) -> bool:
        """Called by the service clock: True if this silence (s) just made the state stale."""
        if silent_s >= self.params.stale_after_s and not self._stale:
            self._stale = True
            return True
        return False

    @property
    def state(self) -> str:
        """The state as published (``stale`` overrides while no decision arrives)."""
        return STALE if self._stale else self._state

    def snapshot(self) -> Snapshot:
        """Everything the status message carries, now."""
        b = np.exp(self._log_b)
        state = self.state
        joint = self._latched_joint if self._latched else -1
        if state == SUSPECT:
            joint = int(np.argmax(b[1:_U]))  # the leading suspect, not declared
        leg, segment, mask = joint_fields(joint)
        if self._state != FAULT:
            mask = 0  # the mask holds declared joints only, not a suspect
        if self._state == FAULT:
            conf = float(b[1 + self._latched_joint])
        elif self._state in (UNKNOWN_FAULT, SUSPECT):
            conf = float(1.0 - b[0])
        else:
            conf = float(b[0])
        reason = self._reason
        if self._stale:
            reason = (f"no decisions for more than {self.params.stale_after_s:g} s; last state "
                      f"{self._state}")
        return Snapshot(
            state=state, level=LEVELS[state], joint=joint, leg=leg, segment=segment,
            joint_mask=mask, t=self._last_seen_t,
            onset_t=float(self._onset_t), declared_t=float(self._declared_t),
            confidence=min(max(conf, 0.0), 1.0), p_healthy=float(b[0]),
            latched=self._latched, acknowledged=self._acknowledged, reason=reason,
            novelty=self._nov, decisions=self.decisions, evidence=self._evidence,
        )


def _joint_text(j: int) -> str:
    leg, seg, _ = joint_fields(j)
    return f"joint {j} ({leg} {seg})"
