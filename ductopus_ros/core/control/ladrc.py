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

Measurement delay. A mocap sample is some milliseconds old when it reaches the controller
(exposure to delivery, the network, ingest, the DDS hop; more when the computer is busy). An ESO
that corrects with an old angle as if it were the present one misreads the delay as disturbance
and loses phase margin: in the 6-DOF core simulator 15 ms of latency is enough for a 25 g attach
to start a limit cycle. With ``delay_compensation_max_s`` > 0 the axis keeps the applied-torque
history of the last moments and runs the observer at the *capture* time of the newest sample:
on a sample of age a it predicts the delayed estimate up to ``now - a`` with the torques that
really acted, corrects there, and the control law uses that estimate predicted forward to now
over the torques applied since (a Smith-predictor-like output predictor built from the ESO's own
model). Ages above the limit are treated as the limit; with age 0 the axis is the paper's ESO.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from ..util.frames import wrap_angle
from .eso import ExtendedStateObserver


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
    """ESO + PD-on-estimate control law of one axis; output is a torque (N m).

    ``self.eso`` is the observer at the capture time of the newest measurement; ``self.z`` the
    estimate at the present instant that the control law uses (equal to the observer's when there
    is no delay compensation or the measurement age is 0).
    """

    def __init__(self, w_c_rad_s: float, w_o_rad_s: float, b0: float,
                 discretization: str = "current", wrap: bool = False,
                 actuator: ActuatorLag | None = None,
                 delay_compensation_max_s: float = 0.0) -> None:
        check_bandwidths(w_c_rad_s, w_o_rad_s)
        self.eso = ExtendedStateObserver(w_o_rad_s, b0, discretization, wrap)
        self.wrap = wrap
        self.actuator = actuator
        self.delay_max_s = max(float(delay_compensation_max_s), 0.0)
        # input segments (h, u) applied after the observer's time, oldest first; their total span
        self._segments: deque[tuple[float, float]] = deque()
        self._span_s = 0.0
        self.z = (0.0, 0.0, 0.0)
        self.last_age_s = 0.0          # age the last correction was applied at (after clamping)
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

    def set_delay_compensation(self, max_s: float) -> None:
        """New limit of the compensated measurement age (0: off); the estimate is kept."""
        self.delay_max_s = max(float(max_s), 0.0)
        self._trim(self.delay_max_s)

    @property
    def b0(self) -> float:
        return self.eso.b0

    def reset(self, angle_rad: float, rate_rad_s: float = 0.0) -> None:
        """Bumpless (re)start from the measured state, no disturbance estimate."""
        self.eso.reset(angle_rad, rate_rad_s, 0.0)
        self._segments.clear()
        self._span_s = 0.0
        self.z = (self.eso.z1, self.eso.z2, self.eso.z3)
        if self.actuator is not None:
            self.actuator.reset(0.0)

    def set_disturbance(self, z3: float) -> None:
        """Set the total-disturbance estimate (bumpless parameter changes)."""
        self.eso.z3 = float(z3)

    # --- the delayed observer and its forward prediction ------------------------------------
    def _advance_observer(self, dt_s: float) -> None:
        """Move the observer dt_s forward through the recorded input segments."""
        eso, seg = self.eso, self._segments
        while dt_s > 1e-12 and seg:
            h, u = seg[0]
            if h <= dt_s + 1e-12:
                seg.popleft()
                eso.predict(h, u)
                self._span_s -= h
                dt_s -= h
            else:
                eso.predict(dt_s, u)
                seg[0] = (h - dt_s, u)
                self._span_s -= dt_s
                dt_s = 0.0
        if not seg:
            self._span_s = 0.0

    def _trim(self, keep_s: float) -> None:
        """Keep at most ``keep_s`` of input history (older inputs go into the observer)."""
        if self._span_s > keep_s:
            self._advance_observer(self._span_s - keep_s)

    def _predict_now(self) -> tuple[float, float, float]:
        """The observer's estimate carried to the present over the inputs applied since
        (stored in ``self.z`` and returned)."""
        self.z = self.eso.predicted(self._segments)
        return self.z

    def law(self, reference_rad: float, reference_rate_rad_s: float = 0.0,
            reference_accel_rad_s2: float = 0.0) -> tuple[float, float]:
        """(u0, u) of the paper's control law for the current estimate (plus the reference
        rate and acceleration feed-forward of a shaped reference; both 0 in the paper)."""
        z1, z2, z3 = self._predict_now()
        e = reference_rad - z1
        if self.wrap:
            e = wrap_angle(e)
        u0 = self.kp * e + self.kd * (reference_rate_rad_s - z2) + reference_accel_rad_s2
        return u0, (u0 - z3) / self.eso.b0

    def update(self, h_s: float, measurement_rad: float | None, applied_torque_n_m: float,
               reference_rad: float, reference_rate_rad_s: float = 0.0,
               rate_rad_s: float | None = None, reference_accel_rad_s2: float = 0.0,
               measurement_age_s: float = 0.0) -> float:
        """One control step.

        h_s: real time since the previous step, over which ``applied_torque_n_m`` acted.
        measurement_rad: the new angle measurement, or None for a predict-only step.
        rate_rad_s: unused (the ESO estimates the rate); present for interface parity with PID.
        measurement_age_s: how long before now the measurement was captured (compensated up to
        ``delay_compensation_max_s``).
        Returns the torque demand (N m) before limits.
        """
        if self.actuator is not None:
            applied_torque_n_m = self.actuator.advance(h_s, applied_torque_n_m)
        if h_s > 0.0:
            self._segments.append((h_s, applied_torque_n_m))
            self._span_s += h_s
        limit = self.delay_max_s
        if measurement_rad is not None:
            age = measurement_age_s if measurement_age_s == measurement_age_s else 0.0
            age = min(max(age, 0.0), limit)
            # the observer goes to the capture instant (never backwards: an age beyond the
            # recorded history corrects at the observer's own time)
            self._trim(age)
            self.eso.correct(measurement_rad)
            self.last_age_s = self._span_s
        else:
            self._trim(limit)
        u0, u = self.law(reference_rad, reference_rate_rad_s, reference_accel_rad_s2)
        z1, z2, z3 = self.z
        self.signals = AxisSignals(reference_rad, z1, z2, z3, u0, u, self.eso.b0)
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
        self.r = wrap_angle(value) if self.wrap else float(value)
        self.r_dot = max(min(float(rate), self.rate_max), -self.rate_max)
        self.r_ddot = 0.0

    def update(self, h_s: float, target: float, target_rate: float = 0.0
               ) -> tuple[float, float, float]:
        """Advance by h_s towards ``target``; returns (r, r', r'') for the control law."""
        if h_s > 0.0:
            w = self.bandwidth
            e = target - self.r
            if self.wrap:
                e = wrap_angle(e)
            acc = w * w * e + 2.0 * w * (target_rate - self.r_dot)
            acc = max(min(acc, self.accel_max), -self.accel_max)
            r_dot = max(min(self.r_dot + acc * h_s, self.rate_max), -self.rate_max)
            self.r_ddot = (r_dot - self.r_dot) / h_s
            self.r += 0.5 * (self.r_dot + r_dot) * h_s
            self.r_dot = r_dot
            if self.wrap:
                self.r = wrap_angle(self.r)
        return self.r, self.r_dot, self.r_ddot
