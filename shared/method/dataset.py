"""The paper's CSV data format: a validating loader and a writer.

Format
------
The header starts exactly with::

    Label,X,Y,Z,slop(x),slop(x/z),slop(1/z),slop(1/x),slop(z/x),slop(z)

``Label`` is ``-1`` (healthy) or ``0..17`` (the paused joint ``j``: leg ``j // 3``, segment
``j % 3`` = coxa, femur, tibia; leg order in ``docs/method.md``). The nine feature columns are
described in :mod:`hexfault.features.paper`. Any columns after these are kept: ``run`` (a run id)
and ``t`` (sample time, s) get their own fields; every other column goes into
:attr:`Dataset.extra` in file order, as float64 when every value parses as a number, else as
strings (e.g. the simulator's ``fault_mode``). The loader itself does not judge them (a feature
set may read them: ``extended``); ``train``, ``benchmark`` and ``predict`` call
:func:`warn_unused_columns`, which logs one warning naming the columns the chosen feature set
ignores (``fault_mode`` and ``onset`` named as ground truth, not as unknown).

Validation (every problem names its file line; line 1 is the header)
--------------------------------------------------------------------
- header: the ten paper columns in order, no duplicate names;
- every row has as many fields as the header (a short last row = a truncated file);
- ``Label`` an integer in ``-1..17``; feature columns and ``t`` numeric and finite.

Two properties of real logs are *detected and reported*, never silently fixed:

- **Boundary rows**: in logs made by concatenating runs, the last row of a run differences
  across into the next run, so its step is hundreds of times the typical one. Pass
  ``drop_boundary=True`` to drop them with a logged, robust rule: per run (the whole file when
  there is no ``run`` column) a row is dropped when its ground-plane step
  ``hypot(slop(x), slop(z))`` exceeds ``boundary_k`` (default 50) times the run's median step.
  Without the option they are counted in :attr:`Dataset.boundary_lines` and a warning is logged.
- **Rows not in time order**: with a ``t`` column, ``t`` must increase within each run in file
  order. Without ``t`` the rows are checked for chaining: in a time-ordered file row ``k + 1``
  starts where row ``k``'s step ends (``X[k] + slop(x)[k] == X[k+1]``, likewise ``Z``). The
  result is :attr:`Dataset.in_time_order` plus a warning; ``sort=True`` sorts rows by
  ``(run, t)``, or without ``t`` recovers the order by chaining (:func:`chain_order`), and
  logs it. ``reorder=True`` (:func:`reorder`, ``--reorder``) always orders by chaining,
  reports how many rows chained into how many chains (:class:`ChainReport`), and, when there
  is no ``run`` column, makes the chains the runs, so the ``temporal`` and ``group`` protocols
  can use them.
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexfault.errors import ConfigError, DataFormatError
from hexfault.features.paper import (
    PAPER_COLUMNS,
    PHYSICS_COLUMNS,
    feature_columns,
    paper_plus_physics,
)
from hexfault.vocab import N_JOINTS

log = logging.getLogger("hexfault.method.dataset")

LABEL_COLUMN = "Label"
HEADER: tuple[str, ...] = (LABEL_COLUMN, *PAPER_COLUMNS)
"""The first ten columns of every file, in order."""
RUN_COLUMN = "run"
TIME_COLUMN = "t"

GROUND_TRUTH_COLUMNS: tuple[str, ...] = ("fault_mode", "onset", "fault_joints", "fault_legs")
"""Known ground-truth columns (the simulator's fault mode, onset time in s, and the joints and
legs the fault is on, e.g. ``"3+9"`` and ``"1+3"``): kept in :attr:`Dataset.extra` for
evaluation, never used as features."""
TEXT_TRUTH_COLUMNS: tuple[str, ...] = ("fault_mode", "fault_joints", "fault_legs")
"""Ground-truth columns always kept as text, even when every value looks like a number (a
file of single-joint faults only has ``fault_joints`` such as ``7``)."""

DEFAULT_BOUNDARY_K = 50.0
_MAX_LISTED = 5


@dataclass
class Dataset:
    """A loaded table in the paper's format.

    Attributes:
        labels: ``(n,)`` int64 class labels (-1 healthy, 0..17 paused joint).
        paper: ``(n, 9)`` float64 features in :data:`PAPER_COLUMNS` order.
        run: ``(n,)`` run ids (int64 when all integral, else str), or None.
        t: ``(n,)`` float64 sample times (s), or None.
        extra: other columns in file order: float64 arrays, or str arrays when non-numeric.
        sha256: hex SHA-256 of the file's bytes ("" for an in-memory table).
        lines: ``(n,)`` file line number of each row (header is line 1; 0 when generated).
        source: the file path, or a description.
        in_time_order: False when the rows were detected not to be in time order.
        boundary_lines: file lines of detected run-boundary rows still in the table.
        dropped_lines: file lines of rows dropped by ``drop_boundary``.
        chain_report: what ``reorder`` found, when the rows were reordered by chaining.
        labelled: False for a file without a ``Label`` column (``load_csv(...,
            labels_optional=True)``: a robot's own log); ``labels`` are then all -1 and mean
            nothing.
    """

    labels: np.ndarray
    paper: np.ndarray
    run: np.ndarray | None = None
    t: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    sha256: str = ""
    lines: np.ndarray | None = None
    source: str = "<memory>"
    in_time_order: bool = True
    boundary_lines: list[int] = field(default_factory=list)
    dropped_lines: list[int] = field(default_factory=list)
    chain_report: ChainReport | None = None
    labelled: bool = True

    def __post_init__(self) -> None:
        self.labels = np.asarray(self.labels, dtype=np.int64)
        self.paper = np.asarray(self.paper, dtype=np.float64)
        n = self.labels.shape[0]
        if self.paper.shape != (n, 9):
            raise DataFormatError(f"paper block must be ({n}, 9), got {self.paper.shape}")
        for name, arr in (("run", self.run), ("t", self.t), *self.extra.items()):
            if arr is not None and np.asarray(arr).shape != (n,):
                raise DataFormatError(f"column {name!r} must have {n} values")
        if self.lines is None:
            self.lines = np.zeros(n, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    @property
    def n(self) -> int:
        """Number of rows."""
        return len(self)

    def subset(self, idx: np.ndarray) -> Dataset:
        """Rows ``idx`` (indices or boolean mask) as a new Dataset (same hash and source)."""
        idx = np.asarray(idx)
        return Dataset(
            labels=self.labels[idx],
            paper=self.paper[idx],
            run=None if self.run is None else self.run[idx],
            t=None if self.t is None else self.t[idx],
            extra={k: v[idx] for k, v in self.extra.items()},
            sha256=self.sha256,
            lines=None if self.lines is None else self.lines[idx],
            source=self.source,
            in_time_order=self.in_time_order,
            labelled=self.labelled,
        )

    def run_ids(self) -> np.ndarray:
        """Run id of every row; one run ``0`` for every row when there is no run column."""
        if self.run is None:
            return np.zeros(len(self), dtype=np.int64)
        return self.run


def _fmt_lines(lines: Sequence[int]) -> str:
    shown = ", ".join(str(int(x)) for x in lines[:_MAX_LISTED])
    more = f" and {len(lines) - _MAX_LISTED} more" if len(lines) > _MAX_LISTED else ""
    return f"line{'s' if len(lines) > 1 else ''} {shown}{more}"


def _parse_float_column(
    values: list[str], name: str, lines: np.ndarray, *, require: bool, source: str = "<memory>"
) -> np.ndarray | None:
    """Parse a column as float64; on failure raise (require) or return None (non-numeric)."""
    try:
        arr = np.array(values, dtype=np.float64)
    except ValueError:
        if not require:
            return None
        bad = []
        for i, v in enumerate(values):
            try:
                float(v)
            except ValueError:
                bad.append(i)
        first = bad[0]
        raise DataFormatError(
            f"{source}: column {name!r}: non-numeric value '{values[first]}' at line "
            f"{lines[first]} ({len(bad)} bad value{'s' if len(bad) > 1 else ''}, "
            f"{_fmt_lines(lines[bad])})"
        ) from None
    return arr


def _is_ratio_column(name: str) -> bool:
    """True for a column that divides by a step (a paper slope ratio such as ``slop(x/z)``, or
    a physics feature), where a zero step is the usual cause of an infinite value."""
    return (name.startswith("slop(") and "/" in name) or name in PHYSICS_COLUMNS


def _check_finite(arr: np.ndarray, name: str, lines: np.ndarray, source: str) -> None:
    bad = np.nonzero(~np.isfinite(arr))[0]
    if bad.size:
        # Only a ratio column has a known cause to suggest; for Label, X or t it would mislead.
        cause = (
            " (a zero step makes a slope ratio infinite: drop or regenerate those rows)"
            if _is_ratio_column(name)
            else ""
        )
        # float() so the message says nan/inf, not the numpy repr np.float64(nan).
        raise DataFormatError(
            f"{source}: column {name!r}: non-finite value ({float(arr[bad[0]])}) at "
            f"{_fmt_lines(lines[bad])}; NaN/inf are not accepted{cause}"
        )


def _as_run_ids(values: list[str]) -> np.ndarray:
    try:
        f = np.array(values, dtype=np.float64)
    except ValueError:
        return np.array(values, dtype=str)
    if np.all(np.isfinite(f)) and np.all(f == np.round(f)):
        return f.astype(np.int64)
    return np.array(values, dtype=str)


def _group_slices(run: np.ndarray) -> list[np.ndarray]:
    """Indices of each run's rows, in file order, runs in order of first appearance."""
    _, first, inverse = np.unique(run, return_index=True, return_inverse=True)
    order = np.argsort(first)
    return [np.nonzero(inverse == g)[0] for g in order]


def boundary_mask(ds: Dataset, k: float = DEFAULT_BOUNDARY_K) -> np.ndarray:
    """Boolean mask of run-boundary rows: step > ``k`` x the run's median step.

    The step is ``hypot(slop(x), slop(z))`` (m per sample), the per-run median is robust to the
    one outlier row per run, and ``k = 50`` sits far below the "hundreds of times" seen in real
    logs and far above ordinary gait variation.
    """
    step = np.hypot(ds.paper[:, 3], ds.paper[:, 8])
    mask = np.zeros(len(ds), dtype=bool)
    for idx in _group_slices(ds.run_ids()):
        med = float(np.median(step[idx]))
        # A run that does not move has no typical step; nothing is a boundary then.
        if med <= 0.0 or not math.isfinite(med):
            continue
        mask[idx] = step[idx] > k * med
    return mask


def _order_problem(ds: Dataset) -> str | None:
    """Why the rows are not in time order, or None when they are (see module docstring)."""
    runs = _group_slices(ds.run_ids())
    if ds.t is not None:
        for idx in runs:
            dt = np.diff(ds.t[idx])
            bad = np.nonzero(dt <= 0)[0]
            if bad.size:
                assert ds.lines is not None
                return (
                    f"t does not increase at line {ds.lines[idx[bad[0] + 1]]} "
                    f"({bad.size} place{'s' if bad.size > 1 else ''} in run "
                    f"{ds.run_ids()[idx[0]]!s})"
                )
        return None
    # No time column: check that rows chain (each row starts where the previous one's step ends).
    p = ds.paper
    step = np.hypot(p[:, 3], p[:, 8])
    if len(ds) < 3:
        return None
    scale = float(np.median(step))
    tol = 0.05 * scale + 1e-9
    breaks = 0
    label_changes = int(np.count_nonzero(np.diff(ds.labels))) + len(runs)
    for idx in runs:
        if idx.size < 2:
            continue
        a, b = idx[:-1], idx[1:]
        ex = np.abs(p[a, 0] + p[a, 3] - p[b, 0])
        ez = np.abs(p[a, 2] - p[a, 8] - p[b, 2])
        breaks += int(np.count_nonzero((ex > tol + 1e-9 * np.abs(p[b, 0])) | (ez > tol)))
    # Files built from separately logged runs break the chain once per run or label change.
    if breaks > label_changes and breaks > 0.01 * len(ds):
        return (
            f"{breaks} of {len(ds) - 1} consecutive row pairs do not chain "
            "(X[k] + slop(x)[k] != X[k+1]); there is no t column to sort by"
        )
    return None


CHAIN_TOLERANCE = 0.05
"""Chaining tolerance: a row's end must meet its successor's start within this fraction of the
median step (``hypot(slop(x), slop(z))``)."""
CHAIN_CLEAR_FACTOR = 10.0
"""A link is made only when the runner-up start is at least this many times farther than the
nearest one (or outside the tolerance); otherwise the link is ambiguous and is not guessed."""


@dataclass(frozen=True)
class ChainReport:
    """What chaining rows by position found (:func:`reorder`, ``--reorder``).

    Attributes:
        n_rows: rows chained.
        n_chains: chains found (a row with neither predecessor nor successor is a chain of 1).
        n_links: successor links kept (``n_rows - n_chains``).
        chained_rows: rows in chains of two or more rows.
        single_rows: rows in chains of one row (nothing starts where they end, and they start
            where nothing ends).
        longest: rows in the longest chain.
        ambiguous: rows with two starts near their end, neither clearly nearer (duplicated rows,
            a robot standing still): not linked.
        contested: rows that lost their successor to a nearer claimant: not linked.
        boundary_cuts: links not made after a run-boundary row (step > ``boundary_k`` x the
            median step: in a concatenated log that row differences into the next run).
        cycles: chains that closed on themselves (only possible in damaged data); cut open.
        runs_split: runs (of a ``run`` column) whose rows form more than one chain.
        tolerance_m: the distance within which an end meets a start, m.
        chains_are_runs: True when the chains became the ``run`` column (the file had none).
    """

    n_rows: int
    n_chains: int
    n_links: int
    chained_rows: int
    single_rows: int
    longest: int
    ambiguous: int
    contested: int
    boundary_cuts: int
    cycles: int
    runs_split: int
    tolerance_m: float
    chains_are_runs: bool = False

    def summary(self) -> str:
        """One line for people: how many rows chained into how many chains, and why not more."""
        why = [
            f"{v} {what}"
            for v, what in (
                (self.ambiguous, "ambiguous (two candidate successors)"),
                (self.contested, "lost a successor to a nearer row"),
                (self.boundary_cuts, "cut after run-boundary rows"),
                (self.cycles, "cycles cut open"),
                (self.runs_split, "runs split into several chains"),
            )
            if v
        ]
        return (
            f"{self.chained_rows} of {self.n_rows} rows chained into "
            f"{self.n_chains - self.single_rows} chains (longest {self.longest} rows), "
            f"{self.single_rows} rows in no chain; {self.n_chains} chains in all"
            f"{' used as runs' if self.chains_are_runs else ''}; tolerance "
            f"{self.tolerance_m:.3g} m" + (f"; {', '.join(why)}" if why else "")
        )

    def as_dict(self) -> dict[str, object]:
        """Plain-JSON form (for results.json and the bundle manifest)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _chains(ds: Dataset, boundary_k: float) -> tuple[list[list[int]], dict[str, float]]:
    """Chains of row indices (each in time order), in order of their earliest file row.

    Row ``k`` ends at ``(X + slop(x), Z - slop(z))`` (:mod:`hexfault.features.paper`:
    ``slop(x) = dX``, ``slop(z) = -dZ``); its successor is the row of the same run (when there
    is a run column) that starts there, within :data:`CHAIN_TOLERANCE` of the median step, and
    clearly nearer than any other (:data:`CHAIN_CLEAR_FACTOR`). Where two rows claim one
    successor the nearer wins. No link is made after a run-boundary row.
    """
    from scipy.spatial import cKDTree

    n = len(ds)
    p = ds.paper
    start = np.column_stack([p[:, 0], p[:, 2]])
    end = np.column_stack([p[:, 0] + p[:, 3], p[:, 2] - p[:, 8]])
    step = np.hypot(p[:, 3], p[:, 8])
    tol = CHAIN_TOLERANCE * float(np.median(step)) + 1e-9
    succ = np.full(n, -1, dtype=np.int64)
    best = np.full(n, np.inf)  # distance of the row currently claiming each successor
    stats = {"ambiguous": 0, "contested": 0, "boundary_cuts": 0, "cycles": 0, "tol": tol}
    boundary = boundary_mask(ds, boundary_k)
    for idx in _group_slices(ds.run_ids()):
        if idx.size < 2:
            continue
        tree = cKDTree(start[idx])
        eps = 1e-9 * float(np.abs(end[idx]).max())  # float rounding of large X, Z
        k = min(3, idx.size)
        dist, j = tree.query(end[idx], k=k, distance_upper_bound=tol + eps)
        for a in range(idx.size):
            cand = [(float(d), int(b)) for d, b in zip(dist[a], j[a], strict=True)
                    if np.isfinite(d) and b != a]
            if not cand:
                continue
            src = idx[a]
            if boundary[src]:
                stats["boundary_cuts"] += 1
                continue
            d1, b1 = cand[0]
            if len(cand) > 1 and not cand[1][0] > CHAIN_CLEAR_FACTOR * d1 + eps:
                stats["ambiguous"] += 1
                continue
            dst = idx[b1]
            if d1 < best[dst]:
                if best[dst] < np.inf:
                    succ[succ == dst] = -1  # the previous, farther claimant loses it
                    stats["contested"] += 1
                succ[src], best[dst] = dst, d1
            else:
                stats["contested"] += 1
    has_pred = np.zeros(n, dtype=bool)
    has_pred[succ[succ >= 0]] = True
    seen = np.zeros(n, dtype=bool)
    chains: list[list[int]] = []
    heads = [i for i in range(n) if not has_pred[i]]
    for pass_no, candidates in enumerate((heads, range(n))):
        for head in candidates:
            if seen[head]:
                continue
            if pass_no == 1:
                stats["cycles"] += 1  # every row has a predecessor: a closed loop
            chain = []
            k2 = int(head)
            while k2 >= 0 and not seen[k2]:
                seen[k2] = True
                chain.append(k2)
                k2 = int(succ[k2])
            chains.append(chain)
    # Chains in order of their earliest file row keep an ordered file unchanged.
    chains.sort(key=min)
    return chains, stats


def chain_order(ds: Dataset, boundary_k: float = DEFAULT_BOUNDARY_K) -> tuple[np.ndarray, int]:
    """Recover time order without a ``t`` column by chaining rows; ``(order, n_chains)``.

    The rule is :func:`reorder`'s. Chains are emitted whole, in order of their earliest file
    row, so an already ordered file keeps its order; rows that do not chain end a chain;
    nothing is dropped.
    """
    chains, _ = _chains(ds, boundary_k)
    return np.array([k for c in chains for k in c], dtype=np.int64), len(chains)


def reorder(ds: Dataset, boundary_k: float = DEFAULT_BOUNDARY_K) -> tuple[Dataset, ChainReport]:
    """Put shuffled rows back in time order by chaining positions; ``(dataset, report)``.

    Since ``slop(x) = dX`` and ``slop(z) = -dZ`` (per sample), row ``k`` ends where row
    ``k + 1`` starts: ``X[k] + slop(x)[k] = X[k+1]`` and ``Z[k] - slop(z)[k] = Z[k+1]``. Rows
    are linked that way (rule in :func:`_chains`; ``t`` is not used), and the chains are laid
    out one after the other, each in time order. When the file has no ``run`` column, the
    chains become the runs (ids 0, 1, ... in output order), so the ``temporal`` and ``group``
    protocols work on them; with a ``run`` column rows chain only within their run and the
    runs are kept. Nothing is dropped or guessed: an ambiguous or broken link ends a chain,
    and the report counts why.
    """
    if len(ds) == 0:
        raise DataFormatError(f"{ds.source}: no rows to reorder")
    chains, stats = _chains(ds, boundary_k)
    order = np.array([k for c in chains for k in c], dtype=np.int64)
    out = ds.subset(order)
    out.sha256, out.source = ds.sha256, ds.source
    out.boundary_lines, out.dropped_lines = list(ds.boundary_lines), list(ds.dropped_lines)
    chains_are_runs = ds.run is None
    runs_split = 0
    if chains_are_runs:
        out.run = np.concatenate(
            [np.full(len(c), i, dtype=np.int64) for i, c in enumerate(chains)]
        )
    else:
        run = ds.run_ids()
        per_run: dict[object, int] = {}
        for c in chains:
            per_run[run[c[0]].item()] = per_run.get(run[c[0]].item(), 0) + 1
        runs_split = sum(1 for v in per_run.values() if v > 1)
    # Without t, each chain is in time order by construction: with chains as runs that is the
    # whole check; with a run column, runs split into several chains may still fail it.
    out.in_time_order = (ds.t is None and chains_are_runs) or _order_problem(out) is None
    lengths = np.array([len(c) for c in chains])
    report = ChainReport(
        n_rows=len(ds),
        n_chains=len(chains),
        n_links=len(ds) - len(chains),
        chained_rows=int(lengths[lengths > 1].sum()),
        single_rows=int(np.count_nonzero(lengths == 1)),
        longest=int(lengths.max()),
        ambiguous=int(stats["ambiguous"]),
        contested=int(stats["contested"]),
        boundary_cuts=int(stats["boundary_cuts"]),
        cycles=int(stats["cycles"]),
        runs_split=runs_split,
        tolerance_m=float(stats["tol"]),
        chains_are_runs=chains_are_runs,
    )
    log.info("%s: reordered by chaining: %s", ds.source, report.summary())
    return out, report



def load_csv(
    path: str | Path,
    *,
    drop_boundary: bool = False,
    boundary_k: float = DEFAULT_BOUNDARY_K,
    sort: bool = False,
    reorder: bool = False,
    labels_optional: bool = False,
) -> Dataset:
    """Load and validate a CSV in the paper's format.

    Args:
        path: the CSV file.
        drop_boundary: drop run-boundary rows (rule in the module docstring); logged.
        boundary_k: the boundary rule's multiple of the per-run median step.
        sort: sort rows by ``(run, t)``, or by chaining positions when there is no ``t``
            (:func:`chain_order`); logged.
        reorder: put rows in time order by chaining positions (:func:`reorder`, whatever the
            ``t`` column says); without a ``run`` column the chains become the runs. The
            report is in :attr:`Dataset.chain_report` and logged.
        labels_optional: also accept a file whose header starts with the nine feature columns
            (no ``Label``: data to classify, e.g. a robot's log); the result then has
            ``labelled`` False and every label -1.

    Raises:
        DataFormatError: on any format problem, naming the file line.
        ConfigError: ``sort`` and ``reorder`` both asked for.
    """
    if sort and reorder:
        raise ConfigError("sort and reorder are two ways to order rows: choose one")
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataFormatError(f"cannot read {path}: {exc.strerror or exc}") from exc
    digest = hashlib.sha256(raw).hexdigest()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: not UTF-8 text ({exc})") from exc
    ds = _parse(text, str(path), labels_optional)
    ds.sha256 = digest
    if text and not text.endswith(("\n", "\r")) and len(ds) and ds.lines is not None:
        # A writer killed mid-row can leave a last row that still parses (a cut number).
        log.warning(
            "%s: file does not end with a newline: the last row (line %d) may be truncated",
            path,
            int(ds.lines[-1]),
        )
    return _postprocess(
        ds, drop_boundary=drop_boundary, boundary_k=boundary_k, sort=sort, by_chaining=reorder
    )


def _parse(text: str, source: str, labels_optional: bool = False) -> Dataset:
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise DataFormatError(f"{source}: empty file (no header)") from None
    except csv.Error as exc:
        raise DataFormatError(f"{source}: line 1: {exc}") from None
    labelled = True
    if (labels_optional and LABEL_COLUMN not in header
            and tuple(header[: len(PAPER_COLUMNS)]) == PAPER_COLUMNS):
        # Data to classify: read every row as if its Label were -1, and say it has none.
        labelled = False
        header = [LABEL_COLUMN, *header]
    if tuple(header[: len(HEADER)]) != HEADER:
        hint = (f" (or, to classify unlabelled rows, with {','.join(PAPER_COLUMNS)})"
                if labels_optional else "")
        raise DataFormatError(
            f"{source}: line 1: header must start with {','.join(HEADER)}{hint}; got "
            f"{','.join(header)}"
        )
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise DataFormatError(f"{source}: line 1: duplicate column names {dup}")
    if any(h == "" for h in header):
        raise DataFormatError(f"{source}: line 1: empty column name")
    ncol = len(header)
    rows: list[list[str]] = []
    line_nos: list[int] = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue  # blank lines (e.g. a trailing newline) carry nothing
            if not labelled:
                row = ["-1", *row]
            if len(row) != ncol:
                hint = " (truncated file?)" if len(row) < ncol else ""
                added = 0 if labelled else 1  # the Label this reader put in front
                raise DataFormatError(
                    f"{source}: line {line}: expected {ncol - added} fields, got "
                    f"{len(row) - added}{hint}"
                )
            rows.append([c.strip() for c in row])
            line_nos.append(line)
    except csv.Error as exc:
        raise DataFormatError(f"{source}: line {reader.line_num}: {exc}") from None
    lines = np.array(line_nos, dtype=np.int64)
    cols = list(zip(*rows, strict=True)) if rows else [() for _ in header]
    columns = {h: list(c) for h, c in zip(header, cols, strict=True)}

    label_f = _parse_float_column(
        columns[LABEL_COLUMN], LABEL_COLUMN, lines, require=True, source=source
    )
    assert label_f is not None
    _check_finite(label_f, LABEL_COLUMN, lines, source)
    bad = np.nonzero((label_f != np.round(label_f)) | (label_f < -1) | (label_f > N_JOINTS - 1))[0]
    if bad.size:
        raise DataFormatError(
            f"{source}: column 'Label': value {columns[LABEL_COLUMN][bad[0]]!r} is not an "
            f"integer in -1..{N_JOINTS - 1} at {_fmt_lines(lines[bad])}"
        )
    paper = np.empty((len(rows), 9), dtype=np.float64)
    for j, name in enumerate(PAPER_COLUMNS):
        arr = _parse_float_column(columns[name], name, lines, require=True, source=source)
        assert arr is not None
        _check_finite(arr, name, lines, source)
        paper[:, j] = arr
    run = _as_run_ids(columns[RUN_COLUMN]) if RUN_COLUMN in columns else None
    t = None
    if TIME_COLUMN in columns:
        t = _parse_float_column(
            columns[TIME_COLUMN], TIME_COLUMN, lines, require=True, source=source
        )
        assert t is not None
        _check_finite(t, TIME_COLUMN, lines, source)
    extra: dict[str, np.ndarray] = {}
    for name in header[len(HEADER) :]:
        if name in (RUN_COLUMN, TIME_COLUMN):
            continue
        arr = None
        if name not in TEXT_TRUTH_COLUMNS:
            arr = _parse_float_column(columns[name], name, lines, require=False)
        extra[name] = arr if arr is not None else np.array(columns[name], dtype=str)
    return Dataset(
        labels=label_f.astype(np.int64),
        paper=paper,
        run=run,
        t=t,
        extra=extra,
        lines=lines,
        source=source,
        labelled=labelled,
    )


def _postprocess(
    ds: Dataset, *, drop_boundary: bool, boundary_k: float, sort: bool, by_chaining: bool = False
) -> Dataset:
    if len(ds) == 0:
        raise DataFormatError(f"{ds.source}: no data rows")
    assert ds.lines is not None
    report = None
    if by_chaining:
        ds, report = reorder(ds, boundary_k)  # logs its report
    elif sort:
        if ds.t is not None:
            order = np.lexsort((ds.t, ds.run_ids()))
            how = "(run, t)"
        else:
            order, n_chains = chain_order(ds)
            how = f"chaining positions (no t column; {n_chains} chains)"
        if np.any(order != np.arange(len(ds))):
            log.warning("%s: sorted %d rows by %s as requested", ds.source, len(ds), how)
        digest, src = ds.sha256, ds.source
        ds = ds.subset(order)
        ds.sha256, ds.source = digest, src
    problem = None if report is not None and ds.in_time_order else _order_problem(ds)
    ds.in_time_order = problem is None
    ds.chain_report = report
    if problem:
        log.warning(
            "%s: rows are not in time order: %s. The random and group protocols are "
            "unaffected; the temporal protocol needs a t column (then it orders by t) or "
            "--reorder (chains rows by position).",
            ds.source,
            problem,
        )
    mask = boundary_mask(ds, boundary_k)
    lines = [int(x) for x in ds.lines[mask]]
    if drop_boundary and lines:
        log.warning(
            "%s: dropped %d run-boundary rows (step > %g x per-run median step): %s",
            ds.source,
            len(lines),
            boundary_k,
            _fmt_lines(lines),
        )
        keep = ~mask
        digest, src, order_ok = ds.sha256, ds.source, ds.in_time_order
        ds = ds.subset(np.nonzero(keep)[0])
        ds.sha256, ds.source, ds.in_time_order = digest, src, order_ok
        ds.chain_report = report
        ds.dropped_lines = lines
    elif lines:
        ds.boundary_lines = lines
        log.warning(
            "%s: %d row(s) look like run boundaries (step > %g x per-run median step) at %s; "
            "kept (use --drop-boundary to drop them)",
            ds.source,
            len(lines),
            boundary_k,
            _fmt_lines(lines),
        )
    return ds


def unused_columns(ds: Dataset, used: Sequence[str]) -> tuple[list[str], list[str]]:
    """Columns of ``ds.extra`` that a feature set with columns ``used`` ignores.

    Returns ``(ground_truth, other)`` in file order: the known ground-truth columns
    (:data:`GROUND_TRUTH_COLUMNS`) and every other column the features will not read.
    ``run`` and ``t`` are never in ``extra``, so never listed.
    """
    wanted = set(used)
    unused = [name for name in ds.extra if name not in wanted]
    truth = [name for name in unused if name in GROUND_TRUTH_COLUMNS]
    other = [name for name in unused if name not in GROUND_TRUTH_COLUMNS]
    return truth, other


def warn_unused_columns(ds: Dataset, used: Sequence[str], feature_set: str) -> list[str]:
    """Log once which extra columns the feature set ``feature_set`` will not use.

    Columns beyond the paper's are kept (``run``, ``t`` and ``extra``), so the user must be
    told when the model will ignore some. One WARNING names every ignored
    non-ground-truth column (and mentions the ground-truth ones present); when only
    ground-truth columns are unused, that is expected, so it is logged at INFO.
    Returns the ignored columns (ground truth first).
    """
    truth, other = unused_columns(ds, used)
    truth_note = (
        f"; ground-truth column{'s' if len(truth) > 1 else ''} {', '.join(truth)} kept for "
        "evaluation, not used as features"
        if truth
        else ""
    )
    if other:
        log.warning(
            "%s: ignoring %d column%s that feature set %r does not use: %s%s",
            ds.source,
            len(other),
            "s" if len(other) > 1 else "",
            feature_set,
            ", ".join(other),
            truth_note,
        )
    elif truth:
        log.info("%s: %s", ds.source, truth_note[2:])
    return truth + other


def _fmt_value(v: object) -> str:
    if isinstance(v, (float, np.floating)):
        # repr is the shortest string that round-trips the float64 exactly.
        return repr(float(v))
    if isinstance(v, (np.integer, int)):
        return str(int(v))
    return str(v)


def write_csv(path: str | Path, ds: Dataset) -> Path:
    """Write ``ds`` in the paper's format; floats round-trip exactly. Returns the path.

    Column order: :data:`HEADER`, then ``run`` and ``t`` when present, then ``ds.extra`` in
    order. Writes to a temporary file and renames, so readers never see half a file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = list(HEADER)
    cols: list[np.ndarray] = [ds.labels, *(ds.paper[:, j] for j in range(9))]
    if ds.run is not None:
        header.append(RUN_COLUMN)
        cols.append(ds.run)
    if ds.t is not None:
        header.append(TIME_COLUMN)
        cols.append(ds.t)
    for name, arr in ds.extra.items():
        header.append(name)
        cols.append(arr)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
            lists = [c.tolist() for c in cols]
            for row in zip(*lists, strict=True):
                w.writerow([_fmt_value(v) for v in row])
        tmp.replace(path)
    except BaseException:
        # A failed write (disk full, path is a folder, Ctrl-C) must not leave x.csv.tmp behind.
        tmp.unlink(missing_ok=True)
        raise
    return path


def check_output_file(path: str | Path, flag: str = "--out") -> Path:
    """Check, before any long work, that a file can be written at ``path`` as :func:`write_csv`
    does (a temporary file next to it, renamed into place); return the path.

    Refuses (:class:`ConfigError`, naming ``flag``) a path that is an existing folder, a path
    under a file, and a folder where no file can be created. A missing parent folder is created
    now, as :func:`write_csv` would create it later, so a folder that cannot be made (under
    ``/proc``, read-only media) fails here and not after the work.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {p} is an existing folder: give a file path, e.g. "
                          f"{p / 'data.csv'}")
    _ensure_writable_folder(p.parent, f"{flag} {p}")
    return p


def _ensure_writable_folder(folder: Path, what: str) -> None:
    """Make ``folder`` (and its parents) if missing, then create and remove a probe file in it.

    ``what`` starts every message (e.g. ``"--out runs/x.csv"``). Raises :class:`ConfigError`.
    """
    for anc in (folder, *folder.parents):
        if anc.exists() or anc.is_symlink():
            if not anc.is_dir():
                raise ConfigError(f"{what}: {anc} exists and is not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"{what}: cannot create the folder {folder}: {exc.strerror or exc}"
        ) from exc
    try:
        # The real write makes a new file here and renames it: the probe does the same.
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".hexfault-probe-"):
            pass
    except OSError as exc:
        raise ConfigError(
            f"{what}: cannot write into the folder {folder}: {exc.strerror or exc}"
        ) from exc


def feature_matrix(ds: Dataset, feature_set: str) -> np.ndarray:
    """The ``(n, d)`` float64 model input of a dataset for a feature set.

    ``"paper"`` -> ``ds.paper``; ``"paper+physics"`` -> paper rows with the five physics
    features appended (14 columns); ``"extended"`` -> the :func:`feature_columns` columns, each
    taken from the paper block when it is a paper column, else from ``ds.extra``. Raises
    :class:`DataFormatError` naming the missing columns when the file lacks them, and, as the
    loader does for the paper columns, the file, column and line of a non-numeric or non-finite
    value in a column it reads.
    """
    cols = feature_columns(feature_set)
    if feature_set == "paper":
        return np.asarray(ds.paper, dtype=np.float64)
    if feature_set == "paper+physics":
        return paper_plus_physics(ds.paper)
    missing = [c for c in cols if c not in PAPER_COLUMNS and c not in ds.extra]
    if missing:
        raise DataFormatError(
            f"feature set {feature_set!r} needs columns missing from the data: "
            f"{', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} "
            f"({len(missing)} of {len(cols)} missing); generate the data with the simulator"
        )
    lines = _row_lines(ds)
    out = np.empty((ds.paper.shape[0], len(cols)), dtype=np.float64)
    for j, c in enumerate(cols):
        if c in PAPER_COLUMNS:
            out[:, j] = ds.paper[:, PAPER_COLUMNS.index(c)]
        else:
            values = ds.extra[c]
            try:
                out[:, j] = np.asarray(values, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                # The loader kept the column as text: name the first bad cell as it does for
                # the paper columns (file, column, value, line).
                _parse_float_column([str(v) for v in values.tolist()], c, lines, require=True,
                                    source=ds.source)
                raise DataFormatError(f"{ds.source}: column {c!r} is not numeric") from exc
            _check_finite(out[:, j], c, lines, ds.source)
    return out


def _row_lines(ds: Dataset) -> np.ndarray:
    """The file line of each row of ``ds``, or for a generated table (lines all 0) its row
    number counted as a file would (header line 1, first row line 2)."""
    if ds.lines is not None and np.any(ds.lines):
        return ds.lines
    return np.arange(2, len(ds) + 2, dtype=np.int64)
