"""What a payload on each hexfault key may be: its message class and its largest size.

Every subscriber checks a sample against these before decoding it (``oversize`` and
``undecodable`` are counted drops, never crashes), and the recorder records only payloads
that pass (:func:`check_payload`), so a flood of 10 MB blobs on arbitrary keys costs a
counter, not the disk. Sizes are in bytes, with a wide margin over what the pipeline sends
(observed largest: telemetry 268 B, a paper-features vector 963 B, a decision 219 B, a health
228 B; an ``extended`` vector of 95 values stays under 4 KiB).
"""

from __future__ import annotations

from hexfault.errors import PayloadError
from hexfault.runtime import keys, messages

STATUS = "status"
#: Largest payload per topic (the last key segment; ``health`` for health keys), bytes.
MAX_PAYLOAD_BYTES: dict[str, int] = {
    keys.TELEMETRY: 4096,
    keys.FEATURES: 65536,
    keys.ESCALATION: 65536,
    keys.FAULT: 4096,
    keys.TRUTH: 4096,
    STATUS: 16384,
    keys.HEALTH_SEGMENT: 65536,
}
DEFAULT_MAX_PAYLOAD_BYTES = 65536

#: The message class a payload on each topic must decode as.
TOPIC_CLASSES: dict[str, type[messages.Message]] = {
    keys.TELEMETRY: messages.Telemetry,
    keys.FEATURES: messages.Features,
    keys.FAULT: messages.Decision,
    keys.TRUTH: messages.Truth,
    STATUS: messages.Status,
    keys.HEALTH_SEGMENT: messages.Health,
}

#: Why :func:`check_payload` refused a payload (counter ``rejected_<reason>``).
REJECT_REASONS: tuple[str, ...] = ("unknown_key", "oversize", "undecodable")


def topic_of(key: str) -> str | None:
    """``telemetry``... for ``hexfault/<robot>/<topic>``, ``health`` for health keys, else
    None (not one of our keys)."""
    robot = keys.parse_robot_key(key)
    if robot is not None:
        return robot[1]
    service = keys.parse_service_key(key)
    if service is not None and service[0] == keys.HEALTH_SEGMENT:
        return keys.HEALTH_SEGMENT
    return None


def max_payload_bytes(key: str) -> int:
    """The largest payload accepted on ``key``, bytes."""
    topic = topic_of(key)
    return MAX_PAYLOAD_BYTES.get(topic or "", DEFAULT_MAX_PAYLOAD_BYTES)


def too_big(key: str, size: int) -> bool:
    """True if a payload of ``size`` bytes is over the limit of ``key``."""
    return size > max_payload_bytes(key)


def check_payload(key: str, encoding: str, payload: bytes
                  ) -> tuple[messages.Message | None, str | None]:
    """``(decoded message, None)`` for a payload of ours, else ``(None, reason)`` with a
    reason of :data:`REJECT_REASONS`.

    Ours: a hexfault robot topic or health key, within its size limit, decoding as that
    topic's message class (a topic without one, such as ``status``, as the schema its
    encoding names).
    """
    topic = topic_of(key)
    if topic is None or (topic not in MAX_PAYLOAD_BYTES):
        return None, "unknown_key"
    if len(payload) > MAX_PAYLOAD_BYTES[topic]:
        return None, "oversize"
    cls = TOPIC_CLASSES.get(topic)
    if cls is None:
        cls = messages.SCHEMAS.get(messages.schema_of_encoding(encoding) or "")
    if cls is None:
        return None, "undecodable"
    try:
        msg = cls.from_bytes(payload)
    except PayloadError:
        return None, "undecodable"
    robot = keys.parse_robot_key(key)
    if robot is not None and getattr(msg, "robot", robot[0]) != robot[0]:
        return None, "undecodable"  # another robot's message on this robot's key
    return msg, None
