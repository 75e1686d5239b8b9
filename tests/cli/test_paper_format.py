"""A CSV with exactly the paper's ten columns (no run, no t, like the published log): train,
predict and benchmark need no extra flag; ``--reorder`` recovers shuffled rows; the live
featurizer refuses the resulting model unless given ``--sample-interval`` (real processes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import stop_process

from hexfault.cli import main as cli_main
from hexfault.errors import DataFormatError
from hexfault.method.dataset import HEADER, Dataset, load_csv, write_csv
from hexfault.method.synthetic import generate
from hexfault.runtime import keys

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _hexfault(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", "hexfault", "--log-level", "WARNING", *args],
                          capture_output=True, text=True, timeout=300, env=ENV)
    if check and proc.returncode != 0:
        raise AssertionError(f"hexfault {args} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def paper_csvs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    """(ordered, shuffled) CSVs with only the paper's columns, and the number of runs."""
    ds = generate(runs_per_class=2, duration_s=3.0, seed=5)
    bare = Dataset(labels=ds.labels, paper=ds.paper)
    d = tmp_path_factory.mktemp("paper")
    ordered = write_csv(d / "paper.csv", bare)
    perm = np.random.default_rng(4).permutation(len(bare))
    shuffled = write_csv(d / "shuffled.csv", bare.subset(perm))
    assert ordered.read_text().splitlines()[0] == ",".join(HEADER)
    return ordered, shuffled, int(np.unique(ds.run).size)


@pytest.fixture(scope="module")
def model(paper_csvs: tuple[Path, Path, int], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("m") / "model"
    proc = _hexfault("train", "--data", str(paper_csvs[0]), "--out", str(out),
                     "--n-estimators", "8", "--max-rounds", "1")
    assert "trained TSRF" in proc.stdout
    assert "sample interval is unknown" in proc.stderr and "--sample-interval" in proc.stderr
    return out


def test_train_predict_benchmark_without_t_need_no_flag(paper_csvs, model: Path,
                                                        tmp_path: Path) -> None:
    ordered, _, _ = paper_csvs
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["version"] == 2 and manifest["sample_interval_s"] is None
    pred = tmp_path / "pred.csv"
    _hexfault("predict", "--model", str(model), "--data", str(ordered), "--out", str(pred))
    assert pred.read_text().splitlines()[0].endswith("predicted,confidence,stage")
    report = tmp_path / "r"
    _hexfault("benchmark", "--data", str(ordered), "--out", str(report), "--models", "LR,TSRF",
              "--n-estimators", "8", "--quiet")
    res = json.loads((report / "results.json").read_text())
    assert res["data"]["n_rows"] == len(ordered.read_text().splitlines()) - 1


def test_predict_classifies_rows_without_a_label_column(paper_csvs, model: Path,
                                                        tmp_path: Path) -> None:
    """A robot's own log has no Label: predict classifies it; train still needs labels."""
    ordered, _, _ = paper_csvs
    lines = ordered.read_text().splitlines()
    bare = tmp_path / "unlabelled.csv"
    bare.write_text("\n".join(line.split(",", 1)[1] for line in lines) + "\n")
    pred = tmp_path / "pred.csv"
    proc = _hexfault("predict", "--model", str(model), "--data", str(bare), "--out", str(pred))
    assert "no Label column" in proc.stderr
    out = pred.read_text().splitlines()
    assert out[0] == lines[0].split(",", 1)[1] + ",predicted,confidence,stage"
    assert len(out) == len(lines)
    # The same rows with their labels get the same predictions (the dispatcher in-process:
    # the process itself was shown above).
    pred2 = tmp_path / "pred2.csv"
    assert cli_main(["predict", "--model", str(model), "--data", str(ordered), "--out",
                     str(pred2)]) == 0
    assert [r.rsplit(",", 3)[1:] for r in out[1:]] == [
        r.rsplit(",", 3)[1:] for r in pred2.read_text().splitlines()[1:]]
    with pytest.raises(DataFormatError, match="header must start with Label"):
        load_csv(bare)  # what train and benchmark read


def test_reorder_recovers_runs_for_temporal_and_group(paper_csvs, tmp_path: Path) -> None:
    _, shuffled, n_runs = paper_csvs
    # Shuffled and without t, the temporal protocol is refused with a pointer to --reorder.
    proc = _hexfault("benchmark", "--data", str(shuffled), "--out", str(tmp_path / "x"),
                     "--protocol", "temporal", "--models", "LR", "--quiet", check=False)
    assert proc.returncode == 2 and "--reorder" in proc.stderr
    report = tmp_path / "r"
    proc = _hexfault("benchmark", "--data", str(shuffled), "--reorder", "--out", str(report),
                     "--protocol", "temporal,group", "--models", "LR,DT", "--quiet")
    n = len(shuffled.read_text().splitlines()) - 1
    assert f"reorder: {n} of {n} rows chained into {n_runs} chains" in proc.stderr
    res = json.loads((report / "results.json").read_text())
    rep = res["data"]["reorder"]
    assert rep["n_chains"] == n_runs and rep["chains_are_runs"] and res["data"]["in_time_order"]
    assert res["data"]["n_runs"] == n_runs
    assert "held out" in res["protocols"]["group"]["split_note"]
    proc = _hexfault("train", "--data", str(shuffled), "--sort", "--reorder", "--out",
                     str(tmp_path / "m"), check=False)
    assert proc.returncode == 2 and "not allowed with" in proc.stderr


def _featurizer(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "hexfault", "--log-level", "INFO",
                             "featurizer", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)


def test_live_featurizer_refuses_model_of_unknown_interval(model: Path, router,
                                                           zsession) -> None:
    ep = router.endpoint
    refused = _featurizer("--model", str(model), "--robot", "r1", "--connect", ep)
    _, err = refused.communicate(timeout=60)
    assert refused.returncode == 2, err
    assert "records its sample interval as unknown" in err and "--sample-interval S" in err
    # Given the interval, the same model is accepted and the service runs.
    proc = _featurizer("--model", str(model), "--robot", "r1", "--connect", ep,
                       "--sample-interval", "0.05")
    try:
        session = zsession(ep)
        deadline = time.monotonic() + 30
        token = keys.alive("featurizer", "r1")
        while time.monotonic() < deadline and proc.poll() is None:
            alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.ALL_ALIVE,
                                                                          timeout=1)
                     if r.ok is not None}
            if token in alive:
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert token in alive
    finally:
        code = stop_process(proc)
        err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err
    assert "interval 0.050 s" in err
