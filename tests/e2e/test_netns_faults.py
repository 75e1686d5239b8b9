"""A robot cut off from the edge for 30 s, in network namespaces: the robot-side decision
publisher (stage 1's cached publisher, its own process) runs in its own namespace joined to
the edge's by a veth pair the test creates; the edge router and the recorder run in this
one. The link goes down for 30 s and comes back: every decision made meanwhile reaches the
edge recording after the link heals, exactly once, within the cache's bound (600 decisions).
Skipped (with the reason) when not root or without ``ip netns``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest
from support import CACHED_DECISION_PUBLISHER as PUBLISHER
from support import PYTHON, free_port, stop_process, wait_port

from hexfault.cli.logeval import iter_raw, mcap_files
from hexfault.runtime import keys, messages

pytestmark = pytest.mark.slow
LINK_DOWN_S = 30.0



def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def robot_netns():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and ip netns to put the robot in its own network namespace")
    pid = os.getpid()
    ns, veth, peer = f"hxrob{pid}", f"hxr{pid % 100000}", f"hxs{pid % 100000}"
    net = f"10.{150 + pid % 50}.{(pid // 50) % 250}"
    try:
        _ip("netns", "add", ns)
        _ip("link", "add", veth, "type", "veth", "peer", "name", peer)
        _ip("link", "set", peer, "netns", ns)
        _ip("addr", "add", f"{net}.1/30", "dev", veth)
        _ip("link", "set", veth, "up")
        _ip("netns", "exec", ns, "ip", "addr", "add", f"{net}.2/30", "dev", peer)
        _ip("netns", "exec", ns, "ip", "link", "set", peer, "up")
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
    except (subprocess.CalledProcessError, OSError) as exc:
        subprocess.run(["ip", "link", "del", veth], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create the robot's network namespace: {exc}")
    try:
        yield ns, veth, f"{net}.1"
    finally:
        subprocess.run(["ip", "link", "del", veth], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_link_down_30s_then_up_loses_no_decision(tmp_path, robot_netns):
    ns, veth, edge_ip = robot_netns
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    log = open(tmp_path / "edge.log", "ab")  # noqa: SIM115 - closed below
    router = subprocess.Popen([PYTHON, "-m", "hexfault.router", "--listen",
                               f"tcp/127.0.0.1:{port}", "--listen", f"tcp/{edge_ip}:{port}",
                               "--log-level", "WARNING"], env=env, stdout=log, stderr=log)
    rec_dir = tmp_path / "rec"
    recorder = publisher = None
    try:
        wait_port(port, proc=router)
        recorder = subprocess.Popen(
            [PYTHON, "-m", "hexfault.recorder", "--connect", f"tcp/127.0.0.1:{port}", "--out",
             str(rec_dir), "--flush-interval", "0.2", "--log-level", "WARNING"],
            env=env, stdout=log, stderr=log)
        time.sleep(2.0)
        seconds = 4.0 + LINK_DOWN_S + 10.0
        publisher = subprocess.Popen(
            ["ip", "netns", "exec", ns, PYTHON, "-c", PUBLISHER,
             json.dumps({"ep": f"tcp/{edge_ip}:{port}", "seconds": seconds, "tls": []})],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(5.0)
        _ip("link", "set", veth, "down")
        time.sleep(LINK_DOWN_S)
        _ip("link", "set", veth, "up")
        up_ns = time.time_ns()
        out, err = publisher.communicate(timeout=seconds + 60)
        assert publisher.returncode == 0, err[-2000:]
        published = int(out.strip().splitlines()[-1])
        time.sleep(1.0)
        recorder.send_signal(2)
        assert recorder.wait(20) == 0
    finally:
        for p in (publisher, recorder, router):
            if p is not None and p.poll() is None:
                stop_process(p)
        log.close()
    msgs = [m for f in mcap_files([rec_dir]) for m in iter_raw(f)]
    ds = [messages.Decision.from_bytes(d) for t, e, d in msgs
          if t == keys.fault("r1") and e == "msgpack"]
    seqs = [d.seq for d in ds]
    rc = [messages.Health.from_bytes(d).counters for t, e, d in msgs
          if t == keys.health("recorder", "recorder") and e == "msgpack"][-1]
    missing = sorted(set(range(published)) - set(seqs))
    assert len(seqs) == len(set(seqs)), "a decision was recorded twice"
    assert missing == [], f"{len(missing)} of {published} lost: {missing[:10]}, {rc}"
    assert rc["recovered_decisions"] >= 250 and rc["lost_decisions"] == 0, rc
    print(f"\nlink down {LINK_DOWN_S:.0f} s: published {published}, recorded {len(seqs)}, "
          f"recovered {rc['recovered_decisions']}, lost {rc['lost_decisions']}, link up at "
          f"{up_ns}", file=sys.stderr)
