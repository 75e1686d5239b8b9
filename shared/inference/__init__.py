"""Real-time inference without scikit-learn: the compact, memory-mapped forest (its numba
kernel is the private :mod:`._kernel`), the model bundle of both stages, and the inference
benchmark.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "bench": (),
    "bundle": (
        "save_bundle", "read_manifest", "load_bundle", "load_stage1", "load_stage2",
        "Stage1Decision", "Stage1Model", "Stage2Model", "ModelBundle",
    ),
    "forest": ("CompactForest", "NUMBA_AVAILABLE"),
})
