"""``hexfault benchmark``, ``train``, ``predict`` and ``demo``: the method's commands.

Each ``cmd_*`` function takes the parsed namespace and returns an exit code; user errors are
raised as :class:`~hexfault.errors.HexfaultError` subclasses (the CLI prints them, exit 2).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import io
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.argtypes import (
    non_negative_float,
    non_negative_int,
    open_unit_float,
    positive_int,
    positive_or_off,
    unit_float,
)
from hexfault.diagnosis.regularity import LINEAR_GATE
from hexfault.errors import ConfigError, DataFormatError
from hexfault.features.paper import FEATURE_SETS, PAPER_COLUMNS, feature_columns
from hexfault.method.baselines import MODEL_NAMES, make_model
from hexfault.method.dataset import (
    Dataset,
    check_output_file,
    feature_matrix,
    load_csv,
    warn_unused_columns,
    write_csv,
)
from hexfault.method.evaluation import PROTOCOLS, metrics, run_benchmark
from hexfault.method.mining import MiningReport
from hexfault.method.tsrf import TwoStageRandomForest
from hexfault.vocab import HEALTHY

log = logging.getLogger("hexfault.cli.method")

DEMO_DIR = Path("out/demo")
PREDICTION_COLUMNS = ("predicted", "confidence", "stage")


# ------------------------------------------------------------------------------ helpers
def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip() != ""]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, got {text!r}") from None
    if not seeds:
        raise ConfigError("--seeds is empty")
    return seeds


def _protocols(text: str) -> list[str]:
    if text == "all":
        return list(PROTOCOLS)
    protos = [p.strip() for p in text.split(",") if p.strip()]
    for p in protos:
        if p not in PROTOCOLS:
            raise ConfigError(f"unknown protocol {p!r}; choose {', '.join(PROTOCOLS)} or all")
    return protos


def _models(text: str) -> list[str]:
    models = [m.strip() for m in text.split(",") if m.strip()]
    for m in models:
        if m not in MODEL_NAMES:
            raise ConfigError(f"unknown model {m!r}; choose from {', '.join(MODEL_NAMES)}")
    return models


def _tsrf_defaults() -> dict[str, Any]:
    """TSRF's constructor defaults, so the flags' defaults can never drift from the model's."""
    return TwoStageRandomForest().get_params()


def sample_interval(ds: Dataset, given: float | None) -> float | None:
    """The fixed sample interval (s): ``given``, else the median ``t`` step within runs, else
    ``None`` (unknown: a file in the paper's format without ``t``).

    An unknown interval does not stop training or benchmarking (neither needs it); the bundle
    records it as unknown and only the live featurizer, which must difference telemetry at
    the model's interval, then asks for ``--sample-interval``.
    """
    if given is not None:
        if not given > 0:
            raise ConfigError(f"--sample-interval must be > 0 s, got {given}")
        return float(given)
    if ds.t is None:
        log.warning(
            "%s: no t column, so the sample interval is unknown; the model bundle records it "
            "as unknown (training needs none), and the live featurizer will refuse the model "
            "unless given --sample-interval S (seconds between the rows); pass "
            "--sample-interval here to record it",
            ds.source,
        )
        return None
    steps = []
    runs = ds.run_ids()
    for r in np.unique(runs):
        t = np.sort(ds.t[runs == r])
        if t.size > 1:
            steps.append(np.diff(t))
    if not steps:
        raise ConfigError("cannot infer the sample interval: pass --sample-interval SECONDS")
    # Rounded to 1 ns: t = k * dt in float carries representation error (0.04999999999999982).
    dt = round(float(np.median(np.concatenate(steps))), 9)
    if not dt > 0:
        raise ConfigError("cannot infer a positive sample interval from t")
    return dt


def _add_data_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="CSV in the paper's format")
    p.add_argument(
        "--drop-boundary",
        action="store_true",
        help="drop run-boundary rows (step > 50x the run's median step); logged",
    )
    order = p.add_mutually_exclusive_group()
    order.add_argument(
        "--sort",
        action="store_true",
        help="sort rows by (run, t), or without t recover the order by chaining positions "
        "(each row starts where the previous row's step ends); logged",
    )
    order.add_argument(
        "--reorder",
        action="store_true",
        help="put shuffled rows back in time order by chaining positions: X[k] + slop(x)[k] "
        "= X[k+1] and Z[k] - slop(z)[k] = Z[k+1] (t is not used); reports how many rows "
        "chained into how many chains; without a run column the chains become the runs, so "
        "--protocol temporal and group work on them",
    )


def _load(args: argparse.Namespace) -> Dataset:
    ds = load_csv(args.data, drop_boundary=args.drop_boundary, sort=args.sort,
                  reorder=args.reorder)
    if ds.chain_report is not None:
        print(f"reorder: {ds.chain_report.summary()}", file=sys.stderr, flush=True)
    # Before fitting: an unknown feature set fails here with its own clear message.
    warn_unused_columns(ds, feature_columns(args.features), args.features)
    return ds


# ------------------------------------------------------------------------------ benchmark
def _cmd_benchmark(args: argparse.Namespace) -> int:
    """Run the six-model benchmark and write the report."""
    from hexfault.method.report import text_table, write_report

    try:  # fail before an hour of fitting, not after
        Path(args.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write the report to {args.out}: {exc}") from exc
    ds = _load(args)
    results = run_benchmark(
        ds,
        protocols=_protocols(args.protocol),
        seeds=_seeds(args.seeds),
        feature_set=args.features,
        models=_models(args.models),
        n_estimators=args.n_estimators,
        n_jobs=args.n_jobs,
        progress=not args.quiet,
        tsrf_group_validation=args.tsrf_group_validation,
    )
    if ds.chain_report is not None:
        results["data"]["reorder"] = ds.chain_report.as_dict()
    try:
        files = write_report(results, args.out)
    except OSError as exc:
        raise ConfigError(f"cannot write the report to {args.out}: {exc}") from exc
    print(text_table(results))
    print(f"wrote {len(files)} files to {args.out}/ (results.json, results.md, figures)")
    return 0


# ------------------------------------------------------------------------------ train / predict
def train_bundle(
    ds: Dataset,
    out: Path,
    *,
    feature_set: str = "paper",
    seed: int = 0,
    n_estimators: int | None = None,
    beta: float | None = None,
    alpha: float | None = None,
    max_rounds: int | None = None,
    sample_interval_s: float | None = None,
    n_jobs: int | None = None,
    group_validation: bool | None = None,
    augment: int = 0,
    mirror: bool = False,
    linear_share: float | None = None,
    linear_gate: float | None = LINEAR_GATE,
    lda_components: int = 0,
    healthy_pool: Dataset | None = None,
    mine_below: float | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Fit TSRF on all of ``ds`` and save a bundle at ``out``; return the training metrics.

    ``progress`` logs each phase of the fit at INFO (``hexfault train`` turns it on).

    ``linear_share`` > 0 adds the linear evidence model to the fault state's evidence at that
    weight (:class:`hexfault.diagnosis.DiagnosisModel`); 0 = off; None (the default) =
    :data:`hexfault.diagnosis.model.LINEAR_SHARE` with the ``extended`` features, where it is
    measured, and off with the paper's (a linear model on absolute positions would learn runs,
    not faults).
    ``linear_gate`` (default :data:`hexfault.diagnosis.regularity.LINEAR_GATE`; None = no gate,
    the blend always) lets that evidence in only while the walk's regularity score is below
    it (:mod:`hexfault.diagnosis.regularity`).

    ``lda_components`` > 0 lets both forests also split on that many linear discriminant
    directions of the features (TSRF's ``lda_components``; the bundle is then version 3).

    ``augment`` > 0 transplants every mid-walk fault run's signature onto that many of the
    data set's healthy runs before fitting (``hexfault.method.augment``; ``extended`` features
    only). The added rows train the forests only: the training metrics, the healthy reference
    and the novelty score are computed on the rows of ``ds``.

    ``healthy_pool`` (a data set of healthy walking only, the same feature columns) adds the
    pool rows a first forest on the training rows is unsure of (P(healthy) below
    ``mine_below``, default :data:`hexfault.method.mining.DEFAULT_BELOW`) to the forests'
    healthy rows (:mod:`hexfault.method.mining`), after the transplant and before the mirror
    (so the mirror mirrors them too); the bundle's fault state then weighs each decision at
    :data:`~hexfault.method.mining.MINED_EVIDENCE_WEIGHT` (when at least one row was added).
    Like the transplant's, the mined rows train the forests only (not the linear evidence,
    healthy reference, novelty or change scales); each pool walk is a run of its own there, so
    the whole-run validation split that calibrates theta holds out pool walks too.

    ``mirror`` adds the left-right mirror image of every training row (after the transplant,
    so its rows are mirrored too; :mod:`hexfault.method.mirror`; ``extended`` features only):
    joint ``j``'s rows also train joint ``(j + 9) mod 18``. The mirrored rows train the forests
    and the linear evidence model, not the healthy reference, novelty or change scales
    (calibrated on held-out healthy runs, whose mirror images must stay out of the fit); each
    keeps its source run's id, so a whole-run split keeps a walk and its mirror image on the
    same side.

    The metrics are the training-set metrics plus TSRF's internal validation split (20 % that
    stage 1 never fitted on and that chose theta and the feedback round). That split (and the
    out-of-fold folds) holds out whole runs whenever ``ds`` has a run column
    (``group_validation=None``, the default), so theta is calibrated on runs the forest has
    not seen and the stage-2 share on new walks is near ``beta``; TSRF falls back to a
    stratified row split when there are too few runs per class. ``True`` requires a run
    column, ``False`` always splits rows (the paper's choice: rows of the training runs).
    """
    from hexfault.inference.bundle import save_bundle

    dt = sample_interval(ds, sample_interval_s)
    x = feature_matrix(ds, feature_set)
    if linear_share is None:
        linear_share = default_linear_share(feature_set)
    params: dict[str, Any] = {"n_jobs": n_jobs, "verbose": int(progress),
                              "lda_components": lda_components}
    if n_estimators is not None:
        params["n_estimators"] = n_estimators
    if beta is not None:
        params["beta"] = beta
    if alpha is not None:
        params["alpha"] = alpha
    if max_rounds is not None:
        params["max_rounds"] = max_rounds
    model = make_model("TSRF", random_state=seed, **params)
    # The cheap refusals first, before the transplant, the mining forest or the fit.
    if group_validation and ds.run is None:
        raise DataFormatError(f"{ds.source}: --group-validation needs a run column")
    if mirror:
        _check_mirror_features(feature_set)
    if mine_below is not None and healthy_pool is None:
        raise ConfigError("--mine-below needs --healthy-pool (the healthy walks to mine)")
    pool_x = None if healthy_pool is None else _pool_matrix(healthy_pool, feature_set)
    t0 = time.perf_counter()
    x_fit, y_fit, run_fit, transplant = x, ds.labels, ds.run, None
    if augment:
        x_fit, y_fit, run_fit, transplant = _transplanted(ds, x, feature_set, augment, seed)
    mining: dict[str, Any] | None = None  # the bundle's extra.mining
    if healthy_pool is not None:
        x_fit, y_fit, run_fit, report = _mined(x_fit, y_fit, run_fit, healthy_pool, pool_x,
                                               mine_below, seed, n_jobs)
        mining = {**report.as_dict(), "pool_source": healthy_pool.source,
                  "pool_sha256": healthy_pool.sha256}
    mirrored = None
    if mirror:
        x_fit, y_fit, run_fit, mirrored = _mirrored(x_fit, y_fit, run_fit, feature_set)
    fit_params: dict[str, Any] = {}
    if group_validation is not False and ds.run is not None:
        fit_params["clf__groups"] = run_fit
        # Held-out runs calibrate theta; the shipped stage 1 then learns from every run (with
        # 4 runs per class the held-out one cost 2 of 54 right declarations on the tuning
        # seeds: benchmarks/results/measurements.md#theta-on-held-out-runs).
        model.set_params(clf__refit_stage1=True)
    try:
        model.fit(x_fit, y_fit, **fit_params)
    except ValueError as exc:
        raise DataFormatError(f"cannot train TSRF on {ds.source}: {exc}") from exc
    fit_s = time.perf_counter() - t0
    clf = model.steps[-1][1]
    train_m = metrics(ds.labels, model.predict(x))
    best = clf.history_[[int(h["round"]) for h in clf.history_].index(clf.best_round_)]
    result = {
        "train": {k: v for k, v in train_m.items() if k != "confusion"},
        "validation": {
            "stage2_accuracy": best["val_stage2_accuracy"],
            "gated_accuracy": best["val_gated_accuracy"],
            "stage2_share": clf.stage2_share_val_,
        },
        "theta": float(clf.theta_),
        "beta": float(clf.beta),
        "best_round": int(clf.best_round_),
        "validation_split": clf.validation_split_,
        "history": clf.history_,
        "fit_s": fit_s,
        "n_rows": len(ds),
        "seed": seed,
        # How --reorder chained the rows (None: file order was used): bundle metrics.reorder.
        "reorder": None if ds.chain_report is None else ds.chain_report.as_dict(),
    }
    if ds.sha256:
        data_hash, hash_of = ds.sha256, "file bytes"
    else:
        # An in-memory table (e.g. straight from the simulator) has no file to hash.
        h = hashlib.sha256(np.ascontiguousarray(ds.labels, dtype=np.int64).tobytes())
        h.update(np.ascontiguousarray(x, dtype=np.float64).tobytes())
        data_hash, hash_of = h.hexdigest(), "labels (int64) + feature matrix (float64) bytes"
    extra: dict[str, Any] = {
        "train_data_sha256_of": hash_of,
        "source": ds.source,
        "dropped_boundary_lines": len(ds.dropped_lines),
        # n_jobs and verbose do not change the model.
        "tsrf_params": {k: v for k, v in clf.get_params().items()
                        if k not in ("n_jobs", "verbose")},
        # How many rows the fault transplant added (None: trained on the data set's rows only).
        "augmentation": None if transplant is None else transplant.as_dict(),
        # How many mirrored rows trained the forests (None: no mirror).
        "mirror": mirrored,
        # The hard healthy rows mined from --healthy-pool (None: no pool), and which pool.
        "mining": mining,
    }
    result["augmentation"] = extra["augmentation"]
    result["mirror"] = mirrored
    result["mining"] = extra["mining"]
    if progress:
        log.info("fitting the fault-state model (novelty, change score%s)",
                 ", linear evidence" if linear_share > 0 else "")
    # The linear evidence model learns from the mirror images too (not the transplant's rows,
    # as before); the novelty and change scales stay on the data's own rows.
    linear_extra = None
    if mirror and linear_share > 0:
        from hexfault.method.mirror import mirror_rows

        linear_extra = mirror_rows(x, ds.labels, feature_columns(feature_set))
    diag = _fit_diagnosis(ds, x, feature_columns(feature_set), seed, linear_share, linear_gate,
                          linear_extra, mined=mining is not None and mining["rows_added"] > 0)
    if diag is not None:
        extra["diagnosis"] = diag
    save_bundle(
        out,
        model,
        feature_set=feature_set,
        feature_columns=feature_columns(feature_set),
        sample_interval_s=dt,
        train_data_sha256=data_hash,
        metrics=result,
        extra=extra,
    )
    return result


def _transplanted(ds: Dataset, x: np.ndarray, feature_set: str, copies: int,
                  seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, Any]:
    """``ds``'s rows plus their fault transplants: ``(x, labels, run, report)``."""
    from hexfault.method.augment import transplant_faults

    if feature_set != "extended":
        raise ConfigError(
            f"--augment needs the extended features (walk-invariant gait statistics); the "
            f"{feature_set!r} columns hold absolute positions, where a walk's offset is a "
            "place, not a walk"
        )
    xa, ya, ra, report = transplant_faults(x, ds.labels, ds.run, ds.t, copies=copies,
                                           seed=seed)
    if report.fault_runs == 0:
        raise DataFormatError(
            f"{ds.source}: --augment found no fault run with healthy rows before its onset "
            f"({report.skipped_runs} fault runs are faulty from their first row, as in the "
            "paper's data): nothing to transplant"
        )
    log.info("fault transplant: %d fault runs onto %d of %d healthy runs each, +%d rows",
             report.fault_runs, min(copies, report.donor_runs), report.donor_runs,
             report.rows_added)
    assert ds.run is not None  # transplant_faults refused a data set without runs
    return (np.vstack([x, xa]), np.concatenate([ds.labels, ya]),
            np.concatenate([ds.run, ra]), report)


def _pool_matrix(pool: Dataset, feature_set: str) -> np.ndarray:
    """The ``--healthy-pool`` rows' feature matrix; a missing column names the pool file."""
    try:
        return feature_matrix(pool, feature_set)
    except DataFormatError as exc:
        raise DataFormatError(f"--healthy-pool {pool.source}: {exc}") from exc


MINED_SHARE_WARN = 0.2
"""Warn when more than this share of the pool is added: then it is not the hard rows but most
of the pool (a first forest that doubts nearly every healthy row), which buries the fault rows
under the healthy class."""


def _mined(x: np.ndarray, y: np.ndarray, run: np.ndarray | None, pool: Dataset,
           pool_x: np.ndarray, below: float | None, seed: int, n_jobs: int | None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, MiningReport]:
    """``x``'s rows plus the hard healthy rows of ``pool``: ``(x, labels, run, report)``."""
    from hexfault.method.mining import DEFAULT_BELOW, MINED_EVIDENCE_WEIGHT, mine_hard_healthy

    idx, report = mine_hard_healthy(
        x, y, pool_x, pool_labels=pool.labels, pool_run=pool.run,
        below=DEFAULT_BELOW if below is None else below, seed=seed, n_jobs=n_jobs)
    log.info("hard healthy rows: %d of the pool's %d rows (P(healthy) < %g) added as healthy",
             report.rows_added, report.pool_rows, report.below)
    if report.rows_added == 0:
        log.warning("--healthy-pool %s: no row below P(healthy) %g; the forests train as "
                    "without a pool (and the fault state keeps evidence_weight 2)",
                    pool.source, report.below)
    elif report.rows_added > MINED_SHARE_WARN * report.pool_rows:
        log.warning("--healthy-pool %s: %d of its %d rows added (more than %.0f %%): the first "
                    "forest doubts most healthy rows, so this adds healthy walking wholesale "
                    "and the fault state weighs each decision at evidence_weight %g; a lower "
                    "--mine-below or other features may suit better", pool.source,
                    report.rows_added, report.pool_rows, 100 * MINED_SHARE_WARN,
                    MINED_EVIDENCE_WEIGHT)
    if run is None:
        run_new = None
    else:
        # Integer run codes (the loader accepts text ids too), the pool's walks after the
        # data's own, so a whole-run split never mixes a pool walk with a training run (a
        # pool without a run column is one walk).
        codes = np.unique(run, return_inverse=True)[1].astype(np.int64)
        base = int(codes.max()) + 1 if codes.size else 0
        pool_run = (np.zeros(len(pool_x), dtype=np.int64) if pool.run is None
                    else np.unique(pool.run, return_inverse=True)[1].astype(np.int64))
        run_new = np.concatenate([codes, base + pool_run[idx]])
    return (np.vstack([x, pool_x[idx]]),
            np.concatenate([y, np.full(idx.size, HEALTHY, dtype=y.dtype)]), run_new, report)


def _check_mirror_features(feature_set: str) -> None:
    """Refuse ``--mirror`` on features it is not sound for."""
    if feature_set != "extended":
        raise ConfigError(
            f"--mirror needs the extended features (gait statistics in the robot's own frame); "
            f"the {feature_set!r} columns hold absolute positions, and a mirrored position is "
            "another place, not another walk"
        )


def _mirrored(x: np.ndarray, y: np.ndarray, run: np.ndarray | None, feature_set: str
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, int]]:
    """``x``'s rows plus their left-right mirror images: ``(x, labels, run, report)``."""
    from hexfault.method.mirror import mirror_rows

    _check_mirror_features(feature_set)
    xm, ym = mirror_rows(x, y, feature_columns(feature_set))
    log.info("left-right mirror: +%d rows (joint j's rows also train joint (j + 9) mod 18)",
             len(ym))
    return (np.vstack([x, xm]), np.concatenate([y, ym]),
            None if run is None else np.concatenate([run, run]), {"rows_added": int(len(ym))})


def default_linear_share(feature_set: str) -> float:
    """The linear evidence weight ``hexfault train`` uses when none is given: the measured
    :data:`~hexfault.diagnosis.model.LINEAR_SHARE` for ``extended``, 0 (off) otherwise."""
    from hexfault.diagnosis.model import LINEAR_SHARE

    return LINEAR_SHARE if feature_set == "extended" else 0.0


def _fit_diagnosis(ds: Dataset, x: np.ndarray, columns: list[str], seed: int,
                   linear_share: float = 0.0,
                   linear_gate: float | None = LINEAR_GATE,
                   linear_extra: tuple[np.ndarray, np.ndarray] | None = None,
                   mined: bool = False) -> dict[str, Any] | None:
    """The fault-state layer's model (``extra.diagnosis``), or None if the data cannot give
    one (a class with no rows): the bundle then works without novelty and evidence.
    ``mined``: the forests learnt hard healthy rows, so the stored tracker defaults weigh each
    decision at :data:`~hexfault.method.mining.MINED_EVIDENCE_WEIGHT`."""
    from hexfault.diagnosis import TrackerParams, fit_diagnosis
    from hexfault.method.mining import MINED_EVIDENCE_WEIGHT

    tracker = TrackerParams()
    if mined:
        tracker = dataclasses.replace(tracker, evidence_weight=MINED_EVIDENCE_WEIGHT)
    try:
        dm = fit_diagnosis(x, ds.labels, ds.run, list(columns),
                           params=tracker.to_dict(), seed=seed,
                           linear_share=linear_share, t=ds.t, linear_gate=linear_gate,
                           linear_extra=linear_extra)
    except ConfigError as exc:
        log.warning("no diagnosis model in this bundle: %s", exc)
        return None
    return dm.to_dict()


def _check_train_out(out: Path) -> None:
    """Refuse an unwritable bundle folder now, not after minutes of fitting; warn when an
    existing bundle will be replaced (scripts retrain into the same folder, so it is not
    refused)."""
    from hexfault.inference.bundle import check_bundle_target

    if check_bundle_target(out):
        log.warning("--out %s already holds a model bundle: it will be replaced when training "
                    "ends", out)


def _warn_paper_features_on_extended_data(ds: Dataset, feature_set: str) -> None:
    """One WARNING when the paper's features are trained on data that also has the
    ``extended`` columns (the simulator's CSVs): the default ``--features paper`` stays (the
    paper's own CSVs must train with no flag), but on such data it is rarely what is wanted."""
    if feature_set not in ("paper", "paper+physics"):
        return
    extended_only = [c for c in feature_columns("extended") if c not in PAPER_COLUMNS]
    if not all(c in ds.extra for c in extended_only):
        return
    log.warning(
        "%s has the extended feature columns, but --features %s trains on the paper's "
        "positions and slopes, which do not carry over to new walks (about 35-38 %% accuracy on "
        "unseen runs, README section 2); --features extended is what hexfault up's default "
        "model uses",
        ds.source, feature_set,
    )


def _load_pool(path: Path | None) -> Dataset | None:
    """The ``--healthy-pool`` data set (None without one). A file with a ``Label`` column
    must label every row healthy (the miner checks); one without it (a robot's own log, header
    starting with ``X``) is taken as healthy walking."""
    if path is None:
        return None
    pool = load_csv(path, labels_optional=True)
    log.info("healthy pool %s: %d rows", path, len(pool))
    return pool


def _cmd_train(args: argparse.Namespace) -> int:
    """Train TSRF on a CSV and save a model bundle."""
    _check_train_out(args.out)
    ds = _load(args)
    _warn_paper_features_on_extended_data(ds, args.features)
    res = train_bundle(
        ds,
        args.out,
        feature_set=args.features,
        seed=args.seed,
        n_estimators=args.n_estimators,
        beta=args.beta,
        alpha=args.alpha,
        max_rounds=args.max_rounds,
        sample_interval_s=args.sample_interval,
        n_jobs=args.n_jobs,
        group_validation=args.group_validation,
        augment=args.augment,
        mirror=args.mirror,
        linear_share=args.linear_evidence,
        linear_gate=args.linear_gate,
        lda_components=args.lda_components,
        healthy_pool=_load_pool(args.healthy_pool),
        mine_below=args.mine_below,
        progress=True,
    )
    aug = res["augmentation"]
    if aug is not None:
        each = min(aug["copies"], aug["donor_runs"])
        print(f"fault transplant: {aug['fault_runs']} fault runs onto {each} healthy runs each "
              f"(of {aug['donor_runs']}), {aug['rows_added']} rows added; "
              f"{aug['skipped_runs']} fault runs had no healthy rows before onset")
    mined = res["mining"]
    if mined is not None:
        print(f"hard healthy rows: {mined['rows_added']} of the pool's {mined['pool_rows']} rows "
              f"(P(healthy) < {mined['below']:g}) added as healthy"
              + ("" if mined["runs_with_rows"] is None else
                 f", from {mined['runs_with_rows']} of its {mined['pool_runs']} runs"))
    if res["mirror"] is not None:
        print(f"left-right mirror: {res['mirror']['rows_added']} rows added (joint j's rows "
              "also train joint (j + 9) mod 18)")
    print(
        f"trained TSRF on {res['n_rows']} rows ({args.features}) in {res['fit_s']:.1f} s: "
        f"train accuracy {res['train']['accuracy']:.4f}, validation gated accuracy "
        f"{res['validation']['gated_accuracy']:.4f}, theta {res['theta']:.4f} "
        f"(stage-2 share on validation {res['validation']['stage2_share']:.3f}); "
        f"bundle written to {args.out}/"
    )
    return 0


def _predict_rows(bundle: Any, ds: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pred, confidence, stage)`` of every row of ``ds`` with a loaded bundle."""
    cols = feature_columns(bundle.feature_set)
    if list(cols) != list(bundle.feature_columns):
        raise DataFormatError(
            f"the bundle's feature columns differ from this version's {bundle.feature_set!r} "
            "columns; retrain the model"
        )
    return bundle.predict(feature_matrix(ds, bundle.feature_set))


def _cmd_predict(args: argparse.Namespace) -> int:
    """Classify the rows of a CSV with a saved bundle."""
    from hexfault.inference.bundle import load_bundle

    if args.out is not None:
        check_output_file(args.out, "--out")
    bundle = load_bundle(args.model)
    ds = load_csv(args.data, labels_optional=True)
    warn_unused_columns(ds, list(bundle.feature_columns), bundle.feature_set)
    pred, conf, stage = _predict_rows(bundle, ds)
    # Echo the input rows exactly as written (the loader's line numbers pick them out).
    text = Path(args.data).read_text(encoding="utf-8-sig")
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    wanted = {int(line): k for k, line in enumerate(ds.lines)}
    out_rows: list[list[str] | None] = [None] * len(ds)
    for row in reader:
        k = wanted.get(reader.line_num)
        if k is not None:
            out_rows[k] = row
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*header, *PREDICTION_COLUMNS])
    for k, row in enumerate(out_rows):
        assert row is not None
        w.writerow([*row, int(pred[k]), repr(float(conf[k])), int(stage[k])])
    if args.out is None:
        sys.stdout.write(buf.getvalue())
    else:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(buf.getvalue(), encoding="utf-8")
        agree = (f"agreement with the Label column {float(np.mean(pred == ds.labels)):.4f}"
                 if ds.labelled else "no Label column")
        print(
            f"predicted {len(ds)} rows -> {args.out} ({agree}; stage 2 answered "
            f"{np.mean(stage == 2):.3f})",
            file=sys.stderr,
        )
    return 0


# ------------------------------------------------------------------------------ demo
def _cmd_demo(args: argparse.Namespace) -> int:
    """Generate synthetic data, benchmark the six models, train and use a bundle."""
    from hexfault.inference.bundle import load_bundle
    from hexfault.method.report import text_table, write_report
    from hexfault.method.synthetic import generate

    out = Path(args.out)
    print(
        "hexfault demo: SYNTHETIC kinematic stand-in data (not MuJoCo, not a real robot); "
        f"writing to {out}/",
        flush=True,
    )
    ds = generate(runs_per_class=args.runs_per_class, duration_s=args.duration, seed=args.seed)
    data_path = write_csv(out / "runs.csv", ds)
    ds = load_csv(data_path)
    print(f"1/4 generated {len(ds)} rows, {np.unique(ds.run).size} runs -> {data_path}", flush=True)
    results = run_benchmark(
        ds,
        protocols=list(PROTOCOLS),
        seeds=[args.seed],
        n_estimators=args.n_estimators,
        progress=True,
    )
    write_report(results, out / "report")
    print("2/4 benchmark (all protocols):")
    print(text_table(results), flush=True)
    res = train_bundle(ds, out / "model", seed=args.seed, n_estimators=args.n_estimators)
    print(
        f"3/4 trained TSRF bundle -> {out / 'model'}/ (theta {res['theta']:.3f}, "
        f"validation gated accuracy {res['validation']['gated_accuracy']:.4f})",
        flush=True,
    )
    new = generate(runs_per_class=1, duration_s=args.duration, seed=args.seed + 1000)
    new_path = write_csv(out / "new_runs.csv", new)
    new = load_csv(new_path)
    bundle = load_bundle(out / "model")
    pred, _, stage = _predict_rows(bundle, new)
    print(
        f"4/4 bundle on {len(new)} rows of new runs ({new_path}): accuracy "
        f"{np.mean(pred == new.labels):.4f}, stage 2 answered {np.mean(stage == 2):.3f}"
    )
    print(f"report: {out / 'report' / 'results.md'}")
    return 0


# ------------------------------------------------------------------------------ registration
class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` only for real defaults.

    A ``None`` default means "computed at run time" (stdout, the t column's step, one job);
    those options say what happens in their own help text, so ``(default: None)`` would only
    contradict it. On/off switches (``default: False``) are off unless given, which needs no
    saying.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``benchmark``, ``train``, ``predict`` and ``demo`` to the ``hexfault`` command."""
    fmt = _DefaultsFormatter
    tsrf = _tsrf_defaults()

    p = subparsers.add_parser(
        "benchmark",
        help="reproduce the paper's Tables 2-3 and Figures 3-4 on a CSV",
        description=(
            "Fit LR, KNN, DT, SGRF, PFRF and TSRF (each behind [-1, 1] scaling fitted on the "
            "training split) under one or more split protocols and seeds, print train/test "
            "accuracy, macro one-vs-rest sensitivity/specificity and binary detection "
            "sensitivity/specificity (mean +- std over seeds), and write results.json, "
            "results.md and PNG figures to --out."
        ),
        formatter_class=fmt,
    )
    _add_data_flags(p)
    p.add_argument(
        "--protocol",
        default="random",
        help="random (stratified 4:1 rows, the paper's), temporal (first 80%% of each run "
        "trains), group (whole runs held out), a comma list, or all",
    )
    p.add_argument("--out", type=Path, default=Path("report"), help="output folder")
    p.add_argument("--seeds", default="0", help="comma-separated seeds, e.g. 0,1,2")
    p.add_argument("--features", choices=FEATURE_SETS, default="paper", help="feature set")
    p.add_argument("--models", default=",".join(MODEL_NAMES), help="comma list of models")
    p.add_argument(
        "--n-estimators", type=positive_int, default=tsrf["n_estimators"],
        help="trees per forest (SGRF, PFRF and each TSRF forest)",
    )
    p.add_argument(
        "--n-jobs", type=int, default=None,
        help="parallel jobs for forests and KNN (default: 1; -1 = every core)",
    )
    p.add_argument(
        "--tsrf-group-validation",
        action="store_true",
        help="TSRF's internal validation split and out-of-fold folds hold out whole runs "
        "(theta then reflects the stage-2 load on new runs; needs a run column)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_benchmark)

    p = subparsers.add_parser(
        "train",
        help="train TSRF and save a model bundle",
        description=(
            "Train the Two-Stage Random Forest on every row of --data and save a model bundle "
            "(no pickle) that the stage-1/stage-2 services load. The sample interval is taken "
            "from the t column (or --sample-interval); a file without t (like the paper's "
            "published log) trains too, and the bundle records the interval as unknown."
        ),
        formatter_class=fmt,
    )
    _add_data_flags(p)
    p.add_argument("--out", type=Path, required=True, help="bundle folder to write")
    p.add_argument("--features", choices=FEATURE_SETS, default="paper", help="feature set")
    p.add_argument("--seed", type=non_negative_int, default=0, help="random seed (>= 0)")
    p.add_argument(
        "--n-estimators", type=positive_int, default=tsrf["n_estimators"],
        help="trees per forest (stage 1, the out-of-fold forests and stage 2)",
    )
    p.add_argument(
        "--beta", type=open_unit_float, default=tsrf["beta"],
        help="target share of samples sent to stage 2, in (0, 1)",
    )
    p.add_argument(
        "--alpha", type=non_negative_float, default=tsrf["alpha"],
        help="feedback sharpness: a misclassified training sample is exp(alpha) times likelier "
        "to be resampled in the next round (0: no emphasis)",
    )
    p.add_argument(
        "--max-rounds", type=non_negative_int, default=tsrf["max_rounds"],
        help="feedback rounds after round 0 (0 disables feedback); the round with the best "
        "validation score is kept",
    )
    p.add_argument(
        "--sample-interval",
        type=float,
        default=None,
        help="sample interval, s (default: the median step of the t column within runs; "
        "without t it is recorded as unknown, and the live featurizer then needs "
        "--sample-interval)",
    )
    p.add_argument(
        "--n-jobs", type=int, default=None,
        help="parallel jobs for the forests (default: 1; -1 = every core)",
    )
    val = p.add_mutually_exclusive_group()
    val.add_argument(
        "--group-validation",
        dest="group_validation", action="store_const", const=True, default=None,
        help="require whole-run validation (an error without a run column). Default: whole "
        "held-out runs calibrate theta and stage 2 whenever the data has a run column (the "
        "stage-2 share on new walks is then at or below beta: 2.7 %% for beta 0.1 in "
        "benchmarks/results/diagnosis.json), else stratified rows",
    )
    val.add_argument(
        "--row-validation",
        dest="group_validation", action="store_const", const=False,
        help="calibrate theta on a stratified 20 %% of the rows of the training runs (the "
        "paper's split; the stage-2 share on new walks is then well above beta)",
    )
    p.add_argument(
        "--augment", type=non_negative_int, default=0, metavar="K",
        help="fault transplant: add each mid-walk fault run's signature (its faulty rows minus "
        "its own rows before onset) to K of the data's all-healthy runs, every 3rd row per "
        "copy, rows within 1.5 s of onset left out. Needs --features extended and run and t "
        "columns. 0 = off. More walks declared and sooner, but more false declarations "
        "(README section 7); see docs/method.md#fault-transplant",
    )
    p.add_argument(
        "--healthy-pool", type=Path, default=None, metavar="CSV",
        help="hard healthy rows: a CSV of healthy walking only (the same format and feature "
        "columns; without a Label column it is taken as healthy), e.g. hexfault simulate "
        "--healthy-only or logged hours of healthy robots. A first forest (100 trees) on --data "
        "scores every row, and the rows whose P(healthy) is below --mine-below are added to "
        "the forests' healthy rows: the bursts that become false faults. The bundle's fault "
        "state then weighs each decision at evidence_weight 3 instead of 2. For 10 or more "
        "runs per class (docs/method.md#hard-healthy-rows)",
    )
    p.add_argument(
        "--mine-below", type=float, default=None, metavar="P",
        help="with --healthy-pool: keep pool rows whose P(healthy) is below P, 0 < P <= 1 "
        "(default 0.5, chosen on the tuning seeds against 0.3 and 0.7)",
    )
    p.add_argument(
        "--mirror", action="store_true",
        help="also train the forests and the linear evidence model on the left-right mirror "
        "image of every row: the robot is symmetric, so a walk with joint j paused, mirrored, "
        "is a walk with joint (j + 9) mod 18 paused (L1<->R1, L2<->R2, L3<->R3). Doubles the "
        "fault data without a new run, for about twice the fit time. Off by default: use it "
        "for a robot whose two sides are built alike. Needs --features extended "
        "(docs/method.md#mirror)",
    )
    p.add_argument(
        "--lda-components", type=non_negative_int, default=0, metavar="K",
        help="let both forests also split on K linear discriminant directions of the "
        "features (a shrunk LDA of TSRF's training split, not of the runs held out for "
        "theta; at most 18 for 19 classes). 0 = the "
        "paper's TSRF. With --features extended and few runs per class it names more "
        "faults and more of the decisions right (README section 7; "
        "docs/method.md#discriminant-directions)",
    )
    p.add_argument(
        "--linear-evidence", type=unit_float, default=None, metavar="S",
        help="weight S (0..1) of a logistic regression on the same rows in the fault state's "
        "evidence, (1-S)*P1 + S*P_lin, used on steady walks only (--linear-gate); the "
        "published decisions stay TSRF's. Default: 0.5 with --features extended, 0 (off) "
        "with the paper's features; 0 switches it off (README section 7; "
        "docs/diagnosis.md#linear-evidence)",
    )
    p.add_argument(
        "--linear-gate", type=positive_or_off, default=LINEAR_GATE, metavar="G",
        help="the linear evidence counts only while the walk is steady, i.e. while its "
        "regularity score (the median cycle-to-cycle change of mean roll, pitch and height "
        "over 10 s, 1.0 = the typical healthy training walk) is below G; 'off' = always. "
        "Needs --features extended and run and t columns "
        "(docs/diagnosis.md#regularity-gate)",
    )
    p.set_defaults(func=_cmd_train)

    p = subparsers.add_parser(
        "predict",
        help="classify CSV rows with a saved bundle",
        description=(
            "Load a model bundle (checked: schema, version, file hashes) and classify every "
            "row of --data. Output: the input rows with predicted, confidence (probability of "
            "the answering stage) and stage (1 or 2) columns, to --out or stdout."
        ),
        formatter_class=fmt,
    )
    p.add_argument("--model", type=Path, required=True, help="bundle folder")
    p.add_argument("--data", type=Path, required=True,
                   help="CSV in the paper's format; the Label column may be left out (rows "
                   "to classify, e.g. a robot's own log: the header then starts with X)")
    p.add_argument("--out", type=Path, default=None, help="output CSV (default: stdout)")
    p.set_defaults(func=_cmd_predict)

    p = subparsers.add_parser(
        "demo",
        help="synthetic data -> benchmark -> bundle -> predict, in about a minute",
        description=(
            "Generate a small SYNTHETIC dataset in the paper's format (a seeded kinematic "
            "stand-in, not MuJoCo), run the benchmark under all protocols, train and save a "
            "TSRF bundle, and classify new synthetic runs with it."
        ),
        formatter_class=fmt,
    )
    p.add_argument("--out", type=Path, default=DEMO_DIR, help="output folder")
    p.add_argument("--seed", type=non_negative_int, default=0, help="random seed (>= 0)")
    p.add_argument("--runs-per-class", type=positive_int, default=4, help="runs per class")
    p.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    p.add_argument("--n-estimators", type=positive_int, default=30, help="trees per forest")
    p.set_defaults(func=_cmd_demo)
