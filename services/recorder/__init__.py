"""The recorder service (MCAP files of ``hexfault/**``), its writer, repair, info and replay.

Every service has the same shape: ``config`` (its settings dataclass), ``main``
(``main(config) -> int``), ``cli`` (its flags and ``hexfault recorder``) and ``__main__``.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "cli": (),
    "config": ("RecorderConfig", "ReplayConfig"),
    "info": ("info", "format_info"),
    "main": ("main",),
    "repair": ("recover",),
    "replay": (),
    "writer": ("RecordingWriter",),
})
