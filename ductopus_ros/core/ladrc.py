"""Linear active disturbance rejection control (LADRC) of one attitude axis (paper Sec. V).

Per axis (roll shown): phi'' = tau_x / I_x + f_x. The ESO (:mod:`.eso`) estimates
z = [phi, phi', f]; the control law of the paper

    u0 = k_p (phi_d - z1) - k_d z2,        u = (u0 - z3) / b0,

with bandwidth tuning k_p = w_c^2, k_d = 2 w_c (Gao 2003), w_o several times w_c. We add the
reference-rate term k_d * phi_d' (zero in the paper) so a yaw-rate feed-forward tracks without lag.

The observer is fed the torque that was actually *applied* over the last interval (the allocator's
achieved, saturated torque), so actuator saturation cannot wind it up; optionally passed through
the known servo dynamics (:class:`ActuatorLag`: first-order lag + slew limit) so the lag is not
mistaken for a disturbance. Errors and innovations wrap to (-pi, pi] on yaw.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .eso import ExtendedStateObserver, wrap_pi


@dataclass(frozen=True)
class AxisSignals:
    """What one axis controller computed in its last step (for control/eso)."""

    reference: float   # rad
    z1: float          # rad, angle estimate (PID: the measured angle)
    z2: float          # rad/s, rate estimate (PID: the measured rate)
    z3: float          # rad/s^2, total disturbance estimate (PID: minus the integral action)
    u0: float          # rad/s^2, virtual control
    u: float           # N m, torque demand before limits
    b0: float          # 1/(kg m^2)


def check_bandwidths(w_c_rad_s: float, w_o_rad_s: float, axis: str = "") -> None:
    """Raise ValueError unless 0 < w_c <= w_o (both finite)."""
    name = f" ({axis})" if axis else ""
    if not (math.isfinite(w_c_rad_s) and w_c_rad_s > 0.0):
        raise ValueError(f"controller bandwidth w_c{name} = {w_c_rad_s}: expected a positive number (rad/s)")
    if not (math.isfinite(w_o_rad_s) and w_o_rad_s > 0.0):
        raise ValueError(f"observer bandwidth w_o{name} = {w_o_rad_s}: expected a positive number (rad/s)")
    if w_o_rad_s < w_c_rad_s:
        raise ValueError(f"observer bandwidth w_o{name} = {w_o_rad_s} is below the controller bandwidth "
                         f"w_c = {w_c_rad_s}: the observer must be faster (typically 3-5 x w_c)")


class ActuatorLag:
    """Known actuator dynamics between the demanded and the produced torque: a first-order lag
    with a slew limit (servo), integrated exactly for the lag over each real interval.

    Feeding the ESO this model's output instead of the raw demand keeps the (known) servo lag
    out of the disturbance estimate, so the observer does not over-react when the demand jumps.
    """

    def __init__(self, time_constant_s: float, rate_limit_per_s: float) -> None:
        self.time_constant_s = max(float(time_constant_s), 0.0)
        self.rate_limit_per_s = float(rate_limit_per_s) if rate_limit_per_s > 0 else math.inf
        self.value = 0.0

    def reset(self, value: float = 0.0) -> None:
        self.value = float(value)

    def advance(self, h_s: float, demand: float) -> float:
        """Advance by h_s with ``demand`` held; returns the mean output over the interval."""
        if h_s <= 0.0:
            return self.value
        start = self.value
        if self.time_constant_s > 0.0:
            step = (demand - start) * (1.0 - math.exp(-h_s / self.time_constant_s))
        else:
            step = demand - start
        lim = self.rate_limit_per_s * h_s
        if step > lim:
            step = lim
        elif step < -lim:
            step = -lim
        self.value = start + step
        return 0.5 * (start + self.value)


class LadrcAxis:
    """ESO + PD-on-estimate control law of one axis; output is a torque (N m)."""

    def __init__(self, w_c_rad_s: float, w_o_rad_s: float, b0: float,
                 discretization: str = "current", wrap: bool = False,
                 actuator: ActuatorLag | None = None) -> None:
        check_bandwidths(w_c_rad_s, w_o_rad_s)
        self.eso = ExtendedStateObserver(w_o_rad_s, b0, discretization, wrap)
        self.wrap = wrap
        self.actuator = actuator
        self.set_gains(w_c_rad_s, w_o_rad_s, b0)
        self.signals = AxisSignals(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, b0)

    def set_gains(self, w_c_rad_s: float, w_o_rad_s: float, b0: float | None = None) -> None:
        """Change bandwidths (and b0) keeping the observer state."""
        check_bandwidths(w_c_rad_s, w_o_rad_s)
        self.w_c = float(w_c_rad_s)
        self.kp = self.w_c * self.w_c
        self.kd = 2.0 * self.w_c
        self.eso.set_bandwidth(w_o_rad_s)
        if b0 is not None:
            self.eso.set_b0(b0)

    @property
    def b0(self) -> float:
        return self.eso.b0

    def reset(self, angle_rad: float, rate_rad_s: float = 0.0) -> None:
        """Bumpless (re)start from the measured state, no disturbance estimate."""
        self.eso.reset(angle_rad, rate_rad_s, 0.0)
        if self.actuator is not None:
            self.actuator.reset(0.0)

    def law(self, reference_rad: float, reference_rate_rad_s: float = 0.0,
            reference_accel_rad_s2: float = 0.0) -> tuple[float, float]:
        """(u0, u) of the paper's control law for the current estimate (plus the reference
        rate and acceleration feed-forward of a shaped reference; both 0 in the paper)."""
        eso = self.eso
        e = reference_rad - eso.z1
        if self.wrap:
            e = wrap_pi(e)
        u0 = self.kp * e + self.kd * (reference_rate_rad_s - eso.z2) + reference_accel_rad_s2
        return u0, (u0 - eso.z3) / eso.b0

    def update(self, h_s: float, measurement_rad: float | None, applied_torque_n_m: float,
               reference_rad: float, reference_rate_rad_s: float = 0.0,
               rate_rad_s: float | None = None, reference_accel_rad_s2: float = 0.0) -> float:
        """One control step.

        h_s: real time since the previous step, over which ``applied_torque_n_m`` acted.
        measurement_rad: the new angle measurement, or None for a predict-only step.
        rate_rad_s: unused (the ESO estimates the rate); present for interface parity with PID.
        Returns the torque demand (N m) before limits.
        """
        eso = self.eso
        if self.actuator is not None:
            applied_torque_n_m = self.actuator.advance(h_s, applied_torque_n_m)
        eso.predict(h_s, applied_torque_n_m)
        if measurement_rad is not None:
            eso.correct(measurement_rad)
        u0, u = self.law(reference_rad, reference_rate_rad_s, reference_accel_rad_s2)
        self.signals = AxisSignals(reference_rad, eso.z1, eso.z2, eso.z3, u0, u, eso.b0)
        return u


class ReferenceShaper:
    """Second-order reference profile with rate and acceleration limits (the 'transient profile'
    / tracking differentiator of ADRC practice), per axis.

    An attitude step of 10 deg asks a w_c = 10 rad/s loop for ~17 rad/s^2, three times what
    0.12 N m of vane authority gives a 0.02 kg m^2 airframe; the saturated loop then overshoots.
    The shaper moves the reference the controller tracks as fast as the vehicle can follow
    (critically damped at ``bandwidth_rad_s``, |r'| <= rate_max, |r''| <= accel_max) and hands the
    control law the matching reference rate. Constant references (hover, load attach) pass
    unchanged once reached.
    """

    def __init__(self, bandwidth_rad_s: float, rate_max_rad_s: float, accel_max_rad_s2: float,
                 wrap: bool = False) -> None:
        self.bandwidth = float(bandwidth_rad_s)
        self.rate_max = float(rate_max_rad_s)
        self.accel_max = float(accel_max_rad_s2)
        self.wrap = wrap
        self.r = 0.0
        self.r_dot = 0.0
        self.r_ddot = 0.0

    def reset(self, value: float, rate: float = 0.0) -> None:
        self.r = wrap_pi(value) if self.wrap else float(value)
        self.r_dot = max(min(float(rate), self.rate_max), -self.rate_max)
        self.r_ddot = 0.0

    def update(self, h_s: float, target: float, target_rate: float = 0.0
               ) -> tuple[float, float, float]:
        """Advance by h_s towards ``target``; returns (r, r', r'') for the control law."""
        if h_s > 0.0:
            w = self.bandwidth
            e = target - self.r
            if self.wrap:
                e = wrap_pi(e)
            acc = w * w * e + 2.0 * w * (target_rate - self.r_dot)
            acc = max(min(acc, self.accel_max), -self.accel_max)
            r_dot = max(min(self.r_dot + acc * h_s, self.rate_max), -self.rate_max)
            self.r_ddot = (r_dot - self.r_dot) / h_s
            self.r += 0.5 * (self.r_dot + r_dot) * h_s
            self.r_dot = r_dot
            if self.wrap:
                self.r = wrap_pi(self.r)
        return self.r, self.r_dot, self.r_ddot
