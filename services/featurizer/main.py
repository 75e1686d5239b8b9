"""The featurizer service: robot telemetry in, model feature vectors out.

Sources:

- ``mavlink:<url>``: MAVLink 2 from one robot through pymavlink (``udpin:HOST:PORT``, a serial
  device, or a ``.tlog`` file), read by :class:`hexfault.runtime.mavlink.TelemetryReader`.
  Every sample is also published on ``hexfault/<robot>/telemetry`` (the recorder keeps it and
  ``hexfault replay`` can feed it back through ``--source zenoh``).
- ``zenoh``: :class:`~hexfault.runtime.messages.Telemetry` on ``hexfault/<robot>/telemetry`` of the
  given robots, or of every robot (``hexfault/*/telemetry``); state is kept per robot.

Per robot a :class:`hexfault.features.streaming.StreamingFeaturizer` (the same code that builds the
training rows) receives every sample. A :class:`~hexfault.runtime.messages.Features` vector is
published on ``hexfault/<robot>/features`` at the first sample at least ``1 / rate`` s of
*source* time after the previous vector, computed at that sample. Counting in source time (not
wall time) makes the output a pure function of the telemetry: a replay of a recording gives
the very same vectors, hence the same decisions. The vector carries that sample's
``t_ingest_ns`` (when it entered hexfault), from which the pipeline latency is measured.

Bad telemetry (not msgpack, wrong fields, NaN, a robot id that disagrees with its key, a sample
not newer than the previous one) is dropped and counted (``dropped_bad_input``), never fatal.
A *time jump* (a sample more than :data:`RESTART_BACKWARDS_S` older, or more than
:data:`FORWARD_JUMP_S` newer, than the previous one) is held, not believed: only when
:data:`JUMP_CONFIRM` consecutive samples agree on the new timeline (a new run, a looping
replay, a rebooted autopilot) does the robot's history start over, counted in ``restarts``. A
single spoofed or corrupt timestamp therefore costs nothing but its own sample
(``dropped_bad_input``, reason ``timestamp jump``), instead of restarting the history.

MAVLink input is hardened in :class:`hexfault.runtime.mavlink.TelemetryReader`: one system
and component id, MAVLink 2 signing when a key is given, and every rejected packet counted in
``dropped_bad_input`` and ``dropped_mavlink_<reason>``; a ``udpin:`` source listens on
loopback unless ``--mavlink-any-host`` says otherwise.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass

import zenoh

from hexfault.errors import ConfigError, PayloadError
from hexfault.features import extended
from hexfault.features.streaming import StreamingFeaturizer, columns_of
from hexfault.featurizer.config import FeaturizerConfig
from hexfault.runtime import keys, limits, zconf
from hexfault.runtime.messages import Features, Telemetry
from hexfault.runtime.service import (
    BLOCK,
    PER_ROBOT_PUBLISHED,
    PER_ROBOT_RECEIVED,
    ServiceRuntime,
    direct,
    freeze_startup_objects,
    install_signal_handlers,
)
from hexfault.telemetry import TelemetrySample

log = logging.getLogger("hexfault.featurizer")

SERVICE = "featurizer"
RESTART_BACKWARDS_S = 1.0
"""Source time going back more than this (s) is a time jump (a new run, if confirmed)."""
FORWARD_JUMP_S = 10.0
"""Source time going forward more than this (s) is a time jump too."""
JUMP_CONFIRM = 3
"""Consecutive samples that must agree on a new timeline before the history starts over."""
_EMIT_EPS_S = 1e-6


@dataclass
class _Counts:
    pushed: int = 0
    dropped: int = 0


class RobotStream:
    """Feature state of one robot: push samples, get a :class:`Features` when one is due."""

    def __init__(
        self,
        robot: str,
        feature_set: str,
        sample_interval_s: float,
        rate_hz: float,
        window_s: float | None = None,
    ) -> None:
        self.robot = robot
        self.feature_set = feature_set
        self.sample_interval_s = sample_interval_s
        self.window_s = window_s
        self.period_s = 1.0 / rate_hz
        self.lock = threading.Lock()
        self.restarts = 0
        self.rejected_jumps = 0  # held time-jump samples the old timeline then outvoted
        self._jump: list[tuple[TelemetrySample, int]] = []
        self._new()

    def _new(self) -> None:
        self.sf = StreamingFeaturizer(self.feature_set, self.sample_interval_s, self.window_s)
        self.next_t: float | None = None
        self.last_t: float | None = None

    def _is_jump(self, t: float) -> bool:
        return self.last_t is not None and math.isfinite(t) and (
            t < self.last_t - RESTART_BACKWARDS_S or t > self.last_t + FORWARD_JUMP_S)

    def push(self, sample: TelemetrySample, t_ingest_ns: int) -> tuple[Features | None, bool]:
        """Add one sample; returns ``(vector or None, accepted)``. A time-jump sample is held
        (``(None, True)``); if the old timeline continues instead, the held samples are
        counted in :attr:`rejected_jumps`."""
        with self.lock:
            if self._is_jump(sample.t):
                return self._hold(sample, t_ingest_ns)
            if self._jump and math.isfinite(sample.t):
                self.rejected_jumps += len(self._jump)  # the old timeline goes on
                self._jump = []
            return self._push(sample, t_ingest_ns)

    def _hold(self, sample: TelemetrySample, t_ingest_ns: int) -> tuple[Features | None, bool]:
        if self._jump:
            prev = self._jump[-1][0].t
            if not prev < sample.t <= prev + RESTART_BACKWARDS_S:
                self.rejected_jumps += len(self._jump)  # held samples disagree: drop them
                self._jump = []
        self._jump.append((sample, t_ingest_ns))
        if len(self._jump) < JUMP_CONFIRM:
            return None, True
        held, self._jump = self._jump, []
        log.info("robot %s: source time jumped %.3f s -> %.3f s (%d samples agree): "
                 "starting over", self.robot, self.last_t, held[0][0].t, len(held))
        self.restarts += 1
        self._new()
        out: tuple[Features | None, bool] = (None, True)
        for s, t_ns in held:
            out = self._push(s, t_ns)
        return out

    def _push(self, sample: TelemetrySample, t_ingest_ns: int) -> tuple[Features | None, bool]:
        c = self.sf.counters
        before = c["dropped_bad"] + c["dropped_order"]
        self.sf.push(sample)
        if c["dropped_bad"] + c["dropped_order"] != before:
            return None, False
        self.last_t = sample.t
        if self.next_t is not None and sample.t < self.next_t - _EMIT_EPS_S:
            return None, True
        fv = self.sf.features_now()
        if fv is None:
            return None, True  # not computable yet (history too short): try next sample
        self.next_t = sample.t + self.period_s
        return (
            Features(robot=self.robot, t=fv.t, seq=fv.seq, feature_set=fv.feature_set,
                     values=fv.values.tolist(), t_ingest_ns=t_ingest_ns),
            True,
        )


class Featurizer:
    """Per-robot streams plus publication; thread-safe; :meth:`on_sample` never raises."""

    def __init__(self, config: FeaturizerConfig, session: zenoh.Session,
                 runtime: ServiceRuntime) -> None:
        self.config = config
        self.session = session
        self.rt = runtime
        self._streams: dict[str, RobotStream] = {}
        self._feature_pubs: dict[str, zenoh.Publisher] = {}
        self._telemetry_pubs: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self.robots = frozenset(config.robots)
        # Serving several robots, count per robot too ("received:r1", "published:r1"), so
        # received = decided can be checked per robot, not only in total.
        self.per_robot = len(self.robots) != 1
        self.rt.set("restarts", 0)  # a gauge from the start, raised when a history restarts

    def _stream(self, robot: str) -> RobotStream:
        s = self._streams.get(robot)
        if s is None:
            with self._lock:
                s = self._streams.get(robot)
                if s is None:
                    c = self.config
                    s = RobotStream(robot, c.feature_set, c.sample_interval_s, c.rate_hz,
                                    c.window_s)
                    self._feature_pubs[robot] = self.rt.track(self.session.declare_publisher(
                        keys.features(robot), encoding=Features.encoding(),
                        congestion_control=BLOCK))
                    self._streams[robot] = s
                    log.info("robot %s: first telemetry sample", robot)
        return s

    def telemetry_publisher(self, robot: str) -> zenoh.Publisher:
        """The publisher of ``hexfault/<robot>/telemetry`` (MAVLink source)."""
        pub = self._telemetry_pubs.get(robot)
        if pub is None:
            pub = self.rt.track(self.session.declare_publisher(
                keys.telemetry(robot), encoding=Telemetry.encoding(),
                congestion_control=BLOCK))
            self._telemetry_pubs[robot] = pub
        return pub

    def on_sample(self, sample: TelemetrySample, t_ingest_ns: int, where: str) -> None:
        """Featurize one sample of ``sample.robot`` and publish a vector when one is due."""
        rt = self.rt
        rt.incr("received")
        if self.robots and sample.robot not in self.robots:
            rt.incr("dropped_other_robot")
            return
        if self.per_robot:
            rt.incr(f"{PER_ROBOT_RECEIVED}{sample.robot}")
        stream = self._stream(sample.robot)
        restarts, rejected = stream.restarts, stream.rejected_jumps
        try:
            feats, accepted = stream.push(sample, t_ingest_ns)
        except Exception as exc:  # noqa: BLE001 - a feature bug must not stop the robot's stream
            rt.bad_input(where, f"featurizer failed: {exc!r}")
            return
        if stream.restarts != restarts:  # rare: only then walk every stream
            rt.set("restarts", sum(s.restarts for s in self._streams.values()))
        if stream.rejected_jumps != rejected:
            n = stream.rejected_jumps - rejected
            rt.incr("dropped_timestamp_jump", n)
            for _ in range(n):
                rt.bad_input(where, "timestamp jump not confirmed by the samples after it")
        if not accepted:
            rt.bad_input(where, f"sample seq {sample.seq} t={sample.t} is non-finite or not "
                         "newer than the previous one")
            return
        if feats is None:
            return
        try:
            self._feature_pubs[sample.robot].put(feats.to_bytes())
        except Exception as exc:  # noqa: BLE001 - session closing
            rt.incr("publish_failed")
            log.warning("could not publish features of %s: %s", sample.robot, exc)
            return
        rt.incr("published")
        if self.per_robot:
            rt.incr(f"{PER_ROBOT_PUBLISHED}{sample.robot}")

    def on_zenoh(self, sample: zenoh.Sample) -> None:
        """Subscriber callback for ``hexfault/<robot>/telemetry``."""
        key = str(sample.key_expr)
        if limits.too_big(key, len(sample.payload)):
            self.rt.incr("received")
            self.rt.incr("dropped_oversize")
            self.rt.bad_input(key, f"{len(sample.payload)} bytes, over the "
                              f"{limits.max_payload_bytes(key)}-byte limit")
            return
        try:
            msg = Telemetry.from_bytes(sample.payload)
            parsed = keys.parse_robot_key(key)
            if parsed is None or parsed != (msg.robot, keys.TELEMETRY):
                raise PayloadError(f"telemetry of robot {msg.robot!r} arrived on key {key!r}")
        except PayloadError as exc:
            self.rt.incr("received")
            self.rt.bad_input(key, exc)
            return
        self.on_sample(msg.to_sample(), msg.t_ingest_ns, key)


def _mavlink_loop(url: str, robot: str, fz: Featurizer, rt: ServiceRuntime, what: str,
                  ended: threading.Event) -> None:
    """Read MAVLink until stopped or the source ends (a finished ``.tlog``)."""
    from hexfault.runtime.mavlink import TelemetryReader

    pub = fz.telemetry_publisher(robot) if fz.config.publish_telemetry else None
    key = keys.telemetry(robot)
    reader = None
    c = fz.config

    def on_reject(reason: str, detail: str) -> None:
        rt.incr(f"dropped_mavlink_{reason}")
        rt.bad_input(f"MAVLink {url}", f"{reason}: {detail}")

    try:
        key_bytes = None
        if c.mavlink_signing_key is not None:
            from hexfault.runtime.mavlink import load_signing_key

            key_bytes = load_signing_key(c.mavlink_signing_key)
        reader = TelemetryReader(url, robot, system_id=c.mavlink_system_id, one_system=True,
                                 component_id=c.mavlink_component_id, signing_key=key_bytes,
                                 on_reject=on_reject)
        fz.reader = reader  # type: ignore[attr-defined]  # main() closes it to unblock us
        for sample in reader:
            if rt.stop.is_set():
                break
            t_ingest = time.time_ns()
            rt.seen(what)
            if pub is not None:
                try:
                    msg = Telemetry.from_sample(sample, t_ingest)
                except PayloadError as exc:  # NaN in a field: counted in on_sample below
                    log.debug("not republishing sample %d: %s", sample.seq, exc)
                else:
                    pub.put(msg.to_bytes())
                    rt.incr("telemetry_published")
            fz.on_sample(sample, t_ingest, key)
        log.info("MAVLink source %s ended", url)
    except Exception as exc:  # noqa: BLE001 - report and stop the service cleanly
        if not rt.stop.is_set():
            log.error("MAVLink source %s failed: %s", url, exc)
            fz.source_failed = True  # type: ignore[attr-defined]  # main() exits 1
    finally:
        if reader is not None:
            with contextlib.suppress(Exception):
                reader.close()
        ended.set()


def _check_mavlink_bind(url: str, any_host: bool) -> None:
    """Refuse a ``udpin:``/``udp:`` listener on a non-loopback address unless ``any_host``:
    anyone on that network could then speak for the robot."""
    if not url.startswith(("udpin:", "udp:")) or any_host:
        return
    host = url.split(":", 1)[1].rsplit(":", 1)[0].strip("[]")
    import ipaddress

    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ConfigError(f"MAVLink source {url} listens on {host}, not loopback: anyone on "
                          "that network could speak for the robot; use udpin:127.0.0.1:PORT "
                          "(or a serial device), or pass --mavlink-any-host (with "
                          "--mavlink-signing-key)")


def main(config: FeaturizerConfig) -> int:
    """Run the featurizer until SIGINT/SIGTERM (or the end of a ``.tlog``); returns 0."""
    columns_of(config.feature_set)  # raises ConfigError on an unknown set
    for r in config.robots:
        keys.validate_robot_id(r)
    mavlink_url = None
    if config.source.startswith("mavlink:"):
        mavlink_url = config.source[len("mavlink:"):]
        if len(config.robots) != 1 or not mavlink_url:
            raise ConfigError("a MAVLink source needs a URL and exactly one --robot")
        _check_mavlink_bind(mavlink_url, config.mavlink_any_host)
        if config.mavlink_signing_key is not None:
            from hexfault.runtime.mavlink import load_signing_key

            load_signing_key(config.mavlink_signing_key)  # a bad key file fails at start
    elif config.source != "zenoh":
        raise ConfigError(f"unknown source {config.source!r}: use 'zenoh' or 'mavlink:<url>'")
    if not config.rate_hz > 0:
        raise ConfigError("--rate must be > 0 Hz")
    zc = config.zenoh.to_config()
    stop = threading.Event()
    # Before the runtime declares the liveliness token: whoever sees the token may send SIGTERM
    # at once (a supervisor, a test), and that must drain, not kill (it did: exit -15).
    install_signal_handlers(stop)
    with zconf.open_session(zc) as session:
        rt = ServiceRuntime(SERVICE, config.instance, session, config.health_period_s,
                            stop=stop, cpu_dma_latency_us=config.cpu_dma_latency_us,
                            cpu_affinity=config.cpu_affinity)
        try:
            if config.feature_set == "extended":
                extended.warm_up()  # the first vector must not wait for the compiler
            fz = Featurizer(config, session, rt)
            freeze_startup_objects()
            ended = threading.Event()
            if mavlink_url is not None:
                what = f"MAVLink telemetry from {mavlink_url}"
                rt.expect(what, config.expect_within_s)
                thread = threading.Thread(
                    target=_mavlink_loop, name="mavlink",
                    args=(mavlink_url, config.robots[0], fz, rt, what, ended), daemon=True,
                )
                thread.start()
            else:
                sub_keys = [keys.telemetry(r) for r in config.robots] or [keys.ALL_TELEMETRY]
                what = f"telemetry on {', '.join(sub_keys)}"
                rt.expect(what, config.expect_within_s)

                def on_zenoh(sample: zenoh.Sample) -> None:
                    rt.seen(what)
                    fz.on_zenoh(sample)

                for k in sub_keys:
                    rt.track(session.declare_subscriber(k, direct(on_zenoh)))
                thread = None
            log.info("featurizer: %s -> %s features (interval %.3f s) at %.1f Hz per robot",
                     config.source, config.feature_set, config.sample_interval_s,
                     config.rate_hz)
            while not rt.stop.wait(0.2):
                if ended.is_set():
                    break
            rt.set_state("stopping")
            reader = getattr(fz, "reader", None)
            if reader is not None:
                with contextlib.suppress(Exception):
                    reader.close()
            if thread is not None:
                thread.join(timeout=3.0)
        finally:
            rt.close()
    if getattr(fz, "source_failed", False):
        return 1
    return 0
