"""Inputs and outputs of the attitude controller core: the modes, a state sample, the setpoint,
the ESO snapshot published on control/eso and one step's output. Immutable records, cheap to
build on every tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .controller_config import THRUST_ALTITUDE, THRUST_DIRECT

MODE_DISARMED = 0
MODE_ARMED = 1
MODE_FAILSAFE = 2
MODE_EMERGENCY = 3
MODE_NAMES = {MODE_DISARMED: "DISARMED", MODE_ARMED: "ARMED", MODE_FAILSAFE: "FAILSAFE",
              MODE_EMERGENCY: "EMERGENCY"}

# ----------------------------------------------------------------------------------------------
# inputs and outputs
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StateSample:
    """One state measurement (from AttitudeState): NED world, FRD body, ZYX Euler angles."""

    stamp_s: float
    roll: float
    pitch: float
    yaw: float
    rate_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    valid: bool = True
    #: how long before the step it is handed to the controller the sample was captured (s): mocap
    #: exposure to delivery plus transport. The LADRC observer corrects at the capture instant
    #: (up to ladrc.delay_compensation_max_s); 0: treated as captured now (the paper's ESO).
    age_s: float = 0.0

    def finite(self) -> bool:
        # One sum: NaN and inf propagate through it (and values near 1e308 overflow: garbage too).
        r, p, v = self.rate_frd, self.position_ned, self.velocity_ned
        return math.isfinite(self.stamp_s + self.roll + self.pitch + self.yaw + r[0] + r[1] + r[2]
                             + p[0] + p[1] + p[2] + v[0] + v[1] + v[2])


@dataclass(frozen=True)
class Setpoint:
    """Attitude reference (from AttitudeSetpoint)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    thrust_n: float = 0.0
    thrust_mode: int = THRUST_DIRECT
    altitude_m: float = 0.0
    climb_rate_m_s: float = 0.0
    position_hold: bool = False
    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def finite(self) -> bool:
        vals = (self.roll, self.pitch, self.yaw, self.yaw_rate, self.thrust_n)
        if not all(math.isfinite(v) for v in vals):
            return False
        if self.thrust_mode == THRUST_ALTITUDE and not (
                math.isfinite(self.altitude_m) and math.isfinite(self.climb_rate_m_s)):
            return False
        if self.position_hold and not all(math.isfinite(v) for v in self.position_ned):
            return False
        return self.thrust_mode in (THRUST_DIRECT, THRUST_ALTITUDE)


class EsoSnapshot(NamedTuple):
    """The per-axis signals published on control/eso (arrays indexed roll, pitch, yaw).
    A NamedTuple (immutable, cheap to build every tick)."""

    mode: int
    controller: int
    reference: tuple[float, float, float]
    z1: tuple[float, float, float]
    z2: tuple[float, float, float]
    z3: tuple[float, float, float]
    u0: tuple[float, float, float]
    u: tuple[float, float, float]
    b0: tuple[float, float, float]
    disturbance_torque: tuple[float, float, float]
    altitude_active: bool
    altitude_disturbance: float
    estimated_mass: float
    steps: int
    predict_only_steps: int
    rejected_inputs: int


class ControlOutput(NamedTuple):
    """What one step demands: thrust along body -z (N) and body FRD torque (N m). Immutable."""

    thrust_n: float
    torque_frd: np.ndarray
    mode: int
    eso: EsoSnapshot
    source_stamp_s: float     # stamp of the latest state sample used (NaN: none yet)
    measurement_used: bool    # this step corrected with a new measurement
