"""MAVLink 2 telemetry of a walking robot: the message layout and the reader (pymavlink).

The simulator sends with :mod:`hexfault.simulator.mavlink_out`; the featurizer reads with
:class:`TelemetryReader`.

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

import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hexfault.closing import Closing
from hexfault.errors import ConfigError, DataFormatError
from hexfault.telemetry import TelemetrySample

# MAVLink 2 framing: pymavlink decides at import time.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

DIALECT = "common"
GAIT_PHASE_NAME = "gait_ph"
"""NAMED_VALUE_FLOAT name of the gait phase (MAVLink names are at most 10 characters)."""
COMPONENT_ID = 1
MAV_TYPE = int(getattr(mavutil.mavlink, "MAV_TYPE_GROUND_QUADRUPED", 10))
_SAMPLE_TYPES = ("ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT", "HEARTBEAT")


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
