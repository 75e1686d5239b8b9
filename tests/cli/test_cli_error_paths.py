"""What a new user sees when a path, a seed or a data cell is wrong: one line
``hexfault <command>: error: ...`` naming the flag, file or line, a non-zero exit code, never
a traceback; outputs checked before the long work. Real ``hexfault`` processes on one tiny
simulated data set (19 runs of 10 s)."""

from __future__ import annotations

import contextlib
import csv
import io
import subprocess
import sys
from pathlib import Path

import pytest

from hexfault.cli import build_parser
from hexfault.cli import main as cli_main
from hexfault.errors import BundleError, ConfigError, DataFormatError
from hexfault.inference.bundle import load_bundle
from hexfault.method.dataset import (
    HEADER,
    check_output_file,
    feature_matrix,
    load_csv,
    write_csv,
)

ON_LINUX_PROC = Path("/proc/self").is_dir()
"""``/proc/x/...`` is a folder nobody can create (the walkthrough's path); elsewhere skip."""


def _hexfault(*args: str, log_level: str | None = "WARNING") -> subprocess.CompletedProcess[str]:
    """Run ``hexfault args`` as its own process (``log_level`` None: the default, INFO)."""
    level = [] if log_level is None else ["--log-level", log_level]
    return subprocess.run([sys.executable, "-m", "hexfault", *level, *args],
                          capture_output=True, text=True, timeout=120)


def _dispatch(*args: str) -> subprocess.CompletedProcess[str]:
    """``hexfault args`` through the same dispatcher in this process (no interpreter start-up
    per call): its exit code and what it printed. Log lines are not in ``stderr`` here (pytest
    holds the logging handlers), so checks on logs use :func:`_hexfault`."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli_main(list(args))
        except SystemExit as exc:  # argparse's errors
            code = exc.code if isinstance(exc.code, int) else 2
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _clean_error(proc: subprocess.CompletedProcess[str], command: str, code: int,
                 *words: str) -> str:
    """Assert exit ``code``, a ``hexfault <command>: error:`` line with ``words`` and no
    traceback; return that line."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith(f"hexfault {command}: error:")]
    assert len(lines) == 1, proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated CSV (paper columns, run, t, ground truth and the extended columns)."""
    out = tmp_path_factory.mktemp("sim") / "sim.csv"
    proc = _hexfault("simulate", "--out", str(out), "--preset", "paper", "--runs-per-class",
                     "1", "--duration", "10", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def bundle(sim_csv: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A model bundle trained on ``sim_csv`` at the default log level, and that run's stderr."""
    out = tmp_path_factory.mktemp("model") / "model"
    proc = _hexfault("train", "--data", str(sim_csv), "--out", str(out), "--n-estimators", "3",
                     "--max-rounds", "0", log_level=None)
    assert proc.returncode == 0, proc.stderr
    return out, proc.stderr


# ------------------------------------------------------------------------ output paths
def test_simulate_refuses_bad_out_at_once(tmp_path: Path) -> None:
    folder = tmp_path / "d"
    folder.mkdir()
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    cases = [(folder, "existing folder"), (a_file / "x.csv", "not a folder")]
    if ON_LINUX_PROC:
        cases.append((Path("/proc/x/x.csv"), "cannot create"))
    for out, why in cases:
        # Minutes of simulation would come first: 19 runs x 600 s must not start.
        proc = _dispatch("simulate", "--out", str(out), "--duration", "600",
                         "--runs-per-class", "1", "--no-progress")
        _clean_error(proc, "simulate", 2, "--out", str(out), why)
        assert "wrote" not in proc.stderr
    assert list(folder.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == [
        "d", "f.txt"]  # no d.tmp, no probe left behind


def test_write_csv_removes_its_temporary_file_when_the_write_fails(tmp_path: Path) -> None:
    ds = load_csv(_paper_only_csv(tmp_path / "ok.csv"))
    target = tmp_path / "d"
    target.mkdir()
    with pytest.raises(OSError):
        write_csv(target, ds)  # renaming a file over a folder fails
    assert not (tmp_path / "d.tmp").exists()


def test_train_refuses_bad_out_before_training(sim_csv: Path, tmp_path: Path) -> None:
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    cases = [(a_file, "is a file"),
             (Path("/proc/x/m"), "/proc/x") if ON_LINUX_PROC else (a_file / "m", "not a folder")]
    for out, why in cases:
        proc = _hexfault("train", "--data", str(sim_csv), "--out", str(out),
                         "--n-estimators", "3", log_level=None)
        _clean_error(proc, "train", 2, str(out), why)
        assert "fitting" not in proc.stderr and "ignoring" not in proc.stderr  # before loading


def test_train_warns_about_paper_features_and_a_replaced_bundle(
    sim_csv: Path, bundle: tuple[Path, str]
) -> None:
    model, first_stderr = bundle
    warn = [ln for ln in first_stderr.splitlines() if "do not carry over" in ln]
    assert len(warn) == 1 and "WARNING" in warn[0], first_stderr
    assert "README section 2" in warn[0] and "--features extended" in warn[0], warn[0]
    assert "replaced" not in first_stderr
    proc = _hexfault("train", "--data", str(sim_csv), "--out", str(model), "--n-estimators",
                     "3", "--max-rounds", "0", "--features", "extended", log_level=None)
    assert proc.returncode == 0, proc.stderr
    replaced = [ln for ln in proc.stderr.splitlines() if "replaced" in ln]
    assert len(replaced) == 1 and "WARNING" in replaced[0] and str(model) in replaced[0]
    assert "do not carry over" not in proc.stderr  # extended features: nothing to warn about
    assert (model / "manifest.json").is_file()


def test_predict_refuses_a_file_or_missing_model_and_a_bad_out(
    sim_csv: Path, bundle: tuple[Path, str], tmp_path: Path
) -> None:
    model = bundle[0]
    proc = _dispatch("predict", "--model", str(sim_csv), "--data", str(sim_csv))
    line = _clean_error(proc, "predict", 2, "is a file, not a model bundle folder",
                        "hexfault train")
    assert "Not a directory" not in line and "manifest.json" not in line
    with pytest.raises(BundleError, match="no such model bundle folder: .*nope"):
        load_bundle(tmp_path / "nope")
    proc = _dispatch("predict", "--model", str(model), "--data", str(sim_csv), "--out",
                     str(tmp_path))
    _clean_error(proc, "predict", 2, "--out", "existing folder")
    with pytest.raises(ConfigError, match="not a folder"):
        check_output_file(sim_csv / "p.csv")  # predict's check: a path under a file


def test_unforeseen_os_error_is_one_line_with_exit_1(
    sim_csv: Path, bundle: tuple[Path, str], tmp_path: Path
) -> None:
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    png = a_file / "a.png"  # explain does not check --png first: the write itself fails
    proc = _hexfault("explain", "--model", str(bundle[0]), "--data", str(sim_csv), "--run",
                     "3", "--png", str(png))
    _clean_error(proc, "explain", 1, str(a_file))


@pytest.mark.skipif(not ON_LINUX_PROC, reason="needs /proc")
def test_mcap_recover_to_an_impossible_path_is_one_line_with_exit_1(tmp_path: Path) -> None:
    from mcap.writer import Writer

    src = tmp_path / "t.mcap"
    with open(src, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    proc = _dispatch("mcap", "recover", str(src), "-o", "/proc/x/f.mcap")
    _clean_error(proc, "mcap", 1, "/proc/x/f.mcap", "No such file or directory")


# ------------------------------------------------------------------------ flags
def test_negative_seed_is_an_argparse_error_naming_the_flag(tmp_path: Path) -> None:
    for cmd in (["simulate", "--out", str(tmp_path / "s.csv")],
                ["train", "--data", "x.csv", "--out", str(tmp_path / "m")],
                ["sim", "--duration", "1"]):
        proc = _dispatch(*cmd, "--seed", "-1")
        _clean_error(proc, cmd[0], 2, "argument --seed", "-1")


def test_log_level_in_any_case() -> None:
    proc = _hexfault("list", "--log-level", "debug", "--help", log_level="warning")
    assert proc.returncode == 0 and "invalid choice" not in proc.stderr, proc.stderr
    assert build_parser("train").parse_args(
        ["--log-level", "Error", "train", "--data", "d", "--out", "m"]).log_level == "ERROR"


def test_simulator_help_shows_defaults_and_units() -> None:
    parser = build_parser("simulate")
    sub = next(a for a in parser._actions if a.dest == "command").choices

    def helps(cmd: str) -> dict[str, str]:
        return {a.dest: a.help or "" for a in sub[cmd]._actions}

    simulate, sim = helps("simulate"), helps("sim")
    assert "default realistic" in simulate["preset"] and "paper" in simulate["preset"]
    assert "seconds" in sim["duration"] and "default" in sim["duration"]
    assert "default 0" in sim["seed"]


# ------------------------------------------------------------------------ data errors
def _paper_only_csv(path: Path, bad: tuple[int, str, str] | None = None) -> Path:
    """A 6-row walk with only the paper's columns; ``bad = (row, column, value)`` edits one
    cell (row 0 is the first data row, file line 2)."""
    rows = []
    for k in range(6):
        x, z = 0.1 * k, 0.05 * k + 0.01
        rows.append({"Label": "-1", "X": x, "Y": 0.0, "Z": z, "slop(x)": 0.1,
                     "slop(x/z)": 2.0, "slop(1/z)": 20.0, "slop(1/x)": 10.0, "slop(z/x)": 0.5,
                     "slop(z)": 0.05})
    if bad is not None:
        rows[bad[0]][bad[1]] = bad[2]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(HEADER))
        w.writeheader()
        w.writerows(rows)
    return path


def test_zero_step_hint_only_for_slope_ratio_columns(tmp_path: Path) -> None:
    for column, hinted in (("Label", False), ("X", False), ("slop(x/z)", True)):
        path = _paper_only_csv(tmp_path / "p.csv", (3, column, "nan"))
        with pytest.raises(DataFormatError) as err:
            load_csv(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: column '{column}'") and "line 5" in msg, msg
        assert ("zero step" in msg) is hinted, msg


def _edited(sim_csv: Path, path: Path, column: str, value: str) -> Path:
    """``sim_csv`` with ``column`` of file line 6 set to ``value``, written to ``path``."""
    with open(sim_csv, newline="") as fh:
        rows = list(csv.reader(fh))
    rows[5][rows[0].index(column)] = value  # rows[0] is line 1
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    return path


def test_extended_column_errors_name_file_and_line(sim_csv: Path, tmp_path: Path) -> None:
    bad = _edited(sim_csv, tmp_path / "nan.csv", "roll_mean", "nan")
    proc = _dispatch("train", "--data", str(bad), "--features", "extended", "--out",
                     str(tmp_path / "m"), "--n-estimators", "3")
    line = _clean_error(proc, "train", 2, f"{bad}: column 'roll_mean'",
                        "non-finite value (nan)", "line 6")
    assert "zero step" not in line and "data row" not in line
    assert not (tmp_path / "m").exists()
    # A non-numeric cell, as the paper columns report it (same code path as train/predict).
    bad = _edited(sim_csv, tmp_path / "text.csv", "vfwd_mean", "abc")
    with pytest.raises(DataFormatError) as err:
        feature_matrix(load_csv(bad), "extended")
    msg = str(err.value)
    assert msg.startswith(f"{bad}: column 'vfwd_mean'") and "'abc' at line 6" in msg, msg
