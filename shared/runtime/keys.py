"""Every well-known Zenoh key expression of hexfault, in one module.

Layout (one robot id segment in each robot key)::

    hexfault/<robot>/telemetry      Telemetry     robot -> featurizer (and recorder)
    hexfault/<robot>/features       Features      featurizer -> stage1
    hexfault/<robot>/escalation     Escalation    stage1 -> stage2 (a query; stage-2 replies)
    hexfault/<robot>/fault          Decision      stage1 -> everyone (the product's output)
    hexfault/<robot>/truth          Truth         simulator ground truth (never read by detectors)
    hexfault/<robot>/status         Status        stage1 -> everyone (latched fault state; also
                                                  a queryable answering with the current one)
    hexfault/<robot>/status/reset   (query)       operator -> stage1: clear a latched fault
    hexfault/<robot>/status/ack     (query)       operator -> stage1: acknowledge it
    hexfault/health/<service>/<instance>  Health  every service, once per period
    hexfault/alive/<service>/<instance>   liveliness token of every running service

Robot ids match ``[A-Za-z0-9_-]{1,64}`` and may not be ``health`` or ``alive`` (those segments
are reserved for the service key spaces above). Service and instance names follow the same rule.
"""

from __future__ import annotations

import os
import re
import socket

from hexfault.errors import ConfigError

PREFIX = "hexfault"
ALL = f"{PREFIX}/**"

# Topic names: the last segment of a robot key.
TELEMETRY = "telemetry"
FEATURES = "features"
ESCALATION = "escalation"
FAULT = "fault"
TRUTH = "truth"
STATUS = "status"
ROBOT_TOPICS: tuple[str, ...] = (TELEMETRY, FEATURES, ESCALATION, FAULT, TRUTH, STATUS)
RESET = "reset"
ACK = "ack"

HEALTH_SEGMENT = "health"
ALIVE_SEGMENT = "alive"
RESERVED_IDS: frozenset[str] = frozenset({HEALTH_SEGMENT, ALIVE_SEGMENT})

_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")

# Wildcard subscriptions used by the services.
ALL_TELEMETRY = f"{PREFIX}/*/{TELEMETRY}"
ALL_FEATURES = f"{PREFIX}/*/{FEATURES}"
ALL_ESCALATION = f"{PREFIX}/*/{ESCALATION}"
ALL_FAULT = f"{PREFIX}/*/{FAULT}"
ALL_TRUTH = f"{PREFIX}/*/{TRUTH}"
ALL_STATUS = f"{PREFIX}/*/{STATUS}"
ALL_HEALTH = f"{PREFIX}/{HEALTH_SEGMENT}/**"
ALL_ALIVE = f"{PREFIX}/{ALIVE_SEGMENT}/**"
ALIVE_STAGE2 = f"{PREFIX}/{ALIVE_SEGMENT}/stage2/*"


def validate_robot_id(robot: str) -> str:
    """Return ``robot`` if it is a valid robot id, else raise :class:`ConfigError`."""
    if not isinstance(robot, str) or not _ID_RE.fullmatch(robot):
        raise ConfigError(f"invalid robot id {robot!r}: must match [A-Za-z0-9_-]{{1,64}}")
    if robot in RESERVED_IDS:
        raise ConfigError(f"invalid robot id {robot!r}: 'health' and 'alive' are reserved")
    return robot


def validate_name(name: str, what: str = "name") -> str:
    """Return a service/instance ``name`` if it matches ``[A-Za-z0-9_-]{1,64}``."""
    if not isinstance(name, str) or not _ID_RE.fullmatch(name):
        raise ConfigError(f"invalid {what} {name!r}: must match [A-Za-z0-9_-]{{1,64}}")
    return name


def _robot_key(robot: str, topic: str) -> str:
    return f"{PREFIX}/{validate_robot_id(robot)}/{topic}"


def telemetry(robot: str) -> str:
    """``hexfault/<robot>/telemetry``: full-rate :class:`hexfault.runtime.messages.Telemetry`."""
    return _robot_key(robot, TELEMETRY)


def features(robot: str) -> str:
    """``hexfault/<robot>/features``: :class:`hexfault.runtime.messages.Features` vectors."""
    return _robot_key(robot, FEATURES)


def escalation(robot: str) -> str:
    """``hexfault/<robot>/escalation``: stage-2 query key (queryable: ``hexfault/*/escalation``)."""
    return _robot_key(robot, ESCALATION)


def fault(robot: str) -> str:
    """``hexfault/<robot>/fault``: one :class:`hexfault.runtime.messages.Decision` per feature
    vector."""
    return _robot_key(robot, FAULT)


def truth(robot: str) -> str:
    """``hexfault/<robot>/truth``: simulator ground truth
    (:class:`hexfault.runtime.messages.Truth`)."""
    return _robot_key(robot, TRUTH)


def status(robot: str) -> str:
    """``hexfault/<robot>/status``: the latched fault state
    (:class:`hexfault.runtime.messages.Status`); a ``get`` on it returns the current one."""
    return _robot_key(robot, STATUS)


def status_reset(robot: str) -> str:
    """``hexfault/<robot>/status/reset``: query to clear the robot's latched fault."""
    return f"{_robot_key(robot, STATUS)}/{RESET}"


def status_ack(robot: str) -> str:
    """``hexfault/<robot>/status/ack``: query to acknowledge the robot's latched fault."""
    return f"{_robot_key(robot, STATUS)}/{ACK}"


def health(service: str, instance: str) -> str:
    """``hexfault/health/<service>/<instance>``: periodic
    :class:`hexfault.runtime.messages.Health`."""
    return (
        f"{PREFIX}/{HEALTH_SEGMENT}/{validate_name(service, 'service')}/"
        f"{validate_name(instance, 'instance')}"
    )


def alive(service: str, instance: str) -> str:
    """``hexfault/alive/<service>/<instance>``: the liveliness token of a running service."""
    return (
        f"{PREFIX}/{ALIVE_SEGMENT}/{validate_name(service, 'service')}/"
        f"{validate_name(instance, 'instance')}"
    )


def parse_robot_key(key: str) -> tuple[str, str] | None:
    """Split ``hexfault/<robot>/<topic>`` into ``(robot, topic)``; None for any other key."""
    parts = str(key).split("/")
    if len(parts) != 3 or parts[0] != PREFIX or parts[1] in RESERVED_IDS:
        return None
    if not _ID_RE.fullmatch(parts[1]):
        return None
    return parts[1], parts[2]


def parse_service_key(key: str) -> tuple[str, str, str] | None:
    """Split ``hexfault/{health|alive}/<service>/<instance>`` into ``(kind, service, instance)``."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[1] not in RESERVED_IDS:
        return None
    return parts[1], parts[2], parts[3]


def default_instance(prefix: str) -> str:
    """A default instance name ``<prefix>-<host>-<pid>`` that fits ``[A-Za-z0-9_-]{1,64}``."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"{prefix}-{host[:32] or 'host'}-{os.getpid()}"[:64]
