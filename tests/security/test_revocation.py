"""Revocation with a real router: a copy of robot r2's certificate and key (stolen) forges r2's
decisions while r2 is in the fleet; after ``hexfault certs revoke robot-r2``, ``hexfault deploy
render --pki`` and a router restart, the same stolen files still complete the TLS handshake
(Zenoh 1.10 reads no revocation list) but everything they publish is denied, while r1 keeps
getting through. The CLI as a user runs it; the router is a real process on loopback."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import zenoh
from support import PYTHON, free_port, stop_process, wait_for, wait_port

from hexfault.runtime import keys, messages, pki, zconf


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "hexfault", *argv], capture_output=True, text=True,
                          timeout=60)


def _session(ep: str, ca: Path, cert: Path, key: Path) -> zenoh.Session:
    return zconf.open_raw(zconf.make_config(connect=[ep], connect_timeout_s=5,
                                            tls=zconf.TlsFiles(ca, cert, key)))


def _forged(robot: str, n: int) -> bytes:
    return messages.decision_for(3, robot=robot, t=n * 0.1, seq=n, confidence=0.99, stage=1,
                                 theta=0.5, model="m", t_ingest_ns=time.time_ns()).to_bytes()


PROBE = 1000  # seq of readiness probes; the counted decisions have seq 0..N-1
N = 20


def _round(ep: str, d: Path, stolen: Path) -> tuple[int, int, int]:
    """(r2 decisions forged with the stolen files that reached a recorder, r1's that did, the
    thief's readiness probes that did).

    Waits on what arrived, not on fixed sleeps: this VM sometimes stops for ~2 s, and a fixed
    1-s sleep then lost one decision of each (19, 19). Both rounds run the same schedule, so the
    round before revocation still shows the thief getting through.
    """
    rec = pki.identity_paths(d, "recorder", "recorder")
    r1 = pki.identity_paths(d, "robot", "r1")
    got: list[tuple[str, int]] = []

    def on_sample(s: zenoh.Sample) -> None:
        got.append((str(s.key_expr), messages.Decision.from_bytes(s.payload.to_bytes()).seq))

    def count(robot: str, probe: bool = False) -> int:
        want = keys.fault(robot)
        return sum(k == want and (seq == PROBE) == probe for k, seq in got)

    sessions = []
    try:
        sessions.append(rs := _session(ep, rec.ca, rec.cert, rec.key))
        sub = rs.declare_subscriber(keys.ALL_FAULT, on_sample)
        # The stolen files still open a session: the CA signed them and nothing says otherwise.
        sessions.append(thief := _session(ep, rec.ca, stolen / "robot-r2.crt",
                                          stolen / "robot-r2.key"))
        sessions.append(own := _session(ep, r1.ca, r1.cert, r1.key))

        # Ready when r1's probes reach the recorder (the thief probes the same way; after
        # revocation its probes are denied, so only r1's can say the routes are up).
        def probe() -> bool:
            thief.put(keys.fault("r2"), _forged("r2", PROBE))
            own.put(keys.fault("r1"), _forged("r1", PROBE))
            return count("r1", probe=True) > 0

        assert wait_for(probe, 20.0), "r1's probes never reached the recorder"
        time.sleep(0.3)  # the thief's probes in flight
        for n in range(N):
            thief.put(keys.fault("r2"), _forged("r2", n))
            own.put(keys.fault("r1"), _forged("r1", n))
            time.sleep(0.02)
        # r1's decisions went out interleaved with the thief's: once all of r1's are in, the
        # thief's would be too; 2 s more cover the other session's path (and make the round
        # after revocation, where none may come, 2 s longer).
        wait_for(lambda: count("r1") >= N, 20.0)
        wait_for(lambda: count("r2") >= N, 2.0)
        time.sleep(0.2)  # nothing beyond N may come either
        sub.undeclare()
    finally:
        for s in reversed(sessions):
            s.close()
    return count("r2"), count("r1"), count("r2", probe=True)


def test_a_revoked_certificate_is_shut_out_after_rerender_and_restart(tmp_path):
    d, z, stolen = tmp_path / "pki", tmp_path / "zenoh", tmp_path / "stolen"
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(f'[router]\nlisten = ["{ep}"]\nconnect = ["{ep}"]\ntls_dir = "{d}"\n'
                     '[fleet]\nrobots = ["r1", "r2"]\nrecorders = ["recorder"]\n')
    assert _cli("certs", "init", "--pki", str(d)).returncode == 0
    for flag, name in [("--edge", "edge"), ("--robot", "r1"), ("--robot", "r2"),
                       ("--recorder", "recorder")]:
        assert _cli("certs", "issue", "--pki", str(d), flag, name).returncode == 0
    stolen.mkdir()
    for f in ("robot-r2.crt", "robot-r2.key"):
        shutil.copy2(d / f, stolen / f)

    def router() -> subprocess.Popen:
        r = _cli("deploy", "render", "--fleet", str(fleet), "--out", str(z), "--pki", str(d))
        assert r.returncode == 0, r.stderr
        p = subprocess.Popen([PYTHON, "-m", "hexfault.router", "--zenoh-config",
                              str(z / "edge-router.json5"), "--log-level", "WARNING"])
        wait_port(port, proc=p)
        return p

    rt = router()
    try:
        before = _round(ep, d, stolen)
    finally:
        stop_process(rt)
    # Before: the stolen certificate is r2's, and r2 may forge r2's decisions (the test can fail).
    assert before[:2] == (N, N) and before[2] > 0, before

    r = _cli("certs", "revoke", "--pki", str(d), "robot-r2")
    assert r.returncode == 0, r.stderr
    rt = router()
    try:
        cfg = json.loads((z / "edge-router.json5").read_text().split("\n", 2)[2])
        cns = [cn for s in cfg["access_control"]["subjects"] for cn in s["cert_common_names"]]
        assert "robot-r2" not in cns and "robot-r1" in cns
        after = _round(ep, d, stolen)
    finally:
        stop_process(rt)
    assert after == (0, N, 0), after  # not even a probe
