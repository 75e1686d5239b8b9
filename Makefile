# hexfault: the two set-up commands are `make demo` and `make test`.
# Each creates its own virtual environment (.venv) from nothing if it is missing.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Where `make bench` keeps bench_diagnosis's bundles for bench_diagnosis_profiles.
DIAG_KEEP ?= /tmp/hexfault-bench-diagnosis
# pytest worker processes (pytest-xdist). Most tests wait on real time (live pipelines, timeouts),
# so two workers on 2 cores take the suite from about 11 to 5-9 minutes (fresh-clone .ci/run:
# 315-551 s of pytest); 0 runs it serially.
# --dist loadgroup: the `slow` end-to-end tests share one worker (tests/conftest.py).
PYTEST_WORKERS ?= 2

.PHONY: demo demo-method test lint bench clean venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade --quiet pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The main job: the live pipeline (router, 2 simulated robots, featurizer + stage 1 per robot,
# a stage-2 worker, the MCAP recorder) for 60 s, then the recording scored against ground truth.
demo: $(STAMP)
	rm -rf out/demo
	$(BIN)/hexfault up --robots 2 --fault 3@10s --duration 60 --record out/demo
	$(BIN)/hexfault eval out/demo --json out/demo/eval.json

# The method alone on built-in synthetic data: benchmark tables/figures, a bundle, predictions.
demo-method: $(STAMP)
	$(BIN)/hexfault demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check .

# Every benchmark quoted in the README; each writes benchmarks/results/<name>.json.
# The runs of 2026-12-16/17 that compare against P1 alone trained the default model on its
# recipe of then (12 runs per class, no discriminant directions) and had no TSRF rows with
# discriminant directions; OLD_DEFAULT reproduces them.
# diagnosis_epyc.json is kept as measured on the AMD EPYC VM (README section 7, two machines):
# no line here makes it, as this machine cannot.
OLD_DEFAULT := --default-runs-per-class 12 --default-healthy-runs 36 --default-lda-components 0 --lda-components 0
bench: $(STAMP)
	$(BIN)/python benchmarks/tune_default_recipe.py --variants 12x30s,16x30s,12x30s+transplant4,20x20s
	$(BIN)/python benchmarks/tune_default_recipe.py --variants 16x30s+lda18 --keep $(DIAG_KEEP)-recipe --out benchmarks/results/default_recipe_lda.json
	$(BIN)/python benchmarks/tune_default_recipe.py --variants 20x30s+lda18,24x30s+lda18 --out benchmarks/results/default_recipe_20.json
	$(BIN)/python benchmarks/tune_default_recipe.py --variants 12x30s+lda18+mirror,16x30s+lda18+mirror,20x30s+lda18+mirror --out benchmarks/results/default_recipe_mirror.json
	$(BIN)/python benchmarks/bench_inference.py
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_method.py
	$(BIN)/python benchmarks/bench_hops.py
	PYTHON=$(BIN)/python benchmarks/pipeline_matrix.sh
	$(BIN)/python benchmarks/bench_extended.py
	$(BIN)/python benchmarks/bench_faults.py
	$(BIN)/python benchmarks/bench_foxglove.py
	$(BIN)/python benchmarks/bench_diagnosis.py --keep $(DIAG_KEEP)
	$(BIN)/python benchmarks/bench_diagnosis_profiles.py $(DIAG_KEEP)/default-model $(DIAG_KEEP)/tsrf-10 --profile hold-0.5=declare_hold_s:0.5 --profile hold-1.0=declare_hold_s:1.0 --out benchmarks/results/diagnosis_hold.json
	$(BIN)/python benchmarks/bench_diagnosis_profiles.py $(DIAG_KEEP)/default-model $(DIAG_KEEP)/tsrf-10 $(DIAG_KEEP)/tsrf-4 --profile unsteady-0.5=unsteady_hold_s:0.5 --profile unsteady-1.0=unsteady_hold_s:1.0 --out benchmarks/results/diagnosis_unsteady_hold.json
	$(BIN)/python benchmarks/bench_false_alarms.py --bundle default-model=$(DIAG_KEEP)/default-model --bundle default-model-16=$(DIAG_KEEP)-recipe/16x30s+lda18 $(foreach m,tsrf-10 tsrf-10+lda18 tsrf-4 tsrf-4+lda18,--bundle $(m)=$(DIAG_KEEP)/$(m))
	$(BIN)/python benchmarks/bench_false_alarms.py --bundle default-model=$(DIAG_KEEP)/default-model --bundle tsrf-10=$(DIAG_KEEP)/tsrf-10 --diagnosis unsteady_hold_s=0.5 --out benchmarks/results/false_alarms_unsteady_hold.json
	$(BIN)/python benchmarks/bench_diagnosis.py --fault-runs 22 --unseen-runs 12 --models TSRF --extra-healthy 0 --augment 0 --out benchmarks/results/diagnosis_big.json
	$(BIN)/python benchmarks/bench_diagnosis.py --models TSRF --extra-healthy 0 --augment 0 --no-default-model --mirror --lda-components 18 --keep $(DIAG_KEEP)-mirror --out benchmarks/results/diagnosis_mirror.json
	$(BIN)/python benchmarks/bench_diagnosis_profiles.py $(DIAG_KEEP)-mirror/tsrf-10+mirror+lda18 $(DIAG_KEEP)-mirror/tsrf-4+mirror+lda18 --profile unsteady-0.5=unsteady_hold_s:0.5 --profile unsteady-1.0=unsteady_hold_s:1.0 --out benchmarks/results/diagnosis_mirror_unsteady_hold.json
	$(BIN)/python benchmarks/bench_diagnosis.py --runs-per-class 10 4 --fault-runs 22 --unseen-runs 12 --models TSRF --extra-healthy 0 --augment 0 --no-default-model --mirror --lda-components 18 --out benchmarks/results/diagnosis_big_mirror.json
	$(BIN)/python benchmarks/bench_false_alarms.py --walks 120 --minutes 10 --terrain rough --seed 9004 --bundle default-model=$(DIAG_KEEP)/default-model $(foreach m,tsrf-10 tsrf-10+lda18,--bundle $(m)=$(DIAG_KEEP)/$(m)) --bundle tsrf-10+mirror+lda18=$(DIAG_KEEP)-mirror/tsrf-10+mirror+lda18 --out benchmarks/results/false_alarms_rough.json
	$(BIN)/python benchmarks/bench_false_alarms.py --walks 120 --minutes 10 --terrain rough --seed 9004 --bundle default-model=$(DIAG_KEEP)/default-model --bundle tsrf-10+mirror+lda18=$(DIAG_KEEP)-mirror/tsrf-10+mirror+lda18 --profile unsteady-hold-0.5=unsteady_hold_s:0.5 --profile unsteady-hold-1=unsteady_hold_s:1.0 --profile declare-hold-0.5=declare_hold_s:0.5 --out benchmarks/results/false_alarms_rough_holds.json
	$(BIN)/python benchmarks/bench_diagnosis.py --runs-per-class 4 --models TSRF --no-default-model --mirror --lda-components 18 --mirrored-transplant-only --out benchmarks/results/diagnosis_mirror_aug.json
	$(BIN)/python benchmarks/bench_diagnosis.py --linear-evidence 0 --keep $(DIAG_KEEP)-p1 $(OLD_DEFAULT) --out benchmarks/results/diagnosis_p1.json
	$(BIN)/python benchmarks/bench_diagnosis_profiles.py $(DIAG_KEEP)-p1/tsrf-10+30h+aug8 $(DIAG_KEEP)-p1/tsrf-4+30h+aug8 --profile cautious=evidence_weight:1.0
	$(BIN)/python benchmarks/bench_diagnosis_profiles.py $(DIAG_KEEP)-p1/tsrf-10 $(DIAG_KEEP)-p1/tsrf-4 $(DIAG_KEEP)-p1/default-model --profile weight-2.0=evidence_weight:2.0 --profile weight-2.25=evidence_weight:2.25 --out benchmarks/results/diagnosis_weight.json
	$(BIN)/python benchmarks/bench_diagnosis.py --linear-evidence 0.3 --linear-gate off $(OLD_DEFAULT) --out benchmarks/results/diagnosis_linear.json
	$(BIN)/python benchmarks/bench_diagnosis.py --linear-evidence 0 --change-weight 4 --models TSRF $(OLD_DEFAULT) --out benchmarks/results/diagnosis_change.json
	$(BIN)/python benchmarks/bench_diagnosis.py --linear-evidence 0 --models TSRF --runs-per-class 10 --extra-healthy 0 --augment 0 --no-default-model --lda-components 0 --add-mode weak --add-runs 10 --out benchmarks/results/diagnosis_weak.json
	$(BIN)/python benchmarks/bench_change_detector.py
	$(BIN)/python benchmarks/bench_change_detector.py --runs-per-class 4 --min-healthy-runs 2 --weights 0,4 --quantiles bundle --out benchmarks/results/change_detector_4.json
	$(BIN)/python benchmarks/bench_stage2_evidence.py
	$(BIN)/python benchmarks/bench_default_live.py
	$(BIN)/python benchmarks/bench_default_live.py --joints --healthy-terrain rough --healthy-minutes 30 --out benchmarks/results/default_live_rough.json
	$(BIN)/python benchmarks/bench_default_live.py --fault-terrain rough --healthy-minutes 0 --out benchmarks/results/default_live_rough_faults.json
	$(BIN)/python benchmarks/bench_isolation.py --load-kbps 500 --blob-kib 200 --label lab-stall-hexfault-all
	$(BIN)/python benchmarks/bench_isolation.py --stall-recorder --load-kbps 500 --burst-rounds 0 --label lab-stall-recorder
	$(BIN)/python benchmarks/bench_isolation.py --secure --stall-key 'hexfault/*/fault' --burst-rounds 0 --label secure-stall-viewer
	for kib in 200 1024; do $(BIN)/python benchmarks/bench_isolation.py --router-only --blob-kib $$kib --label router-memory-$${kib}KiB-blobs || exit 1; done
	$(BIN)/python benchmarks/bench_isolation.py --router-only --blob-kib 10240 --burst-mb 20 --label router-memory-10240KiB-blobs
	$(BIN)/python benchmarks/bench_reorder.py
	$(BIN)/python benchmarks/bench_router_burst.py

clean:
	rm -rf $(VENV) build *.egg-info
