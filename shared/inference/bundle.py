"""The model bundle: a fitted TSRF pipeline on disk, without pickle, loadable by halves.

Layout of a bundle folder::

    manifest.json        schema, version, model_id, classes, theta, beta, feature schema,
                         scaler min_/scale_, sample interval (s; null = unknown),
                         training-data SHA-256, library versions, metrics, creation
                         time, SHA-256 of every file
    stage1/forest.*      compact stage-1 forest (input: scaled features xs)
    stage2/forest.*      compact stage-2 forest (input: [xs, P1])

A robot needs only ``manifest.json`` + ``stage1/`` (:func:`load_stage1`); the stage-2 host
only ``manifest.json`` + ``stage2/`` (:func:`load_stage2`). Every load checks the schema name,
the version, the ``model_id`` (a hash of the manifest's content, so editing ``theta`` or a file
hash in the manifest is detected) and the SHA-256 of every file it reads; any failure raises
:class:`~hexfault.errors.BundleError` naming the file.

Nothing here unpickles or imports code named by the bundle: the forests are plain ``.npy``
arrays (``allow_pickle=False``) and everything else is JSON.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.errors import BundleError
from hexfault.inference.forest import NUMBA_AVAILABLE, CompactForest, as_kernel_row
from hexfault.inference.projection import augment
from hexfault.provenance import sha256_file

BUNDLE_SCHEMA = "hexfault-bundle"
"""The ``schema`` string of every bundle manifest."""

BUNDLE_VERSION = 3
"""Newest manifest/layout version this code writes.

Version 2 lets ``sample_interval_s`` be ``null``: the model was trained on rows whose sample
interval is unknown (a CSV in the paper's format without a ``t`` column). Nothing else
changed, so version 1 bundles (always a positive interval) are still read.

Version 3 adds ``projection``: the forests' input is ``[xs, z]`` with ``z = offset + xs @
coef`` (:mod:`hexfault.inference.projection`, TSRF's ``lda_components``). A bundle without a
projection is still written as version 2, so older hexfault releases keep reading it; one
with a projection is version 3, which they refuse by its version instead of failing on a
forest width."""

PLAIN_VERSION = 2
"""The version written for a bundle without a projection."""

READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3)
"""Manifest versions this code reads; any other version is refused."""

MANIFEST_NAME = "manifest.json"
STAGE1_DIR = "stage1"
STAGE2_DIR = "stage2"
FOREST_NAME = "forest"
"""File stem of the compact forest inside each stage folder."""

STAGE_ONE = 1
STAGE_TWO = 2
"""Values of the ``stage`` output: which stage gave the answer."""

# Manifest keys that do not define the model and so stay out of the content hash.
_UNHASHED_KEYS = ("model_id", "created_utc")

try:
    from hexfault.inference import _kernel as _nb
except Exception:  # noqa: BLE001 - same fallback rule as hexfault.inference.forest
    _nb = None  # type: ignore[assignment]


# ---------------------------------------------------------------------------- helpers
def _jsonable(obj: Any) -> Any:
    """Plain JSON types; numpy scalars/arrays converted, NaN/inf become ``None``."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def _content_id(manifest: dict[str, Any]) -> str:
    body = {k: v for k, v in manifest.items() if k not in _UNHASHED_KEYS}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:16]


def _library_versions() -> dict[str, str]:
    import sklearn

    from hexfault import __version__

    versions = {
        "hexfault": __version__,
        "scikit-learn": sklearn.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    if NUMBA_AVAILABLE:
        import numba

        versions["numba"] = numba.__version__
    return versions


def _feature_schema_version() -> int:
    from hexfault.features.paper import FEATURE_SCHEMA_VERSION

    return FEATURE_SCHEMA_VERSION


def _check_feature_schema(path: Path, manifest: dict[str, Any]) -> None:
    """Refuse a bundle whose features were defined differently from this hexfault's."""
    want = _feature_schema_version()
    got = manifest.get("feature_schema_version")
    if got != want:
        raise BundleError(f"{path / MANIFEST_NAME}: feature schema version {got!r}, this "
                          f"hexfault computes version {want}: retrain the model")


def _split_pipeline(pipeline: Any) -> tuple[Any, Any]:
    """``(MinMaxScaler, TwoStageRandomForest)`` of a fitted ``Pipeline``."""
    from sklearn.preprocessing import MinMaxScaler

    steps = getattr(pipeline, "steps", None)
    if not steps or len(steps) != 2:
        raise BundleError("expected a fitted Pipeline([('scale', MinMaxScaler), ('clf', TSRF)])")
    scaler, clf = steps[0][1], steps[1][1]
    if not isinstance(scaler, MinMaxScaler) or not hasattr(scaler, "scale_"):
        raise BundleError(f"first pipeline step must be a fitted MinMaxScaler, got "
                          f"{type(scaler).__name__}")
    for attr in ("classes_", "stage1_", "stage2_", "theta_"):
        if not hasattr(clf, attr):
            raise BundleError(f"classifier step {type(clf).__name__} has no {attr!r}: not a "
                              "fitted TwoStageRandomForest")
    return scaler, clf


# ---------------------------------------------------------------------------- saving
def save_bundle(
    path: str | os.PathLike[str],
    pipeline: Any,
    *,
    feature_set: str,
    feature_columns: list[str],
    sample_interval_s: float | None,
    train_data_sha256: str,
    metrics: dict,
    extra: dict | None = None,
    feature_schema_version: int | None = None,
) -> Path:
    """Write a fitted TSRF ``pipeline`` as a bundle folder at ``path``; return the path.

    ``sample_interval_s`` is the feature sample interval in seconds (the slopes are per-sample
    differences, so a model is tied to it), or ``None`` when it is unknown (recorded as
    ``null``; the live featurizer then needs it given explicitly). The folder is written next
    to ``path`` and renamed into place, so a reader never sees half a bundle; an existing
    bundle at ``path`` is replaced, any other existing non-empty folder is refused.
    """
    scaler, clf = _split_pipeline(pipeline)
    classes = np.asarray(clf.classes_)
    s1, s2 = clf.stage1_, clf.stage2_
    d = int(scaler.n_features_in_)
    if len(feature_columns) != d:
        raise BundleError(f"{len(feature_columns)} feature columns for a model of {d} features")
    coef = getattr(clf, "projection_coef_", None)
    offset = getattr(clf, "projection_offset_", None)
    k = 0 if coef is None else int(coef.shape[1])
    if k:
        _check_projection(coef, offset, k, d, "projection of the model to save")
    if int(s1.n_features_in_) != d + k or int(s2.n_features_in_) != d + k + classes.shape[0]:
        raise BundleError("stage forests' input widths do not match [x, z] and [x, z, P1]")
    theta = float(clf.theta_)
    if not math.isfinite(theta):
        raise BundleError(f"theta_ must be finite, got {theta}")
    if sample_interval_s is not None and not _positive_seconds(sample_interval_s):
        raise BundleError(f"sample_interval_s must be a positive number of seconds or None "
                          f"(unknown), got {sample_interval_s!r}")
    beta = getattr(clf, "beta", None)
    try:
        # Columns of P1 and P2 follow classes_ (a class a stage never saw gets 0).
        f1 = CompactForest.from_sklearn(s1).with_classes(classes)
        f2 = CompactForest.from_sklearn(s2).with_classes(classes)
    except ValueError as exc:
        raise BundleError(f"cannot convert the stage forests: {exc}") from None

    target = Path(path)
    _check_target(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        files: dict[str, str] = {}
        for sub, forest in ((STAGE1_DIR, f1), (STAGE2_DIR, f2)):
            for p in forest.save(tmp / sub, FOREST_NAME):
                files[f"{sub}/{p.name}"] = sha256_file(p)
        lo, hi = scaler.feature_range
        manifest: dict[str, Any] = {
            "schema": BUNDLE_SCHEMA,
            "version": BUNDLE_VERSION if k else PLAIN_VERSION,
            "classes": [int(c) for c in classes],
            "theta": theta,
            "beta": None if beta is None else float(beta),
            "feature_set": str(feature_set),
            "feature_columns": [str(c) for c in feature_columns],
            "feature_schema_version": int(
                _feature_schema_version() if feature_schema_version is None
                else feature_schema_version
            ),
            "n_features": d,
            "scaler": {
                "type": "MinMaxScaler",
                "feature_range": [float(lo), float(hi)],
                "clip": bool(scaler.clip),
                "min": [float(v) for v in scaler.min_],
                "scale": [float(v) for v in scaler.scale_],
            },
            "sample_interval_s": (
                None if sample_interval_s is None else float(sample_interval_s)
            ),
            "train_data_sha256": str(train_data_sha256),
            "library_versions": _library_versions(),
            "metrics": _jsonable(metrics or {}),
            "extra": _jsonable(extra or {}),
            "stage1": {"dir": STAGE1_DIR, "name": FOREST_NAME, "n_trees": f1.n_trees,
                       "n_features": d + k,
                       "input": "[xs, z] (scaled features, projection)" if k
                       else "xs (scaled features)",
                       "bytes": f1.nbytes},
            "stage2": {"dir": STAGE2_DIR, "name": FOREST_NAME, "n_trees": f2.n_trees,
                       "n_features": d + k + int(classes.shape[0]),
                       "input": "[xs, z, P1]" if k else "[xs, P1]",
                       "bytes": f2.nbytes},
            "files": files,
        }
        if k:
            # Decimal repr of float64 round-trips exactly through JSON.
            manifest["projection"] = {
                "type": "lda", "components": k,
                "coef": [[float(v) for v in row] for row in coef],
                "offset": [float(v) for v in offset],
            }
        manifest["model_id"] = _content_id(manifest)
        manifest["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        with open(tmp / MANIFEST_NAME, "w", encoding="utf-8") as fh:
            json.dump(manifest, fh, indent=1, sort_keys=True, allow_nan=False)
            fh.write("\n")
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


def _check_target(target: Path) -> bool:
    """Refuse a ``save_bundle`` target that is a file or a non-empty folder that is not a
    bundle (:class:`BundleError`); True when it is an existing bundle (to be replaced)."""
    if not (target.exists() or target.is_symlink()):
        return False
    if not target.is_dir():
        raise BundleError(f"{target} exists and is not a bundle folder (it is a file)")
    if (target / MANIFEST_NAME).is_file():
        return True
    if any(target.iterdir()):
        raise BundleError(f"{target} is a non-empty folder without {MANIFEST_NAME}: "
                          "refusing to overwrite it")
    return False


def check_bundle_target(path: str | os.PathLike[str]) -> bool:
    """Check, before training, that :func:`save_bundle` will be able to write ``path``.

    Applies ``save_bundle``'s own refusals (a file; a non-empty folder that is no bundle),
    then makes the parent folder if missing and creates and removes a probe folder in it
    (``save_bundle`` writes next to ``path`` and renames), so a parent that cannot be made or
    written fails now, not after minutes of fitting. Returns True when ``path`` holds a bundle
    that saving will replace. Raises :class:`BundleError`.
    """
    target = Path(path)
    replaces = _check_target(target)
    for anc in target.parents:
        if anc.exists() or anc.is_symlink():
            if not anc.is_dir():
                raise BundleError(f"cannot write a bundle at {target}: {anc} is not a folder")
            break
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=f".{target.name}.probe-", dir=target.parent)
        os.rmdir(probe)
    except OSError as exc:
        raise BundleError(
            f"cannot write a bundle at {target}: {exc.strerror or exc}"
            f"{f' ({exc.filename})' if exc.filename else ''}"
        ) from exc
    return replaces


# ---------------------------------------------------------------------------- loading
def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked manifest of the bundle at ``path`` (schema, version, content id)."""
    folder = Path(path)
    mpath = folder / MANIFEST_NAME
    # Say what is wrong with the folder itself before blaming a manifest inside it (a data
    # CSV given as --model used to read "sim.csv/manifest.json is unreadable: Not a directory").
    if not folder.exists():
        raise BundleError(f"no such model bundle folder: {folder}")
    if not folder.is_dir():
        raise BundleError(f"{folder} is a file, not a model bundle folder (made by hexfault "
                          "train)")
    try:
        with open(mpath, encoding="utf-8") as fh:
            manifest = json.load(fh)
    except FileNotFoundError:
        raise BundleError(f"bundle manifest {mpath} is missing") from None
    except (OSError, ValueError) as exc:
        raise BundleError(f"bundle manifest {mpath} is unreadable: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != BUNDLE_SCHEMA:
        raise BundleError(f"{mpath}: not a {BUNDLE_SCHEMA} manifest")
    version = manifest.get("version")
    if version not in READABLE_VERSIONS:
        raise BundleError(f"{mpath}: unsupported bundle version {version!r} (this hexfault "
                          f"reads versions {', '.join(map(str, READABLE_VERSIONS))})")
    required = ("classes", "theta", "feature_set", "feature_columns", "scaler",
                "sample_interval_s", "files", "stage1", "stage2", "model_id", "n_features")
    missing = [k for k in required if k not in manifest]
    if missing:
        raise BundleError(f"{mpath}: manifest lacks {', '.join(missing)}")
    try:
        content_id = _content_id(manifest)
    except (TypeError, ValueError) as exc:
        raise BundleError(f"{mpath}: manifest content is not plain JSON: {exc}") from None
    if content_id != manifest["model_id"]:
        raise BundleError(f"{mpath}: content hash {content_id} does not match model_id "
                          f"{manifest['model_id']!r} (manifest edited or corrupted)")
    interval = manifest["sample_interval_s"]
    # Only version 2 may say "unknown" (null); version 1 always recorded a number.
    if not (_positive_seconds(interval) or (interval is None and version >= 2)):
        raise BundleError(f"{mpath}: sample_interval_s must be a positive number of seconds"
                          f"{' or null' if version >= 2 else ''}, got {interval!r}")
    _check_feature_schema(Path(path), manifest)
    return manifest


def _positive_seconds(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value > 0)


def _load_forest(path: Path, manifest: dict[str, Any], stage: str) -> CompactForest:
    info = manifest[stage]
    sub = str(info.get("dir", stage))
    name = str(info.get("name", FOREST_NAME))
    files = manifest["files"]
    prefix = f"{sub}/"
    if not isinstance(files, dict) or any(
        not isinstance(k, str) or ".." in Path(k).parts or Path(k).is_absolute() for k in files
    ):
        raise BundleError(f"{path / MANIFEST_NAME}: 'files' must map relative paths inside "
                          "the bundle to hashes")
    listed = {k: v for k, v in files.items() if k.startswith(prefix)}
    if not listed:
        raise BundleError(f"{path / MANIFEST_NAME}: lists no files for {stage}")
    for fname in CompactForest.file_names(name):
        if f"{prefix}{fname}" not in listed:
            raise BundleError(f"{path / MANIFEST_NAME}: does not list {prefix}{fname}")
    for rel, sha in sorted(listed.items()):
        fpath = path / rel
        if not fpath.is_file():
            raise BundleError(f"bundle file {fpath} is missing")
        if sha256_file(fpath) != sha:
            raise BundleError(f"bundle file {fpath} fails its SHA-256 check (corrupted or "
                              "tampered)")
    # Files were just verified against the (content-hashed) manifest; skip the second hash.
    forest = CompactForest.load(path / sub, name, mmap=True, verify=False)
    if forest.n_features != int(info.get("n_features", -1)):
        raise BundleError(f"{path / sub}: forest expects {forest.n_features} features, manifest "
                          f"says {info.get('n_features')}")
    if [int(c) for c in forest.classes] != [int(c) for c in manifest["classes"]]:
        raise BundleError(f"{path / sub}: forest classes differ from the manifest's")
    return forest


class _BundleMeta:
    """Metadata attributes shared by the bundle and its two halves."""

    def __init__(self, path: Path, manifest: dict[str, Any]) -> None:
        self.path = path
        self.manifest = manifest
        self.model_id: str = str(manifest["model_id"])
        self.feature_set: str = str(manifest["feature_set"])
        self.feature_columns: list[str] = [str(c) for c in manifest["feature_columns"]]
        self.classes = np.asarray(manifest["classes"], dtype=np.int64)
        self.theta = float(manifest["theta"])
        beta = manifest.get("beta")
        self.beta: float | None = None if beta is None else float(beta)
        interval = manifest["sample_interval_s"]
        # None: trained on rows of unknown interval (paper-format CSV without t).
        self.sample_interval_s: float | None = None if interval is None else float(interval)
        self.n_features = int(manifest["n_features"])
        self.n_classes = int(self.classes.shape[0])
        if len(self.feature_columns) != self.n_features:
            raise BundleError(f"{path / MANIFEST_NAME}: feature_columns length differs from "
                              "n_features")
        self.projection_coef, self.projection_offset = _projection(path, manifest,
                                                                   self.n_features)
        self.n_projected = 0 if self.projection_coef is None else \
            int(self.projection_coef.shape[1])
        # The compiled kernels' projection arguments; no projection = zero projected
        # columns, so one compiled kernel serves both kinds of bundle.
        self._projection_args = (
            (self.projection_coef, self.projection_offset) if self.n_projected
            else (np.zeros((self.n_features, 0)), np.zeros(0)))

    def forest_input(self, xs: np.ndarray) -> np.ndarray:
        """The forests' input from scaled features: ``[xs, z]`` with a projection, else ``xs``
        (stage 2 appends ``P1`` to it). Raises ``ValueError`` if ``z`` is not finite (finite
        but huge scaled features can overflow it, and a forest would route NaN as missing)."""
        if not self.n_projected:
            return np.asarray(xs, dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):
            xa = augment(xs, self.projection_coef, self.projection_offset)
        _check_finite(xa[..., self.n_features:], "projected features")
        return xa


def _projection(path: Path, manifest: dict[str, Any],
                d: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(coef (d, k), offset (k,))`` of the manifest's ``projection``, or ``(None, None)``."""
    entry = manifest.get("projection")
    if entry is None:
        return None, None
    where = f"{path / MANIFEST_NAME}: projection"
    if manifest.get("version", 0) < 3:
        raise BundleError(f"{where} in a version {manifest.get('version')} bundle (needs 3)")
    try:
        if entry["type"] != "lda":
            raise BundleError(f"{where}: unknown type {entry['type']!r} (this hexfault knows "
                              "'lda')")
        k = entry["components"]
        if not isinstance(k, int) or isinstance(k, bool):
            raise BundleError(f"{where}: components must be an integer, got {k!r}")
        coef = _number_array(entry["coef"])
        offset = _number_array(entry["offset"])
    except (KeyError, TypeError, ValueError) as exc:
        raise BundleError(f"{where}: bad entry: {exc}") from None
    _check_projection(coef, offset, k, d, where)
    return coef, offset


def _check_projection(coef: np.ndarray, offset: Any, k: int, d: int, where: str) -> None:
    """The one rule for a projection, on save and on load: a finite ``(d, k)`` matrix and a
    finite ``(k,)`` offset, ``k >= 1``; ``BundleError`` naming ``where`` otherwise."""
    if k < 1 or coef.shape != (d, k) or np.shape(offset) != (k,):
        raise BundleError(f"{where}: expected {d} x components coefficients and components "
                          f"offsets, got {coef.shape} and {np.shape(offset)} for {k} components")
    if not (np.all(np.isfinite(coef)) and np.all(np.isfinite(offset))):
        raise BundleError(f"{where}: non-finite values")


def _number_array(value: Any) -> np.ndarray:
    """A float64 array of JSON numbers; strings or booleans (which numpy would convert) are
    refused with ``TypeError``."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"expected numbers, got array of dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float64)


@dataclass(slots=True)
class Stage1Decision:
    """Stage-1 result for one sample.

    ``label`` is the stage-1 class, ``confidence`` its probability ``max P1``; ``escalate`` is
    ``confidence <= theta`` (stage 2 must answer); ``xs`` the scaled features and ``p1`` the
    stage-1 probabilities (columns = classes), which stage 2 needs.
    """

    label: int
    confidence: float
    escalate: bool
    xs: np.ndarray
    p1: np.ndarray


class Stage1Model(_BundleMeta):
    """Scaler + stage-1 forest + theta: everything the robot-side stage-1 service needs."""

    def __init__(self, path: Path, manifest: dict[str, Any], forest: CompactForest) -> None:
        super().__init__(path, manifest)
        sc = manifest["scaler"]
        try:
            self.scale_ = np.ascontiguousarray(sc["scale"], dtype=np.float64)
            self.min_ = np.ascontiguousarray(sc["min"], dtype=np.float64)
            lo, hi = (float(v) for v in sc["feature_range"])
            self.clip = bool(sc.get("clip", False))
        except (KeyError, TypeError, ValueError) as exc:
            raise BundleError(f"{path / MANIFEST_NAME}: bad scaler entry: {exc}") from None
        if self.scale_.shape != (self.n_features,) or self.min_.shape != (self.n_features,):
            raise BundleError(f"{path / MANIFEST_NAME}: scaler has the wrong number of features")
        if not (np.all(np.isfinite(self.scale_)) and np.all(np.isfinite(self.min_))):
            raise BundleError(f"{path / MANIFEST_NAME}: scaler has non-finite values")
        self.feature_range = (lo, hi)
        if forest.n_features != self.n_features + self.n_projected:
            raise BundleError("stage-1 forest width differs from n_features + projection "
                              "components")
        self.forest = forest
        self._fast = forest.backend == "numba" and _nb is not None
        # Prepared once so the hot path does no attribute chasing or conversions.
        self._row_shape = (self.n_features,)
        self._labels = [int(c) for c in self.classes]
        self._scale_args = (self.scale_, self.min_, lo, hi, self.clip)
        self._kernel_args = forest._kernel_args
        # Compile or load the kernels now (numba's cache), not on the first sample: either
        # takes far longer than one decision
        # (measured: benchmarks/results/measurements.md#inference-bundle).
        self.decide_one(np.zeros(self.n_features))

    def scale(self, x_raw: np.ndarray) -> np.ndarray:
        """``MinMaxScaler.transform``: ``x * scale_ + min_`` (then clipped if the scaler was)."""
        x = np.array(x_raw, dtype=np.float64)  # a copy, like MinMaxScaler(copy=True)
        if x.ndim not in (1, 2) or x.shape[-1] != self.n_features:
            raise ValueError(f"expected raw features with last dimension {self.n_features}, "
                             f"got shape {x.shape}")
        x *= self.scale_
        x += self.min_
        if self.clip:
            np.clip(x, self.feature_range[0], self.feature_range[1], out=x)
        return x

    def proba(self, xs: np.ndarray) -> np.ndarray:
        """Stage-1 probabilities ``P1`` of scaled features (1-D row or 2-D batch)."""
        xs = np.asarray(xs, dtype=np.float64)
        _check_finite(xs, "xs")
        xa = self.forest_input(xs)
        if xa.ndim == 1:
            return self.forest.predict_proba_one(xa)
        return self.forest.predict_proba(xa)

    def decide_one(self, x_raw: np.ndarray) -> Stage1Decision:
        """The stage-1 hot path for one raw feature row of shape ``(n_features,)``.

        Raises ``ValueError`` on a wrong shape or a non-finite raw or scaled value.
        """
        x = np.asarray(x_raw)
        if x.shape != self._row_shape:
            raise ValueError(f"expected one raw feature row of shape ({self.n_features},), got "
                             f"{x.shape}")
        x = as_kernel_row(x)
        p1 = np.empty(self.n_classes, dtype=np.float64)
        if self._fast:
            xa = np.empty(self.n_features + self.n_projected, dtype=np.float64)
            best = _nb.scaled_proba_one(x, *self._scale_args, *self._projection_args, xa,
                                        *self._kernel_args, p1)
            if best < 0:
                raise ValueError("non-finite value in the raw, scaled or projected features")
            xs = xa[: self.n_features]
        else:
            _check_finite(x, "x_raw")
            xs = self.scale(x)
            _check_finite(xs, "scaled features")
            p1 = self.proba(xs)
            best = int(np.argmax(p1))
        conf = p1.item(best)
        return Stage1Decision(self._labels[best], conf, conf <= self.theta, xs, p1)


class Stage2Model(_BundleMeta):
    """The stage-2 forest on ``[xs, P1]``: what the stage-2 service needs."""

    def __init__(self, path: Path, manifest: dict[str, Any], forest: CompactForest) -> None:
        super().__init__(path, manifest)
        if forest.n_features != self.n_features + self.n_projected + self.n_classes:
            raise BundleError("stage-2 forest width differs from n_features + projection "
                              "components + n_classes")
        self.forest = forest
        self._fast = forest.backend == "numba" and _nb is not None
        self.decide_one(np.zeros(self.n_features), np.full(self.n_classes, 1.0 / self.n_classes))

    def proba(self, xs: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Stage-2 probabilities ``P2`` of ``[xs, p1]`` (1-D row pair or 2-D batches)."""
        xs = np.asarray(xs, dtype=np.float64)
        p1 = np.asarray(p1, dtype=np.float64)
        if xs.ndim != p1.ndim or xs.ndim not in (1, 2):
            raise ValueError(f"xs and p1 must both be 1-D or both 2-D, got shapes {xs.shape} "
                             f"and {p1.shape}")
        if xs.shape[-1] != self.n_features or p1.shape[-1] != self.n_classes or (
            xs.ndim == 2 and xs.shape[0] != p1.shape[0]
        ):
            raise ValueError(f"expected xs (.., {self.n_features}) and p1 (.., "
                             f"{self.n_classes}), got {xs.shape} and {p1.shape}")
        _check_finite(xs, "xs")
        _check_finite(p1, "p1")
        xe = np.concatenate([self.forest_input(xs), p1], axis=-1)
        if xe.ndim == 1:
            return self.forest.predict_proba_one(xe)
        return self.forest.predict_proba(xe)

    def decide_one(self, xs: np.ndarray, p1: np.ndarray) -> tuple[int, float]:
        """``(label, confidence)`` of stage 2 for one sample (``xs`` scaled, ``p1`` = P1)."""
        xs = np.asarray(xs)
        p1 = np.asarray(p1)
        if xs.shape != (self.n_features,) or p1.shape != (self.n_classes,):
            raise ValueError(f"expected xs of shape ({self.n_features},) and p1 of shape "
                             f"({self.n_classes},), got {xs.shape} and {p1.shape}")
        if self._fast:
            xs = as_kernel_row(xs)
            p1 = as_kernel_row(p1)
            xe = np.empty(self.n_features + self.n_projected + self.n_classes,
                          dtype=np.float64)
            p2 = np.empty(self.n_classes, dtype=np.float64)
            best = _nb.stacked_proba_one(xs, *self._projection_args, p1,
                                         *self.forest._kernel_args, xe, p2)
            if best < 0:
                raise ValueError("non-finite value in xs, p1 or the projected features")
        else:
            p2 = self.proba(xs, p1)
            best = int(np.argmax(p2))
        return int(self.classes[best]), float(p2[best])


class ModelBundle(_BundleMeta):
    """Both halves of a bundle; :meth:`predict` is the gated TSRF prediction."""

    def __init__(self, path: Path, manifest: dict[str, Any], stage1: Stage1Model,
                 stage2: Stage2Model) -> None:
        super().__init__(path, manifest)
        self.stage1 = stage1
        self.stage2 = stage2

    def predict(self, x_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pred, confidence, stage)`` for a 2-D batch of raw features.

        Same as the pipeline's ``predict_gated(scaler.transform(x_raw))``: rows with
        ``max P1 > theta`` take stage 1's answer (stage 1), the rest stage 2's (stage 2).
        """
        x = np.asarray(x_raw, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_features:
            raise ValueError(f"expected raw features of shape (n, {self.n_features}), got "
                             f"{x.shape}")
        _check_finite(x, "x_raw")
        xs = self.stage1.scale(x)
        _check_finite(xs, "scaled features")
        p1 = self.stage1.proba(xs)
        best1 = np.argmax(p1, axis=1)
        conf = p1[np.arange(x.shape[0]), best1]
        pred = self.classes[best1]
        stage = np.full(x.shape[0], STAGE_ONE, dtype=np.int64)
        esc = ~(conf > self.theta)
        if esc.any():
            p2 = self.stage2.proba(xs[esc], p1[esc])
            best2 = np.argmax(p2, axis=1)
            pred = pred.copy()
            pred[esc] = self.classes[best2]
            conf = conf.copy()
            conf[esc] = p2[np.arange(p2.shape[0]), best2]
            stage[esc] = STAGE_TWO
        return pred, conf, stage

    def predict_proba_stages(self, x_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(P1, P2)`` for a 2-D batch of raw features (P2 computed for every row)."""
        xs = self.stage1.scale(np.asarray(x_raw, dtype=np.float64))
        p1 = self.stage1.proba(xs)
        return p1, self.stage2.proba(xs, p1)


def _check_finite(a: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains non-finite values (NaN or inf)")


def load_stage1(path: str | os.PathLike[str]) -> Stage1Model:
    """Load the stage-1 half; works on a folder holding only ``manifest.json`` + ``stage1/``."""
    p = Path(path)
    manifest = read_manifest(p)
    return Stage1Model(p, manifest, _load_forest(p, manifest, "stage1"))


def load_stage2(path: str | os.PathLike[str]) -> Stage2Model:
    """Load the stage-2 half; works on a folder holding only ``manifest.json`` + ``stage2/``."""
    p = Path(path)
    manifest = read_manifest(p)
    return Stage2Model(p, manifest, _load_forest(p, manifest, "stage2"))


def load_bundle(path: str | os.PathLike[str]) -> ModelBundle:
    """Load a whole bundle (both halves), checking schema, version and every file's hash."""
    p = Path(path)
    manifest = read_manifest(p)
    s1 = Stage1Model(p, manifest, _load_forest(p, manifest, "stage1"))
    s2 = Stage2Model(p, manifest, _load_forest(p, manifest, "stage2"))
    return ModelBundle(p, manifest, s1, s2)
