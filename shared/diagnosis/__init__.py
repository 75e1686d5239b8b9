"""The fault-state layer: a latched per-robot state (ok / suspect / fault / unknown-fault /
stale) from the stream of stage-1 probabilities, with the evidence behind each declaration
and a novelty score and a within-walk change score for faults the model was never
trained on, and a regularity score that lets the linear evidence in only on steady walks.

See ``docs/diagnosis.md`` for the method and its parameters, ``docs/architecture.md`` for who
may import whom.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "tracker": (
        "OK", "SUSPECT", "FAULT", "UNKNOWN_FAULT", "STALE", "STATES", "LEVELS",
        "TrackerParams", "Evidence", "Snapshot", "FaultTracker", "joint_fields",
        "transition_matrix",
    ),
    "model": ("DIAGNOSIS_VERSION", "NOVELTY_QUANTILE", "DiagnosisModel", "fit_diagnosis",
              "fit_change"),
    "offline": ("replay", "first_declaration"),
    "change": ("ChangeDetector", "change_scores", "CHANGE_QUANTILE", "CHANGE_MIN_HEALTHY_RUNS"),
    "regularity": ("RegularityMeter", "regularity_scores", "LINEAR_GATE"),
})
