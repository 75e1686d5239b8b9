"""``hexfault benchmark``, ``train`` and ``predict`` end to end, as real subprocesses, on a small
generated dataset."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexfault.method.dataset import HEADER, load_csv, write_csv
from hexfault.method.evaluation import split
from hexfault.method.synthetic import generate


def _hexfault(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "hexfault", "--log-level", "WARNING", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"hexfault {args} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def runs_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "runs.csv"
    return write_csv(path, generate(runs_per_class=2, duration_s=3.0, seed=5))


def test_benchmark_all_protocols_writes_sane_report(runs_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    proc = _hexfault(
        "benchmark", "--data", str(runs_csv), "--protocol", "all", "--out", str(out),
        "--seeds", "0,1", "--n-estimators", "6", "--quiet",
    )
    for model in ("LR", "KNN", "DT", "SGRF", "PFRF", "TSRF"):
        assert model in proc.stdout
    res = json.loads((out / "results.json").read_text())
    assert set(res["protocols"]) == {"random", "temporal", "group"}
    assert res["data"]["sha256"] and res["data"]["n_rows"] == 19 * 2 * 60
    assert res["machine"]["cpu_count"] >= 1
    for proto, pr in res["protocols"].items():
        assert len(pr["runs"]) == 2 * 6
        for entry in pr["runs"]:
            for part in ("train", "test"):
                m = entry[part]
                for key in ("accuracy", "sensitivity", "specificity"):
                    assert 0.0 <= m[key] <= 1.0, (proto, entry["model"], part, key)
                assert np.asarray(m["confusion"]).sum() == entry[f"n_{part}"]
        s = pr["summary"]["SGRF"]["test"]["accuracy"]
        assert s["std"] is not None and s["mean"] > 1.5 / 19, (proto, s)
        tsrf = [e for e in pr["runs"] if e["model"] == "TSRF"]
        assert all(0.0 < e["tsrf"]["stage2_share_test"] < 0.5 for e in tsrf)
        for e in tsrf:
            for key in ("stage1_only_test_accuracy", "low_conf_stage1_accuracy",
                        "low_conf_stage2_accuracy"):
                assert 0.0 <= e["tsrf"][key] <= 1.0, key
    # Group protocol really holds runs out: no test run appears in training. The report has
    # no run ids, so recompute the split the benchmark used and tie it to the report's sizes.
    ds = load_csv(runs_csv)
    assert "runs held out" in res["protocols"]["group"]["split_note"]
    for seed in (0, 1):
        sp = split(ds, "group", seed)
        train_runs, test_runs = set(ds.run[sp.train].tolist()), set(ds.run[sp.test].tolist())
        assert test_runs and not train_runs & test_runs, (seed, train_runs & test_runs)
        assert train_runs | test_runs == set(ds.run.tolist())
        # Whole runs: every row of a test run is in the test split.
        assert np.isin(ds.run, list(test_runs)).sum() == sp.test.size
        # Every class still trains (each has 2 runs: one held out, one kept).
        assert set(ds.labels[sp.train].tolist()) == set(ds.labels.tolist())
        entries = [e for e in res["protocols"]["group"]["runs"] if e["seed"] == seed]
        assert entries and all(
            e["n_train"] == sp.train.size and e["n_test"] == sp.test.size for e in entries
        ), seed
    md = (out / "results.md").read_text()
    assert "Table 2" in md and "Table 3" in md and "side by side" in md
    for proto in ("random", "temporal", "group"):
        for name in (f"fig3_models_{proto}.png", f"fig4_per_joint_{proto}.png",
                     f"confusion_{proto}_TSRF.png", f"confusion_{proto}_LR.png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def _one_warning_naming(stderr: str, column: str) -> None:
    hits = [ln for ln in stderr.splitlines() if "does not use" in ln]
    assert len(hits) == 1, stderr
    assert "WARNING" in hits[0] and column in hits[0], hits[0]
    assert "ground-truth column fault_mode" in hits[0], hits[0]


def test_train_then_predict_adds_columns(runs_csv: Path, tmp_path: Path) -> None:
    model = tmp_path / "model"
    ds = load_csv(runs_csv)
    ds.extra["battery_v"] = np.full(len(ds), 12.0)  # not a feature of any set
    data = write_csv(tmp_path / "train.csv", ds)
    proc = _hexfault("train", "--data", str(data), "--out", str(model), "--n-estimators", "8",
                     "--alpha", "0.5", "--max-rounds", "1", "--log-level", "INFO")
    assert "theta" in proc.stdout
    _one_warning_naming(proc.stderr, "battery_v")
    # Progress of the fit on stderr at INFO (the default), phase by phase: a big fit takes
    # minutes.
    for phase in ("fitting stage 1", "stage-2 round 1 of at most 2", "fitted in",
                  "fitting the fault-state model"):
        assert phase in proc.stderr, proc.stderr
    manifest = json.loads((model / "manifest.json").read_text())
    params = manifest["extra"]["tsrf_params"]
    assert params["alpha"] == 0.5 and params["max_rounds"] == 1 and params["n_estimators"] == 8
    assert max(int(h["round"]) for h in manifest["metrics"]["history"]) <= 1
    other_ds = generate(runs_per_class=1, duration_s=2.0, seed=77)
    other_ds.extra["battery_v"] = np.full(len(other_ds), 11.5)
    other = write_csv(tmp_path / "other.csv", other_ds)
    pred_csv = tmp_path / "pred.csv"
    proc = _hexfault("predict", "--model", str(model), "--data", str(other), "--out",
                     str(pred_csv))
    _one_warning_naming(proc.stderr, "battery_v")
    with open(pred_csv, newline="") as f:
        rows = list(csv.reader(f))
    with open(other, newline="") as f:
        src = list(csv.reader(f))
    assert rows[0] == [*src[0], "predicted", "confidence", "stage"]
    assert len(rows) == len(src)
    assert [r[: len(src[0])] for r in rows[1:]] == src[1:]  # input rows echoed unchanged
    stages = {r[-1] for r in rows[1:]}
    assert stages <= {"1", "2"} and "1" in stages
    assert all(-1 <= int(r[-3]) <= 17 and 0.0 < float(r[-2]) <= 1.0 for r in rows[1:])
    # Without --out the same table goes to stdout.
    proc = _hexfault("predict", "--model", str(model), "--data", str(other))
    assert list(csv.reader(proc.stdout.splitlines())) == rows


def test_bad_input_gives_clear_error_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(HEADER) + "\n19,0,0,0,0,0,0,0,0,0\n")
    proc = _hexfault("benchmark", "--data", str(bad), "--out", str(tmp_path / "r"), check=False)
    assert proc.returncode == 2
    assert "error" in proc.stderr and "line 2" in proc.stderr
    proc = _hexfault("predict", "--model", str(tmp_path / "nope"), "--data", str(bad),
                     check=False)
    assert proc.returncode == 2 and "error" in proc.stderr
    # Too little data for TSRF (one class has only two rows) is an error message, not a crash.
    ds = generate(runs_per_class=1, duration_s=1.0, seed=0)
    rows = np.nonzero(ds.labels == 5)[0]
    rare = write_csv(tmp_path / "rare.csv", ds.subset(np.setdiff1d(np.arange(len(ds)), rows[2:])))
    proc = _hexfault("benchmark", "--data", str(rare), "--out", str(tmp_path / "r"),
                     "--models", "TSRF", "--n-estimators", "2", "--quiet", check=False)
    assert proc.returncode == 2 and "cannot be fitted" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_help_explains_commands() -> None:
    proc = _hexfault("benchmark", "--help")
    assert "usage: hexfault benchmark" in proc.stdout and "--protocol" in proc.stdout
    # The other three in one process (each start imports the whole package).
    script = (
        "import argparse\n"
        "from hexfault.cli import build_parser\n"
        "p = build_parser()\n"
        "sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))\n"
        "for c in ('train', 'predict', 'demo'):\n"
        "    print('=====', c)\n"
        "    print(sub.choices[c].format_help())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120
    ).stdout
    parts = dict(chunk.split("\n", 1) for chunk in out.split("===== ")[1:])
    assert set(parts) == {"train", "predict", "demo"}
    for cmd, text in [*parts.items(), ("benchmark", proc.stdout)]:
        assert f"usage: hexfault {cmd}" in text and len(text) > 300, cmd
        flat = " ".join(text.split())
        assert "default: None" not in flat and "None:" not in flat, (cmd, flat)
        assert "(default: stdout) (default" not in flat, cmd
    train = " ".join(parts["train"].split())
    for flag, default in (("--alpha", "1.0"), ("--max-rounds", "5"), ("--beta", "0.1"),
                          ("--n-estimators", "100")):
        assert flag in train and f"(default: {default})" in train, flag
    assert "SYNTHETIC" in parts["demo"]


def test_train_validates_on_whole_runs_by_default(runs_csv: Path, tmp_path: Path) -> None:
    # A data set with a run column calibrates theta on held-out runs unless told otherwise;
    # --row-validation restores the paper's row split, --group-validation insists on runs.
    for flags, expected in (((), "whole groups"), (("--group-validation",), "whole groups"),
                            (("--row-validation",), "stratified rows")):
        model = tmp_path / f"model{len(flags)}{expected[0]}"
        _hexfault("train", "--data", str(runs_csv), "--out", str(model), "--n-estimators", "3",
                  *flags)
        manifest = json.loads((model / "manifest.json").read_text())
        assert manifest["metrics"]["validation_split"] == expected, flags


def test_train_with_discriminant_directions_writes_a_version_3_bundle(runs_csv: Path,
                                                                       tmp_path: Path) -> None:
    model = tmp_path / "model"
    _hexfault("train", "--data", str(runs_csv), "--out", str(model), "--n-estimators", "8",
              "--max-rounds", "1", "--lda-components", "3")
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["version"] == 3 and manifest["projection"]["components"] == 3
    assert manifest["extra"]["tsrf_params"]["lda_components"] == 3
    assert manifest["stage1"]["n_features"] == 9 + 3
    proc = _hexfault("predict", "--model", str(model), "--data", str(runs_csv))
    rows = list(csv.reader(proc.stdout.splitlines()))
    assert rows[0][-3:] == ["predicted", "confidence", "stage"] and len(rows) > 10
    # More directions than the nine features allow: a clear refusal, exit 2, no bundle.
    bad = _hexfault("train", "--data", str(runs_csv), "--out", str(tmp_path / "m2"),
                    "--n-estimators", "4", "--lda-components", "12", check=False)
    assert bad.returncode == 2 and "lda_components must be at most" in bad.stderr, bad.stderr
    assert not (tmp_path / "m2").exists()
    neg = _hexfault("train", "--data", str(runs_csv), "--out", str(tmp_path / "m3"),
                    "--lda-components", "-1", check=False)
    assert neg.returncode == 2 and "--lda-components" in neg.stderr
