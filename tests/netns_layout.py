"""The shipped robot/edge layout in two network namespaces, for the netns fault tests and
``benchmarks/bench_faults.py`` (importable without pytest).

The robot runs in its own network namespace, joined to this one (the edge) by a veth pair
that :class:`RobotNetns` creates and removes. Everything is rendered by ``hexfault deploy
render`` from a fleet file with a ``[robot_router]`` section and runs with those files, mutual
TLS and access control on every link:

- robot namespace: ``hexfault router`` (``robot-router-r1.json5``: loopback listener, linked
  to the edge router with the robot's certificate), a simulator sending MAVLink 2 to the
  featurizer on loopback, featurizer and stage 1 (``robot-r1.json5``, clients of the robot
  router), and a watcher (robot certificate, on the robot router) that counts the feature
  vectors, decisions and fault states the robot sees, with their wall-clock receive times;
- edge namespace: the edge router (``edge-router.json5``), a stage-2 worker and the recorder.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

from support import PYTHON, free_port, stop_process, wait_port

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def netns_unavailable() -> str | None:
    """Why the robot cannot get its own network namespace here, or None if it can."""
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "needs iproute2's ip"
    return None


@dataclass
class RobotNetns:
    """A network namespace for the robot and a veth pair to it (``10.x.y.1`` here, ``.2``
    there). Use as a context manager; :meth:`link` sets the edge side down or up."""

    name: str = ""
    veth: str = ""
    edge_ip: str = ""
    robot_ip: str = ""

    def __enter__(self) -> RobotNetns:
        pid = os.getpid()
        self.name, self.veth = f"hxrob{pid}", f"hxr{pid % 100000}"
        peer = f"hxs{pid % 100000}"
        net = f"10.{150 + pid % 50}.{(pid // 50) % 250}"
        self.edge_ip, self.robot_ip = f"{net}.1", f"{net}.2"
        try:
            _ip("netns", "add", self.name)
            _ip("link", "add", self.veth, "type", "veth", "peer", "name", peer)
            _ip("link", "set", peer, "netns", self.name)
            _ip("addr", "add", f"{self.edge_ip}/30", "dev", self.veth)
            _ip("link", "set", self.veth, "up")
            self.exec_ip("addr", "add", f"{self.robot_ip}/30", "dev", peer)
            self.exec_ip("link", "set", peer, "up")
            self.exec_ip("link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def exec_ip(self, *args: str) -> None:
        _ip("netns", "exec", self.name, "ip", *args)

    def link(self, up: bool) -> None:
        """Set the edge end of the veth pair up or down (the robot is cut off while down)."""
        _ip("link", "set", self.veth, "up" if up else "down")

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run inside the robot's namespace (``ip netns exec`` execs it in place,
        so the process id is the program's own and signals reach it)."""
        return ["ip", "netns", "exec", self.name, *argv]

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["ip", "link", "del", self.veth], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)


# Runs in the robot namespace with the robot's certificate, on the robot router: argv[1] is
# JSON {"config": robot-r1.json5, "seconds": s, "out": path}; runs until SIGTERM or for that
# long. Writes JSON lists of receive times (ns) of features, of (time, seq, t, stage,
# degraded) of decisions, and of fault-state times.
ROBOT_WATCHER = textwrap.dedent("""
    import json, sys, threading, time
    from hexfault.runtime.service import install_signal_handlers
    from hexfault.shutdown import wait_stop
    stop = threading.Event()
    install_signal_handlers(stop)  # not Event.set in a handler: it can deadlock
    from hexfault.runtime import keys, messages, zconf
    a = json.loads(sys.argv[1])
    lock = threading.Lock()
    seen = {"features": [], "decisions": [], "status": [], "r2_replies": 0}
    def on_features(s):
        with lock:
            seen["features"].append(time.time_ns())
    def on_fault(s):
        try:
            d = messages.Decision.from_bytes(s.payload.to_bytes())
        except Exception:
            return
        with lock:
            seen["decisions"].append([time.time_ns(), d.seq, d.t, d.stage, bool(d.degraded)])
    def on_status(s):
        with lock:
            seen["status"].append(time.time_ns())
    cfg = zconf.make_config(file=a["config"], connect_timeout_s=20)
    subs = []
    with zconf.open_session(cfg, subs) as s:
        subs += [s.declare_subscriber(keys.features("r1"), on_features),
                 s.declare_subscriber(keys.fault("r1"), on_fault),
                 s.declare_subscriber(keys.status("r1"), on_status)]
        print("ready", flush=True)
        # Through the robot router, robot r1's certificate is still robot r1's at the edge:
        # another robot's decisions and escalations must not cross.
        for n in range(5):
            d = messages.decision_for(-1, robot="r2", t=n * 0.1, seq=n, confidence=0.9,
                                      stage=1, theta=0.5, model="m", t_ingest_ns=time.time_ns())
            s.put(keys.fault("r2"), d.to_bytes())
        seen["r2_replies"] = sum(r.ok is not None for r in s.get(keys.escalation("r2"),
                                                                 timeout=2))
        wait_stop(stop, a["seconds"])  # sliced: a SIGTERM while stopped still ends it
        with lock:
            text = json.dumps(seen)
        # Written before the session closes: a close that hangs on a disturbed link (the
        # test's stop then kills this process) must not lose what was seen.
        with open(a["out"], "w") as fh:
            fh.write(text)
        print("done", flush=True)
""")


@dataclass
class Layout:
    """The robot (in ``ns``) and the edge (here), started by :meth:`start`.

    Attributes:
        ns: the robot's namespace.
        work: a directory for the PKI, rendered files, logs and the recording.
        model: a model bundle (stage 1, stage 2 and the featurizer's feature set).
        watch_s: how long the robot watcher runs, s (it must outlast the run).
    """

    ns: RobotNetns
    work: Path
    model: Path
    watch_s: float
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    argvs: dict[str, list[str]] = field(default_factory=dict)
    edge_port: int = 0
    robot_port: int = 0
    mavlink_port: int = 0

    @property
    def rec_dir(self) -> Path:
        return self.work / "rec"

    @property
    def zdir(self) -> Path:
        return self.work / "zenoh"

    def render(self) -> None:
        """CA, certificates (the edge router's with the veth address) and the fleet's files,
        through the real CLI."""
        from hexfault.runtime import pki

        d = self.work / "pki"
        pki.init_ca(d)
        pki.issue(d, "edge", "edge", hosts=["localhost", "127.0.0.1", self.ns.edge_ip])
        for role, name in [("robot", "r1"), ("worker", "w1"), ("recorder", "recorder")]:
            pki.issue(d, role, name)
        self.edge_port, self.robot_port = free_port(), free_port()
        fleet = self.work / "fleet.toml"
        fleet.write_text(textwrap.dedent(f"""
            [router]
            name = "edge"
            listen = ["tls/127.0.0.1:{self.edge_port}", "tls/{self.ns.edge_ip}:{self.edge_port}"]
            connect = ["tls/{self.ns.edge_ip}:{self.edge_port}"]
            tls_dir = "{d}"
            [robot_router]
            listen = ["tls/127.0.0.1:{self.robot_port}"]
            [fleet]
            robots = ["r1"]
            workers = ["w1"]
            recorders = ["recorder"]
        """))
        subprocess.run([PYTHON, "-m", "hexfault", "deploy", "render", "--fleet", str(fleet),
                        "--out", str(self.zdir)], check=True, capture_output=True, env=ENV)

    def spawn(self, name: str, argv: list[str], robot: bool = False) -> subprocess.Popen:
        """Start (or restart) part ``name``; ``robot``: inside the robot's namespace."""
        full = self.ns.argv(argv) if robot else argv
        self.argvs[name] = full
        fh = open(self.work / f"{name}.log", "ab")  # noqa: SIM115 - the child owns it
        p = subprocess.Popen(full, env=ENV, stdout=fh, stderr=fh, stdin=subprocess.DEVNULL)
        fh.close()
        self.procs[name] = p
        return p

    def restart(self, name: str) -> subprocess.Popen:
        argv = self.argvs[name]
        fh = open(self.work / f"{name}.log", "ab")  # noqa: SIM115
        p = subprocess.Popen(argv, env=ENV, stdout=fh, stderr=fh, stdin=subprocess.DEVNULL)
        fh.close()
        self.procs[name] = p
        return p

    def start_edge(self) -> None:
        z = self.zdir
        ep = ["--connect", f"tls/127.0.0.1:{self.edge_port}"]  # the edge's own loopback
        self.spawn("edge-router", [PYTHON, "-m", "hexfault.router", "--zenoh-config",
                                   str(z / "edge-router.json5"), "--instance", "edge",
                                   "--log-level", "WARNING"])
        wait_port(self.edge_port, proc=self.procs["edge-router"])
        self.spawn("stage2", [PYTHON, "-m", "hexfault.stage2", "--zenoh-config",
                              str(z / "worker-w1.json5"), *ep, "--model", str(self.model),
                              "--instance", "w1", "--log-level", "WARNING"])
        self.spawn("recorder", [PYTHON, "-m", "hexfault.recorder", "--zenoh-config",
                                str(z / "recorder-recorder.json5"), *ep, "--instance",
                                "recorder", "--out", str(self.rec_dir), "--flush-interval",
                                "0.2", "--log-level", "WARNING"])

    def start_robot(self) -> None:
        z = self.zdir
        self.mavlink_port = free_port()
        robot_cfg = str(z / "robot-r1.json5")
        self.spawn("robot-router", [PYTHON, "-m", "hexfault.router", "--zenoh-config",
                                    str(z / "robot-router-r1.json5"), "--instance", "r1",
                                    "--log-level", "WARNING"], robot=True)
        self.spawn("watcher", [PYTHON, "-c", ROBOT_WATCHER, json.dumps(
            {"config": robot_cfg, "seconds": self.watch_s,
             "out": str(self.work / "watcher.json")})], robot=True)
        self.spawn("stage1", [PYTHON, "-m", "hexfault.stage1", "--zenoh-config", robot_cfg,
                              "--robot", "r1", "--model", str(self.model),
                              "--connect-timeout", "20", "--log-level", "WARNING"], robot=True)
        self.spawn("featurizer", [
            PYTHON, "-m", "hexfault.featurizer", "--zenoh-config", robot_cfg, "--robot", "r1",
            "--model", str(self.model), "--connect-timeout", "20",
            "--source", f"mavlink:udpin:127.0.0.1:{self.mavlink_port}",
            "--mavlink-system-id", "1", "--log-level", "WARNING"], robot=True)

    def start_sim(self, seconds: float, fault: str | None = None) -> None:
        """The simulated robot (seed 11, 50 Hz); ``fault``: ``J@Ts`` (a locked joint)."""
        self.spawn("sim", [PYTHON, "-m", "hexfault", "--log-level", "WARNING", "sim",
                           "--mavlink", f"udpout:127.0.0.1:{self.mavlink_port}", "--robot",
                           "r1", "--robot-id", "1", "--seed", "11", "--rate", "50",
                           "--duration", str(seconds),
                           *(["--fault", fault] if fault else [])], robot=True)

    def wait_decisions(self, timeout_s: float = 60.0) -> None:
        """Wait until the recorder has written a decision of r1 (the whole chain is up)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for name, p in self.procs.items():
                if p.poll() is not None and name != "sim":
                    raise RuntimeError(f"{name} exited with {p.returncode}: "
                                       f"{(self.work / f'{name}.log').read_text()[-2000:]}")
            if any(True for _ in self.decisions()):
                return
            time.sleep(0.5)
        raise TimeoutError("no decision reached the edge recording")

    def decisions(self, robot: str = "r1") -> list[tuple[int, object]]:
        """(log_time ns, Decision) of ``robot`` in the edge recording, in file order."""
        from hexfault.runtime import keys, messages, recording

        out = []
        for f in sorted(self.rec_dir.glob("*.mcap")):
            with contextlib.suppress(Exception):  # a file being written: its complete chunks
                for _s, ch, m in recording.iter_file(f):
                    if ch.topic == keys.fault(robot) and ch.message_encoding == "msgpack":
                        out.append((int(m.log_time), messages.Decision.from_bytes(m.data)))
        return out

    def recorder_counters(self) -> dict[str, int]:
        """The last recorder health counters in the recording (summed over restarts)."""
        from hexfault.runtime import keys, messages, recording

        total: dict[str, int] = {}
        for f in sorted(self.rec_dir.glob("*.mcap")):
            last = None
            for _s, ch, m in recording.iter_file(f):
                if (ch.topic == keys.health("recorder", "recorder")
                        and ch.message_encoding == "msgpack"):
                    last = messages.Health.from_bytes(m.data).counters
            for k, v in (last or {}).items():
                total[k] = total.get(k, 0) + int(v)
        return total

    def signal(self, name: str, sig: int) -> None:
        self.procs[name].send_signal(sig)

    def stop(self, name: str, timeout_s: float = 20.0) -> int:
        return stop_process(self.procs[name], timeout_s)

    def stop_all(self) -> dict[str, int]:
        """Stop every part (the robot's services, then both routers' clients, then the
        routers; each group at once); exit codes by name."""
        codes = {}
        for group in (["sim", "featurizer", "stage1", "watcher"], ["stage2", "recorder"],
                      ["robot-router", "edge-router"]):
            ps = {n: self.procs[n] for n in group if n in self.procs}
            for p in ps.values():
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGCONT)  # a stopped part must be able to exit
                    p.terminate()
            for n, p in ps.items():
                # Wait only: a second SIGTERM (stop_process sends one) can land after the
                # part's handler ran and Python's finalisation put the default action back
                # while Zenoh's runtime is still shutting down, and the part then "dies of
                # SIGTERM" (-15) on a clean stop (seen once in a full CI run).
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    codes[n] = stop_process(p, 1)  # still running: SIGTERM again, then SIGKILL
                else:
                    codes[n] = p.returncode
        return codes

    def watched(self) -> dict[str, list]:
        """Stop the robot watcher; what it saw."""
        self.stop("watcher")
        return json.loads((self.work / "watcher.json").read_text())


def log_tail(work: Path, n: int = 1500) -> str:
    """The end of every part's log, for an assertion message."""
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-n:]}"
                     for p in sorted(work.glob("*.log")))


if __name__ == "__main__":  # pragma: no cover - a manual smoke run
    sys.exit("import this module")
