"""Faults and the cost of security: what the secure profile costs, and what a router outage
loses, measured with real processes on this machine.

1. **TLS cost** (same script, runs alternating plain / secure): ``hexfault up --robots N
   --duration D --record DIR`` without and with ``--secure`` (mutual TLS on every link,
   access control on the router, MAVLink 2 signing). From each recording: decision latency
   (recorder receive time ``log_time`` minus the decision's ``t_ingest_ns``: featurizer +
   stage 1 (+ stage 2) + the hops through the router to the recorder) and CPU per decision
   (user + system time of every process of the run, from ``RUSAGE_CHILDREN`` around it,
   simulators and start-up included, divided by the decisions made).
2. **Router outage** (lab and secure): a decision publisher (stage 1's own cached publisher,
   its own process, 10 Hz) and the recorder process on a router that is SIGKILLed and
   restarted on the same port after ``--outage`` s: decisions published, recorded, recovered
   from the cache, lost, and the time from the router's return to the first new decision in
   the recording.
3. **Faults in network namespaces** (the shipped layout with a router on the robot,
   :mod:`netns_layout`: robot router, simulator, featurizer, stage 1 and a watcher in the
   robot's namespace; edge router, stage-2 worker and recorder in this one; files rendered by
   ``hexfault deploy render``, mutual TLS and access control; the default model; joint 3
   locked 5 s into the walk, so that some samples are escalated): the veth
   link down for ``--link-down`` s; the stage-2 worker SIGSTOPped for ``--stop`` s then
   continued; the recorder SIGKILLed and restarted after ``--recorder-down`` s; the
   featurizer stopped (SIGTERM) and restarted at once; the edge router SIGKILLed and
   restarted on the same port after ``--outage`` s. Per fault: feature vectors and
   decisions the robot made (seen by the watcher), decisions in the edge recording (unique,
   missing, recorded twice), degraded decisions, the recorder's recovered/lost counters, the
   time to resume (what "resumed" means per fault is in :func:`run_netns`), and whether every
   process was still running without a manual restart. Needs root (``ip netns``).

Usage::

    .venv/bin/python benchmarks/bench_faults.py                  # 2 robots, 30 s per run
    .venv/bin/python benchmarks/bench_faults.py --rounds 2 --duration 60
    .venv/bin/python benchmarks/bench_faults.py --parts netns     # only the netns faults
                                                                  # (other parts: kept from
                                                                  # the previous results file)

Results: ``benchmarks/results/faults.json`` (machine info and date included).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hexfault.provenance import machine_info
from hexfault.runtime import keys, messages, recording

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
RESULTS = REPO / "benchmarks" / "results" / "faults.json"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

# The same robot-side publisher as the partition tests (stage 1's publication path).
sys.path.insert(0, str(REPO / "tests"))
from netns_layout import Layout, RobotNetns, netns_unavailable  # noqa: E402
from support import CACHED_DECISION_PUBLISHER as PUBLISHER  # noqa: E402
from support import free_port, outage_profile, wait_port  # noqa: E402

NETNS_FAULTS: tuple[str, ...] = ("link_down", "stage2_sigstop", "recorder_sigkill",
                                 "featurizer_restart", "edge_router_restart")


def _decisions(rec: Path) -> list[tuple[int, messages.Decision]]:
    out = []
    for f in sorted(rec.glob("*.mcap")):
        for _s, ch, m in recording.iter_file(f):
            if ch.message_encoding == "msgpack" and ch.topic.endswith("/fault"):
                out.append((int(m.log_time), messages.Decision.from_bytes(m.data)))
    return out


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_up(secure: bool, robots: int, duration: float, work: Path, model: str | None) -> dict:
    """One ``hexfault up`` run; latency and CPU per decision from its recording."""
    rec = work / f"rec-{'secure' if secure else 'plain'}-{time.monotonic_ns()}"
    port = free_port()
    argv = [PYTHON, "-m", "hexfault", "up", "--robots", str(robots), "--duration",
            str(duration), "--record", str(rec), "--no-view", "--fault", "3@5s"]
    if model:
        argv += ["--model", model]
    argv += (["--secure", "--pki", str(work / "pki"), "--listen", f"tls/127.0.0.1:{port}"]
             if secure else ["--listen", f"tcp/127.0.0.1:{port}"])
    cpu0 = _cpu_children()
    t0 = time.monotonic()
    p = subprocess.run(argv, env=ENV, capture_output=True, text=True, timeout=duration + 180)
    wall = time.monotonic() - t0
    cpu = _cpu_children() - cpu0
    if p.returncode != 0:
        raise RuntimeError(f"hexfault up failed: {p.stderr[-2000:]}")
    ds = _decisions(rec)
    lat = sorted((log_ns - d.t_ingest_ns) / 1e6 for log_ns, d in ds)
    s2 = sorted((log_ns - d.t_ingest_ns) / 1e6 for log_ns, d in ds if d.stage == 2)

    def pct(xs: list[float], q: float) -> float | None:
        return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else None

    return {
        "profile": "secure" if secure else "plain", "robots": robots, "duration_s": duration,
        "decisions": len(ds), "stage2_decisions": len(s2),
        "degraded": sum(d.degraded for _, d in ds),
        "latency_ms_median": statistics.median(lat) if lat else None,
        "latency_ms_p90": pct(lat, 0.9), "latency_ms_p99": pct(lat, 0.99),
        "stage2_latency_ms_median": statistics.median(s2) if s2 else None,
        "cpu_s_total": cpu, "wall_s": wall,
        "cpu_ms_per_decision": 1e3 * cpu / len(ds) if ds else None,
    }


def run_outage(secure: bool, outage_s: float, work: Path) -> dict:
    """Router SIGKILLed under a decision publisher and the recorder, back after ``outage_s``."""
    port = free_port()
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    prof = outage_profile(ep, work / f"outage-{time.monotonic_ns()}", secure)
    router_argv, tls = prof.router_argv, prof.tls

    def router() -> subprocess.Popen:
        r = subprocess.Popen([PYTHON, "-m", "hexfault.router", *router_argv, "--log-level",
                              "ERROR"], env=ENV)
        wait_port(port, 20.0, r)
        return r

    rt = router()
    rec = work / f"outage-{port}"
    rec_argv = [PYTHON, "-m", "hexfault.recorder", "--connect", ep, "--out", str(rec),
                "--flush-interval", "0.2", "--connect-timeout", "10", "--log-level", "ERROR",
                *prof.recorder_flags()]
    recorder = subprocess.Popen(rec_argv, env=ENV)
    time.sleep(2.0)
    seconds = 6.0 + outage_s + 4.0
    pub = subprocess.Popen([PYTHON, "-c", PUBLISHER, json.dumps({"ep": ep, "seconds": seconds,
                                                                 "tls": tls["robot"]})],
                           env=ENV, stdout=subprocess.PIPE, text=True)
    time.sleep(5.0)
    rt.send_signal(signal.SIGKILL)
    rt.wait(5)
    time.sleep(outage_s)
    rt = router()
    back_ns = time.time_ns()
    out, _ = pub.communicate(timeout=seconds + 60)
    published = int(out.strip().splitlines()[-1])
    time.sleep(1.0)
    recorder.send_signal(signal.SIGTERM)
    recorder.wait(30)
    rt.send_signal(signal.SIGTERM)
    rt.wait(15)
    ds = _decisions(rec)
    seqs = [x.seq for _, x in ds]
    health = [messages.Health.from_bytes(m.data).counters
              for f in sorted(rec.glob("*.mcap")) for _s, ch, m in recording.iter_file(f)
              if ch.topic == keys.health("recorder", "recorder")
              and ch.message_encoding == "msgpack"]
    first_new = min((log_ns for log_ns, x in ds if x.t_ingest_ns > back_ns), default=None)
    return {
        "profile": "secure" if secure else "plain", "outage_s": outage_s,
        "published": published, "recorded": len(seqs), "recorded_unique": len(set(seqs)),
        "missing": len(set(range(published)) - set(seqs)),
        "recovered": health[-1].get("recovered_decisions") if health else None,
        "lost_counted": health[-1].get("lost_decisions") if health else None,
        "resume_s": (first_new - back_ns) / 1e9 if first_new else None,
    }


def run_netns(fault: str, model: Path, work: Path, link_down_s: float, stop_s: float,
              recorder_down_s: float, router_down_s: float = 5.0) -> dict:
    """One fault in the netns layout. Time to resume, from the end of the fault:

    - ``link_down``: link up -> the first decision made after it in the edge recording;
    - ``stage2_sigstop``: SIGCONT -> the first stage-2 answer (not degraded) on the robot;
    - ``recorder_sigkill``: restart -> the first decision the new recorder wrote;
    - ``featurizer_restart``: SIGTERM -> the first decision on the robot after the restart;
    - ``edge_router_restart``: the edge router SIGKILLed, restarted on the same port after
      ``router_down_s``: restart -> the first decision made after it in the edge recording.
    """
    d = work / f"netns-{fault}"
    d.mkdir(parents=True)
    with RobotNetns() as ns:
        lay = Layout(ns, d, model, watch_s=600.0)
        lay.render()
        try:
            lay.start_edge()
            lay.start_robot()
            lay.start_sim(600.0, fault="3@5s")  # a locked joint: some escalations
            lay.wait_decisions()
            time.sleep(3.0)
            t0 = time.time_ns()
            if fault == "link_down":
                ns.link(up=False)
                time.sleep(link_down_s)
                ns.link(up=True)
            elif fault == "stage2_sigstop":
                lay.signal("stage2", signal.SIGSTOP)
                time.sleep(stop_s)
                lay.signal("stage2", signal.SIGCONT)
            elif fault == "recorder_sigkill":
                lay.signal("recorder", signal.SIGKILL)
                lay.procs["recorder"].wait(10)
                time.sleep(recorder_down_s)
                lay.restart("recorder")
            elif fault == "featurizer_restart":
                lay.stop("featurizer")
                lay.restart("featurizer")
            elif fault == "edge_router_restart":
                lay.signal("edge-router", signal.SIGKILL)
                lay.procs["edge-router"].wait(10)
                time.sleep(router_down_s)
                lay.restart("edge-router")
            else:
                raise ValueError(fault)
            t1 = time.time_ns()
            time.sleep(10.0)
            # Every part must still be running on its own (no manual restart).
            exited = sorted(n for n, p in lay.procs.items() if p.poll() is not None)
            lay.stop("sim")
            time.sleep(3.0)  # recovery from stage 1's cache
            seen = lay.watched()
            codes = lay.stop_all()
        finally:
            lay.stop_all()
        rec = lay.decisions()
        rc = lay.recorder_counters()
    made = {(x[1], x[2]) for x in seen["decisions"]}
    ids = [(x.seq, x.t) for _, x in rec]
    if fault in ("link_down", "edge_router_restart"):
        resume = min((lt for lt, x in rec if x.t_ingest_ns > t1), default=None)
    elif fault == "stage2_sigstop":
        resume = min((x[0] for x in seen["decisions"] if x[0] > t1 and x[3] == 2
                      and not x[4]), default=None)
    elif fault == "recorder_sigkill":
        resume = min((lt for lt, _ in rec if lt > t1), default=None)
    else:
        resume = min((x[0] for x in seen["decisions"] if x[0] > t1), default=None)
    during = [x for x in seen["decisions"] if t0 < x[0] < t1]
    return {
        "fault": fault, "fault_s": (t1 - t0) / 1e9,
        "features_published": len(seen["features"]), "decisions_made": len(made),
        "decisions_during_fault": len(during),
        "recorded": len(ids), "recorded_unique": len(set(ids)),
        "missing": len(made - set(ids)), "recorded_twice": len(ids) - len(set(ids)),
        "degraded": sum(x[4] for x in seen["decisions"]),
        "degraded_during_fault": sum(x[4] for x in during),
        "recovered": rc.get("recovered_decisions"), "lost_counted": rc.get("lost_decisions"),
        "resume_s": (resume - t1) / 1e9 if resume else None,
        "exited_before_stop": exited,
        "exit_codes": codes,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0, help="s per hexfault up run")
    ap.add_argument("--rounds", type=int, default=1, help="plain/secure pairs")
    ap.add_argument("--outage", type=float, default=5.0,
                    help="router outage (loopback, and the netns edge router restart), s")
    ap.add_argument("--link-down", type=float, default=30.0, help="netns link down, s")
    ap.add_argument("--stop", type=float, default=15.0, help="stage 2 SIGSTOPped, s")
    ap.add_argument("--recorder-down", type=float, default=5.0,
                    help="recorder SIGKILLed, restarted after, s")
    ap.add_argument("--parts", default="tls,outage,netns",
                    help="comma-separated parts to run (tls, outage, netns); the others are "
                    "kept from the previous results file")
    ap.add_argument("--netns-faults", default=",".join(NETNS_FAULTS),
                    help="comma-separated netns faults to run (of %(default)s); the others "
                    "keep their previous result")
    ap.add_argument("--model", default=None, help="model bundle (default: the cached one)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    parts = set(a.parts.split(","))
    if parts - {"tls", "outage", "netns"}:
        ap.error(f"--parts: unknown part(s) {sorted(parts - {'tls', 'outage', 'netns'})}")
    netns_faults = [f for f in a.netns_faults.split(",") if f]
    unknown = sorted(set(netns_faults) - set(NETNS_FAULTS))
    if unknown:
        ap.error(f"--netns-faults: unknown fault(s) {unknown}")
    if "netns" in parts and netns_unavailable():
        ap.error(f"--parts netns: {netns_unavailable()}")
    old = json.loads(a.out.read_text()) if a.out.is_file() else {}
    now = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    result = {"benchmark": "faults", "date_utc": now, "machine": machine_info(),
              "settings": {**old.get("settings", {})},
              "dates": {**old.get("dates", {})}}
    for key in ("tls_cost", "router_outage", "netns_faults"):
        if key in old:
            result[key] = old[key]
            result["dates"].setdefault(key, old.get("date_utc"))
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as tmp:
        work = Path(tmp)
        if "tls" in parts:
            tls_runs = []
            for k in range(a.rounds):
                for secure in ((False, True) if k % 2 == 0 else (True, False)):
                    r = run_up(secure, a.robots, a.duration, work, a.model)
                    print(json.dumps(r), flush=True)
                    tls_runs.append(r)
            result["tls_cost"] = tls_runs
            result["dates"]["tls_cost"] = now
            result["settings"].update(robots=a.robots, duration_s=a.duration, rounds=a.rounds)
        if "outage" in parts:
            outages = []
            for secure in (False, True):
                r = run_outage(secure, a.outage, work)
                print(json.dumps(r), flush=True)
                outages.append(r)
            result["router_outage"] = outages
            result["dates"]["router_outage"] = now
            result["settings"]["outage_s"] = a.outage
        if "netns" in parts:
            if a.model:
                model = Path(a.model)
            else:
                from hexfault.cli.default_model import ensure_default_model

                model = ensure_default_model(progress=True)
            # Faults not re-run keep their previous result (--netns-faults picks some).
            old_date = old.get("dates", {}).get("netns_faults", old.get("date_utc"))
            by_fault = {r["fault"]: {"date_utc": old_date, **r}
                        for r in old.get("netns_faults", [])}
            for fault in netns_faults:
                r = run_netns(fault, model, work, a.link_down, a.stop, a.recorder_down,
                              a.outage)
                r["date_utc"] = now
                print(json.dumps(r), flush=True)
                by_fault[fault] = r
            result["netns_faults"] = [by_fault[f] for f in NETNS_FAULTS if f in by_fault]
            result["dates"]["netns_faults"] = now
            result["settings"].update(link_down_s=a.link_down, stage2_stop_s=a.stop,
                                      recorder_down_s=a.recorder_down,
                                      edge_router_down_s=a.outage)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
