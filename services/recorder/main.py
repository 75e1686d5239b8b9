"""The recorder service: subscribe to ``hexfault/**`` and write MCAP
(:mod:`hexfault.recorder.writer`).

Samples go from the Zenoh callback into a bounded queue; the main thread drains it into the
MCAP writer, so a slow disk never blocks Zenoh's threads. A full queue drops the sample and
counts it (``dropped_queue_full``); none are expected at normal load. SIGINT/SIGTERM: stop
subscribing, drain the queue, finish the file (footer), exit 0.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import queue
import threading
import time
from pathlib import Path

import zenoh

from hexfault.errors import PayloadError
from hexfault.recorder import writer
from hexfault.recorder.config import RecorderConfig
from hexfault.runtime import keys, limits, recovery, zconf
from hexfault.runtime.messages import Decision
from hexfault.runtime.service import ServiceRuntime, install_signal_handlers

log = logging.getLogger("hexfault.recorder")

RECOVERED_AGE_S = 1.0
"""A decision received more than this long after its telemetry's ingest was recovered
(or held up): counted in ``recovered_decisions``."""


DecisionId = tuple[int, float, int]


def decision_id(d: Decision) -> DecisionId:
    """What makes a decision the same one: ``(seq, t, t_ingest_ns)``. A decision recovered
    from stage 1's cache is the same payload; the wall-clock ingest time keeps a new run of
    the pipeline (whose ``seq`` and ``t`` start again at 0) apart from an earlier one in the
    same directory."""
    return (d.seq, d.t, d.t_ingest_ns)


class RecordedDecisions:
    """The decisions already on disk, by robot: :func:`decision_id` ids kept in a small JSON file
    beside the recording (``.<prefix>-<instance>-decisions.json``), rewritten after every
    closed chunk. A recorder restarted after a crash reads it, so the decisions its
    recovering subscriber fetches again from stage 1's cache (up to ``keep`` per robot) are
    not recorded twice, while those the crash lost (the unfinished chunk) are recorded.

    A crash between closing a chunk and rewriting the file records that chunk's decisions
    again (at most ``flush_interval`` s of them). Not thread-safe: the writer thread owns it.
    """

    def __init__(self, out_dir: str | Path, prefix: str, instance: str, keep: int) -> None:
        self.path = Path(out_dir) / f".{prefix}-{instance}-decisions.json"
        self.keep = max(1, int(keep))
        self.durable: dict[str, collections.deque[DecisionId]] = {}
        self.pending: collections.deque[tuple[int, str, DecisionId]] = collections.deque()

    def load(self) -> dict[str, list[DecisionId]]:
        """What an earlier run of this recorder had on disk ({} if nothing or unreadable)."""
        try:
            data = json.loads(self.path.read_text())
            out = {str(r): [(int(i[0]), float(i[1]), int(i[2])) for i in ids]
                   for r, ids in data.items()}
        except FileNotFoundError:
            return {}
        except (OSError, ValueError, TypeError, IndexError, AttributeError) as exc:
            log.warning("ignoring %s (%s): decisions may be recorded twice", self.path, exc)
            return {}
        for robot, ids in out.items():
            self.durable[robot] = collections.deque(ids[-self.keep:], maxlen=self.keep)
        return out

    def written(self, number: int, robot: str, ident: DecisionId) -> None:
        """Decision ``ident`` was the writer's ``number``-th recorded sample."""
        self.pending.append((number, robot, ident))

    def commit(self, flushed: int) -> None:
        """The writer's first ``flushed`` samples are on disk: rewrite the file atomically
        if that takes in decisions not in it yet."""
        if not self.pending or self.pending[0][0] > flushed:
            return
        while self.pending and self.pending[0][0] <= flushed:
            _, robot, ident = self.pending.popleft()
            self.durable.setdefault(robot, collections.deque(maxlen=self.keep)).append(ident)
        tmp = self.path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({r: list(ids) for r, ids in self.durable.items()}))
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("cannot write %s: %s", self.path, exc)


def main(config: RecorderConfig) -> int:
    """Record until SIGINT/SIGTERM; 0 on a clean stop, 1 if writing failed."""
    config.validate()
    q: queue.Queue[tuple[str, str, bytes, int]] = queue.Queue(maxsize=config.queue_size)
    rec = writer.RecordingWriter(
        config.out_dir, prefix=config.prefix, max_bytes=config.max_bytes,
        max_seconds=config.max_seconds, chunk_size=config.chunk_size,
        flush_interval_s=config.flush_interval_s, json_topics=config.json_topics,
        foxglove=config.foxglove,
    )
    code = 0
    # Handlers first: a SIGTERM that arrives while the session opens still stops us cleanly.
    stop = threading.Event()
    install_signal_handlers(stop)
    with zconf.open_session(config.zenoh.to_config()) as session:
        # start=False: the liveliness token appears only once the subscriber is declared, so
        # "recorder alive" means "recording".
        rt = ServiceRuntime("recorder", config.name, session, config.health_period_s,
                            start=False, stop=stop)
        own_health = rt.health_key
        what = f"messages on {config.key}"
        rt.expect(what, config.expect_within_s)

        recover = config.recover and config.key == keys.ALL
        seen: dict[str, collections.OrderedDict[DecisionId, None]] = {}
        seen_lock = threading.Lock()
        on_disk = RecordedDecisions(config.out_dir, config.prefix, config.name,
                                    config.recover_history) if recover else None
        if on_disk is not None:
            # A restart after a crash: what the last run wrote is not recorded again when the
            # recovering subscriber fetches stage 1's cache.
            for robot, ids in on_disk.load().items():
                seen[robot] = collections.OrderedDict.fromkeys(ids)

        def on_decision(sample: zenoh.Sample) -> None:
            # The recovering subscriber: live decisions and the ones recovered after a
            # partition. Each decision (decision_id) of a robot is recorded once.
            try:
                d = Decision.from_bytes(sample.payload)
            except PayloadError:
                on_sample(sample, from_recovery=True)  # counted as not ours by the writer
                return
            with seen_lock:
                ids = seen.setdefault(d.robot, collections.OrderedDict())
                ident = decision_id(d)
                if ident in ids:
                    rt.incr("duplicate_decisions")
                    return
                ids[ident] = None
                if len(ids) > 20_000:
                    ids.popitem(last=False)
                # The advanced subscriber delivers in order, holding live samples back until
                # a gap is filled, so a recovered decision is told by its age: more than
                # RECOVERED_AGE_S after its telemetry entered hexfault (normally ~ms).
                if time.time_ns() - d.t_ingest_ns > RECOVERED_AGE_S * 1e9:
                    rt.incr("recovered_decisions")
            on_sample(sample, from_recovery=True)

        def on_miss(n: int) -> None:
            rt.incr("lost_decisions", n)
            log.error("%d decision(s) lost for good: a partition outlasted stage 1's cache", n)

        def on_sample(sample: zenoh.Sample, from_recovery: bool = False) -> None:
            # Runs on a Zenoh thread: copy out and return at once.
            now = time.time_ns()
            key = str(sample.key_expr)
            if recover and not from_recovery and limits.topic_of(key) == keys.FAULT:
                return  # the recovering subscriber records decisions
            rt.incr("received")
            if key != own_health:
                rt.seen(what)
            if limits.too_big(key, len(sample.payload)):
                # Refused before copying: a flood of big blobs must not fill the queue/memory.
                rt.incr("rejected_oversize")
                return
            try:
                q.put_nowait((key, str(sample.encoding), sample.payload.to_bytes(), now))
            except queue.Full:
                rt.incr("dropped_queue_full")

        sub: zenoh.Subscriber | None = None
        undeclared = False
        adv: tuple[object, object] | None = None

        def undeclare_adv() -> None:
            for ent in reversed(adv or ()):
                with contextlib.suppress(Exception):
                    ent.undeclare()  # type: ignore[attr-defined]

        try:
            if recover:
                for name in ("recovered_decisions", "lost_decisions", "duplicate_decisions"):
                    rt.set(name, 0)
                adv = recovery.recovering_subscriber(session, keys.ALL_FAULT, on_decision,
                                                     on_miss, config.recover_history)
            sub = session.declare_subscriber(config.key, on_sample)
            rt.start()
            log.info("recording %s into %s", config.key, config.out_dir)
            while True:
                if rt.stop.is_set() and not undeclared:
                    sub.undeclare()  # no new samples; then drain what is queued
                    undeclare_adv()
                    undeclared = True
                    rt.set_state("stopping")
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    rec.tick()
                    if on_disk is not None:
                        on_disk.commit(rec.stats.flushed_messages)
                    if undeclared:
                        break
                    continue
                if rec.write(*item):
                    rt.incr("recorded")
                    if on_disk is not None and limits.topic_of(item[0]) == keys.FAULT:
                        with contextlib.suppress(PayloadError):
                            d = Decision.from_bytes(item[2])
                            on_disk.written(rec.stats.messages, d.robot, decision_id(d))
                if on_disk is not None:
                    on_disk.commit(rec.stats.flushed_messages)
                rt.set("queue_depth", q.qsize())
                rt.set("undecodable", rec.stats.undecodable)
                for reason, n in rec.stats.rejected.items():
                    if reason != "oversize":  # counted in on_sample, before the queue
                        rt.set(f"rejected_{reason}", n)
                for topic in (keys.TELEMETRY, keys.FEATURES):
                    rt.set(f"missed_{topic}", rec.stats.missed[topic])
                rt.set("foxglove_messages", rec.stats.foxglove_messages)
                rt.set("files", len(rec.stats.files))
        except OSError as exc:
            log.error("writing the recording failed: %s", exc)
            code = 1
        except Exception:  # noqa: BLE001 - a bug must still leave a finished file behind
            log.exception("recorder failed; finishing the current file")
            code = 1
        finally:
            if sub is not None and not undeclared:
                sub.undeclare()
                undeclare_adv()
            rec.close()
            if on_disk is not None:
                on_disk.commit(rec.stats.messages)  # the footer is written: all on disk
            rt.set("files", len(rec.stats.files))
            rt.close()
    log.info("recorded %d messages (%d JSON copies, %d undecodable) into %d file(s): %s",
             rec.stats.messages, rec.stats.json_messages, rec.stats.undecodable,
             len(rec.stats.files), ", ".join(str(p) for p in rec.stats.files) or "none")
    return code
