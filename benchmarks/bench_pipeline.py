"""Pipeline benchmark: telemetry in -> decision out latency, and no loss, at fleet load.

Set-up (every part its own process, real Zenoh over loopback through a Python router):

    this process  --Telemetry 50 Hz x N robots-->  featurizer (one per robot)
                  --Features 10 Hz-->  stage 1 (one per robot)  <--escalation-->  stage 2 (1)
                  --Decision-->  collector process (subscribes hexfault/*/fault)

The telemetry is MuJoCo-simulated walking (``realistic`` preset, a different class per robot,
so faults and escalations occur), replayed at its real rate with ``t_ingest_ns`` stamped at
publication. Latency is ``arrival at the collector - t_ingest_ns`` of the telemetry sample that
triggered the feature vector (wall clock, same machine), i.e. featurizer + stage 1 (+ stage 2
for escalated vectors) + three Zenoh hops through the router. The first ``--warmup`` seconds
are not counted.

No loss: per robot, the feature vectors the featurizer reports as published (its final
health counters) must equal the decisions the collector received, each seq exactly once.

Usage::

    .venv/bin/python benchmarks/bench_pipeline.py              # 10 robots, 60 s
    .venv/bin/python benchmarks/bench_pipeline.py --full       # 10 robots, 10 minutes
    .venv/bin/python benchmarks/bench_pipeline.py --robots 2 --duration 20 --out /tmp/x.json
    .venv/bin/python benchmarks/bench_pipeline.py --compute --robots 3 --duration 30  # CPU only

Results go to ``benchmarks/results/pipeline.json`` (with machine info and date).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from hexfault.provenance import machine_info

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
RESULTS = REPO / "benchmarks" / "results" / "pipeline.json"
COMPUTE_RESULTS = REPO / "benchmarks" / "results" / "pipeline_compute.json"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
# A bare Zenoh round trip through the same router, for scale: the collector echoes pings.
PING = "hexfault/bench-ping/ping"
PONG = "hexfault/bench-ping/pong"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    return float(np.percentile(np.asarray(values), q))


def _summary(ms: list[float]) -> dict[str, float | int | None]:
    return {
        "n": len(ms),
        "median_ms": _pct(ms, 50), "p90_ms": _pct(ms, 90), "p99_ms": _pct(ms, 99),
        "max_ms": max(ms) if ms else None,
        "mean_ms": statistics.fmean(ms) if ms else None,
    }


# ---------------------------------------------------------------------------- collector
def collector(endpoint: str, out: str, duration_s: float, mode: str = "client") -> int:
    """Child process: record every decision's arrival and the services' last health."""
    import zenoh

    from hexfault.runtime import keys, zconf
    from hexfault.runtime.messages import Decision, Health

    rows: list[tuple[str, int, int, bool, int, float, int]] = []
    # Arrival stamped on Zenoh's receive thread, before any thread handoff: (key, bytes, ns).
    direct_rows: list[tuple[str, bytes, int]] = []
    health: dict[str, dict] = {}
    lock = threading.Lock()
    stop = threading.Event()

    def on_fault(s: zenoh.Sample) -> None:
        now = time.time_ns()
        d = Decision.from_bytes(s.payload)
        with lock:
            rows.append((d.robot, d.seq, d.stage, d.degraded, now - d.t_ingest_ns, d.t,
                         d.t_decided_ns - d.t_ingest_ns))

    def on_fault_direct(s: zenoh.Sample) -> None:
        # Stamp only; decoding waits until the end, so this never delays the other handler.
        direct_rows.append((str(s.key_expr), s.payload.to_bytes(), time.time_ns()))

    def on_health(s: zenoh.Sample) -> None:
        h = Health.from_bytes(s.payload)
        with lock:
            health[str(s.key_expr)] = {"state": h.state, "counters": h.counters}

    with zconf.open_session(zconf.make_config(connect=[endpoint], mode=mode)) as session:
        # Two subscribers on the decisions: the default handler (a Python thread of its own,
        # as any consumer would use; the headline latency) and one run in place on Zenoh's
        # receive thread, which shows what that thread handoff in the consumer costs.
        subs = [session.declare_subscriber(keys.ALL_FAULT, on_fault),
                session.declare_subscriber(keys.ALL_FAULT, zenoh.handlers.Callback(
                    on_fault_direct, indirect=False)),
                session.declare_subscriber(keys.ALL_HEALTH, on_health)]
        pong = session.declare_publisher(PONG, express=True)
        subs.append(session.declare_subscriber(PING, lambda s: pong.put(s.payload.to_bytes())))
        token = session.liveliness().declare_token(keys.alive("bench", "collector"))
        from hexfault.runtime.service import install_signal_handlers

        install_signal_handlers(stop)  # not Event.set in a handler: it can deadlock
        stop.wait(duration_s)
        token.undeclare()
        for s in subs:
            s.undeclare()
        pong.undeclare()
    direct = []
    for _key, data, now in direct_rows:
        d = Decision.from_bytes(data)
        direct.append((d.robot, d.seq, d.stage, now - d.t_ingest_ns, d.t))
    with lock:
        Path(out).write_text(json.dumps({"rows": rows, "direct_rows": direct, "health": health}))
    return 0


def ping(session: object, n: int) -> list[float]:
    """Round trips (ms) of ``n`` 100-byte messages: here -> router -> collector -> back."""
    got = threading.Event()
    sub = session.declare_subscriber(PONG, lambda s: got.set())
    pub = session.declare_publisher(PING, express=True)
    time.sleep(0.5)
    out = []
    for _ in range(n):
        got.clear()
        t0 = time.perf_counter()
        pub.put(b"x" * 100)
        if got.wait(1.0):
            out.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.002)
    sub.undeclare()
    pub.undeclare()
    return out


# ---------------------------------------------------------------------------- telemetry
def simulated_telemetry(robots: list[str], duration_s: float, seed: int) -> dict[str, list]:
    """Per robot a list of TelemetrySample (robot k walks class ``k - 2``: -1, 0, 1, ...)."""
    from hexfault.simulator.presets import run_config
    from hexfault.simulator.sim import simulate_run
    from hexfault.telemetry import TelemetrySample

    out = {}
    for k, r in enumerate(robots):
        label = (k % 19) - 1
        cfg = run_config("realistic", label, k, seed, duration_s, ("locked",), onset_s=5.0)
        tel = simulate_run(cfg, duration_s)
        out[r] = [
            TelemetrySample(
                robot=r, t=float(tel.t[i]), seq=i, x=float(tel.x[i]), y=float(tel.y[i]),
                z=float(tel.z[i]), vx=float(tel.vx[i]), vy=float(tel.vy[i]),
                vz=float(tel.vz[i]), roll=float(tel.roll[i]), pitch=float(tel.pitch[i]),
                yaw=float(tel.yaw[i]), rollspeed=float(tel.rollspeed[i]),
                pitchspeed=float(tel.pitchspeed[i]), yawspeed=float(tel.yawspeed[i]),
                gait_phase=float(tel.gait_phase[i]),
            )
            for i in range(tel.t.size)
        ]
    return out


def _machine() -> dict[str, object]:
    info: dict[str, object] = machine_info(("numpy", "eclipse-zenoh"))
    with contextlib.suppress(OSError):
        info["loadavg_at_start"] = os.getloadavg()
    return info


def run(args: argparse.Namespace) -> dict[str, object]:
    """Run the benchmark; return the results dict."""
    import zenoh

    from hexfault.cli.default_model import ensure_default_model
    from hexfault.cli.up import LOW_LATENCY_ARGS
    from hexfault.runtime import keys, zconf
    from hexfault.runtime.messages import Telemetry
    from hexfault.runtime.realtime import current_limit_us

    model = Path(args.model) if args.model else ensure_default_model(progress=True)
    machine = _machine()  # before anything of ours runs: the load of the machine itself
    robots = [f"b{k}" for k in range(1, args.robots + 1)]
    sim_s = min(args.duration, args.sim_seconds)
    print(f"simulating {len(robots)} x {sim_s:.0f} s of telemetry ...", file=sys.stderr)
    samples = simulated_telemetry(robots, sim_s, args.seed)
    n_run = min(len(v) for v in samples.values())
    period = 1.0 / args.rate

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    logdir = Path(args.log_dir)
    logdir.mkdir(parents=True, exist_ok=True)
    procs: list[tuple[str, subprocess.Popen]] = []

    def spawn(name: str, argv: list[str]) -> None:
        fh = open(logdir / f"{name}.log", "wb")  # noqa: SIM115 - lives as long as the child
        procs.append((name, subprocess.Popen([PYTHON, *argv], env=ENV, stdout=fh, stderr=fh,
                                             stdin=subprocess.DEVNULL)))

    conn = ["--connect", ep, "--connect-timeout", "10"]
    if args.low_latency:  # what `hexfault up --low-latency` gives the services
        conn += list(LOW_LATENCY_ARGS)
    spawn("router", ["-m", "hexfault.router", "--listen", ep, "--name", "bench",
                     "--log-level", "WARNING"])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            break
        time.sleep(0.05)
    collect_out = logdir / "collector.json"
    total = args.duration + 30.0
    # With --low-latency the consumer is a peer as well (a tool that wants the lowest
    # latency opens a peer session; a client of the router works too, one hop more).
    # --pin-hot-path CPU: featurizer(s), stage 1(s) and the collector share one core, so each
    # hand-off on the stage-1 path wakes a process on the core that just ran the step before.
    hot = ["--cpu-affinity", str(args.pin_hot_path)] if args.pin_hot_path is not None else []
    spawn("collector", [__file__, "--collector", ep, str(collect_out), str(total),
                        "peer" if args.low_latency else "client",
                        "" if args.pin_hot_path is None else str(args.pin_hot_path)])
    spawn("stage2", ["-m", "hexfault.stage2", "--model", str(model), "--instance", "w1", *conn])
    want = {keys.alive("stage2", "w1"), keys.alive("bench", "collector")}
    if args.shared:
        # One featurizer and one stage 1 serve every robot (fewer processes to wake up).
        many = [a for r in robots for a in ("--robot", r)]
        spawn("stage1-all", ["-m", "hexfault.stage1", "--model", str(model), *many,
                             "--instance", "all", "--stage2-timeout", str(args.stage2_timeout),
                             *conn, *hot])
        spawn("featurizer-all", ["-m", "hexfault.featurizer", "--model", str(model), *many,
                                 "--instance", "all", "--source", "zenoh", "--rate",
                                 str(args.features_rate), *conn, *hot])
        want |= {keys.alive("stage1", "all"), keys.alive("featurizer", "all")}
    else:
        for r in robots:
            spawn(f"stage1-{r}", ["-m", "hexfault.stage1", "--model", str(model), "--robot", r,
                                  "--stage2-timeout", str(args.stage2_timeout), *conn, *hot])
            spawn(f"featurizer-{r}", ["-m", "hexfault.featurizer", "--model", str(model),
                                      "--robot", r, "--source", "zenoh", "--rate",
                                      str(args.features_rate), *conn, *hot])
            want |= {keys.alive("stage1", r), keys.alive("featurizer", r)}
    result: dict[str, object] = {}
    limit_during_run: int | None = None
    try:
        with zconf.open_session(zconf.make_config(
                connect=[ep], connect_timeout_s=10,
                mode="peer" if args.low_latency else None)) as sess:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 60:
                alive = {str(x.ok.key_expr) for x in
                         sess.liveliness().get(keys.ALL_ALIVE, timeout=1) if x.ok is not None}
                if want <= alive:
                    break
                time.sleep(0.2)
            else:
                raise RuntimeError(f"not alive: {sorted(want - alive)}")
            time.sleep(0.5)
            pubs = {r: sess.declare_publisher(keys.telemetry(r), encoding=Telemetry.encoding(),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
                    for r in robots}
            # Start only once every featurizer's subscription has reached this publisher:
            # samples put before that would be lost on the way, and counted as loss.
            t_match = time.monotonic()
            while not all(p.matching_status.matching for p in pubs.values()):
                if time.monotonic() - t_match > 20:
                    raise RuntimeError("featurizers never matched the telemetry publishers")
                time.sleep(0.05)
            time.sleep(0.2)
            rtt = ping(sess, 300)
            limit_during_run = current_limit_us()  # what the services hold (None: unreadable)
            n_ticks = int(args.duration * args.rate)
            print(f"publishing {len(robots)} robots x {args.rate:g} Hz for {args.duration:g} s",
                  file=sys.stderr)
            sent = dict.fromkeys(robots, 0)
            late = 0
            start = time.perf_counter()
            # Robots are not synchronised: robot k publishes k/N of a period after robot 0.
            offsets = [k * period / len(robots) for k in range(len(robots))]
            for tick in range(n_ticks):
                lap, i = divmod(tick, n_run)
                for k, r in enumerate(robots):
                    target = start + tick * period + offsets[k]
                    delay = target - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                    elif delay < -period:
                        late += 1
                    s = samples[r][i]
                    # Later laps continue the clock and the sequence numbers.
                    msg = Telemetry(robot=r, t=s.t + lap * (n_run * period),
                                    seq=tick, x=s.x, y=s.y, z=s.z, vx=s.vx, vy=s.vy, vz=s.vz,
                                    roll=s.roll, pitch=s.pitch, yaw=s.yaw,
                                    rollspeed=s.rollspeed, pitchspeed=s.pitchspeed,
                                    yawspeed=s.yawspeed, gait_phase=s.gait_phase,
                                    t_ingest_ns=time.time_ns())
                    pubs[r].put(msg.to_bytes())
                    sent[r] += 1
            wall = time.perf_counter() - start
            time.sleep(1.0)
            for p in pubs.values():
                p.undeclare()
        # Stop featurizers and stage 1s first so their final health is collected.
        for name, p in procs:
            if name.startswith(("featurizer", "stage1", "stage2")):
                p.terminate()
        for name, p in procs:
            if name.startswith(("featurizer", "stage1", "stage2")):
                p.wait(20)
        time.sleep(1.5)
        coll = next(p for n, p in procs if n == "collector")
        coll.terminate()
        coll.wait(30)
        data = json.loads(collect_out.read_text())
    finally:
        for _name, p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    rows = data["rows"]
    health = data["health"]
    warm = args.warmup
    lat_all, lat_s1, lat_s2, to_decided, last_hop = [], [], [], [], []
    per_robot = {}
    for r in robots:
        mine = [x for x in rows if x[0] == r]
        seqs = [x[1] for x in mine]
        if args.shared:
            # Shared services count each robot under "received:<robot>", "published:<robot>".
            fz_all = health.get(keys.health("featurizer", "all"), {}).get("counters", {})
            s1_all = health.get(keys.health("stage1", "all"), {}).get("counters", {})
            fz = {k: fz_all.get(f"{k}:{r}") for k in ("received", "published")}
            s1 = {k: s1_all.get(f"{k}:{r}") for k in ("received", "published")}
        else:
            fz = health.get(keys.health("featurizer", r), {}).get("counters", {})
            s1 = health.get(keys.health("stage1", r), {}).get("counters", {})
        per_robot[r] = {
            "telemetry_sent": sent[r],
            "featurizer_received": fz.get("received"),
            "features_published": fz.get("published"),
            "stage1_received": s1.get("received"),
            "decisions_published": s1.get("published"),
            "decisions_received": len(mine),
            "unique_seqs": len(set(seqs)),
            "escalated": s1.get("escalated"),
            "degraded": s1.get("degraded"),
            "dropped_bad_input": (fz.get("dropped_bad_input", 0) or 0)
            + (s1.get("dropped_bad_input", 0) or 0),
            "no_loss": fz.get("received") == sent[r]
            and fz.get("published") == s1.get("received") == s1.get("published") == len(mine)
            == len(set(seqs)),
        }
        for _r, _seq, stage, _degraded, lat_ns, t, decided_ns in mine:
            if t < warm:
                continue
            ms = lat_ns / 1e6
            lat_all.append(ms)
            (lat_s2 if stage == 2 else lat_s1).append(ms)
            if stage == 1:
                to_decided.append(decided_ns / 1e6)
                last_hop.append(ms - decided_ns / 1e6)
    direct_all, direct_s2 = [], []
    for _r, _seq, stage, lat_ns, t in data.get("direct_rows", []):
        if t >= warm:
            direct_all.append(lat_ns / 1e6)
            if stage == 2:
                direct_s2.append(lat_ns / 1e6)
    no_loss = all(v["no_loss"] for v in per_robot.values())
    if args.shared:
        fz = health.get(keys.health("featurizer", "all"), {}).get("counters", {})
        s1 = health.get(keys.health("stage1", "all"), {}).get("counters", {})
        n_dec = sum(v["decisions_received"] for v in per_robot.values())
        n_unique = sum(v["unique_seqs"] for v in per_robot.values())
        no_loss = no_loss and (fz.get("received") == sum(sent.values()) and fz.get("published")
                               == s1.get("received") == s1.get("published") == n_dec
                               == n_unique)
        totals = {"featurizer": fz, "stage1": s1, "decisions_received": n_dec}
    else:
        totals = None
    with contextlib.suppress(OSError):
        machine["loadavg_at_end"] = os.getloadavg()
    result = {
        "benchmark": "pipeline",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "config": {
            "robots": len(robots), "telemetry_rate_hz": args.rate,
            "features_rate_hz": args.features_rate, "duration_s": args.duration,
            "warmup_s": warm, "stage2_timeout_s": args.stage2_timeout,
            "model": str(model),
            "low_latency": args.low_latency,
            "pin_hot_path_cpu": args.pin_hot_path,
            "cpu_dma_latency_us_during_run": limit_during_run,
            "processes": ("router, 1 stage2, ONE featurizer + ONE stage1 for all robots"
                          if args.shared else "router, 1 stage2, per robot 1 featurizer + "
                          "1 stage1") + ", 1 collector; telemetry from the benchmark process",
        },
        "publisher": {"wall_s": wall, "late_ticks": late},
        "latency": {
            "all": _summary(lat_all), "stage1_answered": _summary(lat_s1),
            "through_stage2": _summary(lat_s2),
            # Breakdown of the stage-1 answers: ingest -> stage 1 has decided (featurizer,
            # two hops, stage 1), and the decision's hop to the collector.
            "stage1_ingest_to_decided": _summary(to_decided),
            "stage1_decided_to_arrival": _summary(last_hop),
            # The same decisions, arrival stamped on the collector's Zenoh receive thread
            # (no handoff to a Python handler thread in the consumer).
            "all_receive_thread": _summary(direct_all),
            "through_stage2_receive_thread": _summary(direct_s2),
        },
        # For scale, under the same load just before the run: one message to the collector
        # and back through the router (two hops; the stage-1 path has three, plus compute).
        "zenoh_round_trip_via_router": _summary(rtt),
        "targets": {"median_all_ms": 1.0, "p99_all_ms": 5.0, "median_stage2_ms": 2.0},
        "no_loss": no_loss,
        "per_robot": per_robot,
        "shared_totals": totals,
    }
    return result


# ---------------------------------------------------------------------------- compute only
class _Counters:
    """In-process stand-in for the services' counters: this mode times compute, no Zenoh."""

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}

    def incr(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def set(self, name: str, value: int) -> None:
        self.counters[name] = int(value)

    def bad_input(self, what: str, error: object) -> None:
        raise RuntimeError(f"benchmark input was refused on {what}: {error}")


def compute(args: argparse.Namespace) -> dict[str, object]:
    """Warm-loop CPU time of each service's per-message work, without Zenoh or processes.

    Featurizer: Telemetry decode + :class:`RobotStream` push (+ the feature vector and its
    encoding when one is due). Stage 1: :meth:`Gate.on_features` on the encoded vectors (decode,
    forest, decision, encoding; escalations are captured as bytes). Stage 2:
    :meth:`Stage2Worker.answer` on those escalations. Each pass goes over the same messages;
    the best of ``--repeats`` passes is reported per message (the least disturbed by other
    work on the machine), with the median pass too.
    """
    import hexfault
    from hexfault.cli.default_model import ensure_default_model
    from hexfault.featurizer.main import RobotStream
    from hexfault.inference.bundle import load_stage1, load_stage2
    from hexfault.runtime.messages import Telemetry
    from hexfault.stage1.main import Gate
    from hexfault.stage2.main import Stage2Worker

    model = Path(args.model) if args.model else ensure_default_model(progress=True)
    machine = _machine()
    robots = [f"b{k}" for k in range(1, args.robots + 1)]
    samples = simulated_telemetry(robots, min(args.duration, args.sim_seconds), args.seed)
    tel = [[Telemetry.from_sample(x, 0).to_bytes() for x in samples[r]] for r in robots]
    s1m, s2m = load_stage1(model), load_stage2(model)
    emit_ns: list[float] = []
    other_ns: list[float] = []
    s1_ns: list[float] = []
    s2_ns: list[float] = []
    n_vec = n_esc = 0
    for _ in range(args.repeats):
        feats: list[tuple[str, bytes]] = []
        t_emit = t_other = 0
        n_emit = n_other = 0
        for r, msgs in zip(robots, tel, strict=True):
            stream = RobotStream(r, s1m.feature_set, s1m.sample_interval_s, args.features_rate)
            for m in msgs:
                t0 = time.perf_counter_ns()
                t = Telemetry.from_bytes(m)
                fv, _ok = stream.push(t.to_sample(), t.t_ingest_ns)
                if fv is not None:
                    b = fv.to_bytes()
                    t_emit += time.perf_counter_ns() - t0
                    n_emit += 1
                    feats.append((f"hexfault/{r}/features", b))
                else:
                    t_other += time.perf_counter_ns() - t0
                    n_other += 1
        emit_ns.append(t_emit / max(n_emit, 1))
        other_ns.append(t_other / max(n_other, 1))
        escs: list[tuple[str, bytes]] = []
        out: list[bytes] = []
        gate = Gate(s1m, _Counters(),  # type: ignore[arg-type]
                    lambda d, out=out: out.append(d.to_bytes()),
                    lambda e, _ok, _done, escs=escs: escs.append(
                        (f"hexfault/{e.robot}/escalation", e.to_bytes())),
                    lambda: True)
        t0 = time.perf_counter_ns()
        for key, b in feats:
            gate.on_features(key, b)
        s1_ns.append((time.perf_counter_ns() - t0) / max(len(feats), 1))
        worker = Stage2Worker(s2m, _Counters(), "w1")  # type: ignore[arg-type]
        t0 = time.perf_counter_ns()
        for key, e in escs:
            _data, ok = worker.answer(key, e)
            if not ok:
                raise RuntimeError(f"stage 2 refused a benchmark escalation: {_data!r}")
        s2_ns.append((time.perf_counter_ns() - t0) / max(len(escs), 1))
        n_vec, n_esc = len(feats), len(escs)

    def us(v: list[float]) -> dict[str, float]:
        return {"best_us": min(v) / 1e3, "median_us": statistics.median(v) / 1e3}

    with contextlib.suppress(OSError):
        machine["loadavg_at_end"] = os.getloadavg()
    return {
        "benchmark": "pipeline_compute",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "code": str(Path(hexfault.__file__).resolve().parent),
        "config": {"robots": len(robots), "seconds_per_robot": min(args.duration,
                   args.sim_seconds), "features_rate_hz": args.features_rate,
                   "repeats": args.repeats, "model": str(model),
                   "feature_set": s1m.feature_set},
        "vectors": n_vec, "escalations": n_esc,
        "featurizer_sample_with_vector": us(emit_ns),
        "featurizer_sample_without_vector": us(other_ns),
        "stage1_per_vector": us(s1_ns),
        "stage2_per_escalation": us(s2_ns),
    }


def main() -> int:
    """Parse flags and run (or act as the collector child process)."""
    if len(sys.argv) >= 2 and sys.argv[1] == "--collector":
        if len(sys.argv) > 6 and sys.argv[6]:
            os.sched_setaffinity(0, {int(sys.argv[6])})  # before Zenoh starts its threads
        return collector(sys.argv[2], sys.argv[3], float(sys.argv[4]), *sys.argv[5:6])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=10, help="robots (default 10)")
    p.add_argument("--rate", type=float, default=50.0, help="telemetry Hz per robot (50)")
    p.add_argument("--features-rate", type=float, default=10.0,
                   help="feature vectors per robot per second (10)")
    p.add_argument("--duration", type=float, default=60.0, help="publishing time, s (60)")
    p.add_argument("--full", action="store_true",
                   help="the 10-minute run (10 robots x 50 Hz, no-loss check)")
    p.add_argument("--warmup", type=float, default=5.0,
                   help="source seconds not counted in the latency (5)")
    p.add_argument("--sim-seconds", type=float, default=60.0,
                   help="simulated telemetry per robot, s; looped when shorter (60)")
    p.add_argument("--stage2-timeout", type=float, default=0.05, help="s (0.05)")
    p.add_argument("--shared", action="store_true",
                   help="one featurizer and one stage 1 for all robots (default: one each)")
    p.add_argument("--model", default=None, help="bundle (default: the cached default model)")
    p.add_argument("--low-latency", action="store_true",
                   help="services, publisher and collector as Zenoh peers, services holding "
                   "/dev/cpu_dma_latency at 0 (as `hexfault up --low-latency`)")
    p.add_argument("--pin-hot-path", type=int, default=None, metavar="CPU",
                   help="run featurizer(s), stage 1(s) and the collector on this CPU "
                   "(--cpu-affinity); default: not pinned")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-dir", default=str(REPO / "out" / "bench_pipeline_logs"))
    p.add_argument("--out", default=None, help=f"results JSON (default {RESULTS}, or "
                   f"{COMPUTE_RESULTS} with --compute)")
    p.add_argument("--compute", action="store_true",
                   help="only time each service's per-message compute in this process (no "
                   "Zenoh, no processes); --duration is then the telemetry per robot")
    p.add_argument("--repeats", type=int, default=7, help="passes with --compute (7)")
    args = p.parse_args()
    if args.compute:
        res = compute(args)
        out = Path(args.out or COMPUTE_RESULTS)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2) + "\n")
        print(json.dumps({k: v for k, v in res.items() if k.startswith(("feat", "stage"))},
                         indent=2))
        return 0
    args.out = args.out or str(RESULTS)
    if args.full:
        args.duration = 600.0
    res = run(args)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    lat = res["latency"]
    print(json.dumps({"latency": lat, "no_loss": res["no_loss"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
