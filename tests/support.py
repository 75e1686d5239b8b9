"""Helpers every area's tests import (``from support import ...``): free loopback ports, a
real router subprocess, process stop, the router-outage profiles, hand-made extended-feature
data sets. The fixtures built on them are in ``conftest.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PYTHON = sys.executable
REPO = Path(__file__).resolve().parents[1]


class StallMeter:
    """Notices when this test process itself could not run: a thread wakes every 10 ms and
    records each wake-up that came more than ``min_s`` (s) late as a frozen interval.

    On a shared VM the whole machine sometimes stops for about 2 s (host CPU steal: a plain
    ``sleep(0.01)`` loop overslept 1.8-1.9 s twice in 25 s here). A test that measures another
    process's silence from wall-clock arrival times subtracts the time the observer itself was
    frozen (:meth:`frozen_s`): that silence says nothing about the process under test. A
    silence while this process runs still counts, so such a test can still fail.
    """

    def __init__(self, min_s: float = 0.2, tick_s: float = 0.01) -> None:
        self.min_s = min_s
        self.tick_s = tick_s
        self.frozen: list[tuple[float, float]] = []  # (start, end), monotonic s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-meter", daemon=True)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            if now - last > self.tick_s + self.min_s:
                self.frozen.append((last + self.tick_s, now))
            last = now

    def start(self) -> StallMeter:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop watching; idempotent."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def __enter__(self) -> StallMeter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def frozen_s(self, a: float, b: float) -> float:
        """Seconds of ``[a, b]`` (monotonic s) during which this process was frozen."""
        return sum(max(0.0, min(b, e) - max(a, s)) for s, e in list(self.frozen))

    def gap_s(self, a: float, b: float) -> float:
        """The silence between arrivals at ``a`` and ``b`` less the time frozen in it, s."""
        return (b - a) - self.frozen_s(a, b)

    def explains(self, wall_ns: int, before_s: float = 1.5, after_s: float = 0.2) -> bool:
        """Whether this process was frozen within ``before_s`` (s) before or ``after_s`` after
        the wall-clock time ``wall_ns`` (``time.time_ns()``, as payloads carry it).

        A stage-2 deadline (50 ms) missed then says nothing about the services: the whole VM
        stopped, and the backlog it left takes a moment to clear (hence 1.5 s before).
        """
        t = wall_ns / 1e9 - (time.time() - time.monotonic())
        return self.frozen_s(t - before_s, t + after_s) > 0.0

    def excused(self, decision: Any) -> bool:
        """Whether ``decision`` missed its stage-2 deadline (``stage2-timeout``) just after
        this process was frozen. Only a missed deadline can be the machine's doing: a decision
        degraded for another reason (no worker, a worker's error) is never excused."""
        return (decision.degraded and decision.reason == "stage2-timeout"
                and self.explains(decision.t_decided_ns))

    def unexplained(self, decisions: Iterable[Any]) -> list[Any]:
        """The degraded decisions among ``decisions`` that :meth:`excused` does not excuse."""
        return [d for d in decisions if d.degraded and not self.excused(d)]


def wait_for(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    """Poll ``pred`` every 50 ms until it is true or ``timeout`` (s) has passed; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind port 0, read it back)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 10.0, proc: subprocess.Popen | None = None) -> None:
    """Wait until something accepts TCP connections on 127.0.0.1:``port``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before port {port} opened")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


def stop_process(proc: subprocess.Popen, timeout: float = 10.0,
                 sig: int = signal.SIGTERM) -> int:
    """Send ``sig`` (SIGTERM) to ``proc`` and wait; SIGKILL it if it does not exit within
    ``timeout`` s. Stop a launcher such as ``hexfault up`` with SIGINT, as a user would, so it
    stops its router and children too (SIGKILL would leave them running)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


@dataclass
class Router:
    """A running router subprocess and its endpoint."""

    proc: subprocess.Popen
    port: int

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"


def start_router(
    port: int | None = None, connect: list[str] | None = None, name: str = "test"
) -> Router:
    """Start ``python -m hexfault.router`` on a free loopback port and wait until it listens."""
    port = port or free_port()
    cmd = [PYTHON, "-m", "hexfault.router", "--listen", f"tcp/127.0.0.1:{port}",
           "--name", name, "--log-level", "WARNING"]
    for ep in connect or []:
        cmd += ["--connect", ep]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_port(port, proc=proc)
    except Exception:
        stop_process(proc)
        raise
    return Router(proc, port)


@dataclass
class OutageProfile:
    """A one-router set-up of the router-outage runs: how to start the router, and the TLS
    flags (``[ca, cert, key]``, empty in the lab profile) of the robot and the recorder."""

    router_argv: list[str]
    tls: dict[str, list[str]]

    def recorder_flags(self) -> list[str]:
        """The recorder's ``--tls-*`` flags (none in the lab profile)."""
        t = self.tls["recorder"]
        return ["--tls-ca", t[0], "--tls-cert", t[1], "--tls-key", t[2]] if t else []


def outage_profile(ep: str, work: Path, secure: bool) -> OutageProfile:
    """The lab profile (``--listen ep``) or the secure one: a CA and certificates for the edge
    router, robot r1 and the recorder in ``work/pki``, and the router's rendered config
    (mutual TLS, access control) in ``work``. Used by the partition test and bench_faults."""
    if not secure:
        return OutageProfile(["--listen", ep], {"robot": [], "recorder": []})
    from hexfault.runtime import acl, pki

    work.mkdir(parents=True, exist_ok=True)
    d = work / "pki"
    pki.init_ca(d)
    for role, name in [("edge", "edge"), ("robot", "r1"), ("recorder", "recorder")]:
        pki.issue(d, role, name)
    fleet = acl.Fleet(listen=[ep], connect=[ep], tls_dir=str(d), robots=["r1"],
                      recorders=["recorder"]).validate()
    cfg = work / "edge-router.json5"
    cfg.write_text(json.dumps(acl.router_config(fleet)))
    tls = {}
    for role, name in [("robot", "r1"), ("recorder", "recorder")]:
        i = pki.identity_paths(d, role, name)
        tls[role] = [str(i.ca), str(i.cert), str(i.key)]
    return OutageProfile(["--zenoh-config", str(cfg)], tls)


def decode_protobuf(schema_name: str, schema_data: bytes, data: bytes) -> dict:
    """Decode one protobuf message with its MCAP/Foxglove schema (a serialized
    FileDescriptorSet) into a dict, as Foxglove does: proves the bytes match the schema."""
    from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    return json_format.MessageToDict(cls.FromString(data), preserving_proto_field_name=True,
                                     always_print_fields_with_no_presence=True)


# A robot-side publisher of decisions through stage 1's own publication path
# (:func:`hexfault.runtime.recovery.cached_publisher`, a 600-decision cache), as a program for
# ``python -c``: argv[1] is JSON ``{"ep": endpoint, "seconds": s, "tls": [ca, cert, key] or
# null}``; it publishes one decision every 0.1 s for that long and prints how many. Used by
# the partition tests and benchmarks/bench_faults.py.
CACHED_DECISION_PUBLISHER = textwrap.dedent("""
    import sys, time, json
    from hexfault.runtime import keys, messages, recovery, zconf
    from hexfault.runtime.service import BLOCK
    args = json.loads(sys.argv[1])
    tls = zconf.TlsFiles(*args["tls"]) if args["tls"] else None
    cfg = zconf.make_config(connect=[args["ep"]], connect_timeout_s=10, tls=tls)
    with zconf.open_session(cfg) as s:
        pub = recovery.cached_publisher(s, keys.fault("r1"), 600,
                                        messages.Decision.encoding(), BLOCK)
        time.sleep(1.0)
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < args["seconds"]:
            d = messages.decision_for(-1, robot="r1", t=n * 0.1, seq=n, confidence=0.9,
                                      stage=1, theta=0.5, model="m", t_ingest_ns=time.time_ns())
            pub.put(d.to_bytes())
            n += 1
            time.sleep(0.1)
        time.sleep(3.0)  # keep the cache up while the recorder catches up
        pub.undeclare()
    print(n)
""")


# A consumer for ``python -c``: argv[1] endpoint, argv[2] key expression, argv[3] JSON
# ``[ca, cert, key]`` or null. It subscribes and counts until SIGINT, then prints the count;
# SIGSTOP makes it a subscriber that stops reading. Used by tests/e2e/test_isolation.py and
# benchmarks/bench_isolation.py.
STALLED_CONSUMER = textwrap.dedent("""
    import json, sys, time
    from hexfault.runtime import zconf
    n = [0]
    tls = json.loads(sys.argv[3])
    tls = zconf.TlsFiles(*tls) if tls else None
    with zconf.open_session(zconf.make_config(connect=[sys.argv[1]], tls=tls)) as s:
        sub = s.declare_subscriber(sys.argv[2], lambda _s: n.__setitem__(0, n[0] + 1))
        try:
            while True:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        sub.undeclare()
    print(n[0], flush=True)
""")

# Background traffic for ``python -c``: argv[1] endpoint, argv[2] KiB/s, argv[3] JSON TLS
# files or null, argv[4] blob size in KiB. Puts blobs on ``hexfault/load/blob`` (a key only a
# ``hexfault/**`` consumer wants) with congestion control DROP until SIGINT: it fills a
# stalled consumer's socket buffers and router queue within a second or so (as a large fleet
# would) and never blocks anything itself.
LOAD_PUBLISHER = textwrap.dedent("""
    import json, sys, time, zenoh
    from hexfault.runtime import zconf
    ep, kbps, tls = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3])
    size_kib = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    tls = zconf.TlsFiles(*tls) if tls else None
    blob = bytes(1024 * size_kib)
    with zconf.open_session(zconf.make_config(connect=[ep], tls=tls)) as s:
        pub = s.declare_publisher("hexfault/load/blob",
                                  congestion_control=zenoh.CongestionControl.DROP)
        t0, n = time.monotonic(), 0
        try:
            while True:
                n += 1
                pub.put(blob)
                delay = t0 + n * size_kib / kbps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        except KeyboardInterrupt:
            pass
        pub.undeclare()
""")


def extended_dataset(runs: list, t: object):  # noqa: ANN201 (a Dataset; numpy imported late)
    """A data set of the ``extended`` columns from hand-made runs: ``runs`` is a list of
    ``(rows (len(t), 95), labels (len(t),))``, run ids 0, 1, ... in that order, every run at
    the row times ``t`` (s); the paper's columns are zeros."""
    import numpy as np

    from hexfault.features.extended import EXTENDED_COLUMNS
    from hexfault.method.dataset import Dataset

    t = np.asarray(t, dtype=np.float64)
    x = np.vstack([rows for rows, _ in runs])
    return Dataset(labels=np.concatenate([y for _, y in runs]), paper=np.zeros((len(x), 9)),
                   run=np.repeat(np.arange(len(runs)), len(t)), t=np.tile(t, len(runs)),
                   extra={c: x[:, j] for j, c in enumerate(EXTENDED_COLUMNS)})


def extended_table(seed: int = 0):  # noqa: ANN201 (a Dataset)
    """19 classes x 3 runs of 20 rows at 0.5 s; each fault run faulty from t = 4 s, its class
    an offset on one column, every run its own walk offset."""
    import numpy as np

    from hexfault.features.extended import EXTENDED_COLUMNS

    rng = np.random.default_rng(seed)
    t = np.arange(20) * 0.5
    runs = []
    for label in range(-1, 18):
        for _ in range(3):
            walk = rng.normal(0.0, 1.0, len(EXTENDED_COLUMNS))
            x = walk + rng.normal(0.0, 0.1, (len(t), len(EXTENDED_COLUMNS)))
            y = np.full(len(t), -1)
            if label >= 0:
                y[t >= 4.0] = label
                x[t >= 4.0, label] += 3.0
            runs.append((x, y))
    return extended_dataset(runs, t)


def train_cli(data: Path, out: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    """``hexfault train --data DATA --out OUT --n-estimators 3 FLAGS`` as a real process
    (warnings and errors only on stderr)."""
    return subprocess.run(
        [PYTHON, "-m", "hexfault", "--log-level", "WARNING", "train", "--data", str(data),
         "--out", str(out), "--n-estimators", "3", *flags],
        capture_output=True, text=True, timeout=120)
