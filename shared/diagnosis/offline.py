"""The fault-state layer run over a recorded or simulated stream, exactly as the service runs it.

:func:`replay` feeds :class:`~hexfault.diagnosis.tracker.FaultTracker` one decision at a time
(the same object stage 1 uses), so the benchmark, ``hexfault explain`` and the tests measure
the code that is deployed, not a vectorised copy of it.
"""

from __future__ import annotations

import numpy as np

from hexfault.diagnosis.change import change_scores
from hexfault.diagnosis.model import DiagnosisModel
from hexfault.diagnosis.regularity import regularity_scores
from hexfault.diagnosis.tracker import (
    FAULT,
    UNKNOWN_FAULT,
    FaultTracker,
    Snapshot,
    TrackerParams,
)


def replay(
    t: np.ndarray,
    proba: np.ndarray,
    classes: np.ndarray | list[int],
    params: TrackerParams,
    model: DiagnosisModel | None = None,
    x_raw: np.ndarray | None = None,
    novelty: np.ndarray | None = None,
    change: np.ndarray | None = None,
    regularity: np.ndarray | None = None,
) -> tuple[list[Snapshot], FaultTracker]:
    """The tracker's snapshot at every state change over one stream (decisions at times ``t`` s
    with probabilities ``proba``; a snapshot's ``t`` is the decision's); the novelty comes from
    ``novelty`` or, if None, from ``model`` and ``x_raw``. With ``model`` and ``x_raw`` the
    tracker weighs :meth:`DiagnosisModel.evidence` (P1 blended with the linear evidence
    model, as stage 1 does), else ``proba`` as given. The change scores come from ``change``
    or, if None and ``params.change_weight`` > 0, from the model's change detector over
    ``x_raw`` (zeros without one). With a model that measures regularity the scores
    come from ``regularity`` or, if None, from the model's meter over ``t`` and ``x_raw``, as
    stage 1 keeps one per robot; they also say when the walk is steady (``unsteady_hold_s``)."""
    tracker = FaultTracker(classes, params, explain=None if model is None else model.explain)
    if novelty is None:
        novelty = (model.novelty_batch(x_raw) if model is not None and x_raw is not None
                   else np.zeros(len(t)))
    if model is not None and x_raw is not None:
        if regularity is None and model.measures_regularity:
            regularity = regularity_scores(model.regularity_meter(), t, x_raw)
        proba = model.evidence(proba, x_raw, regularity, novelty)
    steady = (np.zeros(len(t), dtype=bool) if model is None or regularity is None
              else np.array([model.steady(float(r)) for r in regularity], dtype=bool))
    if change is None:
        change = (change_scores(model, t, x_raw) if params.change_weight > 0
                  and model is not None and model.change_precision is not None
                  and x_raw is not None else np.zeros(len(t)))
    out: list[Snapshot] = []
    for k in range(len(t)):
        x = None if x_raw is None else x_raw[k]
        if tracker.update(float(t[k]), proba[k], float(novelty[k]), x, float(change[k]),
                          bool(steady[k])):
            out.append(tracker.snapshot())
    return out, tracker


def first_declaration(changes: list[Snapshot]) -> Snapshot | None:
    """The first latched declaration (``fault`` or ``unknown-fault``), or None."""
    for c in changes:
        if c.state in (FAULT, UNKNOWN_FAULT):
            return c
    return None



