"""MAVLink telemetry: real UDP on loopback, real .tlog files, real pymavlink decoding."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from support import StallMeter

from hexfault.errors import DataFormatError
from hexfault.runtime.mavlink import TelemetryReader
from hexfault.simulator.config import LiveSimConfig
from hexfault.simulator.live import run_live
from hexfault.simulator.mavlink_out import MavlinkSender
from hexfault.simulator.presets import run_config
from hexfault.simulator.sim import FaultSpec, simulate_run

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sim_process_sends_mavlink_at_the_requested_rate(tmp_path) -> None:
    port = _free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    truth = tmp_path / "truth.jsonl"
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "hexfault.simulator", "sim",
            "--mavlink", f"udpout:127.0.0.1:{port}", "--rate", "50", "--fault", "7@1.5s",
            "--duration", "3", "--robot-id", "7", "--truth", str(truth), "--seed", "4",
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    counts: dict[str, int] = {}
    arrivals: list[float] = []
    boot_ms: list[int] = []
    deadline = time.monotonic() + 60
    with StallMeter() as meter:
        try:
            while time.monotonic() < deadline:
                msg = rx.recv_match(blocking=True, timeout=0.5)
                if msg is None:
                    if proc.poll() is not None:
                        break
                    continue
                mtype = msg.get_type()
                counts[mtype] = counts.get(mtype, 0) + 1
                assert msg.get_srcSystem() == 7
                if mtype == "ATTITUDE":
                    arrivals.append(time.monotonic())
                    boot_ms.append(msg.time_boot_ms)
                if mtype == "HEARTBEAT":
                    assert msg.type == mavutil.mavlink.MAV_TYPE_GROUND_QUADRUPED
                if mtype == "NAMED_VALUE_FLOAT":
                    assert msg.name == "gait_ph" and 0.0 <= msg.value < 1.0
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
            rx.close()
    assert proc.returncode == 0, err
    # MAVLink 2 frames of exactly the documented messages; ground truth is not in there.
    assert set(counts) == {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT"}
    assert counts["ATTITUDE"] >= 140 and counts["LOCAL_POSITION_NED"] == counts["ATTITUDE"]
    assert counts["HEARTBEAT"] >= 3
    assert np.all(np.diff(boot_ms) == 20)  # 50 Hz in the robot's clock
    # And in real time: each sample arrives when the robot's clock says, give or take 0.3 s
    # (the old 45-55 Hz band over 3 s). Lateness is measured against the earliest arrival;
    # time this process itself was frozen just before an arrival explains that much lateness
    # (this VM sometimes stops for ~2 s, and the sim then catches up in a burst). Sending
    # unpaced makes the first sample ~3 s "late"; a sim drifting to 40 Hz makes the last 0.75 s.
    arr = np.asarray(arrivals)
    late = (arr - np.asarray(boot_ms) / 1000.0)
    late -= late.min()
    unexplained = [lk - meter.frozen_s(a - lk, a) for a, lk in zip(arr, late, strict=True)]
    worst = int(np.argmax(unexplained))
    wall_rate = (len(arr) - 1) / (arr[-1] - arr[0])
    assert unexplained[worst] <= 0.3, (worst, unexplained[worst], wall_rate, meter.frozen)
    records = [json.loads(line) for line in truth.read_text().splitlines()]
    assert records[0]["label"] == -1 and records[0]["onset"] == 1.5
    change = [r for r in records if r["label"] == 7]
    assert change and change[0]["t"] == pytest.approx(1.5)
    assert {r["robot"] for r in records} == {"robot7"}


def test_tlog_round_trips_to_the_offline_telemetry(tmp_path) -> None:
    cfg = run_config("realistic", 3, 0, seed=9, duration_s=4.0)
    tlog = tmp_path / "run.tlog"
    with MavlinkSender(None, system_id=3, tlog=tlog) as sender:
        stats = run_live(
            LiveSimConfig(run=cfg, robot="r3", speed=0.0, duration_s=4.0),
            threading.Event(),
            sender.send_sample,
            heartbeat=sender.heartbeat,
        )
    assert stats.samples == 201
    with TelemetryReader(str(tlog)) as reader:
        samples = list(reader)
        counters = dict(reader.counters)
    assert counters["bad_data"] == 0 and counters["unpaired"] == 0
    assert len(samples) == 201
    assert [s.seq for s in samples] == list(range(201))
    assert {s.robot for s in samples} == {"robot3"}
    tel = simulate_run(cfg, 4.0)
    for name in ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw",
                 "rollspeed", "pitchspeed", "yawspeed", "gait_phase"):  # fmt: skip
        got = np.array([getattr(s, name) for s in samples])
        assert np.array_equal(got, getattr(tel, name)), name


def test_reader_counts_garbage_and_keeps_going() -> None:
    port = _free_udp_port()
    reader = TelemetryReader(f"udpin:127.0.0.1:{port}", robot="rx")
    try:
        cfg = run_config("paper", 2, 0, seed=1, duration_s=1.0)
        sender = MavlinkSender(f"udpout:127.0.0.1:{port}", system_id=2)
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        got = []

        def sink(s) -> None:  # noqa: ANN001
            if s.seq % 10 == 5:
                junk.sendto(b"\xfd\x09garbage-not-mavlink" + bytes(range(40)), ("127.0.0.1", port))
            sender.send_sample(s)

        run_live(LiveSimConfig(run=cfg, speed=0.0, duration_s=1.0), threading.Event(), sink)
        deadline = time.monotonic() + 10
        while len(got) < 51 and time.monotonic() < deadline:
            s = reader.read(0.5)
            if s is not None:
                got.append(s)
        sender.close()
        junk.close()
    finally:
        reader.close()
    assert len(got) == 51
    assert reader.counters["bad_data"] > 0
    assert all(s.robot == "rx" for s in got)
    reader.close()  # idempotent


def test_reader_refuses_a_missing_file(tmp_path) -> None:
    with pytest.raises(DataFormatError):
        TelemetryReader(str(tmp_path / "nope.tlog"))


def test_fault_flag_is_validated() -> None:
    from hexfault.errors import ConfigError
    from hexfault.simulator.cli import parse_fault

    assert parse_fault("7@5s") == ((7,), 5.0)
    assert parse_fault("12@0.5") == ((12,), 0.5)
    assert parse_fault("3") == ((3,), 0.0)
    assert parse_fault("3+9@10s") == ((3, 9), 10.0)
    for bad in ("18@1s", "x@1", "7@-1s", "3+18@1s", "4+4@2s", "1+2+3@1s"):
        with pytest.raises(ConfigError):
            parse_fault(bad)
    FaultSpec(0)


def test_sigterm_stops_the_sim_cleanly(tmp_path) -> None:
    import signal

    tlog, truth = tmp_path / "live.tlog", tmp_path / "truth.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hexfault.simulator", "sim", "--tlog", str(tlog),
         "--truth", str(truth), "--speed", "5", "--fault", "2@1s"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not tlog.exists() or tlog.stat().st_size < 20000):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    with TelemetryReader(str(tlog)) as reader:
        samples = list(reader)
        assert reader.counters["bad_data"] == 0  # no half-written packet at the end
    assert len(samples) > 50
    lines = truth.read_text().splitlines()
    assert all(json.loads(line)["robot"] == "robot1" for line in lines)


def test_sim_publishes_truth_to_zenoh_for_hand_made_pipelines(tmp_path, router, zsession) -> None:
    """``hexfault sim --truth-zenoh EP``: the truth reaches hexfault/<robot>/truth (a recorder
    and hexfault eval can use it), the MAVLink side is unchanged."""
    from hexfault.runtime import keys
    from hexfault.runtime.messages import Truth

    s = zsession(router.endpoint)
    got: list[Truth] = []
    sub = s.declare_subscriber(keys.truth("hand1"),
                               lambda x: got.append(Truth.from_bytes(x.payload)))
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "hexfault", "sim", "--tlog", str(tmp_path / "t.tlog"),
             "--robot", "hand1", "--duration", "2.5", "--speed", "0", "--fault", "5@1s",
             "--truth-zenoh", router.endpoint, "--rate", "50"],
            capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        time.sleep(0.3)
    finally:
        sub.undeclare()
    assert got and got[0].label == -1 and got[0].onset == 1.0
    assert any(t.label == 5 and t.fault_mode == "locked" for t in got)
    assert {t.robot for t in got} == {"hand1"}


def test_sim_walks_rough_ground_for_as_long_as_it_runs(tmp_path) -> None:
    """``hexfault sim --terrain rough`` (the live robots of ``hexfault up --terrain rough``):
    200 s of walking takes the robot about 30 m from where it started and 22 m from the
    field's centre, far past the 12 m half-width of the data sets' height field, off which a
    robot falls. The endless field carries it."""
    tlog = tmp_path / "rough.tlog"
    proc = subprocess.run(
        [sys.executable, "-m", "hexfault", "sim", "--tlog", str(tlog), "--terrain", "rough",
         "--duration", "200", "--speed", "0", "--seed", "2"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    moves = re.search(r"rough field moved (\d+)x", proc.stderr)
    assert moves and int(moves.group(1)) >= 2, proc.stderr[-500:]
    with TelemetryReader(str(tlog)) as reader:
        samples = list(reader)
    assert len(samples) == 10001
    north = np.array([s.x for s in samples])
    east = np.array([s.y for s in samples])
    down = np.array([s.z for s in samples])
    assert max(np.abs(north).max(), np.abs(east).max()) > 15.0
    # NED z: the body 9-15 cm above the ground the whole way (it falls through without it).
    assert -0.16 < down.min() and down.max() < -0.08
    assert np.ptp(down[-2500:]) > 0.01  # and still on bumps at the end
