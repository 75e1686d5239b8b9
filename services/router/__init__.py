"""The router service: a Zenoh router as a Python session in router mode.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault router``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("RouterConfig",),
    "main": ("main",),
})
