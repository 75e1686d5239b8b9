"""``hexfault up``: the whole pipeline on one machine, each part its own process.

Started in this order (each waits for the previous to be reachable / alive):

1. the Zenoh router (``python -m hexfault.router``) on ``--listen``;
2. the recorder (``--record DIR``) on ``hexfault/**``, and with ``--foxglove [PORT]`` the
   Foxglove bridge (``hexfault foxglove``, a WebSocket server on 127.0.0.1:PORT);
3. one stage-2 worker;
4. per robot ``r<k>``: stage 1 (``--robot r<k>``) and a featurizer reading MAVLink on a free
   loopback UDP port (``--source mavlink:udpin:127.0.0.1:<port>``);
5. per robot a MuJoCo simulator (``hexfault sim --mavlink udpout:127.0.0.1:<port>``), the
   ``k``-th ``--fault J@Ts`` going to robot ``k``. The simulator writes its ground truth to a
   JSON-lines file; this launcher relays each record to ``hexfault/<robot>/truth`` (so the
   recorder keeps it and ``hexfault eval`` can score the run). Detectors never read it.

The terminal shows the latest decision per robot with the ground truth next to it. Ctrl-C,
SIGTERM or ``--duration`` stop everything in the reverse order (simulators first, router
last), each with SIGTERM so it drains and flushes; the exit code is 0 when every part stopped
cleanly. Children run in their own process group, so a terminal's Ctrl-C reaches only this
launcher, which then stops them in order.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh

from hexfault.argtypes import non_negative_float, non_negative_int, positive_seconds
from hexfault.errors import ConfigError, HexfaultError, PayloadError
from hexfault.programs import add_program
from hexfault.runtime import keys, zconf
from hexfault.runtime.messages import Decision, Status, Truth
from hexfault.runtime.service import install_signal_handlers
from hexfault.vocab import class_name

log = logging.getLogger("hexfault.up")

PYTHON = sys.executable
DEFAULT_LISTEN = zconf.DEFAULT_ROUTER_LISTEN
#: A child that exits on its own is restarted (as systemd's Restart=on-failure would) at most
#: this many times per run, RESTART_DELAY_S apart; the simulators are not (their end is the
#: robot's walk ending), nor is a child that keeps failing.
MAX_RESTARTS = 5
RESTART_DELAY_S = 1.0
SECURE_LISTEN = f"tls/127.0.0.1:{zconf.DEFAULT_PORT}"
STARTUP_TIMEOUT_S = 60.0


@dataclass
class UpConfig:
    """Settings of ``hexfault up``.

    Attributes:
        listen: the router's endpoint (loopback by default).
        robots: number of simulated robots (``r1`` ... ``rN``).
        faults: ``J@Ts`` per robot, in robot order (robots without one walk healthy).
        fault_mode: ``locked`` (default), ``passive``, ``weak``, ``double`` (given as
            ``J1+J2@Ts``) or ``short-tibia`` (see ``hexfault sim --help``).
        model: model bundle folder; None: the cached default model (trained on first use).
        record: folder for the MCAP recording; None: no recorder.
        duration_s: stop this many wall-clock seconds after the first process started
            (start-up included; the default model, if it must be trained first, is not);
            the shutdown that follows is reported separately. None: until Ctrl-C.
        speed: simulated seconds per wall second.
        rate_hz: telemetry rate of each simulator, Hz.
        features_rate_hz: feature vectors (hence decisions) per robot per second, Hz.
        stage2_timeout_s: stage-1 escalation deadline, s.
        seed: base seed; robot ``k`` walks with seed ``seed + k``.
        terrain: every robot's ground, ``flat`` (default) or ``rough`` (``hexfault sim
            --terrain``: endless smooth bumps, 2-3 cm).
        view: show the live terminal view.
        log_dir: where each child's stderr goes (default: ``<record>/logs`` or a temp dir).
        low_latency: run featurizer, stage 1 and stage 2 as Zenoh peers (direct links on
            loopback, found through the router; the recorder and the view stay clients) and
            hold the CPU wake-up latency at 0 µs (:mod:`hexfault.runtime.realtime`; needs root).
        secure: the secure profile (:mod:`hexfault.cli.secure_up`): mutual TLS on every link,
            the router's access control default deny, one certificate per part.
        pki: the PKI directory of ``secure`` (None: ``$HEXFAULT_CACHE/pki``).
        foxglove_port: also run the Foxglove bridge on this port of 127.0.0.1 (None: not).
        diagnosis: ``NAME=VALUE`` fault-state parameters for every stage 1 (``hexfault stage1
            --diagnosis``; e.g. ``change_weight=4``), checked before anything starts.
        sample_interval_s: seconds between the rows the model was trained on, passed to
            every featurizer (None: the model's; needed for a model trained without ``t``).
    """

    listen: str = DEFAULT_LISTEN
    robots: int = 1
    faults: list[str] = field(default_factory=list)
    fault_mode: str = "locked"
    model: str | Path | None = None
    record: str | Path | None = None
    duration_s: float | None = None
    speed: float = 1.0
    rate_hz: float = 50.0
    features_rate_hz: float = 10.0
    stage2_timeout_s: float = 0.05
    seed: int = 0
    terrain: str = "flat"
    view: bool = True
    log_dir: str | Path | None = None
    low_latency: bool = False
    secure: bool = False
    pki: str | Path | None = None
    foxglove_port: int | None = None
    diagnosis: list[str] = field(default_factory=list)
    sample_interval_s: float | None = None


#: Flags ``--low-latency`` gives the featurizer, stage 1 and stage 2 (docs/pipeline.md).
LOW_LATENCY_ARGS: tuple[str, ...] = ("--mode", "peer", "--cpu-dma-latency", "0")


@dataclass
class _Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    log_path: Path
    log_file: IO[bytes]
    exited_at: float | None = None  # monotonic s, when supervise() first saw it gone


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _host_port(endpoint: str) -> tuple[str, int]:
    try:
        proto, rest = endpoint.split("/", 1)
        host, port = rest.rsplit(":", 1)
        return host.strip("[]"), int(port)
    except ValueError as exc:
        raise ConfigError(f"--listen {endpoint!r}: expected tcp/HOST:PORT") from exc


def _connectable(endpoint: str) -> str:
    """The endpoint clients use to reach a router listening on ``endpoint``."""
    host, port = _host_port(endpoint)
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    return f"{endpoint.split('/', 1)[0]}/{host}:{port}"


class Launcher:
    """Starts, watches and stops the child processes of ``hexfault up``."""

    def __init__(self, config: UpConfig, model: Path, log_dir: Path) -> None:
        self.config = config
        self.model = model
        self.log_dir = log_dir
        self.children: list[_Child] = []
        self.restarts: dict[str, int] = {}
        self.connect = _connectable(config.listen)
        self.robots = [f"r{k}" for k in range(1, config.robots + 1)]
        self.truth_files: dict[str, Path] = {}

    def spawn(self, name: str, argv: list[str]) -> _Child:
        """Start ``python -m ...`` in its own process group, stderr to ``<log_dir>/<name>.log``."""
        log_path = self.log_dir / f"{name}.log"
        fh = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(
            [PYTHON, *argv], stdin=subprocess.DEVNULL, stdout=fh, stderr=fh,
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
        )
        child = _Child(name, argv, proc, log_path, fh)
        self.children.append(child)
        log.debug("started %s (pid %d): %s", name, proc.pid, " ".join(argv))
        return child

    def check_alive(self) -> list[str]:
        """Names of children that exited on their own."""
        return [c.name for c in self.children if c.proc.poll() is not None]

    def supervise(self) -> list[str]:
        """Restart children that exited on their own (not the simulators; at most
        :data:`MAX_RESTARTS` each); return the names of those that could not be restarted."""
        lost = []
        for c in list(self.children):
            code = c.proc.poll()
            if code is None:
                continue
            n = self.restarts.get(c.name, 0)
            if c.name.startswith("sim-") or n >= MAX_RESTARTS:
                lost.append(c.name)
                continue
            if c.exited_at is None:
                c.exited_at = time.monotonic()
            if time.monotonic() - c.exited_at < RESTART_DELAY_S:
                continue
            self.restarts[c.name] = n + 1
            log.warning("%s exited with code %s; restarting it (%d/%d), the rest keep running "
                        "(log %s)", c.name, code, n + 1, MAX_RESTARTS, c.log_path)
            with contextlib.suppress(Exception):
                c.log_file.close()
            self.children.remove(c)
            self.spawn(c.name, c.argv)
        return lost

    def verify_router(self, name: str, config: zenoh.Config, timeout_s: float = 10.0) -> None:
        """Check that the router on :attr:`connect` is the one this run started: its
        liveliness token ``hexfault/alive/router/<name>`` (``name`` unique to this run) must
        show up there. A TCP port that merely accepts connections may be another pipeline's."""
        key = keys.alive("router", name)
        deadline = time.monotonic() + timeout_s
        with zconf.open_session(config) as session:
            while time.monotonic() < deadline:
                self._fail_if_dead("starting the router (is the port taken?)")
                if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
                    return
                time.sleep(0.2)
        raise HexfaultError(
            f"the router answering on {self.connect} is not the one this run started (its "
            f"token {key} never appeared): another pipeline holds the port? pick another "
            "--listen")

    def log_tail(self, name: str, lines: int = 5) -> list[str]:
        """The last ``lines`` lines of child ``name``'s log (where a failing part says why)."""
        c = next(c for c in self.children if c.name == name)
        try:
            return c.log_path.read_text(errors="replace").strip().splitlines()[-lines:]
        except OSError as exc:
            return [f"(log {c.log_path} unreadable: {exc})"]

    def _fail_if_dead(self, what: str) -> None:
        dead = self.check_alive()
        if dead:
            c = next(c for c in self.children if c.name == dead[0])
            raise HexfaultError(f"{dead[0]} exited with {c.proc.returncode} while {what}:\n  "
                                + "\n  ".join(self.log_tail(dead[0])))

    def wait_port(self, timeout_s: float = 20.0) -> None:
        """Wait until the router accepts TCP connections."""
        host, port = _host_port(self.connect)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._fail_if_dead("starting the router")
            with contextlib.suppress(OSError), socket.create_connection((host, port), 0.2):
                return
            time.sleep(0.05)
        raise HexfaultError(f"router did not listen on {self.connect} within {timeout_s} s")

    def wait_alive(self, session: zenoh.Session, tokens: list[str], stop: threading.Event,
                   timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        """Wait until every liveliness token in ``tokens`` exists."""
        deadline = time.monotonic() + timeout_s
        missing = set(tokens)
        while missing and time.monotonic() < deadline and not stop.is_set():
            self._fail_if_dead("starting up")
            for reply in session.liveliness().get(keys.ALL_ALIVE, timeout=1.0):
                if reply.ok is not None:
                    missing.discard(str(reply.ok.key_expr))
            if missing:
                time.sleep(0.2)
        if missing and not stop.is_set():
            raise HexfaultError(f"not alive after {timeout_s} s: {', '.join(sorted(missing))}")

    def stop(self, names_in_order: list[list[str]], timeout_s: float = 10.0,
             finish: bool = False) -> dict[str, int]:
        """SIGTERM the children group by group (waiting for each group); return exit codes.

        With ``finish``, any child not named is then killed and the log files are closed.
        """
        codes: dict[str, int] = {}
        by_name = {c.name: c for c in self.children}
        for group in names_in_order:
            live = [by_name[n] for n in group if n in by_name]
            for c in live:
                if c.proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        c.proc.send_signal(signal.SIGTERM)
            for c in live:
                try:
                    codes[c.name] = c.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop within %.0f s: killing it", c.name, timeout_s)
                    c.proc.kill()
                    codes[c.name] = c.proc.wait(5)
        if not finish:
            return codes
        for c in self.children:
            if c.proc.poll() is None:
                log.warning("%s still running at the end: killing it", c.name)
                c.proc.kill()
                codes[c.name] = c.proc.wait(5)
            with contextlib.suppress(Exception):
                c.log_file.close()
        return codes


class TruthRelay:
    """Tails the simulators' truth files and publishes each record on ``hexfault/<r>/truth``."""

    def __init__(self, session: zenoh.Session, files: dict[str, Path],
                 sessions: dict[str, zenoh.Session] | None = None) -> None:
        # ``sessions``: one per robot in the secure profile (truth is robot data: only the
        # robot's own certificate may put it).
        self.session = session
        self.files = files
        self.pubs = {r: (sessions or {}).get(r, session).declare_publisher(
                         keys.truth(r), encoding=Truth.encoding()) for r in files}
        self.latest: dict[str, Truth] = {}
        self.published = 0
        self.bad = 0
        self._pos = dict.fromkeys(files, 0)
        self._partial = dict.fromkeys(files, "")

    def poll(self) -> None:
        """Publish every complete new line of every truth file."""
        for robot, path in self.files.items():
            try:
                with open(path, encoding="utf-8") as fh:
                    fh.seek(self._pos[robot])
                    data = fh.read()
                    self._pos[robot] = fh.tell()
            except FileNotFoundError:
                continue
            text = self._partial[robot] + data
            lines = text.split("\n")
            self._partial[robot] = lines.pop()  # an unfinished last line waits for more
            for line in lines:
                if not line.strip():
                    continue
                try:
                    d = json.loads(line)
                    msg = Truth(robot=robot, t=d["t"], label=d["label"],
                                fault_mode=d["fault_mode"], onset=d["onset"])
                except (ValueError, KeyError, TypeError, PayloadError) as exc:
                    self.bad += 1
                    log.warning("bad truth record in %s: %s", path, exc)
                    continue
                self.pubs[robot].put(msg.to_bytes())
                self.latest[robot] = msg
                self.published += 1

    def close(self) -> None:
        """Undeclare the publishers (idempotent)."""
        for p in self.pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self.pubs = {}


class LiveView:
    """Latest decision per robot, counts, and decision latency, from ``hexfault/*/fault``."""

    def __init__(self, robots: list[str]) -> None:
        self.robots = robots
        self.lock = threading.Lock()
        self.last: dict[str, Decision] = {}
        self.count = dict.fromkeys(robots, 0)
        self.stage2 = dict.fromkeys(robots, 0)
        self.degraded = dict.fromkeys(robots, 0)
        self.faulty = dict.fromkeys(robots, 0)
        self.latency_ms: dict[str, deque[float]] = {r: deque(maxlen=200) for r in robots}
        self.status: dict[str, Status] = {}
        self.bad = 0

    def on_status(self, sample: zenoh.Sample) -> None:
        """Subscriber callback: remember a robot's fault state."""
        try:
            st = Status.from_bytes(sample.payload)
        except PayloadError:
            self.bad += 1
            return
        with self.lock:
            self.status[st.robot] = st

    @staticmethod
    def state_text(st: Status | None) -> str:
        """``FAULT J3 L2-coxa``, ``UNKNOWN FAULT``, ``suspect (J3?)``, ``ok``..., or ``-`` before
        the first status."""
        if st is None:
            return "-"
        if st.state == "fault":
            return f"FAULT J{st.joint} {st.leg}-{st.segment}"
        if st.state == "unknown-fault":
            return "UNKNOWN FAULT"
        if st.state == "suspect":
            return f"suspect (J{st.joint}?)"
        return st.state

    def on_decision(self, sample: zenoh.Sample) -> None:
        """Subscriber callback: remember one decision."""
        try:
            d = Decision.from_bytes(sample.payload)
        except PayloadError:
            self.bad += 1
            return
        now = time.time_ns()
        with self.lock:
            self.last[d.robot] = d
            self.count[d.robot] = self.count.get(d.robot, 0) + 1
            self.stage2[d.robot] = self.stage2.get(d.robot, 0) + (d.stage == 2)
            self.degraded[d.robot] = self.degraded.get(d.robot, 0) + d.degraded
            self.faulty[d.robot] = self.faulty.get(d.robot, 0) + d.fault
            self.latency_ms.setdefault(d.robot, deque(maxlen=200)).append(
                (now - d.t_ingest_ns) / 1e6)

    def render(self, truth: dict[str, Truth], elapsed_s: float) -> str:
        """The view as text."""
        def name(label: int | None) -> str:
            if label is None:
                return "?"
            if label == -1:
                return "healthy"
            return class_name(label)  # "J3 L2-coxa", as the state column and the status say

        lines = [f"hexfault up: {len(self.robots)} robot(s), {elapsed_s:6.1f} s  "
                 "(Ctrl-C stops everything)",
                 f"{'robot':<6} {'t [s]':>7}  {'state':<20} {'decision':<26} {'conf':>5} "
                 f"{'st':>2}  {'truth':<26} {'n':>6} {'st2':>5} {'degr':>5} {'lat ms':>7}"]
        with self.lock:
            for r in self.robots:
                d = self.last.get(r)
                tr = truth.get(r)
                lat = self.latency_ms.get(r)
                med = f"{statistics.median(lat):7.2f}" if lat else "      -"
                dec = name(d.label) + (" DEGRADED" if d is not None and d.degraded else "") \
                    if d is not None else "waiting..."
                state = self.state_text(self.status.get(r))
                lines.append(
                    f"{r:<6} {d.t if d else float('nan'):7.1f}  {state:<20} {dec:<26} "
                    f"{d.confidence if d else float('nan'):5.2f} {d.stage if d else '-':>2}  "
                    f"{name(tr.label) if tr else '?':<26} {self.count.get(r, 0):>6} "
                    f"{self.stage2.get(r, 0):>5} {self.degraded.get(r, 0):>5} {med}"
                )
        return "\n".join(lines)


def rough_ground_hint(config: UpConfig) -> str | None:
    """A hint for a run on rough ground without a hold on unsteady decisions (None otherwise).

    Healthy walks on bumps are where decisions look most like faults; the hold removed the
    default model's false declarations there (README section 7, *A robot healthy for hours on
    rough ground*). It is not the default because it costs time to declare on flat ground too.
    """
    if config.terrain != "rough":
        return None
    from hexfault.stage1.cli import diagnosis_overrides

    # Parsed as every stage 1 will parse it (the last NAME=VALUE wins); 0 is the default.
    given = diagnosis_overrides(argparse.Namespace(diagnosis=config.diagnosis))
    if given.get("unsteady_hold_s", 0.0) > 0:
        return None
    return ("rough ground: the fault state runs without a hold on unsteady decisions; "
            "--diagnosis unsteady_hold_s=0.5 removed the default model's 2 false "
            "declarations in 20 rough robot-hours (README section 7, rough-hours)")


def main(config: UpConfig) -> int:
    """Run the pipeline until Ctrl-C/SIGTERM or ``duration_s``; 0 when all stopped cleanly."""
    from hexfault.simulator.cli import parse_fault

    if config.robots < 1:
        raise ConfigError("--robots must be >= 1")
    if len(config.faults) > config.robots:
        raise ConfigError(f"{len(config.faults)} --fault flags for {config.robots} robot(s): "
                          "the k-th --fault goes to robot k")
    for f in config.faults:
        parse_fault(f)  # ConfigError on a bad J@Ts
    record = Path(config.record) if config.record else None
    if record is not None and record.is_dir():
        # The recorder adds files to a folder; two runs in one would be evaluated as one.
        old = sorted(p.name for p in record.glob("*.mcap"))
        if old:
            raise ConfigError(f"--record {record} already holds {len(old)} recording file(s) "
                              f"({', '.join(old[:3])}{', ...' if len(old) > 3 else ''}): "
                              "give each run its own folder (or remove them)")
    if config.model is None:
        from hexfault.cli.default_model import ensure_default_model

        model = ensure_default_model(progress=True)
    else:
        model = Path(config.model)
        if not (model / "manifest.json").is_file():
            raise ConfigError(f"--model {model}: not a model bundle (no manifest.json)")
    log.info("model: %s", model)
    temp_logs = False
    if config.log_dir:
        log_dir = Path(config.log_dir)
    elif record is not None:
        log_dir = record / "logs"
    else:
        import tempfile

        log_dir = Path(tempfile.mkdtemp(prefix="hexfault-up-"))
        temp_logs = True
    log_dir.mkdir(parents=True, exist_ok=True)

    stop = threading.Event()

    # stop is set on a helper thread, not in the handler (which can deadlock: see
    # install_signal_handlers).
    install_signal_handlers(
        stop, lambda signum: log.info("received %s: stopping", signal.Signals(signum).name))

    ln = Launcher(config, model, log_dir)
    conn = ["--connect", ln.connect, "--connect-timeout", "10"]
    fast = list(LOW_LATENCY_ARGS) if config.low_latency else []
    sec = _secure_profile(config, ln, log_dir)

    def tls(role: str, name: str) -> list[str]:
        return sec.argv(role, name) if sec is not None else []

    def mav_key(robot: str) -> list[str]:
        # The secure profile signs MAVLink 2 between each simulator and its featurizer.
        return ["--mavlink-signing-key", str(sec.mavlink_key(robot))] if sec is not None else []

    extra_sessions = contextlib.ExitStack()
    order: list[list[str]] = []
    t_start = time.monotonic()
    t_run: float | None = None
    t_stop: float | None = None
    codes: dict[str, int] = {}
    try:
        router_name = f"up-{os.getpid()}"  # unique to this run: see verify_router
        ln.spawn("router", ["-m", "hexfault.router", "--listen", config.listen,
                            "--name", router_name, "--log-level", "WARNING",
                            *(sec.router_argv() if sec is not None else [])])
        ln.wait_port()
        ln.verify_router(router_name, sec.session_config("operator", "up") if sec is not None
                         else zconf.make_config(connect=[ln.connect], connect_timeout_s=10))
        tokens = [keys.alive("router", router_name)]
        if record is not None:
            ln.spawn("recorder", ["-m", "hexfault.recorder", "--out", str(record), *conn,
                                  *tls("recorder", "recorder")])
            tokens.append(keys.alive("recorder", "recorder"))
        if config.foxglove_port is not None:
            ln.spawn("foxglove", ["-m", "hexfault.foxglove", "--port", str(config.foxglove_port),
                                  *conn])
            tokens.append(keys.alive("foxglove", "foxglove"))
        ln.spawn("stage2", ["-m", "hexfault.stage2", "--model", str(model), "--instance",
                            "w1", *conn, *fast, *tls("worker", "w1")])
        tokens.append(keys.alive("stage2", "w1"))
        ports: dict[str, int] = {}
        for r in ln.robots:
            ports[r] = _free_udp_port()
            ln.spawn(f"stage1-{r}", ["-m", "hexfault.stage1", "--model", str(model), "--robot",
                                     r, "--stage2-timeout", str(config.stage2_timeout_s),
                                     *(f"--diagnosis={d}" for d in config.diagnosis),
                                     *conn, *fast, *tls("robot", r)])
            ln.spawn(f"featurizer-{r}", [
                "-m", "hexfault.featurizer", "--model", str(model), "--robot", r,
                "--source", f"mavlink:udpin:127.0.0.1:{ports[r]}",
                "--rate", str(config.features_rate_hz), *conn, *fast, *tls("robot", r),
                "--mavlink-system-id", str(ln.robots.index(r) + 1), *mav_key(r),
                *(["--sample-interval", str(config.sample_interval_s)]
                  if config.sample_interval_s is not None else [])])
            tokens += [keys.alive("stage1", r), keys.alive("featurizer", r)]
        own = (sec.session_config("operator", "up") if sec is not None
               else zconf.make_config(connect=[ln.connect], connect_timeout_s=10))
        with extra_sessions, zconf.open_session(own) as session:
            robot_sessions = {} if sec is None else {
                r: extra_sessions.enter_context(zconf.open_session(
                    sec.session_config("robot", r))) for r in ln.robots}
            view = LiveView(ln.robots)
            sub = session.declare_subscriber(keys.ALL_FAULT, view.on_decision)
            status_sub = session.declare_subscriber(keys.ALL_STATUS, view.on_status)
            ln.wait_alive(session, tokens, stop)
            for k, r in enumerate(ln.robots):
                truth_path = log_dir / f"truth-{r}.jsonl"
                ln.truth_files[r] = truth_path
                argv = ["-m", "hexfault", "--log-level", "WARNING", "sim",
                        "--mavlink", f"udpout:127.0.0.1:{ports[r]}", "--robot", r,
                        "--robot-id", str(k + 1), "--seed", str(config.seed + k + 1),
                        "--rate", str(config.rate_hz), "--speed", str(config.speed),
                        "--terrain", config.terrain, "--truth", str(truth_path), *mav_key(r)]
                if k < len(config.faults):
                    argv += ["--fault", config.faults[k], "--fault-mode", config.fault_mode]
                ln.spawn(f"sim-{r}", argv)
            relay = TruthRelay(session, ln.truth_files, robot_sessions)
            order = [[f"sim-{r}" for r in ln.robots], [f"featurizer-{r}" for r in ln.robots],
                     [f"stage1-{r}" for r in ln.robots], ["stage2"], ["recorder", "foxglove"],
                     ["router"]]
            hint = rough_ground_hint(config)
            if hint is not None:
                log.warning(hint)
            log.info("pipeline up: %d robot(s), router %s, logs in %s", len(ln.robots),
                     config.listen, log_dir)
            if config.foxglove_port is not None:
                log.info("live in Foxglove: open ws://127.0.0.1:%d (layout "
                         "deploy/foxglove/hexfault.json)", config.foxglove_port)
            tty = sys.stdout.isatty()
            t_run = time.monotonic()
            next_view = 0.0
            while not stop.is_set():
                relay.poll()
                now = time.monotonic()
                if config.duration_s is not None and now - t_start >= config.duration_s:
                    break
                dead = ln.supervise()
                if dead:
                    log.error("%s exited on its own; stopping (see %s)", ", ".join(dead),
                              log_dir)
                    for name in dead:
                        # The reason is at the end of its log: show it, not only the path.
                        print(f"hexfault up: {name} exited:\n  " + "\n  ".join(
                            ln.log_tail(name)), file=sys.stderr)
                    break
                if config.view and now >= next_view:
                    text = view.render(relay.latest, now - t_run)
                    sys.stdout.write(("\x1b[H\x1b[2J" + text + "\n") if tty else text + "\n")
                    sys.stdout.flush()
                    next_view = now + (0.5 if tty else 5.0)
                stop.wait(0.1)
            t_stop = time.monotonic()
            # Simulators first; the truth relay keeps going until they are gone.
            codes.update(ln.stop([order[0]]))
            relay.poll()
            time.sleep(0.3)  # let the last samples through featurizer and stage 1
            relay.close()
            sub.undeclare()
            status_sub.undeclare()
            if config.view:
                print(view.render(relay.latest, time.monotonic() - t_run))
    finally:
        rest = order[1:] if order else [[c.name for c in reversed(ln.children)]]
        codes.update(ln.stop(rest, finish=True))
    bad = {n: c for n, c in codes.items() if c != 0}
    if sec is not None:
        log.info("secure profile: certificates in %s", sec.pki_dir)
    end = time.monotonic()
    ran = (t_stop if t_stop is not None else end) - t_start
    log.info("ran %.1f s (pipeline up after %s), stopped in %.1f s%s", ran,
             f"{t_run - t_start:.1f} s" if t_run is not None else "-",
             end - (t_stop if t_stop is not None else end),
             "" if not bad else f"; non-zero exits: {bad}")
    if bad:
        print(f"hexfault up: parts exited with errors: {bad} (logs in {log_dir})",
              file=sys.stderr)
        return 1
    if temp_logs:
        # Nothing failed and no --log-dir/--record asked for them: do not leave them in /tmp.
        import shutil

        shutil.rmtree(log_dir, ignore_errors=True)
    return 0


def _secure_profile(config: UpConfig, ln: Launcher, log_dir: Path):  # noqa: ANN202
    """The :class:`~hexfault.cli.secure_up.SecureProfile` of a ``--secure`` run, else None."""
    tls_listen = config.listen.startswith("tls/")
    if not config.secure:
        if tls_listen:
            raise ConfigError(f"--listen {config.listen}: tls/ endpoints need --secure")
        return None
    if not tls_listen:
        raise ConfigError(f"--secure with --listen {config.listen}: the secure profile has "
                          "only tls/ links (e.g. --listen tls/127.0.0.1:7447)")
    if config.low_latency:
        raise ConfigError("--low-latency links services as Zenoh peers, which bypass the "
                          "router's access control (zenoh issue 2137): not with --secure")
    from hexfault.cli.secure_up import SecureProfile, default_pki_dir

    sec = SecureProfile(Path(config.pki) if config.pki else default_pki_dir(), config.listen,
                        ln.connect, ln.robots)
    sec.prepare(log_dir / "zenoh")
    viewer = sec.tls("viewer", "viewer")
    log.info("secure profile: mutual TLS with the CA %s; outside tools connect to %s with "
             "--tls-ca %s --tls-cert %s --tls-key %s (read-only: hexfault/*/fault, "
             "hexfault/*/status)", viewer.ca, ln.connect, viewer.ca, viewer.cert, viewer.key)
    return sec


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of ``hexfault up``."""
    from hexfault.simulator.cli import FAULT_MODE_CHOICES  # plain strings: imports no MuJoCo

    parser.description = (
        "Start the whole pipeline on this machine: Zenoh router, N MuJoCo hexapods sending "
        "MAVLink over UDP, a featurizer and stage 1 per robot, a stage-2 worker and (with "
        "--record) the MCAP recorder, each its own process. Shows the decisions per robot "
        "live; Ctrl-C or --duration stops everything cleanly."
    )
    parser.add_argument("--listen", default=None, metavar="ENDPOINT",
                        help=f"the router's endpoint (default {DEFAULT_LISTEN}, with --secure "
                        f"{SECURE_LISTEN})")
    parser.add_argument("--robots", type=int, default=1, metavar="N",
                        help="simulated robots r1..rN (default 1)")
    parser.add_argument("--fault", action="append", default=None, metavar="J@Ts",
                        help="joint J (0..17) fails at T s of the robot's clock (J alone: "
                        "from 0 s; J1+J2@Ts: two joints locked at once); the k-th --fault "
                        "goes to robot k (repeatable; robots without one walk healthy)")
    parser.add_argument("--fault-mode", choices=FAULT_MODE_CHOICES, default="locked",
                        help="kind of fault, passed to hexfault sim (default locked, the "
                        "paper's; see hexfault sim --help). The default model knows locked "
                        "joints only: a weak joint goes undeclared unless --model was trained "
                        "with weak walks too (README section 7, weak motors)")
    parser.add_argument("--model", default=None, metavar="DIR",
                        help="model bundle (default: a model trained once on simulated data "
                        "and cached in $HEXFAULT_CACHE or ~/.cache/hexfault)")
    parser.add_argument("--record", default=None, metavar="DIR",
                        help="record everything to MCAP files in DIR, a new or empty folder "
                        "(one run per folder; then: hexfault eval DIR)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop S wall-clock seconds after start-up began (start-up "
                        "included, first-run model training not; the clean shutdown after it "
                        "takes a few seconds more and is reported). Default: until Ctrl-C")
    parser.add_argument("--speed", type=non_negative_float, default=1.0, metavar="X",
                        help="simulated seconds per wall second (default 1: real time; 0: as "
                        "fast as the machine goes)")
    parser.add_argument("--rate", type=float, default=50.0, metavar="HZ",
                        help="telemetry rate per robot, Hz: a whole, even number of ms per "
                        "sample, e.g. 25, 50, 100, 125, 250 (default 50)")
    parser.add_argument("--sample-interval", type=positive_seconds, default=None, metavar="S",
                        help="seconds between the rows --model was trained on, for a model "
                        "trained on rows without a t column (passed to every featurizer; "
                        "default: the interval the model records)")
    parser.add_argument("--features-rate", type=float, default=10.0, metavar="HZ",
                        help="decisions per robot per second (default 10)")
    parser.add_argument("--stage2-timeout", type=float, default=0.05, metavar="S",
                        help="stage-1 escalation deadline, s (default 0.05)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="base seed: robot k walks with seed SEED+k (default 0)")
    parser.add_argument("--terrain", choices=("flat", "rough"), default="flat",
                        help="every robot's ground (default flat). rough: smooth 2-3 cm bumps "
                        "that never end (hexfault sim --terrain rough), where healthy walks "
                        "look most like faults: add --diagnosis unsteady_hold_s=0.5 there")
    parser.add_argument("--no-view", action="store_true", help="no live terminal view")
    parser.add_argument("--low-latency", action="store_true",
                        help="featurizer, stage 1 and stage 2 as Zenoh peers linked directly "
                        "(fewer router hops) holding /dev/cpu_dma_latency at 0 (needs root; "
                        "idle CPUs then poll). See docs/pipeline.md for what it buys")
    parser.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None,
                        metavar="PORT",
                        help="also run the Foxglove bridge (hexfault foxglove) on "
                        "ws://127.0.0.1:PORT (default port 8765): open it in the Foxglove app "
                        "or Lichtblick with the layout deploy/foxglove/hexfault.json")
    parser.add_argument("--diagnosis", action="append", default=[], metavar="NAME=VALUE",
                        help="a fault-state parameter for every stage 1, as hexfault stage1 "
                        "--diagnosis (repeatable), e.g. change_weight=4 to weigh the "
                        "within-walk change score (docs/diagnosis.md#change-score)")
    parser.add_argument("--log-dir", default=None, metavar="DIR",
                        help="children's logs (default DIR/logs of --record, else a temp dir, "
                        "removed after a run in which every part exited cleanly)")
    parser.add_argument("--secure", action="store_true",
                        help="secure profile: mutual TLS on every link with a local CA, one "
                        "certificate per part, the router's access control default deny "
                        "(docs/deploy.md); prints the read-only viewer certificate's paths")
    parser.add_argument("--pki", default=None, metavar="DIR",
                        help="CA and certificates of --secure, created there if missing "
                        "(default $HEXFAULT_CACHE/pki or ~/.cache/hexfault/pki)")
    return parser


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> UpConfig:
    """Build :class:`UpConfig` from the parsed flags."""
    if args.duration is not None and args.duration <= 0:
        raise ConfigError("--duration must be > 0 s")
    if args.pki is not None and not args.secure:
        raise ConfigError("--pki goes with --secure")
    listen = args.listen or (SECURE_LISTEN if args.secure else DEFAULT_LISTEN)
    if args.foxglove is not None and not 1 <= args.foxglove <= 65535:
        raise ConfigError("--foxglove PORT must be 1..65535")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ConfigError(f"--rate must be > 0 Hz, got {args.rate:g}")
    from hexfault.stage1.cli import diagnosis_overrides

    diagnosis_overrides(args)  # NAME=VALUE, names and ranges: a clear error before any start
    return UpConfig(
        listen=listen, robots=args.robots, faults=list(args.fault or []),
        fault_mode=args.fault_mode, model=args.model, record=args.record,
        duration_s=args.duration, speed=args.speed, rate_hz=args.rate,
        features_rate_hz=args.features_rate, stage2_timeout_s=args.stage2_timeout,
        seed=args.seed, terrain=args.terrain, view=not args.no_view, log_dir=args.log_dir,
        low_latency=args.low_latency, secure=args.secure, pki=args.pki,
        foxglove_port=args.foxglove, diagnosis=list(args.diagnosis),
        sample_interval_s=args.sample_interval,
    )


HELP = "start the whole pipeline locally with simulated robots and a live view"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault up`` to the ``hexfault`` command."""
    add_program(subparsers, "up", HELP, build_parser, config_from_args, main)
