"""``hexfault sim``: walk one simulated hexapod live and send its MAVLink 2 telemetry."""

from __future__ import annotations

import logging
import sys
import threading

from hexfault.runtime.service import install_signal_handlers
from hexfault.simulator.config import SimConfig
from hexfault.simulator.live import JsonlTruthWriter, run_live
from hexfault.simulator.mavlink_out import MavlinkSender

log = logging.getLogger("hexfault.simulator")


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
                           baud=config.baud, signing_key=key) as sender:
            what = ("none" if fault is None else
                    f"{fault.mode} joint {'+'.join(map(str, fault.joints))}@{fault.onset_s}s")
            log.info(
                "robot %s (system %d): %s at %g Hz, speed %g, fault %s",
                cfg.robot, config.system_id, config.mavlink or "-", cfg.rate_hz, cfg.speed, what,
            )  # fmt: skip
            stats = run_live(cfg, stop, sender.send_sample, truth, heartbeat=sender.heartbeat)
            sent = sender.packets_sent
            errors = sender.send_errors
    finally:
        if truth is not None:
            truth.close()
    print(
        f"sim {cfg.robot}: {stats.samples} samples, {stats.sim_time_s:.2f} s simulated in "
        f"{stats.wall_time_s:.2f} s, {sent} packets ({errors} send errors), "
        f"{stats.late_ticks} late ticks",
        file=sys.stderr,
    )
    return 0
