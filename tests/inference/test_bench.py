"""``hexfault bench inference`` end to end on a tiny model (the real numbers come from the
benchmark script, not from tests)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from hexfault import cli
from hexfault.cli import bench

REQUIRED = (
    "stage1_single_median_us",
    "stage1_single_p99_us",
    "sklearn_single_median_us",
    "batch10k_us_per_row",
    "sklearn_batch10k_us_per_row",
    "bundle_bytes",
    "sklearn_pickle_bytes",
    "speedup_single",
    "stage1_process_rss_kB",
)


def _parser() -> argparse.ArgumentParser:
    # Only this module's subcommands: the test must not depend on other engineers' modules.
    p = argparse.ArgumentParser(prog="hexfault")
    bench.register(p.add_subparsers(dest="command"))
    return p


def test_registered_in_the_dispatcher() -> None:
    assert cli.COMMANDS["bench"] == "hexfault.cli.bench"


def test_bench_inference_json_end_to_end(tmp_path: Path, capsys) -> None:
    out = tmp_path / "r" / "inference.json"
    args = _parser().parse_args(
        ["bench", "inference", "--trees", "3", "--rows", "1500", "--single-calls", "100",
         "--sklearn-calls", "10", "--batch-rows", "200", "--json", "--out", str(out)]
    )
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed == written
    for key in REQUIRED:
        assert key in printed, key
    assert printed["machine"]["cores"] >= 1 and printed["machine"]["numpy"]
    assert printed["date_utc"].startswith("20")
    assert printed["config"]["trees"] == 3
    e = printed["exactness"]
    assert e["stage1_max_abs_diff"] <= 1e-12 and e["gated_pred_agree"] == 1.0
    assert printed["bundle_bytes"] < printed["sklearn_pickle_bytes"]
    rss = printed["rss"]
    assert rss["stage1_loop_process"]["VmRSS_kB"] > 0
    assert rss["stage1_loop_process"]["calls_while_sampled"] > 0  # it really evaluated
    assert rss["stage1_loop_process_numpy_fallback"]["calls_while_sampled"] > 0


def test_help_and_bad_flags(capsys) -> None:
    p = _parser()
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["bench", "inference", "--help"])
    assert exc.value.code == 0
    assert "stage-1" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["bench", "inference", "--trees", "0"])
    assert exc.value.code == 2
