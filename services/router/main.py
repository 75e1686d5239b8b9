"""The hexfault Zenoh router: a Python session in router mode (no separate binary needed).

Robots and edge workers connect to it in client mode. Its health carries no traffic counters
(Zenoh routes in Rust and tells Python nothing of it): only the CPU gauges when asked for.
Routers link into a mesh by connecting to each other (``--connect tcp/<other-router>:7447``);
see ``docs/deploy.md``.
"""

from __future__ import annotations

import dataclasses
import logging
import threading

from hexfault.router.config import RouterConfig
from hexfault.runtime import keys, zconf
from hexfault.runtime.service import ServiceRuntime, install_signal_handlers

log = logging.getLogger("hexfault.router")


def main(config: RouterConfig) -> int:
    """Run the router until SIGINT/SIGTERM; returns the exit code (0 on a clean stop)."""
    keys.validate_name(config.name, "router name")
    # Always a router, whatever mode the options (or their file) name.
    zc = dataclasses.replace(config.zenoh, mode="router").to_config()
    eps = zconf.endpoints_of(zc)
    # Handlers first: a SIGTERM that arrives while the session opens still stops us cleanly.
    stop = threading.Event()
    install_signal_handlers(stop)
    with zconf.open_session(zc) as session:
        with ServiceRuntime("router", config.name, session, config.health_period_s,
                            stop=stop, cpu_dma_latency_us=config.cpu_dma_latency_us,
                            cpu_affinity=config.cpu_affinity, counters=()) as rt:
            # No traffic counters: the routing happens inside Zenoh, which reports nothing to
            # Python; an empty map says so instead of zeros that look like "nothing routed".
            # "listening" is printed to stderr once the session is open: tests and `hexfault up`
            # wait for the TCP port instead of parsing logs.
            log.info("router %s listening on %s, linked to %s", config.name,
                     ", ".join(eps["listen"]), ", ".join(eps["connect"]) or "nothing")
            while not rt.stop.wait(0.5):
                pass
    return 0
