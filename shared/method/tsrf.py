"""Two-Stage Random Forest (:class:`TwoStageRandomForest`), the paper's method.

Every choice the paper leaves open, made explicit (``docs/method.md`` has the reasoning):

1. A stratified ``validation_fraction`` of the training data is held out (never fitted on);
   it sets ``theta_`` and picks the feedback round.
2. **Stage 1**: a random forest on ``x``. ``P1(y|x)`` is scikit-learn's
   ``RandomForestClassifier.predict_proba``: the *mean over trees of each tree's leaf class
   fractions* (soft voting), not the share of hard votes.
3. **Out-of-fold P1**: stage 2 is trained on ``[x, P1]`` where ``P1`` comes from ``n_folds``
   stage-1 forests each fitted without the sample's fold (stacking); in-sample P1 would be
   over-confident (a fully grown forest puts ~all mass on the training label). At inference
   P1 is the fitted stage-1 forest's ``predict_proba`` on ``x``.
4. **Weights** ``w_i = 1 + H(P1(.|x_i))``, ``H`` the Shannon entropy in nats (``0 .. ln 19``),
   from the out-of-fold P1, passed to stage 2 as ``sample_weight``.
5. **Feedback rounds**: ``eps_i = 1`` when stage 2 misclassifies training sample ``i`` judged
   *out of bag* (only by trees whose bootstrap held no copy of ``i``, so the errors are real
   and not 0 by memorisation). The next stage 2 is fitted on ``n`` samples drawn with
   replacement with ``p_i ∝ exp(alpha * eps_i)`` (carrying their weights ``w_i``); then the
   errors are recomputed. At most ``max_rounds`` rounds after round 0; stop after ``patience``
   rounds without improvement; keep the round with the best stage-2 accuracy on the validation
   split (ties keep the earlier round). ``history_`` holds every round's scores.
   A class missing from a resample gets one of its samples added back, so
   ``stage2_.classes_ == classes_`` always.
6. **Threshold**: a Gaussian KDE (Scott's bandwidth) of the stage-1 confidence ``max P1`` on
   the validation split; ``theta_ = inf{t : KDE-CDF(t) >= beta}`` (bisection to 1e-9), so
   ``beta`` is the expected share of samples sent to stage 2. Degenerate confidences (all equal,
   singular KDE) fall back to the empirical ``beta`` quantile.
7. **Discriminant directions** (optional, ``lda_components``; not in the paper): both
   forests also see ``k`` linear combinations of the features (shrunk LDA on the training
   split), so trees can cut along a direction no single feature follows.
8. **Gating**: ``max P1 > theta_`` -> stage-1 answer, else stage-2 answer.
   :meth:`TwoStageRandomForest.predict_gated` returns ``(pred, confidence, stage)``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np
from scipy.special import ndtr
from scipy.stats import gaussian_kde
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold, train_test_split
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from hexfault.inference.projection import augment, project

log = logging.getLogger("hexfault.method.tsrf")


def _entropy(p: np.ndarray) -> np.ndarray:
    """Shannon entropy (nats) of each row of a probability matrix; ``0 log 0 = 0``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * np.log(p), 0.0)
    return -terms.sum(axis=1)


def _aligned_proba(
    forest: RandomForestClassifier, x: np.ndarray, classes: np.ndarray
) -> np.ndarray:
    """``forest.predict_proba`` with columns for every class in ``classes`` (0 if unseen)."""
    p = forest.predict_proba(x)
    if p.shape[1] == classes.size and np.array_equal(forest.classes_, classes):
        return p
    out = np.zeros((x.shape[0], classes.size))
    out[:, np.searchsorted(classes, forest.classes_)] = p
    return out


def kde_threshold(conf: np.ndarray, beta: float) -> tuple[float, Any]:
    """``theta = inf{t : KDE-CDF(t) >= beta}`` for a Gaussian KDE of ``conf``.

    Returns ``(theta, kde)``; ``kde`` is the fitted :class:`scipy.stats.gaussian_kde` or None
    when the confidences are degenerate and the empirical quantile was used instead.
    """
    conf = np.asarray(conf, dtype=np.float64)
    if conf.size < 2 or np.ptp(conf) == 0.0:
        return float(np.quantile(conf, beta)) if conf.size else 0.5, None
    try:
        kde = gaussian_kde(conf)
    except np.linalg.LinAlgError:
        return float(np.quantile(conf, beta)), None
    h = float(math.sqrt(kde.covariance[0, 0]))
    centres = kde.dataset[0]

    def cdf(t: float) -> float:
        # A 1-D Gaussian KDE's CDF is the mean of the kernels' normal CDFs.
        return float(np.mean(ndtr((t - centres) / h)))

    lo, hi = float(centres.min() - 10 * h), float(centres.max() + 10 * h)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) >= beta:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-9:
            break
    return hi, kde


def _lda_directions(x: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(coef (d, k), offset (k,))``: the first ``k`` directions of a shrunk LDA of
    ``(x, y)``, centred on ``x``'s mean, so ``project(x, coef, offset)`` has mean 0.

    ``k`` is cut to what the LDA has (``n_classes(y) - 1``) when ``y`` lacks classes (an
    out-of-fold split). Raises ``ValueError`` with the option's name when it cannot be fitted.
    """
    # Ledoit-Wolf shrinkage: with a few walks per class the within-class covariance of
    # ~100 features is poorly estimated, and unshrunk directions fit the training walks.
    lda = LinearDiscriminantAnalysis(solver="eigen", shrinkage="auto")
    try:
        # One BLAS thread: a threaded covariance or eigendecomposition sums in an order that
        # depends on the thread count (measured: last-digit differences between 1 and 2
        # threads), and the coefficients are part of the model's identity.
        with threadpool_limits(limits=1):
            lda.fit(x, y)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"cannot fit the {k} discriminant directions "
                         f"(lda_components): {exc}") from None
    k = min(k, lda.scalings_.shape[1], int(np.unique(y).size) - 1)
    coef = np.ascontiguousarray(lda.scalings_[:, :k], dtype=np.float64)
    if not np.all(np.isfinite(coef)):
        raise ValueError("the discriminant directions (lda_components) are not finite: "
                         "a constant or duplicated feature column?")
    return coef, -project(x.mean(axis=0), coef, np.zeros(k))


def _group_validation(
    y: np.ndarray, groups: np.ndarray | None, fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(train_idx, val_idx)`` holding out whole groups, or None to split rows instead.

    Per class (a group's class is its highest label: runs are healthy before a fault's onset)
    ``round(fraction * n)`` of its ``n`` groups, at least one, go to validation; a class with a
    single group stays in training. None when there are no groups or too few to split.
    """
    if groups is None:
        return None
    uniq, inverse = np.unique(groups, return_inverse=True)
    if uniq.size < 2:
        return None
    y_code = np.unique(y, return_inverse=True)[1].astype(np.int64)  # sorted: -1 < 0 .. 17
    group_class = np.full(uniq.size, -1, dtype=np.int64)
    np.maximum.at(group_class, inverse, y_code)
    rng = np.random.default_rng(seed)
    val_groups: list[int] = []
    for c in np.unique(group_class):
        members = np.nonzero(group_class == c)[0]
        if members.size < 2:
            continue
        k = max(1, int(round(fraction * members.size)))
        val_groups.extend(rng.choice(members, size=k, replace=False).tolist())
    if not val_groups:
        return None
    val = np.isin(inverse, np.array(val_groups))
    if not np.array_equal(np.unique(y[~val]), np.unique(y)):
        return None  # some class lives only in held-out groups: split rows instead
    return np.nonzero(~val)[0], np.nonzero(val)[0]


class TwoStageRandomForest(ClassifierMixin, BaseEstimator):
    """Two-Stage Random Forest (Fang et al. 2025) with out-of-fold stacking and KDE gating.

    The algorithm and every open choice are in the module docstring.

    Args:
        n_estimators: trees per forest (stage 1, the out-of-fold forests and stage 2).
        beta: target share of samples answered by stage 2 (in (0, 1)).
        alpha: feedback sharpness: an error is ``exp(alpha)`` times likelier to be resampled.
        max_rounds: feedback rounds after round 0 (0 disables feedback).
        patience: stop after this many rounds without a better validation score.
        n_folds: folds for the out-of-fold P1 that stage 2 is trained on.
        validation_fraction: stratified share of the training data held out for theta and
            round selection.
        max_depth: tree depth limit (None = fully grown).
        random_state: seed for every random choice (same seed -> identical model).
        n_jobs: parallel jobs for the forests (None = 1).
        refit_stage1: after theta, stage 2 and the round are chosen, refit the stage-1 forest
            on *all* rows (validation split included) with the same seed. Stage 1 then loses
            no training runs to the validation split; theta stays the one calibrated on the
            held-out split (a forest fitted on more runs is at least as sure on new runs, so
            the stage-2 share stays at or below ``beta``). ``history_`` and
            ``stage2_share_val_`` describe the stage 1 that was validated. Only when the
            split held out whole groups: after a row split the validation rows' time
            neighbours are in training anyway, and a refit would make theta stale for nothing.
        lda_components: 0 (the paper's method) or ``k`` >= 1: append the first ``k`` linear
            discriminant directions of the features (Ledoit-Wolf-shrunk LDA fitted on the
            training split, centred) to both forests' inputs, so that trees can split on a
            combination of features as well as on one
            (:mod:`hexfault.inference.projection`). At most ``n_classes - 1``. Measured:
            ``benchmarks/results/measurements.md#discriminant-directions``.
        verbose: 0 = quiet; 1 = log each phase of ``fit`` (stage 1, the out-of-fold P1, every
            stage-2 round with its validation score, the refit) at INFO on
            ``hexfault.method.tsrf``, with the seconds since the start: a fit on tens of
            thousands of rows takes minutes on 2 cores. Does not change the model.

    Attributes:
        classes_: sorted class labels.
        stage1_, stage2_: the fitted forests; ``stage2_`` takes ``[x, P1]`` and
            ``stage2_.classes_`` equals ``classes_``.
        theta_: stage-1 confidence threshold.
        kde_: the confidence KDE (or None when degenerate).
        history_: per-round dicts (``round``, ``val_stage2_accuracy``, ``val_gated_accuracy``,
            ``train_oob_error``).
        best_round_: the round kept.
        validation_split_: ``"stratified rows"`` or ``"whole groups"`` (when ``groups`` given).
        stage2_share_val_: share of validation samples sent to stage 2 by ``theta_``.
        n_features_in_: number of input features.
        projection_coef_, projection_offset_: the discriminant projection ``z = offset +
            xs @ coef`` (``(n_features_in_, k)`` and ``(k,)``), or None when
            ``lda_components`` is 0. The forests take ``[x, z]`` (stage 2 ``[x, z, P1]``).
    """

    def __init__(
        self,
        n_estimators: int = 100,
        beta: float = 0.1,
        alpha: float = 1.0,
        max_rounds: int = 5,
        patience: int = 2,
        n_folds: int = 3,
        validation_fraction: float = 0.2,
        max_depth: int | None = None,
        random_state: int | None = 0,
        n_jobs: int | None = None,
        refit_stage1: bool = False,
        lda_components: int = 0,
        verbose: int = 0,
    ) -> None:
        self.n_estimators = n_estimators
        self.beta = beta
        self.alpha = alpha
        self.max_rounds = max_rounds
        self.patience = patience
        self.n_folds = n_folds
        self.validation_fraction = validation_fraction
        self.max_depth = max_depth
        self.random_state = random_state
        self.n_jobs = n_jobs
        self.refit_stage1 = refit_stage1
        self.lda_components = lda_components
        self.verbose = verbose

    # -- construction helpers -------------------------------------------------------------
    def _forest(self, seed: int) -> RandomForestClassifier:
        return RandomForestClassifier(
            n_estimators=self.n_estimators,
            max_depth=self.max_depth,
            random_state=seed,
            n_jobs=self.n_jobs,
        )

    def _check_params(self) -> None:
        if not (isinstance(self.n_estimators, (int, np.integer)) and self.n_estimators >= 1):
            raise ValueError(f"n_estimators must be a positive int, got {self.n_estimators!r}")
        if not 0.0 < float(self.beta) < 1.0:
            raise ValueError(f"beta must be in (0, 1), got {self.beta!r}")
        if not (math.isfinite(float(self.alpha)) and self.alpha >= 0):
            raise ValueError(f"alpha must be a finite number >= 0, got {self.alpha!r}")
        if int(self.max_rounds) < 0 or int(self.patience) < 1:
            raise ValueError("max_rounds must be >= 0 and patience >= 1")
        if int(self.n_folds) < 2:
            raise ValueError(f"n_folds must be >= 2, got {self.n_folds!r}")
        if not 0.0 < float(self.validation_fraction) < 1.0:
            raise ValueError("validation_fraction must be in (0, 1)")
        if not (isinstance(self.lda_components, (int, np.integer))
                and not isinstance(self.lda_components, bool) and self.lda_components >= 0):
            raise ValueError(f"lda_components must be an int >= 0, got "
                             f"{self.lda_components!r}")

    def _fit_projection(self, x: np.ndarray, y: np.ndarray) -> None:
        """``projection_coef_`` / ``projection_offset_``: the first ``lda_components``
        discriminant directions of ``(x, y)`` (:func:`_lda_directions`); None for the paper's
        method (0)."""
        k = int(self.lda_components)
        self.projection_coef_: np.ndarray | None = None
        self.projection_offset_: np.ndarray | None = None
        if k == 0:
            return
        kmax = min(self.classes_.size - 1, x.shape[1])
        if k > kmax:
            raise ValueError(f"lda_components must be at most min(n_classes - 1, n_features) "
                             f"= {kmax}, got {k}")
        self.projection_coef_, self.projection_offset_ = _lda_directions(x, y, k)

    def _augment(self, x: np.ndarray) -> np.ndarray:
        """The forests' input ``[x, z]`` (``x`` itself for the paper's method)."""
        # getattr: an estimator fitted before the option existed has neither attribute.
        return augment(x, getattr(self, "projection_coef_", None),
                       getattr(self, "projection_offset_", None))

    # -- fitting --------------------------------------------------------------------------
    def fit(
        self,
        X: np.ndarray,  # noqa: N803
        y: np.ndarray,
        groups: np.ndarray | None = None,
    ) -> TwoStageRandomForest:
        """Fit both stages, the feedback rounds and ``theta_`` on ``(X, y)``.

        ``groups`` (optional, e.g. run ids): when given, the validation split and the
        out-of-fold folds hold out *whole groups*, so neither ``theta_`` nor stage 2's ``P1``
        is computed on rows whose time neighbours the forest was trained on. In a pipeline:
        ``pipe.fit(X, y, clf__groups=runs)``.
        """
        self._check_params()
        X, y = validate_data(self, X, y, reset=True)  # noqa: N806
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != y.shape:
                raise ValueError(f"groups must have shape {y.shape}, got {groups.shape}")
        check_classification_targets(y)
        self.classes_ = np.unique(y)
        if self.classes_.size < 2:
            raise ValueError("TwoStageRandomForest needs at least two classes, got 1 class")
        counts = np.array([np.count_nonzero(y == c) for c in self.classes_])
        if counts.min() < 2:
            raise ValueError(
                f"every class needs >= 2 samples for the validation split; class "
                f"{self.classes_[counts.argmin()]} has {counts.min()}"
            )
        rng = np.random.default_rng(self.random_state)
        seeds = rng.integers(0, 2**31 - 1, size=8)
        split = _group_validation(y, groups, float(self.validation_fraction), int(seeds[0]))
        if split is None:
            self.validation_split_ = "stratified rows"
            idx_tr, idx_va = train_test_split(
                np.arange(y.size),
                test_size=self.validation_fraction,
                stratify=y,
                random_state=int(seeds[0]),
            )
        else:
            self.validation_split_ = "whole groups"
            idx_tr, idx_va = split
        x_tr, y_tr, x_va, y_va = X[idx_tr], y[idx_tr], X[idx_va], y[idx_va]
        g_tr = None if groups is None else groups[idx_tr]
        # The discriminant directions see the training split only, so theta and the
        # stage-2 round are still chosen on rows nothing was fitted on.
        self._fit_projection(x_tr, y_tr)
        x_raw_tr = x_tr
        x_tr, x_va = self._augment(x_tr), self._augment(x_va)

        # Progress (verbose): a fit on tens of thousands of rows takes minutes on 2 cores.
        say = log.info if self.verbose else log.debug
        t0 = time.perf_counter()
        n_rounds = int(self.max_rounds) + 1
        say("TSRF: %d training rows, %d validation rows (%s); fitting stage 1",
                 y_tr.size, y_va.size, self.validation_split_)
        # Stage 1 and its confidence on the untouched validation split.
        self.stage1_ = self._forest(int(seeds[1])).fit(x_tr, y_tr)
        p1_va = _aligned_proba(self.stage1_, x_va, self.classes_)
        self.theta_, self.kde_ = kde_threshold(p1_va.max(axis=1), float(self.beta))
        low_va = p1_va.max(axis=1) <= self.theta_
        self.stage2_share_val_ = float(low_va.mean())

        say("TSRF: stage 1 fitted, theta %.3f (%.0f s); out-of-fold P1 for stage 2",
                 self.theta_, time.perf_counter() - t0)
        # Out-of-fold P1 for stage 2's training set (stacking); each fold forest gets
        # directions fitted on its own fold, so no row's P1 saw that row's label.
        p1_tr = self._out_of_fold_p1(x_raw_tr, y_tr, int(seeds[2]), g_tr)
        w_tr = 1.0 + _entropy(p1_tr)
        xen_tr = np.hstack([x_tr, p1_tr])
        xen_va = np.hstack([x_va, p1_va])

        self.history_: list[dict[str, float]] = []
        best: RandomForestClassifier | None = None
        best_score = -1.0
        since_best = 0
        sample_idx = np.arange(y_tr.size)
        round_rng = np.random.default_rng(int(seeds[3]))
        for rnd in range(int(self.max_rounds) + 1):
            forest = self._forest(int(seeds[4]) + rnd)
            forest.fit(xen_tr[sample_idx], y_tr[sample_idx], sample_weight=w_tr[sample_idx])
            eps = self._oob_errors(forest, xen_tr, y_tr, sample_idx)
            p2_va = forest.predict_proba(xen_va)
            pred2 = forest.classes_[p2_va.argmax(axis=1)]
            pred1 = self.classes_[p1_va.argmax(axis=1)]
            gated = np.where(low_va, pred2, pred1)
            score = float(np.mean(pred2 == y_va))
            self.history_.append(
                {
                    "round": float(rnd),
                    "val_stage2_accuracy": score,
                    "val_gated_accuracy": float(np.mean(gated == y_va)),
                    "train_oob_error": float(eps.mean()),
                }
            )
            say("TSRF: stage-2 round %d of at most %d: validation accuracy %.4f (%.0f s)",
                     rnd + 1, n_rounds, score, time.perf_counter() - t0)
            if score > best_score:
                best, best_score, since_best = forest, score, 0
                self.best_round_ = rnd
            else:
                since_best += 1
                if since_best >= int(self.patience):
                    break
            if rnd == int(self.max_rounds):
                break
            sample_idx = self._resample(eps, y_tr, round_rng)
        assert best is not None
        self.stage2_ = best
        if self.refit_stage1 and self.validation_split_ == "whole groups":
            say("TSRF: refitting stage 1 on every row (%.0f s)", time.perf_counter() - t0)
            self.stage1_ = self._forest(int(seeds[1])).fit(self._augment(X), y)
        say("TSRF: fitted in %.0f s (round %d kept)", time.perf_counter() - t0,
                 self.best_round_ + 1)
        return self

    def _out_of_fold_p1(
        self, x: np.ndarray, y: np.ndarray, seed: int, groups: np.ndarray | None = None
    ) -> np.ndarray:
        if groups is not None and np.unique(groups).size >= 2:
            n_splits = int(min(self.n_folds, np.unique(groups).size))
            folds: Any = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
            splits = folds.split(x, y, groups)
        else:
            n_splits = int(
                min(self.n_folds, np.bincount(np.unique(y, return_inverse=True)[1]).min())
            )
            folds = StratifiedKFold(n_splits=max(n_splits, 2), shuffle=True, random_state=seed)
            splits = folds.split(x, y)
        out = np.zeros((y.size, self.classes_.size))
        # Called from fit, after _fit_projection: the attribute is always set here.
        n_dir = 0 if self.projection_coef_ is None else self.projection_coef_.shape[1]
        for k, (fit_idx, oof_idx) in enumerate(splits):
            x_fit, x_oof = x[fit_idx], x[oof_idx]
            if n_dir:
                coef, offset = _lda_directions(x_fit, y[fit_idx], n_dir)
                x_fit, x_oof = augment(x_fit, coef, offset), augment(x_oof, coef, offset)
            forest = self._forest(seed + 1 + k).fit(x_fit, y[fit_idx])
            out[oof_idx] = _aligned_proba(forest, x_oof, self.classes_)
        return out

    def _oob_errors(
        self,
        forest: RandomForestClassifier,
        xen: np.ndarray,
        y: np.ndarray,
        sample_idx: np.ndarray,
    ) -> np.ndarray:
        """``eps_i`` in {0, 1}: stage 2 wrong on original sample ``i``, judged out of bag.

        Each tree votes (leaf class fractions) only on samples none of whose copies were in its
        bootstrap; a sample that every tree saw is judged by the whole forest.
        """
        n = y.size
        acc = np.zeros((n, forest.classes_.size))
        seen_any = np.zeros(n, dtype=bool)
        for tree, drawn in zip(forest.estimators_, forest.estimators_samples_, strict=True):
            in_bag = np.zeros(n, dtype=bool)
            in_bag[sample_idx[drawn]] = True
            oob = np.nonzero(~in_bag)[0]
            if oob.size == 0:
                continue
            p = tree.predict_proba(xen[oob])
            # Trees of a forest share forest.classes_ ordering (they are fit on encoded y).
            acc[oob] += p
            seen_any[oob] = True
        if not seen_any.all():
            rest = np.nonzero(~seen_any)[0]
            acc[rest] = forest.predict_proba(xen[rest])
        pred = forest.classes_[acc.argmax(axis=1)]
        return (pred != y).astype(np.float64)

    def _resample(self, eps: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` indices with ``p_i ∝ exp(alpha * eps_i)``; every class kept present."""
        logits = float(self.alpha) * eps
        p = np.exp(logits - logits.max())
        p /= p.sum()
        idx = rng.choice(y.size, size=y.size, replace=True, p=p)
        present = np.unique(y[idx])
        if present.size < self.classes_.size:
            missing = np.setdiff1d(self.classes_, present)
            # One sample of each dropped class keeps stage2_.classes_ equal to classes_.
            extra = [int(np.nonzero(y == c)[0][0]) for c in missing]
            idx = np.concatenate([idx, np.array(extra, dtype=idx.dtype)])
        return idx

    # -- inference ------------------------------------------------------------------------
    def _check_x(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        check_is_fitted(self, "stage2_")
        return validate_data(self, X, reset=False)

    def stage1_proba(self, xs: np.ndarray) -> np.ndarray:
        """``P1(y|x)``: stage-1 forest probabilities, columns in ``classes_`` order."""
        xs = self._check_x(xs)
        return _aligned_proba(self.stage1_, self._augment(xs), self.classes_)

    def stage2_proba(self, xs: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """``P2(y|x, P1)``: stage-2 probabilities from scaled ``xs`` and their stage-1 ``p1``."""
        xs = self._check_x(xs)
        p1 = np.asarray(p1, dtype=np.float64)
        if p1.shape != (xs.shape[0], self.classes_.size):
            raise ValueError(f"p1 must be ({xs.shape[0]}, {self.classes_.size}), got {p1.shape}")
        return self.stage2_.predict_proba(np.hstack([self._augment(xs), p1]))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        """Gated probabilities: stage 1's where ``max P1 > theta_``, stage 2's elsewhere."""
        p1 = self.stage1_proba(X)
        low = p1.max(axis=1) <= self.theta_
        out = p1.copy()
        if low.any():
            out[low] = self.stage2_proba(np.asarray(X)[low], p1[low])
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        """Gated class predictions."""
        proba = self.predict_proba(X)  # first: it raises NotFittedError before fit
        return self.classes_[proba.argmax(axis=1)]

    def predict_gated(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pred, confidence, stage)``: class, max probability of the answering stage, 1 or 2."""
        p1 = self.stage1_proba(xs)
        conf1 = p1.max(axis=1)
        low = conf1 <= self.theta_
        proba = p1.copy()
        if low.any():
            proba[low] = self.stage2_proba(np.asarray(xs)[low], p1[low])
        stage = np.where(low, 2, 1).astype(np.int64)
        return self.classes_[proba.argmax(axis=1)], proba.max(axis=1), stage
