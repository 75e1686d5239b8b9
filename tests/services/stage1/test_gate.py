"""Stage 1 without the network: gating and its exactly-once bookkeeping.

Transport is replaced by small recording functions here; the same code runs over real Zenoh
in ``tests/e2e/``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hexfault.inference.bundle import load_stage1
from hexfault.runtime.messages import (
    Decision,
    Escalation,
    Features,
    Stage2Reply,
)
from hexfault.runtime.service import ServiceRuntime
from hexfault.stage1.main import EXPIRY_GRACE_S, Gate


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> tuple[Path, np.ndarray]:
    from hexfault.cli.method import train_bundle
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=1, duration_s=4.0, sample_interval_s=0.05, seed=5)
    out = tmp_path_factory.mktemp("m") / "bundle"
    train_bundle(ds, out, n_estimators=4, seed=0)
    return out, ds.paper


class Rig:
    """A Gate with recording stand-ins for publish / escalate / liveliness."""

    def __init__(self, model_dir: Path, theta: float | None = None, alive: bool = True,
                 workers: set[str] | None = None):
        self.model = load_stage1(model_dir)
        if theta is not None:
            self.model.theta = theta  # force (1.0: always escalate) or forbid escalation
        self.rt = ServiceRuntime("stage1", "t", session=None, start=False)
        self.published: list[Decision] = []
        self.sent: list[tuple[Escalation, object, object]] = []
        self.alive = alive
        self.gate = Gate(self.model, self.rt, self.published.append,
                         lambda esc, on_reply, on_done: self.sent.append((esc, on_reply, on_done)),
                         lambda: self.alive, timeout_s=0.05,
                         vouch=None if workers is None else workers.__contains__)

    def feed(self, row: np.ndarray, seq: int = 0, robot: str = "r1", key: str | None = None,
             feature_set: str = "paper") -> None:
        f = Features(robot=robot, t=seq * 0.1, seq=seq, feature_set=feature_set,
                     values=list(map(float, row)), t_ingest_ns=123)
        self.gate.on_features(key or f"hexfault/{robot}/features", f.to_bytes())

    def reply(self, i: int, label: int = 4, conf: float = 0.9, **kw) -> None:
        esc = self.sent[i][0]
        rep = Stage2Reply(robot=kw.get("robot", esc.robot), seq=kw.get("seq", esc.seq),
                          label=label, confidence=conf, model=kw.get("model", esc.model),
                          worker=kw.get("worker", "w"))
        self.sent[i][1](rep.to_bytes(), None)


def test_confident_vector_is_answered_by_stage1(model_dir):
    path, rows = model_dir
    rig = Rig(path, theta=0.0)
    rig.feed(rows[0], seq=7)
    assert rig.sent == []
    (d,) = rig.published
    s1 = rig.model.decide_one(rows[0])
    assert (d.seq, d.stage, d.label, d.degraded, d.t_ingest_ns) == (7, 1, s1.label, False, 123)
    assert d.confidence == pytest.approx(s1.confidence) and d.model == rig.model.model_id
    assert rig.rt.counters["published"] == 1 and rig.rt.counters["escalated"] == 0


def test_escalation_answered_by_stage2_exactly_once(model_dir):
    path, rows = model_dir
    rig = Rig(path, theta=1.0)
    rig.feed(rows[1], seq=3)
    assert rig.published == [] and len(rig.sent) == 1
    esc = rig.sent[0][0]
    assert esc.seq == 3 and len(esc.xs) == 9 and len(esc.p1) == 19
    assert sum(esc.p1) == pytest.approx(1.0)
    rig.reply(0, label=4, conf=0.8)
    rig.sent[0][2]()  # the query ends: must not add a second decision
    rig.reply(0, label=5)  # a (forbidden) second reply: ignored and counted
    (d,) = rig.published
    assert (d.stage, d.label, d.joint, d.leg, d.segment, d.degraded) == (2, 4, 4, 1, "femur",
                                                                          False)
    assert rig.rt.counters["decided_stage2"] == 1
    assert rig.rt.counters["stage2_extra_replies"] == 1
    assert rig.gate.open_escalations() == 0


@pytest.mark.parametrize(
    ("err", "reason"), [("Timeout", "stage2-timeout"), ("bad escalation: x", "stage2-error")]
)
def test_error_reply_gives_degraded_stage1_answer(model_dir, err, reason):
    path, rows = model_dir
    rig = Rig(path, theta=1.0)
    rig.feed(rows[2])
    rig.sent[0][1](None, err)
    rig.sent[0][2]()
    (d,) = rig.published
    s1 = rig.model.decide_one(rows[2])
    assert (d.stage, d.label, d.degraded, d.reason) == (1, s1.label, True, reason)
    assert rig.rt.counters["degraded"] == 1


def test_no_worker_alive_answers_at_once(model_dir):
    path, rows = model_dir
    rig = Rig(path, theta=1.0, alive=False)
    rig.feed(rows[3])
    assert rig.sent == []
    (d,) = rig.published
    assert d.degraded and d.reason == "no-stage2-worker" and d.stage == 1


def test_query_that_reached_nobody_and_local_expiry(model_dir):
    path, rows = model_dir
    rig = Rig(path, theta=1.0)
    rig.feed(rows[0], seq=0)
    rig.feed(rows[1], seq=1)
    rig.sent[0][2]()  # ended with no reply at all
    assert [d.reason for d in rig.published] == ["no-stage2-worker"]
    # The second one never hears back: expired a little after the deadline, not before.
    entry_sent = next(iter(rig.gate._pending.values())).sent
    assert rig.gate.expire(entry_sent + 0.05) == 0
    assert rig.gate.expire(entry_sent + 0.05 + EXPIRY_GRACE_S + 0.01) == 1
    rig.reply(1)  # too late (out of window): ignored and counted
    assert [(d.seq, d.reason) for d in rig.published] == [(0, "no-stage2-worker"),
                                                          (1, "stage2-timeout")]
    assert rig.rt.counters["expired_locally"] == 1
    assert rig.rt.counters["stage2_late_replies"] == 1
    assert rig.rt.counters.get("stage2_extra_replies", 0) == 0


def test_forged_replies_are_counted_and_ignored(model_dir):
    """Only a worker holding its liveliness token is believed, and only for the escalation
    it was asked; a forged reply does not decide: the real one (or the deadline) does."""
    path, rows = model_dir
    rig = Rig(path, theta=1.0, workers={"w1"})
    rig.feed(rows[0], seq=0)
    rig.reply(0, label=7, worker="evil")  # no token: not vouched for
    rig.reply(0, label=7, seq=99)  # answers another escalation
    rig.reply(0, label=7, robot="r2")
    rig.sent[0][1](b"\xc1junk", None)
    assert rig.published == [] and rig.gate.open_escalations() == 1
    assert rig.rt.counters["stage2_forged_replies"] == 4
    rig.reply(0, label=4, worker="w1")  # the real worker
    (d,) = rig.published
    assert (d.stage, d.label, d.degraded) == (2, 4, False)


def test_bad_reply_and_shutdown_drain(model_dir):
    path, rows = model_dir
    rig = Rig(path, theta=1.0)
    rig.feed(rows[0], seq=0)
    rig.feed(rows[1], seq=1)
    rig.reply(0, model="another-model")
    assert rig.published[-1].reason == "stage2-error"
    assert rig.rt.counters["stage2_bad_reply"] == 1
    assert rig.gate.finish_all() == 1
    assert [d.seq for d in rig.published] == [0, 1] and rig.gate.open_escalations() == 0


def test_bad_input_is_counted_not_decided(model_dir):
    path, rows = model_dir
    rig = Rig(path)
    rig.gate.on_features("hexfault/r1/features", b"\xc1garbage")
    rig.feed(rows[0], robot="r1", key="hexfault/r2/features")  # robot disagrees with its key
    rig.feed(rows[0][:5])  # wrong width
    rig.feed(rows[0], feature_set="extended")  # another feature set
    assert rig.published == [] and rig.sent == []
    c = rig.rt.counters
    assert (c["received"], c["dropped_bad_input"], c["dropped_mismatch"]) == (4, 2, 2)


def test_a_gate_for_several_robots_counts_each_robot(model_dir):
    """received = decided must be checkable per robot when one stage 1 serves many."""
    path, rows = model_dir
    rig = Rig(path, theta=0.0)  # robots=frozenset(): any robot, so per-robot counters
    for seq in range(3):
        rig.feed(rows[seq], seq=seq, robot="r1")
    rig.feed(rows[0], seq=0, robot="r2")
    c = rig.rt.counters
    assert (c["received:r1"], c["published:r1"], c["received:r2"], c["published:r2"]) == \
        (3, 3, 1, 1)
    assert c["received"] == c["published"] == 4
    one = Gate(rig.model, ServiceRuntime("stage1", "one", session=None, start=False),
               lambda d: None, lambda *a: None, lambda: True, robots=frozenset({"r1"}))
    f = Features(robot="r1", t=0.1, seq=1, feature_set="paper", values=list(map(float, rows[0])),
                 t_ingest_ns=1)
    one.on_features("hexfault/r1/features", f.to_bytes())
    assert not [k for k in one.rt.counters if ":" in k]  # one robot: the totals say it all
