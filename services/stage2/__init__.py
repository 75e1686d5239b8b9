"""The stage-2 service: a worker answering the escalations of stage 1.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault stage2``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("Stage2Config",),
    "main": ("main",),
})
