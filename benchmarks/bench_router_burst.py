"""Bursts through a router starved of CPU: does the recorder get every sample?

Real processes on this machine: ``hexfault router`` (its transmit queue for data messages,
:data:`hexfault.runtime.zconf.ROUTER_TX_DATA_BATCHES`, set to each ``--queue-batches``
value), ``python -m hexfault.recorder`` connected to it, and a publisher session in this
process. The router is starved on purpose: ``--busy`` busy-loop processes run beside it and
every thread of the router is reniced to 19, so its transmit task is sometimes descheduled
for milliseconds, as on a loaded edge server or a CI machine running the tests in parallel.

Each trial publishes ``--bursts`` bursts of ``--burst`` telemetry samples per robot for two
robots (``congestion_control=BLOCK`` on the publisher's own hop, as the tests and
``hexfault replay`` do), ``--gap`` s apart, then stops the recorder with SIGTERM (it drains
and finishes the file) and counts the telemetry samples in the MCAP. hexfault routers forward
with DROP on egress (``hexfault.runtime.zconf.ROUTER_EGRESS_QOS``): a message for a link whose
queue has no free batch for 1 ms is dropped for that link. The queue size says how long a
descheduled transmit task may lag before that happens.

Usage::

    .venv/bin/python benchmarks/bench_router_burst.py    # 2 vs 16 batches, 20 trials each
    .venv/bin/python benchmarks/bench_router_burst.py --trials 3 --out /tmp/burst.json

Results: ``benchmarks/results/router_burst.json`` (machine info and date included).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support import free_port, stop_process, wait_port  # noqa: E402

from hexfault.provenance import load_average, machine_info
from hexfault.runtime import keys, messages, recording, zconf
from hexfault.telemetry import TelemetrySample

PYTHON = sys.executable
BLOCK = zenoh.CongestionControl.BLOCK
ROBOTS = ("r1", "r2")
RESULTS = Path(__file__).parent / "results" / "router_burst.json"
#: ``hexfault router`` with its data transmit queue set to argv[1] batches. The constant is
#: patched rather than set from a ``--zenoh-config`` file because a file value equal to
#: Zenoh's default (2) counts as unset and gets hexfault's router default instead.
ROUTER_LAUNCH = (
    "import sys\n"
    "from hexfault.runtime import zconf\n"
    "zconf.ROUTER_TX_DATA_BATCHES = int(sys.argv[1])\n"
    "from hexfault.cli import main\n"
    "sys.exit(main(['router', *sys.argv[2:]]))\n"
)


def _renice_all(pid: int, niceness: int = 19) -> None:
    """Renice every thread of ``pid`` (Linux threads have their own nice value)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        os.setpriority(os.PRIO_PROCESS, int(tid), niceness)


def _telemetry(robot: str, seq: int) -> messages.Telemetry:
    s = TelemetrySample(robot, seq * 0.02, seq, 0.01 * seq, 0.0, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0,
                        0.5, 0.0, 0.0, 0.0, (seq % 50) / 50)
    return messages.Telemetry.from_sample(s, t_ingest_ns=time.time_ns())


def _recorded_telemetry(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        for _schema, channel, _msg in make_reader(f).iter_messages(log_time_order=False):
            if (channel.metadata.get(recording.META_KIND) == "raw"
                    and channel.topic.endswith("/" + keys.TELEMETRY)):
                n += 1
    return n


def trial(batches: int, work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One router + recorder; the telemetry samples sent and recorded."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([PYTHON, "-c", ROUTER_LAUNCH, str(batches), "--listen", ep,
                               "--name", "burst", "--log-level", "WARNING"])
    recorder: subprocess.Popen | None = None
    sent = 0
    try:
        wait_port(port, timeout=60.0, proc=router)
        _renice_all(router.pid)
        out = work / "rec"
        with zconf.open_session(zconf.make_config(mode="client", connect=[ep])) as session:
            alive = threading.Event()
            token = session.liveliness().declare_subscriber(
                keys.alive("recorder", "burst"),
                lambda s: alive.set() if s.kind == zenoh.SampleKind.PUT else None,
                history=True)
            recorder = subprocess.Popen([PYTHON, "-m", "hexfault.recorder", "--connect", ep,
                                         "--out", str(out), "--name", "burst",
                                         "--log-level", "WARNING"])
            if not alive.wait(60):
                raise TimeoutError("the recorder never became alive")
            token.undeclare()
            seq = 0
            for _ in range(args.bursts):
                for _ in range(args.burst):
                    for robot in ROBOTS:
                        t = _telemetry(robot, seq)
                        session.put(keys.telemetry(robot), t.to_bytes(), encoding=t.encoding(),
                                    congestion_control=BLOCK)
                        sent += 1
                    seq += 1
                time.sleep(args.gap)
            time.sleep(1.0)  # what is in flight arrives
            code = stop_process(recorder, timeout=15.0)
            if code != 0:
                raise RuntimeError(f"the recorder exited with {code}")
    finally:
        if recorder is not None:
            stop_process(recorder, timeout=15.0)
        stop_process(router, timeout=15.0)
    files = sorted((work / "rec").glob("*.mcap"))
    recorded = sum(_recorded_telemetry(f) for f in files)
    return {"sent": sent, "recorded": recorded, "lost": sent - recorded}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queue-batches", type=int, nargs="+", default=[2, 16],
                    help="router transmit-queue sizes to compare, batches (Zenoh's default "
                         f"2; hexfault's {zconf.ROUTER_TX_DATA_BATCHES}); default: 2 16")
    ap.add_argument("--trials", type=int, default=20, help="trials per size (default 20)")
    ap.add_argument("--bursts", type=int, default=5, help="bursts per trial (default 5)")
    ap.add_argument("--burst", type=int, default=200,
                    help="samples per robot in a burst (default 200, as the recorder test)")
    ap.add_argument("--gap", type=float, default=0.3, help="pause between bursts, s")
    ap.add_argument("--busy", type=int, default=3,
                    help="busy-loop processes beside the router (default 3 on 2 cores)")
    ap.add_argument("--out", type=Path, default=RESULTS, help=f"results JSON (default {RESULTS})")
    args = ap.parse_args()
    if args.trials < 1 or args.bursts < 1 or args.burst < 1 or args.busy < 0:
        ap.error("--trials, --bursts and --burst must be >= 1, --busy >= 0")
    if any(not 1 <= b <= 16 for b in args.queue_batches):
        ap.error("--queue-batches values must be 1..16 (Zenoh's range)")
    started = time.monotonic()
    load_start = load_average()
    hogs = [subprocess.Popen([PYTHON, "-c", "while True: pass"]) for _ in range(args.busy)]
    results: dict[str, Any] = {}
    try:
        for batches in args.queue_batches:
            runs = []
            for k in range(args.trials):
                with tempfile.TemporaryDirectory(prefix="hexfault-burst-") as d:
                    runs.append(trial(batches, Path(d), args))
                print(f"queue {batches:2d} batches, trial {k + 1}/{args.trials}: "
                      f"{runs[-1]['lost']} of {runs[-1]['sent']} lost", flush=True)
            results[str(batches)] = {
                "trials": len(runs),
                "trials_with_loss": sum(1 for r in runs if r["lost"]),
                "samples_sent": sum(r["sent"] for r in runs),
                "samples_lost": sum(r["lost"] for r in runs),
                "lost_per_trial": [r["lost"] for r in runs],
            }
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    doc = {
        "benchmark": "bench_router_burst",
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": {**machine_info(), "loadavg_start": load_start, "loadavg_end": load_average()},
        "settings": {"bursts": args.bursts, "burst_per_robot": args.burst, "robots": len(ROBOTS),
                     "gap_s": args.gap, "busy_processes": args.busy, "router_nice": 19},
        "results": results,
        "total_s": round(time.monotonic() - started, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for batches, r in results.items():
        print(f"queue {batches} batches: {r['trials_with_loss']} of {r['trials']} trials lost "
              f"samples ({r['samples_lost']} of {r['samples_sent']})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
