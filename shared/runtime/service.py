"""The runtime every hexfault service shares: stop event, counters, health, liveliness, watchdog.

Typical use in a service's ``main(config)``::

    stop = threading.Event()
    install_signal_handlers(stop)             # SIGINT/SIGTERM set stop: before the token exists
    with open_session(zconf) as session, ServiceRuntime("stage1", "r1", session, stop=stop) as rt:
        rt.expect("features on hexfault/r1/features", within_s=5.0)
        sub = session.declare_subscriber(keys.features("r1"), on_sample)
        rt.track(sub)                         # undeclared by rt.close(), before the session
        while not rt.stop.wait(0.1):
            ...
        # leaving the block drains nothing by itself: drain your queues, then exit 0

Counters are monotonic integers (``received``, ``published``, ``escalated``, ``degraded``,
``dropped_bad_input``) plus gauges set with :meth:`ServiceRuntime.set` (``queue_depth``).
They are published on ``hexfault/health/<service>/<instance>`` every ``health_period_s`` as a
:class:`hexfault.runtime.messages.Health`, and once more on close with state ``stopped``. The
liveliness token ``hexfault/alive/<service>/<instance>`` exists while the service runs.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import zenoh

from hexfault.closing import Closing
from hexfault.runtime import keys
from hexfault.runtime.messages import HEALTH_STATES, Health
from hexfault.runtime.realtime import CpuLatencyHold, pin_process

#: Congestion control of every data-path put, query and reply (telemetry, features,
#: escalations, decisions): a full Zenoh queue makes the put wait instead of dropping (the
#: default for puts), since a lost decision would break the "exactly one decision per vector"
#: rule. With the default (and express puts), telemetry samples were lost at full benchmark
#: load (measured: benchmarks/results/measurements.md#runtime-service).
BLOCK = zenoh.CongestionControl.BLOCK


def direct(fn: Callable[[Any], None]) -> zenoh.handlers.Callback:
    """A Zenoh handler that runs ``fn`` on Zenoh's own receive thread (``indirect=False``).

    The default hands every sample to a separate Python thread first; running it in place saves
    that hop (measured: benchmarks/results/measurements.md#runtime-service). ``fn`` must not block
    for long: it holds up the session's reception while it runs.
    """
    return zenoh.handlers.Callback(fn, indirect=False)


def freeze_startup_objects() -> None:
    """Move every object alive now (modules, the model, compiled kernels) out of the cyclic GC.

    A service imports numpy, numba and its model before it takes input: many objects that
    live as long as the process. A full (generation 2) collection walks all of them, and a
    message arriving meanwhile waits
    (measured: benchmarks/results/measurements.md#runtime-service).
    After :func:`gc.freeze` a collection only walks objects made since. Call it once, when
    start-up is done and before the first input.
    """
    gc.collect()
    gc.freeze()


#: Prefixes of the per-robot counters of a featurizer or stage 1 that serves several robots:
#: ``received:<robot>`` and ``published:<robot>`` (docs/interfaces.md).
PER_ROBOT_RECEIVED = "received:"
PER_ROBOT_PUBLISHED = "published:"

STANDARD_COUNTERS: tuple[str, ...] = (
    "received", "published", "escalated", "degraded", "dropped_bad_input", "queue_depth",
)


class _SignalRelay:
    """Sets the stop event of a SIGINT/SIGTERM from a helper thread, never from the handler.

    A Python signal handler runs in the main thread between two bytecodes. If the signal lands
    while the main thread is inside ``stop.wait()`` and holds the event's internal lock (not
    reentrant), ``stop.set()`` in the handler waits for that lock forever and the process
    never stops: measured, 16 of 30 processes looping on ``stop.wait(0)`` hung on SIGTERM, and
    a simulator of ``make demo`` (``stop.wait`` at 50 Hz) once had to be killed. The handler
    therefore only puts the signal number on a :class:`queue.SimpleQueue`, whose ``put`` is
    reentrant (safe in a signal handler, by its documentation), and this daemon thread sets
    the event and logs. One relay per process (a forked child starts its own thread); a later
    install replaces its target.
    """

    def __init__(self) -> None:
        self._target: tuple[threading.Event, Callable[[int], None] | None] | None = None
        self._start()
        # A forked child inherits the handlers but not the thread: give it its own.
        os.register_at_fork(after_in_child=self._start)

    def _start(self) -> None:
        self._queue: queue.SimpleQueue[int] = queue.SimpleQueue()
        threading.Thread(target=self._run, args=(self._queue,), name="hexfault-signals",
                         daemon=True).start()

    def target(self, stop: threading.Event, on_signal: Callable[[int], None] | None) -> None:
        self._target = (stop, on_signal)

    def handler(self, signum: int, frame: FrameType | None) -> None:
        self._queue.put(signum)  # nothing else here: see the class docstring

    def _run(self, signals: queue.SimpleQueue[int]) -> None:
        while True:
            signum = signals.get()
            target = self._target
            if target is None:
                continue
            stop, on_signal = target
            try:
                if on_signal is not None:
                    on_signal(signum)
                else:
                    logging.getLogger("hexfault.runtime.service").info(
                        "received %s: shutting down", signal.Signals(signum).name)
            finally:
                stop.set()


_relay: _SignalRelay | None = None
_relay_lock = threading.Lock()


def install_signal_handlers(stop: threading.Event,
                            on_signal: Callable[[int], None] | None = None) -> None:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only; a second signal is logged too).

    ``stop`` is set, and ``on_signal(signum)`` (default: an INFO log line) called, on a helper
    thread a moment after the signal, not inside the handler: setting an event from a signal
    handler can deadlock the process (:class:`_SignalRelay`).

    Wait on ``stop`` in short slices (``while not stop.wait(0.2)``, or
    :func:`hexfault.shutdown.wait_stop`), never in one long wait: a signal the kernel hands to
    another thread runs its handler only when the main thread next runs Python code.
    """
    global _relay
    with _relay_lock:
        if _relay is None:
            _relay = _SignalRelay()
        _relay.target(stop, on_signal)
    signal.signal(signal.SIGINT, _relay.handler)
    signal.signal(signal.SIGTERM, _relay.handler)


#: How long a service waits for the FIRST sample of an expected input before it warns, s.
#: Until then the source may simply not have started yet (``hexfault up`` starts the
#: simulators last, a robot may be powered on after the edge server): that is logged at INFO.
FIRST_INPUT_GRACE_S = 60.0


class _Expectation:
    """One input the service must keep receiving; see :meth:`ServiceRuntime.expect`."""

    def __init__(self, what: str, within_s: float, first_within_s: float) -> None:
        self.what = what
        self.within_s = within_s
        self.first_within_s = first_within_s
        self.started = self.last = time.monotonic()
        self.silent = False
        self.ever_seen = False
        self.warned_first = False

    def seen(self) -> None:
        """Record that the expected input arrived now."""
        self.last = time.monotonic()
        self.ever_seen = True


class ServiceRuntime(Closing):
    """Shared service machinery bound to one open Zenoh ``session``.

    Args:
        service: service name (``featurizer``, ``stage1``, ...), ``[A-Za-z0-9_-]{1,64}``.
        instance: instance name (robot id or worker name), same rule.
        session: an open ``zenoh.Session`` (the caller owns and closes it after :meth:`close`).
        health_period_s: health publication period, s.
        start: declare the token and start the health thread now.
        stop: use this event as :attr:`stop` (e.g. one whose signal handlers were installed
            before the session was opened, so an early SIGTERM is not lost).
        cpu_dma_latency_us: hold this CPU wake-up latency limit, µs, from :meth:`start` to
            :meth:`close` (:class:`hexfault.runtime.realtime.CpuLatencyHold`); None holds nothing.
            The gauge ``cpu_latency_held`` (1 or 0) then shows in health whether it took effect.
        cpu_affinity: pin every thread of the process to these CPUs at :meth:`start`
            (:func:`hexfault.runtime.realtime.pin_process`); None leaves them free.
        counters: the counters that start at 0 and are always published (default
            :data:`STANDARD_COUNTERS`); ``()`` for a service that counts none of them (the
            router: Zenoh routes in Rust and Python sees none of it), so its health does not
            show counters that are always 0.
    """

    def __init__(
        self,
        service: str,
        instance: str,
        session: zenoh.Session,
        health_period_s: float = 1.0,
        start: bool = True,
        stop: threading.Event | None = None,
        cpu_dma_latency_us: int | None = None,
        cpu_affinity: frozenset[int] | None = None,
        counters: tuple[str, ...] = STANDARD_COUNTERS,
    ) -> None:
        if health_period_s <= 0:
            raise ValueError("health_period_s must be > 0")
        self.service = keys.validate_name(service, "service")
        self.instance = keys.validate_name(instance, "instance")
        self.session = session
        self.health_period_s = float(health_period_s)
        self.stop = stop if stop is not None else threading.Event()
        self.log = logging.getLogger(f"hexfault.{service}")
        self.counters: dict[str, int] = {name: 0 for name in counters}
        self.health_key = keys.health(service, instance)
        self.alive_key = keys.alive(service, instance)
        self._lock = threading.Lock()
        self._state = "starting"
        self._expectations: dict[str, _Expectation] = {}
        self._watchdog_lock = threading.Lock()
        self._tracked: list[Any] = []
        self._closed = False
        self._closing = threading.Event()
        self._token: Any = None
        self._publisher: Any = None
        self._queryable: Any = None
        self._thread: threading.Thread | None = None
        self._bad_input_logged = 0.0
        self.cpu_dma_latency_us = cpu_dma_latency_us
        self._cpu_hold: CpuLatencyHold | None = None
        self.cpu_affinity = cpu_affinity
        # Router link watch (clients): Zenoh reports neither a lost link nor a refused TLS
        # handshake or an expired certificate to the application (zenoh issues 2712, 2720), and
        # puts meanwhile vanish without an error, so the runtime looks for itself.
        self._watch_router = False
        self._link_lost = False
        if start:
            self.start()

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the liveliness token and health publisher; start the health thread."""
        if self._thread is not None:
            return
        if self.cpu_dma_latency_us is not None and self._cpu_hold is None:
            self._cpu_hold = CpuLatencyHold(self.cpu_dma_latency_us)
            self.set("cpu_latency_held", int(self._cpu_hold.held))
        if self.cpu_affinity:
            self.set("cpu_pinned", int(pin_process(self.cpu_affinity)))
        self._publisher = self.session.declare_publisher(
            self.health_key, encoding=Health.encoding()
        )
        self._token = self.session.liveliness().declare_token(self.alive_key)
        # get hexfault/health/<service>/<instance> answers with the current health at once,
        # so tools (hexfault list) need not wait for the next periodic one.
        self._queryable = self.session.declare_queryable(self.health_key, self._on_health_query)
        self._watch_router = self._router_links() > 0  # a client linked to a router
        if self._watch_router:
            self.set("router_links", self._router_links())
        self._state = "ok"
        self._thread = threading.Thread(
            target=self._health_loop, name=f"{self.service}-health", daemon=True
        )
        self._thread.start()
        self.log.info("%s/%s started (health on %s)", self.service, self.instance, self.health_key)

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM set :attr:`stop` (call from the main thread, before :meth:`start`:
        a runtime made with ``start=True`` has declared its liveliness token already, and a
        SIGTERM sent as soon as it is seen would kill the process instead of draining it)."""
        install_signal_handlers(self.stop)

    def track(self, entity: Any) -> Any:
        """Undeclare ``entity`` (subscriber, queryable, publisher...) in :meth:`close`."""
        self._tracked.append(entity)
        return entity

    def close(self) -> None:
        """Undeclare tracked entities, publish a last ``stopped`` health, drop the token.

        Idempotent. Does not close the session (its owner does, after this).
        """
        if self._closed:
            return
        self._closed = True
        self.stop.set()
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for entity in reversed(self._tracked):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._tracked.clear()
        if self._queryable is not None:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()
        if self._publisher is not None:
            self._state = "stopped"
            with contextlib.suppress(Exception):
                self.publish_health()
            with contextlib.suppress(Exception):
                self._publisher.undeclare()
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
        if self._cpu_hold is not None:
            self._cpu_hold.close()
        self.log.info("%s/%s stopped: %s", self.service, self.instance, self.snapshot())

    # -- counters ----------------------------------------------------------------------------
    def incr(self, name: str, n: int = 1) -> None:
        """Add ``n`` to counter ``name`` (created at 0); thread-safe."""
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def set(self, name: str, value: int) -> None:
        """Set gauge ``name`` (e.g. ``queue_depth``) to ``value``; thread-safe."""
        with self._lock:
            self.counters[name] = int(value)

    def snapshot(self) -> dict[str, int]:
        """A consistent copy of the counters."""
        with self._lock:
            return dict(self.counters)

    def bad_input(self, what: str, error: object) -> None:
        """Count one dropped bad input (``dropped_bad_input``) and log it, at most once a second."""
        self.incr("dropped_bad_input")
        now = time.monotonic()
        if now - self._bad_input_logged >= 1.0:
            self._bad_input_logged = now
            self.log.warning(
                "dropped bad input on %s: %s (%d dropped so far)",
                what, error, self.counters.get("dropped_bad_input", 0),
            )

    # -- state and watchdog --------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``degraded`` while a client has no router link, ``starved`` while an expected input
        is silent, else the state set by the service."""
        if self._link_lost:
            return "degraded"
        if any(e.silent for e in list(self._expectations.values())):
            return "starved"
        return self._state

    def _router_links(self) -> int:
        try:
            return len(list(self.session.info.routers_zid()))
        except Exception:  # noqa: BLE001 - a closing session, or a stand-in without info
            return 0

    def check_router_link(self) -> bool:
        """For a client: True while linked to a router. A lost link is one ERROR (router down,
        link cut, TLS handshake or access refused, certificate expired), the counter
        ``router_link_lost`` and state ``degraded`` until it comes back (one INFO)."""
        if not self._watch_router:
            return True
        n = self._router_links()
        self.set("router_links", n)
        if n == 0 and not self._link_lost:
            self._link_lost = True
            self.incr("router_link_lost")
            self.log.error(
                "%s/%s lost its router link (router down, network cut, TLS handshake or "
                "authentication refused, or certificate expired): what it publishes now is "
                "lost until the link returns", self.service, self.instance)
        elif n > 0 and self._link_lost:
            self._link_lost = False
            self.log.info("%s/%s router link back", self.service, self.instance)
        return n > 0

    def set_state(self, state: str) -> None:
        """Set the service's own state (``ok``, ``degraded``, ``stopping``...)."""
        if state not in HEALTH_STATES:
            raise ValueError(f"unknown health state {state!r}; choose from {HEALTH_STATES}")
        self._state = state

    def expect(self, what: str, within_s: float,
               first_within_s: float = FIRST_INPUT_GRACE_S) -> _Expectation:
        """Require input ``what`` at least every ``within_s`` s; call :meth:`seen` on arrival.

        When it goes silent the watchdog logs one ERROR ``no <what> for <within_s> s`` and
        the health state becomes ``starved`` until it arrives again. Before the first sample
        ever arrived, the source may not have started yet: the state is ``starved`` all the
        same, but the silence is logged at INFO (``no <what> for <within_s> s yet: waiting
        for its source``) and only a wait longer than ``first_within_s`` s is a WARNING.
        ``what`` is a phrase naming the input and its key, e.g.
        ``"telemetry on hexfault/r1/telemetry"``.
        """
        if within_s <= 0:
            raise ValueError("within_s must be > 0")
        exp = _Expectation(what, float(within_s), max(float(first_within_s), float(within_s)))
        self._expectations[what] = exp
        return exp

    def seen(self, what: str) -> None:
        """Record that expected input ``what`` arrived now."""
        exp = self._expectations.get(what)
        if exp is not None:
            exp.seen()

    def check_watchdog(self) -> list[str]:
        """Evaluate every expectation now; return the ``what`` of each silent one."""
        # One caller at a time (the health thread and a service's own loop both call this):
        # a flag set by one caller whose log line the other has not written yet must not let
        # the second return as if the silence were already reported.
        with self._watchdog_lock:
            return self._check_watchdog()

    def _check_watchdog(self) -> list[str]:
        now = time.monotonic()
        silent = []
        for exp in list(self._expectations.values()):
            quiet = now - exp.last
            if quiet > exp.within_s:
                silent.append(exp.what)
                if not exp.silent:
                    exp.silent = True
                    if exp.ever_seen:
                        self.log.error("no %s for %.1f s", exp.what, exp.within_s)
                    else:
                        self.log.info("no %s for %.1f s yet: waiting for its source", exp.what,
                                      exp.within_s)
                if (not exp.ever_seen and not exp.warned_first
                        and now - exp.started > exp.first_within_s):
                    exp.warned_first = True
                    self.log.warning("still no %s after %.1f s: is its source running?",
                                     exp.what, exp.first_within_s)
            elif exp.silent:
                exp.silent = False
                self.log.info("%s resumed", exp.what)
        return silent

    # -- health --------------------------------------------------------------------------------
    def health(self) -> Health:
        """The current :class:`Health` message."""
        return Health(
            service=self.service, instance=self.instance, t_ns=time.time_ns(),
            state=self.state, counters=self.snapshot(),
        )

    def _on_health_query(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.health_key, self.health().to_bytes(), encoding=Health.encoding())
        except Exception as exc:  # noqa: BLE001 - a query must never stop the service
            self.log.debug("health query not answered: %s", exc)
        finally:
            query.drop()

    def publish_health(self) -> None:
        """Publish one health message now."""
        if self._publisher is not None:
            self._publisher.put(self.health().to_bytes())

    def _health_loop(self) -> None:
        # Watchdog checks run more often than health so a silence is reported promptly.
        step = min(self.health_period_s, 0.25)
        next_health = time.monotonic()
        while not self._closing.is_set():
            self.check_watchdog()
            self.check_router_link()
            now = time.monotonic()
            if now >= next_health:
                try:
                    self.publish_health()
                except Exception as exc:  # a failing put must not kill the health thread
                    self.log.warning("health publication failed: %s", exc)
                next_health = now + self.health_period_s
            self._closing.wait(step)
