"""The offline method of the paper: data sets in its CSV format, TSRF and the five baselines,
split protocols and metrics, the benchmark report and its figures, and synthetic data.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

_HOMES: dict[str, str] = {
    "HEADER": "dataset",
    "Dataset": "dataset",
    "load_csv": "dataset",
    "write_csv": "dataset",
    "warn_unused_columns": "dataset",
    "feature_matrix": "dataset",
    "TwoStageRandomForest": "tsrf",
    "kde_threshold": "tsrf",
    "MODEL_NAMES": "baselines",
    "PhysicsAppender": "baselines",
    "make_model": "baselines",
    "predict_gated": "baselines",
    "PROTOCOLS": "evaluation",
    "metrics": "evaluation",
    "split": "evaluation",
    "run_benchmark": "evaluation",
    "write_report": "report",
    "text_table": "report",
    "generate": "synthetic",
}

__all__ = [
    "Dataset",
    "HEADER",
    "MODEL_NAMES",
    "PROTOCOLS",
    "PhysicsAppender",
    "TwoStageRandomForest",
    "baselines",
    "dataset",
    "evaluation",
    "feature_matrix",
    "generate",
    "kde_threshold",
    "load_csv",
    "make_model",
    "metrics",
    "predict_gated",
    "report",
    "run_benchmark",
    "split",
    "synthetic",
    "text_table",
    "tsrf",
    "warn_unused_columns",
    "write_csv",
    "write_report",
]

_MODULES: tuple[str, ...] = ("baselines", "dataset", "evaluation", "report", "synthetic", "tsrf",)

__getattr__, __dir__ = lazy(__name__, {**_HOMES, **{m: m for m in _MODULES}})
