"""The featurizer's MAVLink port under attack, with real processes and real UDP: spoofed
system/component ids, unsigned or wrongly signed frames (when a signing key is set), random
and truncated datagrams. Every rejected packet is counted with its reason, the real robot's
feature vectors keep coming (no multi-second silence) and its history is never restarted."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import threading
import time

import zenoh
from support import PYTHON, StallMeter, free_port, start_router, stop_process

from hexfault.runtime import keys, messages, zconf
from hexfault.runtime.mavlink import write_signing_key
from hexfault.simulator.mavlink_out import MavlinkSender, _encoder
from hexfault.telemetry import TelemetrySample

RUN_S = 4.0
RATE_HZ = 50.0


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _sample(t: float) -> TelemetrySample:
    return TelemetrySample("r1", t, 0, 0.1 * t, 0.01 * t, -0.12, 0.1, 0.0, 0.0, 0.01, 0.0,
                           0.1, 0.0, 0.0, 0.0, t % 1.0)


def _attack_packets(rng: random.Random, t: float, wrong_key: bytes) -> list[bytes]:
    """One round of hostile datagrams for sample time ``t``."""
    ms = int(t * 1000)
    spoof2 = _encoder(2)  # another system id
    spoof1 = _encoder(1)  # the robot's id, unsigned (or, below, signed with a wrong key)
    other_comp = _encoder(1)
    other_comp.srcComponent = 190
    wrong = _encoder(1)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = wrong_key, True
    wrong.signing.link_id, wrong.signing.timestamp = 0, int((time.time() - 1420070400) * 1e5)
    out = []
    for mav in (spoof2, spoof1, other_comp, wrong):
        # Far-future sample time too: if it got through it would restart the history.
        out.append(mav.attitude_encode(ms + 10**8, 1.0, 1.0, 1.0, 0, 0, 0).pack(mav))
        out.append(mav.local_position_ned_encode(ms + 10**8, 9, 9, 9, 0, 0, 0).pack(mav))
    out.append(rng.randbytes(rng.randint(1, 280)))  # random bytes
    good = spoof1.attitude_encode(ms, 0, 0, 0, 0, 0, 0).pack(spoof1)
    out.append(good[: rng.randint(1, len(good) - 1)])  # truncated
    return out


def test_featurizer_rejects_and_counts_hostile_mavlink(tmp_path):
    router = start_router()
    key_file = tmp_path / "mavlink.key"
    key = write_signing_key(key_file, seed=1)
    wrong_key = bytes(reversed(key))
    ports = {"plain": _udp_port(), "signed": _udp_port()}
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs, logs = {}, []
    for name, port in ports.items():
        robot = "r1" if name == "plain" else "r2"
        argv = [PYTHON, "-m", "hexfault.featurizer", "--connect", router.endpoint,
                "--robot", robot, "--source", f"mavlink:udpin:127.0.0.1:{port}",
                "--feature-set", "paper", "--sample-interval", "0.1", "--rate", "10",
                "--health-period", "0.3", "--mavlink-system-id", "1", "--log-level", "WARNING"]
        if name == "signed":
            argv += ["--mavlink-signing-key", str(key_file)]
        fh = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed below
        logs.append(fh)
        procs[name] = subprocess.Popen(argv, env=env, stdout=fh, stderr=fh)
    feats: dict[str, list[float]] = {"r1": [], "r2": []}
    health: dict[str, messages.Health] = {}
    lock = threading.Lock()

    def on_feat(s: zenoh.Sample) -> None:
        f = messages.Features.from_bytes(s.payload)
        with lock:
            feats[f.robot].append(time.monotonic())

    def on_health(s: zenoh.Sample) -> None:
        h = messages.Health.from_bytes(s.payload)
        with lock:
            health[h.instance] = h

    session = zconf.open_raw(zconf.make_config(connect=[router.endpoint]))
    subs = [session.declare_subscriber(keys.ALL_FEATURES, on_feat),
            session.declare_subscriber("hexfault/health/featurizer/*", on_health)]
    try:
        deadline = time.monotonic() + 20
        while len(health) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(health) == 2, "featurizers did not come up"
        senders = {"plain": MavlinkSender(f"udpout:127.0.0.1:{ports['plain']}", 1),
                   "signed": MavlinkSender(f"udpout:127.0.0.1:{ports['signed']}", 1,
                                           signing_key=key)}
        hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = random.Random(7)
        with StallMeter() as meter:  # a frozen VM is not a silent featurizer
            t0 = time.monotonic()
            n, sent_bad = 0, 0
            attack_from = t0 + 1.0
            while time.monotonic() - t0 < RUN_S:
                t = n / RATE_HZ
                for s in senders.values():
                    s.send_sample(_sample(t))
                if time.monotonic() > attack_from:
                    for pkt in _attack_packets(rng, t, wrong_key):
                        for port in ports.values():
                            hostile.sendto(pkt, ("127.0.0.1", port))
                            sent_bad += 1
                n += 1
                time.sleep(1.0 / RATE_HZ)
            time.sleep(1.0)
            t_end = time.monotonic()
        for s in senders.values():
            s.close()
        hostile.close()
        with lock:
            got = {r: list(v) for r, v in feats.items()}
            h = dict(health)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        for p in procs.values():
            stop_process(p)
        for fh in logs:
            fh.close()
        stop_process(router.proc)
    # Time this process was frozen (the sender and the observer both): samples it did not
    # send, silences it could not see.
    frozen = meter.frozen_s(attack_from, t_end)
    for robot in ("r1", "r2"):
        ts = [x for x in got[robot] if x > attack_from]
        # ~30 expected: 10 Hz for 3 s of attack, less 10 per second frozen.
        assert len(ts) >= 20 - 10 * frozen, (robot, len(ts), frozen)
        gaps = [meter.gap_s(a, b) for a, b in zip(ts, ts[1:], strict=False)]
        assert max(gaps) < 0.6, f"{robot} went silent for {max(gaps):.1f} s under attack"
    plain, signed = h["r1"].counters, h["r2"].counters
    for c in (plain, signed):
        assert c["restarts"] == 0  # no spoofed time restarted the history
        assert c["dropped_mavlink_undecodable"] + c.get("dropped_mavlink_crc", 0) > 0
    # Without signing: the other system id and the other component are named as such.
    assert plain["dropped_mavlink_system_id"] > 0 and plain["dropped_mavlink_component_id"] > 0
    # With signing: unsigned and wrongly signed frames, whatever their ids, are refused.
    assert signed["dropped_mavlink_signature"] > 100
    reasons = sum(v for k, v in signed.items() if k.startswith("dropped_mavlink_"))
    assert signed["dropped_bad_input"] >= reasons


def test_featurizer_refuses_a_mavlink_port_on_every_interface(tmp_path):
    r = subprocess.run([PYTHON, "-m", "hexfault.featurizer", "--robot", "r1", "--source",
                        f"mavlink:udpin:0.0.0.0:{free_port()}", "--connect",
                        f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "not loopback" in r.stderr, r.stderr[-500:]
