"""``hexfault up`` supervises its children and checks that the router it talks to is its own:
a SIGKILLed stage-2 worker is restarted while the rest keep deciding; a second ``hexfault up``
on a port another pipeline's router holds refuses to start instead of joining it."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest
from support import PYTHON, free_port

from hexfault.cli.logeval import iter_raw, mcap_files
from hexfault.runtime import keys, messages

pytestmark = pytest.mark.slow


def _children(pid: int) -> dict[int, str]:
    """``pid``'s child processes and their command lines.

    Read from ``/proc/<pid>/task/*/children`` and each child's ``cmdline`` only: ``ps --ppid``
    reads every process's command line on the machine first, and once in a CI run (2 test
    workers) it saw no simulator for the whole 16 s run (not reproduced since).
    """
    task = Path(f"/proc/{pid}/task")
    if not task.is_dir() or not any((t / "children").exists() for t in task.iterdir()):
        out = subprocess.run(["ps", "-o", "pid=,args=", "--ppid", str(pid)],
                             capture_output=True, text=True).stdout
        return {int(line.split(None, 1)[0]): line.split(None, 1)[1]
                for line in out.strip().splitlines() if line.strip()}
    kids: dict[int, str] = {}
    for t in task.iterdir():
        try:
            pids = (t / "children").read_text().split()
        except OSError:  # the thread ended meanwhile
            continue
        for c in pids:
            try:
                raw = Path(f"/proc/{c}/cmdline").read_bytes()
            except OSError:  # the child ended meanwhile
                continue
            kids[int(c)] = raw.replace(b"\0", b" ").decode(errors="replace").strip()
    return kids


def test_a_killed_stage2_is_restarted_and_a_foreign_router_is_refused(tmp_path):
    from hexfault.cli.default_model import ensure_default_model

    model = ensure_default_model(progress=False)
    port = free_port()
    rec = tmp_path / "rec"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    up = subprocess.Popen(
        [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{port}", "--robots", "1",
         "--fault", "3@3s", "--duration", "16", "--record", str(rec), "--model", str(model),
         "--no-view"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        stage2 = None
        kids: dict[int, str] = {}
        while time.monotonic() < deadline and stage2 is None:
            assert up.poll() is None, (f"up ended before the test saw its simulator and stage 2; "
                                       f"children seen last: {kids}\n"
                                       + up.communicate()[1][-2000:])
            kids = _children(up.pid)
            if any("hexfault sim" in a or "-m hexfault --log-level WARNING sim" in a
                   for a in kids.values()):
                stage2 = next((p for p, a in kids.items() if "hexfault.stage2" in a), None)
            time.sleep(0.3)
        assert stage2 is not None, "pipeline did not come up"
        # Meanwhile a second pipeline on the same port must not join this one's router.
        other = subprocess.run(
            [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{port}", "--robots",
             "1", "--duration", "5", "--model", str(model), "--no-view", "--log-dir",
             str(tmp_path / "other")], env=env, capture_output=True, text=True, timeout=90)
        assert other.returncode != 0
        assert "is not the one this run started" in other.stderr or \
            "starting the router" in other.stderr, other.stderr[-2000:]
        time.sleep(2.0)
        killed_ns = time.time_ns()
        os.kill(stage2, signal.SIGKILL)
        _, err = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait(10)
    assert up.returncode == 0, err[-3000:]
    assert "stage2 exited with code -9; restarting it (1/5)" in err
    msgs = [m for f in mcap_files([rec]) for m in iter_raw(f)]
    decisions = [messages.Decision.from_bytes(d) for t, e, d in msgs
                 if t == keys.fault("r1") and e == "msgpack"]
    health = [messages.Health.from_bytes(d) for t, e, d in msgs
              if t == keys.health("stage1", "r1") and e == "msgpack"]
    s1 = health[-1].counters
    # Every vector decided exactly once, through the kill and the restart.
    # (> 50: seconds of decisions, whatever the machine's load does to the parts' start-up.)
    assert len(decisions) == len({d.seq for d in decisions}) == s1["received"] > 50
    # The restarted worker came back: its health after the kill, stage 1 saw it alive again
    # (its last health, written after the stage-2 restart, counts one live worker) and
    # escalations went on being decided, degraded only while no worker was there.
    workers = [messages.Health.from_bytes(d) for t, e, d in msgs
               if t == keys.health("stage2", "w1") and e == "msgpack"]
    assert any(h.t_ns > killed_ns + 1e9 and h.state == "ok" for h in workers)
    assert Counter(h.state for h in workers)["stopped"] == 1  # only the restarted one stopped
    assert s1["stage2_workers"] == 1
