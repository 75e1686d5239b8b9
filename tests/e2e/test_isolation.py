"""A consumer that stops reading stalls nobody else, and a router refuses oversized messages.

Real processes: two ``hexfault router`` processes side by side, one as shipped and one whose
Zenoh file replaces hexfault's egress rule with a rule that matches nothing (what every
router did before: BLOCK puts wait for the slowest consumer). On each, a consumer of
``hexfault/**`` is SIGSTOPped while background traffic fills its buffers, and a feature
stream of robot r1 (BLOCK, 20 Hz, as the featurizer publishes) is received by another
session: through the shipped router it keeps coming; through the other it freezes, which
shows the test can fail. Then the shipped router is sent payloads over its 256 KiB limit on
our key: none reaches the subscriber, while one under it does.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from support import (
    LOAD_PUBLISHER,
    PYTHON,
    STALLED_CONSUMER,
    StallMeter,
    free_port,
    stop_process,
    wait_port,
)

from hexfault.runtime import keys, zconf
from hexfault.runtime.service import BLOCK  # the data path's (featurizer, stage 1)

STALL_S = 6.0

pytestmark = pytest.mark.slow


def _router(tmp: Path, name: str, zenoh_file: dict | None) -> tuple[subprocess.Popen, str]:
    port = free_port()
    cmd = [PYTHON, "-m", "hexfault.router", "--listen", f"tcp/127.0.0.1:{port}", "--name",
           name, "--log-level", "ERROR"]
    if zenoh_file is not None:
        f = tmp / f"{name}.json5"
        f.write_text(json.dumps(zenoh_file))
        cmd += ["--zenoh-config", str(f)]
    proc = subprocess.Popen(cmd)
    wait_port(port, proc=proc)
    return proc, f"tcp/127.0.0.1:{port}"


def test_stalled_consumer_is_isolated_and_oversize_is_refused(tmp_path: Path) -> None:
    no_rule = {"qos": {"network": [{
        "id": "matches-nothing", "messages": ["put"], "flows": ["egress"],
        "key_exprs": ["nothing/**"], "overwrite": {"priority": "data"}}]}}
    routers = {"shipped": _router(tmp_path, "shipped", None),
               "blocking": _router(tmp_path, "blocking", no_rule)}
    procs: list[subprocess.Popen] = []
    stack = []
    arrivals: dict[str, list[float]] = {name: [] for name in routers}
    sizes: list[int] = []
    loads: dict[str, int] = {name: 0 for name in routers}
    probes: dict[str, zenoh.Publisher] = {}
    lock = threading.Lock()
    try:
        sessions = {}
        for name, (_p, ep) in routers.items():
            stalled = subprocess.Popen([PYTHON, "-c", STALLED_CONSUMER, ep, keys.ALL, "null"],
                                       stdout=subprocess.PIPE, text=True)
            load = subprocess.Popen([PYTHON, "-c", LOAD_PUBLISHER, ep, "6000", "null", "32"])
            procs += [stalled, load]
            pub_s = zconf.open_raw(zconf.make_config(connect=[ep]))
            sub_s = zconf.open_raw(zconf.make_config(connect=[ep]))
            stack += [pub_s, sub_s]

            def on(sample: zenoh.Sample, name: str = name) -> None:
                with lock:
                    arrivals[name].append(time.monotonic())
                    if name == "shipped":
                        sizes.append(len(sample.payload))

            def on_load(_s: zenoh.Sample, name: str = name) -> None:
                loads[name] += 1

            stack.insert(0, sub_s.declare_subscriber(keys.features("r1"), on))
            stack.insert(0, sub_s.declare_subscriber("hexfault/load/blob", on_load))
            pub = pub_s.declare_publisher(keys.features("r1"),
                                          congestion_control=BLOCK)
            # Only the consumer to be stopped subscribes to this key: it matches once that
            # consumer's subscription is declared.
            probe = pub_s.declare_publisher("hexfault/probe/x")
            stack[:0] = [pub, probe]
            sessions[name] = (stalled, pub)
            probes[name] = probe
        deadline = time.monotonic() + 30.0
        while not (all(p.matching_status.matching for p in probes.values())
                   and all(n > 0 for n in loads.values())):
            assert time.monotonic() < deadline, "consumers or load did not start"
            time.sleep(0.1)
        for stalled, _pub in sessions.values():
            stalled.send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        with StallMeter() as meter:  # a frozen VM is not a frozen stream
            while time.monotonic() - t_stop < STALL_S:
                for _stalled, pub in sessions.values():
                    pub.put(b"f" * 300)  # a feature vector's size
                time.sleep(0.05)
            t_cont = time.monotonic()
        for stalled, _pub in sessions.values():
            stalled.send_signal(signal.SIGCONT)

        def longest_gap(name: str) -> float:
            with lock:
                ts = [t for t in arrivals[name] if t_stop <= t <= t_cont] + [t_cont]
            return max(meter.gap_s(a, b) for a, b in zip([t_stop, *ts], ts, strict=False))

        # Shipped: the stream keeps its 20 Hz while the other consumer is stopped.
        assert longest_gap("shipped") < 1.0, arrivals["shipped"][-5:]
        # Without the rule the same stream froze behind the stopped consumer.
        assert longest_gap("blocking") > 2.0

        # The size limit (transport/link/rx/max_message_size, shared memory off): payloads
        # over 256 KiB on our own key reach no subscriber; one under it does.
        _stalled, pub = sessions["shipped"]
        with lock:
            sizes.clear()
        for size in (300_000, 100_000, 1_000_000, 10_000_000, 300_000):
            pub.put(bytes(size))
            time.sleep(0.2)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and 100_000 not in sizes:
            time.sleep(0.1)
        with lock:
            assert 100_000 in sizes
            assert max(sizes) <= zconf.ROUTER_MAX_MESSAGE_BYTES, sizes
        assert routers["shipped"][0].poll() is None  # the router survived it
    finally:
        for obj in stack:
            try:
                if isinstance(obj, zenoh.Session):
                    obj.close()
                else:
                    obj.undeclare()
            except Exception:  # noqa: BLE001 - cleanup must go on
                pass
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait(5)
        for proc, _ep in routers.values():
            stop_process(proc)
