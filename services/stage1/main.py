"""The stage-1 service: P1 for every feature vector, theta gating, async stage-2 escalation.

For every :class:`~hexfault.runtime.messages.Features` on ``hexfault/<robot>/features`` it computes
``P1`` with the stage-1 half of the bundle and publishes exactly one
:class:`~hexfault.runtime.messages.Decision` on ``hexfault/<robot>/fault``:

- ``max P1 > theta``: the stage-1 answer at once (``stage: 1``);
- otherwise, if a stage-2 worker is alive (liveliness tokens ``hexfault/alive/stage2/*``), an
  escalation query ``hexfault/<robot>/escalation`` (target ``BEST_MATCHING``: one worker) with
  a deadline; the reply becomes the decision (``stage: 2``). The query is asynchronous (a
  callback handler), so the subscriber thread never waits for stage 2;
- no worker alive: the stage-1 answer at once, ``degraded: true``, reason
  ``no-stage2-worker``; a timeout or an error reply: the stage-1 answer, degraded, reason
  ``stage2-timeout`` / ``stage2-error``.

Each open escalation is finalised exactly once under a lock (the first of: a reply, an error,
the end of the query, a local expiry a little after the deadline, or shutdown), so every
accepted feature vector gets exactly one decision. Input that cannot be scored (bad msgpack,
NaN, a robot id that disagrees with its key, another feature set or width than the model's) is
counted and logged and gets no decision.

A queryable on ``hexfault/<robot>/fault`` (each robot served; ``hexfault/*/fault`` when it
serves all) answers a ``get`` with the newest decision of every robot it names, so a late
joiner or ``hexfault echo --get`` sees the current state at once.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from hexfault.errors import ConfigError, PayloadError
from hexfault.inference.bundle import Stage1Decision, Stage1Model, load_stage1
from hexfault.runtime import keys, limits, recovery, zconf
from hexfault.runtime.messages import (
    Decision,
    Escalation,
    Features,
    Stage2Reply,
    Status,
    decision_for,
)
from hexfault.runtime.service import (
    BLOCK,
    PER_ROBOT_PUBLISHED,
    PER_ROBOT_RECEIVED,
    ServiceRuntime,
    direct,
    freeze_startup_objects,
)
from hexfault.stage1.config import DEFAULT_STAGE2_TIMEOUT_S, Stage1Config
from hexfault.stage1.status import StatusKeeper, load_diagnosis, tracker_params

log = logging.getLogger("hexfault.stage1")

SERVICE = "stage1"
#: Extra time after the Zenoh deadline before an escalation is expired locally, s.
EXPIRY_GRACE_S = 0.5


@dataclass
class _Pending:
    """One open escalation (times: ``sent`` monotonic s)."""

    id: int
    feats: Features
    s1: Stage1Decision
    sent: float
    done: bool = False
    degraded: bool = False


class _RateLimitedLog:
    """Log a recurring warning at most once per ``period_s`` s, with the count since."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._n: dict[str, int] = {}

    def warn(self, kind: str, msg: str, *args: object, level: int = logging.WARNING) -> None:
        now = time.monotonic()
        self._n[kind] = self._n.get(kind, 0) + 1
        if now - self._last.get(kind, -1e9) >= self.period_s:
            self._last[kind] = now
            log.log(level, msg + " (%d so far)", *args, self._n[kind])

    def error(self, kind: str, msg: str, *args: object) -> None:
        self.warn(kind, msg, *args, level=logging.ERROR)


class Gate:
    """The stage-1 decision logic, independent of how messages travel.

    Args:
        model: the stage-1 half of a bundle.
        runtime: counters (and the stop event) of the service.
        publish: sends one :class:`Decision` (to ``hexfault/<robot>/fault``).
        escalate: sends one :class:`Escalation` and calls ``on_reply(ok_bytes | None,
            err_text | None)`` per reply and ``on_done()`` when the query ends; must not block.
        stage2_alive: True while at least one stage-2 worker's liveliness token exists.
        robots: accepted robot ids (empty: any).
        observe: called with every scored feature vector, its stage-1 result and its raw
            features as the float64 array stage 1 scored, after the decision was published or
            escalated (the fault state); must not raise.
    """

    def __init__(
        self,
        model: Stage1Model,
        runtime: ServiceRuntime,
        publish: Callable[[Decision], None],
        escalate: Callable[[Escalation, Callable[[bytes | None, str | None], None],
                            Callable[[], None]], None],
        stage2_alive: Callable[[], bool],
        timeout_s: float = DEFAULT_STAGE2_TIMEOUT_S,
        robots: frozenset[str] = frozenset(),
        vouch: Callable[[str], bool] | None = None,
        observe: Callable[[Features, Stage1Decision, np.ndarray], None] | None = None,
    ) -> None:
        self.model = model
        self.observe = observe
        self.rt = runtime
        self.publish = publish
        self.escalate = escalate
        self.stage2_alive = stage2_alive
        self.timeout_s = float(timeout_s)
        self.robots = robots
        # vouch(worker): True if that stage-2 worker holds its liveliness token
        # hexfault/alive/stage2/<worker>, which in the secure profile only the certificate
        # worker-<worker> may declare (docs/deploy.md). None: every reply's worker is trusted.
        self.vouch = vouch
        self._lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._ids = itertools.count()
        self._warn = _RateLimitedLog()
        # Serving several robots, count per robot too ("received:r1", "published:r1").
        self.per_robot = len(robots) != 1
        self._gaps = recovery.StreamGaps()
        runtime.set("missed_features", 0)

    # -- input ---------------------------------------------------------------------------
    def on_features(self, key: str, payload: object) -> None:
        """Handle one feature vector (never raises)."""
        rt = self.rt
        rt.incr("received")
        try:
            feats = Features.from_bytes(payload)
            parsed = keys.parse_robot_key(key)
            if parsed is None or parsed != (feats.robot, keys.FEATURES):
                raise PayloadError(f"features of robot {feats.robot!r} arrived on key {key!r}")
        except PayloadError as exc:
            rt.bad_input(key, exc)
            return
        if self.robots and feats.robot not in self.robots:
            rt.incr("dropped_other_robot")
            return
        if self.per_robot:
            rt.incr(f"{PER_ROBOT_RECEIVED}{feats.robot}")
        missing = self._gaps.observe(feats.robot, feats.t)
        if missing:
            # Vectors the featurizer's regular stream lacks here: dropped on the way (the
            # router drops for a consumer that stopped reading) or never made.
            rt.incr("missed_features", missing)
            self._warn.warn("missed", "%d feature vector(s) of %s missing before t=%.2f s "
                            "(dropped on the way, or never made)", missing, feats.robot, feats.t)
        m = self.model
        if feats.feature_set != m.feature_set or len(feats.values) != m.n_features:
            rt.incr("dropped_mismatch")
            self._warn.warn(
                "mismatch", "dropped features of %s: feature set %r with %d values, model %s "
                "wants %r with %d", feats.robot, feats.feature_set, len(feats.values),
                m.model_id, m.feature_set, m.n_features,
            )
            return
        x = np.asarray(feats.values, dtype=np.float64)
        try:
            s1 = m.decide_one(x)
        except ValueError as exc:  # non-finite after scaling: count, never crash
            rt.bad_input(key, exc)
            return
        if not s1.escalate:
            self._decide(feats, s1.label, s1.confidence, stage=1)
        elif not self.stage2_alive():
            self._decide(feats, s1.label, s1.confidence, stage=1, reason="no-stage2-worker")
        else:
            self._send(feats, s1)
        if self.observe is not None:
            self.observe(feats, s1, x)

    def _send(self, feats: Features, s1: Stage1Decision) -> None:
        entry = _Pending(next(self._ids), feats, s1, time.monotonic())
        with self._lock:
            self._pending[entry.id] = entry
            depth = len(self._pending)
        self.rt.set("queue_depth", depth)
        esc = Escalation(robot=feats.robot, t=feats.t, seq=feats.seq, model=self.model.model_id,
                         xs=s1.xs.tolist(), p1=s1.p1.tolist(), t_ingest_ns=feats.t_ingest_ns)
        self.rt.incr("escalated")
        try:
            self.escalate(
                esc,
                lambda ok, err, e=entry: self._on_reply(e, ok, err),
                lambda e=entry: self._on_done(e),
            )
        except Exception as exc:  # Zenoh refused the query: answer alone now
            self._warn.warn("send", "escalation of %s/%d could not be sent: %s", feats.robot,
                            feats.seq, exc)
            self._finish(entry, reason="stage2-error")

    # -- stage-2 outcomes ----------------------------------------------------------------------
    def _on_reply(self, entry: _Pending, ok: bytes | None, err: str | None) -> None:
        if ok is None:
            text = err or ""
            reason = "stage2-timeout" if "timeout" in text.lower() else "stage2-error"
            if reason == "stage2-error":
                self._warn.warn("err", "stage 2 answered %s/%d with an error: %s",
                                entry.feats.robot, entry.feats.seq, text[:200])
            self._finish(entry, reason=reason)
            return
        try:
            rep = Stage2Reply.from_bytes(ok)
        except PayloadError as exc:
            self._forged(entry, f"undecodable: {exc}")
            return
        if rep.robot != entry.feats.robot or rep.seq != entry.feats.seq:
            self._forged(entry, f"it answers {rep.robot}/{rep.seq}")
            return
        if self.vouch is not None and not self.vouch(rep.worker):
            self._forged(entry, f"worker {rep.worker!r} holds no stage-2 liveliness token")
            return
        try:
            if rep.model != self.model.model_id:
                raise PayloadError(f"reply from model {rep.model}")
        except PayloadError as exc:
            self.rt.incr("stage2_bad_reply")
            self._warn.warn("bad", "bad stage-2 reply to %s/%d: %s", entry.feats.robot,
                            entry.feats.seq, exc)
            self._finish(entry, reason="stage2-error")
            return
        self._finish(entry, label=rep.label, confidence=rep.confidence, stage=2)

    def _forged(self, entry: _Pending, why: str) -> None:
        """A reply no real worker sent for this escalation: counted and ignored (the entry
        waits for the real answer or its deadline)."""
        self.rt.incr("stage2_forged_replies")
        self._warn.error("forged", "ignored a forged stage-2 reply to %s/%d: %s",
                         entry.feats.robot, entry.feats.seq, why)

    def _on_done(self, entry: _Pending) -> None:
        # The query ended with no usable reply: nobody matched (the last worker just left).
        self._finish(entry, reason="no-stage2-worker")

    def expire(self, now: float | None = None) -> int:
        """Finish escalations open longer than deadline + grace (a lost reply); return count."""
        now = time.monotonic() if now is None else now
        limit = self.timeout_s + EXPIRY_GRACE_S
        with self._lock:
            old = [e for e in self._pending.values() if now - e.sent > limit]
        n = 0
        for e in old:
            if self._finish(e, reason="stage2-timeout"):
                n += 1
        if n:
            self.rt.incr("expired_locally", n)
        return n

    def open_escalations(self) -> int:
        """Escalations waiting for stage 2."""
        with self._lock:
            return len(self._pending)

    def finish_all(self) -> int:
        """Give every open escalation its degraded stage-1 answer (shutdown); return count."""
        with self._lock:
            left = list(self._pending.values())
        return sum(self._finish(e, reason="stage2-timeout") for e in left)

    # -- output -------------------------------------------------------------------------------
    def _finish(
        self,
        entry: _Pending,
        *,
        label: int | None = None,
        confidence: float | None = None,
        stage: int = 1,
        reason: str = "",
    ) -> bool:
        with self._lock:
            if entry.done:
                if entry.degraded and stage == 2:
                    # Out of window: the answer came after the deadline had already given
                    # the degraded stage-1 answer. Counted, never a second decision.
                    self.rt.incr("stage2_late_replies")
                elif stage == 2 or reason == "stage2-error":
                    # A second answer to one escalation: counted, so a test can prove there
                    # are none (each query must reach exactly one worker).
                    self.rt.incr("stage2_extra_replies")
                return False
            entry.done = True
            entry.degraded = bool(reason)
            self._pending.pop(entry.id, None)
            depth = len(self._pending)
        self.rt.set("queue_depth", depth)
        if label is None:
            label, confidence = entry.s1.label, entry.s1.confidence
        self._decide(entry.feats, label, float(confidence), stage=stage, reason=reason)
        return True

    def _decide(
        self, feats: Features, label: int, confidence: float, *, stage: int, reason: str = ""
    ) -> None:
        rt = self.rt
        d = decision_for(
            label, robot=feats.robot, t=feats.t, seq=feats.seq,
            confidence=min(max(confidence, 0.0), 1.0), stage=stage, theta=self.model.theta,
            model=self.model.model_id, t_ingest_ns=feats.t_ingest_ns,
            degraded=bool(reason), reason=reason,
        )
        try:
            self.publish(d)
        except Exception as exc:  # a put failing (session closing) must not kill the service
            rt.incr("publish_failed")
            self._warn.warn("pub", "could not publish a decision: %s", exc)
            return
        rt.incr("published")
        if self.per_robot:
            rt.incr(f"{PER_ROBOT_PUBLISHED}{feats.robot}")
        rt.incr(f"decided_stage{stage}")
        if reason:
            rt.incr("degraded")
            rt.incr("degraded_" + reason.replace("-", "_"))


class _Stage2Watch:
    """The set of live stage-2 workers, from liveliness tokens ``hexfault/alive/stage2/*``."""

    def __init__(self, session: zenoh.Session, runtime: ServiceRuntime) -> None:
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self.rt = runtime
        self.sub = session.liveliness().declare_subscriber(
            keys.ALIVE_STAGE2, self._on_sample, history=True
        )
        # Seed synchronously so the first feature vectors do not see an empty set while the
        # history is still on its way.
        try:
            for reply in session.liveliness().get(keys.ALIVE_STAGE2, timeout=1.0):
                if reply.ok is not None:
                    with self._lock:
                        self._alive.add(str(reply.ok.key_expr))
        except Exception as exc:  # noqa: BLE001 - the subscriber will still catch up
            log.debug("liveliness get failed: %s", exc)
        self._report()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            before = len(self._alive)
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            after = len(self._alive)
        if before != after:
            log.info("stage-2 worker %s %s: %d alive", key.rsplit("/", 1)[-1],
                     "up" if sample.kind == zenoh.SampleKind.PUT else "gone", after)
            self._report()

    def _report(self) -> None:
        with self._lock:
            n = len(self._alive)
        self.rt.set("stage2_workers", n)
        self.rt.set_state("ok" if n else "degraded")

    def __call__(self) -> bool:
        with self._lock:
            return bool(self._alive)

    def vouches(self, worker: str) -> bool:
        """True if ``worker`` holds its token ``hexfault/alive/stage2/<worker>`` now."""
        try:
            key = keys.alive("stage2", worker)
        except Exception:  # noqa: BLE001 - not even a valid name: nobody vouches for it
            return False
        with self._lock:
            return key in self._alive


def _per_robot(
    rt: ServiceRuntime, make: Callable[[str], zenoh.Publisher]
) -> Callable[[str], zenoh.Publisher]:
    """``robot -> publisher``, each declared (by ``make``) and tracked on first use; the lock
    is taken only then, so the hot path is one dict lookup."""
    pubs: dict[str, zenoh.Publisher] = {}
    lock = threading.Lock()

    def get(robot: str) -> zenoh.Publisher:
        pub = pubs.get(robot)
        if pub is None:
            with lock:
                pub = pubs.get(robot)
                if pub is None:
                    pub = pubs[robot] = rt.track(make(robot))
        return pub

    return get


def _robot_of(key: str, suffix: str) -> str | None:
    """The robot id of an exact ``hexfault/<robot>/status[/suffix]`` key, else None."""
    parts = key.split("/")
    want = 3 if not suffix else 4
    if len(parts) != want or parts[0] != keys.PREFIX or parts[2] != keys.STATUS:
        return None
    if suffix and parts[3] != suffix:
        return None
    try:
        return keys.validate_robot_id(parts[1])
    except ConfigError:
        return None


def _status_queryables(
    session: zenoh.Session, keeper: StatusKeeper, robots: list[str]
) -> list[zenoh.Queryable]:
    """``hexfault/<robot>/status`` (the current state, also for wildcard gets) and
    ``hexfault/<robot>/status/{reset,ack}`` (exact robot keys only)."""
    rt = keeper.rt

    def on_status(query: zenoh.Query) -> None:
        qk = zenoh.KeyExpr(str(query.key_expr))
        for robot in keeper.robots():
            k = keys.status(robot)
            if qk.intersects(zenoh.KeyExpr(k)):
                st = keeper.current(robot)
                if st is not None:
                    query.reply(k, st.to_bytes(), encoding=Status.encoding())

    def operator(action: str) -> Callable[[zenoh.Query], None]:
        def handle(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            robot = _robot_of(key, action)
            if robot is None:
                # Broad gets (hexfault/**) reach this queryable too: they get no reply and
                # change nothing; only an exact robot key resets or acknowledges.
                rt.incr("status_queries_ignored")
                return
            by = str(query.parameters.get("by") or "operator")[:64]
            st = keeper.reset(robot, by) if action == keys.RESET else keeper.acknowledge(robot, by)
            if st is None:
                query.reply_err(f"no fault state for robot {robot!r} here")
                return
            query.reply(key, st.to_bytes(), encoding=Status.encoding())

        return handle

    if robots:
        status_keys = [keys.status(r) for r in robots]
        reset_keys = [keys.status_reset(r) for r in robots]
        ack_keys = [keys.status_ack(r) for r in robots]
    else:
        status_keys = [keys.ALL_STATUS]
        reset_keys = [f"{keys.ALL_STATUS}/{keys.RESET}"]
        ack_keys = [f"{keys.ALL_STATUS}/{keys.ACK}"]
    out = [session.declare_queryable(k, on_status) for k in status_keys]
    out += [session.declare_queryable(k, operator(keys.RESET)) for k in reset_keys]
    out += [session.declare_queryable(k, operator(keys.ACK)) for k in ack_keys]
    return out


def main(config: Stage1Config) -> int:
    """Run stage 1 until SIGINT/SIGTERM; returns 0 on a clean stop."""
    for r in config.robots:
        keys.validate_robot_id(r)
    keys.validate_name(config.instance, "instance")
    if config.stage2_timeout_s <= 0:
        raise ConfigError("--stage2-timeout must be > 0")
    model = load_stage1(config.model)
    diag = load_diagnosis(model)
    params = tracker_params(model, diag, config.diagnosis)
    zc = config.zenoh.to_config()
    with zconf.open_session(zc) as session:
        rt = ServiceRuntime(SERVICE, config.instance, session, config.health_period_s,
                            start=False, cpu_dma_latency_us=config.cpu_dma_latency_us,
                            cpu_affinity=config.cpu_affinity)
        try:
            rt.install_signal_handlers()
            # Warm the (possibly compiled) forest up before any feature vector arrives.
            model.decide_one(np.zeros(model.n_features))
            # The newest decision of each robot (its bytes), for late joiners' queries.
            latest: dict[str, bytes] = {}
            # Cached: a recorder recovers what a partition made it miss.
            decision_pub = _per_robot(rt, lambda r: recovery.cached_publisher(
                session, keys.fault(r), config.decision_cache, Decision.encoding(), BLOCK))

            def publish(d: Decision) -> None:
                data = d.to_bytes()
                decision_pub(d.robot).put(data)
                latest[d.robot] = data  # one dict store: the queryable below reads it

            timeout = config.stage2_timeout_s

            def escalate(
                esc: Escalation,
                on_reply: Callable[[bytes | None, str | None], None],
                on_done: Callable[[], None],
            ) -> None:
                def cb(reply: zenoh.Reply) -> None:
                    if reply.ok is not None:
                        on_reply(reply.ok.payload.to_bytes(), None)
                    else:
                        on_reply(None, reply.err.payload.to_string())

                session.get(
                    keys.escalation(esc.robot),
                    zenoh.handlers.Callback(cb, on_done, indirect=False),
                    payload=esc.to_bytes(), encoding=Escalation.encoding(),
                    target=zenoh.QueryTarget.BEST_MATCHING, timeout=timeout,
                    congestion_control=BLOCK,
                )

            status_pub = _per_robot(rt, lambda r: session.declare_publisher(
                keys.status(r), encoding=Status.encoding(), congestion_control=BLOCK))

            def publish_status(st: Status) -> None:
                status_pub(st.robot).put(st.to_bytes())

            keeper = StatusKeeper(model, params, diag, publish_status, rt)
            for r in config.robots:
                keeper.watch(r)
            for q in _status_queryables(session, keeper, config.robots):
                rt.track(q)

            def observe(feats: Features, s1: Stage1Decision, x: np.ndarray) -> None:
                keeper.on_decision(feats.robot, feats.t, s1.p1, x)

            watch = _Stage2Watch(session, rt)
            rt.track(watch.sub)
            gate = Gate(model, rt, publish, escalate, watch, timeout,
                        frozenset(config.robots), vouch=watch.vouches,
                        observe=observe)
            subs_keys = [keys.features(r) for r in config.robots] or [keys.ALL_FEATURES]
            what = f"feature vectors on {', '.join(subs_keys)}"
            rt.expect(what, config.expect_within_s)

            def on_sample(sample: zenoh.Sample) -> None:
                rt.seen(what)
                key = str(sample.key_expr)
                if limits.too_big(key, len(sample.payload)):
                    rt.incr("received")
                    rt.incr("dropped_oversize")
                    rt.bad_input(key, f"{len(sample.payload)} bytes, over the "
                                 f"{limits.max_payload_bytes(key)}-byte limit")
                    return
                gate.on_features(key, sample.payload)

            def on_latest_query(query: zenoh.Query) -> None:
                # get hexfault/<robot>/fault (or any selector overlapping it): the newest
                # decision of every robot served here that the selector names; none yet: none.
                try:
                    for robot, data in list(latest.items()):
                        key = keys.fault(robot)
                        if query.key_expr.intersects(zenoh.KeyExpr(key)):
                            query.reply(key, data, encoding=Decision.encoding())
                            rt.incr("latest_queries_answered")
                except Exception as exc:  # noqa: BLE001 - a query must never stop stage 1
                    log.warning("could not answer a latest-decision query: %s", exc)
                finally:
                    query.drop()

            fault_keys = [keys.fault(r) for r in config.robots] or [keys.ALL_FAULT]
            for k in fault_keys:
                rt.track(session.declare_queryable(k, on_latest_query))
            freeze_startup_objects()
            subs = [session.declare_subscriber(k, direct(on_sample)) for k in subs_keys]
            rt.start()
            watch._report()  # start() set the state to ok; reflect the workers seen so far
            log.info("stage 1 on %s: model %s (%s, theta %.4f), stage-2 deadline %.0f ms, "
                     "%d stage-2 worker(s) alive", ", ".join(subs_keys), model.model_id,
                     model.feature_set, model.theta, timeout * 1e3,
                     rt.snapshot().get("stage2_workers", 0))
            while not rt.stop.wait(0.05):
                gate.expire()
                keeper.tick()
            rt.set_state("stopping")
            # Drain: no new input, then let open escalations finish or give them their
            # degraded answer, so every accepted vector still gets its one decision.
            for s in subs:
                s.undeclare()
            deadline = time.monotonic() + config.drain_timeout_s
            while gate.open_escalations() and time.monotonic() < deadline:
                time.sleep(0.01)
            n = gate.finish_all()
            if n:
                log.warning("%d escalation(s) still open at shutdown: answered degraded", n)
        finally:
            rt.close()
    return 0
