"""The Foxglove bridge: hexfault's Zenoh traffic live in Foxglove or Lichtblick.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault foxglove``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("FoxgloveConfig",),
    "main": ("main", "Bridge"),
})
