"""The features a model sees: the paper's nine, PFRF's five physics features, the
``extended`` set (compiled kernel in the private :mod:`._extended_kernel`) and the streaming
featurizer that computes every one of them, live and offline, from telemetry samples.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "extended": (
        "BLOCK_FIELDS", "SIGNALS", "EXTENDED_COLUMNS", "DEFAULT_WINDOW_CYCLES",
        "extended_features", "window_start",
    ),
    "paper": (
        "PAPER_COLUMNS", "PHYSICS_COLUMNS", "FEATURE_SETS", "FEATURE_SCHEMA_VERSION",
        "PHYSICS_EPS", "paper_rows", "physics_features", "paper_plus_physics",
        "OnlinePaperFeaturizer", "feature_columns",
    ),
    "streaming": (
        "DEFAULT_WINDOW_S", "columns_of", "FeatureVector", "StreamingFeaturizer", "offline_rows",
    ),
})
