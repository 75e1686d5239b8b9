"""hexfault: real-time joint fault detection and diagnosis for 18-joint hexapod robots.

The repository folders map onto this namespace: ``shared/`` is ``hexfault`` itself and
``services/<name>/`` is ``hexfault.<name>``.
"""

__version__ = "0.1.0"

from hexfault._exports import lazy  # noqa: E402 - after __version__, which it does not need

__getattr__, __dir__, __all__ = lazy(__name__, {
    "errors": ("HexfaultError", "ConfigError", "DataFormatError", "PayloadError", "BundleError"),
    "telemetry": ("TelemetrySample",),
    "vocab": ("CLASSES", "HEALTHY", "N_JOINTS", "SEGMENTS", "LEGS", "LEG_NAMES", "class_name"),
})
__all__ += ["__version__"]
