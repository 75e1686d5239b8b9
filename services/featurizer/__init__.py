"""The featurizer service: robot telemetry (MAVLink or Zenoh) in, feature vectors out.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault featurizer``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("FeaturizerConfig",),
    "main": ("main",),
})
