"""Optional outer loops (beyond the paper, its "future work"): altitude hold and position hold.

* :class:`AltitudeHold` - collective thrust from the mocap height with its own ESO on the
  vertical axis, h'' = b0 u + f with u the vertical thrust (thrust * cos(roll) cos(pitch)) and
  b0 = 1 / m0 (vehicle mass without payloads). Gravity and every added payload mass land in f, so
  a load handed on is rejected at the observer bandwidth and the total mass follows from the
  estimate: m = u / (b0 u + f + g).
* :class:`PositionHold` - PD + small integral on the NED position error giving a horizontal
  acceleration demand, turned into roll/pitch references for the current yaw (small-angle
  inversion of a_body = g [-pitch, roll]), tilt-limited. For hovering hands-free while people
  attach loads.

Both are off unless a setpoint asks for them (AttitudeSetpoint.thrust_mode / position_hold).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..util.params import ParameterError, spec
from .eso import ExtendedStateObserver
from .ladrc import check_bandwidths


@dataclass(frozen=True)
class AltitudeConfig:
    """Altitude hold (parameters ``altitude.*``)."""

    w_c_rad_s: float = spec(2.5, "rad/s", "altitude controller bandwidth (k_p = w_c^2, k_d = 2 w_c)",
                            lo=0.0, lo_open=True, hi=50.0)
    w_o_rad_s: float = spec(10.0, "rad/s", "altitude ESO bandwidth (>= w_c)", lo=0.0, lo_open=True,
                            hi=200.0)
    climb_rate_max_m_s: float = spec(1.0, "m/s", "limit of the climb/descent rate reference",
                                     lo=0.0, lo_open=True)
    tilt_compensation_min: float = spec(0.7, "1", "floor of cos(roll) cos(pitch) when dividing "
                                        "the vertical thrust by it", lo=0.1, hi=1.0)

    def __post_init__(self) -> None:
        try:
            check_bandwidths(self.w_c_rad_s, self.w_o_rad_s, "altitude")
        except ValueError as exc:
            raise ParameterError(f"altitude: {exc}") from exc


@dataclass(frozen=True)
class PositionHoldConfig:
    """Horizontal position hold (parameters ``position.*``)."""

    kp_1_s2: float = spec(1.2, "1/s^2", "position error -> acceleration gain", lo=0.0, hi=50.0)
    kd_1_s: float = spec(1.8, "1/s", "velocity damping gain", lo=0.0, hi=50.0)
    ki_1_s3: float = spec(0.1, "1/s^3", "integral gain (wind, CG offset)", lo=0.0, hi=10.0)
    integral_limit_m_s2: float = spec(1.0, "m/s^2", "limit of the integral acceleration", lo=0.0)
    tilt_max_rad: float = spec(0.2, "rad", "largest roll/pitch reference position hold may ask for",
                               lo=0.0, lo_open=True, hi=0.8)


class AltitudeHold:
    """LADRC on height (up positive) producing the collective thrust (N)."""

    def __init__(self, config: AltitudeConfig, mass_kg: float, gravity_m_s2: float,
                 discretization: str = "current") -> None:
        self.mass_kg = float(mass_kg)
        self.gravity = float(gravity_m_s2)
        self.eso = ExtendedStateObserver(config.w_o_rad_s, 1.0 / self.mass_kg, discretization)
        self.set_config(config)
        self.active = False
        self.u_vertical_n = 0.0

    def set_config(self, config: AltitudeConfig) -> None:
        self.config = config
        self.kp = config.w_c_rad_s ** 2
        self.kd = 2.0 * config.w_c_rad_s
        self.eso.set_bandwidth(config.w_o_rad_s)

    def reset(self, altitude_m: float, climb_rate_m_s: float, vertical_thrust_n: float) -> None:
        """Bumpless start: the disturbance estimate is set so the output equals the thrust now."""
        b0 = self.eso.b0
        self.eso.reset(altitude_m, climb_rate_m_s, -b0 * vertical_thrust_n)
        self.u_vertical_n = vertical_thrust_n
        self.active = True

    def update(self, h_s: float, altitude_m: float | None, applied_vertical_thrust_n: float,
               reference_m: float, reference_rate_m_s: float, tilt_cos: float) -> float:
        """Thrust (N, along body -z) for the altitude reference; predict-only if no measurement."""
        eso = self.eso
        eso.predict(h_s, applied_vertical_thrust_n)
        if altitude_m is not None:
            eso.correct(altitude_m)
        lim = self.config.climb_rate_max_m_s
        rate_ref = min(max(reference_rate_m_s, -lim), lim)
        u0 = self.kp * (reference_m - eso.z1) + self.kd * (rate_ref - eso.z2)
        self.u_vertical_n = (u0 - eso.z3) / eso.b0
        c = max(tilt_cos, self.config.tilt_compensation_min)
        return self.u_vertical_n / c

    @property
    def disturbance_m_s2(self) -> float:
        return self.eso.z3

    def estimated_mass_kg(self, applied_vertical_thrust_n: float) -> float:
        """Total mass implied by the estimate (NaN while the implied acceleration + g is ~0)."""
        acc = self.eso.b0 * applied_vertical_thrust_n + self.eso.z3 + self.gravity
        if acc < 0.5:
            return math.nan
        return applied_vertical_thrust_n / acc


class PositionHold:
    """NED position PD + I -> roll/pitch references (rad) for the given yaw."""

    def __init__(self, config: PositionHoldConfig, gravity_m_s2: float) -> None:
        self.config = config
        self.gravity = float(gravity_m_s2)
        self.integral_n = 0.0
        self.integral_e = 0.0

    def set_config(self, config: PositionHoldConfig) -> None:
        self.config = config

    def reset(self) -> None:
        self.integral_n = self.integral_e = 0.0

    def update(self, h_s: float, position_ned: tuple[float, float, float],
               velocity_ned: tuple[float, float, float], target_ned: tuple[float, float, float],
               yaw_rad: float) -> tuple[float, float]:
        c = self.config
        en = target_ned[0] - position_ned[0]
        ee = target_ned[1] - position_ned[1]
        lim = c.integral_limit_m_s2
        self.integral_n = min(max(self.integral_n + c.ki_1_s3 * en * h_s, -lim), lim)
        self.integral_e = min(max(self.integral_e + c.ki_1_s3 * ee * h_s, -lim), lim)
        an = c.kp_1_s2 * en - c.kd_1_s * velocity_ned[0] + self.integral_n
        ae = c.kp_1_s2 * ee - c.kd_1_s * velocity_ned[1] + self.integral_e
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        ax = cy * an + sy * ae        # body-forward (heading frame)
        ay = -sy * an + cy * ae       # body-right
        pitch = -math.atan2(ax, self.gravity)   # nose down to accelerate forward
        roll = math.atan2(ay, self.gravity)     # right wing down to accelerate right
        t = c.tilt_max_rad
        return min(max(roll, -t), t), min(max(pitch, -t), t)
