"""The stage-2 worker: answers stage-1 escalations with the stage-2 forest on ``[xs, P1]``.

It declares ONE queryable on ``hexfault/*/escalation`` (every robot) and a liveliness token
``hexfault/alive/stage2/<instance>``. Stage 1 queries with ``QueryTarget.BEST_MATCHING``; the
queryable is declared *complete*, which is what lets Zenoh pick exactly one of several
workers for each query (an incomplete queryable would be asked alongside every other one).

Only escalations are answered: a query on an exact robot key ``hexfault/<robot>/escalation``
that carries a payload. Any other query that reaches the queryable (a broad ``get`` such as
``hexfault/**`` or ``hexfault/*/escalation``, or a payload-less ``get`` of one robot's key) gets
no reply at all and is counted as ``ignored_queries`` only, so tools exploring the key space
neither see error replies from stage 2 nor move its error counters. Every escalation gets
exactly one reply: a :class:`~hexfault.runtime.messages.Stage2Reply`, or an error reply (text)
for a bad payload, a model mismatch or a failed prediction; those are counted
(``dropped_bad_input``, ``model_mismatch``, ``replied_error``). A payload over the
escalation limit of :mod:`hexfault.runtime.limits` (64 KiB) is refused before it is decoded
(``dropped_oversize``), and one whose feature or probability count is not the model's
(``dropped_bad_shape``) before the forest sees it; both are also ``dropped_bad_input``. The
forest is warmed up before the queryable and token are declared, so the first real query is
not slowed by compilation.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from hexfault.errors import PayloadError
from hexfault.inference.bundle import Stage2Model, load_stage2
from hexfault.runtime import keys, limits, zconf
from hexfault.runtime.messages import Escalation, Stage2Reply
from hexfault.runtime.service import BLOCK, ServiceRuntime, direct, freeze_startup_objects
from hexfault.stage2.config import Stage2Config

log = logging.getLogger("hexfault.stage2")

SERVICE = "stage2"
_TEXT = zenoh.Encoding("text/plain")


class Stage2Worker:
    """Answers escalation queries; thread-safe (Zenoh may call :meth:`on_query` concurrently)."""

    def __init__(self, model: Stage2Model, runtime: ServiceRuntime, worker: str) -> None:
        self.model = model
        self.runtime = runtime
        self.worker = worker
        self._inflight = 0
        self._cv = threading.Condition()

    def warm_up(self) -> None:
        """Run the forest once so a compiled backend is ready before the first query."""
        xs = np.zeros(self.model.n_features, dtype=np.float64)
        p1 = np.full(self.model.n_classes, 1.0 / self.model.n_classes)
        self.model.decide_one(xs, p1)

    def answer(self, key: str, payload: object) -> tuple[bytes, bool]:
        """``(reply bytes, ok)`` for one escalation: a Stage2Reply, or an error text."""
        rt = self.runtime
        try:
            if payload is None:
                raise PayloadError("escalation query carries no payload")
            size = len(payload)  # type: ignore[arg-type]
            if limits.too_big(key, size):
                # Refused before decoding: a flood of big queries costs a counter, not memory.
                rt.incr("dropped_oversize")
                raise PayloadError(f"{size} bytes, over the {limits.max_payload_bytes(key)}"
                                   "-byte limit")
            esc = Escalation.from_bytes(payload)
            parsed = keys.parse_robot_key(key)
            if parsed is None or parsed != (esc.robot, keys.ESCALATION):
                raise PayloadError(f"escalation for robot {esc.robot!r} arrived on key {key!r}")
        except PayloadError as exc:
            rt.bad_input(key, exc)
            return f"bad escalation: {exc}".encode(), False
        if esc.model != self.model.model_id:
            rt.incr("model_mismatch")
            log.warning("escalation %s/%d names model %s, this worker has %s", esc.robot,
                        esc.seq, esc.model, self.model.model_id)
            return (f"model mismatch: escalation for {esc.model}, worker {self.worker} has "
                    f"{self.model.model_id}").encode(), False
        m = self.model
        if len(esc.xs) != m.n_features or len(esc.p1) != m.n_classes:
            rt.incr("dropped_bad_shape")
            rt.bad_input(key, f"escalation {esc.robot}/{esc.seq} has {len(esc.xs)} features and "
                         f"{len(esc.p1)} probabilities, model {m.model_id} wants "
                         f"{m.n_features} and {m.n_classes}")
            return (f"bad escalation: {len(esc.xs)} features and {len(esc.p1)} probabilities, "
                    f"want {m.n_features} and {m.n_classes}").encode(), False
        try:
            label, conf = self.model.decide_one(
                np.asarray(esc.xs, dtype=np.float64), np.asarray(esc.p1, dtype=np.float64)
            )
            reply = Stage2Reply(robot=esc.robot, seq=esc.seq, label=label,
                                confidence=min(max(conf, 0.0), 1.0), model=self.model.model_id,
                                worker=self.worker)
        except (ValueError, PayloadError) as exc:  # wrong widths / NaN: the sender's bug
            rt.bad_input(key, exc)
            return f"bad escalation: {exc}".encode(), False
        return reply.to_bytes(), True

    @staticmethod
    def is_escalation(key: str, payload: object) -> bool:
        """Whether a query is an escalation: exact ``hexfault/<robot>/escalation``, a payload."""
        parsed = keys.parse_robot_key(key)
        return (parsed is not None and parsed[1] == keys.ESCALATION and "*" not in key
                and payload is not None)

    def on_query(self, query: zenoh.Query) -> None:
        """Zenoh queryable callback: reply exactly once to an escalation, never raise."""
        with self._cv:
            self._inflight += 1
        try:
            key = str(query.key_expr)
            if not self.is_escalation(key, query.payload):
                self.runtime.incr("ignored_queries")  # not ours to answer: no reply at all
                return
            self.runtime.incr("received")
            data, ok = self.answer(key, query.payload)
            if ok:
                query.reply(query.key_expr, data, encoding=Stage2Reply.encoding(),
                            congestion_control=BLOCK)
                self.runtime.incr("published")
            else:
                query.reply_err(data, encoding=_TEXT)
                self.runtime.incr("replied_error")
        except Exception as exc:  # a reply that cannot be sent must not kill the worker
            self.runtime.incr("reply_failed")
            log.warning("could not reply to a query: %s", exc)
        finally:
            # Dropping the query sends the final message at once, so the querier's callback
            # completes without waiting for Python's garbage collection.
            try:
                query.drop()
            except Exception:  # noqa: BLE001 - already finalised
                pass
            with self._cv:
                self._inflight -= 1
                self._cv.notify_all()

    def drain(self, timeout_s: float) -> bool:
        """Wait until no query is being answered (True) or ``timeout_s`` passed (False)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._inflight > 0:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True


def main(config: Stage2Config) -> int:
    """Run one stage-2 worker until SIGINT/SIGTERM; returns 0 on a clean stop."""
    keys.validate_name(config.instance, "instance")
    model = load_stage2(config.model)
    zc = config.zenoh.to_config()
    with zconf.open_session(zc) as session:
        rt = ServiceRuntime(SERVICE, config.instance, session, config.health_period_s,
                            start=False, cpu_dma_latency_us=config.cpu_dma_latency_us,
                            cpu_affinity=config.cpu_affinity)
        try:
            rt.install_signal_handlers()
            worker = Stage2Worker(model, rt, config.instance)
            worker.warm_up()
            freeze_startup_objects()
            queryable = session.declare_queryable(
                keys.ALL_ESCALATION, direct(worker.on_query), complete=True
            )
            # The token goes up only once the queryable exists, so stage 1 never counts a
            # worker alive that could not answer yet.
            rt.start()
            log.info("stage-2 worker %s serving %s with model %s (%d classes)",
                     config.instance, keys.ALL_ESCALATION, model.model_id, model.n_classes)
            while not rt.stop.wait(0.2):
                rt.set("queue_depth", worker._inflight)
            rt.set_state("stopping")
            # Stop taking queries first, then let the ones in progress finish.
            queryable.undeclare()
            if not worker.drain(config.drain_timeout_s):
                log.warning("%d queries still in progress after %.1f s", worker._inflight,
                            config.drain_timeout_s)
        finally:
            rt.close()
    return 0
