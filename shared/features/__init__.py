"""The features a model sees: the paper's nine, PFRF's five physics features, the
``extended`` set (compiled kernel in the private :mod:`._extended_kernel`) and the streaming
featurizer that computes every one of them, live and offline, from telemetry samples.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

_HOMES: dict[str, str] = {
    "PAPER_COLUMNS": "paper",
    "PHYSICS_COLUMNS": "paper",
    "FEATURE_SETS": "paper",
    "FEATURE_SCHEMA_VERSION": "paper",
    "PHYSICS_EPS": "paper",
    "paper_rows": "paper",
    "physics_features": "paper",
    "paper_plus_physics": "paper",
    "OnlinePaperFeaturizer": "paper",
    "feature_columns": "paper",
    "BLOCK_FIELDS": "extended",
    "SIGNALS": "extended",
    "EXTENDED_COLUMNS": "extended",
    "DEFAULT_WINDOW_CYCLES": "extended",
    "extended_features": "extended",
    "window_start": "extended",
    "DEFAULT_WINDOW_S": "streaming",
    "columns_of": "streaming",
    "FeatureVector": "streaming",
    "StreamingFeaturizer": "streaming",
    "offline_rows": "streaming",
}

__all__ = [
    "BLOCK_FIELDS",
    "DEFAULT_WINDOW_CYCLES",
    "DEFAULT_WINDOW_S",
    "EXTENDED_COLUMNS",
    "FEATURE_SCHEMA_VERSION",
    "FEATURE_SETS",
    "FeatureVector",
    "OnlinePaperFeaturizer",
    "PAPER_COLUMNS",
    "PHYSICS_COLUMNS",
    "PHYSICS_EPS",
    "SIGNALS",
    "StreamingFeaturizer",
    "columns_of",
    "extended",
    "extended_features",
    "feature_columns",
    "offline_rows",
    "paper",
    "paper_plus_physics",
    "paper_rows",
    "physics_features",
    "streaming",
    "window_start",
]

_MODULES: tuple[str, ...] = ("extended", "paper", "streaming",)

__getattr__, __dir__ = lazy(__name__, {**_HOMES, **{m: m for m in _MODULES}})
