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

Hardening (the featurizer's MAVLink port is an input from the network): a reader can accept
one system id (``system_id``, or ``one_system``: the first one heard) and one component id,
and with ``signing_key`` only MAVLink 2 frames signed with that 32-byte key (pymavlink's
signing, which also rejects replayed signature timestamps). Every rejected packet is counted
in ``counters`` and reported to ``on_reject(reason, detail)`` with one of :data:`REJECT_REASONS`.
"""

from __future__ import annotations

import collections
import math
import os
import select
import time
from collections.abc import Callable, Iterator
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
SIGNING_KEY_BYTES = 32
#: Why a packet was rejected (counter ``mavlink_<reason>``).
REJECT_REASONS: tuple[str, ...] = ("undecodable", "crc", "signature", "truncated",
                                   "system_id", "component_id")


def load_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 64 hex digits (what :func:`write_signing_key`
    writes) or 32 raw bytes."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"MAVLink signing key {path}: {exc}") from exc
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode()) if len(text) == 2 * SIGNING_KEY_BYTES else data
    except (UnicodeDecodeError, ValueError):
        key = data
    if len(key) != SIGNING_KEY_BYTES:
        raise ConfigError(f"MAVLink signing key {path}: need {SIGNING_KEY_BYTES} bytes "
                          "(64 hex digits)")
    return key


def write_signing_key(path: str | Path, seed: int | None = None) -> bytes:
    """Write a new signing key (64 hex digits, mode 0600) and return it. ``seed`` only for
    tests: a real key comes from the OS's random source."""
    import random
    import secrets

    key = (random.Random(seed).randbytes(SIGNING_KEY_BYTES) if seed is not None
           else secrets.token_bytes(SIGNING_KEY_BYTES))
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, key.hex().encode() + b"\n")
    finally:
        os.close(fd)
    return key


_MISSING = object()


def _guard_signature_timestamps(mav: Any) -> None:
    """Make a wrongly signed frame unable to move the replay-protection timestamp.

    pymavlink's ``check_signature`` (2.4.x) records a frame's signing timestamp for its stream
    *before* checking the signature, so one forged frame with a high timestamp makes every
    later real frame look like a replay: the robot is locked out for good (observed in
    tests/security/test_mavlink_input.py). Here a failed check puts the old timestamp back.
    """
    original = mav.check_signature

    def check(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = (msgbuf[-13], src_system, src_component)
        stamps = mav.signing.stream_timestamps
        before = stamps.get(key, _MISSING)
        ok = bool(original(msgbuf, src_system, src_component))
        if not ok:
            if before is _MISSING:
                stamps.pop(key, None)
            else:
                stamps[key] = before
        return ok

    mav.check_signature = check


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
        one_system: with ``system_id`` None, accept only the first system id heard.
        component_id: only accept this component id (None: any).
        signing_key: accept only MAVLink 2 frames signed with this key (32 bytes).
        on_reject: called as ``on_reject(reason, detail)`` for every rejected packet.

    ``counters``: ``messages``, ``bad_data`` (undecodable bytes, skipped), ``samples``,
    ``unpaired`` (an ATTITUDE or LOCAL_POSITION_NED whose partner never came), and
    ``mavlink_<reason>`` per rejected packet (:data:`REJECT_REASONS`).
    """

    def __init__(
        self,
        url: str,
        robot: str | None = None,
        *,
        system_id: int | None = None,
        baud: int = 115200,
        one_system: bool = False,
        component_id: int | None = None,
        signing_key: bytes | None = None,
        on_reject: Callable[[str, str], None] | None = None,
    ) -> None:
        self.url = url
        self.robot = robot
        self.system_id = system_id
        self.one_system = one_system
        self.component_id = component_id
        self.on_reject = on_reject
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
        if signing_key is not None:
            if len(signing_key) != SIGNING_KEY_BYTES:
                raise ConfigError(f"MAVLink signing key must be {SIGNING_KEY_BYTES} bytes")
            # No allow_unsigned_callback: unsigned and wrongly signed frames are refused.
            self._conn.setup_signing(signing_key, sign_outgoing=False)
            _guard_signature_timestamps(self._conn.mav)
        self._pending: dict[int, _Pending] = {}
        self.counters: dict[str, int] = {"messages": 0, "bad_data": 0, "samples": 0, "unpaired": 0}
        for reason in REJECT_REASONS:
            self.counters[f"mavlink_{reason}"] = 0
        self.eof = False
        self._closed = False
        # UDP: every datagram is parsed on its own (see _udp_messages).
        self._udp = url.startswith("udp")
        self._queue: collections.deque[Any] = collections.deque()

    def _robot_id(self, sysid: int) -> str:
        return self.robot if self.robot is not None else f"robot{sysid}"

    def _reject(self, reason: str, detail: str) -> None:
        self.counters[f"mavlink_{reason}"] += 1
        if self.on_reject is not None:
            self.on_reject(reason, detail)

    def _handle(self, msg: Any) -> TelemetrySample | None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["bad_data"] += 1
            why = str(getattr(msg, "reason", ""))
            low = why.lower()
            reason = ("signature" if "signature" in low else "crc" if "crc" in low
                      else "undecodable")
            self._reject(reason, why[:120])
            return None
        self.counters["messages"] += 1
        sysid = int(msg.get_srcSystem())
        if self.system_id is None and self.one_system:
            self.system_id = sysid  # the first system heard is the robot's autopilot
        if self.system_id is not None and sysid != self.system_id:
            self._reject("system_id", f"system id {sysid}, expected {self.system_id}")
            return None
        compid = int(msg.get_srcComponent())
        if self.component_id is not None and compid != self.component_id:
            self._reject("component_id", f"component id {compid}, expected "
                         f"{self.component_id}")
            return None
        if mtype not in _SAMPLE_TYPES or mtype == "HEARTBEAT":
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

    def _udp_messages(self, timeout_s: float) -> None:
        """Receive one datagram and queue its messages, parsed on their own.

        pymavlink keeps an incomplete packet's bytes and prepends them to the next datagram,
        so one truncated datagram corrupts the next real packet and a stream of them starves
        the robot. A datagram is a unit on UDP: whatever is left unparsed at its end is
        dropped (``truncated``), and a run of undecodable bytes counts once per datagram.
        """
        r, _, _ = select.select([self._conn.port], [], [], max(timeout_s, 0.0))
        if not r:
            return
        data = self._conn.recv()
        if not data:
            return
        mav = self._conn.mav
        try:
            msgs = mav.parse_buffer(bytearray(data)) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises MAVError and friends
            msgs = []
            self.counters["bad_data"] += 1
            self._reject("undecodable", str(exc)[:120])
        left = mav.buf_len()
        if left:
            mav.buf = bytearray()
            mav.buf_index = 0
            self._reject("truncated", f"{left} bytes of an incomplete packet end a datagram")
        bad = False
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                if bad:
                    self.counters["bad_data"] += 1
                    continue  # the same run of junk: already rejected once
                bad = True
            else:
                bad = False
            self._queue.append(m)

    def read(self, timeout_s: float = 1.0) -> TelemetrySample | None:
        """The next sample, or ``None`` after ``timeout_s`` (s) without one or at end of file."""
        if self._closed:
            return None
        deadline = time.monotonic() + timeout_s
        while True:
            if self._udp:
                while not self._queue:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or self._closed:
                        return None
                    try:
                        self._udp_messages(min(remaining, 0.2))
                    except (OSError, ValueError):  # closed under us
                        if self._closed:
                            return None
                        raise
                msg = self._queue.popleft()
            elif self.is_file:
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
