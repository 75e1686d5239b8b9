"""A compact, pickle-free evaluator for fitted scikit-learn classification forests.

:class:`CompactForest` flattens the trees of a fitted ``RandomForestClassifier`` (or any list
of fitted ``DecisionTreeClassifier``) into a handful of small arrays and evaluates them with a
compiled loop (numba) or, when numba cannot be imported, a vectorised numpy fallback. It gives
the same probabilities as scikit-learn's ``predict_proba``; see "Exactness" below.

Layout (all plain arrays, see :meth:`CompactForest.save`)
---------------------------------------------------------
Each tree is renumbered in pre-order, so the left child of an internal node ``i`` is always
``i + 1`` and only the right child is stored. Trees are concatenated; ``roots[t]`` is the index
of tree ``t``'s root. A node is one 12-byte record of the structured array ``nodes`` (one
cache access per visited node, which measured faster than one array per field):

============= ========= ================================================================
field         dtype     meaning
============= ========= ================================================================
threshold     float32   split threshold, rounded DOWN to float32 (see "Exactness")
right         int32     right child (internal); class (pure leaf); CSR row (impure leaf)
feature       int16     split feature (0 at leaves, so a branch-free step can read it)
missing_left  uint8     1 if a NaN goes to the left child (scikit-learn's learned rule)
kind          uint8     0 internal node, 1 pure leaf, 2 impure leaf
============= ========= ================================================================

Impure leaves keep their class distribution as sparse ``(class, probability)`` pairs in CSR
form (``leaf_ptr`` int32, ``leaf_class`` int16, ``leaf_prob`` float64); pure leaves (most leaves
of a fully grown forest) cost nothing beyond their node. This is what makes the compact form a
few percent of the pickled forest, whose ``value`` array holds ``n_classes`` float64 per node.

Exactness
---------
scikit-learn casts ``X`` to float32 and tests ``x32 <= t64`` with a float64 threshold. With
``t32`` = the largest float32 ``<= t64``, ``x32 <= t64`` holds iff ``x32 <= t32``, so storing
``t32`` reproduces every decision bit for bit, including inputs exactly at a threshold and
float64 inputs that round differently to float32. Leaf probabilities are scikit-learn's own
float64 leaf values, summed in tree order and divided by the tree count exactly as
``predict_proba`` does, so the results are bitwise identical in practice; the documented and
tested bound is ``|p - p_sklearn| <= 1e-12`` with identical ``argmax``.

NaN and infinity
----------------
A NaN feature follows scikit-learn (>= 1.3): it goes to the child stored in ``missing_left``,
which scikit-learn learned at fit time (the side the missing values went to, or the child with
more training samples when the tree saw no missing values). ``+inf``/``-inf`` are refused with
``ValueError``, as scikit-learn refuses them. The bundle's stage-1/stage-2 hot paths are
stricter and refuse any non-finite value (the services drop such inputs).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.errors import BundleError
from hexfault.provenance import sha256_file

FOREST_FORMAT = "hexfault-compact-forest"
"""The ``format`` string in a compact forest header file."""

FOREST_FORMAT_VERSION = 1
"""Version of the on-disk layout; loading any other version is refused."""

INTERNAL = 0
"""``kind`` of a split node."""

LEAF_PURE = 1
"""``kind`` of a leaf with all its probability on one class (the class index is ``right``)."""

LEAF_IMPURE = 2
"""``kind`` of a leaf whose distribution is row ``right`` of the CSR leaf table."""

NODE_DTYPE = np.dtype(
    [("threshold", "<f4"), ("right", "<i4"), ("feature", "<i2"), ("missing_left", "u1"),
     ("kind", "u1")]
)
"""One tree node, 12 bytes (see the module docstring)."""

BACKEND_ENV = "HEXFAULT_FOREST_BACKEND"
"""Environment variable forcing a backend: ``numba`` or ``numpy`` (default: best available)."""

ARRAY_NAMES: tuple[str, ...] = (
    "roots",
    "nodes",
    "leaf_ptr",
    "leaf_class",
    "leaf_prob",
    "classes",
)
"""The arrays of a compact forest, in file order."""

_DTYPES: dict[str, np.dtype] = {
    "roots": np.dtype("<i4"),
    "nodes": NODE_DTYPE,
    "leaf_ptr": np.dtype("<i4"),
    "leaf_class": np.dtype("<i2"),
    "leaf_prob": np.dtype("<f8"),
    "classes": np.dtype("<i8"),
}

_MAX_FEATURES = np.iinfo(np.int16).max
_MAX_NODES = np.iinfo(np.int32).max - 1

try:  # The fast path; the numpy fallback below is used when numba is missing or broken.
    from hexfault.inference import _kernel as _nb

    NUMBA_AVAILABLE = True
except Exception:  # noqa: BLE001 - any import failure (no wheel, broken LLVM) means fallback
    _nb = None  # type: ignore[assignment]
    NUMBA_AVAILABLE = False


def default_backend() -> str:
    """The backend used when none is asked for: ``$HEXFAULT_FOREST_BACKEND`` or the fastest."""
    forced = os.environ.get(BACKEND_ENV, "").strip().lower()
    if forced in ("numba", "numpy"):
        return forced
    return "numba" if NUMBA_AVAILABLE else "numpy"


def round_down_float32(t: np.ndarray) -> np.ndarray:
    """The largest float32 ``<= t`` for every float64 ``t`` (``inf`` stays ``inf``)."""
    t = np.asarray(t, dtype=np.float64)
    t32 = t.astype(np.float32)
    up = t32.astype(np.float64) > t
    t32[up] = np.nextafter(t32[up], np.float32(-np.inf))
    return t32


def as_kernel_row(x: np.ndarray) -> np.ndarray:
    """``x`` as a writable, C-contiguous float64 array (a copy only when it is not one).

    numba compiles one specialisation per array type, and read-only (e.g. ``np.frombuffer``
    of a message payload) or strided arrays are other types: without this the first such
    sample would pay a compilation on the hot path.
    """
    if (
        type(x) is not np.ndarray
        or x.dtype != np.float64
        or not x.flags.c_contiguous
        or not x.flags.writeable
    ):
        return np.array(x, dtype=np.float64)
    return x


def _tree_arrays(tree: Any) -> tuple[Any, np.ndarray]:
    """``(tree_, leaf value matrix (n_nodes, n_classes) as predict_proba returns it)``."""
    t = tree.tree_
    if t.n_outputs != 1:
        raise ValueError("multi-output trees are not supported")
    n_classes = int(np.atleast_1d(t.n_classes)[0])
    value = np.asarray(t.value, dtype=np.float64)[:, 0, :n_classes]
    sums = value.sum(axis=1)
    leaves = t.children_left == -1
    # scikit-learn >= 1.4 stores class fractions in tree_.value and predict_proba returns them
    # as they are; older versions stored weighted counts and normalised at predict time.
    if not np.allclose(sums[leaves], 1.0, rtol=0, atol=1e-9):
        norm = sums.copy()
        norm[norm == 0.0] = 1.0
        value = value / norm[:, None]
    return t, value


class CompactForest:
    """A fitted classification forest as flat arrays, evaluated without scikit-learn.

    Build with :meth:`from_sklearn`, evaluate with :meth:`predict_proba` (2-D batch) or
    :meth:`predict_proba_one` (one row, the low-latency path), persist with :meth:`save` and
    :meth:`load`. Probability columns follow :attr:`classes` (scikit-learn's ``classes_``).

    Parameters
    ----------
    arrays:
        The arrays named in :data:`ARRAY_NAMES` (validated here; a malformed set raises
        :class:`~hexfault.errors.BundleError`).
    n_features:
        Number of input features the trees were fitted on.
    backend:
        ``"numba"``, ``"numpy"`` or ``None`` for :func:`default_backend`.
    """

    def __init__(
        self, arrays: dict[str, np.ndarray], n_features: int, backend: str | None = None
    ) -> None:
        self.n_features = int(n_features)
        for name in ARRAY_NAMES:
            if name not in arrays:
                raise BundleError(f"compact forest is missing array {name!r}")
        # np.asarray turns a np.memmap into a plain ndarray view of the same mapping: numba
        # dispatches much faster on plain arrays than on ndarray subclasses, and every
        # one-row call pays that dispatch per array argument
        # (measured: benchmarks/results/measurements.md#inference-forest).
        self._arrays = {name: np.asarray(arrays[name]) for name in ARRAY_NAMES}
        for name, arr in self._arrays.items():
            setattr(self, name, arr)
        self._validate()
        self.n_trees = int(self.roots.shape[0])
        self.n_classes = int(self.classes.shape[0])
        self.n_nodes = int(self.nodes.shape[0])
        self.backend = backend or default_backend()
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"unknown backend {self.backend!r} (use 'numba' or 'numpy')")
        if self.backend == "numba" and not NUMBA_AVAILABLE:
            raise ValueError("backend 'numba' requested but numba cannot be imported")
        # Tuple of arrays handed to the compiled kernels in a fixed order.
        self._kernel_args = (
            self.roots,
            self.nodes,
            self.leaf_ptr,
            self.leaf_class,
            self.leaf_prob,
        )
        # Per-field views of the node records, for the numpy fallback and for inspection.
        self.feature = self.nodes["feature"]
        self.threshold = self.nodes["threshold"]
        self.right = self.nodes["right"]
        self.missing_left = self.nodes["missing_left"]
        self.kind = self.nodes["kind"]

    # Declared for type checkers; set from ``arrays`` in __init__.
    roots: np.ndarray
    nodes: np.ndarray
    leaf_ptr: np.ndarray
    leaf_class: np.ndarray
    leaf_prob: np.ndarray
    classes: np.ndarray

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_sklearn(cls, rf: Any, backend: str | None = None) -> CompactForest:
        """Flatten a fitted ``RandomForestClassifier``/``ExtraTreesClassifier`` or list of trees.

        For a forest, columns follow ``rf.classes_`` and the result equals
        ``rf.predict_proba``. For a list of ``DecisionTreeClassifier`` the columns are the
        sorted union of their ``classes_`` and the result is the mean of the trees'
        ``predict_proba`` (a class unknown to a tree gets 0 from it).
        """
        if isinstance(rf, Sequence) and not isinstance(rf, (str, bytes)):
            trees = list(rf)
            if not trees:
                raise ValueError("cannot build a forest from an empty list of trees")
            classes = np.unique(np.concatenate([np.asarray(t.classes_) for t in trees]))
            col_maps = [np.searchsorted(classes, np.asarray(t.classes_)) for t in trees]
            n_features = int(trees[0].n_features_in_)
        else:
            if not hasattr(rf, "estimators_"):
                raise ValueError("expected a fitted scikit-learn forest or a list of fitted trees")
            trees = list(rf.estimators_)
            classes = np.asarray(rf.classes_)
            if classes.ndim != 1:
                raise ValueError("multi-output forests are not supported")
            col_maps = [np.arange(classes.shape[0])] * len(trees)
            n_features = int(rf.n_features_in_)
        if not np.issubdtype(classes.dtype, np.integer):
            as_int = classes.astype(np.int64)
            if not np.array_equal(as_int, classes):
                raise ValueError(f"class labels must be integers, got {classes.dtype}")
            classes = as_int
        if n_features > _MAX_FEATURES:
            raise ValueError(f"at most {_MAX_FEATURES} features are supported")

        node_blocks: list[np.ndarray] = []
        roots: list[int] = []
        ptr: list[int] = [0]
        leaf_cls: list[np.ndarray] = []
        leaf_p: list[np.ndarray] = []
        n_impure = 0
        offset = 0
        for tree, cmap in zip(trees, col_maps, strict=True):
            if int(tree.n_features_in_) != n_features:
                raise ValueError("all trees must be fitted on the same number of features")
            t, value = _tree_arrays(tree)
            order = _preorder(t.children_left, t.children_right)
            new_id = np.empty_like(order)
            new_id[order] = np.arange(order.shape[0])
            left = t.children_left[order]
            is_leaf = left == -1
            block = np.zeros(order.shape[0], dtype=NODE_DTYPE)
            internal = ~is_leaf
            block["feature"][internal] = t.feature[order][internal]
            block["threshold"][internal] = round_down_float32(t.threshold[order][internal])
            block["right"][internal] = new_id[t.children_right[order][internal]] + offset
            block["missing_left"][internal] = np.asarray(t.missing_go_to_left,
                                                         dtype=np.uint8)[order][internal]
            vals = value[order]
            for i in np.flatnonzero(is_leaf):
                nz = np.flatnonzero(vals[i])
                if nz.shape[0] == 1 and vals[i, nz[0]] == 1.0:
                    block["kind"][i] = LEAF_PURE
                    block["right"][i] = cmap[nz[0]]
                else:
                    block["kind"][i] = LEAF_IMPURE
                    block["right"][i] = n_impure
                    n_impure += 1
                    leaf_cls.append(cmap[nz].astype(np.int16))
                    leaf_p.append(vals[i, nz])
                    ptr.append(ptr[-1] + nz.shape[0])
            roots.append(offset)
            node_blocks.append(block)
            offset += order.shape[0]
            if offset > _MAX_NODES:
                raise ValueError("forest too large for 32-bit node indices")
        arrays = {
            "roots": np.asarray(roots, dtype=np.int32),
            "nodes": np.concatenate(node_blocks),
            "leaf_ptr": np.asarray(ptr, dtype=np.int32),
            "leaf_class": (
                np.concatenate(leaf_cls) if leaf_cls else np.zeros(0, np.int16)
            ).astype(np.int16),
            "leaf_prob": (
                np.concatenate(leaf_p) if leaf_p else np.zeros(0, np.float64)
            ).astype(np.float64),
            "classes": classes.astype(np.int64),
        }
        return cls(arrays, n_features, backend=backend)

    def with_classes(self, classes: np.ndarray) -> CompactForest:
        """This forest with probability columns for ``classes`` (a sorted superset).

        A class the forest never saw gets probability 0, like ``_aligned_proba`` in
        :mod:`hexfault.method.tsrf` does for a stage-1 forest fitted on a subset of the classes.
        """
        new = np.asarray(classes).astype(np.int64)
        if np.any(np.diff(new) <= 0):
            raise ValueError("classes must be strictly increasing")
        pos = np.searchsorted(new, self.classes)
        if np.any(pos >= new.shape[0]) or not np.array_equal(new[np.minimum(pos, new.shape[0] - 1)],
                                                             self.classes):
            raise ValueError(f"classes {list(new)} do not contain all of {list(self.classes)}")
        if np.array_equal(new, self.classes):
            return self
        arrays = {name: np.array(arr) for name, arr in self._arrays.items()}
        right = arrays["nodes"]["right"]
        pure = arrays["nodes"]["kind"] == LEAF_PURE
        right[pure] = pos[right[pure]]
        arrays["leaf_class"] = pos[arrays["leaf_class"]].astype(np.int16)
        arrays["classes"] = new
        return CompactForest(arrays, self.n_features, backend=self.backend)

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        """Check dtypes, shapes and every index, so a crafted file cannot read out of bounds."""
        a = self._arrays
        for name, dt in _DTYPES.items():
            arr = a[name]
            if arr.dtype != dt or arr.ndim != 1:
                raise BundleError(f"compact forest array {name!r}: expected 1-D {dt}, got "
                                  f"{arr.ndim}-D {arr.dtype}")
        nodes = a["nodes"]
        n_nodes = nodes.shape[0]
        roots = a["roots"]
        n_classes = a["classes"].shape[0]
        if roots.shape[0] == 0 or n_nodes == 0 or n_classes == 0:
            raise BundleError("compact forest has no trees, nodes or classes")
        if self.n_features < 1 or self.n_features > _MAX_FEATURES:
            raise BundleError(f"compact forest: bad n_features {self.n_features}")
        if roots[0] != 0 or np.any(np.diff(roots) <= 0) or roots[-1] >= n_nodes:
            raise BundleError("compact forest: tree roots are not increasing node offsets")
        if np.any(np.diff(a["classes"]) <= 0):
            raise BundleError("compact forest: classes are not strictly increasing")
        ptr = a["leaf_ptr"]
        n_impure = ptr.shape[0] - 1
        if n_impure < 0 or ptr[0] != 0 or np.any(np.diff(ptr) < 0):
            raise BundleError("compact forest: leaf_ptr is not an increasing CSR offset array")
        nnz = int(ptr[-1])
        if a["leaf_class"].shape[0] != nnz or a["leaf_prob"].shape[0] != nnz:
            raise BundleError("compact forest: leaf table sizes disagree with leaf_ptr")
        if nnz and (a["leaf_class"].min() < 0 or a["leaf_class"].max() >= n_classes):
            raise BundleError("compact forest: leaf class index out of range")
        if nnz and not np.all(np.isfinite(a["leaf_prob"])):
            raise BundleError("compact forest: non-finite leaf probability")
        feat = nodes["feature"]
        kind = nodes["kind"]
        right = nodes["right"].astype(np.int64)
        idx = np.arange(n_nodes, dtype=np.int64)
        tree_end = np.empty(n_nodes, dtype=np.int64)
        bounds = np.append(roots.astype(np.int64), n_nodes)
        for k in range(roots.shape[0]):
            tree_end[bounds[k] : bounds[k + 1]] = bounds[k + 1]
        if np.any(kind > LEAF_IMPURE):
            raise BundleError("compact forest: unknown node kind")
        internal = kind == INTERNAL
        # Every node's feature is read by the branch-free step, leaves included.
        if np.any(feat < 0) or np.any(feat >= self.n_features):
            raise BundleError("compact forest: split feature index out of range")
        # Children strictly after their parent and inside the same tree: traversal must end.
        if np.any(idx[internal] + 1 >= tree_end[internal]) or np.any(
            (right[internal] <= idx[internal] + 1) | (right[internal] >= tree_end[internal])
        ):
            raise BundleError("compact forest: child index out of range")
        pure = kind == LEAF_PURE
        if np.any((right[pure] < 0) | (right[pure] >= n_classes)):
            raise BundleError("compact forest: pure-leaf class out of range")
        impure = kind == LEAF_IMPURE
        if np.any((right[impure] < 0) | (right[impure] >= n_impure)):
            raise BundleError("compact forest: leaf row out of range")
        if np.any(np.isnan(nodes["threshold"][internal])):
            raise BundleError("compact forest: NaN split threshold")

    # ------------------------------------------------------------------ evaluation
    @property
    def nbytes(self) -> int:
        """Total bytes of the arrays (what the evaluator holds in memory)."""
        return int(sum(arr.nbytes for arr in self._arrays.values()))

    def _check_batch(self, X: Any) -> np.ndarray:
        X = np.asarray(X)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"expected X of shape (n_samples, {self.n_features}), got "
                             f"{X.shape}")
        if not np.issubdtype(X.dtype, np.number) or np.issubdtype(X.dtype, np.complexfloating):
            raise ValueError(f"expected a real numeric X, got dtype {X.dtype}")
        X = np.ascontiguousarray(X, dtype=np.float64)
        if np.isinf(X).any():
            raise ValueError("X contains +-inf (NaN is allowed and routed like scikit-learn)")
        return X

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Class probabilities ``(n_samples, n_classes)`` of a 2-D batch, columns = classes."""
        X = self._check_batch(X)
        out = np.zeros((X.shape[0], self.n_classes), dtype=np.float64)
        if X.shape[0] == 0:
            return out
        if self.backend == "numba":
            _nb.proba_batch(X, *self._kernel_args, out)
        else:
            self._proba_numpy(X, out)
        return out

    def predict_proba_one(self, x: np.ndarray) -> np.ndarray:
        """Class probabilities ``(n_classes,)`` of one sample ``x`` of shape ``(n_features,)``."""
        x = np.asarray(x)
        if x.shape != (self.n_features,):
            raise ValueError(f"expected x of shape ({self.n_features},), got {x.shape}")
        x = as_kernel_row(x)
        out = np.empty(self.n_classes, dtype=np.float64)
        if self.backend == "numba":
            if _nb.proba_one_checked(x, *self._kernel_args, out) != 0:
                raise ValueError("x contains +-inf (NaN is allowed and routed like scikit-learn)")
        else:
            if np.isinf(x).any():
                raise ValueError("x contains +-inf (NaN is allowed and routed like scikit-learn)")
            out2 = np.zeros((1, self.n_classes), dtype=np.float64)
            self._proba_numpy(x[None, :], out2)
            out[:] = out2[0]
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class labels (``classes[argmax proba]``, first maximum on ties, like scikit-learn)."""
        return self.classes[np.argmax(self.predict_proba(X), axis=1)]

    def warmup(self) -> None:
        """Compile (or load from numba's cache) the kernels now, not on the first real call."""
        x = np.zeros(self.n_features)
        self.predict_proba_one(x)
        self.predict_proba(x[None, :])

    def leaf_indices(self, X: np.ndarray) -> np.ndarray:
        """Node index of the leaf each row reaches in each tree, ``(n_samples, n_trees)``.

        Pure numpy; this is the fallback's traversal, exposed for tests and diagnostics.
        """
        X32 = self._check_batch(X).astype(np.float32)
        n = X32.shape[0]
        node = np.broadcast_to(self.roots, (n, self.n_trees)).copy()
        rows = np.broadcast_to(np.arange(n)[:, None], node.shape)
        active = self.kind[node] == INTERNAL
        while active.any():
            nd = node[active]
            f = self.feature[nd].astype(np.intp)
            v = X32[rows[active], f]
            thr = self.threshold[nd]
            go_left = (v <= thr) | (np.isnan(v) & (self.missing_left[nd] == 1))
            node[active] = np.where(go_left, nd + 1, self.right[nd])
            active = self.kind[node] == INTERNAL
        return node

    def _proba_numpy(self, X: np.ndarray, out: np.ndarray) -> None:
        """Fallback: vectorised traversal, then per-tree accumulation in tree order."""
        leaves = self.leaf_indices(X)
        n = X.shape[0]
        rows = np.arange(n)
        ptr = self.leaf_ptr
        for t in range(self.n_trees):
            leaf = leaves[:, t]
            r = self.right[leaf]
            pure = self.kind[leaf] == LEAF_PURE
            contrib = np.zeros_like(out)
            contrib[rows[pure], r[pure]] = 1.0
            imp_rows = rows[~pure]
            if imp_rows.shape[0]:
                lr = r[~pure]
                starts, ends = ptr[lr], ptr[lr + 1]
                counts = ends - starts
                rep_rows = np.repeat(imp_rows, counts)
                k = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(
                    counts.sum()
                )
                contrib[rep_rows, self.leaf_class[k]] = self.leaf_prob[k]
            out += contrib
        out /= self.n_trees

    # ------------------------------------------------------------------ persistence
    def header(self) -> dict[str, Any]:
        """JSON-able description of the forest (without array hashes)."""
        return {
            "format": FOREST_FORMAT,
            "version": FOREST_FORMAT_VERSION,
            "n_trees": self.n_trees,
            "n_features": self.n_features,
            "n_classes": self.n_classes,
            "n_nodes": self.n_nodes,
            "classes": [int(c) for c in self.classes],
        }

    def save(self, directory: str | os.PathLike[str], name: str) -> list[Path]:
        """Write ``<name>.json`` and one ``<name>.<array>.npy`` per array into ``directory``.

        The ``.npy`` files are written with ``allow_pickle=False``; the JSON header lists each
        file's dtype, shape, size and SHA-256. Returns the paths written (header last).
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        files: dict[str, Any] = {}
        written: list[Path] = []
        for arr_name in ARRAY_NAMES:
            arr = np.ascontiguousarray(self._arrays[arr_name], dtype=_DTYPES[arr_name])
            path = d / f"{name}.{arr_name}.npy"
            with open(path, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
            files[arr_name] = {
                "file": path.name,
                "dtype": arr.dtype.str,
                "shape": list(arr.shape),
                "bytes": path.stat().st_size,
                "sha256": sha256_file(path),
            }
            written.append(path)
        header = self.header()
        header["arrays"] = files
        hpath = d / f"{name}.json"
        with open(hpath, "w", encoding="utf-8") as fh:
            json.dump(header, fh, indent=1, sort_keys=True)
            fh.write("\n")
        written.append(hpath)
        return written

    @classmethod
    def load(
        cls,
        directory: str | os.PathLike[str],
        name: str,
        mmap: bool = True,
        backend: str | None = None,
        verify: bool = True,
    ) -> CompactForest:
        """Load a forest written by :meth:`save`; refuse anything malformed with BundleError.

        Every file's size and (with ``verify``) SHA-256 is checked against the header before
        it is mapped; a wrong format name or version, a missing, truncated or tampered file
        is refused with a message naming the file. With ``mmap`` the arrays are memory-mapped
        read-only (``np.load(mmap_mode="r")``), so several processes share the page cache.
        """
        d = Path(directory)
        hpath = d / f"{name}.json"
        try:
            with open(hpath, encoding="utf-8") as fh:
                header = json.load(fh)
        except FileNotFoundError:
            raise BundleError(f"compact forest header {hpath} is missing") from None
        except (OSError, ValueError) as exc:
            raise BundleError(f"compact forest header {hpath} is unreadable: {exc}") from None
        if not isinstance(header, dict) or header.get("format") != FOREST_FORMAT:
            raise BundleError(f"{hpath}: not a {FOREST_FORMAT} header")
        if header.get("version") != FOREST_FORMAT_VERSION:
            raise BundleError(f"{hpath}: unsupported compact forest version "
                              f"{header.get('version')!r} (this hexfault reads version "
                              f"{FOREST_FORMAT_VERSION})")
        files = header.get("arrays")
        if not isinstance(files, dict):
            raise BundleError(f"{hpath}: header has no 'arrays' table")
        arrays: dict[str, np.ndarray] = {}
        for arr_name in ARRAY_NAMES:
            meta = files.get(arr_name)
            if not isinstance(meta, dict) or "file" not in meta:
                raise BundleError(f"{hpath}: header lists no file for array {arr_name!r}")
            path = d / str(meta["file"])
            if Path(str(meta["file"])).name != str(meta["file"]):
                raise BundleError(f"{hpath}: array file name {meta['file']!r} is not a plain name")
            if not path.is_file():
                raise BundleError(f"compact forest file {path} is missing")
            size = path.stat().st_size
            if size != meta.get("bytes"):
                raise BundleError(f"compact forest file {path} has {size} bytes, header says "
                                  f"{meta.get('bytes')} (truncated or replaced)")
            if verify and sha256_file(path) != meta.get("sha256"):
                raise BundleError(f"compact forest file {path} fails its SHA-256 check "
                                  "(corrupted or tampered)")
            try:
                arr = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise BundleError(
                    f"compact forest file {path} is not a valid .npy: {exc}"
                ) from None
            if arr.dtype.str != meta.get("dtype") or list(arr.shape) != meta.get("shape"):
                raise BundleError(f"compact forest file {path}: dtype/shape {arr.dtype.str} "
                                  f"{list(arr.shape)} disagree with header")
            arrays[arr_name] = arr
        forest = cls(arrays, int(header.get("n_features", 0)), backend=backend)
        classes = [int(c) for c in forest.classes]
        if classes != header.get("classes") or forest.n_trees != header.get("n_trees"):
            raise BundleError(f"{hpath}: header classes/tree count disagree with the arrays")
        return forest

    @staticmethod
    def file_names(name: str) -> list[str]:
        """The file names :meth:`save` writes for ``name`` (header last)."""
        return [f"{name}.{a}.npy" for a in ARRAY_NAMES] + [f"{name}.json"]


def _preorder(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Node ids of a scikit-learn tree in pre-order (node, left subtree, right subtree)."""
    order = np.empty(left.shape[0], dtype=np.int64)
    stack = [0]
    k = 0
    while stack:
        i = stack.pop()
        order[k] = i
        k += 1
        if left[i] != -1:
            stack.append(int(right[i]))
            stack.append(int(left[i]))
    if k != left.shape[0]:
        raise ValueError("tree has unreachable nodes")
    return order
