"""``hexfault sim``: walk one simulated hexapod live and send its MAVLink 2 telemetry."""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
from collections.abc import Callable, Iterator

from hexfault.runtime.service import install_signal_handlers
from hexfault.simulator.config import SimConfig
from hexfault.simulator.live import JsonlTruthWriter, TruthRecord, run_live
from hexfault.simulator.mavlink_out import MavlinkSender

log = logging.getLogger("hexfault.simulator")


@contextlib.contextmanager
def _zenoh_truth(endpoints: list[str] | None, robot: str) -> Iterator[
        Callable[[TruthRecord], None] | None]:
    """A truth sink publishing :class:`~hexfault.runtime.messages.Truth` on
    ``hexfault/<robot>/truth`` through ``endpoints`` (None: no sink)."""
    if not endpoints:
        yield None
        return
    from hexfault.runtime import keys, zconf
    from hexfault.runtime.messages import Truth

    key = keys.truth(robot)
    opts = zconf.ZenohOptions(connect=list(endpoints), connect_timeout_s=10.0)
    with zconf.open_session(opts.to_config()) as session:
        pub = session.declare_publisher(key, encoding=Truth.encoding())
        log.info("publishing ground truth on %s", key)

        def put(rec: TruthRecord) -> None:
            pub.put(Truth(robot=rec.robot, t=rec.t, label=rec.label, fault_mode=rec.fault_mode,
                          onset=rec.onset).to_bytes())

        try:
            yield put
        finally:
            pub.undeclare()


def main(config: SimConfig) -> int:
    """Run until SIGINT/SIGTERM or the configured duration; returns the exit code (0)."""
    config.validate()  # before opening anything
    cfg = config.live
    fault = cfg.run.fault
    stop = threading.Event()
    install_signal_handlers(stop)
    truth = JsonlTruthWriter(config.truth) if config.truth else None
    try:
        key = None
        if config.signing_key is not None:
            from hexfault.runtime.mavlink import load_signing_key

            key = load_signing_key(config.signing_key)
        with MavlinkSender(config.mavlink, config.system_id, config.tlog,
                           baud=config.baud, signing_key=key) as sender, \
                _zenoh_truth(config.truth_zenoh, cfg.robot) as zenoh_truth:
            sinks = [s for s in (truth, zenoh_truth) if s is not None]

            def truth_sink(rec: TruthRecord) -> None:
                for sink in sinks:
                    sink(rec)

            what = ("none" if fault is None else
                    f"{fault.mode} joint {'+'.join(map(str, fault.joints))}@{fault.onset_s}s")
            log.info(
                "robot %s (system %d): %s at %g Hz, speed %g, fault %s",
                cfg.robot, config.system_id, config.mavlink or "-", cfg.rate_hz, cfg.speed, what,
            )  # fmt: skip
            stats = run_live(cfg, stop, sender.send_sample, truth_sink if sinks else None,
                             heartbeat=sender.heartbeat)
            sent = sender.packets_sent
            errors = sender.send_errors
    finally:
        if truth is not None:
            truth.close()
    print(
        f"sim {cfg.robot}: {stats.samples} samples, {stats.sim_time_s:.2f} s simulated in "
        f"{stats.wall_time_s:.2f} s, {sent} packets ({errors} send errors), "
        f"{stats.late_ticks} late ticks"
        + (f", rough field moved {stats.terrain_shifts}x" if cfg.run.endless else ""),
        file=sys.stderr,
    )
    return 0
