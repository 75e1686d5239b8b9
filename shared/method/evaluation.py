"""Metrics, split protocols and the six-model benchmark behind ``hexfault benchmark``.

Metrics (all computed over the 19 classes of :data:`hexfault.vocab.CLASSES`)
------------------------------------------------------------------------------
- ``accuracy``: share of rows whose predicted class is the true class.
- ``sensitivity`` / ``specificity``: *macro averages of one-vs-rest* over the classes present in
  the evaluated rows: for class ``c``, sensitivity ``TP/(TP+FN)`` (= recall of ``c``) and
  specificity ``TN/(TN+FP)`` (rows not of ``c`` not called ``c``). This is how the paper's
  19-class "sensitivity" and "specificity" are read here; the macro specificity of a 19-class
  problem is high almost by construction (each class is a small minority).
- ``detection_sensitivity`` / ``detection_specificity``: binary *detection* (healthy vs any
  fault): share of faulty rows called faulty (any joint), share of healthy rows called healthy.
- ``per_class_recall``: recall of every class (the paper's per-joint accuracy, Figure 4).
- ``confusion``: 19 x 19 counts, rows = true class, columns = predicted, in CLASSES order.

Protocols
---------
- ``random``: stratified 4:1 split of rows (the paper's). Neighbouring samples of one run are
  nearly identical, so a random split puts near-copies of test rows into training: it measures
  interpolation inside runs already seen, not generalisation to a new walk.
- ``temporal``: the first 80 % of every run (by ``t``, else file order) trains, the last 20 %
  tests. Only the rows at the cut are neighbours.
- ``group``: whole runs are held out (20 % of each class's runs, at least one, chosen by seed);
  a class with a single run stays in training and is absent from the test split (reported).
  A run's class is its fault label (rows before a fault's onset are labelled -1 in simulator
  data; a run with no faulty row is a healthy run).
"""

from __future__ import annotations

import datetime as _dt
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.model_selection import train_test_split

from hexfault.errors import ConfigError, DataFormatError
from hexfault.features.paper import PAPER_COLUMNS, PHYSICS_COLUMNS, feature_columns
from hexfault.method.baselines import MODEL_NAMES, make_model
from hexfault.method.dataset import Dataset, feature_matrix
from hexfault.progress import Progress
from hexfault.provenance import machine_info
from hexfault.vocab import CLASSES, HEALTHY

log = logging.getLogger("hexfault.method.evaluation")

PROTOCOLS: tuple[str, ...] = ("random", "temporal", "group")
TEST_FRACTION = 0.2
FOREST_MODELS = ("SGRF", "PFRF", "TSRF")
SUMMARY_METRICS = (
    "accuracy",
    "sensitivity",
    "specificity",
    "detection_sensitivity",
    "detection_specificity",
)


def confusion(
    y_true: np.ndarray, y_pred: np.ndarray, classes: Sequence[int] = CLASSES
) -> np.ndarray:
    """``(k, k)`` int64 counts, rows true class, columns predicted, in ``classes`` order."""
    cls = np.asarray(classes)
    k = cls.size
    ti = np.searchsorted(cls, y_true)
    pi = np.searchsorted(cls, y_pred)
    if np.any(cls[np.clip(ti, 0, k - 1)] != y_true) or np.any(cls[np.clip(pi, 0, k - 1)] != y_pred):
        raise ValueError("labels outside the class list")
    m = np.zeros((k, k), dtype=np.int64)
    np.add.at(m, (ti, pi), 1)
    return m


def metrics(
    y_true: np.ndarray, y_pred: np.ndarray, classes: Sequence[int] = CLASSES
) -> dict[str, Any]:
    """All metrics of the module docstring for one set of predictions."""
    y_true = np.asarray(y_true, dtype=np.int64)
    y_pred = np.asarray(y_pred, dtype=np.int64)
    if y_true.shape != y_pred.shape or y_true.ndim != 1 or y_true.size == 0:
        raise ValueError("y_true and y_pred must be equal-length non-empty 1-D arrays")
    cm = confusion(y_true, y_pred, classes)
    n = cm.sum()
    tp = np.diag(cm).astype(float)
    fn = cm.sum(axis=1) - tp
    fp = cm.sum(axis=0) - tp
    tn = n - tp - fn - fp
    present = cm.sum(axis=1) > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        sens = tp / (tp + fn)
        spec = tn / (tn + fp)
    fault_true = y_true != HEALTHY
    fault_pred = y_pred != HEALTHY
    det_sens = float(np.mean(fault_pred[fault_true])) if fault_true.any() else float("nan")
    det_spec = float(np.mean(~fault_pred[~fault_true])) if (~fault_true).any() else float("nan")
    return {
        "n": int(n),
        "accuracy": float(tp.sum() / n),
        "sensitivity": float(np.mean(sens[present])),
        "specificity": float(np.mean(spec[present])),
        "detection_sensitivity": det_sens,
        "detection_specificity": det_spec,
        "per_class_recall": {
            str(int(c)): (float(sens[i]) if present[i] else None) for i, c in enumerate(classes)
        },
        "classes_absent": [int(c) for c, p in zip(classes, present, strict=True) if not p],
        "confusion": cm.tolist(),
    }


# ------------------------------------------------------------------------------ protocols
@dataclass(frozen=True)
class Split:
    """Row indices of one train/test split and a note on how it was made."""

    train: np.ndarray
    test: np.ndarray
    note: str = ""


def _run_ids(ds: Dataset) -> tuple[np.ndarray, str]:
    """Run id per row; without a run column, runs = maximal blocks of equal consecutive labels."""
    if ds.run is not None:
        return ds.run, "run column"
    change = np.concatenate([[0], np.cumsum(np.diff(ds.labels) != 0)])
    return change, "no run column: runs recovered as blocks of consecutive equal labels"


def split(ds: Dataset, protocol: str, seed: int = 0) -> Split:
    """Train/test row indices of ``ds`` under ``protocol`` (see module docstring)."""
    n = len(ds)
    idx = np.arange(n)
    if protocol == "random":
        counts = np.bincount(ds.labels - HEALTHY)
        strat = ds.labels if counts[counts > 0].min() >= 2 else None
        tr, te = train_test_split(idx, test_size=TEST_FRACTION, stratify=strat, random_state=seed)
        return Split(np.sort(tr), np.sort(te), "stratified 4:1 row split")
    if protocol == "temporal":
        runs, how = _run_ids(ds)
        if ds.t is None and not ds.in_time_order:
            raise DataFormatError(
                f"{ds.source}: temporal protocol needs rows in time order or a t column; the "
                "rows are not in time order and there is no t (try --reorder, which recovers "
                "the order by chaining positions and makes the chains runs)"
            )
        train_mask = np.zeros(n, dtype=bool)
        for r in np.unique(runs):
            rows = np.nonzero(runs == r)[0]
            if ds.t is not None:
                rows = rows[np.argsort(ds.t[rows], kind="stable")]
            k = int(np.floor((1.0 - TEST_FRACTION) * rows.size))
            train_mask[rows[:k]] = True
        order = "t" if ds.t is not None else "file order"
        return Split(idx[train_mask], idx[~train_mask], f"first 80% of each run by {order}; {how}")
    if protocol == "group":
        if ds.run is None:
            raise DataFormatError(f"{ds.source}: group protocol needs a run column")
        rng = np.random.default_rng(seed)
        runs = ds.run
        uniq, inverse = np.unique(runs, return_inverse=True)
        # A run's class is its fault (a faulty run is labelled -1 before the fault's onset).
        run_label = np.array(
            [
                int(ds.labels[inverse == g].max()) if np.any(ds.labels[inverse == g] >= 0) else -1
                for g in range(uniq.size)
            ]
        )
        test_runs: list[Any] = []
        single: list[int] = []
        for c in np.unique(run_label):
            rs = uniq[run_label == c]
            if rs.size < 2:
                single.append(int(c))
                continue
            k = max(1, int(round(TEST_FRACTION * rs.size)))
            test_runs.extend(rng.choice(rs, size=k, replace=False).tolist())
        test_mask = np.isin(runs, np.array(test_runs))
        note = f"{len(test_runs)} of {uniq.size} runs held out"
        if single:
            note += f"; classes with one run kept in training only: {single}"
        return Split(idx[~test_mask], idx[test_mask], note)
    raise ConfigError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")


# ------------------------------------------------------------------------------ benchmark


def pfrf_input(ds: Dataset, feature_set: str, x: np.ndarray) -> np.ndarray:
    """PFRF's raw input: the nine paper columns first (its pipeline appends the physics
    features computed from them), then the feature set's columns that are neither paper nor
    physics columns. For ``paper`` and ``paper+physics`` this is just the paper block."""
    if feature_set == "paper":
        return x
    cols = feature_columns(feature_set)
    keep = [j for j, c in enumerate(cols) if c not in PAPER_COLUMNS and c not in PHYSICS_COLUMNS]
    return np.hstack([ds.paper, x[:, keep]])


def _model_params(name: str, n_estimators: int | None, n_jobs: int | None) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if name in FOREST_MODELS and n_estimators is not None:
        params["n_estimators"] = n_estimators
    if name in FOREST_MODELS or name == "KNN":
        params["n_jobs"] = n_jobs
    return params


def _mean_std(values: list[float]) -> dict[str, float | None]:
    arr = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"mean": None, "std": None}
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0}


def run_benchmark(
    ds: Dataset,
    *,
    protocols: Sequence[str] = ("random",),
    seeds: Sequence[int] = (0,),
    feature_set: str = "paper",
    models: Sequence[str] = MODEL_NAMES,
    n_estimators: int | None = None,
    n_jobs: int | None = None,
    progress: bool = True,
    tsrf_group_validation: bool = False,
) -> dict[str, Any]:
    """Fit and score every model under every protocol and seed; return the results dict.

    The dict has ``data``, ``config``, ``machine`` and per protocol ``runs`` (one entry per
    seed and model with train and test metrics and fit time) and ``summary`` (mean and std over
    seeds of :data:`SUMMARY_METRICS`, mean per-class recall, confusion summed over seeds).
    ``tsrf_group_validation`` passes the run ids of the training rows to TSRF, so its internal
    validation split and out-of-fold folds hold out whole runs (needs a run column).
    """
    if tsrf_group_validation and ds.run is None:
        raise DataFormatError(f"{ds.source}: TSRF group validation needs a run column")
    for p in protocols:
        if p not in PROTOCOLS:
            raise ConfigError(f"unknown protocol {p!r}; choose from {', '.join(PROTOCOLS)}")
    for m in models:
        if m not in MODEL_NAMES:
            raise ConfigError(f"unknown model {m!r}; choose from {', '.join(MODEL_NAMES)}")
    if not seeds:
        raise ConfigError("need at least one seed")
    x = feature_matrix(ds, feature_set)
    cols = feature_columns(feature_set)
    x_pfrf = pfrf_input(ds, feature_set, x)
    y = ds.labels
    results: dict[str, Any] = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "data": {
            "source": ds.source,
            "sha256": ds.sha256,
            "n_rows": len(ds),
            "n_runs": None if ds.run is None else int(np.unique(ds.run).size),
            "class_counts": {str(int(c)): int(np.count_nonzero(y == c)) for c in CLASSES},
            "dropped_boundary_lines": ds.dropped_lines,
            "boundary_rows_kept": len(ds.boundary_lines),
            "in_time_order": ds.in_time_order,
        },
        "config": {
            "feature_set": feature_set,
            "feature_columns": cols,
            "models": list(models),
            "seeds": [int(s) for s in seeds],
            "protocols": list(protocols),
            "n_estimators": n_estimators,
            "tsrf_group_validation": tsrf_group_validation,
            "test_fraction": TEST_FRACTION,
            "pfrf_note": (
                "PFRF = random forest on the nine paper columns, the five physics features "
                "(appended inside its pipeline) and any other non-paper, non-physics columns "
                "of the feature set"
            ),
        },
        "machine": machine_info(),
        "protocols": {},
    }
    total = len(protocols) * len(seeds) * len(models)
    with Progress(total, "benchmark", enabled=progress) as bar:
        for proto in protocols:
            per_run: list[dict[str, Any]] = []
            notes: list[str] = []
            for seed in seeds:
                sp = split(ds, proto, int(seed))
                notes.append(sp.note)
                if sp.test.size == 0 or sp.train.size == 0:
                    raise DataFormatError(f"protocol {proto!r} gave an empty split ({sp.note})")
                for name in models:
                    model = make_model(
                        name, random_state=int(seed), **_model_params(name, n_estimators, n_jobs)
                    )
                    t0 = time.perf_counter()
                    xm = x_pfrf if name == "PFRF" else x
                    fit_params: dict[str, Any] = {}
                    if name == "TSRF" and tsrf_group_validation:
                        assert ds.run is not None
                        fit_params["clf__groups"] = ds.run[sp.train]
                    try:
                        model.fit(xm[sp.train], y[sp.train], **fit_params)
                    except ValueError as exc:
                        # Too little data for a model (e.g. a class with one row) is a data
                        # problem, reported as such rather than as a traceback.
                        raise DataFormatError(
                            f"{name} cannot be fitted on the {proto!r} training split "
                            f"(seed {seed}, {sp.train.size} rows): {exc}"
                        ) from exc
                    fit_s = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    pred_te = model.predict(xm[sp.test])
                    pred_s = time.perf_counter() - t0
                    pred_tr = model.predict(xm[sp.train])
                    entry: dict[str, Any] = {
                        "seed": int(seed),
                        "model": name,
                        "n_train": int(sp.train.size),
                        "n_test": int(sp.test.size),
                        "fit_s": fit_s,
                        "predict_test_s": pred_s,
                        "train": metrics(y[sp.train], pred_tr),
                        "test": metrics(y[sp.test], pred_te),
                    }
                    clf = model.steps[-1][1]
                    if name == "TSRF":
                        xs = model[:-1].transform(x[sp.test])
                        _, _, stage = clf.predict_gated(xs)
                        yt = y[sp.test]
                        p1 = clf.stage1_proba(xs)
                        pred1 = clf.classes_[p1.argmax(axis=1)]
                        low = stage == 2
                        pred2_low = (
                            clf.classes_[clf.stage2_proba(xs[low], p1[low]).argmax(axis=1)]
                            if low.any()
                            else np.empty(0, dtype=yt.dtype)
                        )
                        entry["tsrf"] = {
                            "theta": float(clf.theta_),
                            "beta": float(clf.beta),
                            "stage2_share_test": float(np.mean(low)),
                            # What stage 2 adds: accuracy of stage 1 alone, and of each stage
                            # on the rows the gate sends to stage 2.
                            "stage1_only_test_accuracy": float(np.mean(pred1 == yt)),
                            "low_conf_stage1_accuracy": (
                                float(np.mean(pred1[low] == yt[low])) if low.any() else None
                            ),
                            "low_conf_stage2_accuracy": (
                                float(np.mean(pred2_low == yt[low])) if low.any() else None
                            ),
                            "stage2_share_val": float(clf.stage2_share_val_),
                            "best_round": int(clf.best_round_),
                            "validation_split": clf.validation_split_,
                            "history": clf.history_,
                        }
                    per_run.append(entry)
                    log.debug("%s seed %s %s: test acc %.4f", proto, seed, name,
                              entry["test"]["accuracy"])
                    bar.update(1)
            results["protocols"][proto] = {
                "split_note": notes[0] if len(set(notes)) == 1 else notes,
                "runs": per_run,
                "summary": _summarise(per_run, models),
            }
    return results


def _summarise(per_run: list[dict[str, Any]], models: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in models:
        entries = [e for e in per_run if e["model"] == name]
        s: dict[str, Any] = {"train": {}, "test": {}}
        for part in ("train", "test"):
            for m in SUMMARY_METRICS:
                s[part][m] = _mean_std([e[part][m] for e in entries])
        s["per_class_recall"] = {
            str(c): _mean_std([e["test"]["per_class_recall"][str(c)] for e in entries])["mean"]
            for c in CLASSES
        }
        s["confusion"] = np.sum([e["test"]["confusion"] for e in entries], axis=0).tolist()
        s["fit_s"] = _mean_std([e["fit_s"] for e in entries])
        if name == "TSRF":
            s["theta"] = _mean_std([e["tsrf"]["theta"] for e in entries])
            for key in (
                "stage2_share_test",
                "stage1_only_test_accuracy",
                "low_conf_stage1_accuracy",
                "low_conf_stage2_accuracy",
            ):
                s[key] = _mean_std([e["tsrf"][key] for e in entries])
        out[name] = s
    return out
