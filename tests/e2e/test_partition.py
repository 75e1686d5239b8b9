"""No decision lost across a partition: a robot-side publisher of decisions (stage 1's own
publisher, :func:`hexfault.runtime.recovery.cached_publisher`, in its own process) keeps
deciding while the edge router is SIGKILLed and, 2 s later, restarted on the same port; the
recorder process recovers every decision it missed from the publisher's cache once the link
heals, each exactly once, and counts them. Run in the lab profile and in the secure profile
(mutual TLS, the rendered access control, which must let the recovery through)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from support import CACHED_DECISION_PUBLISHER as PUBLISHER
from support import PYTHON, free_port, outage_profile, stop_process, wait_port

from hexfault.cli.logeval import iter_raw, mcap_files
from hexfault.runtime import keys, messages

pytestmark = pytest.mark.slow



def _router(argv: list[str], port: int, log) -> subprocess.Popen:
    p = subprocess.Popen([PYTHON, "-m", "hexfault.router", *argv, "--log-level", "WARNING"],
                         stdout=log, stderr=log)
    wait_port(port, proc=p)
    return p


@pytest.mark.parametrize("secure", [False, True], ids=["lab", "secure"])
def test_decisions_made_during_a_router_outage_reach_the_recording(tmp_path, secure):
    port = free_port()
    proto = "tls" if secure else "tcp"
    ep = f"{proto}/127.0.0.1:{port}"
    prof = outage_profile(ep, tmp_path, secure)
    router_argv, tls_of = prof.router_argv, prof.tls
    log = open(tmp_path / "router.log", "ab")  # noqa: SIM115 - closed below
    router = _router(router_argv, port, log)
    rec_dir = tmp_path / "rec"
    rec_argv = [PYTHON, "-m", "hexfault.recorder", "--connect", ep, "--out", str(rec_dir),
                "--flush-interval", "0.2", "--connect-timeout", "10", "--log-level", "WARNING",
                *prof.recorder_flags()]
    recorder = subprocess.Popen(rec_argv, stderr=log)
    publisher = None
    try:
        time.sleep(2.0)
        publisher = subprocess.Popen(
            [PYTHON, "-c", PUBLISHER, json.dumps({"ep": ep, "seconds": 9.0,
                                                  "tls": tls_of["robot"]})],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(4.0)
        router.send_signal(signal.SIGKILL)  # the link fails for everyone
        router.wait(5)
        dead_ns = time.time_ns()
        time.sleep(2.0)
        restart_ns = time.time_ns()  # until now no router ran: nothing could pass live
        router = _router(router_argv, port, log)  # back on the same port
        out, err = publisher.communicate(timeout=60)
        assert publisher.returncode == 0, err[-2000:]
        published = int(out.strip().splitlines()[-1])
        time.sleep(1.0)
        recorder.send_signal(signal.SIGTERM)
        assert recorder.wait(20) == 0
    finally:
        for p in (publisher, recorder, router):
            if p is not None and p.poll() is None:
                stop_process(p)
        log.close()
    msgs = [m for f in mcap_files([rec_dir]) for m in iter_raw(f)]
    decisions = [messages.Decision.from_bytes(d) for t, e, d in msgs
                 if t == keys.fault("r1") and e == "msgpack"]
    seqs = [d.seq for d in decisions]
    health = [messages.Health.from_bytes(d).counters for t, e, d in msgs
              if t == keys.health("recorder", "recorder") and e == "msgpack"]
    rc = health[-1]
    missing = sorted(set(range(published)) - set(seqs))
    assert len(seqs) == len(set(seqs)), "a decision was recorded twice"
    assert missing == [], f"{len(missing)} of {published} decisions lost: {missing[:10]}, {rc}"
    # Those made while no router ran (about 15 up to 0.5 s before the restart; fewer if this
    # VM stopped then) can only have come back by recovery. The 0.5 s: a decision stamped just
    # before the restart may be put, and pass live, once the new router is up.
    during = sum(dead_ns <= d.t_decided_ns <= restart_ns - 500_000_000 for d in decisions)
    assert during >= 3, during
    assert rc["recovered_decisions"] >= during and rc["lost_decisions"] == 0, (during, rc)
    print(f"\n{'secure' if secure else 'lab'}: published {published}, recorded {len(seqs)}, "
          f"made with no router {during}, recovered {rc['recovered_decisions']}, "
          f"lost {rc['lost_decisions']}", file=sys.stderr)
