"""Unit tests of the pipeline logic without the network: stage-1 gating and its exactly-once
bookkeeping, the featurizer's per-robot emission, and the scoring of ``hexfault eval``.

Transport is replaced by small recording functions here; the same code runs over real Zenoh
in ``test_pipeline_live.py`` and ``test_pipeline_e2e.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexfault.cli.logeval import DecisionRow, TruthRow, evaluate, score_robot
from hexfault.featurizer.main import RobotStream
from hexfault.inference.bundle import load_stage1
from hexfault.runtime.messages import (
    Decision,
    Escalation,
    Features,
    Stage2Reply,
    Truth,
    decision_for,
)
from hexfault.runtime.service import ServiceRuntime
from hexfault.stage1.main import EXPIRY_GRACE_S, Gate
from hexfault.telemetry import TelemetrySample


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

    def __init__(self, model_dir: Path, theta: float | None = None, alive: bool = True):
        self.model = load_stage1(model_dir)
        if theta is not None:
            self.model.theta = theta  # force (1.0: always escalate) or forbid escalation
        self.rt = ServiceRuntime("stage1", "t", session=None, start=False)
        self.published: list[Decision] = []
        self.sent: list[tuple[Escalation, object, object]] = []
        self.alive = alive
        self.gate = Gate(self.model, self.rt, self.published.append,
                         lambda esc, on_reply, on_done: self.sent.append((esc, on_reply, on_done)),
                         lambda: self.alive, timeout_s=0.05)

    def feed(self, row: np.ndarray, seq: int = 0, robot: str = "r1", key: str | None = None,
             feature_set: str = "paper") -> None:
        f = Features(robot=robot, t=seq * 0.1, seq=seq, feature_set=feature_set,
                     values=list(map(float, row)), t_ingest_ns=123)
        self.gate.on_features(key or f"hexfault/{robot}/features", f.to_bytes())

    def reply(self, i: int, label: int = 4, conf: float = 0.9, **kw) -> None:
        esc = self.sent[i][0]
        rep = Stage2Reply(robot=esc.robot, seq=esc.seq, label=label, confidence=conf,
                          model=kw.get("model", esc.model), worker="w")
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
    rig.reply(1)  # too late: ignored
    assert [(d.seq, d.reason) for d in rig.published] == [(0, "no-stage2-worker"),
                                                          (1, "stage2-timeout")]
    assert rig.rt.counters["expired_locally"] == 1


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


def _walk(n: int, dt: float = 0.02, t0: float = 0.0, robot: str = "r1") -> list[TelemetrySample]:
    out = []
    for i in range(n):
        t = t0 + i * dt
        out.append(TelemetrySample(robot, t, i, 0.1 * t, 0.03 * math.sin(t), -0.12, 0.1, 0.0,
                                   0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, (t % 1.0)))
    return out


def test_robot_stream_emits_at_rate_in_source_time():
    rs = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    out = [rs.push(s, 1) for s in _walk(251)]
    feats = [f for f, ok in out if f is not None]
    assert all(ok for _, ok in out)
    # 5 s of 50 Hz telemetry: a vector every 0.1 s once 0.1 s of history exists.
    assert len(feats) == 50
    ts = np.array([f.t for f in feats])
    assert np.allclose(np.diff(ts), 0.1, atol=1e-6) and ts[0] == pytest.approx(0.1)
    assert all(len(f.values) == 9 and f.feature_set == "paper" for f in feats)
    # Same samples, same vectors (deterministic).
    rs2 = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    again = [f for f, _ in (rs2.push(s, 1) for s in _walk(251)) if f is not None]
    assert [f.values for f in again] == [f.values for f in feats]


def test_robot_stream_rejects_bad_samples_and_restarts():
    rs = RobotStream("r1", "paper", 0.1, rate_hz=10.0)
    walk = _walk(20)
    for s in walk:
        rs.push(s, 1)
    nan = TelemetrySample("r1", 1.0, 99, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert rs.push(nan, 1) == (None, False)
    assert rs.push(walk[-1], 1) == (None, False)  # not newer
    # A new run from t=0 (time went back more than a second) starts over, not dropped.
    for s in _walk(20, t0=5.0):
        rs.push(s, 1)
    f, ok = rs.push(_walk(1)[0], 1)
    assert ok and f is None and rs.restarts == 1


def _d(t: float, label: int, robot: str = "r1") -> DecisionRow:
    return DecisionRow(robot, t, int(t * 10), label, label != -1, 1, False)


def test_score_robot_numbers():
    truth = [TruthRow("r1", 0.0, -1, "locked", 2.0), TruthRow("r1", 2.0, 7, "locked", 2.0)]
    dec = [_d(0.1 * k, -1) for k in range(20)]  # 0.0 .. 1.9 healthy, all right
    dec[5] = _d(0.5, 3)  # one false alarm episode ...
    dec[6] = _d(0.6, 3)  # ... two decisions long
    dec += [_d(2.0, -1), _d(2.1, 2), _d(2.2, 7), _d(2.3, 7)]
    s = score_robot("r1", dec, truth)
    assert s.decisions == s.matched == 24
    assert s.correct == 18 + 2
    assert s.false_alarm_episodes == 1
    assert s.healthy_time_s == pytest.approx(1.9)
    assert s.false_alarms_per_hour == pytest.approx(3600 / 1.9)
    (o,) = s.onsets
    assert o["joint"] == 7 and o["time_to_detect_s"] == pytest.approx(0.2)
    assert o["time_to_first_alarm_s"] == pytest.approx(0.1)
    assert s.sensitivity == pytest.approx(3 / 4) and s.specificity == pytest.approx(18 / 20)


def test_evaluate_reads_a_real_mcap(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "run.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        chans = {k: w.register_channel(topic=f"hexfault/r1/{k}", message_encoding="msgpack",
                                       schema_id=0) for k in ("fault", "truth")}
        json_chan = w.register_channel(topic="hexfault/r1/fault/json", message_encoding="json",
                                       schema_id=0)

        def add(chan: int, data: bytes, t: float) -> None:
            w.add_message(chan, log_time=int(t * 1e9), data=data, publish_time=int(t * 1e9))

        add(chans["truth"], Truth(robot="r1", t=0.0, label=-1, fault_mode="locked",
                                  onset=1.0).to_bytes(), 0.0)
        add(chans["truth"], Truth(robot="r1", t=1.0, label=11, fault_mode="locked",
                                  onset=1.0).to_bytes(), 1.0)
        for k in range(20):
            t = 0.1 * k
            label = -1 if t < 1.45 else 11
            d = decision_for(label, robot="r1", t=t, seq=k, confidence=0.9, stage=1, theta=0.5,
                             model="m", t_ingest_ns=0)
            add(chans["fault"], d.to_bytes(), t)
            add(json_chan, b"{}", t)  # the Foxglove copy must not be counted
        add(chans["fault"], b"\xc1 not a decision", 2.0)
        w.finish()
    rep = evaluate([tmp_path])
    assert rep.decisions == 20 and rep.bad_payloads == 1
    assert rep.time_to_detect_s == [pytest.approx(0.5)]
    assert rep.accuracy == pytest.approx(15 / 20)  # t = 1.0 .. 1.4 still called healthy
    assert rep.false_alarm_episodes == 0
    js = rep.to_json()
    assert js["robots"][0]["onsets"][0]["joint"] == 11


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


def test_a_featurizer_for_several_robots_counts_each_robot():
    """The featurizer's per-robot counters, on a real (peer, listen-only) Zenoh session."""
    from conftest import free_port

    from hexfault.featurizer.config import FeaturizerConfig
    from hexfault.featurizer.main import Featurizer
    from hexfault.runtime import zconf

    cfg = FeaturizerConfig(feature_set="paper", sample_interval_s=0.1, rate_hz=10.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zconf.open_session(zconf.make_config(mode="peer", listen=[ep])) as session:
        rt = ServiceRuntime("featurizer", "t", session, start=False)
        fz = Featurizer(cfg, session, rt)
        for s in _walk(51):
            fz.on_sample(s, 1, "test")
        for s in _walk(26, robot="r2"):
            fz.on_sample(s, 1, "test")
        c = dict(rt.counters)
        rt.close()
    assert (c["received:r1"], c["received:r2"]) == (51, 26)
    assert c["published:r1"] == 10 and c["published:r2"] == 5
    assert c["published"] == c["published:r1"] + c["published:r2"]
