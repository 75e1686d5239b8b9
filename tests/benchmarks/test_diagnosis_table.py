"""The README's fault-state tables are printed by ``benchmarks/diagnosis_table.py``; its
interval arithmetic is checked against textbook values, and every mode runs on the committed
results files."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "diagnosis_table.py"
RESULTS = ROOT / "benchmarks" / "results"


def _module():
    spec = importlib.util.spec_from_file_location("diagnosis_table", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def test_wilson_and_poisson_intervals_match_textbook_values() -> None:
    t = _module()
    # 0 of n: the Wilson upper bound is z^2 / (n + z^2).
    assert t.wilson(0, 108) == pytest.approx((0.0, 1.96**2 / (108 + 1.96**2)))
    lo, hi = t.wilson(108, 108)
    assert hi == 1.0 and lo == pytest.approx(108 / (108 + 1.96**2))
    # 8 of 10 (Newcombe 1998, Table I style check): 0.490-0.943.
    assert t.wilson(8, 10) == pytest.approx((0.4902, 0.9433), abs=5e-4)
    # Garwood: 0 -> (0, 3.689), 2 -> (0.242, 7.225).
    assert t.poisson(0) == pytest.approx((0.0, 3.689), abs=1e-3)
    assert t.poisson(2) == pytest.approx((0.2422, 7.2247), abs=1e-3)


@pytest.mark.parametrize("extra", [[], ["--intervals"],
                                   ["--compare", str(RESULTS / "diagnosis_epyc.json")]])
def test_every_mode_prints_a_table_from_the_committed_results(extra: list[str]) -> None:
    out = subprocess.run([sys.executable, str(SCRIPT), str(RESULTS / "diagnosis.json"), *extra],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    assert out.startswith("| model |") or out.startswith("Figures as")
    assert "TSRF, 10 runs/class" in out


def test_bad_arguments_are_refused_with_usage() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "a.json", "--nonsense"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "usage:" in r.stderr


def test_row_names_of_every_kind_of_key() -> None:
    doc = {"results": {k: {} for k in ("10", "4+lda18", "10+30h+aug8", "4+mirror",
                                       "10+mirror+lda18", "10+30h", "4+30h+aug8+mirror+lda18")}}
    assert [n for n, _ in _module().rows(doc)] == [
        "TSRF, 10 runs/class", "TSRF + 18 discriminant directions, 4 runs/class",
        "TSRF, 10 runs/class + 30 more healthy runs, transplant onto 8",
        "TSRF + mirror, 4 runs/class",
        "TSRF + 18 discriminant directions + mirror, 10 runs/class",
        "TSRF, 10 runs/class + 30 more healthy runs",
        "TSRF + 18 discriminant directions + mirror, 4 runs/class + 30 more healthy runs, "
        "transplant onto 8"]


def test_a_results_file_without_a_cost_entry_prints() -> None:
    """``--mirrored-transplant-only`` runs measure no plain TSRF row, so no tracker cost."""
    out = subprocess.run([sys.executable, str(SCRIPT),
                          str(RESULTS / "diagnosis_mirror_aug.json")],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    assert "transplant onto 8" in out and "cost per decision" not in out


def test_walk_bootstrap_resamples_whole_walks() -> None:
    t = _module()
    # Every walk equally good: every resample has the same accuracy.
    assert t.walk_bootstrap([[90, 100]] * 20) == pytest.approx((0.9, 0.9))
    # 19 walks all right and one all wrong (5 % of the decisions): decisions within a walk are
    # not independent, so the interval is far wider than a binomial one over 2,000 decisions
    # (about 94.0-96.0 %), and it holds the point estimate.
    counts = [[100, 100]] * 19 + [[0, 100]]
    lo, hi = t.walk_bootstrap(counts)
    assert lo < 0.95 < hi
    assert hi - lo > 2 * (t.wilson(1900, 2000)[1] - t.wilson(1900, 2000)[0])
    assert hi == 1.0  # a resample without the bad walk
    # Seeded: the same counts give the same interval; empty counts give the trivial interval.
    assert t.walk_bootstrap(counts) == (lo, hi)
    assert t.walk_bootstrap([]) == (0.0, 1.0)


def test_intervals_print_a_per_decision_interval_when_the_file_has_walk_counts(
        tmp_path: Path) -> None:
    import json

    doc = json.loads((RESULTS / "diagnosis_mirror_aug.json").read_text())
    r = next(iter(doc["results"].values()))
    r["per_decision"]["fault_walk_decisions"] = [[95, 100]] * 5 + [[100, 100]] * 5
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc))
    out = subprocess.run([sys.executable, str(SCRIPT), str(path), "--intervals"],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    lo, hi = _module().walk_bootstrap(r["per_decision"]["fault_walk_decisions"])
    assert f"({100 * lo:.1f}-{100 * hi:.1f} %)" in out
