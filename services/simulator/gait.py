"""Open-loop periodic gait after Cully et al. (Nature 2015): smoothed square waves per joint.

Every leg gets, per actuated signal, an amplitude, a phase and a duty cycle; the waves are
smoothed by circular convolution with a Gaussian kernel (as in the pexod controller) and tabled
once per run, so the control loop only interpolates. The tibia follows the femur (``tibia =
-femur + tibia_rad * protraction``: the shank stays near vertical while the thigh lifts and
tilts in and out through the stance), so all 18 joints move: a joint that
holds still anyway would show nothing when its motor pauses.

Angles are rad, time s, frequencies Hz. The gait phase ``phi`` (cycles, in [0, 1)) is that of
tripod A (legs 0, 2, 4); tripod B (legs 1, 3, 5) runs half a cycle later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexfault.vocab import N_JOINTS

LEG_SIDE = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
"""+1 for left legs, -1 for right legs."""
TRIPOD_PHASE = np.array([0.0, 0.5, 0.0, 0.5, 0.0, 0.5])
"""Phase offset (cycles) of each leg: tripod A = legs 0, 2, 4; tripod B = legs 1, 3, 5."""

# Geometry of hexapod.xml (m), needed to turn a body height into a femur angle.
FEMUR_LENGTH = 0.08
TIBIA_LENGTH = 0.10
FOOT_RADIUS = 0.01

_TABLE = 1024  # samples per cycle of the tabled waves


@dataclass(frozen=True)
class GaitParams:
    """Parameters of the tripod gait.

    Attributes:
        frequency_hz: gait cycles per second (nominal 1 Hz, the pexod's 1 s period).
        stride_rad: coxa swing amplitude (rad, half the peak-to-peak sweep).
        turn: turning rate in [-1, 1]: left strides scale by ``1 - turn``, right by ``1 + turn``
            (positive turns left).
        height_m: body (hip) height above the feet while standing, m.
        lift_rad: femur lift amplitude during swing, rad.
        swing_duty: fraction of the cycle a leg is in the air (0.5 for a tripod).
        smoothing: Gaussian smoothing width of the square waves, cycles.
        ramp_s: the amplitudes ramp from 0 to full over this time after start, s.
        tibia_rad: amplitude of the tibia's own sweep with the coxa protraction signal, rad:
            the shank tilts in and out through the stance, so the tibia bears on the stance
            phase too (a tibia that only moved in the air would hide a locked tibia).
    """

    frequency_hz: float = 1.0
    stride_rad: float = 0.38
    turn: float = 0.0
    height_m: float = 0.125
    lift_rad: float = 0.45
    swing_duty: float = 0.42
    smoothing: float = 0.03
    ramp_s: float = 0.5
    tibia_rad: float = 0.40

    def femur_stance_rad(self) -> float:
        """Femur angle (rad, tip down) that puts the hips ``height_m`` above the feet."""
        s = (self.height_m - TIBIA_LENGTH - FOOT_RADIUS) / FEMUR_LENGTH
        return math.asin(max(-0.9, min(0.9, s)))


def _smooth_periodic(wave: np.ndarray, sigma_cycles: float) -> np.ndarray:
    """Circular convolution of one tabled cycle with a Gaussian of width ``sigma_cycles``."""
    if sigma_cycles <= 0:
        return wave
    n = wave.size
    k = np.fft.fftfreq(n, d=1.0 / n)
    kernel = np.exp(-0.5 * (2 * np.pi * k * sigma_cycles) ** 2)
    return np.real(np.fft.ifft(np.fft.fft(wave) * kernel))


class Gait:
    """Tabled tripod gait: ``targets(t)`` gives the 18 joint targets (rad) at times ``t`` (s)."""

    def __init__(self, params: GaitParams, phase0: float = 0.0) -> None:
        self.params = params
        self.phase0 = float(phase0)
        p = params
        psi = np.arange(_TABLE) / _TABLE
        # Swing window centred in the first half of the cycle; the smoothing keeps both
        # tripods on the ground around the hand-over.
        start = 0.25 - p.swing_duty / 2
        swing = ((psi >= start) & (psi < start + p.swing_duty)).astype(float)
        self._lift = _smooth_periodic(swing, p.smoothing)
        # Coxa protraction: forward during swing (first half), back at constant speed in stance.
        tri = np.where(psi < 0.5, -1.0 + 4.0 * psi, 3.0 - 4.0 * psi)
        self._protract = _smooth_periodic(tri, p.smoothing)
        self._femur0 = p.femur_stance_rad()
        stride = np.where(LEG_SIDE > 0, 1.0 - p.turn, 1.0 + p.turn) * p.stride_rad
        # Left coxa: a positive angle moves the foot backwards; right: forwards.
        self._coxa_gain = -LEG_SIDE * stride

    def phase(self, t: np.ndarray | float) -> np.ndarray:
        """Gait phase of tripod A (cycles, in [0, 1)) at times ``t`` (s)."""
        return np.mod(self.phase0 + self.params.frequency_hz * np.asarray(t, dtype=float), 1.0)

    def targets(self, t: np.ndarray) -> np.ndarray:
        """Joint position targets (rad), shape ``(len(t), 18)``, at times ``t`` (s)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        ramp = np.clip(t / self.params.ramp_s, 0.0, 1.0) if self.params.ramp_s > 0 else 1.0
        ramp = np.broadcast_to(ramp, t.shape)[:, None]
        psi = np.mod(self.phase0 + self.params.frequency_hz * t[:, None] + TRIPOD_PHASE, 1.0)
        idx = psi * _TABLE
        i0 = np.floor(idx).astype(np.int64) % _TABLE
        frac = idx - np.floor(idx)
        i1 = (i0 + 1) % _TABLE
        lift = self._lift[i0] * (1 - frac) + self._lift[i1] * frac
        prot = self._protract[i0] * (1 - frac) + self._protract[i1] * frac
        out = np.empty((t.size, N_JOINTS), dtype=float)
        femur = self._femur0 - self.params.lift_rad * lift * ramp
        out[:, 0::3] = self._coxa_gain * prot * ramp
        out[:, 1::3] = femur
        out[:, 2::3] = -femur + self.params.tibia_rad * prot * ramp
        return out
