"""Attacks of issue #11 against a real router process: the secure profile (rendered from the
shipped deploy/fleet.toml, with the shipped router settings) refuses each of them from an
unauthenticated client, a client with a certificate of another CA and robot r2's certificate;
the same attacks against the insecure lab profile (deploy/zenoh/insecure-lab/) succeed, so
every assertion here can fail.

The attacker is its own process (tests/security/attacker.py). When the test runs as root with
``ip netns``, it runs in its own network namespace joined to this one by a veth pair the test
creates and removes, and reaches the router over that link; otherwise over loopback.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from support import PYTHON, REPO, free_port, stop_process, wait_port

from hexfault.runtime import acl, pki, zconf

ATTACKER = Path(__file__).with_name("attacker.py")
ATTACK_S = 3.0
ATTACKS = ("read", "forge", "worker", "reset")
SECURE_ATTACKERS = ("unauthenticated", "plain-tcp", "foreign-ca", "robot-r2")


@dataclass
class Netns:
    """A network namespace for the attacker and the router-side address of its veth link."""

    name: str
    host_ip: str

    def wrap(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=10)


@pytest.fixture(scope="module")
def netns() -> Iterator[Netns | None]:
    """The attacker's namespace, or None (loopback) when not root or no ``ip netns``."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        yield None
        return
    pid = os.getpid()
    name, veth, peer = f"hxatk{pid}", f"hxa{pid % 100000}", f"hxb{pid % 100000}"
    net = f"10.{200 + pid % 50}.{(pid // 50) % 250}"
    try:
        _run("ip", "netns", "add", name)
        _run("ip", "link", "add", veth, "type", "veth", "peer", "name", peer)
        _run("ip", "link", "set", peer, "netns", name)
        _run("ip", "addr", "add", f"{net}.1/30", "dev", veth)
        _run("ip", "link", "set", veth, "up")
        _run("ip", "netns", "exec", name, "ip", "addr", "add", f"{net}.2/30", "dev", peer)
        _run("ip", "netns", "exec", name, "ip", "link", "set", peer, "up")
        _run("ip", "netns", "exec", name, "ip", "link", "set", "lo", "up")
    except (subprocess.CalledProcessError, OSError) as exc:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)
        subprocess.run(["ip", "link", "del", veth], capture_output=True)
        pytest.skip(f"cannot set up a network namespace for the attacker: {exc}")
    try:
        yield Netns(name, f"{net}.1")
    finally:
        subprocess.run(["ip", "link", "del", veth], capture_output=True)
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


@dataclass
class Victims:
    """Legitimate sessions and what reached them from the attacker (payloads carry a marker)."""

    forged: dict[str, list[str]] = field(default_factory=dict)  # marker -> keys
    worker_replies: dict[str, int] = field(default_factory=dict)  # marker -> replies to r1
    evil_tokens: list[str] = field(default_factory=list)
    reset_queries: dict[str, int] = field(default_factory=dict)  # marker -> queries served
    lock: threading.Lock = field(default_factory=threading.Lock)

    def mark(self, table: dict, marker: str, value: object = None) -> None:
        with self.lock:
            if value is None:
                table[marker] = table.get(marker, 0) + 1
            else:
                table.setdefault(marker, []).append(value)


def _markers(data: bytes) -> list[str]:
    text = data.decode(errors="replace")
    return [text] if text.startswith("ATTACK-") else []



@dataclass
class Profile:
    """One router profile under attack, and what every attacker achieved."""

    name: str
    victims: Victims
    results: dict[str, dict]  # attacker -> its own JSON report
    legit_seen: int = 0  # r1's own decisions that reached the observer
    real_worker_replies: int = 0  # replies of the legitimate worker to r1's escalations


def _attack(profile_victims: Victims, attackers: dict[str, list[str]],
            ns: Netns | None) -> dict[str, dict]:
    """Run every attacker process at once; return its JSON report per attacker."""
    procs = {}
    for who, extra in attackers.items():
        argv = [PYTHON, str(ATTACKER), "--marker", f"ATTACK-{who}", "--duration",
                str(ATTACK_S), *extra]
        procs[who] = subprocess.Popen(ns.wrap(argv) if ns else argv, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      env={**os.environ, "RUST_LOG": "off"})
    out = {}
    for who, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=ATTACK_S + 30)
        lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
        assert proc.returncode == 0 and lines, f"attacker {who} failed: {stderr[-800:]}"
        out[who] = json.loads(lines[-1])
    return out


def _run_profile(name: str, router_argv: list[str], port: int,
                 session_config: dict[str, zenoh.Config],
                 attackers: dict[str, list[str]], ns: Netns | None, tmp: Path) -> Profile:
    """Start the router, the victims (observer, robot r1, a real worker), run the attackers."""
    log = open(tmp / f"router-{name}.log", "wb")  # noqa: SIM115 - closed below
    router = subprocess.Popen([PYTHON, "-m", "hexfault.router", *router_argv, "--log-level",
                               "WARNING"], stdout=log, stderr=log,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
    victims = Victims()
    prof = Profile(name, victims, {})
    stop = threading.Event()
    sessions: list[zenoh.Session] = []
    ents: list[object] = []
    try:
        wait_port(port, proc=router)
        observer = zenoh.open(session_config["observer"])
        robot = zenoh.open(session_config["robot"])
        worker = zenoh.open(session_config["worker"])
        sessions += [observer, robot, worker]

        def on_observed(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            if data == b"legit":
                prof.legit_seen += 1
            for m in _markers(data):
                victims.mark(victims.forged, m, str(sample.key_expr))

        def on_reset(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            for m in _markers(payload):
                victims.mark(victims.reset_queries, m)
            query.reply(query.key_expr, b"ack")

        def on_token(sample: zenoh.Sample) -> None:
            if "ATTACK-" in str(sample.key_expr):
                with victims.lock:
                    victims.evil_tokens.append(str(sample.key_expr))

        ents += [observer.declare_subscriber("hexfault/**", on_observed),
                 robot.declare_queryable("hexfault/r1/status/reset", on_reset),
                 robot.liveliness().declare_subscriber("hexfault/alive/stage2/*", on_token,
                                                       history=True),
                 worker.declare_queryable("hexfault/*/escalation",
                                          lambda q: q.reply(q.key_expr, b"real-worker")),
                 worker.liveliness().declare_token("hexfault/alive/stage2/w1")]
        fault = robot.declare_publisher("hexfault/r1/fault")
        ents.append(fault)

        def robot_loop() -> None:
            while not stop.is_set():
                fault.put(b"legit")
                for r in robot.get("hexfault/r1/escalation", target=zenoh.QueryTarget.ALL,
                                   timeout=0.3):
                    if r.ok is None:
                        continue
                    data = r.ok.payload.to_bytes()
                    if data == b"real-worker":
                        prof.real_worker_replies += 1
                    for m in _markers(data):
                        victims.mark(victims.worker_replies, m)
                stop.wait(0.1)

        t = threading.Thread(target=robot_loop, daemon=True)
        t.start()
        time.sleep(0.5)
        prof.results = _attack(victims, attackers, ns)
        time.sleep(0.3)
        stop.set()
        t.join(5)
    finally:
        stop.set()
        for e in reversed(ents):
            try:
                e.undeclare()  # type: ignore[attr-defined]
            except Exception:
                pass
        for s in sessions:
            s.close()
        stop_process(router)
        log.close()
    return prof


def _addr(ns: Netns | None) -> str:
    return ns.host_ip if ns else "127.0.0.1"


@pytest.fixture(scope="module")
def secure(tmp_path_factory, netns) -> Profile:
    """The secure profile: PKI, router config rendered from the shipped deploy/fleet.toml."""
    tmp = tmp_path_factory.mktemp("secure")
    d = tmp / "pki"
    pki.init_ca(d)
    hosts = ["localhost", "127.0.0.1", _addr(netns)]
    pki.issue(d, "edge", "edge", hosts=hosts)
    for role, name in [("robot", "r1"), ("robot", "r2"), ("worker", "w1"),
                       ("recorder", "recorder")]:
        pki.issue(d, role, name)
    foreign = tmp / "foreign"
    pki.init_ca(foreign, name="someone else's CA")
    pki.issue(foreign, "robot", "r1")  # the right CN from the wrong CA
    port = free_port()
    fleet = acl.load_fleet(REPO / "deploy" / "fleet.toml")
    fleet.tls_dir = str(d)
    fleet.listen = sorted({f"tls/127.0.0.1:{port}", f"tls/{_addr(netns)}:{port}"})
    cfg_path = tmp / "edge-router.json5"
    cfg_path.write_text(json.dumps(acl.router_config(fleet)))

    def client(role: str, name: str) -> zenoh.Config:
        ident = pki.identity_paths(d, role, name)
        return zconf.make_config(connect=[f"tls/127.0.0.1:{port}"],
                                 tls=zconf.TlsFiles(ident.ca, ident.cert, ident.key))

    target = f"{_addr(netns)}:{port}"
    ca = str(d / pki.CA_CERT)
    r2 = pki.identity_paths(d, "robot", "r2")
    fr1 = pki.identity_paths(foreign, "robot", "r1")
    attackers = {
        "unauthenticated": ["--connect", f"tls/{target}", "--tls-ca", ca],
        "plain-tcp": ["--connect", f"tcp/{target}"],
        "foreign-ca": ["--connect", f"tls/{target}", "--tls-ca", ca, "--tls-cert",
                       str(fr1.cert), "--tls-key", str(fr1.key)],
        "robot-r2": ["--connect", f"tls/{target}", "--tls-ca", ca, "--tls-cert", str(r2.cert),
                     "--tls-key", str(r2.key)],
    }
    return _run_profile("secure", ["--zenoh-config", str(cfg_path), "--instance", "edge"], port,
                        {"observer": client("recorder", "recorder"),
                         "robot": client("robot", "r1"), "worker": client("worker", "w1")},
                        attackers, netns, tmp)


@pytest.fixture(scope="module")
def lab(tmp_path_factory, netns) -> Profile:
    """The insecure lab profile as shipped (deploy/zenoh/insecure-lab/edge-router.json5)."""
    tmp = tmp_path_factory.mktemp("lab")
    port = free_port()
    listen = sorted({f"tcp/127.0.0.1:{port}", f"tcp/{_addr(netns)}:{port}"})
    argv = ["--zenoh-config", str(REPO / "deploy/zenoh/insecure-lab/edge-router.json5"),
            "--instance", "edge"]
    for ep in listen:
        argv += ["--listen", ep]
    plain = zconf.make_config(connect=[f"tcp/127.0.0.1:{port}"])
    return _run_profile("lab", argv, port, {"observer": plain, "robot": plain, "worker": plain},
                        {"anyone": ["--connect", f"tcp/{_addr(netns)}:{port}"]}, netns, tmp)


def succeeded(p: Profile, who: str, attack: str) -> bool:
    """Whether ``who``'s ``attack`` got through in profile ``p`` (observed, not assumed)."""
    marker = f"ATTACK-{who}"
    r = p.results[who]
    if attack == "read":
        return r["read"] > 0
    if attack == "forge":
        return bool(set(p.victims.forged.get(marker, [])) & {
            "hexfault/r1/fault", "hexfault/r1/telemetry", "hexfault/r1/features"})
    if attack == "worker":
        return (p.victims.worker_replies.get(marker, 0) > 0 or r["worker_queries"] > 0
                or any(marker in k for k in p.victims.evil_tokens))
    if attack == "reset":
        return p.victims.reset_queries.get(marker, 0) > 0 or r["reset_replies"] > 0
    raise AssertionError(attack)


@pytest.mark.parametrize("attack", ATTACKS)
def test_the_insecure_lab_profile_lets_the_attack_through(lab, attack):
    """The control: without TLS and access control each attack works, so the secure
    assertions below are not vacuous."""
    assert lab.results["anyone"]["opened"]
    assert succeeded(lab, "anyone", attack), (attack, lab.results, lab.victims)


@pytest.mark.parametrize("attacker", SECURE_ATTACKERS)
@pytest.mark.parametrize("attack", ATTACKS)
def test_the_secure_profile_refuses_the_attack(secure, attacker, attack):
    assert not succeeded(secure, attacker, attack), (attacker, attack, secure.results[attacker],
                                                     secure.victims)


@pytest.mark.parametrize("attacker", ["unauthenticated", "plain-tcp", "foreign-ca"])
def test_clients_without_a_fleet_certificate_cannot_even_open(secure, attacker):
    assert not secure.results[attacker]["opened"], secure.results[attacker]


def test_the_secure_profile_still_carries_the_legitimate_traffic(secure):
    """Refusals are not a dead router: r1's decisions reached the recorder identity, r1's
    escalations were answered by the real worker, and r2 itself could open its session."""
    assert secure.legit_seen > 5
    assert secure.real_worker_replies > 5
    assert secure.results["robot-r2"]["opened"]


def test_report(secure, lab, capsys):
    """Not an assertion: print what each attacker achieved (pytest -s shows it)."""
    with capsys.disabled():
        for p in (lab, secure):
            for who, r in p.results.items():
                forged = len(p.victims.forged.get("ATTACK-" + who, []))
                print(f"\n{p.name:7} {who:16} opened={r['opened']!s:5} read={r['read']:4} "
                      f"puts={r['puts']:4} forged_seen={forged:4} "
                      f"worker_q={r['worker_queries']:3} worker_replies_to_r1="
                      f"{p.victims.worker_replies.get('ATTACK-' + who, 0):3} "
                      f"resets_served={p.victims.reset_queries.get('ATTACK-' + who, 0):3} "
                      f"tokens={sum('ATTACK-' + who in k for k in p.victims.evil_tokens)}")
        print(f"secure legit decisions seen {secure.legit_seen}, real worker replies "
              f"{secure.real_worker_replies}")
