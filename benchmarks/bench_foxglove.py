"""Cost of the Foxglove views: building one scene, and the recorder's write rate with the
views on and off.

Writes ``benchmarks/results/foxglove.json``. Run: ``.venv/bin/python benchmarks/bench_foxglove.py``.

1. ``scene_us``: one ``foxglove.SceneUpdate`` of one robot (body, 18 segments, a highlighted
   joint, caption) built and encoded by :class:`hexfault.runtime.foxglove_view.FoxgloveView`
   (scene period 0: every call draws), median and p99 of ``--scenes`` calls, µs; its size in
   bytes.
2. ``writer``: :class:`hexfault.recorder.writer.RecordingWriter` fed a simulated stream of
   ``--robots`` robots (telemetry 50 Hz, decisions 10 Hz per robot, log times spaced as in a
   live run, so the views draw 5 scenes per second per robot) into a temporary folder, zstd,
   with and without the views: messages per second of wall time (single thread) and the file
   size. The live rate is 60 messages/s per robot, so this says how much headroom is left.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import tempfile
import time
from pathlib import Path

from hexfault.provenance import machine_info
from hexfault.runtime import foxglove_view, keys, messages


def _telemetry(robot: str, k: int) -> messages.Telemetry:
    return messages.Telemetry(robot=robot, t=k * 0.02, seq=k, x=0.01 * k, y=0.0, z=-0.12,
                              vx=0.5, vy=0.0, vz=0.0, roll=0.01, pitch=0.02, yaw=0.1,
                              rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0, gait_phase=0.5,
                              t_ingest_ns=k)


def _decision(robot: str, k: int) -> messages.Decision:
    return messages.decision_for(3 if k % 20 else -1, robot=robot, t=k * 0.1, seq=k,
                                 confidence=0.9, stage=1, theta=0.6, model="m", t_ingest_ns=k)


def bench_scene(n: int) -> dict[str, float]:
    view = foxglove_view.FoxgloveView(scene_period_s=0.0)
    view.feed("hexfault/r1/fault", _decision("r1", 1), 0)
    tel = _telemetry("r1", 1)
    times = []
    size = 0
    for i in range(n):
        t0 = time.perf_counter()
        (d,) = view.feed("hexfault/r1/telemetry", tel, i + 1)
        times.append((time.perf_counter() - t0) * 1e6)
        size = len(d.data)
    times.sort()
    return {"median": statistics.median(times), "p99": times[int(0.99 * (n - 1))],
            "bytes": size}


def bench_writer(robots: int, seconds: float, views: bool) -> dict[str, float]:
    from hexfault.recorder.writer import RecordingWriter

    samples = []
    n = int(seconds * 50)
    for k in range(n):
        t_ns = 1_000_000_000 + k * 20_000_000
        for r in range(robots):
            robot = f"r{r + 1}"
            tel = _telemetry(robot, k)
            samples.append((keys.telemetry(robot), str(tel.encoding()), tel.to_bytes(), t_ns))
            if k % 5 == 0:
                d = _decision(robot, k // 5)
                samples.append((keys.fault(robot), str(d.encoding()), d.to_bytes(), t_ns))
    with tempfile.TemporaryDirectory() as tmp:
        w = RecordingWriter(tmp, foxglove=views)
        t0 = time.perf_counter()
        for s in samples:
            w.write(*s)
        w.close()
        wall = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in Path(tmp).glob("*.mcap"))
    return {"messages": len(samples), "foxglove_messages": w.stats.foxglove_messages,
            "messages_per_s": len(samples) / wall, "file_bytes": size,
            "bytes_per_recorded_s": size / seconds}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2000)
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated stream length, s")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "foxglove.json"))
    args = ap.parse_args()
    result = {
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(("foxglove-sdk", "mcap")),
        "scene_us": bench_scene(args.scenes),
        "writer": {
            "robots": args.robots, "seconds": args.seconds,
            "views_on": bench_writer(args.robots, args.seconds, True),
            "views_off": bench_writer(args.robots, args.seconds, False),
        },
    }
    print(json.dumps({k: result[k] for k in ("scene_us", "writer")}, indent=2))
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
