"""The six classifiers of the paper, each behind the paper's [-1, 1] scaling (TSRF itself: tsrf).

:func:`make_model` builds ``LR``, ``KNN``, ``DT``, ``SGRF``, ``PFRF`` or ``TSRF`` as a
scikit-learn :class:`~sklearn.pipeline.Pipeline` ``[("scale", MinMaxScaler((-1, 1))), ("clf",
estimator)]``; PFRF has a first step ``("physics", PhysicsAppender())`` that appends the five
physics features to the nine paper columns before scaling, so every model takes the same raw
feature matrix. The scaler is fitted on the training split only (it is part of the pipeline).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.ensemble import RandomForestClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.tree import DecisionTreeClassifier
from sklearn.utils.validation import check_is_fitted, validate_data

from hexfault.features.paper import physics_features
from hexfault.method.tsrf import TwoStageRandomForest

MODEL_NAMES: tuple[str, ...] = ("LR", "KNN", "DT", "SGRF", "PFRF", "TSRF")
"""The paper's six models, in the order of its tables."""


class PhysicsAppender(TransformerMixin, BaseEstimator):
    """Append PFRF's five physics features (computed from the first nine columns) to ``X``.

    Stateless. The first nine input columns must be the paper columns in order.
    """

    def fit(self, X: np.ndarray, y: np.ndarray | None = None) -> PhysicsAppender:  # noqa: N803
        X = validate_data(self, X, reset=True)  # noqa: N806
        if X.shape[1] < 9:
            raise ValueError(f"PhysicsAppender needs the 9 paper columns, got {X.shape[1]}")
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        check_is_fitted(self, "n_features_in_")
        X = validate_data(self, X, reset=False)  # noqa: N806
        return np.hstack([X, physics_features(X[:, :9])])


def make_model(name: str, *, random_state: int = 0, **params: Any) -> Pipeline:
    """One of :data:`MODEL_NAMES` behind ``MinMaxScaler(feature_range=(-1, 1))``.

    ``params`` go to the estimator (e.g. ``n_estimators=50`` for the forests). Defaults:
    LR ``max_iter=2000``; KNN ``n_neighbors=5``; DT fully grown; SGRF/PFRF 100 trees;
    TSRF as :class:`TwoStageRandomForest`.
    """
    scale = ("scale", MinMaxScaler(feature_range=(-1, 1)))
    if name == "LR":
        params.setdefault("max_iter", 2000)
        clf: BaseEstimator = LogisticRegression(random_state=random_state, **params)
    elif name == "KNN":
        clf = KNeighborsClassifier(**params)
    elif name == "DT":
        clf = DecisionTreeClassifier(random_state=random_state, **params)
    elif name in ("SGRF", "PFRF"):
        params.setdefault("n_estimators", 100)
        clf = RandomForestClassifier(random_state=random_state, **params)
    elif name == "TSRF":
        clf = TwoStageRandomForest(random_state=random_state, **params)
    else:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    steps: list[tuple[str, Any]] = [scale, ("clf", clf)]
    if name == "PFRF":
        steps.insert(0, ("physics", PhysicsAppender()))
    return Pipeline(steps)


def predict_gated(
    pipeline: Pipeline,
    X: np.ndarray,  # noqa: N803
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pred, confidence, stage)`` for any fitted pipeline from :func:`make_model`.

    TSRF answers with its gate; any other model answers as "stage 1" with confidence = its max
    predicted probability.
    """
    xs = np.asarray(X, dtype=np.float64)
    for _, step in pipeline.steps[:-1]:
        xs = step.transform(xs)
    clf = pipeline.steps[-1][1]
    if isinstance(clf, TwoStageRandomForest):
        return clf.predict_gated(xs)
    proba = clf.predict_proba(xs)
    pred = clf.classes_[proba.argmax(axis=1)]
    return pred, proba.max(axis=1), np.ones(xs.shape[0], dtype=np.int64)
