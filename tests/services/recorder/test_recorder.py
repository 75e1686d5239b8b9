"""Recorder, replay and recover with real processes, a real router and real MCAP files."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from mcap.reader import make_reader
from support import PYTHON, stop_process

from hexfault.errors import DataFormatError
from hexfault.recorder import info as mcap_info
from hexfault.recorder import repair, writer
from hexfault.runtime import keys, messages, recording
from hexfault.telemetry import TelemetrySample

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
# Test publishers block instead of dropping under a burst (Zenoh's put default is DROP).
BLOCK = zenoh.CongestionControl.BLOCK
# Runs only this area's CLI registration, so the test does not depend on other areas' commands.
CLI_SHIM = (
    "import argparse, sys\n"
    "from hexfault.recorder import cli\n"
    "p = argparse.ArgumentParser(prog='hexfault')\n"
    "cli.register(p.add_subparsers(dest='command'))\n"
    "a = p.parse_args()\n"
    "sys.exit(a.func(a))\n"
)
# The same, printing our errors the way `hexfault` does (exit 2, one line on stderr).
CLI_SHIM_CATCH = CLI_SHIM.replace(
    "sys.exit(a.func(a))\n",
    "from hexfault.errors import HexfaultError\n"
    "try:\n    sys.exit(a.func(a))\n"
    "except HexfaultError as e:\n    print('hexfault: error:', e, file=sys.stderr)\n"
    "    sys.exit(2)\n",
)


def _put(session: zenoh.Session, key: str, msg: messages.Message) -> None:
    session.put(key, msg.to_bytes(), encoding=msg.encoding(), congestion_control=BLOCK)


def _telemetry(robot: str, seq: int) -> messages.Telemetry:
    s = TelemetrySample(robot, seq * 0.02, seq, 0.01 * seq, 0.0, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0,
                        0.5, 0.0, 0.0, 0.0, (seq % 50) / 50)
    return messages.Telemetry.from_sample(s, t_ingest_ns=time.time_ns())


def _decision(robot: str, seq: int) -> messages.Decision:
    return messages.decision_for(seq % 19 - 1, robot=robot, t=seq * 0.1, seq=seq,
                                 confidence=0.8, stage=1, theta=0.6, model="m",
                                 t_ingest_ns=time.time_ns())


class Recorder:
    """A recorder subprocess plus a watcher of its health counters."""

    def __init__(self, endpoint: str, out: Path, session: zenoh.Session, *extra: str) -> None:
        self.health: list[messages.Health] = []
        self._alive = threading.Event()
        self._sub = session.declare_subscriber(
            keys.health("recorder", "recorder"),
            lambda s: self.health.append(messages.Health.from_bytes(s.payload)),
        )
        self._live = session.liveliness().declare_subscriber(
            keys.alive("recorder", "recorder"),
            lambda s: self._alive.set() if s.kind == zenoh.SampleKind.PUT else None,
            history=True,
        )
        cmd = [PYTHON, "-m", "hexfault.recorder", "--connect", endpoint, "--out", str(out),
               "--name", "recorder", "--log-level", "WARNING",
               *extra]
        self.out = out
        self.proc = subprocess.Popen(cmd, env=ENV)
        if not self._alive.wait(15):
            stop_process(self.proc)
            raise TimeoutError("recorder never became alive")

    def counter(self, name: str) -> int:
        return self.health[-1].counters.get(name, 0) if self.health else 0

    def wait_recorded(self, n: int, timeout: float = 15.0) -> None:
        """Wait for the ``recorded`` counter (its own health messages included) to reach n."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.counter("recorded") >= n:
                return
            time.sleep(0.05)
        raise TimeoutError(f"recorder recorded {self.counter('recorded')} < {n}")

    def wait_in_files(self, n: int, timeout: float = 15.0) -> None:
        """Wait until the recording's complete chunks hold ``n`` raw messages besides health
        messages (so a stop right after loses nothing still in flight). The ``recorded``
        counter also counts the recorder's own health, so reaching a count there can come
        before the last samples arrive. On a timeout the message says how many holes the
        recorder saw in the telemetry streams (samples a router dropped for it)."""
        deadline = time.monotonic() + timeout
        got = 0
        while time.monotonic() < deadline:
            try:
                got = sum(1 for f in sorted(self.out.glob("*.mcap"))
                          for _s, channel, _m in recording.iter_file(f)
                          if channel.metadata.get(recording.META_KIND) == "raw"
                          and keys.parse_service_key(channel.topic) is None)
            except DataFormatError:
                got = 0  # a file just opened: not even the magic bytes written yet
            if got >= n:
                return
            time.sleep(0.1)
        raise TimeoutError(f"the recording holds {got} of the {n} samples sent; the recorder "
                           f"counted {self.counter('missed_telemetry')} telemetry sample(s) "
                           "missing from the streams (dropped before they reached it)")

    def close(self) -> None:
        self._sub.undeclare()
        self._live.undeclare()
        stop_process(self.proc)


def _raw_messages(path: Path) -> list[tuple[str, str, bytes]]:
    out = []
    with open(path, "rb") as f:
        for _schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if channel.metadata.get(recording.META_KIND) == "raw":
                out.append((channel.topic, channel.metadata[recording.META_ENCODING], msg.data))
    return out


def _count_chunks_independently(path: Path) -> int:
    """Walk MCAP records by hand (opcode u8, length u64 LE) and count whole Chunk records."""
    data = path.read_bytes()
    pos, chunks = 8, 0
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if pos + 9 + length > len(data):
            break
        if op == 0x06:
            chunks += 1
        pos += 9 + length
    return chunks


def _published_only(items: list[tuple[str, str, bytes]]) -> list[tuple[str, str, bytes]]:
    return [i for i in items if not i[0].startswith("hexfault/health/")]


def test_record_exact_bytes_json_copies_garbage_and_sigterm(router, zsession, tmp_path):
    session = zsession(router.endpoint)
    rec = Recorder(router.endpoint, tmp_path, session, "--flush-interval", "0.2")
    try:
        sent: list[tuple[str, str, bytes]] = []

        def put(key: str, payload: bytes, encoding: zenoh.Encoding) -> None:
            session.put(key, payload, encoding=encoding, congestion_control=BLOCK)
            sent.append((key, str(encoding), payload))

        for i in range(200):
            for robot in ("r1", "r2"):
                t = _telemetry(robot, i)
                put(keys.telemetry(robot), t.to_bytes(), t.encoding())
            if i % 10 == 0:
                d = _decision("r1", i)
                put(keys.fault("r1"), d.to_bytes(), d.encoding())
        good = list(sent)
        # Not ours: recorded nowhere, counted by reason (the recorder records our schemas only).
        garbage = [b"\xc1\xc1", b"", msgpack.packb({"schema": "hexfault/telemetry/v2"}),
                   os.urandom(300)]
        for g in garbage:
            put(keys.telemetry("r1"), g, messages.Telemetry.encoding())
        put(keys.truth("r1"), b"not even msgpack", zenoh.Encoding("text/plain"))
        # A decision of r2 on r1's key, a blob far over the size limit, a foreign key.
        put(keys.fault("r1"), _decision("r2", 1).to_bytes(), messages.Decision.encoding())
        put(keys.fault("r1"), os.urandom(200_000), messages.Decision.encoding())
        put("hexfault/r1/whatever", b"x", zenoh.Encoding("text/plain"))
        put("hexfault/r1/fault", _decision("r1", 999).to_bytes(), messages.Decision.encoding())
        good.append(sent[-1])
        rec.wait_in_files(len(good))
        assert rec.proc.poll() is None, "recorder died on garbage"
        deadline = time.monotonic() + 5
        while rec.counter("rejected_undecodable") < len(garbage) + 2 and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        assert rec.counter("undecodable") == rec.counter("rejected_undecodable") == \
            len(garbage) + 2
        assert rec.counter("rejected_oversize") == 1
        assert rec.counter("rejected_unknown_key") == 1
        assert rec.counter("dropped_queue_full") == 0
        rec.proc.send_signal(signal.SIGTERM)
        assert rec.proc.wait(15) == 0
    finally:
        rec.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    recorded = _published_only(_raw_messages(files[0]))  # the seeking reader needs the footer
    # Same keys, encodings, exact bytes, in order per key; nothing else. (Decisions come
    # through their own, recovering subscriber, so the order across keys may differ.)
    def per_key(items: list[tuple[str, str, bytes]]) -> dict[str, list[tuple[str, bytes]]]:
        out: dict[str, list[tuple[str, bytes]]] = {}
        for k, e, p in items:
            out.setdefault(k, []).append((e, p))
        return out

    assert per_key(recorded) == per_key(good)
    sent = recorded  # (checked equal to what was sent, per key)
    # JSON copies: one per decodable payload on a JSON topic, equal to the decoded message.
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        json_msgs = [(c.topic, m.data) for _s, c, m in reader.iter_messages()
                     if c.message_encoding == "json" and "/health/" not in c.topic]
    decodable = [s for s in sent if messages.schema_of_encoding(s[1]) and _decodes(s[2])]
    assert len(json_msgs) == len(decodable)
    # In order per key, like the raw bytes above (the order across keys may differ).
    json_by_topic: dict[str, list[bytes]] = {}
    for topic, data in json_msgs:
        json_by_topic.setdefault(topic, []).append(data)
    sent_by_topic: dict[str, list[tuple[str, bytes]]] = {}
    for key, enc, raw in decodable:
        sent_by_topic.setdefault(key + "/json", []).append((enc, raw))
    assert json_by_topic.keys() == sent_by_topic.keys()
    for topic, datas in json_by_topic.items():
        for data, (enc, raw) in zip(datas, sent_by_topic[topic], strict=True):
            msg = messages.SCHEMAS[messages.schema_of_encoding(enc)].from_bytes(raw)
            assert json.loads(data) == msg.to_json_dict()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert json.loads(schemas["hexfault/decision/v2"].data)["$id"] == "hexfault/decision/v2"
    assert schemas["hexfault/decision/v2"].encoding == "jsonschema"


def _decodes(raw: bytes) -> bool:
    try:
        messages.decode(raw)
        return True
    except Exception:
        return False


def test_split_by_size(router, zsession, tmp_path):
    session = zsession(router.endpoint)
    rec = Recorder(router.endpoint, tmp_path, session, "--max-bytes", "20000",
                   "--chunk-size", "4096", "--no-json", "--no-foxglove")
    try:
        sent = []
        for i in range(1500):
            t = _telemetry("r1", i)
            _put(session, keys.telemetry("r1"), t)
            sent.append(t.to_bytes())
        rec.wait_in_files(len(sent))
        rec.proc.send_signal(signal.SIGINT)
        assert rec.proc.wait(15) == 0
    finally:
        rec.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3, files
    for f in files[:-1]:
        assert f.stat().st_size < 20000 + 8192  # split once over the limit (+ one chunk/footer)
    got = [d for f in files for topic, _e, d in _raw_messages(f) if topic.endswith("telemetry")]
    assert got == sent
    assert all(mcap_info.info(f).finished for f in files)


def test_sigkill_then_recover_gives_every_complete_chunk(router, zsession, tmp_path):
    session = zsession(router.endpoint)
    rec = Recorder(router.endpoint, tmp_path, session, "--flush-interval", "0.2",
                   "--chunk-size", "8192", "--no-json")
    sent = []
    try:
        for i in range(600):
            t = _telemetry("r1", i)
            _put(session, keys.telemetry("r1"), t)
            sent.append(t.to_bytes())
        rec.wait_recorded(600)
        time.sleep(0.8)  # > flush interval: everything so far is in complete chunks
        for i in range(600, 650):
            t = _telemetry("r1", i)
            _put(session, keys.telemetry("r1"), t)
            sent.append(t.to_bytes())
        rec.wait_recorded(650)
        rec.proc.send_signal(signal.SIGKILL)
        rec.proc.wait(10)
    finally:
        rec.close()
    [broken] = sorted(tmp_path.glob("*.mcap"))
    with open(broken, "rb") as f, pytest.raises(Exception):  # noqa: B017 - no footer
        list(make_reader(f).iter_messages())
    fixed = tmp_path / "fixed.mcap.out"
    report = repair.recover(broken, fixed)
    assert not report.finished
    assert report.complete_chunks == _count_chunks_independently(broken)
    got = [d for topic, _e, d in _raw_messages(fixed) if topic.endswith("telemetry")]
    assert 600 <= len(got) <= 650
    assert got == sent[: len(got)]  # a prefix, identical bytes
    # The CLI entry point gives the same counts.
    out = subprocess.run(
        [PYTHON, "-c", CLI_SHIM, "mcap", "recover", str(broken), "-o", str(tmp_path / "cli.out"),
         "--json"], env=ENV, capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["messages"] == report.messages


def test_replay_publishes_identical_bytes(router, zsession, tmp_path):
    session = zsession(router.endpoint)
    rec = Recorder(router.endpoint, tmp_path / "rec", session, "--flush-interval", "0.2")
    sent: dict[str, list[bytes]] = {"r1": [], "r2": []}
    try:
        for i in range(50):
            for robot in ("r1", "r2"):
                t = _telemetry(robot, i)
                session.put(keys.telemetry(robot), t.to_bytes(), encoding=t.encoding(),
                            congestion_control=BLOCK)
                sent[robot].append(t.to_bytes())
            d = _decision("r1", i)
            session.put(keys.fault("r1"), d.to_bytes(), encoding=d.encoding(),
                        congestion_control=BLOCK)
            time.sleep(0.01)  # ~0.5 s of recording: original timing is observable
        rec.wait_recorded(150)
        rec.proc.send_signal(signal.SIGTERM)
        assert rec.proc.wait(15) == 0
    finally:
        rec.close()
    [log] = sorted((tmp_path / "rec").glob("*.mcap"))

    got: list[tuple[str, str, bytes]] = []
    arrivals: list[float] = []
    sub = session.declare_subscriber(
        "hexfault/*/telemetry",
        lambda s: (got.append((str(s.key_expr), str(s.encoding), s.payload.to_bytes())),
                   arrivals.append(time.monotonic())),
    )
    try:
        def run(*flags: str) -> float:
            got.clear()
            arrivals.clear()
            t0 = time.monotonic()
            p = subprocess.run([PYTHON, "-m", "hexfault.recorder.replay", str(log),
                                "--connect", router.endpoint, "--no-progress", *flags],
                               env=ENV, capture_output=True, text=True, timeout=60)
            assert p.returncode == 0, p.stderr
            time.sleep(0.3)
            return time.monotonic() - t0

        run("--fast")
        assert [g[2] for g in got if g[0] == keys.telemetry("r1")] == sent["r1"]
        assert [g[2] for g in got if g[0] == keys.telemetry("r2")] == sent["r2"]
        assert {g[1] for g in got} == {str(messages.Telemetry.encoding())}

        run("--fast", "--robot", "r2")
        assert [g[2] for g in got] == sent["r2"]

        # Original timing: the recording spans >= 0.5 s; at --rate 0.5 replay takes >= 1 s.
        span = _telemetry_span_s(log)
        assert span >= 0.45
        run("--rate", "0.5")
        assert len(got) == 100
        # First to last arrival: the recorded span stretched by 1/rate (minus scheduling jitter).
        assert arrivals[-1] - arrivals[0] >= 2 * span * 0.9

        # --loop replays until SIGINT, which stops it cleanly (exit 0).
        got.clear()
        p = subprocess.Popen([PYTHON, "-m", "hexfault.recorder.replay", str(log), "--loop",
                              "--rate", "4", "--connect", router.endpoint, "--no-progress"],
                             env=ENV, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 20
        while len(got) < 250 and time.monotonic() < deadline:
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _out, err = p.communicate(timeout=15)
        assert p.returncode == 0, err
        assert len(got) >= 250  # more than two passes of 100
        assert [g[2] for g in got[:100]] == [g[2] for g in got[100:200]]
    finally:
        sub.undeclare()


def test_bad_files_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not mcap")
    for argv in (["mcap", "info", str(junk)], ["mcap", "recover", str(junk), "-o",
                                                 str(tmp_path / "o.mcap")],
                 ["mcap", "info", str(tmp_path / "missing.mcap")]):
        p = subprocess.run([PYTHON, "-c", CLI_SHIM_CATCH, *argv], env=ENV,
                           capture_output=True, text=True)
        assert p.returncode == 2, (argv, p.stderr)
        assert "error:" in p.stderr and "Traceback" not in p.stderr
    # An MCAP cut inside its first chunk: info and recover report zero complete chunks.
    w = writer.RecordingWriter(tmp_path / "w", chunk_size=1 << 20)
    for i in range(100):
        t = _telemetry("r1", i)
        w.write(keys.telemetry("r1"), str(t.encoding()), t.to_bytes(), time.time_ns())
    path = w.current_path
    w.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:200])
    fi = mcap_info.info(cut)
    assert (fi.finished, fi.messages, fi.chunks) == (False, 0, 0)
    report = repair.recover(cut, tmp_path / "cut-fixed.mcap")
    assert (report.messages, report.complete_chunks) == (0, 0)
    assert mcap_info.info(tmp_path / "cut-fixed.mcap").finished


def _telemetry_span_s(path: Path) -> float:
    """Receive-time span of the telemetry channels only (what a default replay publishes)."""
    times = [m.log_time for _s, c, m in recording.iter_file(path)
             if c.topic.endswith("/telemetry")]
    return (max(times) - min(times)) / 1e9


def _status_map(robot: str, seq: int, level: str, change: bool) -> bytes:
    """A ``hexfault/status/v1`` payload (the message stage 1 publishes)."""
    from hexfault.runtime.messages import Status

    ok = level == "OK"
    return Status(
        robot=robot, seq=seq, t=seq * 1.0,
        state={"OK": "ok", "WARN": "suspect", "ERROR": "fault"}[level], level=level,
        joint=-1 if ok else 4, leg="" if ok else "L2", segment="" if ok else "femur",
        joint_mask=0 if level != "ERROR" else 1 << 4, onset_t=-1.0, declared_t=-1.0,
        confidence=0.9, p_healthy=0.1, latched=level == "ERROR", acknowledged=False,
        auto_clear_s=0.0, reason=f"state {level} #{seq}", change=change, novelty=0.3,
        decisions=seq, top_joints=[], top_p=[], evidence_leg="", evidence_features=[],
        evidence_z=[], evidence_phase=[], model="m", t_pub_ns=1).to_bytes()


def test_recording_has_the_foxglove_scene_and_fault_log(router, zsession, tmp_path):
    """Real recorder: telemetry/decisions give a foxglove.SceneUpdate per robot, status
    changes (only changes) a foxglove.Log; both decode with the schemas in the file."""
    from support import decode_protobuf

    from hexfault.runtime import foxglove_view

    session = zsession(router.endpoint)
    rec = Recorder(router.endpoint, tmp_path, session)
    status_enc = zenoh.Encoding("application/msgpack").with_schema("hexfault/status/v1")
    try:
        for i in range(30):
            _put(session, keys.telemetry("r1"), _telemetry("r1", i))
            _put(session, keys.fault("r1"), _decision("r1", i))
            time.sleep(0.02)
        for seq, (level, change) in enumerate([("WARN", True), ("WARN", False),
                                               ("ERROR", True), ("OK", True)]):
            session.put("hexfault/r1/status", _status_map("r1", seq, level, change),
                        encoding=status_enc, congestion_control=BLOCK)
        session.put("hexfault/r1/status", b"\xc1", encoding=status_enc)  # counted, no crash
        rec.wait_recorded(65)
        rec.proc.send_signal(signal.SIGINT)
        assert rec.proc.wait(15) == 0
    finally:
        rec.close()
    (path,) = tmp_path.glob("*.mcap")
    logs, scenes = [], []
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            if channel.topic in (foxglove_view.LOG_TOPIC, foxglove_view.SCENE_TOPIC):
                assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
                d = decode_protobuf(schema.name, schema.data, msg.data)
                (logs if schema.name == "foxglove.Log" else scenes).append(d)
    assert [(d["level"], d["message"], d["name"]) for d in logs] == [
        ("WARNING", "state WARN #0", "hexfault/r1/status"),
        ("ERROR", "state ERROR #2", "hexfault/r1/status"),
        ("INFO", "state OK #3", "hexfault/r1/status")]
    assert len(scenes) >= 4 and {e["id"] for s in scenes for e in s["entities"]} == {"r1"}
    # The raw status bytes are recorded as they came, like any sample.
    # The four states are recorded; the junk one is counted (rejected_undecodable), not kept.
    assert sum(t == "hexfault/r1/status" for t, _e, _d in _raw_messages(path)) == 4


def test_writer_counts_and_reports_holes_in_a_stream(tmp_path, caplog, monkeypatch):
    """Samples missing from a robot's regular telemetry are counted by robot-time holes and
    said in a warning (rate-limited per stream); jitter and a restarted source are not."""
    w = writer.RecordingWriter(tmp_path, foxglove=False, json_topics=())
    clock = [1000.0]
    monkeypatch.setattr(writer.time, "monotonic", lambda: clock[0])

    def put(robot: str, seq: int) -> None:
        t = _telemetry(robot, seq)
        assert w.write(keys.telemetry(robot), str(t.encoding()), t.to_bytes(), time.time_ns())

    with caplog.at_level("WARNING", logger="hexfault.recorder"):
        for seq in [*range(0, 10), *range(22, 30)]:  # 12 samples of r1 never arrive
            put("r1", seq)
        for seq in range(0, 30):
            put("r2", seq)  # r2 complete
        assert w.stats.missed["telemetry"] == 12
        warned = [r.getMessage() for r in caplog.records]
        assert len(warned) == 1 and "r1/telemetry: 12 sample(s) missing" in warned[0]
        for seq in [*range(30, 35), *range(39, 44)]:  # 4 more, within the interval: counted
            put("r1", seq)
        assert w.stats.missed["telemetry"] == 16 and len(caplog.records) == 1
        clock[0] += writer.MISSED_LOG_INTERVAL_S
        for seq in range(48, 50):  # 4 more, after the interval: one warning with 8
            put("r1", seq)
        assert w.stats.missed["telemetry"] == 20
        assert len(caplog.records) == 2
        assert "r1/telemetry: 8 sample(s)" in caplog.records[-1].getMessage()
        for seq in range(0, 5):  # the source restarted: time goes back, nothing missing
            put("r1", seq)
        assert w.stats.missed["telemetry"] == 20
    w.close()
