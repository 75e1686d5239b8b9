"""MAVLink 2 out of the simulator: the live sender and the ``.tlog`` writer.

The message layout is :mod:`hexfault.runtime.mavlink`'s (which also reads it back).
"""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from pathlib import Path
from typing import Any, BinaryIO

from hexfault.closing import Closing
from hexfault.errors import ConfigError
from hexfault.telemetry import TelemetrySample

# MAVLink 2 framing: pymavlink decides at import time.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from hexfault.runtime.mavlink import (  # noqa: E402
    COMPONENT_ID,
    DIALECT,
    GAIT_PHASE_NAME,
    MAV_TYPE,
)

log = logging.getLogger("hexfault.simulator.mavlink")


def _encoder(system_id: int) -> Any:
    return mavutil.mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)


class TlogWriter(Closing):
    """Append MAVLink packets to a ``.tlog`` (8-byte big-endian µs timestamp + raw packet)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.packets = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        """Write one packet stamped ``t_us`` (µs since the epoch; default: now)."""
        if self._f is None:
            raise ConfigError(f"tlog {self.path} is closed")
        stamp = int(time.time() * 1e6) if t_us is None else int(t_us)
        self._f.write(struct.pack(">Q", stamp) + bytes(packet))
        self.packets += 1

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._f is not None:
            self._f.close()
            self._f = None


class MavlinkSender(Closing):
    """Send telemetry samples as MAVLink 2 to a pymavlink URL and/or a ``.tlog``.

    Args:
        url: pymavlink connection string such as ``udpout:127.0.0.1:14550`` or a serial device
            (``/dev/ttyUSB0`` with ``baud``), or ``None`` to only write the tlog.
        system_id: MAVLink system id of the robot (1..255).
        tlog: optional ``.tlog`` path written alongside.
        signing_key: sign every frame with this MAVLink 2 key (32 bytes); None: unsigned.
    """

    def __init__(
        self,
        url: str | None,
        system_id: int = 1,
        tlog: str | Path | None = None,
        baud: int = 115200,
        signing_key: bytes | None = None,
    ) -> None:
        if not 1 <= int(system_id) <= 255:
            raise ConfigError(f"MAVLink system id must be 1..255, got {system_id}")
        if url is None and tlog is None:
            raise ConfigError("MavlinkSender needs a url, a tlog, or both")
        self.system_id = int(system_id)
        self._conn: Any = None
        if url is not None:
            try:
                self._conn = mavutil.mavlink_connection(
                    url,
                    baud=baud,
                    source_system=self.system_id,
                    source_component=COMPONENT_ID,
                    dialect=DIALECT,
                )
            except Exception as exc:  # pymavlink raises bare OSErrors/ValueErrors
                raise ConfigError(f"cannot open MAVLink connection {url!r}: {exc}") from exc
        self._mav = _encoder(self.system_id)
        if signing_key is not None:
            sig = self._mav.signing
            sig.secret_key = bytes(signing_key)
            sig.sign_outgoing = True
            sig.link_id = 0
            # 10 µs units since 2015-01-01, as pymavlink's setup_signing: must only grow.
            sig.timestamp = int((time.time() - 1420070400) * 100_000)
        self._tlog = TlogWriter(tlog) if tlog is not None else None
        self.packets_sent = 0
        self.send_errors = 0
        self._closed = False

    def _emit(self, msg: Any) -> None:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        if self._conn is not None:
            try:
                self._conn.write(buf)
            except OSError as exc:
                # UDP to a port nobody listens on can fail transiently (ICMP refused): count it,
                # keep walking.
                self.send_errors += 1
                if self.send_errors == 1:
                    log.warning("MAVLink send failed (%s); counting further failures", exc)
        if self._tlog is not None:
            self._tlog.write(buf)
        self.packets_sent += 1

    def heartbeat(self) -> None:
        """Send one HEARTBEAT."""
        self._emit(
            self._mav.heartbeat_encode(
                MAV_TYPE,
                mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
        )

    def send_sample(self, s: TelemetrySample) -> None:
        """Send gait phase (if known), ATTITUDE and LOCAL_POSITION_NED of one sample."""
        ms = int(round(s.t * 1000.0)) & 0xFFFFFFFF
        if math.isfinite(s.gait_phase):
            self._emit(
                self._mav.named_value_float_encode(ms, GAIT_PHASE_NAME.encode(), s.gait_phase)
            )
        self._emit(
            self._mav.attitude_encode(
                ms, s.roll, s.pitch, s.yaw, s.rollspeed, s.pitchspeed, s.yawspeed
            )
        )
        self._emit(self._mav.local_position_ned_encode(ms, s.x, s.y, s.z, s.vx, s.vy, s.vz))

    def close(self) -> None:
        """Close the link and the tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
        if self._tlog is not None:
            self._tlog.close()

