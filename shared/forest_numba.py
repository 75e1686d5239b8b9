"""Compiled kernels of :mod:`hexfault.forest` (numba, ``cache=True``).

Importing this module fails if numba is missing; :mod:`hexfault.forest` then uses its numpy
fallback. Kernels never allocate and never raise: they return a status code the Python wrapper
turns into ``ValueError``, so the hot path stays one dispatch. ``fastmath`` is off on purpose:
the results must round exactly like numpy/scikit-learn (no FMA contraction, IEEE NaN rules).

Array arguments follow the order of ``CompactForest._kernel_args``: ``roots, feature,
threshold, right, missing_left, leaf_ptr, leaf_class, leaf_prob``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

Array = np.ndarray

_OPTS = {"cache": True, "nogil": True, "fastmath": False, "boundscheck": False}


@njit(**_OPTS)
def _leaf(x: Array, root: int, feature: Array, threshold: Array, right: Array,
        missing_left: Array) -> int:
    """Index of the leaf reached by row ``x`` (float64, cast to float32 like scikit-learn)."""
    i = root
    f = feature[i]
    while f >= 0:
        v = np.float32(x[f])
        if v <= threshold[i]:
            i = i + 1
        elif v > threshold[i]:
            i = right[i]
        elif missing_left[i]:  # neither <= nor >: v is NaN
            i = i + 1
        else:
            i = right[i]
        f = feature[i]
    return i


@njit(**_OPTS)
def _accumulate(i: int, feature: Array, right: Array, leaf_ptr: Array, leaf_class: Array,
        leaf_prob: Array, out: Array) -> None:
    """Add leaf ``i``'s class distribution to ``out`` (1-D, n_classes)."""
    if feature[i] == -2:
        out[right[i]] += 1.0
    else:
        r = right[i]
        for k in range(leaf_ptr[r], leaf_ptr[r + 1]):
            out[leaf_class[k]] += leaf_prob[k]


@njit(**_OPTS)
def _proba_into(x: Array, roots: Array, feature: Array, threshold: Array, right: Array,
        missing_left: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
        out: Array) -> None:
    for c in range(out.shape[0]):
        out[c] = 0.0
    for t in range(roots.shape[0]):
        i = _leaf(x, roots[t], feature, threshold, right, missing_left)
        _accumulate(i, feature, right, leaf_ptr, leaf_class, leaf_prob, out)
    n = np.float64(roots.shape[0])
    for c in range(out.shape[0]):
        out[c] = out[c] / n


@njit(**_OPTS)
def proba_one_checked(x: Array, roots: Array, feature: Array, threshold: Array, right: Array,
        missing_left: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
        out: Array) -> int:
    """``out[:] = P(class | x)`` for one row; returns 1 (``out`` untouched) if ``x`` has inf."""
    for j in range(x.shape[0]):
        if np.isinf(x[j]):
            return 1
    _proba_into(x, roots, feature, threshold, right, missing_left, leaf_ptr, leaf_class,
                leaf_prob, out)
    return 0


@njit(**_OPTS)
def proba_batch(X: Array, roots: Array, feature: Array, threshold: Array, right: Array,
        missing_left: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
        out: Array) -> None:
    """``out`` (zeroed, n_rows x n_classes) = probabilities of every row of ``X``.

    Tree-major loop: one tree's nodes stay in cache while all rows pass through it. Each
    output cell still receives its trees' contributions in tree order, like scikit-learn.
    """
    n_rows = X.shape[0]
    for t in range(roots.shape[0]):
        root = roots[t]
        for r in range(n_rows):
            i = _leaf(X[r], root, feature, threshold, right, missing_left)
            _accumulate(i, feature, right, leaf_ptr, leaf_class, leaf_prob, out[r])
    n = np.float64(roots.shape[0])
    for r in range(n_rows):
        for c in range(out.shape[1]):
            out[r, c] = out[r, c] / n


@njit(**_OPTS)
def scaled_proba_one(x: Array, scale: Array, offset: Array, clip_lo: float, clip_hi: float,
        do_clip: bool, xs: Array, roots: Array, feature: Array, threshold: Array, right: Array,
        missing_left: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
        out: Array) -> int:
    """Stage-1 hot path: ``xs = x * scale + offset`` (MinMaxScaler.transform), then ``out``.

    Returns ``argmax out`` (first maximum), or -1 if ``x`` or ``xs`` has a non-finite value.
    The multiply and the add round separately, exactly as MinMaxScaler's ``X *= scale_;
    X += min_`` does.
    """
    for j in range(x.shape[0]):
        v = x[j]
        if not np.isfinite(v):
            return -1
        s = v * scale[j]
        s = s + offset[j]
        if do_clip:
            if s < clip_lo:
                s = clip_lo
            elif s > clip_hi:
                s = clip_hi
        if not np.isfinite(s):
            return -1
        xs[j] = s
    _proba_into(xs, roots, feature, threshold, right, missing_left, leaf_ptr, leaf_class,
                leaf_prob, out)
    best = 0
    for c in range(1, out.shape[0]):
        if out[c] > out[best]:
            best = c
    return best


@njit(**_OPTS)
def stacked_proba_one(xs: Array, p1: Array, roots: Array, feature: Array, threshold: Array,
        right: Array, missing_left: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
        xe: Array, out: Array) -> int:
    """Stage-2 hot path: ``xe = [xs, p1]``, ``out = P2(class | xe)``; argmax or -1 if non-finite."""
    d = xs.shape[0]
    for j in range(d):
        if not np.isfinite(xs[j]):
            return -1
        xe[j] = xs[j]
    for j in range(p1.shape[0]):
        if not np.isfinite(p1[j]):
            return -1
        xe[d + j] = p1[j]
    _proba_into(xe, roots, feature, threshold, right, missing_left, leaf_ptr, leaf_class,
                leaf_prob, out)
    best = 0
    for c in range(1, out.shape[0]):
        if out[c] > out[best]:
            best = c
    return best
