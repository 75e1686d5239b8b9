"""What every service runs on: the service runtime (health, liveliness, watchdog, shutdown),
the one Zenoh options class and config builder, key expressions, versioned payloads,
real-time process settings, MAVLink reading and the MCAP recording reader.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

__getattr__, __dir__, __all__ = lazy(__name__, {
    "keys": (),
    "mavlink": ("TelemetryReader",),
    "messages": (
        "Telemetry", "Features", "Escalation", "Stage2Reply", "Decision", "Truth", "Health",
        "decode",
    ),
    "realtime": (),
    "recording": ("iter_file", "iter_files", "check_mcap", "StreamResult"),
    "service": ("ServiceRuntime", "install_signal_handlers"),
    "zconf": ("ZenohOptions", "make_config", "open_session"),
})
