"""Live pipeline tests: real processes, a real router, real Zenoh on free loopback ports.

A tiny paper-feature bundle (trained here on synthetic rows, beta high so stage 2 is asked
often) drives stage 1 and stage 2; feature vectors are published by the test itself, so the
tests control exactly what must come out. The simulator end to end is in
``test_pipeline_e2e.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import PYTHON, Router, StallMeter, start_router, stop_process, wait_for

from hexfault.inference.bundle import load_stage2
from hexfault.runtime import keys, zconf
from hexfault.runtime.messages import Decision, Escalation, Features, Health, Telemetry

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def small_model(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """A 6-tree TSRF bundle on synthetic paper features (beta 0.5: many escalations)."""
    from hexfault.cli.method import train_bundle
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=2, duration_s=6.0, sample_interval_s=0.05, seed=3)
    out = tmp_path_factory.mktemp("model") / "bundle"
    train_bundle(ds, out, n_estimators=6, beta=0.5, seed=0)
    # Held-out rows: the model is less sure of them than of its training rows.
    held_out = generate(runs_per_class=1, duration_s=6.0, sample_interval_s=0.05, seed=99)
    return out, held_out.paper


@pytest.fixture
def router_proc() -> Router:
    r = start_router()
    yield r
    stop_process(r.proc)


def _spawn(tmp_path: Path, name: str, *argv: str) -> subprocess.Popen:
    log = open(tmp_path / f"{name}.log", "ab")  # noqa: SIM115 - closed by the OS at exit
    return subprocess.Popen([PYTHON, "-m", *argv], env=ENV, stdout=log, stderr=log,
                            stdin=subprocess.DEVNULL)


def _session(endpoint: str) -> zenoh.Session:
    return zconf.open_raw(zconf.make_config(connect=[endpoint]))


def _wait_tokens(session: zenoh.Session, tokens: set[str], present: bool = True,
                 timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.ALL_ALIVE, timeout=1)
                 if r.ok is not None}
        if (tokens <= alive) if present else not (tokens & alive):
            return
        time.sleep(0.1)
    raise AssertionError(f"tokens {tokens} {'never appeared' if present else 'stayed'}")


class _Collector:
    """Decisions and health seen on the router, by key."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.decisions: list[Decision] = []
        self.health: dict[str, Health] = {}
        self.subs = [
            session.declare_subscriber(keys.ALL_FAULT, self._fault),
            session.declare_subscriber(keys.ALL_HEALTH, self._health),
        ]

    def _fault(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.decisions.append(Decision.from_bytes(s.payload))

    def _health(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.health[str(s.key_expr)] = Health.from_bytes(s.payload)

    def counters(self, service: str, instance: str) -> dict[str, int]:
        with self.lock:
            h = self.health.get(keys.health(service, instance))
        return dict(h.counters) if h else {}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _feed(session: zenoh.Session, rows: np.ndarray, seqs: range, robot: str = "r1",
          period_s: float = 0.01) -> None:
    pub = session.declare_publisher(keys.features(robot), encoding=Features.encoding())
    for i in seqs:
        f = Features(robot=robot, t=i * 0.1, seq=i, feature_set="paper",
                     values=rows[i % len(rows)].tolist(), t_ingest_ns=time.time_ns())
        pub.put(f.to_bytes())
        time.sleep(period_s)
    pub.undeclare()


def test_stage2_killed_then_replaced(small_model, router_proc, tmp_path):
    """Kill the only worker mid-run: decisions go on, degraded; a new worker: stage 2 again."""
    model, rows = small_model
    ep = router_proc.endpoint
    s1 = _spawn(tmp_path, "stage1", "hexfault.stage1", "--model", str(model), "--robot", "r1",
                "--connect", ep, "--health-period", "0.2")
    w1 = _spawn(tmp_path, "w1", "hexfault.stage2", "--model", str(model), "--connect", ep,
                "--instance", "w1")
    session = _session(ep)
    col = _Collector(session)
    try:
        _wait_tokens(session, {keys.alive("stage1", "r1"), keys.alive("stage2", "w1")})
        _feed(session, rows, range(0, 150))
        w1.send_signal(signal.SIGKILL)
        w1.wait(10)
        _wait_tokens(session, {keys.alive("stage2", "w1")}, present=False)
        _feed(session, rows, range(150, 300))
        w2 = _spawn(tmp_path, "w2", "hexfault.stage2", "--model", str(model), "--connect", ep,
                    "--instance", "w2")
        try:
            _wait_tokens(session, {keys.alive("stage2", "w2")})
            time.sleep(0.3)  # stage 1's liveliness subscriber sees the new token
            _feed(session, rows, range(300, 450))
            assert wait_for(lambda: len(col.decisions) >= 450)
        finally:
            assert stop_process(w2) == 0
        # The worker's last health, published as it stops, has its final counters (a periodic
        # one read earlier could be a reply behind).
        assert wait_for(lambda: col.health.get(keys.health("stage2", "w2")) is not None
                         and col.health[keys.health("stage2", "w2")].state == "stopped")
        c2 = col.counters("stage2", "w2")
        assert stop_process(s1) == 0
        time.sleep(0.3)
        c1 = col.counters("stage1", "r1")
    finally:
        col.close()
        session.close()
        stop_process(s1)

    by_seq = Counter(d.seq for d in col.decisions)
    assert sorted(by_seq) == list(range(450)), "every feature vector gets a decision"
    assert max(by_seq.values()) == 1, "and exactly one"
    first = [d for d in col.decisions if d.seq < 150]
    dead = [d for d in col.decisions if 150 <= d.seq < 300]
    back = [d for d in col.decisions if d.seq >= 300]
    assert sum(d.stage == 2 for d in first) > 20 and not any(d.degraded for d in first)
    # With the worker gone, whatever stage 1 would have escalated is answered degraded.
    assert not any(d.stage == 2 for d in dead)
    degraded = [d for d in dead if d.degraded]
    assert len(degraded) > 20
    assert {d.reason for d in degraded} <= {"no-stage2-worker", "stage2-timeout"}
    assert all(d.stage == 1 for d in degraded)
    assert sum(d.stage == 2 for d in back) > 20 and not any(d.degraded for d in back)
    # Counters agree with what was seen on the fault topic.
    assert c1["received"] == 450 and c1["published"] == 450
    assert c1["degraded"] == len(degraded)
    assert c1["decided_stage2"] == sum(d.stage == 2 for d in col.decisions)
    assert c1["escalated"] >= c1["decided_stage2"]
    assert c2["published"] == sum(d.stage == 2 for d in back)


def _assert_each_escalation_answered_once(decisions: list[Decision], meter: StallMeter,
                                          c1: dict[str, int],
                                          workers: list[dict[str, int]]) -> None:
    """Stage 1's counters ``c1`` and the workers': every escalation reached exactly one worker
    and came back exactly once, and none missed its 50-ms deadline unless this VM had just
    stopped (:meth:`StallMeter.unexplained`). One that timed out while the VM stood still may
    have expired before it reached any worker; on a run without a stop ``late`` is 0 and these
    are equalities."""
    assert not meter.unexplained(decisions), meter.frozen
    late = sum(d.reason == "stage2-timeout" for d in decisions)
    received = sum(w.get("received", 0) for w in workers)
    assert c1["escalated"] - late <= received <= c1["escalated"], (received, late, c1)
    assert c1["decided_stage2"] + late == c1["escalated"]
    assert c1.get("stage2_extra_replies", 0) == 0


def test_two_workers_answer_each_escalation_once(small_model, router_proc, tmp_path):
    model, rows = small_model
    ep = router_proc.endpoint
    procs = [
        _spawn(tmp_path, "stage1", "hexfault.stage1", "--model", str(model), "--robot", "r1",
               "--connect", ep, "--health-period", "0.2"),
        *(_spawn(tmp_path, w, "hexfault.stage2", "--model", str(model), "--connect", ep,
                 "--instance", w, "--health-period", "0.2") for w in ("wa", "wb")),
    ]
    session = _session(ep)
    col = _Collector(session)
    meter = StallMeter()
    try:
        _wait_tokens(session, {keys.alive("stage1", "r1"), keys.alive("stage2", "wa"),
                               keys.alive("stage2", "wb")})
        time.sleep(0.3)
        with meter:
            _feed(session, rows, range(300), period_s=0.005)
            assert wait_for(lambda: len(col.decisions) >= 300)
        time.sleep(0.6)  # one more health period of every service
        c1 = col.counters("stage1", "r1")
        ca, cb = col.counters("stage2", "wa"), col.counters("stage2", "wb")
    finally:
        col.close()
        session.close()
        codes = [stop_process(p) for p in procs]
    assert codes == [0, 0, 0]
    assert Counter(d.seq for d in col.decisions) == Counter(range(300))
    assert c1["escalated"] > 50
    _assert_each_escalation_answered_once(col.decisions, meter, c1, [ca, cb])


def test_garbage_on_every_input_key(small_model, router_proc, tmp_path):
    """Bad bytes on telemetry, features and escalation: counted, services stay up."""
    model, rows = small_model
    ep = router_proc.endpoint
    procs = {
        "featurizer": _spawn(tmp_path, "featurizer", "hexfault.featurizer", "--source",
                             "zenoh", "--robot", "r1", "--feature-set", "paper",
                             "--sample-interval", "0.1", "--connect", ep,
                             "--health-period", "0.2"),
        "stage1": _spawn(tmp_path, "stage1", "hexfault.stage1", "--model", str(model),
                         "--connect", ep, "--instance", "s1", "--health-period", "0.2"),
        "stage2": _spawn(tmp_path, "stage2", "hexfault.stage2", "--model", str(model),
                         "--connect", ep, "--instance", "w1", "--health-period", "0.2"),
    }
    session = _session(ep)
    col = _Collector(session)
    garbage = [b"", b"\xc1", b"not msgpack at all", b"\x93\x01\x02\x03",
               b"\x81\xa6schema\xb5hexfault/features/v9", os.urandom(64)]
    try:
        _wait_tokens(session, {keys.alive("featurizer", "r1"), keys.alive("stage2", "w1"),
                               keys.alive("stage1", "s1")})
        time.sleep(0.3)
        for g in garbage:
            session.put(keys.telemetry("r1"), g)
            session.put(keys.features("r1"), g)
        # Valid-looking messages with bad content: NaN is refused by the schema; a wrong
        # width, an unknown feature set, and a robot id that disagrees with its key.
        f_ok = Features(robot="r1", t=0.0, seq=1, feature_set="paper",
                        values=rows[0].tolist(), t_ingest_ns=0)
        session.put(keys.features("r2"), f_ok.to_bytes())
        wrong_width = Features(robot="r1", t=0.0, seq=2, feature_set="paper",
                               values=[0.0, 1.0], t_ingest_ns=0)
        session.put(keys.features("r1"), wrong_width.to_bytes())
        other_set = Features(robot="r1", t=0.0, seq=3, feature_set="extended",
                             values=rows[0].tolist(), t_ingest_ns=0)
        session.put(keys.features("r1"), other_set.to_bytes())
        tel = Telemetry(robot="r2", t=0.0, seq=0, x=0, y=0, z=0, vx=0, vy=0, vz=0, roll=0,
                        pitch=0, yaw=0, rollspeed=0, pitchspeed=0, yawspeed=0,
                        gait_phase=float("nan"), t_ingest_ns=0)
        session.put(keys.telemetry("r1"), tel.to_bytes())
        errors = []
        # The real model's id, so only the size or the shape is wrong: an escalation of 180
        # KB (under the router's 256 KiB, over the 64 KiB escalation limit) and one with two
        # features.
        model_id = load_stage2(model).model_id
        oversize = Escalation(robot="r1", t=0.0, seq=0, model=model_id, xs=[0.5] * 20_000,
                              p1=[1.0], t_ingest_ns=0).to_bytes()
        assert 65536 < len(oversize) < 262144
        bad_shape = Escalation(robot="r1", t=0.0, seq=0, model=model_id, xs=[0.0, 1.0],
                               p1=[1.0], t_ingest_ns=0).to_bytes()
        for g in [*garbage, Escalation(robot="r1", t=0.0, seq=0, model="nope", xs=[0.0],
                                       p1=[1.0], t_ingest_ns=0).to_bytes(), oversize, bad_shape]:
            for reply in session.get(keys.escalation("r1"), payload=g, timeout=2.0,
                                     target=zenoh.QueryTarget.BEST_MATCHING):
                errors.append(reply.err is not None)
        # Queries that are not escalations (broad gets, a get without payload) get no reply
        # from stage 2 and move none of its error counters (the totals below count only the
        # bad escalations above).
        foreign = []
        for sel, payload in [(keys.ALL, None), (keys.ALL_ESCALATION, None),
                             (keys.escalation("r1"), None)]:
            for reply in session.get(sel, payload=payload, timeout=2.0):
                foreign.append(reply.err is not None or str(reply.ok.key_expr).endswith(
                    keys.ESCALATION))
        # After all that, a good vector still gets its decision.
        _feed(session, rows, range(100, 110))
        assert wait_for(lambda: len(col.decisions) >= 10)
        time.sleep(0.6)
        cf = col.counters("featurizer", "r1")
        c1 = col.counters("stage1", "s1")
        c2 = col.counters("stage2", "w1")
        alive = {n: p.poll() is None for n, p in procs.items()}
    finally:
        col.close()
        session.close()
        codes = {n: stop_process(p) for n, p in procs.items()}
    assert all(alive.values()), alive
    assert codes == {"featurizer": 0, "stage1": 0, "stage2": 0}
    assert errors == [True] * (len(garbage) + 3), "every bad escalation gets an error reply"
    assert cf["dropped_bad_input"] == len(garbage) + 1
    assert c1["dropped_bad_input"] == len(garbage) + 1  # + the robot/key disagreement
    assert c1["dropped_mismatch"] == 2
    assert c2["dropped_bad_input"] == len(garbage) + 2 and c2["model_mismatch"] == 1
    assert c2["dropped_oversize"] == 1 and c2["dropped_bad_shape"] == 1
    assert c2["replied_error"] == len(garbage) + 3
    assert foreign == [] or not any(foreign), "stage 2 answered a query that is no escalation"
    assert c2["ignored_queries"] == 3
    assert sorted(d.seq for d in col.decisions) == list(range(100, 110))


def test_low_latency_mode_peers_with_two_workers(small_model, router_proc, tmp_path):
    """``--mode peer --cpu-dma-latency 0`` (what ``hexfault up --low-latency`` starts).

    Stage 1 and two stage-2 workers run as peers, linked directly by gossip; the feeder is a
    peer too; the decisions are read by a plain client of the router. Every vector still gets
    exactly one decision, every escalation reaches exactly one worker, and health says
    whether the latency limit took effect (root may write /dev/cpu_dma_latency, others not).
    """
    model, rows = small_model
    ep = router_proc.endpoint
    low = ["--connect", ep, "--mode", "peer", "--cpu-dma-latency", "0", "--health-period",
           "0.2"]
    procs = [
        _spawn(tmp_path, "stage1", "hexfault.stage1", "--model", str(model), "--robot", "r1",
               *low),
        *(_spawn(tmp_path, w, "hexfault.stage2", "--model", str(model), "--instance", w, *low)
          for w in ("wa", "wb")),
    ]
    session = _session(ep)
    feeder = zconf.open_raw(zconf.make_config(mode="peer", connect=[ep]))
    col = _Collector(session)
    meter = StallMeter()
    try:
        _wait_tokens(session, {keys.alive("stage1", "r1"), keys.alive("stage2", "wa"),
                               keys.alive("stage2", "wb")})
        # Gossip links the feeder to the three service peers directly.
        assert wait_for(lambda: len(list(feeder.info.peers_zid())) >= 3), \
            list(feeder.info.peers_zid())
        time.sleep(0.3)
        with meter:
            _feed(feeder, rows, range(300), period_s=0.005)
            assert wait_for(lambda: len(col.decisions) >= 300)
        time.sleep(0.6)
        c1 = col.counters("stage1", "r1")
        ca, cb = col.counters("stage2", "wa"), col.counters("stage2", "wb")
    finally:
        col.close()
        feeder.close()
        session.close()
        codes = [stop_process(p) for p in procs]
    assert codes == [0, 0, 0]
    assert Counter(d.seq for d in col.decisions) == Counter(range(300))
    assert c1["escalated"] > 50
    _assert_each_escalation_answered_once(col.decisions, meter, c1, [ca, cb])
    held = int(os.access("/dev/cpu_dma_latency", os.W_OK))
    assert c1["cpu_latency_held"] == ca["cpu_latency_held"] == held


def test_echo_list_and_latest_decision_queries(small_model, router_proc, tmp_path):
    """hexfault echo prints live decisions; echo --get reads stage 1's newest decision and
    every service's health at once; hexfault list shows the services and the live keys."""
    import json as _json

    model, rows = small_model
    ep = router_proc.endpoint
    procs = [
        _spawn(tmp_path, "stage1", "hexfault.stage1", "--model", str(model), "--connect", ep,
               "--instance", "s1", "--robot", "r7"),
        _spawn(tmp_path, "stage2", "hexfault.stage2", "--model", str(model), "--connect", ep,
               "--instance", "w1"),
    ]
    session = _session(ep)
    try:
        _wait_tokens(session, {keys.alive("stage1", "s1"), keys.alive("stage2", "w1")})
        echo = subprocess.Popen(
            [PYTHON, "-m", "hexfault", "echo", "hexfault/*/fault", "--count", "3",
             "--connect", ep, "--timeout", "60"],
            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(2.0)  # the echo process subscribes
        feeder = threading.Thread(target=_feed, args=(session, rows, range(0, 40)),
                                  kwargs={"robot": "r7", "period_s": 0.05})
        feeder.start()
        lines, err = echo.communicate(timeout=60)
        feeder.join()
        got = subprocess.run(
            [PYTHON, "-m", "hexfault", "echo", "hexfault/**", "--get", "--json", "--connect",
             ep, "--timeout", "3"], env=ENV, capture_output=True, text=True, timeout=60)
        listed = subprocess.run(
            [PYTHON, "-m", "hexfault", "list", "--json", "--wait", "1.5", "--connect", ep],
            env=ENV, capture_output=True, text=True, timeout=60)
    finally:
        session.close()
        codes = [stop_process(p) for p in procs]
    assert echo.returncode == 0, err
    out = lines.strip().splitlines()
    assert len(out) == 3 and all(x.startswith("hexfault/r7/fault [hexfault/decision/v2] ")
                                 for x in out), out
    assert "robot=r7" in out[0] and "confidence=" in out[0]
    assert got.returncode == 0, got.stderr
    replies = [_json.loads(x) for x in got.stdout.splitlines()]
    by_key = {r["key"]: r for r in replies}
    # The newest decision of r7 (the last vector fed), answered by stage 1's queryable ...
    assert by_key["hexfault/r7/fault"]["value"]["seq"] == 39
    # ... the health of every service, and no error reply from stage 2 for a broad get.
    assert {"hexfault/health/stage1/s1", "hexfault/health/stage2/w1"} <= set(by_key)
    assert "error reply" not in got.stderr
    assert listed.returncode == 0, listed.stderr
    doc = _json.loads(listed.stdout)
    names = {(s["service"], s["instance"]) for s in doc["services"]}
    assert {("stage1", "s1"), ("stage2", "w1"), ("router", "test")} <= names
    assert all(s["state"] != "?" for s in doc["services"])  # health for every service
    assert any(k["key"].startswith("hexfault/health/") for k in doc["keys"])  # 1 Hz health
    assert codes == [0, 0]
