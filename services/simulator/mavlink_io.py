"""MAVLink 2 telemetry of a walking robot: sender, ``.tlog`` writer and reader (pymavlink).

Messages (MAVLink ``common`` dialect), all from one system id (the robot), component 1:

=================== ========= ================================================================
HEARTBEAT           1 Hz      ``type`` = MAV_TYPE_GROUND_QUADRUPED (46, the nearest to a
                              hexapod), ``autopilot`` = MAV_AUTOPILOT_INVALID
NAMED_VALUE_FLOAT   rate      ``name`` = ``gait_ph``: gait phase in [0, 1) of tripod A, cycles
ATTITUDE            rate      roll, pitch, yaw (rad, NED/FRD), rollspeed, pitchspeed, yawspeed
                              (rad/s)
LOCAL_POSITION_NED  rate      x north, y east, z down (m); vx, vy, vz (m/s)
=================== ========= ================================================================

The three per-sample messages carry the same ``time_boot_ms`` (the sample time, ms) and are sent
in that order. A reader pairs ATTITUDE and LOCAL_POSITION_NED of the same ``time_boot_ms`` into
one :class:`hexfault.telemetry.TelemetrySample` (``t = time_boot_ms / 1000`` s) and takes the
gait phase of the same time, else NaN. Positions map to the paper frame with
:func:`hexfault.telemetry.ned_to_paper`: ``X = x_north``, ``Y = -z_down`` (up), ``Z = y_east``.

Ground truth (which joint is faulty) is never sent in MAVLink; see :mod:`hexfault.simulator.live`.

A ``.tlog`` is the MAVProxy/QGroundControl format: for every packet an 8-byte big-endian
timestamp (µs since the Unix epoch, wall clock at sending) followed by the raw packet bytes.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from hexfault.closing import Closing
from hexfault.errors import ConfigError, DataFormatError
from hexfault.telemetry import TelemetrySample

# MAVLink 2 framing: pymavlink decides at import time.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

log = logging.getLogger("hexfault.simulator.mavlink")

DIALECT = "common"
GAIT_PHASE_NAME = "gait_ph"
"""NAMED_VALUE_FLOAT name of the gait phase (MAVLink names are at most 10 characters)."""
COMPONENT_ID = 1
MAV_TYPE = int(getattr(mavutil.mavlink, "MAV_TYPE_GROUND_QUADRUPED", 10))
_SAMPLE_TYPES = ("ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT", "HEARTBEAT")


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
    """

    def __init__(
        self,
        url: str | None,
        system_id: int = 1,
        tlog: str | Path | None = None,
        baud: int = 115200,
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


class _Pending:
    __slots__ = ("att", "lpn", "phase", "seq")

    def __init__(self) -> None:
        self.att: Any = None
        self.lpn: Any = None
        self.phase: tuple[int, float] | None = None
        self.seq = 0


class TelemetryReader(Closing):
    """Read :class:`TelemetrySample`\\ s from MAVLink: UDP, serial, or a ``.tlog`` file.

    Args:
        url: ``udpin:127.0.0.1:14550``, a serial device (``/dev/ttyUSB0``), or a ``.tlog`` path.
        robot: robot id for the samples; ``None`` -> ``robot<system id>``.
        system_id: only accept this MAVLink system id (``None``: any; several robots on one
            link then yield interleaved samples, each with its own robot id and ``seq``).
        baud: serial baud rate.

    ``counters``: ``messages``, ``bad_data`` (undecodable bytes, skipped), ``samples``,
    ``unpaired`` (an ATTITUDE or LOCAL_POSITION_NED whose partner never came).
    """

    def __init__(
        self,
        url: str,
        robot: str | None = None,
        *,
        system_id: int | None = None,
        baud: int = 115200,
    ) -> None:
        self.url = url
        self.robot = robot
        self.system_id = system_id
        self.is_file = not (
            url.startswith(("udp", "tcp")) or url.startswith("/dev/") or url.startswith("COM")
        )
        if self.is_file and not Path(url).is_file():
            raise DataFormatError(f"telemetry source {url!r}: no such file")
        try:
            self._conn: Any = mavutil.mavlink_connection(
                url, baud=baud, dialect=DIALECT, robust_parsing=True
            )
        except Exception as exc:
            raise ConfigError(f"cannot open MAVLink source {url!r}: {exc}") from exc
        self._pending: dict[int, _Pending] = {}
        self.counters: dict[str, int] = {"messages": 0, "bad_data": 0, "samples": 0, "unpaired": 0}
        self.eof = False
        self._closed = False

    def _robot_id(self, sysid: int) -> str:
        return self.robot if self.robot is not None else f"robot{sysid}"

    def _handle(self, msg: Any) -> TelemetrySample | None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["bad_data"] += 1
            return None
        self.counters["messages"] += 1
        if mtype not in _SAMPLE_TYPES or mtype == "HEARTBEAT":
            return None
        sysid = int(msg.get_srcSystem())
        if self.system_id is not None and sysid != self.system_id:
            return None
        p = self._pending.setdefault(sysid, _Pending())
        if mtype == "NAMED_VALUE_FLOAT":
            name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else msg.name
            if name.rstrip("\x00") == GAIT_PHASE_NAME:
                p.phase = (int(msg.time_boot_ms), float(msg.value))
            return None
        if mtype == "ATTITUDE":
            if p.att is not None:
                self.counters["unpaired"] += 1
            p.att = msg
        else:
            if p.lpn is not None:
                self.counters["unpaired"] += 1
            p.lpn = msg
        if p.att is None or p.lpn is None:
            return None
        if p.att.time_boot_ms != p.lpn.time_boot_ms:
            # Keep the newer one and wait for its partner.
            self.counters["unpaired"] += 1
            if p.att.time_boot_ms < p.lpn.time_boot_ms:
                p.att = None
            else:
                p.lpn = None
            return None
        a, q = p.att, p.lpn
        p.att = p.lpn = None
        ms = int(a.time_boot_ms)
        phase = p.phase[1] if p.phase is not None and p.phase[0] == ms else math.nan
        sample = TelemetrySample(
            robot=self._robot_id(sysid),
            t=ms / 1000.0,
            seq=p.seq,
            x=float(q.x),
            y=float(q.y),
            z=float(q.z),
            vx=float(q.vx),
            vy=float(q.vy),
            vz=float(q.vz),
            roll=float(a.roll),
            pitch=float(a.pitch),
            yaw=float(a.yaw),
            rollspeed=float(a.rollspeed),
            pitchspeed=float(a.pitchspeed),
            yawspeed=float(a.yawspeed),
            gait_phase=phase,
        )
        p.seq += 1
        self.counters["samples"] += 1
        return sample

    def read(self, timeout_s: float = 1.0) -> TelemetrySample | None:
        """The next sample, or ``None`` after ``timeout_s`` (s) without one or at end of file."""
        if self._closed:
            return None
        deadline = time.monotonic() + timeout_s
        while True:
            if self.is_file:
                msg = self._conn.recv_match(blocking=False)
                if msg is None:
                    self.eof = True
                    return None
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                msg = self._conn.recv_match(blocking=True, timeout=remaining)
                if msg is None:
                    return None
            sample = self._handle(msg)
            if sample is not None:
                return sample

    def __iter__(self) -> Iterator[TelemetrySample]:
        """Every sample of a file; on a live link, samples until ``close()``."""
        while not self._closed:
            s = self.read(1.0)
            if s is None:
                if self.is_file:
                    return
                continue
            yield s

    def close(self) -> None:
        """Close the source (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.close()
        except OSError:
            pass
