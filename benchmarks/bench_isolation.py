"""Isolation and memory: a stalled consumer, and bursts of garbage, against the live pipeline.

Real processes on this machine: ``hexfault up --robots 2`` (router, two MuJoCo robots over
MAVLink, featurizers, stage 1 per robot, a stage-2 worker, the recorder), plus

1. **Stalled consumer**: a separate process subscribes to ``--stall-key`` (default
   ``hexfault/**``, what any lab client may do; ``hexfault/*/fault`` is what a read-only
   viewer may subscribe to in the secure profile) through the same router and is SIGSTOPped
   for ``--stall`` s, then continued (``--stall-recorder``: the pipeline's own recorder is
   the one stopped). A probe session (this process) receives every decision: per robot, the
   decision rate (decisions/s) and latency (receive time minus the decision's
   ``t_ingest_ns``, ms) before, during and after the stall, and the longest gap between two
   decisions. From the services' last health: feature vectors the featurizers published vs.
   stage 1 received, decisions published, stage 1's ``missed_features``, the recorder's
   ``recovered_decisions`` / ``lost_decisions`` / ``missed_telemetry`` /
   ``missed_features``; from the recording, the decisions it holds per robot.
2. **Garbage bursts** (``--burst-rounds``): each round puts ``--burst-mb`` MB of 1 MiB
   blobs on arbitrary keys (``junk/<n>``) and on our keys (``hexfault/r1/features``,
   ``hexfault/r2/telemetry``); RSS (``VmRSS`` from ``/proc``, MiB) of the router, stage 1 and
   the recorder before the first round, after each round and after a settle time.

Usage::

    .venv/bin/python benchmarks/bench_isolation.py                 # both, ~2 min
    .venv/bin/python benchmarks/bench_isolation.py --stall-key 'hexfault/*/fault' --label viewer

Results: ``benchmarks/results/isolation.json`` (one entry per ``--label``, machine info and
date included).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from hexfault.provenance import machine_info
from hexfault.runtime import keys, messages, pki, recording, zconf

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
RESULTS = REPO / "benchmarks" / "results" / "isolation.json"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

# The stalled consumer and the background load: the same programs as the isolation test.
sys.path.insert(0, str(REPO / "tests"))
from support import LOAD_PUBLISHER as LOAD  # noqa: E402
from support import STALLED_CONSUMER as STALLED  # noqa: E402
from support import free_port  # noqa: E402


def _children(pid: int) -> dict[str, int]:
    """``{role: pid}`` of ``hexfault up``'s children (role from the module in the command)."""
    out: dict[str, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid != pid:
            continue
        args = [c.decode(errors="replace") for c in cmd if c]
        if "-m" in args:
            mod = args[args.index("-m") + 1].removeprefix("hexfault.")
            role = mod
            if "--robot" in args:
                role = f"{mod}-{args[args.index('--robot') + 1]}"
            out[role] = int(d.name)
    return out


def _rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Probe:
    """Every decision and the latest health of every service, as received here."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.decisions: list[tuple[str, int, int, int]] = []  # robot, recv ns, ingest ns, seq
        self.health: dict[str, dict[str, int]] = {}
        self.subs = [
            session.declare_subscriber("hexfault/*/fault", self._on_fault),
            session.declare_subscriber("hexfault/health/**", self._on_health),
        ]

    def _on_fault(self, s: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            d = messages.Decision.from_bytes(s.payload.to_bytes())
        except Exception:  # noqa: BLE001 - garbage on the key: not a decision
            return
        with self.lock:
            self.decisions.append((d.robot, now, d.t_ingest_ns, d.seq))

    def _on_health(self, s: zenoh.Sample) -> None:
        try:
            h = messages.Health.from_bytes(s.payload.to_bytes())
        except Exception:  # noqa: BLE001
            return
        with self.lock:
            self.health[f"{h.service}/{h.instance}"] = dict(h.counters)

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _window(ds: list[tuple[str, int, int, int]], robot: str, t0: int, t1: int) -> dict:
    xs = [d for d in ds if d[0] == robot and t0 <= d[1] < t1]
    lat = sorted((r - i) / 1e6 for _, r, i, _ in xs)
    times = sorted(r for _, r, _, _ in xs)
    gaps = [(b - a) / 1e9 for a, b in zip(times, times[1:], strict=False)]
    span = (t1 - t0) / 1e9
    return {
        "decisions": len(xs), "rate_per_s": round(len(xs) / span, 2) if span > 0 else None,
        "latency_ms_median": round(statistics.median(lat), 2) if lat else None,
        "latency_ms_p99": round(lat[min(len(lat) - 1, int(0.99 * len(lat)))], 2) if lat else None,
        "latency_ms_max": round(lat[-1], 2) if lat else None,
        "longest_gap_s": round(max(gaps), 3) if gaps else None,
    }


def _wait_decisions(probe: Probe, robots: list[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with probe.lock:
            seen = {d[0] for d in probe.decisions}
        if all(r in seen for r in robots):
            return
        time.sleep(0.2)
    raise TimeoutError(f"no decisions from {robots} within {timeout} s")


def _wait_file(path: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} not created within {timeout} s")
        time.sleep(0.2)
    time.sleep(0.5)


def _burst(session: zenoh.Session, mb: int, blob_kib: int, key_fn: Callable[[int], str]
           ) -> None:
    blob = os.urandom(blob_kib * 1024)
    for n in range(max(1, mb * 1024 // blob_kib)):
        session.put(key_fn(n), blob, congestion_control=zenoh.CongestionControl.BLOCK)


def run(args: argparse.Namespace) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench-isolation-"))
    port = free_port()
    ep = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
    robots = ["r1", "r2"]
    argv = [PYTHON, "-m", "hexfault", "up", "--robots", "2", "--duration", "600",
            "--record", str(work / "rec"), "--no-view", "--listen", ep]
    stall_tls: list[str] | None = None
    probe_tls: zconf.TlsFiles | None = None
    if args.secure:
        argv += ["--secure", "--pki", str(work / "pki")]
        # The stalled consumer: the recorder's identity (may read hexfault/**) or, for
        # hexfault/*/fault, a read-only viewer; the probe: the operator identity of up.
        role = "viewer" if args.stall_key != keys.ALL else "recorder"
        name = "viewer" if role == "viewer" else "recorder"
        i = pki.identity_paths(work / "pki", role, name)
        stall_tls = [str(i.ca), str(i.cert), str(i.key)]
        o = pki.identity_paths(work / "pki", "operator", "up")
        probe_tls = zconf.TlsFiles(o.ca, o.cert, o.key)
    if args.model:
        argv += ["--model", args.model]
    up = subprocess.Popen(argv, env=ENV, stdout=subprocess.DEVNULL,
                          stderr=open(work / "up.err", "w"), start_new_session=True)
    result: dict = {"profile": "secure" if args.secure else "lab",
                    "stalled": "recorder" if args.stall_recorder else "consumer",
                    "stall_key": args.stall_key,
                    "stall_s": args.stall, "load_kib_per_s": args.load_kbps}
    stalled = load = None
    try:
        if probe_tls is not None:
            _wait_file(Path(probe_tls.key), 120)
        cfg = zconf.make_config(connect=[ep], connect_timeout_s=60, tls=probe_tls)
        with zconf.open_session(cfg) as s:
            probe = Probe(s)
            _wait_decisions(probe, robots, 180)
            pids = _children(up.pid)
            stalled = subprocess.Popen([PYTHON, "-c", STALLED, ep, args.stall_key,
                                        json.dumps(stall_tls)], env=ENV,
                                       stdout=subprocess.PIPE, text=True)
            if args.load_kbps > 0:
                load = subprocess.Popen([PYTHON, "-c", LOAD, ep, str(args.load_kbps),
                                         json.dumps(stall_tls)], env=ENV)
            time.sleep(args.before)
            # The consumer that stops reading: our separate subscriber, or up's own recorder.
            target = pids["recorder"] if args.stall_recorder else stalled.pid
            t_stop = time.time_ns()
            os.kill(target, signal.SIGSTOP)
            time.sleep(args.stall)
            t_cont = time.time_ns()
            os.kill(target, signal.SIGCONT)
            time.sleep(args.after)
            t_end = time.time_ns()
            t_begin = t_stop - int(args.before * 1e9)
            with probe.lock:
                ds = list(probe.decisions)
            result["per_robot"] = {
                r: {"before": _window(ds, r, t_begin, t_stop),
                    "during": _window(ds, r, t_stop, t_cont),
                    "after": _window(ds, r, t_cont, t_end)} for r in robots}
            stalled.send_signal(signal.SIGINT)
            try:
                out, _ = stalled.communicate(timeout=15)
                result["stalled_consumer_samples_read"] = int(out.split()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                result["stalled_consumer_samples_read"] = None
            result["stalled_consumer_still_linked"] = stalled.returncode == 0
            if load is not None:  # the memory rounds measure the garbage alone
                load.send_signal(signal.SIGINT)
                load.wait(10)
            if args.burst_rounds:
                time.sleep(2.0)
                rss0 = {r: _rss_mib(p) for r, p in pids.items()}
                result["memory"] = _memory(s, pids, rss0, args)
            # Stop the pipeline while the probe listens: the services' last health (state
            # "stopped") holds their final counters, so published and received match in time.
            up.send_signal(signal.SIGINT)
            up.wait(90)
            with probe.lock:
                health = dict(probe.health)
            probe.close()
        result["counters"] = _counters(health, robots)
    finally:
        if load is not None and load.poll() is None:
            load.kill()
        if stalled is not None and stalled.poll() is None:
            stalled.send_signal(signal.SIGCONT)
            stalled.kill()
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
    result["up_exit"] = up.returncode
    recorded: dict[str, set[tuple[int, float]]] = {r: set() for r in robots}
    n_fault = 0
    for f in sorted((work / "rec").glob("*.mcap")):
        for _s, ch, m in recording.iter_file(f):
            if ch.message_encoding == "msgpack" and ch.topic.endswith("/" + keys.FAULT):
                d = messages.Decision.from_bytes(m.data)
                recorded.setdefault(d.robot, set()).add((d.seq, d.t))
                n_fault += 1
    result["recording"] = {"decisions": {r: len(v) for r, v in recorded.items()},
                           "decision_messages": n_fault}
    return result


def _counters(health: dict[str, dict[str, int]], robots: list[str]) -> dict:
    out: dict = {}
    for r in robots:
        f = health.get(f"featurizer/{r}", {})
        s1 = health.get(f"stage1/{r}", {})
        out[r] = {"features_published": f.get("published"), "stage1_received": s1.get("received"),
                  "decisions_published": s1.get("published"),
                  "featurizer": {k: v for k, v in f.items() if k.startswith("dropped")},
                  "stage1": {k: v for k, v in s1.items()
                             if k.startswith("dropped") or k == "missed_features"}}
        if f.get("published") is not None and s1.get("received") is not None:
            out[r]["features_lost"] = f["published"] - s1["received"]
    rec = next((v for k, v in health.items() if k.startswith("recorder/")), {})
    out["recorder"] = {k: v for k, v in rec.items()
                       if k in ("recorded", "recovered_decisions", "lost_decisions",
                                "missed_telemetry", "missed_features", "router_link_lost",
                                "duplicate_decisions", "rejected_oversize",
                                "rejected_unknown_key", "rejected_undecodable")}
    return out


def _memory(session: zenoh.Session, pids: dict[str, int], rss0: dict,
            args: argparse.Namespace) -> dict:
    watch = {r: p for r, p in pids.items() if r in ("router", "recorder", "stage1-r1")}
    rounds = []
    for i in range(args.burst_rounds):
        _burst(session, args.burst_mb, args.blob_kib, lambda n, i=i: f"junk/{i}/{n}")
        _burst(session, args.burst_mb // 2, args.blob_kib, lambda n: keys.features("r1"))
        _burst(session, args.burst_mb // 2, args.blob_kib, lambda n: keys.telemetry("r2"))
        time.sleep(1.0)
        rounds.append({r: _rss_mib(p) for r, p in watch.items()})
    time.sleep(args.settle)
    after = {r: _rss_mib(p) for r, p in watch.items()}
    return {"burst_mb_per_round": 2 * args.burst_mb, "blob_kib": args.blob_kib,
            "rounds": args.burst_rounds,
            "rss_mib_before": {r: rss0.get(r) for r in watch}, "rss_mib_after_each_round": rounds,
            "rss_mib_after_settle": after, "settle_s": args.settle}


# A router as hexfault ran it before this benchmark's fixes, and as a bare zenohd does: Zenoh's
# defaults (shared memory on, 1 GiB messages, no egress rule), multicast scouting off.
BARE_ROUTER = """
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", '["' + sys.argv[1] + '"]')
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
try:
    while True:
        time.sleep(1)
except KeyboardInterrupt:
    pass
s.close()
"""


def router_memory(args: argparse.Namespace) -> dict:
    """RSS of a router alone (no pipeline) under garbage rounds: bare Zenoh vs ``hexfault
    router``; a subscriber of everything (``**``, like a recorder) in this process."""
    out: dict = {}
    for variant in ("zenoh-defaults", "hexfault-router"):
        port = free_port()
        ep = f"tcp/127.0.0.1:{port}"
        argv = ([PYTHON, "-c", BARE_ROUTER, ep] if variant == "zenoh-defaults" else
                [PYTHON, "-m", "hexfault.router", "--listen", ep, "--log-level", "ERROR"])
        proc = subprocess.Popen(argv, env=ENV)
        got = [0, 0]
        try:
            cfg = zconf.make_config(connect=[ep], connect_timeout_s=20)
            with zconf.open_session(cfg) as sub_s, zconf.open_session(cfg) as pub_s:
                def on(s: zenoh.Sample, got: list[int] = got) -> None:
                    got[0] += 1
                    got[1] = max(got[1], len(s.payload))
                sub = sub_s.declare_subscriber("**", on)
                time.sleep(1.0)
                rss = [_rss_mib(proc.pid)]
                for i in range(args.burst_rounds):
                    _burst(pub_s, args.burst_mb, args.blob_kib, lambda n, i=i: f"junk/{i}/{n}")
                    _burst(pub_s, args.burst_mb, args.blob_kib, lambda n: keys.features("r1"))
                    time.sleep(1.0)
                    rss.append(_rss_mib(proc.pid))
                time.sleep(args.settle)
                rss.append(_rss_mib(proc.pid))
                sub.undeclare()
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
        out[variant] = {"rss_mib_before": rss[0], "rss_mib_after_each_round": rss[1:-1],
                        "rss_mib_after_settle": rss[-1], "samples_delivered": got[0],
                        "largest_delivered_bytes": got[1]}
    return {"burst_mb_per_round": 2 * args.burst_mb, "blob_kib": args.blob_kib,
            "rounds": args.burst_rounds, "settle_s": args.settle, **out}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stall", type=float, default=20.0, help="stall length, s (default 20)")
    p.add_argument("--before", type=float, default=5.0, help="measured before the stall, s")
    p.add_argument("--after", type=float, default=8.0, help="measured after the stall, s")
    p.add_argument("--stall-recorder", action="store_true",
                   help="SIGSTOP hexfault up's own recorder instead of a separate consumer")
    p.add_argument("--stall-key", default=keys.ALL,
                   help="what the stalled consumer subscribes to (default hexfault/**)")
    p.add_argument("--load-kbps", type=float, default=0.0,
                   help="background traffic on hexfault/load/blob, KiB/s (default 0)")
    p.add_argument("--burst-rounds", type=int, default=4, help="garbage rounds (0: none)")
    p.add_argument("--burst-mb", type=int, default=10, help="MiB per round on junk keys "
                   "(and as much again on our keys)")
    p.add_argument("--blob-kib", type=int, default=1024,
                   help="size of each garbage blob, KiB (default 1024: over the router's "
                   "256 KiB limit; 200 reaches the services)")
    p.add_argument("--settle", type=float, default=10.0, help="wait after the bursts, s")
    p.add_argument("--secure", action="store_true",
                   help="hexfault up --secure (mutual TLS, access control)")
    p.add_argument("--model", default=None, help="model bundle (default: hexfault up's)")
    p.add_argument("--label", default="default", help="name of this entry in the results")
    p.add_argument("--no-write", action="store_true", help="print only")
    p.add_argument("--router-only", action="store_true",
                   help="only the router memory comparison (no pipeline, no stall)")
    args = p.parse_args(argv)
    res = {"router_memory": router_memory(args)} if args.router_only else run(args)
    res["date"] = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    res["machine"] = machine_info()
    res["load_average"] = os.getloadavg()
    print(json.dumps(res, indent=1))
    if not args.no_write:
        old = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        old[args.label] = res
        RESULTS.write_text(json.dumps(old, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
