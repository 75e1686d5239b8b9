"""The compact forest's on-disk form: round trip, mmap, and refusal of bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from hexfault.errors import BundleError
from hexfault.inference.forest import ARRAY_NAMES, FOREST_FORMAT_VERSION, CompactForest
from hexfault.provenance import sha256_file


@pytest.fixture(scope="module")
def fitted() -> tuple[RandomForestClassifier, np.ndarray]:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 5))
    y = (X[:, 0] > 0).astype(int) + (X[:, 1] > 0.5) + rng.integers(0, 2, 300)
    # min_samples_leaf > 1 leaves impure leaves, so the CSR leaf table is not empty
    rf = RandomForestClassifier(n_estimators=5, min_samples_leaf=3, random_state=0).fit(X, y)
    return rf, rng.normal(size=(50, 5))


def _saved(tmp_path: Path, rf: RandomForestClassifier) -> Path:
    CompactForest.from_sklearn(rf).save(tmp_path, "f")
    return tmp_path


def test_round_trip_mmap_no_pickle(tmp_path: Path, fitted) -> None:
    rf, Xt = fitted
    d = _saved(tmp_path, rf)
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted([f"f.{a}.npy" for a in ARRAY_NAMES] + ["f.json"])
    for a in ARRAY_NAMES:  # plain arrays: loadable with pickle forbidden
        np.load(d / f"f.{a}.npy", allow_pickle=False)
    cf = CompactForest.load(d, "f", mmap=True)
    # a read-only view of the mapped file (a plain ndarray: numba dispatches faster on it)
    assert isinstance(cf.nodes.base, np.memmap) and not cf.nodes.flags.writeable
    assert np.array_equal(cf.predict_proba(Xt), rf.predict_proba(Xt))
    cf2 = CompactForest.load(d, "f", mmap=False)
    assert not isinstance(cf2.nodes.base, np.memmap) and cf2.nodes.flags.writeable
    assert np.array_equal(cf2.predict_proba(Xt), rf.predict_proba(Xt))


def test_truncated_file_refused(tmp_path: Path, fitted) -> None:
    d = _saved(tmp_path, fitted[0])
    p = d / "f.nodes.npy"
    p.write_bytes(p.read_bytes()[:-7])
    with pytest.raises(BundleError, match=r"f\.nodes\.npy.*truncated"):
        CompactForest.load(d, "f")


def test_flipped_byte_refused(tmp_path: Path, fitted) -> None:
    d = _saved(tmp_path, fitted[0])
    p = d / "f.nodes.npy"
    raw = bytearray(p.read_bytes())
    raw[-3] ^= 0x40
    p.write_bytes(bytes(raw))
    with pytest.raises(BundleError, match=r"f\.nodes\.npy.*SHA-256"):
        CompactForest.load(d, "f")


def test_missing_file_and_header_refused(tmp_path: Path, fitted) -> None:
    d = _saved(tmp_path, fitted[0])
    (d / "f.leaf_prob.npy").unlink()
    with pytest.raises(BundleError, match=r"f\.leaf_prob\.npy is missing"):
        CompactForest.load(d, "f")
    with pytest.raises(BundleError, match=r"g\.json is missing"):
        CompactForest.load(d, "g")
    (d / "f.json").write_text("{not json")
    with pytest.raises(BundleError, match="unreadable"):
        CompactForest.load(d, "f")


def test_unknown_version_and_format_refused(tmp_path: Path, fitted) -> None:
    d = _saved(tmp_path, fitted[0])
    h = json.loads((d / "f.json").read_text())
    h["version"] = FOREST_FORMAT_VERSION + 1
    (d / "f.json").write_text(json.dumps(h))
    with pytest.raises(BundleError, match="unsupported compact forest version"):
        CompactForest.load(d, "f")
    h["version"] = FOREST_FORMAT_VERSION
    h["format"] = "something-else"
    (d / "f.json").write_text(json.dumps(h))
    with pytest.raises(BundleError, match="not a hexfault-compact-forest"):
        CompactForest.load(d, "f")


def _rewrite(d: Path, name: str, arr: np.ndarray) -> None:
    """Replace one array and fix its hash, as an attacker (or a bug) with write access could."""
    p = d / f"f.{name}.npy"
    np.save(p, arr, allow_pickle=False)
    h = json.loads((d / "f.json").read_text())
    h["arrays"][name].update(bytes=p.stat().st_size, sha256=sha256_file(p),
                             dtype=arr.dtype.str, shape=list(arr.shape))
    (d / "f.json").write_text(json.dumps(h))


def _field(name: str, func):
    """Mutation of one field of the node records."""

    def mutate(nodes: np.ndarray) -> np.ndarray:
        nodes = nodes.copy()
        nodes[name] = func(nodes[name], nodes["kind"])
        return nodes

    return mutate


@pytest.mark.parametrize(
    "name,mutate,message",
    [
        ("nodes", _field("right", lambda a, k: np.where(k == 0, a + 10**6, a)), "out of range"),
        ("nodes", _field("right", lambda a, k: np.zeros_like(a)), "out of range"),  # a cycle
        ("nodes", _field("feature", lambda a, k: np.where(k == 0, 99, a)), "feature index"),
        ("nodes", _field("kind", lambda a, k: np.where(k == 1, 7, a)), "node kind"),
        ("nodes", _field("kind", lambda a, k: np.zeros_like(a)), "out of range"),  # no leaves
        ("leaf_class", lambda a: a + 50, "class index"),
        ("roots", lambda a: a[::-1].copy(), "roots"),
        ("leaf_prob", lambda a: a.astype(np.float32), "expected 1-D"),
    ],
)
def test_structurally_invalid_arrays_refused_even_with_valid_hash(
    tmp_path: Path, fitted, name: str, mutate, message: str
) -> None:
    d = _saved(tmp_path, fitted[0])
    arr = np.load(d / f"f.{name}.npy")
    assert arr.shape[0] > 0
    _rewrite(d, name, mutate(arr))
    with pytest.raises(BundleError, match=message):
        CompactForest.load(d, "f")
