"""The stage-1 service: the stage-1 forest with theta gating, escalation to stage 2, one
decision per feature vector.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault stage1``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("Stage1Config",),
    "main": ("main",),
})
