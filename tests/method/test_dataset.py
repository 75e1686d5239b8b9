"""The paper-format CSV loader and writer: good files, each kind of bad file, boundary rows,
rows out of time order."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from hexfault.errors import DataFormatError
from hexfault.features.paper import PAPER_COLUMNS, paper_rows
from hexfault.method.dataset import HEADER, Dataset, load_csv, warn_unused_columns, write_csv
from hexfault.method.synthetic import generate

HEAD = ",".join(HEADER)


def _rows_for(positions: np.ndarray, label: int) -> list[str]:
    return [",".join([str(label), *(repr(float(v)) for v in r)]) for r in paper_rows(positions)]


def _walk(n: int, start: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steps = 0.004 + 0.0005 * rng.standard_normal((n, 3))
    pos = np.cumsum(steps, axis=0)
    pos[:, 0] += start
    pos[:, 1] = 0.12 + 0.001 * rng.standard_normal(n)
    return pos


def _write(tmp_path: Path, lines: list[str], name: str = "d.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def test_good_file_loads_with_run_t_and_string_extra(tmp_path: Path, caplog) -> None:
    rows = _rows_for(_walk(6), 3)
    lines = [HEAD + ",run,t,fault_mode,onset"]
    lines += [f"{r},7,{0.05 * k},paused,0.0" for k, r in enumerate(rows)]
    with caplog.at_level(logging.WARNING):
        ds = load_csv(_write(tmp_path, lines))
    assert len(ds) == 5
    assert ds.labels.tolist() == [3] * 5
    assert ds.run.tolist() == [7] * 5
    np.testing.assert_allclose(ds.t, 0.05 * np.arange(5))
    assert list(ds.extra) == ["fault_mode", "onset"]
    assert ds.extra["fault_mode"].tolist() == ["paused"] * 5
    assert ds.extra["onset"].dtype == np.float64
    assert ds.lines.tolist() == [2, 3, 4, 5, 6]
    assert len(ds.sha256) == 64
    assert ds.in_time_order
    assert not caplog.records, "the loader keeps extra columns without judging them"
    # The commands judge them against the feature set: ground truth only -> no warning.
    with caplog.at_level(logging.INFO, logger="hexfault.method.dataset"):
        assert warn_unused_columns(ds, PAPER_COLUMNS, "paper") == ["fault_mode", "onset"]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("ground-truth columns fault_mode, onset" in r.message for r in caplog.records)


def test_unused_extra_columns_give_one_warning_naming_them(tmp_path: Path, caplog) -> None:
    rows = _rows_for(_walk(6), 3)
    lines = [HEAD + ",run,battery_v,t,fault_mode,onset,motor_temp"]
    lines += [f"{r},7,12.1,{0.05 * k},paused,0.0,40" for k, r in enumerate(rows)]
    ds = load_csv(_write(tmp_path, lines))
    assert list(ds.extra) == ["battery_v", "fault_mode", "onset", "motor_temp"]  # all kept
    with caplog.at_level(logging.INFO, logger="hexfault.method.dataset"):
        ignored = warn_unused_columns(ds, [*PAPER_COLUMNS, "motor_temp"], "custom")
    assert ignored == ["fault_mode", "onset", "battery_v"]
    warnings = [r.message for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    msg = warnings[0]
    assert str(tmp_path / "d.csv") in msg and "'custom'" in msg
    assert "battery_v" in msg and "motor_temp" not in msg  # a used column is not listed
    # Ground truth is named as such, not lumped in with the unknown columns.
    head, truth = msg.split("; ground-truth columns ")
    assert "fault_mode" not in head and truth.startswith("fault_mode, onset")


def test_write_then_load_round_trips_exactly(tmp_path: Path) -> None:
    ds = generate(runs_per_class=1, duration_s=1.0, sample_interval_s=0.05, seed=3)
    path = write_csv(tmp_path / "syn.csv", ds)
    back = load_csv(path)
    assert back.paper.tobytes() == ds.paper.tobytes()
    assert np.array_equal(back.labels, ds.labels)
    assert np.array_equal(back.run, ds.run)
    assert back.t.tobytes() == ds.t.tobytes()
    assert back.extra["fault_mode"].tolist() == ds.extra["fault_mode"].tolist()
    assert path.read_text().splitlines()[0] == HEAD + ",run,t,fault_mode"


@pytest.mark.parametrize(
    ("header", "needle"),
    [
        ("Label,X,Y,Z,slop(x),slop(x/z),slop(1/z),slop(1/x),slop(z),slop(z/x)", "header"),
        ("label,X,Y,Z,slop(x),slop(x/z),slop(1/z),slop(1/x),slop(z/x),slop(z)", "header"),
        ("Label,X,Y,Z", "header"),
        (HEAD + ",run,run", "duplicate"),
    ],
)
def test_bad_header_is_refused(tmp_path: Path, header: str, needle: str) -> None:
    ncol = header.count(",") + 1
    row = ",".join(["1"] + ["0.5"] * (ncol - 1))
    with pytest.raises(DataFormatError, match=needle):
        load_csv(_write(tmp_path, [header, row]))


@pytest.mark.parametrize("bad_label", ["18", "-2", "1.5", "x"])
def test_label_out_of_range_names_the_line(tmp_path: Path, bad_label: str) -> None:
    rows = _rows_for(_walk(5), 0)
    rows[2] = bad_label + rows[2][1:]
    with pytest.raises(DataFormatError, match=r"Label.*line 4"):
        load_csv(_write(tmp_path, [HEAD, *rows]))


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_value_names_column_and_line(tmp_path: Path, value: str) -> None:
    rows = _rows_for(_walk(5), -1)
    fields = rows[1].split(",")
    fields[5] = value  # slop(x/z)
    rows[1] = ",".join(fields)
    path = _write(tmp_path, [HEAD, *rows])
    with pytest.raises(DataFormatError, match=r"slop\(x/z\).*non-finite.*line 3") as err:
        load_csv(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: "), msg  # names the file like every other loader error
    assert "np.float64" not in msg and f"({float(value)})" in msg, msg


def test_non_numeric_value_names_column_and_line(tmp_path: Path) -> None:
    rows = _rows_for(_walk(5), -1)
    fields = rows[3].split(",")
    fields[2] = "abc"  # Y
    rows[3] = ",".join(fields)
    path = _write(tmp_path, [HEAD, *rows])
    with pytest.raises(DataFormatError, match=r"'Y'.*'abc'.*line 5") as err:
        load_csv(path)
    assert str(err.value).startswith(f"{path}: "), str(err.value)


def test_truncated_last_row_is_refused(tmp_path: Path) -> None:
    rows = _rows_for(_walk(5), 2)
    text = HEAD + "\n" + "\n".join(rows)
    cut = text[: len(text) - 60]  # the writer died mid-row
    p = tmp_path / "cut.csv"
    p.write_text(cut, encoding="utf-8")
    with pytest.raises(DataFormatError, match=r"line 5: expected 10 fields.*truncated"):
        load_csv(p)


def test_missing_final_newline_warns_that_last_row_may_be_cut(tmp_path: Path, caplog) -> None:
    rows = _rows_for(_walk(5), 2)
    p = tmp_path / "nonl.csv"
    p.write_text(HEAD + "\n" + "\n".join(rows)[:-3], encoding="utf-8")  # cut inside a number
    with caplog.at_level(logging.WARNING):
        ds = load_csv(p)
    assert len(ds) == 4
    assert any("newline" in r.message and "line 5" in r.message for r in caplog.records)


def test_empty_and_header_only_files(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="empty"):
        load_csv(_write(tmp_path, [], "e.csv").write_text("") or tmp_path / "e.csv")
    with pytest.raises(DataFormatError, match="no data rows"):
        load_csv(_write(tmp_path, [HEAD], "h.csv"))
    with pytest.raises(DataFormatError, match="cannot read"):
        load_csv(tmp_path / "missing.csv")


def _concatenated_runs(tmp_path: Path, with_run: bool) -> tuple[Path, list[int]]:
    """Two runs differenced as one trajectory, like the published log: one boundary row."""
    a = _walk(40, 0.0, 1)
    b = _walk(40, 5.0, 2)  # the second run starts 5 m away
    rows = paper_rows(np.vstack([a, b]))
    lines = [HEAD + (",run" if with_run else "")]
    for k, r in enumerate(rows):
        run = 0 if k < 40 else 1
        label = -1 if k < 40 else 4
        lines.append(
            ",".join([str(label), *(repr(float(v)) for v in r)]) + (f",{run}" if with_run else "")
        )
    return _write(tmp_path, lines), [2 + 39]  # row 39 spans the boundary; header is line 1


@pytest.mark.parametrize("with_run", [True, False])
def test_boundary_rows_detected_kept_by_default_dropped_on_request(
    tmp_path: Path, caplog, with_run: bool
) -> None:
    path, boundary = _concatenated_runs(tmp_path, with_run)
    with caplog.at_level(logging.WARNING):
        ds = load_csv(path)
    assert len(ds) == 79
    assert ds.boundary_lines == boundary
    assert any("run boundaries" in r.message for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        dropped = load_csv(path, drop_boundary=True)
    assert len(dropped) == 78
    assert dropped.dropped_lines == boundary
    assert boundary[0] not in dropped.lines.tolist()
    assert any("dropped 1 run-boundary" in r.message for r in caplog.records)
    # Nothing else changed: the kept rows are byte-identical to the same rows of the full load.
    keep = ds.lines != boundary[0]
    assert dropped.paper.tobytes() == ds.paper[keep].tobytes()


def test_rows_out_of_time_order_with_t_are_detected_and_sortable(tmp_path: Path, caplog) -> None:
    rows = _rows_for(_walk(8), 5)
    lines = [HEAD + ",run,t"] + [f"{r},0,{0.05 * k:.2f}" for k, r in enumerate(rows)]
    lines[3], lines[5] = lines[5], lines[3]
    path = _write(tmp_path, lines)
    with caplog.at_level(logging.WARNING):
        ds = load_csv(path)
    assert not ds.in_time_order
    assert any("not in time order" in r.message for r in caplog.records)
    srt = load_csv(path, sort=True)
    assert srt.in_time_order
    assert np.all(np.diff(srt.t) > 0)
    assert srt.lines.tolist() == [2, 3, 6, 5, 4, 7, 8]


def test_rows_out_of_time_order_without_t_detected_by_chaining(tmp_path: Path) -> None:
    rows = _rows_for(_walk(60), 1)
    ordered = load_csv(_write(tmp_path, [HEAD, *rows], "o.csv"))
    assert ordered.in_time_order
    perm = np.random.default_rng(0).permutation(len(rows))
    shuffled = load_csv(_write(tmp_path, [HEAD, *[rows[i] for i in perm]], "s.csv"))
    assert not shuffled.in_time_order
    recovered = load_csv(tmp_path / "s.csv", sort=True)
    assert recovered.in_time_order
    assert recovered.paper.tobytes() == ordered.paper.tobytes()


def test_order_of_many_separate_runs_recovered_by_chaining(tmp_path: Path) -> None:
    ds = generate(runs_per_class=2, duration_s=2.0, sample_interval_s=0.05, seed=8)
    bare = Dataset(labels=ds.labels, paper=ds.paper)  # no run, no t: like the published log
    perm = np.random.default_rng(1).permutation(len(bare))
    path = write_csv(tmp_path / "shuffled.csv", bare.subset(perm))
    back = load_csv(path, sort=True)
    assert back.in_time_order
    # Every original run comes back contiguous and in its own time order.
    pos = {row.tobytes(): k for k, row in enumerate(back.paper)}
    for r in np.unique(ds.run):
        where = np.array([pos[row.tobytes()] for row in ds.paper[ds.run == r]])
        assert np.all(np.diff(where) == 1), r


def test_dataset_rejects_inconsistent_shapes() -> None:
    with pytest.raises(DataFormatError):
        Dataset(labels=np.zeros(3), paper=np.zeros((2, 9)))
