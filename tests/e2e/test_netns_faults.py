"""A robot cut off from the edge for 15 s, in network namespaces, in the shipped layout: the
robot runs its own router (``robot-router-r1.json5``), featurizer, stage 1 and a simulator in
its own network namespace, joined to the edge's (this one: edge router, stage-2 worker,
recorder) by a veth pair the test creates; every file is ``hexfault deploy render`` of a fleet
with a ``[robot_router]`` section (mutual TLS and access control on every link).

The veth link goes down for 15 s and comes back (``benchmarks/bench_faults.py`` measures 30
s). Proved at once (one run, to keep the suite short): while cut off, the robot keeps making
feature vectors, decisions and fault states (counted by a watcher on the robot router); its
escalations degrade (``degraded: true``) instead of waiting; after the link heals, the edge
recording has every decision the robot made, each exactly once, within the cache's bound (600
decisions), and the recorder counts the recovered ones; and what the robot router forwards is
still only robot r1's (its forged decisions for r2 and queries of r2's escalations do not
cross). Then, in the same run, the edge router is SIGKILLed and restarted on the same port
after 5 s: the robot keeps deciding, every service reconnects by itself, and the exactly-once
check covers that outage too.
Skipped (with the reason) when not root or without ``ip netns``.
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from netns_layout import Layout, RobotNetns, log_tail, netns_unavailable

pytestmark = pytest.mark.slow
LINK_DOWN_S = 15.0
ROUTER_DOWN_S = 5.0


@pytest.fixture(scope="module")
def small_model(tmp_path_factory) -> Path:
    """A 6-tree bundle on synthetic paper features (beta 0.5: stage 2 is asked often)."""
    from hexfault.cli.method import train_bundle
    from hexfault.method.synthetic import generate

    ds = generate(runs_per_class=2, duration_s=6.0, sample_interval_s=0.05, seed=3)
    out = tmp_path_factory.mktemp("model") / "bundle"
    train_bundle(ds, out, n_estimators=6, beta=0.5, seed=0)
    return out


@pytest.fixture
def robot_ns():
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    try:
        with RobotNetns() as ns:
            yield ns
    except OSError as exc:  # pragma: no cover - no netns support in this kernel
        pytest.skip(f"cannot create the robot's network namespace: {exc}")


def test_robot_router_keeps_deciding_through_a_link_down(tmp_path, robot_ns, small_model):
    lay = Layout(robot_ns, tmp_path, small_model, watch_s=300.0)
    lay.render()
    try:
        lay.start_edge()
        lay.start_robot()
        lay.start_sim(300.0)
        lay.wait_decisions()
        time.sleep(1.0)
        down_ns = time.time_ns()
        robot_ns.link(up=False)
        time.sleep(LINK_DOWN_S)
        robot_ns.link(up=True)
        up_ns = time.time_ns()
        time.sleep(6.0)
        kill_ns = time.time_ns()
        lay.signal("edge-router", signal.SIGKILL)
        lay.procs["edge-router"].wait(10)
        time.sleep(ROUTER_DOWN_S)
        lay.restart("edge-router")
        back_ns = time.time_ns()
        time.sleep(6.0)
        lay.stop("sim")
        time.sleep(3.0)  # the recorder fetches what it missed from stage 1's cache
        seen = lay.watched()
        codes = lay.stop_all()
    finally:
        lay.stop_all()
    logs = log_tail(tmp_path)
    assert all(c == 0 for c in codes.values()), f"{codes}\n{logs}"

    # On the robot, while cut off: features, decisions and fault states kept coming.
    def during(ts: list[int]) -> int:
        return sum(down_ns + 4e9 < t < up_ns for t in ts)

    dts = [d[0] for d in seen["decisions"]]
    down_s = (up_ns - down_ns) / 1e9 - 4.0
    assert during(seen["features"]) >= 5 * down_s, logs  # 10 Hz, with room for a busy machine
    assert during(dts) >= 5 * down_s, logs
    assert during(seen["status"]) >= 1, logs
    degraded = [d for d in seen["decisions"] if down_ns + 4e9 < d[0] < up_ns and d[4]]
    assert degraded, "no escalation degraded while cut off (was stage 2 reachable?)"
    assert any(d[3] == 2 for d in seen["decisions"] if d[0] > up_ns + 4e9), (
        "stage 2 did not answer again after the link healed")

    # At the edge: every decision the robot made, exactly once.
    rec = lay.decisions()
    made = {(d[1], d[2]) for d in seen["decisions"]}
    recorded = Counter((d.seq, d.t) for _, d in rec)
    dup = [k for k, n in recorded.items() if n > 1]
    missing = sorted(made - set(recorded))
    rc = lay.recorder_counters()
    assert not dup, f"recorded twice: {dup[:10]}"
    assert missing == [], f"{len(missing)} of {len(made)} decisions lost: {missing[:10]}, {rc}"
    assert rc.get("recovered_decisions", 0) >= 0.8 * during(dts), rc
    assert rc.get("lost_decisions", 0) == 0, rc
    # The edge router's restart: the robot kept deciding, and the edge got its new decisions
    # with no service restarted by hand (every exit code above is 0).
    assert sum(kill_ns < t < back_ns for t in dts) >= 2 * ROUTER_DOWN_S, logs
    after_restart = [t for t, d in rec if d.t_ingest_ns > back_ns]
    assert after_restart, f"nothing recorded after the edge router came back\n{logs}"
    # The edge router applies robot r1's rules to the robot router's link.
    assert lay.decisions("r2") == [] and seen["r2_replies"] == 0
    first_new = min(t for t, d in rec if d.t_ingest_ns > up_ns)
    print(f"\nrobot router, link down {LINK_DOWN_S:.0f} s: robot made "
          f"{len(seen['features'])} vectors, {len(made)} decisions "
          f"({during(dts)} while cut off, {len(degraded)} degraded), "
          f"{during(seen['status'])} fault states while cut off; edge recorded "
          f"{len(recorded)}, recovered {rc.get('recovered_decisions')}, lost "
          f"{rc.get('lost_decisions')}; first new decision at the edge "
          f"{(first_new - up_ns) / 1e9:.1f} s after the link came back, "
          f"{(min(after_restart) - back_ns) / 1e9:.1f} s after the edge router's restart; "
          f"{np.mean([d[4] for d in seen['decisions']]):.2f} degraded overall")
