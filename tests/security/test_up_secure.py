"""``hexfault up --secure`` end to end: the whole pipeline over mutual TLS with access control
(certificates created on the fly), the recording complete; meanwhile attackers holding robot
r2's and the viewer's real certificates (the ones ``up`` made) try to forge r1's decisions and
to impersonate a stage-2 worker, and nothing of theirs reaches the recording or stage 1."""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest
from support import PYTHON, StallMeter, free_port

from hexfault.cli.logeval import evaluate, iter_raw, mcap_files
from hexfault.runtime import keys, messages

ATTACKER = Path(__file__).with_name("attacker.py")
DURATION_S = 14.0

pytestmark = pytest.mark.slow


def test_up_secure_runs_the_pipeline_and_refuses_r2_and_the_viewer(tmp_path):
    from hexfault.cli.default_model import ensure_default_model

    model = ensure_default_model(progress=False)
    rec, pki_dir = tmp_path / "rec", tmp_path / "pki"
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    up = subprocess.Popen(
        [PYTHON, "-m", "hexfault", "up", "--secure", "--pki", str(pki_dir), "--listen",
         f"tls/127.0.0.1:{port}", "--robots", "2", "--fault", "3@4s", "--duration",
         str(DURATION_S), "--record", str(rec), "--model", str(model), "--no-view"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    attackers: dict[str, subprocess.Popen] = {}
    meter = StallMeter().start()  # when this VM stopped during the run
    try:
        deadline = time.monotonic() + 60
        while not (pki_dir / "viewer-viewer.key").exists() and time.monotonic() < deadline:
            assert up.poll() is None, up.communicate()[1][-2000:]
            time.sleep(0.2)
        time.sleep(6.0)  # into the run: the services are up and deciding
        for who in ("robot-r2", "viewer-viewer"):
            attackers[who] = subprocess.Popen(
                [PYTHON, str(ATTACKER), "--connect", f"tls/127.0.0.1:{port}", "--tls-ca",
                 str(pki_dir / "ca.crt"), "--tls-cert", str(pki_dir / f"{who}.crt"),
                 "--tls-key", str(pki_dir / f"{who}.key"), "--marker", f"ATTACK-{who}",
                 "--duration", "3"], stdout=subprocess.PIPE, text=True, env=env)
        results = {}
        for who, p in attackers.items():
            out, _ = p.communicate(timeout=40)
            results[who] = json.loads(out.strip().splitlines()[-1])
        _, err = up.communicate(timeout=90)
    finally:
        meter.stop()
        for p in [up, *attackers.values()]:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    assert up.returncode == 0, err[-3000:]
    assert "viewer-viewer.crt" in err  # the viewer certificate's paths are printed
    for who, r in results.items():
        assert r["opened"], (who, r)  # real certificates of this fleet: the session opens
        assert r["worker_queries"] == 0 and r["reset_replies"] == 0, (who, r)
    # The viewer may read decisions (hexfault/r1/fault is inside hexfault/*/fault) ...
    assert results["viewer-viewer"]["read"] > 0
    # ... r2 may not read r1's.
    assert results["robot-r2"]["read"] == 0
    msgs = [m for f in mcap_files([rec]) for m in iter_raw(f)]
    assert not [t for t, _, d in msgs if b"ATTACK-" in d], "forged payloads were recorded"
    count = Counter(t for t, e, _ in msgs if e == "msgpack")
    health = {t: messages.Health.from_bytes(d) for t, e, d in msgs
              if e == "msgpack" and t.startswith("hexfault/health/")}
    for r in ("r1", "r2"):
        s1 = health[keys.health("stage1", r)]
        # > 25: decisions flowed for seconds (a loaded machine starts the parts later).
        assert count[keys.fault(r)] == s1.counters["published"] > 25, r
        assert s1.counters.get("dropped_bad_input", 0) == 0, r  # no forged features got in
        assert count[keys.truth(r)] >= 2, r
    decisions = [messages.Decision.from_bytes(d) for t, e, d in msgs
                 if t == keys.fault("r1") and e == "msgpack"]
    assert Counter(d.stage for d in decisions)[2] > 0, "stage 2 never answered under mTLS"
    # No stage-2 deadline missed under mTLS, unless this VM had just stopped.
    assert not meter.unexplained(decisions), meter.frozen
    rep = evaluate([rec])
    assert {r.robot for r in rep.robots} == {"r1", "r2"}
