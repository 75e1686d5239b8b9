"""Deploy files load through make_config; a two-router mesh built from them carries data,
queries and liveliness between sites; the example subscriber works with plain zenoh."""

from __future__ import annotations

import importlib
import json
import os
import re
import shlex
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import PYTHON, REPO, Router, free_port, stop_process, wait_port
from hexfault import keys, messages, zconf

DEPLOY = REPO / "deploy"
ZENOH_FILES = sorted((DEPLOY / "zenoh").glob("*.json5"))
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))
EXPECTED_MODES = {"edge-router": "router", "site-b-router": "router",
                  "robot-client": "client", "stage2-worker": "client"}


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
        resolved.append(arg.replace("%i", "r1"))
    for i, arg in enumerate(resolved):
        if arg == "--zenoh-config":
            name = Path(resolved[i + 1]).name
            assert (DEPLOY / "zenoh" / name).is_file(), f"{unit.name}: {name} not in deploy/zenoh"
    service = resolved[0]
    module = importlib.import_module(f"hexfault.{service}.main")
    parser = module.build_parser()
    parser.exit_on_error = False
    parser.parse_args(resolved[1:])  # raises SystemExit on an unknown flag


def _start_router_with(file: str, port: int, connect: list[str] | None = None) -> Router:
    cmd = [PYTHON, "-m", "hexfault.router", "--zenoh-config", str(DEPLOY / "zenoh" / file),
           "--listen", f"tcp/127.0.0.1:{port}", "--log-level", "WARNING",
           "--instance", file.split(".")[0]]
    # Flags replace the file's endpoints: the files name real hosts, the test uses loopback.
    for ep in connect or []:
        cmd += ["--connect", ep]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    wait_port(port, proc=proc)
    return Router(proc, port)


def _client(file: str, endpoint: str) -> zenoh.Session:
    return zconf.open_raw(zconf.make_config(connect=[endpoint], file=DEPLOY / "zenoh" / file))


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
