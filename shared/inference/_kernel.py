"""Compiled kernels of :mod:`hexfault.inference.forest` (numba, ``cache=True``).

Importing this module fails if numba is missing; :mod:`hexfault.inference.forest` then uses its
numpy fallback. Kernels never raise: they return a status code that the Python wrapper turns into
``ValueError``, so the hot path stays one dispatch. ``fastmath`` is off on purpose: results must
round exactly like numpy/scikit-learn (no FMA contraction, IEEE NaN rules).

Why the traversal looks like this (measured, see ``docs/inference.md``): walking one tree at a
time spends most of its time in mispredicted branches and in waiting for one node load after
another. :func:`_walk` instead advances every still-active tree of the forest by one level per
sweep with a branch-free step (``select`` instead of ``if``), so the node loads of different
trees are independent and overlap in the memory system; trees that reached their leaf are
compacted out of the active list.

Array arguments follow ``CompactForest._kernel_args``: ``roots, nodes, leaf_ptr, leaf_class,
leaf_prob`` (``nodes`` is the structured array of :data:`hexfault.inference.forest.NODE_DTYPE`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

Array = np.ndarray

_OPTS = {"cache": True, "nogil": True, "fastmath": False, "boundscheck": False}

_BLOCK = 64
"""Rows walked in lockstep through one tree by the batch kernel."""

# The per-node and per-leaf code below is written out inline on purpose: as helper functions
# taking the arrays, every call paid numba's reference counting on each array argument,
# which cost more than the arithmetic
# (measured: benchmarks/results/measurements.md#inference-kernel).


@njit(**_OPTS)
def _walk(x: Array, roots: Array, nodes: Array, leaf: Array) -> None:
    """``leaf[t]`` = leaf reached by row ``x`` in tree ``t``; all trees advance in lockstep.

    ``x`` is float64 and compared as float32, like scikit-learn. Each sweep moves every
    still-active tree one level down with a branch-free step and compacts the active list
    without a branch (a tree found at a leaf is not kept).
    """
    n_act = roots.shape[0]
    active = np.empty(n_act, dtype=np.int64)
    for t in range(n_act):
        leaf[t] = roots[t]
        active[t] = t
    while n_act > 0:
        w = 0
        for a in range(n_act):
            t = active[a]
            i = leaf[t]
            nd = nodes[i]
            v = np.float32(x[nd.feature])
            # v <= t: left; v > t: right; NaN (neither): the side learned by scikit-learn.
            left = (v <= nd.threshold) | ((v != v) & (nd.missing_left != 0))
            inner = nd.kind == 0
            nxt = (i + 1) * left + nd.right * (1 - left)
            leaf[t] = nxt * inner + i * (1 - inner)  # a leaf stays where it is
            active[w] = t
            w += inner
        n_act = w


@njit(**_OPTS)
def _proba_into(x: Array, roots: Array, nodes: Array, leaf_ptr: Array, leaf_class: Array,
                leaf_prob: Array, out: Array) -> None:
    """``out = P(class | x)``: leaf distributions summed in tree order, then / n_trees."""
    n_trees = roots.shape[0]
    leaf = np.empty(n_trees, dtype=np.int64)
    _walk(x, roots, nodes, leaf)
    for c in range(out.shape[0]):
        out[c] = 0.0
    for t in range(n_trees):  # tree order, as scikit-learn accumulates
        nd = nodes[leaf[t]]
        r = nd.right
        if nd.kind == 1:
            out[r] += 1.0
        else:
            for k in range(leaf_ptr[r], leaf_ptr[r + 1]):
                out[leaf_class[k]] += leaf_prob[k]
    n = np.float64(n_trees)
    for c in range(out.shape[0]):
        out[c] = out[c] / n


@njit(**_OPTS)
def proba_one_checked(x: Array, roots: Array, nodes: Array, leaf_ptr: Array,
                      leaf_class: Array, leaf_prob: Array, out: Array) -> int:
    """``out = P(class | x)`` for one row; returns 1 (``out`` untouched) if ``x`` has inf."""
    for j in range(x.shape[0]):
        if np.isinf(x[j]):
            return 1
    _proba_into(x, roots, nodes, leaf_ptr, leaf_class, leaf_prob, out)
    return 0


@njit(**_OPTS)
def proba_batch(X: Array, roots: Array, nodes: Array, leaf_ptr: Array, leaf_class: Array,
                leaf_prob: Array, out: Array) -> None:
    """``out`` (zeroed, n_rows x n_classes) = probabilities of every row of ``X``.

    Tree-major: one tree's nodes stay in cache while blocks of :data:`_BLOCK` rows walk it in
    lockstep (the same branch-free step as :func:`_walk`). Each output cell still receives
    its trees' contributions in tree order, like scikit-learn.
    """
    n_rows = X.shape[0]
    pos = np.empty(_BLOCK, dtype=np.int64)
    active = np.empty(_BLOCK, dtype=np.int64)
    for t in range(roots.shape[0]):
        root = roots[t]
        for r0 in range(0, n_rows, _BLOCK):
            m = min(_BLOCK, n_rows - r0)
            n_act = m
            for k in range(m):
                pos[k] = root
                active[k] = k
            while n_act > 0:
                w = 0
                for a in range(n_act):
                    k = active[a]
                    i = pos[k]
                    nd = nodes[i]
                    v = np.float32(X[r0 + k, nd.feature])
                    left = (v <= nd.threshold) | ((v != v) & (nd.missing_left != 0))
                    inner = nd.kind == 0
                    nxt = (i + 1) * left + nd.right * (1 - left)
                    pos[k] = nxt * inner + i * (1 - inner)
                    active[w] = k
                    w += inner
                n_act = w
            for k in range(m):
                nd = nodes[pos[k]]
                r = nd.right
                if nd.kind == 1:
                    out[r0 + k, r] += 1.0
                else:
                    for j in range(leaf_ptr[r], leaf_ptr[r + 1]):
                        out[r0 + k, leaf_class[j]] += leaf_prob[j]
    n = np.float64(roots.shape[0])
    for r in range(n_rows):
        for c in range(out.shape[1]):
            out[r, c] = out[r, c] / n


@njit(**_OPTS)
def _argmax(p: Array) -> int:
    """First index of the maximum, like ``np.argmax``."""
    best = 0
    for c in range(1, p.shape[0]):
        if p[c] > p[best]:
            best = c
    return best


@njit(**_OPTS)
def _project_into(src: Array, d: int, coef: Array, z0: Array, dst: Array, at: int) -> bool:
    """``dst[at + i] = z0[i] + sum_j src[j] coef[j, i]`` for the ``coef.shape[1]`` directions,
    summed in ``j`` order, each product and sum rounded on its own
    (:func:`hexfault.inference.projection.project`); False if a sum is not finite."""
    for i in range(coef.shape[1]):
        acc = z0[i]
        for j in range(d):
            p = src[j] * coef[j, i]
            acc = acc + p
        if not np.isfinite(acc):
            return False
        dst[at + i] = acc
    return True


@njit(**_OPTS)
def scaled_proba_one(x: Array, scale: Array, offset: Array, clip_lo: float, clip_hi: float,
                     do_clip: bool, coef: Array, z0: Array, xa: Array, roots: Array,
                     nodes: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
                     out: Array) -> int:
    """Stage-1 hot path: ``xa[:d] = x * scale + offset`` (MinMaxScaler.transform), then the
    ``k = coef.shape[1]`` projected inputs ``xa[d + i] = z0[i] + sum_j xa[j] coef[j, i]``
    summed in ``j`` order (:func:`hexfault.inference.projection.project`; ``k`` = 0 for a
    bundle without a projection), ``out = P1`` of ``xa``.

    Returns ``argmax out`` (first maximum), or -1 if ``x`` or ``xa`` has a non-finite value.
    The multiply and the add round separately, exactly as MinMaxScaler's ``X *= scale_;
    X += min_`` does.
    """
    d = x.shape[0]
    for j in range(d):
        v = x[j]
        if not np.isfinite(v):
            return -1
        s = v * scale[j]
        s = s + offset[j]
        if do_clip:
            s = min(max(s, clip_lo), clip_hi)
        if not np.isfinite(s):
            return -1
        xa[j] = s
    if not _project_into(xa, d, coef, z0, xa, d):
        return -1
    _proba_into(xa, roots, nodes, leaf_ptr, leaf_class, leaf_prob, out)
    return _argmax(out)


@njit(**_OPTS)
def stacked_proba_one(xs: Array, coef: Array, z0: Array, p1: Array, roots: Array,
                      nodes: Array, leaf_ptr: Array, leaf_class: Array, leaf_prob: Array,
                      xe: Array, out: Array) -> int:
    """Stage-2 hot path: ``xe = [xs, z, p1]`` with the ``k = coef.shape[1]`` projected inputs
    ``z`` summed as in :func:`scaled_proba_one` (``k`` = 0 without a projection), ``out =
    P2``; argmax, or -1 if an input or ``z`` is non-finite."""
    d = xs.shape[0]
    for j in range(d):
        if not np.isfinite(xs[j]):
            return -1
        xe[j] = xs[j]
    k = coef.shape[1]
    if not _project_into(xs, d, coef, z0, xe, d):
        return -1
    for j in range(p1.shape[0]):
        if not np.isfinite(p1[j]):
            return -1
        xe[d + k + j] = p1[j]
    _proba_into(xe, roots, nodes, leaf_ptr, leaf_class, leaf_prob, out)
    return _argmax(out)
