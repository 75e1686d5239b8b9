"""Deploy files load through make_config; a two-router mesh built from them carries data,
queries and liveliness between sites, and carries the real stage-1 -> stage-2 escalation of
the services started from them; the example subscriber works with plain zenoh."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import PYTHON, REPO, Router, StallMeter, free_port, stop_process, wait_port

from hexfault.cli import build_parser
from hexfault.runtime import keys, messages, zconf

DEPLOY = REPO / "deploy"
LAB = DEPLOY / "zenoh" / "insecure-lab"
ZENOH_FILES = sorted(LAB.glob("*.json5"))
SECURE_FILES = sorted((DEPLOY / "zenoh").glob("*.json5"))
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))
EXPECTED_MODES = {"edge-router": "router", "site-b-router": "router",
                  "robot-client": "client", "stage2-worker": "client"}
#: What each unit's %i stands for in the test (its Zenoh file is named after it).
UNIT_INSTANCE = {"hexfault-stage2@.service": "w1"}


def test_secure_profile_is_the_default_and_is_the_render_of_the_fleet(tmp_path):
    """deploy/zenoh/*.json5 is exactly `hexfault deploy render` of deploy/fleet.toml: mutual
    TLS, tls/ endpoints only, access control on with default deny."""
    from hexfault.runtime import acl

    written = acl.render(acl.load_fleet(DEPLOY / "fleet.toml"), tmp_path)
    assert {p.name for p in written} == {f.name for f in SECURE_FILES}
    for p in written:
        assert p.read_text() == (DEPLOY / "zenoh" / p.name).read_text(), (
            f"{p.name} is stale: re-run hexfault deploy render --fleet deploy/fleet.toml "
            "--out deploy/zenoh")
    for f in SECURE_FILES:
        cfg = zconf.make_config(file=f)
        assert zconf.is_secure(cfg), f
        assert zconf.get_setting(cfg, "scouting/multicast/enabled") is False, f
        eps = zconf.endpoints_of(cfg)
        assert all(e.startswith("tls/") for e in eps["connect"] + eps["listen"]), f
        assert zconf.get_setting(cfg, "transport/link/tls/enable_mtls") is True, f
    router = zconf.make_config(file=DEPLOY / "zenoh" / "edge-router.json5")
    ac = zconf.get_setting(router, "access_control")
    assert ac["enabled"] is True and ac["default_permission"] == "deny"


@pytest.mark.parametrize("name", ["edge-router.json5", "robot-router-r1.json5",
                                  "insecure-lab/edge-router.json5",
                                  "insecure-lab/site-b-router.json5"])
def test_router_files_carry_the_router_settings_themselves(name):
    """A router started from the shipped file alone (``zenohd -c FILE``, not ``hexfault
    router``) still drops for a stalled consumer, has room for a burst while its transmit task
    lags, refuses oversized messages and has shared memory off: the settings are in the file,
    not only added by ``hexfault router``."""
    import zenoh

    cfg = zenoh.Config.from_file(str(DEPLOY / "zenoh" / name))
    assert (zconf.get_setting(cfg, "transport/link/rx/max_message_size")
            == zconf.ROUTER_MAX_MESSAGE_BYTES)
    assert zconf.get_setting(cfg, "transport/shared_memory/enabled") is False
    assert (zconf.get_setting(cfg, "transport/link/tx/queue/size/data")
            == zconf.ROUTER_TX_DATA_BATCHES)
    rules = zconf.get_setting(cfg, "qos/network")
    assert [(r["messages"], r["flows"], r["overwrite"]["congestion_control"]) for r in rules] == [
        (m["messages"], m["flows"], m["overwrite"]["congestion_control"])
        for m in zconf.ROUTER_EGRESS_QOS]


def test_a_tcp_flag_does_not_downgrade_the_secure_profile():
    with pytest.raises(zconf.ConfigError, match="refusing non-TLS endpoint"):
        zconf.make_config(file=DEPLOY / "zenoh" / "robot-r1.json5",
                          connect=["tcp/10.0.0.2:7447"])
    with pytest.raises(zconf.ConfigError, match="refusing non-TLS endpoint"):
        zconf.make_config(file=DEPLOY / "zenoh" / "edge-router.json5", mode="router",
                          listen=["tcp/0.0.0.0:7447"])
    with pytest.raises(zconf.ConfigError, match="without a CA"):
        zconf.make_config(connect=["tls/10.0.0.2:7447"])


def test_every_zenoh_file_loads_with_multicast_off():
    assert {f.stem for f in ZENOH_FILES} == set(EXPECTED_MODES)
    for f in ZENOH_FILES:
        cfg = zconf.make_config(file=f)
        assert zconf.get_setting(cfg, "mode") == EXPECTED_MODES[f.stem], f
        assert zconf.get_setting(cfg, "scouting/multicast/enabled") is False, f
        assert "multicast: { enabled: false }" in f.read_text(), f  # explicit in the file
        eps = zconf.endpoints_of(cfg)
        assert eps["connect"] or eps["listen"], f


def _env() -> dict[str, str]:
    env = {}
    for line in (DEPLOY / "hexfault.env").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            k, _, v = line.partition("=")
            env[k] = v
    return env


def _exec_start(unit: Path) -> list[str]:
    lines = [ln for ln in unit.read_text().splitlines() if ln.startswith("ExecStart=")]
    assert len(lines) == 1, unit
    return shlex.split(lines[0][len("ExecStart="):])


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_unit_commands_parse(unit):
    env = _env()
    text = unit.read_text()
    assert "EnvironmentFile=/etc/hexfault/hexfault.env" in text
    assert "KillSignal=SIGTERM" in text
    argv = _exec_start(unit)
    assert argv[0] == "/opt/hexfault/venv/bin/hexfault" == env["HEXFAULT_BIN"]
    # Substitute ${VAR} from the environment file and %i with an instance name.
    resolved = []
    for arg in argv[1:]:
        for var in re.findall(r"\$\{(\w+)\}", arg):
            assert var in env, f"{unit.name}: ${{{var}}} not in hexfault.env"
            arg = arg.replace(f"${{{var}}}", env[var])
        resolved.append(arg.replace("%i", UNIT_INSTANCE.get(unit.name, "r1")))
    zfile = None
    for i, arg in enumerate(resolved):
        if arg == "--zenoh-config":
            name = Path(resolved[i + 1]).name
            zfile = DEPLOY / "zenoh" / name
            assert zfile.is_file(), f"{unit.name}: {name} not in deploy/zenoh"
            resolved[i + 1] = str(zfile)
    service = resolved[0]
    parser = build_parser(service)  # only the module that owns the subcommand, as at run time
    parser.exit_on_error = False
    args = parser.parse_args(resolved)  # raises SystemExit on an unknown flag
    assert args.command == service
    # The unit's flags (from hexfault.env) keep the secure profile: no tcp/ downgrade.
    assert zfile is not None, f"{unit.name}: no --zenoh-config"
    mode = "router" if service == "router" else None
    cfg = zconf.ZenohOptions.from_args(args).to_config(default_mode=mode or "client")
    assert zconf.is_secure(cfg), unit.name


def _start_router_with(file: str, port: int, connect: list[str] | None = None) -> Router:
    cmd = [PYTHON, "-m", "hexfault.router", "--zenoh-config", str(LAB / file),
           "--listen", f"tcp/127.0.0.1:{port}", "--log-level", "WARNING",
           "--instance", file.split(".")[0]]
    # Flags replace the file's endpoints: the files name real hosts, the test uses loopback.
    for ep in connect or []:
        cmd += ["--connect", ep]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    wait_port(port, proc=proc)
    return Router(proc, port)


def _client(file: str, endpoint: str) -> zenoh.Session:
    return zconf.open_raw(zconf.make_config(connect=[endpoint], file=LAB / file))


def test_two_router_mesh_data_queries_liveliness_cross():
    pa, pb = free_port(), free_port()
    a = _start_router_with("edge-router.json5", pa, connect=None)
    b = None
    robot = worker = None
    try:
        b = _start_router_with("site-b-router.json5", pb, connect=[a.endpoint])
        robot = _client("robot-client.json5", a.endpoint)  # site A
        worker = _client("stage2-worker.json5", b.endpoint)  # site B
        got: list[bytes] = []
        sub = worker.declare_subscriber(keys.ALL_FEATURES, lambda s: got.append(
            s.payload.to_bytes()))
        answered: list[str] = []

        def on_query(q: zenoh.Query) -> None:
            esc = messages.Escalation.from_bytes(q.payload)
            answered.append(str(q.key_expr))
            reply = messages.Stage2Reply(robot=esc.robot, seq=esc.seq, label=5, confidence=0.9,
                                         model=esc.model, worker="site-b")
            q.reply(q.key_expr, reply.to_bytes(), encoding=reply.encoding())

        qbl = worker.declare_queryable(keys.ALL_ESCALATION, on_query)
        alive = threading.Event()
        gone = threading.Event()
        live = robot.liveliness().declare_subscriber(
            keys.ALIVE_STAGE2,
            lambda s: (alive if s.kind == zenoh.SampleKind.PUT else gone).set(),
            history=True,
        )
        token = worker.liveliness().declare_token(keys.alive("stage2", "site-b"))
        assert alive.wait(10), "stage-2 liveliness did not cross the mesh"

        pub = robot.declare_publisher(keys.features("r1"), encoding=messages.Features.encoding())
        # A mesh converges shortly after the routers link: probe until one sample arrives
        # (the early-loss window is documented in docs/deploy.md), then test for real.
        probe = messages.Features(robot="probe", t=0.0, seq=0, feature_set="paper",
                                  values=[0.0], t_ingest_ns=0).to_bytes()
        deadline = time.monotonic() + 10
        while probe not in got and time.monotonic() < deadline:
            robot.put(keys.features("probe"), probe)
            time.sleep(0.05)
        assert probe in got, "no route from site A to site B"
        time.sleep(0.1)
        got.clear()
        sent = []
        for i in range(20):
            f = messages.Features(robot="r1", t=i * 0.1, seq=i, feature_set="paper",
                                  values=[float(i)] * 9, t_ingest_ns=time.time_ns())
            pub.put(f.to_bytes())
            sent.append(f.to_bytes())
        deadline = time.monotonic() + 5
        while len(got) < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got == sent

        esc = messages.Escalation(robot="r1", t=1.0, seq=7, model="m", xs=[0.0] * 9,
                                  p1=[1 / 19] * 19, t_ingest_ns=time.time_ns())
        replies = list(robot.get(keys.escalation("r1"), payload=esc.to_bytes(),
                                 target=zenoh.QueryTarget.BEST_MATCHING, timeout=5.0))
        oks = [r.ok for r in replies if r.ok is not None]
        assert len(oks) == 1, [str(r.err.payload.to_string()) for r in replies if r.err]
        rep = messages.Stage2Reply.from_bytes(oks[0].payload)
        assert (rep.seq, rep.label, rep.worker) == (7, 5, "site-b")
        assert answered == [keys.escalation("r1")]

        token.undeclare()
        assert gone.wait(10), "token removal did not cross the mesh"
        for e in (pub, live, qbl, sub):
            e.undeclare()
    finally:
        for s in (robot, worker):
            if s is not None:
                s.close()
        for r in (b, a):
            if r is not None:
                assert stop_process(r.proc) == 0


def test_example_subscriber_needs_nothing_of_ours(router, zsession):
    session = zsession(router.endpoint)
    # Block every hexfault import in the example's interpreter: plain zenoh + msgpack only.
    code = ("import sys, runpy; sys.modules['hexfault'] = None; "
            "sys.argv = ['subscribe_faults.py'] + sys.argv[1:]; "
            f"runpy.run_path({str(REPO / 'examples' / 'subscribe_faults.py')!r}, "
            "run_name='__main__')")
    proc = subprocess.Popen(
        [PYTHON, "-c", code, "--connect", router.endpoint, "--count", "3", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        pub = session.declare_publisher(keys.fault("r7"), encoding=messages.Decision.encoding())
        deadline = time.monotonic() + 15
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        sent = []
        for i in range(3):
            d = messages.decision_for(3 * i - 1, robot="r7", t=float(i), seq=i, confidence=0.8,
                                      stage=1 + i % 2, theta=0.6, model="m", t_ingest_ns=1)
            pub.put(d.to_bytes())
            sent.append(d.to_dict())
        out, err = proc.communicate(timeout=15)
        pub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert [json.loads(line) for line in out.splitlines()] == sent


@pytest.fixture(scope="module")
def default_model() -> Path:
    from hexfault.cli.default_model import ensure_default_model

    return ensure_default_model(progress=False)


def _real_vectors(model: Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """Feature vectors of four short MuJoCo runs (healthy, then joints 2, 3 and 16 locked
    mid-walk), in the default model's feature set, with the stage the bundle itself gives each
    one. Four runs, not two: a better default model escalates fewer vectors (the 16-run recipe
    sends 2 of the 28 of a healthy and a joint-3 run to stage 2, 15 of the 57 of these four),
    and the test needs a few."""
    from hexfault.inference.bundle import load_bundle
    from hexfault.method.dataset import feature_matrix
    from hexfault.simulator.dataset import rows_to_dataset, simulate_runs
    from hexfault.simulator.presets import run_specs

    specs = run_specs("realistic", 1, 8.0, 11, ("locked",))
    # specs[k] is class k - 1: healthy, joints 2, 3 and 16.
    ds = rows_to_dataset(simulate_runs([specs[0], specs[3], specs[4], specs[17]], 0.5, jobs=1,
                                       progress=False))
    bundle = load_bundle(model)
    x = feature_matrix(ds, bundle.feature_set)
    _, _, stage = bundle.predict(x)
    return bundle.feature_set, x, np.asarray(ds.t, dtype=float), np.asarray(stage)


def test_real_stage1_at_site_a_escalates_to_real_stage2_at_site_b(default_model, tmp_path):
    """Two router processes; the robot's stage 1 on router A, the stage-2 worker on
    router B; escalations cross the mesh and come back as stage-2 decisions, none degraded."""
    feature_set, x, t, want_stage = _real_vectors(default_model)
    assert (want_stage == 2).sum() >= 3, f"too few escalating vectors: {np.bincount(want_stage)}"
    probe_x = x[int(np.nonzero(want_stage == 2)[0][0])]
    pa, pb = free_port(), free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    a = _start_router_with("edge-router.json5", pa)
    b = None
    procs: list[subprocess.Popen] = []
    logs = []
    session = None
    decisions: dict[str, list[messages.Decision]] = {"r1": [], "probe": []}
    lock = threading.Lock()

    def spawn(name: str, *argv: str) -> None:
        fh = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed in finally
        logs.append(fh)
        procs.append(subprocess.Popen([PYTHON, "-m", *argv], env=env, stdout=fh, stderr=fh,
                                      stdin=subprocess.DEVNULL))

    def on_fault(s: zenoh.Sample) -> None:
        d = messages.Decision.from_bytes(s.payload)
        with lock:
            decisions.setdefault(d.robot, []).append(d)

    def features(robot: str, seq: int, tt: float, values: np.ndarray) -> bytes:
        return messages.Features(robot=robot, t=float(tt), seq=seq, feature_set=feature_set,
                                 values=[float(v) for v in values],
                                 t_ingest_ns=time.time_ns()).to_bytes()

    meter = StallMeter().start()  # when this VM stopped during the run
    try:
        b = _start_router_with("site-b-router.json5", pb, connect=[a.endpoint])
        # As the systemd units run them, with the test's loopback endpoints replacing the
        # files' hosts.
        spawn("stage2", "hexfault.stage2", "--zenoh-config",
              str(LAB / "stage2-worker.json5"), "--connect", b.endpoint,
              "--model", str(default_model), "--instance", "siteb", "--log-level", "WARNING")
        spawn("stage1", "hexfault.stage1", "--zenoh-config",
              str(LAB / "robot-client.json5"), "--connect", a.endpoint,
              "--model", str(default_model), "--robot", "r1", "--robot", "probe",
              "--instance", "r1", "--log-level", "WARNING")
        session = _client("robot-client.json5", a.endpoint)  # the robot's side, site A
        sub = session.declare_subscriber(keys.ALL_FAULT, on_fault)
        want = {keys.alive("stage2", "siteb"), keys.alive("stage1", "r1")}
        deadline = time.monotonic() + 20
        alive: set[str] = set()
        while time.monotonic() < deadline:
            alive = {str(r.ok.key_expr) for r in
                     session.liveliness().get(keys.ALL_ALIVE, timeout=1) if r.ok is not None}
            if want <= alive:
                break
            time.sleep(0.1)
        assert want <= alive, f"services not alive through the mesh: {sorted(alive)}"
        # The first escalations after the routers link can be lost or time out (the
        # early-loss window of docs/deploy.md): probe with an escalating vector on a robot of
        # its own until one full round trip A -> B -> A gives a real stage-2 answer.
        deadline = time.monotonic() + 20
        seq = 0
        while time.monotonic() < deadline:
            session.put(keys.features("probe"), features("probe", seq, seq * 0.5, probe_x))
            seq += 1
            time.sleep(0.25)
            with lock:
                if any(d.stage == 2 and not d.degraded for d in decisions["probe"]):
                    break
        with lock:
            probes = list(decisions["probe"])
        assert any(d.stage == 2 and not d.degraded for d in probes), (
            f"no stage-2 answer across the mesh after {seq} probes: "
            f"{[(d.stage, d.reason) for d in probes]}"
        )
        pub = session.declare_publisher(keys.features("r1"),
                                        encoding=messages.Features.encoding())
        for i in range(len(x)):
            pub.put(features("r1", i, t[i], x[i]))
            time.sleep(0.05)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with lock:
                if len(decisions["r1"]) >= len(x):
                    break
            time.sleep(0.05)
        time.sleep(0.3)  # a duplicate would arrive now
        pub.undeclare()
        sub.undeclare()
    finally:
        meter.stop()
        if session is not None:
            session.close()
        codes = [stop_process(p) for p in reversed(procs)]
        for r in (b, a):
            if r is not None:
                stop_process(r.proc)
        for fh in logs:
            fh.close()
    service_logs = {f.name: f.read_text(errors="replace")[-2000:]
                    for f in tmp_path.glob("*.log")}
    assert codes == [0] * len(procs), (codes, service_logs)
    got = decisions["r1"]
    assert sorted(d.seq for d in got) == list(range(len(x))), (len(got), service_logs)
    # No stage-2 deadline missed across the mesh, unless this VM had just stopped.
    degraded = [(d.seq, d.reason) for d in meter.unexplained(got)]
    assert not degraded, f"degraded decisions: {degraded} (VM stops: {meter.frozen})"
    stage2 = [d for d in got if d.stage == 2]
    assert stage2, f"no decision with stage == 2 (stages {[d.stage for d in got]})"
    # The worker at site B answered exactly the vectors the bundle escalates.
    by_seq = {d.seq: d.stage for d in got}
    assert [by_seq[i] for i in range(len(x))] == want_stage.tolist()
