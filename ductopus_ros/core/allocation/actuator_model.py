"""Forward actuator model (effectiveness): rotor speeds and vane angles -> body wrench.

Paper Sec. III-A/B/E. Thrust T = C_Tz1 W1^2 + C_Tz2 W2^2 acts along body -z (upwards); rotor yaw
torque tau_z = C_Mz1 W1^2 + C_Mz2 W2^2. Vanes: M_vane = k [-l1 0 l1 0; 0 -l1 0 l1; l2 l2 l2 l2] delta
with k l1 = C_Mdelta / 2, so that the paper's allocation ddelta_x = -delta_1 = delta_3 gives
tau_x = C_Mdelta ddelta_x. Vane torque scales with the outlet airspeed squared, i.e. with the
mean rotor speed squared relative to the identification speed, when ``airspeed_scaling`` is on.

Used by the allocator (to report the achieved wrench and to invert it) and by the simulator's
plant, so the two can never disagree about the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..util.params import RotorParams, VaneParams


@dataclass(frozen=True)
class Wrench:
    """Body wrench: thrust (N, along -z body, i.e. upwards) and torque (N m, FRD)."""

    thrust_n: float
    torque_n_m: np.ndarray  # shape (3,)


def vane_moment_matrix(vane: VaneParams) -> np.ndarray:
    """3x4 map from vane angles (units) to body torque at the reference airspeed (N m)."""
    k_l1 = vane.c_m_delta / 2.0
    k_l2 = k_l1 * vane.l2_over_l1
    return np.array([[-k_l1, 0.0, k_l1, 0.0],
                     [0.0, -k_l1, 0.0, k_l1],
                     [k_l2, k_l2, k_l2, k_l2]])


def airspeed_factor(rotor_speed_rad_s: np.ndarray, vane: VaneParams) -> float:
    """(mean W / W_ref)^2 when airspeed scaling is on, else 1."""
    if not vane.airspeed_scaling:
        return 1.0
    w2 = float(np.mean(np.square(rotor_speed_rad_s)))
    return w2 / vane.hover_speed_ref_rad_s ** 2


def wrench_from_actuators(rotor_speed_rad_s: np.ndarray, vane_angle: np.ndarray,
                          rotor: RotorParams, vane: VaneParams,
                          airspeed_scaled: bool | None = None) -> Wrench:
    """Body wrench produced by rotor speeds (rad/s, [W1, W2]) and vane angles (units, 4)."""
    w = np.asarray(rotor_speed_rad_s, dtype=float)
    d = np.asarray(vane_angle, dtype=float)
    w2 = w * w
    thrust = float(rotor.c_tz[0] * w2[0] + rotor.c_tz[1] * w2[1])
    tau = vane_moment_matrix(vane) @ d
    scaled = vane.airspeed_scaling if airspeed_scaled is None else airspeed_scaled
    if scaled:
        tau = tau * airspeed_factor(w, vane)
    tau[2] += rotor.c_mz[0] * w2[0] + rotor.c_mz[1] * w2[1]
    return Wrench(thrust, tau)


def rotor_speed_sq_for(thrust_n: float, tau_z_n_m: float, rotor: RotorParams) -> np.ndarray:
    """Solve the paper's 2x2 system [C_Tz1 C_Tz2; C_Mz1 C_Mz2] [W1^2 W2^2] = [T, tau_z]."""
    a = np.array([[rotor.c_tz[0], rotor.c_tz[1]], [rotor.c_mz[0], rotor.c_mz[1]]])
    return np.linalg.solve(a, np.array([thrust_n, tau_z_n_m]))
