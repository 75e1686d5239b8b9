"""The latched fault state in a live pipeline (real router, simulators, featurizers and stage 1
as separate processes; no stage-2 worker, so the state is shown to need only the robot side):
a locked joint ends in ``fault`` on that joint, a healthy robot stays ``ok``, a late joiner gets
the state by query, the example watcher acknowledges it (and says so when no stage 1 answers),
a reset query clears it (a wildcard one changes nothing), and a robot whose telemetry stops
goes ``stale``.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from support import PYTHON, REPO, start_router, stop_process

from hexfault.runtime import keys, messages, zconf

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
FAULT_JOINT = 3
ONSET_S = 6.0

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def default_model() -> Path:
    from hexfault.cli.default_model import ensure_default_model

    return ensure_default_model(progress=False)


def _udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Statuses:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.by_robot: dict[str, list[messages.Status]] = {}

    def __call__(self, sample: zenoh.Sample) -> None:
        st = messages.Status.from_bytes(sample.payload)
        with self.lock:
            self.by_robot.setdefault(st.robot, []).append(st)

    def latest(self, robot: str) -> messages.Status | None:
        with self.lock:
            seq = self.by_robot.get(robot) or []
            return seq[-1] if seq else None

    def states(self, robot: str) -> list[str]:
        with self.lock:
            return [s.state for s in self.by_robot.get(robot, [])]

    def count(self, robot: str) -> int:
        with self.lock:
            return len(self.by_robot.get(robot, []))

    def wait(self, robot: str, pred, timeout: float, since: int | None = None) -> messages.Status:
        """The latest status once it meets ``pred``; with ``since``, any status received after
        the first ``since`` (a state that was published and already superseded counts)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                seq = self.by_robot.get(robot, [])
                hits = [s for s in (seq[-1:] if since is None else seq[since:]) if pred(s)]
            if hits:
                return hits[0]
            time.sleep(0.05)
        raise AssertionError(f"{robot}: condition not met in {timeout} s; states "
                             f"{self.states(robot)[-20:]}")


def test_fault_state_live(default_model, tmp_path):
    router = start_router()
    procs: dict[str, subprocess.Popen] = {}
    logs = []

    def spawn(name: str, argv: list[str]) -> None:
        fh = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - closed below
        logs.append(fh)
        procs[name] = subprocess.Popen([PYTHON, *argv], env=ENV, stdout=fh, stderr=fh)

    conn = ["--connect", router.endpoint]
    session = zconf.open_raw(zconf.make_config(connect=[router.endpoint]))
    seen = _Statuses()
    sub = session.declare_subscriber(keys.ALL_STATUS, seen)
    try:
        spawn("stage1", ["-m", "hexfault.stage1", "--model", str(default_model), "--robot",
                         "r1", "--robot", "r2", *conn])
        ports = {}
        for r in ("r1", "r2"):
            ports[r] = _udp_port()
            spawn(f"fz-{r}", ["-m", "hexfault.featurizer", "--model", str(default_model),
                              "--robot", r, "--source", f"mavlink:udpin:127.0.0.1:{ports[r]}",
                              *conn])
        time.sleep(3.0)  # services up before the robots start walking
        for k, r in enumerate(("r1", "r2")):
            argv = ["-m", "hexfault", "--log-level", "WARNING", "sim", "--mavlink",
                    f"udpout:127.0.0.1:{ports[r]}", "--robot", r, "--robot-id", str(k + 1),
                    "--seed", str(k + 1), "--speed", "1"]
            if r == "r1":
                argv += ["--fault", f"{FAULT_JOINT}@{ONSET_S}s"]
            spawn(f"sim-{r}", argv)
        # The locked joint is declared, on the right joint, after the onset.
        st = seen.wait("r1", lambda s: s.state in ("fault", "unknown-fault"), timeout=40)
        assert st.state == "fault" and st.joint == FAULT_JOINT, st
        assert st.latched and st.level == "ERROR" and st.joint_mask == 1 << FAULT_JOINT
        assert st.declared_t >= ONSET_S and st.onset_t >= ONSET_S - 1.0
        assert st.top_joints[0] == FAULT_JOINT and st.evidence_features
        # A late joiner asks and gets the current state at once.
        replies = list(session.get(keys.status("r1"), timeout=5.0))
        got = [messages.Status.from_bytes(r.ok.payload) for r in replies if r.ok is not None]
        assert [(g.state, g.joint) for g in got] == [("fault", FAULT_JOINT)]
        # The example watcher (zenoh + msgpack only) prints the current state at once.
        ex = subprocess.run(
            [PYTHON, str(REPO / "examples" / "watch_status.py"), "--connect", router.endpoint,
             "--robot", "r1", "--count", "1"], capture_output=True, text=True, timeout=30)
        assert ex.returncode == 0, ex.stderr[-2000:]
        assert f"ERROR fault joint {FAULT_JOINT}" in ex.stdout and "evidence: leg" in ex.stdout
        # A wildcard reset reaches the queryable but changes nothing and gets no reply.
        assert [r for r in session.get("hexfault/*/status/reset", timeout=2.0)
                if r.ok is not None] == []
        time.sleep(0.5)
        assert seen.latest("r1").state == "fault"
        # The healthy robot: no suspect, no fault, ever (stale only before its first decision).
        assert set(seen.states("r2")) <= {"ok", "stale"}, seen.states("r2")
        assert seen.latest("r2").state == "ok"
        # Acknowledged through the example: it stays latched, and says who saw it.
        watch = [PYTHON, str(REPO / "examples" / "watch_status.py"), "--connect",
                 router.endpoint]
        ex = subprocess.run([*watch, "--ack", "r1", "--by", "pytest", "--json"],
                            capture_output=True, text=True, timeout=30)
        assert ex.returncode == 0, ex.stderr[-2000:]
        (acked,) = [json.loads(line) for line in ex.stdout.splitlines() if line.startswith("{")]
        assert acked["state"] == "fault" and acked["joint"] == FAULT_JOINT
        assert acked["latched"] and acked["acknowledged"]
        assert "acknowledged by pytest" in acked["reason"]
        # The text form names who acknowledged and the state.
        ex = subprocess.run([*watch, "--ack", "r1", "--by", "pytest"], capture_output=True,
                            text=True, timeout=30)
        assert ex.returncode == 0 and ex.stdout.startswith("ack by pytest -> r1 "), ex
        assert f"ERROR fault joint {FAULT_JOINT}" in ex.stdout, ex.stdout
        # A robot no stage 1 serves gets no reply: the example says so and exits 1 (it used to
        # print nothing and exit 0); a wildcard robot is refused before anything is sent.
        ex = subprocess.run([*watch, "--reset", "r9"], capture_output=True, text=True,
                            timeout=30)
        assert ex.returncode == 1, ex
        assert ("no stage 1 answered the reset of hexfault/r9/status/reset (is robot r9 "
                "running? `hexfault list` shows the robots)") in ex.stderr, ex.stderr
        ex = subprocess.run([*watch, "--reset", "*"], capture_output=True, text=True,
                            timeout=30)
        assert ex.returncode == 2 and "exact robot id" in ex.stderr, ex
        assert "wildcard" in ex.stderr, ex.stderr
        # An exact reset (here by the example) clears the latch; the fault may be declared
        # again later: it is real (on a loaded machine even before the example has returned,
        # so the reset's status is looked for among all received since, not only the latest).
        before_reset = seen.count("r1")
        ex = subprocess.run([*watch, "--reset", "r1", "--by", "pytest", "--json"],
                            capture_output=True, text=True, timeout=30)
        assert ex.returncode == 0, ex.stderr[-2000:]
        after = [json.loads(line) for line in ex.stdout.splitlines() if line.startswith("{")]
        assert len(after) == 1 and after[0]["state"] == "ok" and "pytest" in after[0]["reason"]
        assert seen.wait("r1", lambda s: s.reason == after[0]["reason"], timeout=3,
                         since=before_reset)
        # Telemetry stops: stale within the timeout (2 s) plus the 1 Hz clock.
        stop_process(procs.pop("sim-r1"))
        st = seen.wait("r1", lambda s: s.state == "stale", timeout=6)
        assert st.level == "STALE"
        assert seen.latest("r2").state == "ok"
    finally:
        sub.undeclare()
        session.close()
        for p in procs.values():
            stop_process(p)
        stop_process(router.proc)
        for fh in logs:
            fh.close()
