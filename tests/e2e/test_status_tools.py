"""The operator tools around the fault state, against real processes: the example watcher's
reset and acknowledge (an unknown robot, a wildcard, a declared fault, no router at all),
``hexfault eval``'s ``--max-gap`` check, and ``hexfault replay --topic status``. (Two runs in
one folder and a split recording: ``tests/cli/test_eval.py``, on MCAP files written there.)

One short ``hexfault up`` run (cached default model, joint 3 locked at 2 s of robot time)
feeds everything; the whole file takes about 15 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from support import PYTHON, REPO, free_port, start_router, stop_process, wait_port

from hexfault.runtime import keys, messages, zconf

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
WATCH = str(REPO / "examples" / "watch_status.py")
FAULT_JOINT = 3

pytestmark = pytest.mark.slow


def _hexfault(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, "-m", "hexfault", *argv], env=ENV, capture_output=True,
                          text=True, timeout=timeout)


def _watch(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, WATCH, *argv], env=ENV, capture_output=True, text=True,
                          timeout=30)


def _up(port: int, record: Path, duration_s: float) -> subprocess.Popen[bytes]:
    """``hexfault up`` for ``duration_s`` wall seconds, recording into ``record``."""
    log = open(record.parent / f"{record.name}-up.log", "wb")  # noqa: SIM115 - child owns it
    try:
        return subprocess.Popen(
            [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{port}", "--duration",
             str(duration_s), "--fault", f"{FAULT_JOINT}@2s", "--record", str(record)],
            env=ENV, stdout=log, stderr=subprocess.STDOUT)
    finally:
        log.close()


@dataclass
class Live:
    """The first ``hexfault up`` run: its process, router endpoint and recording folder."""

    proc: subprocess.Popen[bytes]
    endpoint: str
    record: Path


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("status_tools")


@pytest.fixture(scope="module")
def live(work: Path) -> Iterator[Live]:
    from hexfault.cli.default_model import ensure_default_model

    ensure_default_model(progress=False)  # cached: `hexfault up` starts in seconds
    port = free_port()
    proc = _up(port, work / "run1", 10)
    try:
        wait_port(port, timeout=30, proc=proc)
        yield Live(proc, f"tcp/127.0.0.1:{port}", work / "run1")
        proc.wait(timeout=40)  # --duration ends it; the recording is then finished
    finally:
        stop_process(proc, sig=signal.SIGINT)  # as a user would: it stops its children too


def test_no_router_one_line_error():
    ex = _watch("--connect", f"tcp/127.0.0.1:{free_port()}", "--reset", "r1")
    assert ex.returncode == 1, ex
    assert "Traceback" not in ex.stderr and len(ex.stderr.strip().splitlines()) == 1, ex.stderr
    assert "could not reach a router at tcp/127.0.0.1:" in ex.stderr
    assert "hexfault up" in ex.stderr and "hexfault router" in ex.stderr


def test_eval_refuses_non_positive_max_gap(tmp_path: Path):
    ex = _hexfault("eval", "--max-gap", "-1", str(tmp_path))
    assert ex.returncode == 2, ex
    assert "--max-gap" in ex.stderr and "> 0 s" in ex.stderr, ex.stderr


def test_reset_of_unknown_robot_and_wildcard(live: Live):
    ex = _watch("--connect", live.endpoint, "--reset", "r9")
    assert ex.returncode == 1, ex
    assert ("no stage 1 answered the reset of hexfault/r9/status/reset (is robot r9 running? "
            "`hexfault list` shows the robots)") in ex.stderr, ex.stderr
    ex = _watch("--connect", live.endpoint, "--reset", "*")
    assert ex.returncode == 2 and "exact robot id" in ex.stderr and "wildcard" in ex.stderr, ex


def test_ack_of_a_declared_fault(live: Live):
    session = zconf.open_raw(zconf.make_config(connect=[live.endpoint]))
    declared = threading.Event()

    def on_status(sample: zenoh.Sample) -> None:
        if messages.Status.from_bytes(sample.payload).state == "fault":
            declared.set()

    sub = session.declare_subscriber(keys.status("r1"), on_status)
    try:
        assert declared.wait(20), "r1: no fault declared within 20 s"
    finally:
        sub.undeclare()
        session.close()
    ex = _watch("--connect", live.endpoint, "--ack", "r1", "--by", "pytest", "--json")
    assert ex.returncode == 0, ex
    (d,) = [json.loads(line) for line in ex.stdout.splitlines()]
    assert d["robot"] == "r1" and d["state"] == "fault" and d["joint"] == FAULT_JOINT
    assert d["latched"] and d["acknowledged"] and "acknowledged by pytest" in d["reason"]
    # The text form names who acknowledged and the state (it stays latched).
    ex = _watch("--connect", live.endpoint, "--ack", "r1", "--by", "pytest")
    assert ex.returncode == 0 and ex.stdout.startswith("ack by pytest -> r1 "), ex
    assert "ERROR fault joint 3" in ex.stdout


def test_replay_status_topic(live: Live):
    live.proc.wait(timeout=40)  # the run is over: its recording is finished
    run1 = live.record
    router = start_router()
    session = zconf.open_raw(zconf.make_config(connect=[router.endpoint]))
    got: list[messages.Status] = []
    sub = session.declare_subscriber(keys.ALL_STATUS, lambda s: got.append(
        messages.Status.from_bytes(s.payload)))
    try:
        ex = _hexfault("replay", *map(str, run1.glob("*.mcap")), "--topic", "status", "--fast",
                       "--no-progress", "--connect", router.endpoint, "--wait-matching", "3")
        assert ex.returncode == 0, ex.stderr[-2000:]
        time.sleep(0.5)
    finally:
        sub.undeclare()
        session.close()
        stop_process(router.proc)
    assert got and {s.robot for s in got} == {"r1"}
    assert any(s.state == "fault" and s.joint == FAULT_JOINT for s in got)
