"""The scoring of ``hexfault eval``: per-robot numbers, and a real MCAP recording read back.
"""

from __future__ import annotations

import pytest

from hexfault.cli.logeval import (
    DecisionRow,
    StatusRow,
    TruthRow,
    evaluate,
    score_robot,
    score_status,
)
from hexfault.runtime.messages import (
    Truth,
    decision_for,
)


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


def test_status_episode_metrics():
    truth = [TruthRow("r1", 0.0, -1, "locked", 5.0), TruthRow("r1", 5.0, 7, "locked", 5.0)]
    dec = [_d(0.1 * k, -1 if k < 50 else 7) for k in range(100)]
    s = score_robot("r1", dec, truth)
    status = [
        StatusRow("r1", 1.0, "suspect", 3, -1.0),
        StatusRow("r1", 1.5, "fault", 3, 1.5),  # declared while healthy: a false declaration
        StatusRow("r1", 2.0, "ok", -1, -1.0),  # (reset)
        StatusRow("r1", 5.8, "suspect", 7, -1.0),
        StatusRow("r1", 6.2, "stale", 7, -1.0),  # stale does not start a new episode
        StatusRow("r1", 6.4, "suspect", 7, -1.0),
        StatusRow("r1", 6.5, "fault", 7, 6.5),
    ]
    score_status(s, status, truth)
    assert s.false_declarations == 1 and s.suspect_episodes == 2
    (o,) = s.onsets
    assert o["declared"] == "right" and o["time_to_declare_s"] == pytest.approx(1.5)
    s2 = score_robot("r1", dec, truth)
    score_status(s2, [StatusRow("r1", 6.0, "unknown-fault", -1, 6.0)], truth)
    assert s2.onsets[0]["declared"] == "unknown" and s2.false_declarations == 0
    s3 = score_robot("r1", dec, truth)
    score_status(s3, [StatusRow("r1", 6.0, "fault", 8, 6.0)], truth)
    assert s3.onsets[0]["declared"] == "wrong"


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


def test_evaluate_reports_coverage_gaps_and_bad_payloads_on_every_topic(tmp_path):
    """70 junk payloads on r1/fault, junk on r1/telemetry and a health, a 5 s hole in r1's
    decisions with 50 vectors never decided, and a recorder's refusals: all reported."""
    from mcap.writer import Writer

    from hexfault.cli.logeval import format_report
    from hexfault.runtime.messages import Health

    path = tmp_path / "run.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        ch = {k: w.register_channel(topic=k, message_encoding="msgpack", schema_id=0)
              for k in ("hexfault/r1/fault", "hexfault/r1/telemetry",
                        "hexfault/health/recorder/rec", "hexfault/health/stage1/r1")}

        def add(key: str, data: bytes, t: float) -> None:
            w.add_message(ch[key], log_time=int(t * 1e9), data=data, publish_time=int(t * 1e9))

        for k in list(range(0, 50)) + list(range(100, 150)):  # decisions 5.0 .. 9.9 s missing
            d = decision_for(-1, robot="r1", t=0.1 * k, seq=5 * k, confidence=0.9, stage=1,
                             theta=0.5, model="m", t_ingest_ns=0)
            add("hexfault/r1/fault", d.to_bytes(), 0.1 * k)
        for i in range(70):
            add("hexfault/r1/fault", b"\xc1junk" * (i % 3), 20.0)
        add("hexfault/r1/telemetry", b"not telemetry", 20.0)
        add("hexfault/health/stage1/r1", b"\x00", 20.0)
        h = Health(service="recorder", instance="rec", t_ns=1, state="ok",
                   counters={"rejected_oversize": 4, "rejected_unknown_key": 2})
        add("hexfault/health/recorder/rec", h.to_bytes(), 21.0)
        w.finish()
    rep = evaluate([path])
    (r1,) = rep.robots
    assert r1.decisions == 100
    assert r1.coverage_gaps == 1 and r1.longest_gap_s == pytest.approx(5.1)
    assert r1.missing_seq == 50
    assert rep.bad_payloads_by_topic == {"r1/fault": 70, "r1/telemetry": 1, "health": 1}
    assert rep.bad_payloads == 72
    assert rep.recorder_rejected == {"oversize": 4, "unknown_key": 2}
    text = format_report(rep)
    assert "coverage r1: 1 gap(s)" in text and "50 feature vector(s) never decided" in text
    assert "r1/fault 70" in text and "4 oversize" in text


def _write_run(path, wall0_s: float, t_range: tuple[float, float], onset: float = 1.0,
               joint: int = 11) -> None:
    """One robot's recording as the recorder writes it: truth and decisions (10 Hz, robot
    clock ``t`` in ``t_range``), received ``wall0_s`` s after the epoch plus ``t``."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        chans = {k: w.register_channel(topic=f"hexfault/r1/{k}", message_encoding="msgpack",
                                       schema_id=0) for k in ("fault", "truth")}

        def add(chan: int, data: bytes, t: float) -> None:
            ns = int((wall0_s + t) * 1e9)
            w.add_message(chan, log_time=ns, data=data, publish_time=ns)

        t0, t1 = t_range
        if t0 <= 0.0:
            add(chans["truth"], Truth(robot="r1", t=0.0, label=-1, fault_mode="locked",
                                      onset=onset).to_bytes(), 0.0)
        if t0 <= onset < t1:
            add(chans["truth"], Truth(robot="r1", t=onset, label=joint, fault_mode="locked",
                                      onset=onset).to_bytes(), onset)
        for k in range(int(round(t0 * 10)), int(round(t1 * 10))):
            t = 0.1 * k
            d = decision_for(-1 if t < onset + 0.45 else joint, robot="r1", t=t, seq=k,
                             confidence=0.9, stage=1, theta=0.5, model="m",
                             t_ingest_ns=int((wall0_s + t) * 1e9))
            add(chans["fault"], d.to_bytes(), t)
        w.finish()


def test_two_runs_in_one_folder_are_scored_apart_and_summed(tmp_path):
    # A user ran the pipeline twice into one folder: the robot clock starts again at 0.
    _write_run(tmp_path / "a.mcap", 1000.0, (0.0, 2.0))
    _write_run(tmp_path / "b.mcap", 2000.0, (0.0, 2.0))
    one = evaluate([tmp_path / "a.mcap"])
    both = evaluate([tmp_path])
    assert len(both.sessions) == 2
    (r,) = both.robots
    assert [o["session"] for o in r.onsets] == [1, 2]  # two fault episodes, not one
    assert both.decisions == 2 * one.decisions
    assert both.healthy_time_s == pytest.approx(2 * one.healthy_time_s)
    assert both.time_to_detect_s == [pytest.approx(0.5)] * 2


def test_a_run_split_over_files_is_one_run(tmp_path):
    # The recorder's --max-bytes split: the clock goes on from one file to the next.
    _write_run(tmp_path / "p1.mcap", 1000.0, (0.0, 1.2))
    _write_run(tmp_path / "p2.mcap", 1000.0, (1.2, 2.0))
    rep = evaluate([tmp_path])
    assert len(rep.sessions) == 1 and rep.warnings == []
    (r,) = rep.robots
    assert len(r.onsets) == 1 and rep.decisions == 20
    # The same decisions in two files (a copied file) are flagged, not silently counted twice.
    import shutil

    shutil.copy(tmp_path / "p2.mcap", tmp_path / "p2-copy.mcap")
    rep = evaluate([tmp_path])
    assert any("hold the same" in w for w in rep.warnings)
