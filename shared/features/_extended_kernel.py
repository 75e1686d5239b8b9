"""Compiled kernels of :mod:`hexfault.features.extended` (numba, ``cache=True``): the
9-signal statistics and the start of the window.

It computes exactly what :func:`hexfault.features.extended._features_of_window_numpy` computes, bit
for bit: the same elementwise operations in the same order, and sums done with numpy's own pairwise
summation (:func:`_sum` reproduces ``np.add.reduce`` on a contiguous float64 row: blocks of at most
128 items summed with 8 interleaved accumulators, longer rows split in two at a multiple
of 8). ``fastmath`` is off, so no operation is reordered or fused. ``tests/test_sim_featurize.py``
checks the equality against a per-signal reference.

Why: in the live featurizer one window is computed per 10 Hz vector, between idle gaps, so
every numpy call runs with cold caches; one compiled call replaces about 40 of them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = {"cache": True, "nogil": True, "fastmath": False, "boundscheck": False}

# Columns of hexfault.features.extended.BLOCK_FIELDS (checked there at import).
COL_T, COL_X, COL_Y, COL_Z, COL_VX, COL_VY, COL_VZ = 0, 1, 2, 3, 4, 5, 6
COL_ROLL, COL_PITCH, COL_YAW, COL_RS, COL_PS, COL_YS, COL_PHASE = 7, 8, 9, 10, 11, 12, 13

_BLOCK = 128  # numpy's PW_BLOCKSIZE
MAX_SAMPLES = _BLOCK * 2**7
"""Longest window (samples) the kernel takes; longer ones use the numpy code (same result)."""


@njit(**_OPTS)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """numpy's pairwise sum of ``a[lo:lo + n]`` for ``n <= 128`` (no recursion needed)."""
    if n < 8:
        res = -0.0  # numpy starts at -0.0 so that a sum of -0.0 stays -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0 = a[lo]
    r1 = a[lo + 1]
    r2 = a[lo + 2]
    r3 = a[lo + 3]
    r4 = a[lo + 4]
    r5 = a[lo + 5]
    r6 = a[lo + 6]
    r7 = a[lo + 7]
    i = 8
    lim = n - (n % 8)
    while i < lim:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


# numpy recurses; numba cannot cache recursive functions, so each level is its own function
# (level k handles up to 128 * 2**k items).
def _split(n: int) -> int:
    n2 = n // 2
    return n2 - n2 % 8


_split_nb = njit(**_OPTS)(_split)


@njit(**_OPTS)
def _sum1(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _block_sum(a, lo, n2) + _block_sum(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum2(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum1(a, lo, n2) + _sum1(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum3(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum2(a, lo, n2) + _sum2(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum4(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum3(a, lo, n2) + _sum3(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum5(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum4(a, lo, n2) + _sum4(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum6(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum5(a, lo, n2) + _sum5(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum7(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    n2 = _split_nb(n)
    return _sum6(a, lo, n2) + _sum6(a, lo + n2, n - n2)


@njit(**_OPTS)
def _sum(a: np.ndarray) -> float:  # pragma: no cover - compiled
    """``np.add.reduce(a)`` of a contiguous float64 row of at most :data:`MAX_SAMPLES` items."""
    return _sum7(a, 0, a.shape[0])


@njit(**_OPTS)
def signal_stats(
    w: np.ndarray, out: np.ndarray, cy: np.ndarray, sy: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Fill ``out[:90]`` (mean, std, 4 harmonics x cos/sin of the 9 signals, SIGNALS order)
    and ``cy, sy`` (cos and sin of the yaw) from window ``w`` (m rows, oldest first)."""
    m = w.shape[0]
    sig = np.empty((9, m))
    basis = np.empty((8, m))
    d = np.empty(m)
    p = np.empty(m)
    two_pi = 2.0 * np.pi
    for j in range(m):
        c = np.cos(w[j, COL_YAW])
        s = np.sin(w[j, COL_YAW])
        cy[j] = c
        sy[j] = s
        vn = w[j, COL_VX]
        ve = w[j, COL_VY]
        sig[0, j] = w[j, COL_ROLL]
        sig[1, j] = w[j, COL_PITCH]
        sig[2, j] = -w[j, COL_Z]
        sig[3, j] = c * vn + s * ve
        sig[4, j] = (-s) * vn + c * ve
        sig[5, j] = w[j, COL_VZ]
        sig[6, j] = w[j, COL_RS]
        sig[7, j] = w[j, COL_PS]
        sig[8, j] = w[j, COL_YS]
        ang = two_pi * w[j, COL_PHASE]
        for k in range(4):
            ka = (k + 1.0) * ang
            basis[2 * k, j] = np.cos(ka)
            basis[2 * k + 1, j] = np.sin(ka)
    for r in range(9):
        row = sig[r]
        mean = _sum(row) / m
        for j in range(m):
            d[j] = row[j] - mean
        for j in range(m):
            p[j] = d[j] * d[j]
        out[10 * r] = mean
        out[10 * r + 1] = np.sqrt(_sum(p) / m)
        for b in range(8):
            for j in range(m):
                p[j] = d[j] * basis[b, j]
            out[10 * r + 2 + b] = 2.0 * (_sum(p) / m)


@njit(**_OPTS)
def window_start(phase: np.ndarray, window_cycles: float) -> int:  # pragma: no cover - compiled
    """:func:`hexfault.features.extended.window_start`, or -1 for None: the same index, bit for bit.

    numpy's version takes the wrapped phase steps newest first and their running sum
    (``np.cumsum``, a plain left-to-right sum); this adds the same steps in the same order and
    stops at the first sum that reaches ``window_cycles``, or at the first non-finite one
    (numpy cuts the sums there). Starting from ``0.0`` changes no sum: ``0.0 + x == x``, and
    a ``-0.0`` turned ``0.0`` compares the same.
    """
    n = phase.shape[0]
    if n < 2:
        return -1
    acc = 0.0
    for j in range(n - 2, -1, -1):
        d = phase[j + 1] - phase[j]
        d = d - np.floor(d + 0.5)  # wrap into [-0.5, 0.5)
        acc += d
        if not np.isfinite(acc):
            return -1
        if acc >= window_cycles:
            return j
    return -1
