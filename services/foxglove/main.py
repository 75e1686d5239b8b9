"""The Foxglove bridge: subscribe to ``hexfault/**`` and serve it to Foxglove over WebSocket.

The server is foxglove-sdk's (``foxglove.start_server``, subprotocol ``foxglove.sdk.v1``).
Channels are the same as in a recording, with the same schemas, so one layout serves both:

- ``<key>/json`` for every payload of a known schema on the topics of
  :data:`hexfault.runtime.recording.JSON_TOPICS_DEFAULT` (encoding ``json``, schema
  ``jsonschema`` = the packaged JSON Schema, named like the payload's schema);
- ``hexfault/scene`` and ``hexfault/log``: the Foxglove views of
  :class:`hexfault.runtime.foxglove_view.FoxgloveView` (protobuf ``foxglove.SceneUpdate``,
  ``foxglove.Log``);
- every fault-state change of a status map also goes out with ``publish_status`` (the
  connection's problem list in Foxglove), one entry per robot (id = the robot id).

Samples go from the Zenoh callback into a bounded queue; the main thread drains it, so a slow
WebSocket client never blocks Zenoh (foxglove-sdk keeps a bounded backlog per client and drops
the oldest data for a slow one). A full queue drops the sample and counts it
(``dropped_queue_full``); an undecodable payload is counted as ``dropped_bad_input``.
SIGINT/SIGTERM: stop subscribing, drain, stop the server, exit 0.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import foxglove
import zenoh
from foxglove import Schema, StatusLevel

from hexfault.errors import PayloadError
from hexfault.foxglove.config import FoxgloveConfig
from hexfault.runtime import foxglove_view, keys, messages, recording, zconf
from hexfault.runtime.service import ServiceRuntime, install_signal_handlers

log = logging.getLogger("hexfault.foxglove")

SERVICE = "foxglove"
STATUS_LEVELS: dict[str, StatusLevel] = {
    "OK": StatusLevel.Info, "WARN": StatusLevel.Warning, "ERROR": StatusLevel.Error,
    "STALE": StatusLevel.Warning,
}


class Bridge:
    """Turns samples into Foxglove channel messages (one thread: not thread-safe).

    ``server`` needs ``publish_status(message, level, id)`` (a foxglove-sdk
    ``WebSocketServer``); ``context`` is the foxglove-sdk context the channels log to (None:
    the default one, which the server started by :func:`main` serves).
    """

    def __init__(self, server: Any, runtime: ServiceRuntime, robots: list[str] | None = None,
                 scene_period_s: float = 0.2, context: foxglove.Context | None = None) -> None:
        self.server = server
        self.rt = runtime
        self.robots = frozenset(robots) if robots else None
        self.view = foxglove_view.FoxgloveView(robots=robots, scene_period_s=scene_period_s)
        self.context = context
        self.json_topics = frozenset(recording.JSON_TOPICS_DEFAULT)
        self._channels: dict[str, foxglove.Channel] = {}

    def _channel(self, topic: str, schema: Schema, encoding: str) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            ch = foxglove.Channel(topic, schema=schema, message_encoding=encoding,
                                  context=self.context)
            self._channels[topic] = ch
            log.debug("advertised %s (%s)", topic, schema.name)
        return ch

    def handle(self, key: str, encoding: str, payload: bytes, t_ns: int) -> None:
        """Bridge one sample received at wall-clock ``t_ns`` (ns)."""
        parsed = keys.parse_robot_key(key)
        if parsed is not None and self.robots is not None and parsed[0] not in self.robots:
            return
        schema = messages.schema_of_encoding(encoding)
        decoded: messages.Message | None = None
        if schema in messages.SCHEMAS:
            try:
                decoded = messages.SCHEMAS[schema].from_bytes(payload)
            except PayloadError as exc:
                self.rt.bad_input(key, exc)
                return
            if recording.topic_kind(key) in self.json_topics:
                ch = self._channel(key + recording.JSON_SUFFIX,
                                   Schema(name=schema, encoding=recording.SCHEMA_ENCODING,
                                          data=messages.json_schema_bytes(schema)),
                                   recording.JSON_ENCODING)
                ch.log(decoded.to_json_dict(), log_time=t_ns)
                self.rt.incr("published")
        item: messages.Message | dict[str, Any] | None = decoded
        if foxglove_view.is_status_key(key):
            try:
                item = decoded.to_dict() if decoded is not None else messages.unpack(payload)
                foxglove_view.check_status(item)
            except PayloadError as exc:
                self.rt.bad_input(key, exc)
                return
            if item["change"]:
                self.server.publish_status(f"{item['robot']}: {item['reason']}",
                                           STATUS_LEVELS[item["level"]], id=item["robot"])
                self.rt.incr("status_published")
        for d in self.view.feed(key, item, t_ns):
            ch = self._channel(d.topic, Schema(name=d.schema_name, encoding=d.schema_encoding,
                                               data=d.schema_data), foxglove_view.PROTOBUF)
            ch.log(d.data, log_time=t_ns)
            self.rt.incr("published")

    def close(self) -> None:
        """Unadvertise every channel."""
        for ch in self._channels.values():
            try:
                ch.close()
            except Exception:  # noqa: BLE001 - already closed with its context
                pass
        self._channels.clear()


def main(config: FoxgloveConfig) -> int:
    """Bridge until SIGINT/SIGTERM; returns 0 on a clean stop."""
    config.validate()
    if config.layout_out is not None:
        from hexfault.foxglove.layout import DEFAULT_ROBOTS, write_layout

        path = write_layout(config.layout_out, config.robots or DEFAULT_ROBOTS)
        log.info("wrote the Foxglove layout for %s to %s",
                 ", ".join(config.robots or DEFAULT_ROBOTS), path)
        return 0
    stop = threading.Event()
    install_signal_handlers(stop)
    q: queue.Queue[tuple[str, str, bytes, int]] = queue.Queue(maxsize=config.queue_size)
    server = foxglove.start_server(name=f"hexfault {config.name}", host=config.host,
                                   port=config.port)
    log.info("Foxglove WebSocket server on ws://%s:%d (subprotocol foxglove.sdk.v1)",
             config.host, server.port)
    try:
        with zconf.open_session(config.zenoh.to_config()) as session:
            rt = ServiceRuntime(SERVICE, config.name, session, config.health_period_s,
                                start=False, stop=stop)
            rt.set("port", server.port)
            bridge = Bridge(server, rt, config.robots, config.scene_period_s)
            own_health = rt.health_key

            def on_sample(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                if key == own_health:
                    return
                rt.incr("received")
                try:
                    q.put_nowait((key, str(sample.encoding), sample.payload.to_bytes(),
                                  time.time_ns()))
                except queue.Full:
                    rt.incr("dropped_queue_full")

            sub = session.declare_subscriber(keys.ALL, on_sample)
            try:
                rt.start()
                while not rt.stop.is_set():
                    try:
                        item = q.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    bridge.handle(*item)
                    rt.set("queue_depth", q.qsize())
                rt.set_state("stopping")
            finally:
                sub.undeclare()
                bridge.close()
                rt.set("bad_status", bridge.view.bad_status)
                rt.close()
    finally:
        server.stop()
    return 0
