"""Zenoh hop cost between two processes on this machine, and what the low-latency settings do.

A ping process sends 100-byte messages to an echo process and times each round trip, with a
pause of 0, 2 or 20 ms between pings (20 ms is one 50 Hz telemetry period: the gap every
per-robot process sees). Paths: through a router (both ends clients, as deployed) and peer to
peer (a direct link). Each combination runs with the CPU wake-up latency left alone and held
at 0 µs (``hexfault.runtime.realtime.CpuLatencyHold``), and with all processes free or all on CPU 0.
First, without Zenoh, the same small piece of code is timed back to back and after pauses.

    .venv/bin/python benchmarks/bench_hops.py [--pings 300] [--out benchmarks/results/hops.json]
    .venv/bin/python benchmarks/bench_hops.py --table benchmarks/results/hops.json   # Markdown

Run it on an otherwise idle machine; it takes a few minutes
(measured: benchmarks/results/measurements.md#bench-hops).
"""

from __future__ import annotations

import argparse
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

from hexfault.provenance import machine_info

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "hops.json"
PING, PONG = "hexfault/bench-hops/ping", "hexfault/bench-hops/pong"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _config(role: str, endpoint: str):  # noqa: ANN202 - zenoh.Config
    from hexfault.runtime import zconf

    if role == "router":
        return zconf.make_config(mode="router", listen=[endpoint])
    if role == "client":
        return zconf.make_config(mode="client", connect=[endpoint])
    if role == "peer-listen":
        return zconf.make_config(mode="peer", listen=[endpoint])
    return zconf.make_config(mode="peer", connect=[endpoint], listen=[])  # peer-connect


def child(role: str, endpoint: str) -> int:
    """A router, or an echo that answers every ping; runs until killed."""
    import zenoh

    session = zenoh.open(_config(role, endpoint))
    try:
        if role != "router":
            pub = session.declare_publisher(PONG, express=True)
            session.declare_subscriber(PING, lambda s: pub.put(s.payload.to_bytes()))
        threading.Event().wait()
    finally:
        session.close()
    return 0


def _ping(role: str, endpoint: str, pings: int, pause_s: float) -> list[float]:
    import zenoh

    session = zenoh.open(_config(role, endpoint))
    try:
        got = threading.Event()
        sub = session.declare_subscriber(PONG, lambda s: got.set())
        pub = session.declare_publisher(PING, express=True)
        time.sleep(2.0)  # let the echo's subscription (and a peer link) reach us
        out: list[float] = []
        for _ in range(pings):
            got.clear()
            t0 = time.perf_counter()
            pub.put(b"x" * 100)
            if got.wait(0.5):
                out.append((time.perf_counter() - t0) * 1e3)
            if pause_s:
                time.sleep(pause_s)
        sub.undeclare()
        pub.undeclare()
        return out
    finally:
        session.close()


def _summary(ms: list[float]) -> dict[str, float | int]:
    ms = sorted(ms)
    if not ms:
        return {"n": 0}
    return {"n": len(ms), "median_ms": statistics.median(ms),
            "p90_ms": ms[int(0.9 * (len(ms) - 1))], "p99_ms": ms[int(0.99 * (len(ms) - 1))]}


def run_one(path: str, pause_s: float, hold: bool, pin: bool, pings: int) -> dict[str, object]:
    """One combination: start the children, ping, stop them."""
    from hexfault.runtime.realtime import CpuLatencyHold

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    pre = ["taskset", "-c", "0"] if pin else []
    kids: list[subprocess.Popen] = []
    before = os.sched_getaffinity(0)
    with CpuLatencyHold(0 if hold else None) as h:
        try:
            if path == "router":
                kids.append(subprocess.Popen([*pre, sys.executable, __file__, "--child",
                                              "router", ep]))
                time.sleep(1.0)
                kids.append(subprocess.Popen([*pre, sys.executable, __file__, "--child",
                                              "client", ep]))
                me = "client"
            else:
                kids.append(subprocess.Popen([*pre, sys.executable, __file__, "--child",
                                              "peer-listen", ep]))
                me = "peer-connect"
            time.sleep(1.0)
            if pin:
                os.sched_setaffinity(0, {0})
            rtt = _ping(me, ep, pings, pause_s)
        finally:
            os.sched_setaffinity(0, before)
            for k in kids:
                k.kill()
            for k in kids:
                k.wait()
        held = h.held
    return {"path": path, "pause_ms": pause_s * 1e3, "cpu_dma_latency_0": hold,
            "cpu_dma_latency_held": held, "all_on_cpu0": pin, **_summary(rtt)}


def cold_compute(repeats: int = 200) -> list[dict[str, object]]:
    """The same small pieces of work run back to back and after a pause (µs, median).

    No Zenoh: this is what a pause between messages costs the code itself on this machine
    (caches and TLB refilled, a core woken). The work: decoding one ``extended`` feature
    vector (msgpack + validation), and ``np.dot`` plus ``sum`` on 60 floats.
    """
    import numpy as np

    from hexfault.runtime.messages import Features

    payload = Features(robot="b1", t=1.0, seq=1, feature_set="extended", values=[0.1] * 60,
                       t_ingest_ns=1).to_bytes()
    a = np.ones(60)
    work = {"decode features (msgpack + checks)": lambda: Features.from_bytes(payload),
            "numpy dot + sum, 60 floats": lambda: float(np.dot(a, a) + a.sum())}
    rows = []
    for name, fn in work.items():
        for pause in (0.0, 0.002, 0.02):
            ns = []
            for _ in range(repeats if pause < 0.02 else repeats // 2):
                if pause:
                    time.sleep(pause)
                t0 = time.perf_counter_ns()
                fn()
                ns.append(time.perf_counter_ns() - t0)
            rows.append({"work": name, "pause_ms": pause * 1e3,
                         "median_us": statistics.median(ns) / 1e3})
            print(f"{name:36s} pause {pause * 1e3:4.0f} ms: {rows[-1]['median_us']:7.1f} us",
                  flush=True)
    return rows


def table(result: dict) -> str:
    """Markdown tables of a results dict: round trips (ms), then the cold-compute rows (µs)."""
    pauses = sorted({r["pause_ms"] for r in result["rows"]})
    head = " | ".join(f"{p:g} ms apart" for p in pauses)
    lines = [f"| path | CPU wake-up latency | processes | {head} |",
             "|---|---|---|" + "---|" * len(pauses)]
    seen: dict[tuple, dict[float, float]] = {}
    for r in result["rows"]:
        key = (r["path"], r["cpu_dma_latency_0"], r["all_on_cpu0"])
        seen.setdefault(key, {})[r["pause_ms"]] = r.get("median_ms", float("nan"))
    for (path, hold, pin), by in seen.items():
        cells = " | ".join(f"{by.get(p, float('nan')):.3f}" for p in pauses)
        lines.append(f"| {'router (2 clients)' if path == 'router' else 'peer to peer'} | "
                     f"{'held at 0' if hold else 'default'} | "
                     f"{'all on CPU 0' if pin else 'free'} | {cells} |")
    cold = result.get("cold_compute") or []
    if cold:
        cp = sorted({r["pause_ms"] for r in cold})
        lines += ["", "| work (no Zenoh), µs | " + " | ".join(
            f"{p:g} ms pause before" for p in cp) + " |", "|---|" + "---|" * len(cp)]
        works: dict[str, dict[float, float]] = {}
        for r in cold:
            works.setdefault(r["work"], {})[r["pause_ms"]] = r["median_us"]
        for w, by in works.items():
            lines.append(f"| {w} | " + " | ".join(f"{by[p]:.1f}" for p in cp) + " |")
    m = result["machine"]
    lines += ["", f"{result['date_utc']}, {m['platform']}, {m['cpu_count']} CPUs, "
              f"eclipse-zenoh {m['eclipse-zenoh']}, load average at start "
              f"{m['loadavg_at_start'][0]:.2f}."]
    return "\n".join(lines)


def main() -> int:
    """Run every combination; write the JSON; print a table."""
    if len(sys.argv) >= 2 and sys.argv[1] == "--child":
        return child(sys.argv[2], sys.argv[3])
    if len(sys.argv) >= 3 and sys.argv[1] == "--table":
        print(table(json.loads(Path(sys.argv[2]).read_text())))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pings", type=int, default=300, help="round trips per combination (300)")
    p.add_argument("--out", default=str(RESULTS), help=f"results JSON (default {RESULTS})")
    args = p.parse_args()
    load0 = os.getloadavg()
    cold = cold_compute()
    rows = []
    for hold in (False, True):
        for pin in (False, True):
            for path in ("router", "peer"):
                for pause in (0.0, 0.002, 0.02):
                    r = run_one(path, pause, hold, pin, args.pings)
                    rows.append(r)
                    print(f"{path:6s} pause {r['pause_ms']:4.0f} ms  dma0 {hold!s:5s} "
                          f"cpu0 {pin!s:5s}  median {r.get('median_ms', float('nan')):.3f} "
                          f"p90 {r.get('p90_ms', float('nan')):.3f} ms", flush=True)

    result = {
        "benchmark": "hops",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": {**machine_info(("numpy", "eclipse-zenoh")),
                    "loadavg_at_start": load0, "loadavg_at_end": os.getloadavg()},
        "pings_per_row": args.pings,
        "rows": rows,
        "cold_compute": cold,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(table(result))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
