"""``hexfault up``'s flags, as a new user meets them (real processes): a recording folder that
already holds a run is refused before anything starts, bad values are argparse errors, a part
that exits says why on the console, and ``--sample-interval`` reaches every featurizer so a
model trained on rows without ``t`` runs live."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest
from support import free_port

from hexfault.cli.up import build_parser, config_from_args
from hexfault.errors import ConfigError
from hexfault.method.dataset import Dataset, write_csv
from hexfault.method.synthetic import generate

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _up(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hexfault", "up", "--no-view", "--listen",
                           f"tcp/127.0.0.1:{free_port()}", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def no_t_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small bundle trained on the paper's ten columns only: its sample interval is
    unknown."""
    d = tmp_path_factory.mktemp("no_t")
    ds = generate(runs_per_class=2, duration_s=3.0, seed=5)
    csv = write_csv(d / "paper.csv", Dataset(labels=ds.labels, paper=ds.paper))
    out = d / "model"
    subprocess.run([sys.executable, "-m", "hexfault", "--log-level", "WARNING", "train",
                    "--data", str(csv), "--out", str(out), "--n-estimators", "8",
                    "--max-rounds", "1"], check=True, capture_output=True, timeout=300,
                   env=ENV)
    return out


def test_a_record_folder_holding_a_run_is_refused_before_anything_starts(
        tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "hexfault-20261217T000000Z-0001.mcap").write_bytes(b"")
    # No --model: the refusal must come before the default model is even looked for.
    proc = _up("--record", str(rec), "--duration", "5", timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "already holds 1 recording file(s)" in proc.stderr
    assert "Traceback" not in proc.stderr
    # An empty folder, or one holding only logs, is fine: that is checked by the run below.


@pytest.mark.parametrize("flag, value", [("--seed", "-5"), ("--speed", "-1"), ("--rate", "0"),
                                         ("--sample-interval", "0")])
def test_bad_values_are_refused_with_the_flag_named(flag: str, value: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    # In-process: the parser and config_from_args are what `hexfault up` runs first.
    parser = build_parser(argparse.ArgumentParser(prog="hexfault up"))
    try:
        config_from_args(parser.parse_args([flag, value]), parser)
    except SystemExit as exc:  # argparse's own error: exit 2, message on stderr
        assert exc.code == 2
        assert flag in capsys.readouterr().err
    except ConfigError as exc:  # the dispatcher prints it as "hexfault up: error:", exit 2
        assert flag in str(exc)
    else:
        raise AssertionError(f"{flag} {value} was accepted")


def test_sample_interval_reaches_the_featurizers_and_a_part_that_exits_says_why(
        no_t_model: Path, tmp_path: Path) -> None:
    refused = _up("--model", str(no_t_model), "--duration", "10")
    assert refused.returncode != 0
    assert "featurizer-r1 exited" in refused.stderr
    assert "--sample-interval S" in refused.stderr
    # With the interval the featurizer comes up (the simulators start only once it is alive);
    # then the simulator refuses a 0.2 ms telemetry period, and its reason, which used to stay
    # in its log, is on the console.
    proc = _up("--model", str(no_t_model), "--sample-interval", "0.1", "--rate", "5000",
               "--duration", "20", "--log-dir", str(tmp_path / "logs"))
    assert proc.returncode == 1, proc.stderr
    assert "featurizer-r1 exited" not in proc.stderr and "pipeline up: 1 robot(s)" in proc.stderr
    assert "sim-r1 exited" in proc.stderr
    assert "whole, even number of ms" in proc.stderr
