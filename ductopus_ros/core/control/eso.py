"""Third-order linear extended state observer (ESO) for one second-order axis (paper Sec. V-B).

Plant per axis: y'' = b0 u + f, extended state x = [y, y', f], f the total disturbance.

Two discretisations:

* ``"current"`` (the paper's choice, Miklosovic, Radke & Gao 2006): exact zero-order-hold
  prediction ``x_bar = Phi(h) x + Gamma(h) u`` with Phi = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]],
  Gamma = [b0 h^2/2, b0 h, 0], then a correction with the *current* measurement
  ``x = x_bar + L_c (y - x_bar_1)``. With all observer poles at beta = exp(-w_o h):
  L_c = [1 - beta^3, 3/(2h) (1 - beta)^2 (1 + beta), (1 - beta)^3 / h^2].
* ``"euler"``: forward Euler of the continuous observer with L = [3 w_o, 3 w_o^2, w_o^3]
  (Gao 2003 bandwidth tuning), the correction h L (y - z1) applied after the Euler prediction;
  kept for comparison: its poles move away from exp(-w_o h) as w_o h grows and it goes unstable
  for w_o h of order 1, where the current estimator is exact for any h.

Timing: the observer keeps its own notion of "time since the last correction". Predict-only steps
(no new measurement) chain exactly under ZOH (Phi(a) Phi(b) = Phi(a + b)), so the state at the
next measurement is the exact ZOH prediction over the whole real interval, and the correction
gains are computed in closed form for that actual interval h. The error dynamics between
corrections are then exactly (I - L_c C) Phi(h), whose eigenvalues are all beta.

Angles that wrap (yaw) set ``wrap=True``: the innovation is wrapped to (-pi, pi] and z1 is kept
in (-pi, pi].

Pure Python floats on purpose: three states per axis are cheaper as scalars than as numpy arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..util.frames import wrap_angle

DISCRETIZATIONS = ("current", "euler")

def current_gains(w_o_rad_s: float, h_s: float) -> tuple[float, float, float]:
    """Closed-form correction gains L_c of the current discrete ESO, all poles at exp(-w_o h)."""
    if h_s <= 0.0:
        raise ValueError(f"ESO correction interval must be positive, got h = {h_s} s")
    beta = math.exp(-w_o_rad_s * h_s)
    one_m = 1.0 - beta
    return (1.0 - beta ** 3,
            1.5 / h_s * one_m * one_m * (1.0 + beta),
            one_m ** 3 / (h_s * h_s))


def continuous_gains(w_o_rad_s: float) -> tuple[float, float, float]:
    """Bandwidth-parameterised continuous ESO gains L = [3 w_o, 3 w_o^2, w_o^3] (Gao 2003)."""
    return 3.0 * w_o_rad_s, 3.0 * w_o_rad_s ** 2, w_o_rad_s ** 3


@dataclass(frozen=True)
class EsoEstimate:
    """The observer state: angle (rad), rate (rad/s), total disturbance (rad/s^2)."""

    z1: float
    z2: float
    z3: float


class ExtendedStateObserver:
    """Third-order linear ESO of one axis with real-elapsed-time predict and correct steps."""

    def __init__(self, w_o_rad_s: float, b0: float, discretization: str = "current",
                 wrap: bool = False) -> None:
        if discretization not in DISCRETIZATIONS:
            raise ValueError(f"discretization = {discretization!r}: expected one of {DISCRETIZATIONS}")
        if not (math.isfinite(w_o_rad_s) and w_o_rad_s > 0.0):
            raise ValueError(f"observer bandwidth w_o = {w_o_rad_s}: expected a positive number (rad/s)")
        if not (math.isfinite(b0) and b0 != 0.0):
            raise ValueError(f"control gain b0 = {b0}: expected a finite non-zero number")
        self.w_o = float(w_o_rad_s)
        self.b0 = float(b0)
        self.discretization = discretization
        self.wrap = wrap
        self.z1 = 0.0
        self.z2 = 0.0
        self.z3 = 0.0
        self._since_correction_s = 0.0
        self._gain_cache: tuple[float, float, float, float, float] = (-1.0, -1.0, 0.0, 0.0, 0.0)

    # --- configuration --------------------------------------------------------------------
    def set_bandwidth(self, w_o_rad_s: float) -> None:
        """New observer bandwidth; the state is kept (no jump in the estimate)."""
        if not (math.isfinite(w_o_rad_s) and w_o_rad_s > 0.0):
            raise ValueError(f"observer bandwidth w_o = {w_o_rad_s}: expected a positive number (rad/s)")
        self.w_o = float(w_o_rad_s)

    def set_b0(self, b0: float) -> None:
        """New control gain; the state is kept (z3 absorbs the change at the observer bandwidth)."""
        if not (math.isfinite(b0) and b0 != 0.0):
            raise ValueError(f"control gain b0 = {b0}: expected a finite non-zero number")
        self.b0 = float(b0)

    def reset(self, z1: float, z2: float = 0.0, z3: float = 0.0) -> None:
        """Bumpless start: estimate = the measured angle and rate, no disturbance."""
        self.z1 = wrap_angle(z1) if self.wrap else float(z1)
        self.z2 = float(z2)
        self.z3 = float(z3)
        self._since_correction_s = 0.0

    @property
    def estimate(self) -> EsoEstimate:
        return EsoEstimate(self.z1, self.z2, self.z3)

    @property
    def since_correction_s(self) -> float:
        return self._since_correction_s

    # --- steps ----------------------------------------------------------------------------
    def _propagate(self, z1: float, z2: float, h_s: float, u: float) -> tuple[float, float]:
        """(z1, z2) after h_s seconds with input u held; z3 is constant in prediction."""
        if self.discretization == "current":
            acc = self.z3 + self.b0 * u
            return z1 + (h_s * z2 + 0.5 * h_s * h_s * acc), z2 + h_s * acc
        # forward Euler of z' = A z + B u (the correction part is applied in correct())
        return z1 + h_s * z2, z2 + h_s * (self.z3 + self.b0 * u)

    def predict(self, h_s: float, u: float) -> None:
        """Advance the estimate by h_s seconds with input u held (ZOH) over the interval."""
        if h_s <= 0.0:
            return
        self.z1, self.z2 = self._propagate(self.z1, self.z2, h_s, u)
        if self.wrap:
            self.z1 = wrap_angle(self.z1)
        self._since_correction_s += h_s

    def predicted(self, segments) -> tuple[float, float, float]:
        """The estimate carried over ``segments`` of (h_s, u), without changing the observer."""
        z1, z2 = self.z1, self.z2
        for h, u in segments:
            z1, z2 = self._propagate(z1, z2, h, u)
        if self.wrap and segments:
            z1 = wrap_angle(z1)
        return z1, z2, self.z3

    def gains(self, h_s: float) -> tuple[float, float, float]:
        """Correction gains for a correction interval of h_s seconds (cached for a repeated h)."""
        w, h, l1, l2, l3 = self._gain_cache
        if w == self.w_o and h == h_s:
            return l1, l2, l3
        if self.discretization == "current":
            g = current_gains(self.w_o, h_s)
        else:
            c1, c2, c3 = continuous_gains(self.w_o)
            g = (h_s * c1, h_s * c2, h_s * c3)
        self._gain_cache = (self.w_o, h_s, g[0], g[1], g[2])
        return g

    def correct(self, y: float, h_s: float | None = None) -> float:
        """Correct with measurement y; h_s is the interval since the previous correction
        (default: the predicted time accumulated since then). Returns the innovation."""
        h = self._since_correction_s if h_s is None else h_s
        e = y - self.z1
        if self.wrap:
            e = wrap_angle(e)
        if h > 0.0:
            l1, l2, l3 = self.gains(h)
            self.z1 += l1 * e
            self.z2 += l2 * e
            self.z3 += l3 * e
            if self.wrap:
                self.z1 = wrap_angle(self.z1)
        self._since_correction_s = 0.0
        return e

    def error_matrix(self, h_s: float) -> list[list[float]]:
        """The estimation-error transition over one correction interval, for analysis/tests:
        (I - G C) M with M = Phi(h) (current) or I + h A (euler) and G the correction gains."""
        g = self.gains(h_s)
        h = h_s
        if self.discretization == "current":
            m = [[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]]
        else:
            m = [[1.0, h, 0.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]]
        return [[m[i][j] - g[i] * m[0][j] for j in range(3)] for i in range(3)]
