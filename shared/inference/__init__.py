"""Real-time inference without scikit-learn: the compact, memory-mapped forest (its numba
kernel is the private :mod:`._kernel`), the model bundle of both stages, and the inference
benchmark.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

_HOMES: dict[str, str] = {
    "CompactForest": "forest",
    "NUMBA_AVAILABLE": "forest",
    "save_bundle": "bundle",
    "read_manifest": "bundle",
    "load_bundle": "bundle",
    "load_stage1": "bundle",
    "load_stage2": "bundle",
    "Stage1Decision": "bundle",
    "Stage1Model": "bundle",
    "Stage2Model": "bundle",
    "ModelBundle": "bundle",
}

__all__ = [
    "bench",
    "CompactForest",
    "ModelBundle",
    "NUMBA_AVAILABLE",
    "Stage1Decision",
    "Stage1Model",
    "Stage2Model",
    "bundle",
    "forest",
    "load_bundle",
    "load_stage1",
    "load_stage2",
    "read_manifest",
    "save_bundle",
]

_MODULES: tuple[str, ...] = ("bench", "bundle", "forest",)

__getattr__, __dir__ = lazy(__name__, {**_HOMES, **{m: m for m in _MODULES}})
