"""The offline method of the paper: data sets in its CSV format, TSRF and the five baselines,
split protocols and metrics, the benchmark report and its figures, and synthetic data.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "baselines": ("MODEL_NAMES", "PhysicsAppender", "make_model", "predict_gated"),
    "dataset": (
        "HEADER", "Dataset", "load_csv", "write_csv", "warn_unused_columns", "feature_matrix",
        "reorder", "ChainReport",
    ),
    "evaluation": ("PROTOCOLS", "metrics", "split", "run_benchmark"),
    "report": ("write_report", "text_table"),
    "synthetic": ("generate",),
    "tsrf": ("TwoStageRandomForest", "kde_threshold"),
})
