"""What every service runs on: the service runtime (health, liveliness, watchdog, shutdown),
the one Zenoh options class and config builder, key expressions, versioned payloads,
real-time process settings, MAVLink reading and the MCAP recording reader.

See ``docs/architecture.md`` for who may import whom.
"""

from hexfault._exports import lazy

_HOMES: dict[str, str] = {
    "ServiceRuntime": "service",
    "install_signal_handlers": "service",
    "ZenohOptions": "zconf",
    "make_config": "zconf",
    "open_session": "zconf",
    "Telemetry": "messages",
    "Features": "messages",
    "Escalation": "messages",
    "Stage2Reply": "messages",
    "Decision": "messages",
    "Truth": "messages",
    "Health": "messages",
    "decode": "messages",
    "TelemetryReader": "mavlink",
    "iter_file": "recording",
    "iter_files": "recording",
    "check_mcap": "recording",
    "StreamResult": "recording",
}

__all__ = [
    "realtime",
    "keys",
    "Decision",
    "Escalation",
    "Features",
    "Health",
    "ServiceRuntime",
    "Stage2Reply",
    "StreamResult",
    "Telemetry",
    "TelemetryReader",
    "Truth",
    "ZenohOptions",
    "check_mcap",
    "decode",
    "install_signal_handlers",
    "iter_file",
    "iter_files",
    "make_config",
    "mavlink",
    "messages",
    "open_session",
    "recording",
    "service",
    "zconf",
]

_MODULES: tuple[str, ...] = (
    "keys", "mavlink", "messages", "realtime", "recording", "service", "zconf",
)

__getattr__, __dir__ = lazy(__name__, {**_HOMES, **{m: m for m in _MODULES}})
