"""hexfault: real-time joint fault detection and diagnosis for 18-joint hexapod robots.

The repository folders map onto this namespace: ``shared/`` is ``hexfault`` itself and
``services/<name>/`` is ``hexfault.<name>``.
"""

__version__ = "0.1.0"
