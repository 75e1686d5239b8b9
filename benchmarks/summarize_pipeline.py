"""One Markdown table of ``bench_pipeline.py`` result files (latency in ms, no loss, load).

Usage: ``python benchmarks/summarize_pipeline.py benchmarks/results/pipeline*.json``. Files
of ``--compute`` runs are skipped. The targets are the pipeline's latency and loss
requirements: median < 1 ms and p99 < 5 ms for all decisions, median < 2 ms through stage 2,
received = decided.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _layout(cfg: dict) -> str:
    shared = "ONE featurizer" in str(cfg.get("processes", ""))
    parts = ["shared" if shared else "per robot"]
    if cfg.get("low_latency"):
        parts.append("low-latency")
    if cfg.get("pin_hot_path_cpu") is not None:
        parts.append(f"hot path on CPU {cfg['pin_hot_path_cpu']}")
    return ", ".join(parts)


def _ms(s: dict) -> str:
    return f"{s['median_ms']:.2f} / {s['p90_ms']:.2f} / {s['p99_ms']:.2f}"


def row(path: Path) -> str | None:
    """The table row of one result file (None for files of another benchmark)."""
    d = json.loads(path.read_text())
    if d.get("benchmark") != "pipeline":
        return None
    cfg, lat, m = d["config"], d["latency"], d["machine"]
    met = (lat["all"]["median_ms"] < 1.0, lat["all"]["p99_ms"] < 5.0,
           lat["through_stage2"]["median_ms"] < 2.0, bool(d["no_loss"]))
    marks = " ".join("yes" if x else "no" for x in met)
    n = lat["all"]["n"]
    load = m.get("loadavg_at_start", [float("nan")])[0]
    return (f"| `{path.name}` | {_layout(cfg)} | {cfg['features_rate_hz']:g} | "
            f"{cfg['duration_s']:g} | {_ms(lat['all'])} | {_ms(lat['stage1_answered'])} | "
            f"{_ms(lat['through_stage2'])} | {d['zenoh_round_trip_via_router']['median_ms']:.2f}"
            f" | {n} | {marks} | {load:.2f} | {d['date_utc'][11:16]} |")


def main(argv: list[str]) -> int:
    """Print the table of the files named in ``argv``."""
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    print("| file | layout | decisions/s per robot | s | all: median / p90 / p99 | "
          "stage 1 answered | through stage 2 | router RTT median | decisions | "
          "targets met (median<1, p99<5, stage 2<2, no loss) | load at start | UTC |")
    print("|" + "---|" * 12)
    for name in argv:
        r = row(Path(name))
        if r is not None:
            print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
