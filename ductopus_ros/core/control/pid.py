"""PID baseline for one attitude axis, with the same interface as :class:`.ladrc.LadrcAxis`.

Angle P + rate D (on the measured body rate, not the differentiated error, so reference steps do
not kick) + integral, in acceleration units scaled by the inertia:

    tau = I (k_p (r - y) + k_d (r' - y') + k_i \\int (r - y) dt).

The P and D parts are implemented as an angle -> rate cascade, k_d (sat(k_p/k_d e + r') - y'),
with the rate demand limited to ``rate_max_rad_s`` (as PX4 does); for small errors it is exactly
the parallel form above. Anti-windup from saturation: the integral does not grow while the
allocator reports the axis saturated in the direction the error would push it (conditional
integration), and its torque is clamped to ``integral_limit_n_m``.

Default tuning (see config/attitude_controller.yaml) puts the closed-loop poles of the
rigid-body axis at the same bandwidth as the LADRC's controller (k_p = w^2 (1 + 2 a), k_d =
w (2 + a), k_i = a w^3 for poles at -w, -w, -a w), so benchmarks compare like with like.
"""
from __future__ import annotations

import math

from ..util.frames import wrap_angle
from .ladrc import AxisSignals


def pid_gains_for_bandwidth(w_rad_s: float, integral_ratio: float = 0.5) -> tuple[float, float, float]:
    """(k_p, k_d, k_i) placing the rigid-body axis poles at -w, -w and -integral_ratio * w."""
    a = integral_ratio
    return w_rad_s ** 2 * (1.0 + 2.0 * a), w_rad_s * (2.0 + a), a * w_rad_s ** 3


class PidAxis:
    """Angle-P, rate-D, integral controller of one axis; output is a torque (N m)."""

    def __init__(self, kp: float, kd: float, ki: float, inertia_kg_m2: float,
                 integral_limit_n_m: float, wrap: bool = False,
                 rate_max_rad_s: float = math.inf) -> None:
        self.wrap = wrap
        self.rate_max_rad_s = rate_max_rad_s
        self.set_gains(kp, kd, ki, inertia_kg_m2, integral_limit_n_m)
        self.integral = 0.0          # rad/s^2 (acceleration units)
        self._y = 0.0
        self._rate = 0.0
        self._since_measurement_s = 0.0
        self.saturation = 0           # +1 / -1: last output clipped above / below, 0: not
        self.signals = AxisSignals(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0 / inertia_kg_m2)

    def set_gains(self, kp: float, kd: float, ki: float, inertia_kg_m2: float,
                  integral_limit_n_m: float) -> None:
        for name, v in (("kp", kp), ("kd", kd), ("ki", ki), ("integral_limit_n_m", integral_limit_n_m)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PID {name} = {v}: expected a finite number >= 0")
        if not (math.isfinite(inertia_kg_m2) and inertia_kg_m2 > 0.0):
            raise ValueError(f"inertia = {inertia_kg_m2}: expected a positive number (kg m^2)")
        self.kp, self.kd, self.ki = float(kp), float(kd), float(ki)
        self.inertia = float(inertia_kg_m2)
        self.integral_limit_n_m = float(integral_limit_n_m)

    @property
    def b0(self) -> float:
        return 1.0 / self.inertia

    def reset(self, angle_rad: float, rate_rad_s: float = 0.0) -> None:
        self.integral = 0.0
        self._y = wrap_angle(angle_rad) if self.wrap else float(angle_rad)
        self._rate = float(rate_rad_s)
        self._since_measurement_s = 0.0

    def law(self, reference_rad: float, reference_rate_rad_s: float = 0.0,
            reference_accel_rad_s2: float = 0.0) -> tuple[float, float]:
        e = reference_rad - self._y
        if self.wrap:
            e = wrap_angle(e)
        if self.kd > 0.0:
            # k_p e + k_d (r' - y') written as k_d (rate_sp - y') with rate_sp = k_p/k_d e + r',
            # and rate_sp limited (PX4-style angle -> rate cascade): identical for small errors,
            # but a large attitude step asks for a bounded rate instead of winding the vanes
            # into saturation and overshooting.
            lim = self.rate_max_rad_s
            rate_sp = min(max(self.kp / self.kd * e + reference_rate_rad_s, -lim), lim)
            u0 = self.kd * (rate_sp - self._rate) + self.integral + reference_accel_rad_s2
        else:
            u0 = self.kp * e + self.integral + reference_accel_rad_s2
        return u0, self.inertia * u0

    def update(self, h_s: float, measurement_rad: float | None, applied_torque_n_m: float,
               reference_rad: float, reference_rate_rad_s: float = 0.0,
               rate_rad_s: float | None = None, reference_accel_rad_s2: float = 0.0) -> float:
        """One step; P and D use the latest measurement (held between samples), the integral
        advances only when a new measurement arrives, by the real time since the previous one."""
        self._since_measurement_s += max(h_s, 0.0)
        if measurement_rad is not None:
            self._y = wrap_angle(measurement_rad) if self.wrap else float(measurement_rad)
            if rate_rad_s is not None:
                self._rate = float(rate_rad_s)
            e = reference_rad - self._y
            if self.wrap:
                e = wrap_angle(e)
            if not (self.saturation * e > 0.0):
                self.integral += self.ki * e * self._since_measurement_s
                lim = self.integral_limit_n_m / self.inertia
                self.integral = min(max(self.integral, -lim), lim)
            self._since_measurement_s = 0.0
        u0, u = self.law(reference_rad, reference_rate_rad_s, reference_accel_rad_s2)
        self.signals = AxisSignals(reference_rad, self._y, self._rate, -self.integral, u0, u, self.b0)
        return u
