"""Discriminant projection: extra forest inputs that are linear combinations of the features.

A random forest splits on one feature at a time, so a class that differs from healthy walking
only along a *combination* of features (a small shift in several harmonics at once) is cut
into many axis-aligned steps, and with few training walks the forest stops short of it.
:class:`hexfault.method.tsrf.TwoStageRandomForest` can therefore append ``k`` linear
discriminant directions of the scaled features to both stages' inputs (``lda_components``):

    z = offset + xs @ coef        (xs: the ``d`` scaled features, coef: ``(d, k)``)

and the forests are grown on ``[xs, z]`` (stage 1) and ``[xs, z, P1]`` (stage 2). The bundle
stores ``coef`` and ``offset`` (manifest ``projection``), so the services compute ``z`` from the
same scaled features the escalation payload already carries: no payload changes.

**Bits.** Training, the bundle's batch path and its compiled one-row path must give the same
``z`` to the last bit, or a row near a split threshold could be decided differently live than
offline. :func:`project` therefore fixes the order of the arithmetic: ``z`` starts at
``offset`` and adds ``xs[j] * coef[j]`` for ``j = 0 .. d-1`` in turn, each product and each sum
rounded on its own (IEEE float64, no fused multiply-add). numpy's elementwise operations and the
numba kernel (``fastmath`` off) both do exactly that; a BLAS matrix product would not (it
reorders and vectorises the sum).
"""

from __future__ import annotations

import numpy as np


def project(xs: np.ndarray, coef: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``offset + xs @ coef`` in a fixed order (see the module docstring): ``(k,)`` for one
    row ``(d,)``, ``(n, k)`` for a batch ``(n, d)``."""
    xs = np.asarray(xs, dtype=np.float64)
    one = xs.ndim == 1
    x2 = xs[None, :] if one else xs
    z = np.repeat(np.asarray(offset, dtype=np.float64)[None, :], x2.shape[0], axis=0)
    for j in range(coef.shape[0]):
        z += x2[:, j : j + 1] * coef[j]
    return z[0] if one else z


def augment(xs: np.ndarray, coef: np.ndarray | None, offset: np.ndarray | None) -> np.ndarray:
    """``[xs, project(xs)]`` along the last axis; ``xs`` itself when there is no projection."""
    if coef is None or offset is None:
        return np.asarray(xs, dtype=np.float64)
    return np.concatenate([np.asarray(xs, dtype=np.float64), project(xs, coef, offset)],
                          axis=-1)
