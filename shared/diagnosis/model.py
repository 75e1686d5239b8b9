"""What the fault-state layer learns from the training data, stored in the model bundle.

:class:`DiagnosisModel` holds three things, fitted by :func:`fit_diagnosis` on the raw
training features and stored as plain JSON in the bundle manifest
(``extra.diagnosis``, so the bundle's content hash covers it):

- **the healthy reference**: mean and standard deviation of every feature over healthy rows.
  :meth:`DiagnosisModel.explain` ranks the features of a window by ``z = (x - mean) / std``
  and, for the gait harmonics (``<signal>_h<k>{c,s}``), reconstructs the signal's deviation
  over one gait cycle from the harmonic differences and names the gait phase (0..1) where it
  peaks;
- **the novelty detector**: features standardised, projected on their first ``n_components``
  principal axes, and the Mahalanobis distance (pooled within-class covariance, shrunk) to
  the nearest of the 19 class means. :meth:`DiagnosisModel.novelty` divides it by the 99.9th
  percentile of the same distance on *held-out* healthy runs (runs the projection never saw),
  so 1.0 is "as unusual as the rarest healthy window in a thousand";
- **the class prior** of the training rows (the forest's implicit prior), stored for reference:
  the tracker does not divide it out (that tripled the false declarations on the tuning
  seeds, see ``docs/diagnosis.md``);
- **the linear evidence model** (``linear_share`` > 0; ``hexfault train`` fits it by default
  with the ``extended`` features, at :data:`LINEAR_SHARE`): a
  multinomial logistic regression on the standardised features of the same rows.
  :meth:`DiagnosisModel.evidence` gives the tracker ``(1 - s) * P1 + s * P_lin`` instead of
  the forest's ``P1`` alone: the linear model extrapolates to walks unlike the training
  walks, where a forest falls back to "healthy", and the forest keeps the linear model's
  over-confident calls on healthy walks in check (measured:
  ``benchmarks/results/measurements.md#linear-evidence``). The published per-sample
  decisions stay the forest's. With a **regularity gate** (``regularity_ref``, fitted with
  the linear model from version 4 on) the blend is used only while the walk is steady
  (:mod:`hexfault.diagnosis.regularity` score below ``linear_gate``) and the row is not
  novel (novelty below ``linear_novelty_max``): the linear model's false declarations came
  from walks on rough ground, its gains from walks on flat ground, and on fault modes it was
  never trained on it named joints where the forest said "unknown";
- **the change detector** (:mod:`hexfault.diagnosis.change`): the within-walk covariance of
  the projected features on healthy training walks and the calibrated scale of the change
  score, so the state can notice a walk that moved away from its own recent past (used when
  the tracker's ``change_weight`` > 0).

Plus the tracker's parameters (:class:`~hexfault.diagnosis.tracker.TrackerParams`), so the
bundle says how its state machine was tuned.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexfault.diagnosis.change import (
    CHANGE_BASELINE_S,
    CHANGE_MIN_BASELINE_S,
    CHANGE_MIN_HEALTHY_RUNS,
    CHANGE_QUANTILE,
    CHANGE_RECENT_S,
    change_scores,
)
from hexfault.diagnosis.regularity import (
    LINEAR_GATE,
    LINEAR_NOVELTY_MAX,
    REGULARITY_FEATURES,
    RegularityMeter,
    feature_index,
    fit_reference,
    valid_reference,
)
from hexfault.errors import BundleError, ConfigError
from hexfault.vocab import HEALTHY, N_JOINTS

DIAGNOSIS_VERSION = 4
"""Version of the ``extra.diagnosis`` map in a bundle manifest (2 added the optional linear
evidence model, 3 the optional change detector, 4 the optional regularity gate of the linear
evidence; older maps still load, without them: a version-2/3 linear model stays ungated)."""

READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3, 4)
"""``extra.diagnosis`` versions this hexfault reads."""

LINEAR_SHARE = 0.5
"""The default weight ``s`` of the linear evidence model with the ``extended`` features
(``hexfault train --linear-evidence``), gated by the walk's regularity and the row's novelty
(:mod:`hexfault.diagnosis.regularity`). Chosen on the tuning seeds: ungated, 0.3 was the most
that stayed quiet on 4.9 healthy hours and still made 1-2 false declarations in 10 robot-hours
of the evaluation seeds; gated, 0.5 declared every locked walk of the tuning seeds right with
none in 9.8 h (``benchmarks/results/measurements.md#regularity-gate``)."""

NOVELTY_QUANTILE = 0.999
"""Quantile of held-out healthy distances that novelty 1.0 stands for."""

log = logging.getLogger(__name__)
_HARMONIC = re.compile(r"^(?P<signal>.+)_h(?P<k>[1-9])(?P<cs>[cs])$")
_PHASES = np.linspace(0.0, 1.0, 100, endpoint=False)


@dataclass
class DiagnosisModel:
    """Healthy reference, novelty detector and prior (see the module docstring)."""

    columns: list[str]
    healthy_mean: np.ndarray
    healthy_std: np.ndarray
    center: np.ndarray
    spread: np.ndarray
    components: np.ndarray  # (d, k)
    class_means: np.ndarray  # (19, k)
    precision: np.ndarray  # (k, k)
    distance_scale: float
    prior: np.ndarray  # (19,)
    params: dict[str, float]
    linear_mean: np.ndarray | None = None  # (d,) standardisation of the linear model
    linear_scale: np.ndarray | None = None  # (d,)
    linear_coef: np.ndarray | None = None  # (19, d)
    linear_intercept: np.ndarray | None = None  # (19,)
    linear_share: float = 0.0
    change_precision: np.ndarray | None = None  # (k, k) within-walk, projected features
    change_scale: float = 1.0
    change_recent_s: float = CHANGE_RECENT_S
    change_baseline_s: float = CHANGE_BASELINE_S
    change_min_baseline_s: float = CHANGE_MIN_BASELINE_S
    regularity_ref: np.ndarray | None = None  # (3,) healthy median cycle-to-cycle change
    linear_gate: float = LINEAR_GATE
    linear_novelty_max: float = LINEAR_NOVELTY_MAX

    def __post_init__(self) -> None:
        d = len(self.columns)
        k = self.components.shape[1] if self.components.ndim == 2 else -1
        shapes = {
            "healthy_mean": (self.healthy_mean.shape, (d,)),
            "healthy_std": (self.healthy_std.shape, (d,)),
            "center": (self.center.shape, (d,)),
            "spread": (self.spread.shape, (d,)),
            "components": (self.components.shape, (d, k)),
            "class_means": (self.class_means.shape, (N_JOINTS + 1, k)),
            "precision": (self.precision.shape, (k, k)),
            "prior": (self.prior.shape, (N_JOINTS + 1,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise BundleError(f"diagnosis model: {name} has shape {got}, expected {want}")
            if not np.all(np.isfinite(getattr(self, name))):
                raise BundleError(f"diagnosis model: {name} has non-finite values")
        if not (math.isfinite(self.distance_scale) and self.distance_scale > 0):
            raise BundleError("diagnosis model: distance_scale must be a positive number")
        self._check_linear(d)
        self._check_change(k)
        self._check_regularity()
        self._proj = self.components / self.spread[:, None]
        self._offset = (self.center / self.spread) @ self.components
        self._harm = self._harmonic_index()

    def _check_linear(self, d: int) -> None:
        parts = (self.linear_mean, self.linear_scale, self.linear_coef, self.linear_intercept)
        if not (math.isfinite(self.linear_share) and 0.0 <= self.linear_share <= 1.0):
            raise BundleError(f"diagnosis model: linear_share must be in [0, 1], got "
                              f"{self.linear_share}")
        if all(a is None for a in parts):
            if self.linear_share > 0:
                raise BundleError("diagnosis model: linear_share > 0 but no linear model")
            return
        want = {"linear_mean": (d,), "linear_scale": (d,), "linear_coef": (N_JOINTS + 1, d),
                "linear_intercept": (N_JOINTS + 1,)}
        for name, shape in want.items():
            a = getattr(self, name)
            if a is None or a.shape != shape:
                raise BundleError(f"diagnosis model: {name} has shape "
                                  f"{None if a is None else a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise BundleError(f"diagnosis model: {name} has non-finite values")
        if np.any(self.linear_scale <= 0):
            raise BundleError("diagnosis model: linear_scale must be positive")
        # Folded once: logits = x @ W + b with the standardisation inside W and b. Both in C
        # order whatever the layout they came in (scikit-learn's coef_ or a loaded list): a
        # BLAS product may sum in another order for another layout, and the fitted model
        # and its round trip through the manifest must give the same bits.
        w = np.ascontiguousarray(self.linear_coef / self.linear_scale[None, :])
        self._lin_w = np.ascontiguousarray(w.T)
        self._lin_b = self.linear_intercept - w @ self.linear_mean

    def _check_change(self, k: int) -> None:
        if self.change_precision is None:
            return
        if self.change_precision.shape != (k, k):
            raise BundleError(f"diagnosis model: change precision has shape "
                              f"{self.change_precision.shape}, expected {(k, k)}")
        if not np.all(np.isfinite(self.change_precision)):
            raise BundleError("diagnosis model: change precision has non-finite values")
        self._check_positive("change_scale", "change_recent_s", "change_baseline_s",
                             "change_min_baseline_s")

    def _check_positive(self, *names: str) -> None:
        for name in names:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise BundleError(f"diagnosis model: {name} must be a positive number, got {v}")

    def _check_regularity(self) -> None:
        self._reg_index: list[int] | None = None
        if self.regularity_ref is None:
            return
        idx = feature_index(self.columns)
        if idx is None:
            raise BundleError(f"diagnosis model: a regularity gate needs the columns "
                              f"{', '.join(REGULARITY_FEATURES)}")
        if not valid_reference(self.regularity_ref):
            raise BundleError(f"diagnosis model: regularity_ref must be "
                              f"{len(REGULARITY_FEATURES)} positive numbers, got "
                              f"{self.regularity_ref.tolist()}")
        self._check_positive("linear_gate", "linear_novelty_max")
        self._reg_index = idx

    # -- run time ----------------------------------------------------------------------------
    @property
    def gated(self) -> bool:
        """True when the linear evidence is used and only while the walk is steady (the
        callers then keep a :meth:`regularity_meter` per robot)."""
        return self.linear_share > 0 and self._reg_index is not None

    @property
    def measures_regularity(self) -> bool:
        """True when the model can score how steady the walk is (a regularity reference and
        its columns): the callers then keep a :meth:`regularity_meter` per robot, for the
        gate (:attr:`gated`) and for the fault state's ``unsteady_hold_s``."""
        return self._reg_index is not None and self.regularity_ref is not None

    def steady(self, regularity: float | None) -> bool:
        """True if a regularity score says the walk is steady: defined and below
        ``linear_gate`` (None or NaN, not known yet, is not steady)."""
        return regularity is not None and bool(regularity < self.linear_gate)

    def regularity_meter(self) -> RegularityMeter:
        """A fresh per-robot :class:`~hexfault.diagnosis.regularity.RegularityMeter`."""
        if self._reg_index is None or self.regularity_ref is None:
            raise ConfigError("this diagnosis model has no regularity gate")
        return RegularityMeter(self._reg_index, self.regularity_ref)

    def project(self, x_raw: np.ndarray) -> np.ndarray:
        """Raw feature row(s) on the model's principal axes (standardised first)."""
        return np.asarray(x_raw, dtype=np.float64) @ self._proj - self._offset

    def linear_proba(self, x_raw: np.ndarray) -> np.ndarray:
        """The linear model's class probabilities (columns -1..17) of one row or a 2-D array."""
        if self.linear_coef is None:
            raise ConfigError("this diagnosis model has no linear evidence model")
        z = np.asarray(x_raw, dtype=np.float64) @ self._lin_w + self._lin_b
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def evidence(self, p1: np.ndarray, x_raw: np.ndarray,
                 regularity: float | np.ndarray | None = None,
                 novelty: float | np.ndarray | None = None) -> np.ndarray:
        """What the tracker weighs for one decision (or a batch of them): ``P1`` blended with
        the linear model's probabilities at ``linear_share``; ``P1`` itself when the share is
        0. With a gate (:attr:`gated`) the blend applies only to rows whose ``regularity``
        (the :mod:`~hexfault.diagnosis.regularity` score of the same row(s)) is below
        ``linear_gate`` and whose novelty is below ``linear_novelty_max``; a regularity of
        None or NaN (not known yet) means ``P1``; ``novelty`` None is computed from ``x_raw``.
        Columns follow the classes -1..17."""
        p1 = np.asarray(p1, dtype=np.float64)
        s = self.linear_share
        if s <= 0.0:
            return p1
        if self._reg_index is None:
            return (1.0 - s) * p1 + s * self.linear_proba(x_raw)
        x = np.asarray(x_raw, dtype=np.float64)
        reg = np.asarray(np.nan if regularity is None else regularity, dtype=np.float64)
        on = reg < self.linear_gate  # NaN compares False: the gate stays shut
        if p1.ndim == 1:
            if not bool(on):
                return p1
            nov = self.novelty(x) if novelty is None else float(novelty)
            return (1.0 - s) * p1 + s * self.linear_proba(x) if nov < self.linear_novelty_max \
                else p1
        on = np.broadcast_to(on, (p1.shape[0],)).copy()
        if on.any():
            nov = (self.novelty_batch(x) if novelty is None
                   else np.broadcast_to(np.asarray(novelty, dtype=np.float64), on.shape))
            on &= nov < self.linear_novelty_max
        if not on.any():
            return p1
        out = p1.copy()
        rows = np.flatnonzero(on)
        out[rows] = (1.0 - s) * p1[rows] + s * self.linear_proba(x[rows])
        return out

    def novelty(self, x_raw: np.ndarray) -> float:
        """Novelty of one raw feature row: nearest-class Mahalanobis distance / calibrated
        scale (1.0 = the held-out healthy 99.9th percentile)."""
        z = self.project(x_raw)
        diff = self.class_means - z
        m = np.einsum("ck,kl,cl->c", diff, self.precision, diff)
        return float(math.sqrt(max(float(m.min()), 0.0)) / self.distance_scale)

    def novelty_batch(self, x_raw: np.ndarray) -> np.ndarray:
        """:meth:`novelty` of every row of a 2-D array."""
        z = self.project(x_raw)
        diff = z[:, None, :] - self.class_means[None]
        m = np.einsum("nck,kl,ncl->nc", diff, self.precision, diff)
        return np.sqrt(np.maximum(m.min(axis=1), 0.0)) / self.distance_scale

    def explain(self, x_raw: np.ndarray, top: int = 5) -> tuple[list[str], list[float],
                                                                 list[float]]:
        """The ``top`` features furthest from healthy: names, z-scores, and for gait
        harmonics the gait phase (0..1) where the signal's deviation peaks (-1.0 otherwise)."""
        x = np.asarray(x_raw, dtype=np.float64)
        z = (x - self.healthy_mean) / self.healthy_std
        order = np.argsort(-np.abs(z))[:top]
        names = [self.columns[i] for i in order]
        phases = []
        for i in order:
            sig = self._harm_signal.get(i)
            phases.append(-1.0 if sig is None else self._peak_phase(sig, x))
        return names, [round(float(z[i]), 2) for i in order], phases

    def _harmonic_index(self) -> dict[str, list[tuple[int, int, str]]]:
        by_signal: dict[str, list[tuple[int, int, str]]] = {}
        self._harm_signal: dict[int, str] = {}
        for i, name in enumerate(self.columns):
            m = _HARMONIC.match(name)
            if m:
                by_signal.setdefault(m["signal"], []).append((i, int(m["k"]), m["cs"]))
                self._harm_signal[i] = m["signal"]
        return by_signal

    def _peak_phase(self, signal: str, x: np.ndarray) -> float:
        dev = np.zeros_like(_PHASES)
        for i, k, cs in self._harm[signal]:
            delta = x[i] - self.healthy_mean[i]
            basis = np.cos if cs == "c" else np.sin
            dev += delta * basis(2 * np.pi * k * _PHASES)
        return round(float(_PHASES[int(np.argmax(np.abs(dev)))]), 2)

    # -- storage -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON map stored as ``extra.diagnosis`` in the bundle manifest."""
        return {
            "version": DIAGNOSIS_VERSION,
            "columns": list(self.columns),
            "healthy_mean": self.healthy_mean.tolist(),
            "healthy_std": self.healthy_std.tolist(),
            "center": self.center.tolist(),
            "spread": self.spread.tolist(),
            "components": self.components.tolist(),
            "class_means": self.class_means.tolist(),
            "precision": self.precision.tolist(),
            "distance_scale": float(self.distance_scale),
            "prior": self.prior.tolist(),
            "params": dict(self.params),
            "linear": None if self.linear_coef is None else {
                "share": float(self.linear_share),
                "mean": self.linear_mean.tolist(),
                "scale": self.linear_scale.tolist(),
                "coef": self.linear_coef.tolist(),
                "intercept": self.linear_intercept.tolist(),
            },
            "change": None if self.change_precision is None else {
                "precision": self.change_precision.tolist(),
                "scale": float(self.change_scale),
                "recent_s": float(self.change_recent_s),
                "baseline_s": float(self.change_baseline_s),
                "min_baseline_s": float(self.change_min_baseline_s),
            },
            "regularity": None if self.regularity_ref is None else {
                "features": list(REGULARITY_FEATURES),
                "ref": self.regularity_ref.tolist(),
                "linear_gate": float(self.linear_gate),
                "novelty_max": float(self.linear_novelty_max),
            },
        }

    @classmethod
    def of_manifest(cls, manifest: dict[str, Any]) -> DiagnosisModel | None:
        """The model stored in a bundle manifest (``extra.diagnosis``, checked against the
        manifest's ``feature_columns``), or None for a bundle without one."""
        extra = manifest.get("extra") or {}
        d = extra.get("diagnosis") if isinstance(extra, dict) else None
        if d is None:
            return None
        return cls.from_dict(d, columns=[str(c) for c in manifest.get("feature_columns", [])])

    @classmethod
    def from_dict(cls, d: Any, columns: list[str] | None = None) -> DiagnosisModel:
        """Rebuild from :meth:`to_dict`'s map; :class:`BundleError` on anything malformed."""
        if not isinstance(d, dict):
            raise BundleError("diagnosis model: not a map")
        if d.get("version") not in READABLE_VERSIONS:
            raise BundleError(f"diagnosis model: unsupported version {d.get('version')!r} "
                              f"(this hexfault reads {', '.join(map(str, READABLE_VERSIONS))})")
        try:
            arr = {k: np.asarray(d[k], dtype=np.float64) for k in (
                "healthy_mean", "healthy_std", "center", "spread", "components",
                "class_means", "precision", "prior")}
            lin = d.get("linear")
            if lin is not None:
                arr.update({f"linear_{k}": np.asarray(lin[k], dtype=np.float64)
                            for k in ("mean", "scale", "coef", "intercept")})
            chg = d.get("change")
            change: dict[str, Any] = {} if chg is None else {
                "change_precision": np.asarray(chg["precision"], dtype=np.float64),
                "change_scale": float(chg["scale"]),
                "change_recent_s": float(chg["recent_s"]),
                "change_baseline_s": float(chg["baseline_s"]),
                "change_min_baseline_s": float(chg["min_baseline_s"]),
            }
            reg = d.get("regularity")
            if reg is not None and list(reg["features"]) != list(REGULARITY_FEATURES):
                raise BundleError(f"diagnosis model: regularity features {reg['features']!r}, "
                                  f"this hexfault computes {list(REGULARITY_FEATURES)}")
            regularity: dict[str, Any] = {} if reg is None else {
                "regularity_ref": np.asarray(reg["ref"], dtype=np.float64),
                "linear_gate": float(reg["linear_gate"]),
                # Absent from the first maps of version 4 (before the novelty condition).
                "linear_novelty_max": float(reg.get("novelty_max", LINEAR_NOVELTY_MAX)),
            }
            model = cls(columns=[str(c) for c in d["columns"]],
                        distance_scale=float(d["distance_scale"]),
                        params={str(k): float(v) for k, v in dict(d["params"]).items()},
                        linear_share=0.0 if lin is None else float(lin["share"]), **arr,
                        **change, **regularity)
        except (KeyError, TypeError, ValueError) as exc:
            raise BundleError(f"diagnosis model: malformed ({exc})") from None
        if columns is not None and list(columns) != model.columns:
            raise BundleError("diagnosis model: feature columns differ from the model's")
        return model


def fit_diagnosis(
    x_raw: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray | None,
    columns: list[str],
    *,
    params: dict[str, float] | None = None,
    n_components: int = 20,
    shrinkage: float = 1e-3,
    holdout: float = 0.2,
    seed: int = 0,
    linear_share: float = 0.0,
    t: np.ndarray | None = None,
    linear_gate: float | None = LINEAR_GATE,
    linear_extra: tuple[np.ndarray, np.ndarray] | None = None,
) -> DiagnosisModel:
    """Fit the healthy reference, the novelty detector, the prior, if ``linear_share`` >
    0 the linear evidence model (logistic regression, L2 ``C`` = 1, on every row) and, given
    ``groups`` and the row times ``t`` (s), the change detector (:func:`fit_change`) and,
    with the linear model and ``linear_gate`` not None, its gate: the healthy runs'
    cycle-to-cycle change (:func:`hexfault.diagnosis.regularity.fit_reference`) and
    :data:`~hexfault.diagnosis.regularity.LINEAR_NOVELTY_MAX` (ungated, with a log line, when
    the data cannot give it).

    ``groups`` (run ids) let the novelty scale be calibrated on healthy runs the projection
    never saw: a seeded ``holdout`` share of the healthy runs is left out of the fit and its
    distances give the scale. Without groups, every 5th healthy row is held out instead
    (optimistic: neighbouring rows are alike).

    ``linear_extra`` = ``(x, y)``: more rows for the linear evidence model only (the trainer's
    left-right mirror images, :mod:`hexfault.method.mirror`). The healthy reference, the
    novelty score and the change detector stay on the data's own rows: their scales are
    calibrated on held-out healthy runs, whose mirror images must not be in the fit.
    """
    x = np.asarray(x_raw, dtype=np.float64)
    y = np.asarray(y).astype(np.int64)
    if x.ndim != 2 or x.shape[0] != y.shape[0] or x.shape[1] != len(columns):
        raise ConfigError(f"diagnosis fit: features {x.shape} do not match {len(y)} labels and "
                          f"{len(columns)} columns")
    classes = np.arange(HEALTHY, N_JOINTS)
    missing = [int(c) for c in classes if not np.any(y == c)]
    if missing:
        raise ConfigError(f"diagnosis fit: no training rows of class(es) {missing}")
    healthy = y == HEALTHY
    rng = np.random.default_rng(seed)
    if groups is not None:
        g = np.asarray(groups)
        hruns = np.unique(g[healthy])
        n_out = max(1, int(round(holdout * hruns.size))) if hruns.size > 1 else 0
        out_runs = rng.choice(hruns, size=n_out, replace=False) if n_out else np.array([])
        held = healthy & np.isin(g, out_runs)
    else:
        idx = np.flatnonzero(healthy)
        held = np.zeros_like(healthy)
        held[idx[::5]] = True
    fit = ~held
    xf, yf = x[fit], y[fit]
    center = xf.mean(axis=0)
    spread = xf.std(axis=0)
    spread[spread < 1e-12] = 1.0
    zf = (xf - center) / spread
    k = int(min(n_components, zf.shape[1], max(1, zf.shape[0] - 1)))
    _, _, vt = np.linalg.svd(zf - zf.mean(axis=0), full_matrices=False)
    comps = vt[:k].T
    proj = zf @ comps
    means = np.vstack([proj[yf == c].mean(axis=0) for c in classes])
    resid = proj - means[yf - HEALTHY]
    cov = np.cov(resid.T) + shrinkage * np.eye(k)
    prec = np.linalg.inv(cov)
    hmean = x[healthy].mean(axis=0)
    hstd = x[healthy].std(axis=0)
    hstd[hstd < 1e-12] = 1.0
    counts = np.array([np.sum(y == c) for c in classes], dtype=np.float64)
    if linear_share > 1.0:
        raise ConfigError(f"linear evidence share must be in [0, 1], got {linear_share}")
    use_linear = linear_share > 0
    x_lin, y_lin = x, y
    if use_linear and linear_extra is not None:
        xe, ye = np.asarray(linear_extra[0], dtype=np.float64), np.asarray(linear_extra[1])
        if xe.ndim != 2 or xe.shape[1] != x.shape[1] or xe.shape[0] != ye.shape[0]:
            raise ConfigError(f"diagnosis fit: extra linear rows {xe.shape} do not match "
                              f"{ye.shape[0]} labels and {x.shape[1]} columns")
        x_lin, y_lin = np.vstack([x, xe]), np.concatenate([y, ye.astype(np.int64)])
    mean, scale, coef, intercept = _fit_linear(x_lin, y_lin) if use_linear else (None,) * 4
    ref = None
    if use_linear and linear_gate is not None:
        if not (math.isfinite(linear_gate) and linear_gate > 0):
            raise ConfigError(f"linear evidence gate must be a positive number, got "
                              f"{linear_gate}")
        idx = feature_index(list(columns))
        if idx is not None and groups is not None and t is not None \
                and np.all(np.isfinite(np.asarray(t, dtype=np.float64))):
            ref = fit_reference(idx, x, np.asarray(t, dtype=np.float64), np.asarray(groups),
                                healthy)
        if ref is None:
            log.info("linear evidence without a regularity gate: it needs the columns %s, run "
                     "ids and row times", ", ".join(REGULARITY_FEATURES))
    model = DiagnosisModel(
        columns=list(columns), healthy_mean=hmean, healthy_std=hstd, center=center,
        spread=spread, components=comps, class_means=means, precision=prec,
        distance_scale=1.0, prior=counts / counts.sum(), params=dict(params or {}),
        linear_mean=mean, linear_scale=scale, linear_coef=coef, linear_intercept=intercept,
        linear_share=float(linear_share) if use_linear else 0.0,
        regularity_ref=ref,
        linear_gate=LINEAR_GATE if ref is None else float(linear_gate),
    )
    if held.any():
        dist = model.novelty_batch(x[held])
        model.distance_scale = float(max(np.quantile(dist, NOVELTY_QUANTILE), 1e-9))
    if groups is not None and t is not None:
        fit_change(model, x, y, np.asarray(groups), np.asarray(t, dtype=np.float64),
                   shrinkage=shrinkage)
    return model


def fit_change(model: DiagnosisModel, x: np.ndarray, y: np.ndarray, groups: np.ndarray,
               t: np.ndarray, *, shrinkage: float = 1e-3,
               min_healthy_runs: int = CHANGE_MIN_HEALTHY_RUNS) -> None:
    """Fit ``model``'s change detector in place, from the runs whose every row is healthy:
    the within-walk covariance of their projected rows (each run's rows minus the run's mean,
    shrunk like the novelty covariance), and the scale = ``CHANGE_QUANTILE`` of their change
    scores (rows in time order per run). Left out (``change_precision`` None, with a log
    line) with fewer than ``min_healthy_runs`` such runs: a 1-in-1000 tail is not estimated
    from a handful of walks (with 4, the evaluation seeds saw 35 false declarations in 10 h)."""
    model.change_precision = None
    if not np.all(np.isfinite(t)):
        log.info("no change detector: the row times are not all finite")
        return
    runs = [g for g in np.unique(groups) if np.all(y[groups == g] == HEALTHY)]
    need = max(min_healthy_runs, 2)
    if len(runs) < need:
        log.info("no change detector: %d all-healthy run(s), %d needed to calibrate it",
                 len(runs), need)
        return
    streams = []
    for g in runs:
        idx = np.flatnonzero(groups == g)
        idx = idx[np.argsort(t[idx], kind="stable")]
        streams.append((t[idx], x[idx]))
    z = [model.project(xs) for _, xs in streams]
    resid = np.vstack([zs - zs.mean(axis=0) for zs in z])
    k = resid.shape[1]
    model.change_precision = np.linalg.inv(np.cov(resid.T) + shrinkage * np.eye(k))
    model.change_scale = 1.0
    scores = np.concatenate([change_scores(model, ts, xs) for ts, xs in streams])
    scores = scores[scores > 0]
    if scores.size < 2:
        log.info("no change detector: the all-healthy runs are too short for a %g s baseline",
                 model.change_min_baseline_s)
        model.change_precision = None
        return
    model.change_scale = float(max(np.quantile(scores, CHANGE_QUANTILE), 1e-9))


def _fit_linear(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Multinomial logistic regression on standardised features: (mean, scale, coef,
    intercept), classes -1..17 in order (deterministic: lbfgs, no random state used)."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import LogisticRegression

    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-12] = 1.0
    lr = LogisticRegression(C=1.0, max_iter=2000)
    with warnings.catch_warnings():
        # A few more iterations would move the 4th decimal; the evidence does not need more.
        warnings.simplefilter("ignore", ConvergenceWarning)
        lr.fit((x - mean) / scale, y)
    if list(lr.classes_) != list(range(HEALTHY, N_JOINTS)):
        raise ConfigError(f"linear evidence fit: classes {list(lr.classes_)}, expected -1..17")
    return mean, scale, lr.coef_.astype(np.float64), lr.intercept_.astype(np.float64)
