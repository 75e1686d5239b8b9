#!/usr/bin/env bash
# The pipeline latency matrix quoted in docs/pipeline.md and the README (about 40 minutes).
# Run on an otherwise idle machine: every figure depends on what else the CPUs are doing.
# Usage: benchmarks/pipeline_matrix.sh [--quick]   (--quick: 20 s runs, no 10-minute run)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
R=benchmarks/results
D=60
FULL=1
if [[ "${1:-}" == "--quick" ]]; then D=20; FULL=0; fi
run() { local out=$1; shift; echo "== $out: $*" >&2; "$PY" benchmarks/bench_pipeline.py --duration "$D" "$@" --out "$R/$out.json" > /dev/null; }
run pipeline                                    # per robot, Zenoh clients, 10 Hz decisions
run pipeline_shared --shared
run pipeline_shared_lowlat --shared --low-latency
for k in 1 2 3; do
  run "pipeline_shared_lowlat_f50_$k" --shared --low-latency --features-rate 50
done
run pipeline_shared_lowlat_f50_pin --shared --low-latency --features-rate 50 --pin-hot-path 1
run pipeline_lowlat_f50 --low-latency --features-rate 50
# One robot alone: what a robot's own featurizer and stage 1 see (mostly idle processes).
run pipeline_1robot --robots 1
run pipeline_1robot_lowlat_f10 --robots 1 --low-latency
run pipeline_1robot_lowlat_f50 --robots 1 --low-latency --features-rate 50
if [[ $FULL == 1 ]]; then
  echo "== pipeline_full: 10 minutes" >&2
  "$PY" benchmarks/bench_pipeline.py --full --out "$R/pipeline_full.json" > /dev/null
  echo "== pipeline_full_lowlat_f50: 10 minutes" >&2
  "$PY" benchmarks/bench_pipeline.py --full --shared --low-latency --features-rate 50 \
    --out "$R/pipeline_full_lowlat_f50.json" > /dev/null
fi
"$PY" benchmarks/summarize_pipeline.py "$R"/pipeline*.json > "$R/pipeline_matrix.md"
cat "$R/pipeline_matrix.md"
