"""MuJoCo simulation of the hexapod with injected joint faults.

Timing: physics at :data:`PHYSICS_DT_S` (2 ms), joint targets updated every
:data:`CONTROL_STEPS` physics steps (10 ms), telemetry every ``telemetry_period_ms`` (20 ms =
50 Hz by default). The robot stands and ramps its gait up for ``settle_s`` before telemetry
time 0, so every run starts from a steady walk.

World frame of the model: x = north, y = west, z = up (m). Telemetry is reported the way a
MAVLink autopilot does: LOCAL_POSITION_NED (x north, y east, z down) and ATTITUDE (roll, pitch,
yaw of the body's forward-right-down axes in NED). Noise is added per sample and the values are
rounded to float32, as MAVLink carries them, so offline datasets see exactly what a live
consumer decodes.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from hexfault.errors import ConfigError
from hexfault.simulator.gait import Gait, GaitParams
from hexfault.vocab import HEALTHY, N_JOINTS

MODEL_PATH = Path(__file__).with_name("hexapod.xml")
PHYSICS_DT_S = 0.002
CONTROL_STEPS = 5
FAULT_MODES: tuple[str, ...] = ("locked", "passive", "weak", "double", "short-tibia")
"""Every fault the simulator can inject (see :class:`FaultSpec`)."""
TRAINED_FAULT_MODE = "locked"
"""The paper's fault (a paused motor): the one the 19 classes are defined on."""
UNSEEN_FAULT_MODES: tuple[str, ...] = ("passive", "weak", "double", "short-tibia")
"""The modes a model trained on ``locked`` faults never saw: for open-set evaluation."""
DOUBLE = "double"
SHORT_TIBIA = "short-tibia"
TIBIA_SEGMENT = 2


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault.

    Attributes:
        joint: 0..17 (joint ``j`` = leg ``j // 3``, segment ``j % 3``); for ``short-tibia``
            the tibia joint of the leg whose tibia is shortened (``j % 3 == 2``).
        onset_s: telemetry time of onset, s (0 = from the start, as in the paper's data).
        mode: ``locked`` (motor paused: the joint holds its angle at onset), ``passive`` (no
            torque: it swings freely), ``weak`` (gain scaled by ``strength``), ``double``
            (``joint`` and ``second_joint`` both locked at once) or ``short-tibia`` (the leg's
            tibia link and foot are shortened to ``tibia_scale`` of their length; its motors
            keep working).
        strength: gain fraction for ``weak`` (0..1).
        second_joint: the other locked joint of ``double`` (0..17, not ``joint``); None for
            every other mode.
        tibia_scale: remaining tibia length for ``short-tibia``, as a fraction (0, 1).
    """

    joint: int
    onset_s: float = 0.0
    mode: str = "locked"
    strength: float = 0.25
    second_joint: int | None = None
    tibia_scale: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.joint < N_JOINTS:
            raise ConfigError(f"fault joint must be 0..17, got {self.joint}")
        if self.mode not in FAULT_MODES:
            raise ConfigError(f"fault mode must be one of {', '.join(FAULT_MODES)}: {self.mode!r}")
        if not (self.onset_s >= 0 and math.isfinite(self.onset_s)):
            raise ConfigError(f"fault onset must be a finite time >= 0 s, got {self.onset_s}")
        if not 0.0 <= self.strength <= 1.0:
            raise ConfigError(f"weak fault strength must be in [0, 1], got {self.strength}")
        if self.mode == DOUBLE:
            j2 = self.second_joint
            if j2 is None or not 0 <= j2 < N_JOINTS or j2 == self.joint:
                raise ConfigError(
                    f"a double fault needs a second joint 0..17 other than {self.joint} "
                    f"(e.g. --fault {self.joint}+{(self.joint + 6) % N_JOINTS}), got {j2}"
                )
        elif self.second_joint is not None:
            raise ConfigError(
                f"two joints ({self.joint}+{self.second_joint}) is the double mode (both "
                f"locked), not {self.mode!r}"
            )
        if self.mode == SHORT_TIBIA and self.joint % 3 != TIBIA_SEGMENT:
            tibias = ", ".join(str(3 * leg + TIBIA_SEGMENT) for leg in range(N_JOINTS // 3))
            raise ConfigError(
                f"short-tibia shortens a leg's tibia: give that leg's tibia joint ({tibias}), "
                f"got joint {self.joint} (leg {self.joint // 3}: joint "
                f"{3 * (self.joint // 3) + TIBIA_SEGMENT})"
            )
        if not 0.0 < self.tibia_scale < 1.0:
            raise ConfigError(f"tibia scale must be in (0, 1), got {self.tibia_scale}")

    @property
    def joints(self) -> tuple[int, ...]:
        """The joints the fault is on: one, or two for ``double`` (in the order given)."""
        return (self.joint,) if self.second_joint is None else (self.joint, self.second_joint)

    @property
    def legs(self) -> tuple[int, ...]:
        """The legs the fault is on (``joint // 3``), ascending, without repeats."""
        return tuple(sorted({j // 3 for j in self.joints}))


@dataclass(frozen=True)
class NoiseParams:
    """Sensor noise, Gaussian standard deviations per telemetry sample."""

    position_m: float = 0.005
    velocity_mps: float = 0.01
    attitude_rad: float = math.radians(0.5)
    rate_radps: float = 0.01


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines one simulated run (same config -> same telemetry).

    Attributes:
        seed: seed of the run's noise and terrain.
        gait: gait parameters.
        gait_phase0: gait phase at simulation start, cycles.
        heading_rad: initial heading, rad, counter-clockwise from north (world x).
        start_xy: initial (north, west) position, m.
        terrain: ``flat`` or ``rough``.
        endless: with ``rough``, a periodic height field that moves a period ahead of the
            robot, so a run of any length stays on rough ground (live runs). False (the
            data sets): the fixed 24 x 24 m field, the same bumps as before for a seed.
        bump_height_m: peak-to-peak height of rough terrain, m.
        friction: sliding friction coefficient of feet and ground.
        payload_kg: extra mass on the body, kg.
        noise: sensor noise.
        fault: the injected fault, or ``None`` for a healthy run.
        telemetry_period_ms: telemetry period, ms (20 = 50 Hz).
        settle_s: standing + gait ramp-up before telemetry time 0, s.
    """

    seed: int = 0
    gait: GaitParams = field(default_factory=GaitParams)
    gait_phase0: float = 0.0
    heading_rad: float = 0.0
    start_xy: tuple[float, float] = (0.0, 0.0)
    terrain: str = "flat"
    endless: bool = False
    bump_height_m: float = 0.03
    friction: float = 1.0
    payload_kg: float = 0.0
    noise: NoiseParams = field(default_factory=NoiseParams)
    fault: FaultSpec | None = None
    telemetry_period_ms: int = 20
    settle_s: float = 1.0

    def __post_init__(self) -> None:
        if self.terrain not in ("flat", "rough"):
            raise ConfigError(f"terrain must be 'flat' or 'rough', got {self.terrain!r}")
        if self.endless and self.terrain != "rough":
            raise ConfigError("endless applies to rough terrain only (flat ground has no edge)")
        if self.telemetry_period_ms <= 0 or (self.telemetry_period_ms * 1000) % 2000:
            raise ConfigError(
                "telemetry period must be a positive multiple of 2 ms (the physics step), "
                f"got {self.telemetry_period_ms} ms"
            )


@dataclass
class RawTick:
    """Ground-truth body state at one telemetry tick (model world frame, before noise)."""

    t_ms: int
    qpos7: np.ndarray
    qvel6: np.ndarray
    gait_phase: float
    label: int


TERRAIN_COARSE_CELLS = 8
"""Fine height-field cells per random coarse cell (about 0.48 m at 6 cm cells)."""
ENDLESS_PERIOD_CELLS = 200
"""Period of the endless field, cells (12 m at 6 cm; the 401-sample field holds two)."""


def _terrain(rng: np.random.Generator, nrow: int, ncol: int,
             period: int | None = None) -> np.ndarray:
    """Random smooth bumps in [0, 1] on an ``nrow x ncol`` grid (about 0.3 m wide).

    ``period`` (cells): the bumps repeat every ``period`` samples along both axes (drawn on a
    ``period x period`` tile with wrap-around smoothing, then tiled), which lets the field move
    by whole periods under a walking robot without changing the ground under its feet.
    """
    from scipy.ndimage import gaussian_filter, zoom

    if period is None:
        coarse = rng.random((nrow // TERRAIN_COARSE_CELLS + 2, ncol // TERRAIN_COARSE_CELLS + 2))
        fine = zoom(coarse, TERRAIN_COARSE_CELLS, order=3)[:nrow, :ncol]
        fine = gaussian_filter(fine, 1.5)
    else:
        if period % TERRAIN_COARSE_CELLS or period < 2 * TERRAIN_COARSE_CELLS:
            raise ConfigError(f"terrain period must be a multiple of {TERRAIN_COARSE_CELLS} "
                              f"cells, at least {2 * TERRAIN_COARSE_CELLS}; got {period}")
        n = period // TERRAIN_COARSE_CELLS
        tile = zoom(rng.random((n, n)), TERRAIN_COARSE_CELLS, order=3, mode="grid-wrap",
                    grid_mode=True)
        tile = gaussian_filter(tile, 1.5, mode="wrap")
        fine = tile[np.ix_(np.arange(nrow) % period, np.arange(ncol) % period)]
    fine -= fine.min()
    peak = fine.max()
    return fine / peak if peak > 0 else fine


_FLOOR_ON = 'name="floor" type="plane" size="15 15 0.1" contype="1" conaffinity="2"'
_ROUGH_OFF = 'hfield="terrain" pos="0 0 -0.02" contype="0"\n          conaffinity="0"'


def _load_model(model_xml: Path, terrain: str) -> mujoco.MjModel:
    """Compile the model with the ground of ``terrain`` switched on.

    The choice is made in the XML, before compiling: MuJoCo leaves a geom that compiles with
    ``contype = conaffinity = 0`` out of collision detection for good, so switching the height
    field on later (through ``geom_contype``) silently gives a robot falling through the ground.
    """
    xml = Path(model_xml).read_text(encoding="utf-8")
    if terrain == "rough":
        if _FLOOR_ON not in xml or _ROUGH_OFF not in xml:
            raise ConfigError(f"{model_xml}: cannot find the floor/height-field geoms to switch")
        xml = xml.replace(
            _FLOOR_ON,
            _FLOOR_ON.replace('contype="1" conaffinity="2"', 'contype="0" conaffinity="0"'),
        )
        xml = xml.replace(
            _ROUGH_OFF,
            _ROUGH_OFF.replace('contype="0"', 'contype="1"').replace(
                'conaffinity="0"', 'conaffinity="2"'
            ),
        )
    return mujoco.MjModel.from_xml_string(xml)


class HexapodSim:
    """One hexapod in MuJoCo, stepped one telemetry tick at a time.

    ``tick()`` advances to the next telemetry time and returns the true state; the fault is
    applied at the first control update at or after its onset. Use :func:`observe` to turn
    ticks into noisy telemetry.
    """

    def __init__(self, config: RunConfig, model_xml: Path = MODEL_PATH) -> None:
        self.config = config
        self.model = _load_model(model_xml, config.terrain)
        self.data = mujoco.MjData(self.model)
        m = self.model
        if m.nu != N_JOINTS:
            raise ConfigError(f"model has {m.nu} actuators, expected {N_JOINTS}")
        m.opt.timestep = PHYSICS_DT_S
        self.rng = np.random.default_rng(config.seed)
        self._rough = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "rough")
        self._setup_world()
        self.gait = Gait(config.gait, config.gait_phase0)
        self._qadr = np.array([m.jnt_qposadr[m.actuator_trnid[j, 0]] for j in range(N_JOINTS)])
        self._kp = m.actuator_gainprm[:, 0].copy()
        self._kv = -m.actuator_biasprm[:, 2].copy()
        self._ctrl_dt = PHYSICS_DT_S * CONTROL_STEPS
        self._ctrl_per_tick = round(config.telemetry_period_ms / 1000 / self._ctrl_dt)
        if self._ctrl_per_tick * self._ctrl_dt * 1000 != config.telemetry_period_ms:
            # Keep telemetry on control boundaries: fall back to 2 ms control for odd periods.
            self._ctrl_dt = PHYSICS_DT_S
            self._ctrl_per_tick = round(config.telemetry_period_ms / 2)
        self._steps_per_ctrl = round(self._ctrl_dt / PHYSICS_DT_S)
        self._ctrl_index = 0  # control updates done since simulation start
        self._tcache = np.empty((0, N_JOINTS))
        self._tcache_first = 0
        self._tick_index = 0  # telemetry ticks emitted
        self.fault_active = False
        self.terrain_shifts = 0  # times the endless field moved a period (see _follow_terrain)
        self._period_m: tuple[float, float] | None = None
        if config.endless:
            # One period along x (columns) and y (rows), m; the field must hold two periods.
            nrow, ncol = int(m.hfield_nrow[0]), int(m.hfield_ncol[0])
            if min(nrow, ncol) < 2 * ENDLESS_PERIOD_CELLS + 1:
                raise ConfigError(f"the height field ({nrow} x {ncol}) is too small for an "
                                  f"endless terrain of {ENDLESS_PERIOD_CELLS}-cell periods")
            self._period_m = (2 * float(m.hfield_size[0, 0]) * ENDLESS_PERIOD_CELLS / (ncol - 1),
                              2 * float(m.hfield_size[0, 1]) * ENDLESS_PERIOD_CELLS / (nrow - 1))
        self._place_robot()
        # Stand and ramp the gait up before telemetry time 0.
        settle_ctrl = round(config.settle_s / self._ctrl_dt)
        self._run_controls(settle_ctrl)

    # -- set-up -------------------------------------------------------------------------------
    def _setup_world(self) -> None:
        m, c = self.model, self.config
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        rough = self._rough
        torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        terrain_rng = np.random.default_rng([c.seed, 1])
        if c.terrain == "rough":
            nrow, ncol = int(m.hfield_nrow[0]), int(m.hfield_ncol[0])
            period = ENDLESS_PERIOD_CELLS if c.endless else None
            m.hfield_data[:] = _terrain(terrain_rng, nrow, ncol, period).ravel()
            m.hfield_size[0, 2] = c.bump_height_m
            m.geom_pos[rough, 2] = -c.bump_height_m / 2  # mean ground level near z = 0
        # Which ground collides was fixed when compiling (see _load_model); check it.
        on = (floor, rough) if c.terrain == "flat" else (rough, floor)
        if m.geom_contype[on[0]] == 0 or m.geom_contype[on[1]] != 0:
            raise ConfigError(f"model compiled with the wrong ground for terrain {c.terrain!r}")
        m.geom_friction[:, 0] = c.friction
        if c.payload_kg > 0:
            scale = (m.body_mass[torso] + c.payload_kg) / m.body_mass[torso]
            m.body_mass[torso] *= scale
            m.body_inertia[torso] *= scale

    def _ground_height(self, x: float, y: float) -> float:
        m, c = self.model, self.config
        if c.terrain != "rough":
            return 0.0
        sx, sy = m.hfield_size[0, 0], m.hfield_size[0, 1]
        nrow, ncol = int(m.hfield_nrow[0]), int(m.hfield_ncol[0])
        gx, gy, gz = m.geom_pos[self._rough]
        col = int(round((x - gx + sx) / (2 * sx) * (ncol - 1)))
        row = int(round((y - gy + sy) / (2 * sy) * (nrow - 1)))
        col, row = min(max(col, 0), ncol - 1), min(max(row, 0), nrow - 1)
        return float(m.hfield_data[row * ncol + col] * c.bump_height_m + gz)

    def _follow_terrain(self) -> None:
        """Move the endless field by whole periods so the robot stays near its middle.

        The field holds two periods along each axis; once the body is more than half a period
        from the field's centre, the field moves one period that way. The bumps repeat every
        period, so the ground within half a period of the robot is the same before and after
        (the robot feels nothing: tested), and the field's edge stays at least half a period
        (6 m) away. MuJoCo places world geoms from ``geom_pos`` at every step.
        """
        assert self._period_m is not None
        m, d = self.model, self.data
        for axis in (0, 1):
            p = self._period_m[axis]
            off = d.qpos[axis] - m.geom_pos[self._rough, axis]
            if abs(off) > p / 2:
                m.geom_pos[self._rough, axis] += math.copysign(p, off)
                self.terrain_shifts += 1

    def _place_robot(self) -> None:
        c, d = self.config, self.data
        x, y = c.start_xy
        z = self._ground_height(x, y) + c.gait.height_m + 0.01
        half = c.heading_rad / 2
        d.qpos[0:7] = [x, y, z, math.cos(half), 0.0, 0.0, math.sin(half)]
        targets = self.gait.targets(np.array([0.0]))[0]
        d.qpos[self._qadr] = targets
        d.ctrl[:] = targets
        mujoco.mj_forward(self.model, d)

    # -- faults -------------------------------------------------------------------------------
    def _lock(self, j: int) -> None:
        """The motor of joint ``j`` pauses: the joint holds the angle it has now (a stiff joint
        constraint), and the actuator stops producing torque."""
        m, d = self.model, self.data
        m.eq_data[j, 0] = d.qpos[self._qadr[j]]
        m.eq_data[j, 1:5] = 0.0
        d.eq_active[j] = 1
        m.actuator_gainprm[j, 0] = 0.0
        m.actuator_biasprm[j, 1:3] = 0.0

    def _shorten_tibia(self, leg: int, scale: float) -> None:
        """Shorten leg ``leg``'s tibia link and move its foot up to ``scale`` of the length.

        The tibia body's frame is at the knee with the link along its -z, so scaling the
        positions of its geoms (the capsule's centre, the foot sphere) and the capsule's
        half-length by ``scale`` keeps the link attached at the knee. Masses and the
        broad-phase bounds stay as compiled (the bounds only get looser).
        """
        m = self.model
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"tibia{leg}")
        geoms = np.nonzero(m.geom_bodyid == body)[0]
        if body < 0 or geoms.size == 0:
            raise ConfigError(f"model has no tibia{leg} body with geoms to shorten")
        for g in geoms:
            m.geom_pos[g] *= scale
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                m.geom_size[g, 1] *= scale  # half-length of the cylinder part

    def _apply_fault(self) -> None:
        f = self.config.fault
        assert f is not None
        m, j = self.model, f.joint
        if f.mode in ("locked", DOUBLE):
            for jj in f.joints:
                self._lock(jj)
        elif f.mode == SHORT_TIBIA:
            self._shorten_tibia(j // 3, f.tibia_scale)
        elif f.mode == "passive":
            m.actuator_gainprm[j, 0] = 0.0
            m.actuator_biasprm[j, 1:3] = 0.0
        else:  # weak
            m.actuator_gainprm[j, 0] = self._kp[j] * f.strength
            m.actuator_biasprm[j, 1] = -self._kp[j] * f.strength
            m.actuator_biasprm[j, 2] = -self._kv[j] * f.strength
        self.fault_active = True

    # -- stepping -----------------------------------------------------------------------------
    def _sim_time_of_ctrl(self, k: np.ndarray | int) -> np.ndarray:
        return np.asarray(k, dtype=float) * self._ctrl_dt

    def _targets(self, first: int, n: int) -> np.ndarray:
        """Joint targets of control updates ``first .. first + n - 1``, tabled in blocks.

        Computing the gait for many updates at once is much cheaper than one at a time (the
        live path asks for two per telemetry tick); the values are the same either way.
        """
        c0 = self._tcache_first
        if first < c0 or first + n > c0 + self._tcache.shape[0]:
            span = max(n, 256)
            self._tcache = self.gait.targets(self._sim_time_of_ctrl(np.arange(first, first + span)))
            self._tcache_first = c0 = first
        return self._tcache[first - c0 : first - c0 + n]

    def _run_controls(self, n: int) -> None:
        if n <= 0:
            return
        m, d = self.model, self.data
        t = self._sim_time_of_ctrl(np.arange(self._ctrl_index, self._ctrl_index + n))
        targets = self._targets(self._ctrl_index, n)
        fault = self.config.fault
        onset_sim = None if fault is None else fault.onset_s + self.config.settle_s
        for i in range(n):
            if onset_sim is not None and not self.fault_active and t[i] >= onset_sim - 1e-9:
                self._apply_fault()
            d.ctrl[:] = targets[i]
            mujoco.mj_step(m, d, self._steps_per_ctrl)
            if self._period_m is not None:
                self._follow_terrain()
        self._ctrl_index += n

    @property
    def telemetry_time_s(self) -> float:
        """Telemetry time of the next tick, s."""
        return self._tick_index * self.config.telemetry_period_ms / 1000.0

    def label_at(self, t_s: float) -> int:
        """Ground-truth label at telemetry time ``t_s`` (s): -1 before onset, else the joint."""
        f = self.config.fault
        if f is None or t_s < f.onset_s - 1e-9:
            return HEALTHY
        return f.joint

    def tick(self) -> RawTick:
        """Advance to the next telemetry time and return the true body state there.

        Tick 0 is the state at telemetry time 0 (end of settling); tick ``k`` is
        ``k * telemetry_period_ms`` later.
        """
        if self._tick_index > 0:
            self._run_controls(self._ctrl_per_tick)
        t_ms = self._tick_index * self.config.telemetry_period_ms
        # The label is the state by time (faulty from onset on); the physics applies the fault
        # at the first control update at or after onset, i.e. right after this sample.
        label = self.label_at(t_ms / 1000.0)
        sim_t = self._sim_time_of_ctrl(self._ctrl_index)
        raw = RawTick(
            t_ms=t_ms,
            qpos7=self.data.qpos[0:7].copy(),
            qvel6=self.data.qvel[0:6].copy(),
            gait_phase=float(self.gait.phase(sim_t)),
            label=label,
        )
        self._tick_index += 1
        return raw

    def ticks(self, duration_s: float) -> Iterator[RawTick]:
        """Ticks from telemetry time 0 up to and including ``duration_s`` (s)."""
        n = int(math.floor(duration_s * 1000 / self.config.telemetry_period_ms + 1e-9)) + 1
        for _ in range(n):
            yield self.tick()

    def joint_angles(self) -> np.ndarray:
        """Current 18 joint angles, rad."""
        return self.data.qpos[self._qadr].copy()


@dataclass
class Telemetry:
    """Noisy telemetry of one run as columns (NED, SI units) plus per-sample ground truth.

    ``t`` s, ``x y z`` m (NED), ``vx vy vz`` m/s, ``roll pitch yaw`` rad, ``rollspeed
    pitchspeed yawspeed`` rad/s, ``gait_phase`` cycles. ``label`` is the truth, never sent.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    vz: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    rollspeed: np.ndarray
    pitchspeed: np.ndarray
    yawspeed: np.ndarray
    gait_phase: np.ndarray
    label: np.ndarray


def _quat_to_ned_euler(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World(NWU)-from-body(FLU) quaternions ``(n, 4)`` w,x,y,z -> NED roll, pitch, yaw (rad)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    # Rotation matrix entries of R (body FLU -> world NWU).
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    # R_ned_frd = T R T with T = diag(1, -1, -1): entries (1,0), (2,0), (2,1) flip sign.
    roll = np.arctan2(r21, r22)
    pitch = -np.arcsin(np.clip(-r20, -1.0, 1.0))
    yaw = np.arctan2(-r10, r00)
    return roll, pitch, yaw


def observe(ticks: list[RawTick], noise: NoiseParams, rng: np.random.Generator) -> Telemetry:
    """Turn true ticks into noisy, float32-rounded NED telemetry (see the module docstring)."""
    n = len(ticks)
    qpos = np.array([tk.qpos7 for tk in ticks]).reshape(n, 7)
    qvel = np.array([tk.qvel6 for tk in ticks]).reshape(n, 6)
    roll, pitch, yaw = _quat_to_ned_euler(qpos[:, 3:7])

    # One row of 12 standard normals per sample, drawn sample by sample, so simulating a run
    # in one batch or tick by tick (live) consumes the generator identically.
    z = rng.standard_normal((n, 12))
    sig = np.array(
        [noise.position_m] * 3
        + [noise.velocity_mps] * 3
        + [noise.attitude_rad] * 3
        + [noise.rate_radps] * 3
    )
    e = z * sig

    def f32(a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=np.float32).astype(np.float64)

    x = qpos[:, 0] + e[:, 0]
    y = -qpos[:, 1] + e[:, 1]
    z_ = -qpos[:, 2] + e[:, 2]
    vx = qvel[:, 0] + e[:, 3]
    vy = -qvel[:, 1] + e[:, 4]
    vz = -qvel[:, 2] + e[:, 5]
    roll = roll + e[:, 6]
    pitch = pitch + e[:, 7]
    yaw = np.mod(yaw + e[:, 8] + np.pi, 2 * np.pi) - np.pi
    p = qvel[:, 3] + e[:, 9]
    q = -qvel[:, 4] + e[:, 10]
    r = -qvel[:, 5] + e[:, 11]
    return Telemetry(
        t=np.array([tk.t_ms for tk in ticks], dtype=np.int64) / 1000.0,
        x=f32(x),
        y=f32(y),
        z=f32(z_),
        vx=f32(vx),
        vy=f32(vy),
        vz=f32(vz),
        roll=f32(roll),
        pitch=f32(pitch),
        yaw=f32(yaw),
        rollspeed=f32(p),
        pitchspeed=f32(q),
        yawspeed=f32(r),
        gait_phase=f32(np.array([tk.gait_phase for tk in ticks])),
        label=np.array([tk.label for tk in ticks], dtype=np.int64),
    )


def simulate_run(config: RunConfig, duration_s: float) -> Telemetry:
    """Simulate one run for ``duration_s`` (s) of telemetry time and return its telemetry."""
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ConfigError(f"duration must be a positive number of seconds, got {duration_s}")
    sim = HexapodSim(config)
    ticks = list(sim.ticks(duration_s))
    noise_rng = np.random.default_rng([config.seed, 2])
    return observe(ticks, config.noise, noise_rng)
