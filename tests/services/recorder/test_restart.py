"""A recorder SIGKILLed and restarted on the same directory while stage 1's cached publisher
(its own process, 10 Hz) keeps deciding: across the two runs' files every decision is
recorded exactly once. The restarted recorder fetches stage 1's cache on joining; without
the ``.<prefix>-<instance>-decisions.json`` file of what the killed run had on disk it wrote
those decisions again (30 of 182 in benchmarks/bench_faults.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections import Counter

from support import CACHED_DECISION_PUBLISHER as PUBLISHER
from support import PYTHON, stop_process

from hexfault.runtime import keys, messages, recording

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def test_recorder_killed_and_restarted_records_each_decision_once(router, tmp_path):
    out = tmp_path / "rec"
    argv = [PYTHON, "-m", "hexfault.recorder", "--connect", router.endpoint, "--out", str(out),
            "--flush-interval", "0.2", "--log-level", "WARNING"]
    first = subprocess.Popen(argv, env=ENV)
    second = pub = None
    try:
        time.sleep(1.5)
        pub = subprocess.Popen([PYTHON, "-c", PUBLISHER, json.dumps(
            {"ep": router.endpoint, "seconds": 6.0, "tls": []})], env=ENV,
            stdout=subprocess.PIPE, text=True)
        time.sleep(3.5)
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        time.sleep(1.2)  # decisions made now are only in stage 1's cache
        second = subprocess.Popen(argv, env=ENV)
        stdout, _ = pub.communicate(timeout=60)
        published = int(stdout.strip().splitlines()[-1])
        time.sleep(1.0)
        second.send_signal(signal.SIGTERM)
        assert second.wait(20) == 0
    finally:
        for p in (pub, second, first):
            if p is not None and p.poll() is None:
                stop_process(p)
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 2, files
    ids: Counter[int] = Counter()
    health = []
    for f in files:
        for _s, ch, m in recording.iter_file(f):
            if ch.message_encoding != "msgpack":
                continue
            if ch.topic == keys.fault("r1"):
                ids[messages.Decision.from_bytes(m.data).seq] += 1
            elif ch.topic == keys.health("recorder", "recorder"):
                health.append(messages.Health.from_bytes(m.data).counters)
    assert sorted(ids) == list(range(published)), f"missing {set(range(published)) - set(ids)}"
    twice = {s: n for s, n in ids.items() if n > 1}
    assert not twice, f"{len(twice)} decisions recorded twice across the restart"
    # The restarted run did get the killed run's decisions again, and skipped them.
    assert health[-1]["duplicate_decisions"] > 0, health[-1]


def test_decisions_file_round_trip_and_a_new_run_is_not_a_duplicate(tmp_path):
    from hexfault.recorder.main import RecordedDecisions, decision_id

    def dec(seq: int, ingest: int) -> messages.Decision:
        return messages.decision_for(-1, robot="r1", t=seq * 0.1, seq=seq, confidence=0.9,
                                     stage=1, theta=0.5, model="m", t_ingest_ns=ingest)

    run1 = RecordedDecisions(tmp_path, "hexfault", "recorder", keep=3)
    for k in range(5):
        run1.written(k + 1, "r1", decision_id(dec(k, 1000 + k)))
    run1.commit(4)  # the 5th sample is not on disk yet
    again = RecordedDecisions(tmp_path, "hexfault", "recorder", keep=3).load()
    assert again == {"r1": [decision_id(dec(k, 1000 + k)) for k in (1, 2, 3)]}
    # A later pipeline run into the same directory starts seq and t at 0 again.
    assert decision_id(dec(1, 5000)) not in again["r1"]
    (tmp_path / ".hexfault-recorder-decisions.json").write_text("{not json")
    assert RecordedDecisions(tmp_path, "hexfault", "recorder", keep=3).load() == {}
