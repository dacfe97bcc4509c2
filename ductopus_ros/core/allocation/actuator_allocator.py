"""Control allocation: body thrust + torque -> two rotor speeds and four vane angles (paper Sec. III-E).

The paper's scheme, exactly:

* yaw from the rotor speed difference only; thrust and tau_z give the 2x2 linear system
  [C_Tz1 C_Tz2; C_Mz1 C_Mz2] [W1^2, W2^2] = [T, tau_z] (:func:`actuator_model.rotor_speed_sq_for`);
* roll and pitch from the vanes, opposite vanes deflecting equally and oppositely:
  ddelta_x = -delta_1 = delta_3, ddelta_y = -delta_2 = delta_4, tau_x = C_Mdelta ddelta_x,
  tau_y = C_Mdelta ddelta_y (the vanes' z row cancels).

Limits and priority when saturated (roll/pitch, then thrust, then yaw):

1. roll and pitch use the vanes alone, so rotor limits never take vane authority away; each
   vane pair is clipped to |ddelta| <= vane.deflection_max (SAT_ROLL / SAT_PITCH);
2. thrust is clipped to what the rotors can give at all, [(C_Tz1 + C_Tz2) W_min^2,
   (C_Tz1 + C_Tz2) W_max^2] (SAT_THRUST_LOW / SAT_THRUST_HIGH);
3. yaw gets what is left: for the (clipped) thrust, the feasible W1^2, W2^2 lie on a segment
   inside the speed box; tau_z is linear along it and is clipped to that segment's range
   (SAT_YAW). SAT_ROTOR1 / SAT_ROTOR2 flag a rotor at a speed limit.

Vane airspeed scaling (vane.airspeed_scaling): the plant's vane torque is C_Mdelta ddelta times
s = (mean W^2) / W_ref^2, the outlet airspeed squared relative to the identification speed. The
allocator COMPENSATES it by default (``compensate_airspeed``): it divides the vane demand by s
computed from the commanded rotor speeds (floored at ``airspeed_factor_min`` so near idle the vanes
saturate instead of dividing by ~0). Without compensation the attitude loop gain would change with
thrust (payload mass) and the ESO would have to absorb the difference as disturbance.

The achieved wrench is the model of :mod:`actuator_model`, the very model the simulator's plant
uses, so what the controller's ESO is told equals what the model produces. For speed (this runs
every tick) its coefficients - :func:`actuator_model.vane_moment_matrix`, the rotor coefficients
and the inverse of the paper's 2x2 matrix of :func:`actuator_model.rotor_speed_sq_for` - are
read once into floats; test_allocation.py checks the result against
:func:`actuator_model.wrench_from_actuators` to 1e-12.
Disarmed: rotors 0, vanes 0, achieved wrench 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..util.params import VehicleParams, spec
from .actuator_model import airspeed_factor, rotor_speed_sq_for, vane_moment_matrix

# Mirrors of ductopus_interfaces/ActuatorCommand SAT_* constants (a test keeps them equal).
SAT_NONE = 0
SAT_ROLL = 1
SAT_PITCH = 2
SAT_YAW = 4
SAT_THRUST_LOW = 8
SAT_THRUST_HIGH = 16
SAT_ROTOR1 = 32
SAT_ROTOR2 = 64


@dataclass(frozen=True)
class AllocatorConfig:
    """Parameters of the allocator (ROS parameters of actuator_allocator, no prefix)."""

    compensate_airspeed: bool = spec(
        True, "", "divide the vane demand by the airspeed factor (mean W^2 / W_ref^2) of the "
        "commanded rotor speeds, so vane torque does not depend on thrust")
    airspeed_factor_min: float = spec(0.05, "1", "floor of the airspeed factor used for "
                                      "compensation (near idle the vanes saturate instead)",
                                      lo=0.001, hi=1.0)
    wrench_timeout_s: float = spec(0.2, "s", "no control/wrench for this long -> rotors zero "
                                   "(node watchdog)", lo=0.001, hi=5.0)
    mode_timeout_s: float = spec(0.5, "s", "no control/eso (controller mode) for this long -> "
                                 "treated as disarmed (node)", lo=0.001, hi=5.0)
    watchdog_rate_hz: float = spec(50.0, "Hz", "rate of the watchdog that publishes zero commands "
                                   "while the wrench stream is missing (node)", lo=1.0, hi=1000.0)


@dataclass(frozen=True)
class AllocationResult:
    """Actuator demand and what it achieves according to the actuator model."""

    rotor_speed_rad_s: np.ndarray   # (2,) [W1 upper, W2 lower], 0 when disarmed
    vane_angle: np.ndarray          # (4,) vane units [delta_1 .. delta_4]
    thrust_n: float                 # achieved thrust along body -z
    torque_frd: np.ndarray          # (3,) achieved body torque, N m
    saturation: int                 # SAT_* bitmask
    armed: bool


class Allocator:
    """Paper's allocation with limits, priority and achieved-wrench reporting."""

    def __init__(self, vehicle: VehicleParams, config: AllocatorConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or AllocatorConfig()
        r = vehicle.rotor
        self._ct1, self._ct2 = r.c_tz
        self._cm1, self._cm2 = r.c_mz
        self._s_min = r.speed_min_rad_s ** 2
        self._s_max = r.speed_max_rad_s ** 2
        self.thrust_min_n = (self._ct1 + self._ct2) * self._s_min
        self.thrust_max_n = (self._ct1 + self._ct2) * self._s_max
        # the paper's 2x2 system, inverted once (columns: unit thrust, unit yaw torque)
        c0 = rotor_speed_sq_for(1.0, 0.0, r)
        c1 = rotor_speed_sq_for(0.0, 1.0, r)
        self._inv = (float(c0[0]), float(c1[0]), float(c0[1]), float(c1[1]))
        self._vm = tuple(float(x) for x in vane_moment_matrix(vehicle.vane).ravel())
        self._wref2 = float(vehicle.vane.hover_speed_ref_rad_s) ** 2

    def set_params(self, config: AllocatorConfig) -> None:
        """Apply new parameters (the node's live reconfiguration); takes effect next allocation."""
        self.config = config

    def yaw_range_n_m(self, thrust_n: float) -> tuple[float, float]:
        """Feasible tau_z interval at a thrust inside [thrust_min_n, thrust_max_n]."""
        ct1, ct2, cm1, cm2 = self._ct1, self._ct2, self._cm1, self._cm2
        lo, hi = self._s_min, self._s_max
        # Segment of ct1 a + ct2 b = T with a, b in [lo, hi]: a range from the box.
        a_lo = max(lo, (thrust_n - ct2 * hi) / ct1)
        a_hi = min(hi, (thrust_n - ct2 * lo) / ct1)
        if a_lo > a_hi:  # numerically at a corner
            a_lo = a_hi = min(max((thrust_n - ct2 * lo) / ct1, lo), hi)
        def tau(a: float) -> float:
            return cm1 * a + cm2 * (thrust_n - ct1 * a) / ct2
        t1, t2 = tau(a_lo), tau(a_hi)
        return (t1, t2) if t1 <= t2 else (t2, t1)

    def allocate(self, thrust_n: float, torque_frd: np.ndarray, armed: bool) -> AllocationResult:
        """Rotor speeds and vane angles for a requested wrench; NaN/inf requests give zero output
        with every saturation flag of the affected axes set (callers should drop them first)."""
        vehicle = self.vehicle
        if not armed:
            return AllocationResult(np.zeros(2), np.zeros(4), 0.0, np.zeros(3), SAT_NONE, False)
        tx, ty, tz = (float(torque_frd[0]), float(torque_frd[1]), float(torque_frd[2]))
        thrust = float(thrust_n)
        sat = SAT_NONE
        if not math.isfinite(thrust):
            thrust, sat = 0.0, sat | SAT_THRUST_LOW
        if not math.isfinite(tz):
            tz, sat = 0.0, sat | SAT_YAW
        if not math.isfinite(tx):
            tx, sat = 0.0, sat | SAT_ROLL
        if not math.isfinite(ty):
            ty, sat = 0.0, sat | SAT_PITCH

        # 2. thrust within what the rotors can give.
        if thrust < self.thrust_min_n:
            thrust, sat = self.thrust_min_n, sat | SAT_THRUST_LOW
        elif thrust > self.thrust_max_n:
            thrust, sat = self.thrust_max_n, sat | SAT_THRUST_HIGH
        # 3. yaw with what is left.
        y_lo, y_hi = self.yaw_range_n_m(thrust)
        if tz < y_lo:
            tz, sat = y_lo, sat | SAT_YAW
        elif tz > y_hi:
            tz, sat = y_hi, sat | SAT_YAW
        i00, i01, i10, i11 = self._inv
        s_min, s_max = self._s_min, self._s_max
        a = min(max(i00 * thrust + i01 * tz, s_min), s_max)   # W1^2 (clip: rounding only;
        b = min(max(i10 * thrust + i11 * tz, s_min), s_max)   # the ranges above are exact)
        tol = 1e-9 * s_max
        if a <= s_min + tol or a >= s_max - tol:
            sat |= SAT_ROTOR1
        if b <= s_min + tol or b >= s_max - tol:
            sat |= SAT_ROTOR2

        # 1. roll/pitch from the vanes (clipped per pair), airspeed-compensated if configured.
        vane = vehicle.vane
        scale = 0.5 * (a + b) / self._wref2 if vane.airspeed_scaling else 1.0
        comp = max(scale, self.config.airspeed_factor_min) if (
            vane.airspeed_scaling and self.config.compensate_airspeed) else 1.0
        gain = vane.c_m_delta * comp
        dx = tx / gain
        dy = ty / gain
        lim = vane.deflection_max
        if dx > lim:
            dx, sat = lim, sat | SAT_ROLL
        elif dx < -lim:
            dx, sat = -lim, sat | SAT_ROLL
        if dy > lim:
            dy, sat = lim, sat | SAT_PITCH
        elif dy < -lim:
            dy, sat = -lim, sat | SAT_PITCH
        d1, d2, d3, d4 = -dx, -dy, dx, dy

        # achieved wrench: actuator_model's effectiveness, in floats
        m = self._vm
        tau_x = (m[0] * d1 + m[1] * d2 + m[2] * d3 + m[3] * d4) * scale
        tau_y = (m[4] * d1 + m[5] * d2 + m[6] * d3 + m[7] * d4) * scale
        tau_z = (m[8] * d1 + m[9] * d2 + m[10] * d3 + m[11] * d4) * scale \
            + self._cm1 * a + self._cm2 * b
        t_ach = self._ct1 * a + self._ct2 * b
        return AllocationResult(np.array((math.sqrt(a), math.sqrt(b))), np.array((d1, d2, d3, d4)),
                                t_ach, np.array((tau_x, tau_y, tau_z)), sat, True)

    def roll_pitch_authority_n_m(self, thrust_n: float | None = None) -> float:
        """Largest roll/pitch torque the vanes give at a thrust (default: hover) and zero yaw, N m."""
        vane = self.vehicle.vane
        if not vane.airspeed_scaling:
            return vane.max_torque_n_m
        t = self.vehicle.hover_thrust_n if thrust_n is None else thrust_n
        t = min(max(t, self.thrust_min_n), self.thrust_max_n)
        w = np.sqrt(np.clip(rotor_speed_sq_for(t, 0.0, self.vehicle.rotor), self._s_min, self._s_max))
        return vane.max_torque_n_m * airspeed_factor(w, vane)
