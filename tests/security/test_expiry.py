"""What happens to a session when its certificate expires (docs/deploy.md, "Certificates"):
with the rendered ``close_link_on_expiration``, the router closes the link at expiry, so the
robot's samples stop reaching anyone; a freshly issued certificate works again. (With
``close_link_on_expiration: false``, Zenoh's default, samples kept arriving after expiry:
checked by flipping it, the test then fails.)"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import threading
import time

import zenoh
from support import PYTHON, free_port, stop_process, wait_port

from hexfault.runtime import acl, pki, zconf
from hexfault.runtime.service import ServiceRuntime

LIFETIME_S = 6.0
"""The robot certificate's lifetime, s: its TLS session and service must be up well within it
(under a loaded 2-core CI run the set-up took so long with 4 s that fewer than 20 samples went
out before expiry)."""


def test_an_expired_certificate_loses_its_link(tmp_path):
    d = tmp_path / "pki"
    pki.init_ca(d)
    pki.issue(d, "edge", "edge")
    pki.issue(d, "recorder", "recorder")
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    fleet = acl.Fleet(listen=[ep], connect=[ep], tls_dir=str(d), robots=["r1"],
                      recorders=["recorder"]).validate()
    cfg = tmp_path / "edge-router.json5"
    cfg.write_text(json.dumps(acl.router_config(fleet)))
    router = subprocess.Popen([PYTHON, "-m", "hexfault.router", "--zenoh-config", str(cfg),
                               "--log-level", "WARNING"], env={**os.environ})

    def session(role: str, name: str) -> zenoh.Session:
        i = pki.identity_paths(d, role, name)
        return zconf.open_raw(zconf.make_config(connect=[ep],
                                                tls=zconf.TlsFiles(i.ca, i.cert, i.key)))

    got: list[float] = []  # when each sample that arrived was sent (monotonic s)
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            got.append(float(s.payload.to_bytes()))
    try:
        wait_port(port, proc=router)
        obs = session("recorder", "recorder")
        sub = obs.declare_subscriber("hexfault/r1/fault", on_sample)
        pki.issue(d, "robot", "r1", lifetime=dt.timedelta(seconds=LIFETIME_S))
        expires = time.monotonic() + LIFETIME_S
        robot = session("robot", "r1")
        rt = ServiceRuntime("featurizer", "r1", robot, health_period_s=0.2)
        assert rt.state == "ok" and rt.snapshot()["router_links"] == 1
        pub = robot.declare_publisher("hexfault/r1/fault")
        while time.monotonic() < expires + 2.0:
            pub.put(repr(time.monotonic()).encode())
            time.sleep(0.05)
        time.sleep(0.5)  # samples sent before expiry may still be on their way
        # By send time, not arrival: on a loaded machine a sample sent while the certificate
        # was valid can arrive after expiry, and it is no breach; one sent after it is.
        with lock:
            before = [t for t in got if t < expires - 0.5]
            after = [t for t in got if t > expires + 0.5]
        assert len(before) > 20, "nothing arrived while the certificate was valid"
        assert after == [], f"{len(after)} samples arrived after the certificate expired"
        # The service itself knows: an ERROR, a counter and state degraded (not silence).
        assert rt.snapshot()["router_link_lost"] == 1 and rt.state == "degraded"
        assert rt.snapshot()["router_links"] == 0
        rt.close()
        pub.undeclare()
        robot.close()
        # Rotation: a re-issued certificate (same CN) connects and delivers again.
        pki.issue(d, "robot", "r1")
        robot = session("robot", "r1")
        pub = robot.declare_publisher("hexfault/r1/fault")
        n0 = len(got)
        deadline = time.monotonic() + 5
        while len(got) == n0 and time.monotonic() < deadline:
            pub.put(repr(time.monotonic()).encode())
            time.sleep(0.05)
        assert len(got) > n0
        pub.undeclare()
        robot.close()
        sub.undeclare()
        obs.close()
    finally:
        stop_process(router)
