"""End to end: MuJoCo hexapod with a mid-walk locked fault -> MAVLink/UDP -> featurizer ->
stage 1 -> stage 2 -> recorder, all started by ``hexfault up`` as separate processes; then
the recording is scored, checked for completeness, and replayed through a fresh pipeline,
which must give the recorded decisions again.

The model is the cached default model of ``hexfault up`` (trained on simulated data on first
use, about a minute; ``$HEXFAULT_CACHE`` chooses where it is kept).
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from support import PYTHON, StallMeter, free_port, start_router, stop_process

from hexfault.cli.logeval import evaluate, iter_raw, mcap_files
from hexfault.runtime import keys, messages, zconf

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
# Leg 1 coxa. (With the small default model, a locked femur of leg 2, joint 7, was called
# its tibia, joint 8, on this robot: a model-quality limit reported in docs/pipeline.md, not a
# pipeline property. This test is about the pipeline carrying the model's answer.)
FAULT_JOINT = 3
ONSET_S = 4.0
DURATION_S = 16.0  # wall time of the whole `hexfault up`, start-up included

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def default_model() -> Path:
    from hexfault.cli.default_model import ensure_default_model

    return ensure_default_model(progress=False)


@pytest.fixture(scope="module")
def recorded(default_model, tmp_path_factory) -> tuple[Path, StallMeter]:
    """The recording, and when this VM stopped while it was made (see StallMeter)."""
    rec = tmp_path_factory.mktemp("rec")
    port = free_port()
    with StallMeter() as meter:
        proc = subprocess.run(
            [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{port}", "--robots",
             "1", "--fault", f"{FAULT_JOINT}@{ONSET_S}s", "--duration", str(DURATION_S),
             "--record", str(rec), "--model", str(default_model), "--no-view"],
            env=ENV, capture_output=True, text=True, timeout=120,
        )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return rec, meter


@pytest.fixture(scope="module")
def recording(recorded) -> Path:
    return recorded[0]


def _messages(rec: Path) -> list[tuple[str, str, bytes]]:
    return [m for f in mcap_files([rec]) for m in iter_raw(f)]


def test_fault_named_after_onset(recorded):
    recording, meter = recorded
    rep = evaluate([recording])
    (r1,) = rep.robots
    assert r1.robot == "r1" and r1.decisions > 50
    (onset,) = r1.onsets
    assert onset["joint"] == FAULT_JOINT and onset["onset_s"] == pytest.approx(ONSET_S)
    assert onset["time_to_detect_s"] is not None and onset["time_to_detect_s"] < 3.0
    decisions = [messages.Decision.from_bytes(d) for t, e, d in _messages(recording)
                 if t == keys.fault("r1") and e == "msgpack"]
    late = [d for d in decisions if d.t >= ONSET_S + 2.0]
    early = [d for d in decisions if d.t < ONSET_S]
    assert late and early
    # The fault topic names the right joint (leg 1 coxa) once the fault has settled in ...
    assert sum(d.joint == FAULT_JOINT for d in late) / len(late) >= 0.7
    assert all(d.leg == 1 and d.segment == "coxa" for d in late if d.joint == FAULT_JOINT)
    # ... and says healthy before it.
    assert sum(not d.fault for d in early) / len(early) >= 0.7
    # No stage-2 deadline missed, unless this VM had just stopped.
    assert not meter.unexplained(decisions), meter.frozen
    # Stage 2 is part of the run: the default model escalates a fair share of samples.
    by_stage = Counter(d.stage for d in decisions)
    assert set(by_stage) <= {1, 2}, by_stage
    assert by_stage[2] > 0, (
        f"no decision with stage == 2 in the end-to-end run ({by_stage[1]} stage-1 "
        "decisions): stage 2 was never reached or never answered"
    )


def test_recording_holds_every_message(recording):
    msgs = _messages(recording)
    count = Counter(t for t, e, _ in msgs if e == "msgpack")
    last_health: dict[str, messages.Health] = {}
    for t, e, d in msgs:
        if e == "msgpack" and t.startswith("hexfault/health/"):
            last_health[t] = messages.Health.from_bytes(d)
    fz = last_health[keys.health("featurizer", "r1")]
    s1 = last_health[keys.health("stage1", "r1")]
    # Services stop before the recorder, so their final ("stopped") health is in the file.
    assert fz.state == "stopped" and s1.state == "stopped"
    # The floor only proves that data flowed (about 5 s of 50 Hz telemetry): a loaded machine
    # starts the parts later and the run has a fixed length, so it is not the expected count.
    assert count[keys.telemetry("r1")] == fz.counters["telemetry_published"] > 250
    assert count[keys.features("r1")] == fz.counters["published"]
    assert count[keys.fault("r1")] == s1.counters["published"] == s1.counters["received"]
    assert count[keys.truth("r1")] >= 2
    # Foxglove copies exist next to the exact bytes.
    assert count[keys.fault("r1")] == sum(1 for t, e, _ in msgs if t == keys.fault("r1") + "/json")


def test_every_json_channel_parses_in_foxglove(recording):
    """Foxglove/Lichtblick's JSON-Schema rules accept every JSON channel of a real recording,
    and each JSON copy is exactly its msgpack original."""
    import json

    import msgpack
    from mcap.reader import make_reader

    from hexfault.runtime.jsonschema_rules import foxglove_schema_problems

    for path in mcap_files([recording]):
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        json_channels = [c for c in summary.channels.values() if c.message_encoding == "json"]
        assert json_channels
        # The 3D scene of the robot is there, as a Foxglove well-known schema.
        scene = [c for c in summary.channels.values() if c.topic == "hexfault/scene"]
        assert scene and summary.schemas[scene[0].schema_id].name == "foxglove.SceneUpdate"
        # The fault log comes from the status topic (stage 1's fault state): its state changes
        # are in the log, as foxglove.Log, next to the status channel itself.
        assert any(c.topic == "hexfault/r1/status" for c in summary.channels.values())
        log = [c for c in summary.channels.values() if c.topic == "hexfault/log"]
        assert log and summary.schemas[log[0].schema_id].name == "foxglove.Log"
        # At least the declaration of the locked joint (a suspect step or a stale start before
        # the first decision may come before it, or not, depending on timing).
        assert summary.statistics.channel_message_counts[log[0].id] >= 1
        for c in json_channels:
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
            assert foxglove_schema_problems(schema.data, f"{c.topic} ({schema.name})") == []
    raw: dict[str, list[bytes]] = {}
    copies: dict[str, list[bytes]] = {}
    for t, e, d in _messages(recording):
        (copies if e == "json" else raw).setdefault(t, []).append(d)
    assert copies
    for topic, docs in copies.items():
        originals = raw[topic.removesuffix("/json")]
        assert [json.loads(d) for d in docs] == [msgpack.unpackb(d) for d in originals], topic


def test_replay_reproduces_decisions(recorded, default_model, tmp_path):
    recording, live_meter = recorded
    live_by_seq = {}
    for t, e, d in _messages(recording):
        if t == keys.fault("r1") and e == "msgpack":
            dec = messages.Decision.from_bytes(d)
            live_by_seq[dec.seq] = dec
    router = start_router()
    ep = router.endpoint
    logs = []

    def spawn(name: str, *argv: str) -> subprocess.Popen:
        fh = open(tmp_path / f"{name}.log", "ab")  # noqa: SIM115
        logs.append(fh)
        return subprocess.Popen([PYTHON, "-m", *argv, "--connect", ep], env=ENV, stdout=fh,
                                stderr=fh, stdin=subprocess.DEVNULL)

    procs = [
        spawn("stage2", "hexfault.stage2", "--model", str(default_model), "--instance", "w1"),
        spawn("stage1", "hexfault.stage1", "--model", str(default_model), "--robot", "r1"),
        spawn("featurizer", "hexfault.featurizer", "--model", str(default_model), "--robot",
              "r1", "--source", "zenoh"),
    ]
    replayed: dict[int, messages.Decision] = {}
    duplicates: list[int] = []
    lock = threading.Lock()

    def on_fault(s: zenoh.Sample) -> None:
        # Runs on Zenoh's thread, where a failed assert would only be logged: record, and
        # let the test body assert.
        d = messages.Decision.from_bytes(s.payload)
        with lock:
            if d.seq in replayed:
                duplicates.append(d.seq)
            replayed[d.seq] = d

    session = zconf.open_raw(zconf.make_config(connect=[ep]))
    meter = StallMeter().start()  # when this VM stopped during the replay
    try:
        sub = session.declare_subscriber(keys.fault("r1"), on_fault)
        want = {keys.alive("stage2", "w1"), keys.alive("stage1", "r1"),
                keys.alive("featurizer", "r1")}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            alive = {str(r.ok.key_expr) for r in
                     session.liveliness().get(keys.ALL_ALIVE, timeout=1) if r.ok is not None}
            if want <= alive:
                break
            time.sleep(0.1)
        time.sleep(0.3)
        files = [str(f) for f in mcap_files([recording])]
        rp = subprocess.run(
            [PYTHON, "-m", "hexfault", "replay", *files, "--topic", "telemetry", "--rate", "4",
             "--wait-matching", "10", "--no-progress", "--connect", ep],
            env=ENV, capture_output=True, text=True, timeout=60,
        )
        assert rp.returncode == 0, rp.stderr[-2000:]
        deadline = time.monotonic() + 10
        while len(replayed) < len(live_by_seq) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.3)
        sub.undeclare()
    finally:
        meter.stop()
        session.close()
        codes = [stop_process(p) for p in procs]
        stop_process(router.proc)
        for fh in logs:
            fh.close()
    assert codes == [0, 0, 0]
    assert not duplicates, f"{len(duplicates)} decisions delivered twice: seq {duplicates[:10]}"
    assert sorted(replayed) == sorted(live_by_seq)
    # A stage-2 deadline missed while this VM was stopped (live or in the replay) gives that
    # one sample stage 1's answer instead: not compared. Any other difference fails.
    stopped = ({seq for seq, d in live_by_seq.items() if live_meter.excused(d)}
               | {seq for seq, d in replayed.items() if meter.excused(d)})
    assert len(stopped) <= len(live_by_seq) // 4, (len(stopped), meter.frozen)
    for seq, live in live_by_seq.items():
        again = replayed[seq]
        if seq in stopped:
            continue
        assert (again.t, again.label, again.stage, again.confidence) == (
            live.t, live.label, live.stage, live.confidence), (seq, again, live, meter.frozen)


def test_replay_status_topic_reaches_a_status_watcher(recording):
    """``hexfault replay --topic status``: the recorded fault states, fault included, reach a
    subscriber of ``hexfault/*/status`` (a replay only publishes: it answers no query)."""
    router = start_router()
    session = zconf.open_raw(zconf.make_config(connect=[router.endpoint]))
    got: list[messages.Status] = []
    sub = session.declare_subscriber(keys.ALL_STATUS, lambda s: got.append(
        messages.Status.from_bytes(s.payload)))
    try:
        ex = subprocess.run([PYTHON, "-m", "hexfault", "replay", *map(str, mcap_files([recording])),
                             "--topic", "status", "--fast", "--no-progress", "--connect",
                             router.endpoint, "--wait-matching", "3"], env=ENV,
                            capture_output=True, text=True, timeout=60)
        assert ex.returncode == 0, ex.stderr[-2000:]
        time.sleep(0.5)
    finally:
        sub.undeclare()
        session.close()
        stop_process(router.proc)
    assert got and {s.robot for s in got} == {"r1"}
    assert any(s.state == "fault" and s.joint == FAULT_JOINT for s in got)


def test_up_stops_cleanly_on_sigint(default_model, tmp_path):
    """Ctrl-C (SIGINT to the launcher) stops every part in order: exit 0, MCAP finished."""
    import signal

    from mcap.reader import make_reader

    port = free_port()
    rec = tmp_path / "rec"
    proc = subprocess.Popen(
        [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{port}", "--robots", "1",
         "--record", str(rec), "--model", str(default_model), "--no-view"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    got = threading.Event()
    session = None
    try:
        deadline = time.monotonic() + 60
        while session is None and time.monotonic() < deadline:
            try:
                session = zconf.open_raw(zconf.make_config(connect=[f"tcp/127.0.0.1:{port}"]))
            except Exception:  # noqa: BLE001 - the router is not up yet
                time.sleep(0.2)
        assert session is not None
        sub = session.declare_subscriber(keys.ALL_FAULT, lambda s: got.set())
        assert got.wait(60), "no decision within 60 s"
        sub.undeclare()
        session.close()
        session = None
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if session is not None:
            session.close()
        # A failed check above: stop hexfault up with its router and children.
        stop_process(proc, 30.0, signal.SIGINT)
    assert proc.returncode == 0, err[-3000:]
    (f,) = mcap_files([rec])
    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()  # needs the footer: a finished file
    assert summary is not None and summary.statistics.message_count > 0


def test_featurizer_reads_a_tlog(default_model, router, tmp_path):
    """A ``.tlog`` written by the simulator goes through the MAVLink source; EOF ends it."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp = s.getsockname()[1]
    tlog = tmp_path / "r1.tlog"
    sim = subprocess.run(
        [PYTHON, "-m", "hexfault", "sim", "--mavlink", f"udpout:127.0.0.1:{udp}", "--tlog",
         str(tlog), "--speed", "0", "--duration", "6", "--robot", "r1"],
        env=ENV, capture_output=True, text=True, timeout=60,
    )
    assert sim.returncode == 0, sim.stderr[-2000:]
    health: dict[str, messages.Health] = {}
    session = zconf.open_raw(zconf.make_config(connect=[router.endpoint]))
    try:
        sub = session.declare_subscriber(
            keys.health("featurizer", "r1"),
            lambda s: health.__setitem__("h", messages.Health.from_bytes(s.payload)))
        fz = subprocess.run(
            [PYTHON, "-m", "hexfault.featurizer", "--model", str(default_model), "--robot", "r1",
             "--source", f"mavlink:{tlog}", "--connect", router.endpoint],
            env=ENV, capture_output=True, text=True, timeout=60,
        )
        time.sleep(0.3)
        sub.undeclare()
    finally:
        session.close()
    assert fz.returncode == 0, fz.stderr[-2000:]
    c = health["h"].counters
    assert health["h"].state == "stopped"
    assert c["received"] == c["telemetry_published"] == 301  # 6 s at 50 Hz, both ends
    assert c["dropped_bad_input"] == 0
    # Extended vectors need one whole gait cycle of history (about 1 s), then come at 10 Hz of
    # source time: at most 60 in 6 s, at least 30.
    assert 30 <= c["published"] <= 60
