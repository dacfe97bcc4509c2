"""6-DOF rigid-body plant of the Ductopus: Newton-Euler in NED/FRD, quaternion attitude, RK4.

Paper Sec. III-D: J w_dot + w x J w = M (full inertia matrix, products allowed), m v_dot = F with
F = m g e3 (NED) + R_ned_frd F_body + F_world. The state is the centre of gravity (CG) of the
vehicle *with* its payloads: position and velocity in NED, attitude q_ned_frd (w, x, y, z), body
rates FRD. The caller supplies the body force and the torque about that CG (the simulator turns
thrust acting at the airframe reference point into a torque about the shifted CG, which is how
the payload torque G_p (l_p + l_3) of Sec. IV-B arises).

Integration is classical fourth-order Runge-Kutta at a fixed step (1 kHz by default) with the
inputs held over the step (zero-order hold). The inner loop is an unrolled RK4 on plain floats:
for 3-vectors in CPython numpy's per-call overhead costs more than the arithmetic. Measured on
the project machine: about 8 us per step unloaded, ~12x faster than the same RK4 on numpy
arrays and ~1.7x faster than a float version with list comprehensions.

Ground contact: a flat floor at ``floor_z_ned_m``; the CG rests ``rest_height_m`` above it. On
the floor the vehicle sits level and still (only yaw kept) until the upward force exceeds its
weight; a descent that reaches the floor ends there (inelastic, no tunnelling) and the impact
speed is recorded. Optional gusts: first-order Gauss-Markov force and torque noise, seeded.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from ..util.params import spec

#: Index of each state in :attr:`RigidBody.s`.
PX, PY, PZ, VX, VY, VZ, QW, QX, QY, QZ, WP, WQ, WR = range(13)


@dataclass(frozen=True)
class PhysicsParams:
    """Integrator and aerodynamic damping of the plant."""

    rate_hz: float = spec(1000.0, "Hz", "fixed RK4 integration rate of the rigid body",
                          lo=50.0, hi=20000.0)
    linear_drag_n_s_m: float = spec(0.05, "N s/m",
                                    "linear translational drag (ASSUMPTION; 0 for an ideal body)",
                                    lo=0.0, hi=10.0)
    angular_drag_n_m_s: float = spec(0.0, "N m s/rad",
                                     "linear rotational damping per axis (ASSUMPTION; the paper "
                                     "lumps it into the ESO's total disturbance)", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class GroundParams:
    """Flat floor under the mocap origin."""

    enabled: bool = spec(True, "", "simulate a floor (false: free space, for physics tests)")
    floor_z_ned_m: float = spec(0.0, "m", "NED z of the floor (the mocap origin is on the floor)",
                                lo=-100.0, hi=100.0)
    rest_height_m: float = spec(0.12, "m",
                                "height of the CG above the floor when resting on the landing "
                                "gear (ASSUMPTION)", lo=0.0, hi=2.0)


@dataclass(frozen=True)
class GustParams:
    """First-order Gauss-Markov gusts (stationary standard deviation, correlation time)."""

    force_std_n: float = spec(0.0, "N", "gust force standard deviation per NED axis", lo=0.0, hi=20.0)
    torque_std_n_m: float = spec(0.0, "N m", "torque noise standard deviation per FRD axis",
                                 lo=0.0, hi=1.0)
    time_constant_s: float = spec(0.5, "s", "correlation time of gusts and torque noise",
                                  lo=0.001, hi=100.0)


class Gusts:
    """Seeded Gauss-Markov process x_{k+1} = a x_k + sqrt(1 - a^2) sigma n_k per axis."""

    def __init__(self, params: GustParams, dt_s: float, seed: int) -> None:
        self.params = params
        self._rng = random.Random(seed)
        self._a = math.exp(-dt_s / params.time_constant_s)
        self._b = math.sqrt(max(0.0, 1.0 - self._a * self._a))
        self.active = params.force_std_n > 0.0 or params.torque_std_n_m > 0.0
        self.force_ned = [0.0, 0.0, 0.0]
        self.torque_frd = [0.0, 0.0, 0.0]
        if self.active:   # start in the stationary distribution
            g = self._rng.gauss
            self.force_ned = [g(0.0, params.force_std_n) for _ in range(3)]
            self.torque_frd = [g(0.0, params.torque_std_n_m) for _ in range(3)]

    def advance(self) -> None:
        if not self.active:
            return
        a, b, g = self._a, self._b, self._rng.gauss
        sf, st = b * self.params.force_std_n, b * self.params.torque_std_n_m
        f, t = self.force_ned, self.torque_frd
        for i in range(3):
            f[i] = a * f[i] + sf * g(0.0, 1.0)
            t[i] = a * t[i] + st * g(0.0, 1.0)


def _inverse3(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=float).reshape(3, 3)
    if not np.allclose(m, m.T, atol=1e-12):
        raise ValueError(f"inertia matrix must be symmetric, got {m.tolist()}")
    eig = np.linalg.eigvalsh(m)
    if eig.min() <= 0.0:
        raise ValueError(f"inertia matrix must be positive definite, eigenvalues {eig.tolist()}")
    # triangle inequality of principal moments (a physical rigid body)
    a, b, c = sorted(eig)
    if a + b < c * (1.0 - 1e-9):
        raise ValueError(f"principal moments {eig.tolist()} violate the triangle inequality: "
                         "no rigid body has this inertia")
    return np.linalg.inv(m)


def inertia_matrix(diagonal: tuple[float, ...], products: tuple[float, ...]) -> np.ndarray:
    """3x3 inertia from (Ixx, Iyy, Izz) and products (Ixy, Ixz, Iyz) as in config/ductopus.yaml.

    The products enter with the usual sign convention J = [[Ixx, -Ixy, -Ixz], ...]."""
    ixx, iyy, izz = diagonal
    ixy, ixz, iyz = products
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]], dtype=float)


class RigidBody:
    """The plant: 13 states as plain floats in :attr:`s` (see PX .. WR)."""

    def __init__(self, mass_kg: float, inertia_kg_m2: np.ndarray, gravity_m_s2: float,
                 physics: PhysicsParams = PhysicsParams(), ground: GroundParams = GroundParams()
                 ) -> None:
        self.physics = physics
        self.ground = ground
        self.gravity = float(gravity_m_s2)
        if not (self.gravity >= 0.0 and math.isfinite(self.gravity)):
            raise ValueError(f"gravity must be finite and >= 0 m/s^2, got {gravity_m_s2}")
        self.dt_s = 1.0 / physics.rate_hz
        self._rest_z = ground.floor_z_ned_m - ground.rest_height_m
        self.s: list[float] = [0.0] * 13
        self.s[QW] = 1.0
        self.grounded = False
        self.last_touchdown_speed_m_s = 0.0
        #: NED acceleration of the CG and body angular acceleration at the start of the last step.
        self.accel_ned = [0.0, 0.0, 0.0]
        self.ang_accel_frd = [0.0, 0.0, 0.0]
        self.set_mass_properties(mass_kg, inertia_kg_m2)

    # --- configuration ----------------------------------------------------------------------
    def set_mass_properties(self, mass_kg: float, inertia_kg_m2: np.ndarray) -> None:
        if not (mass_kg > 0.0 and math.isfinite(mass_kg)):
            raise ValueError(f"mass must be a positive finite number of kg, got {mass_kg}")
        j = np.asarray(inertia_kg_m2, dtype=float).reshape(3, 3)
        self.mass_kg = float(mass_kg)
        self.inertia = j.copy()
        self._j = tuple(float(x) for x in j.ravel())
        self._ji = tuple(float(x) for x in _inverse3(j).ravel())
        self._build_stepper()

    # --- state access -----------------------------------------------------------------------
    def set_state(self, position_ned, velocity_ned, q_ned_frd, body_rate_frd) -> None:
        q = np.asarray(q_ned_frd, dtype=float)
        q = q / np.linalg.norm(q)
        self.s = [*map(float, position_ned), *map(float, velocity_ned), *map(float, q),
                  *map(float, body_rate_frd)]
        self.grounded = False
        if self.ground.enabled and self.s[PZ] >= self.rest_z() - 1e-9:
            self._touch_down()

    def rest_z(self) -> float:
        """NED z of the CG resting on the floor."""
        return self._rest_z

    @property
    def position_ned(self) -> np.ndarray:
        return np.array(self.s[0:3])

    @property
    def velocity_ned(self) -> np.ndarray:
        return np.array(self.s[3:6])

    @property
    def q_ned_frd(self) -> np.ndarray:
        return np.array(self.s[6:10])

    @property
    def body_rate_frd(self) -> np.ndarray:
        return np.array(self.s[10:13])

    def rotation(self) -> tuple[float, ...]:
        """R_ned_frd row-major as 9 floats."""
        _, _, _, _, _, _, qw, qx, qy, qz, _, _, _ = self.s
        return (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
                2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
                2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))

    def kinetic_energy_j(self) -> float:
        w = self.body_rate_frd
        v = self.velocity_ned
        return 0.5 * self.mass_kg * float(v @ v) + 0.5 * float(w @ self.inertia @ w)

    def angular_momentum_ned(self) -> np.ndarray:
        r = np.array(self.rotation()).reshape(3, 3)
        return r @ (self.inertia @ self.body_rate_frd)

    # --- dynamics ---------------------------------------------------------------------------
    def _build_stepper(self) -> None:
        """Bind the constants into a closure: locals are the fastest variables in CPython."""
        m_inv = 1.0 / self.mass_kg
        g = self.gravity
        drag = self.physics.linear_drag_n_s_m
        adrag = self.physics.angular_drag_n_m_s
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._j
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self._ji
        sqrt = math.sqrt

        def deriv(vx, vy, vz, qw, qx, qy, qz, wp, wq, wr, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz):
            # R_ned_frd third column (thrust axis); the rest only if the body force has x/y parts
            r02 = 2 * (qx * qz + qw * qy)
            r12 = 2 * (qy * qz - qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            if fbx or fby:
                fx = (1 - 2 * (qy * qy + qz * qz)) * fbx + 2 * (qx * qy - qw * qz) * fby + r02 * fbz
                fy = 2 * (qx * qy + qw * qz) * fbx + (1 - 2 * (qx * qx + qz * qz)) * fby + r12 * fbz
                fz = 2 * (qx * qz - qw * qy) * fbx + 2 * (qy * qz + qw * qx) * fby + r22 * fbz
            else:
                fx, fy, fz = r02 * fbz, r12 * fbz, r22 * fbz
            hx = j00 * wp + j01 * wq + j02 * wr
            hy = j10 * wp + j11 * wq + j12 * wr
            hz = j20 * wp + j21 * wq + j22 * wr
            mx = tx - (wq * hz - wr * hy) - adrag * wp
            my = ty - (wr * hx - wp * hz) - adrag * wq
            mz = tz - (wp * hy - wq * hx) - adrag * wr
            return ((fx + fwx - drag * vx) * m_inv, (fy + fwy - drag * vy) * m_inv,
                    (fz + fwz - drag * vz) * m_inv + g,
                    -0.5 * (qx * wp + qy * wq + qz * wr), 0.5 * (qw * wp + qy * wr - qz * wq),
                    0.5 * (qw * wq + qz * wp - qx * wr), 0.5 * (qw * wr + qx * wq - qy * wp),
                    i00 * mx + i01 * my + i02 * mz, i10 * mx + i11 * my + i12 * mz,
                    i20 * mx + i21 * my + i22 * mz)

        def rk4(s, dt, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz):
            """Classical RK4, unrolled; returns the new state and the start-of-step accelerations."""
            px, py, pz, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr = s
            h = 0.5 * dt
            a1, b1, c1, e1, f1, g1, k1, l1, m1, n1 = deriv(
                vx, vy, vz, qw, qx, qy, qz, wp, wq, wr, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz)
            vx2, vy2, vz2 = vx + h * a1, vy + h * b1, vz + h * c1
            a2, b2, c2, e2, f2, g2, k2, l2, m2, n2 = deriv(
                vx2, vy2, vz2, qw + h * e1, qx + h * f1, qy + h * g1, qz + h * k1,
                wp + h * l1, wq + h * m1, wr + h * n1, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz)
            vx3, vy3, vz3 = vx + h * a2, vy + h * b2, vz + h * c2
            a3, b3, c3, e3, f3, g3, k3, l3, m3, n3 = deriv(
                vx3, vy3, vz3, qw + h * e2, qx + h * f2, qy + h * g2, qz + h * k2,
                wp + h * l2, wq + h * m2, wr + h * n2, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz)
            vx4, vy4, vz4 = vx + dt * a3, vy + dt * b3, vz + dt * c3
            a4, b4, c4, e4, f4, g4, k4, l4, m4, n4 = deriv(
                vx4, vy4, vz4, qw + dt * e3, qx + dt * f3, qy + dt * g3, qz + dt * k3,
                wp + dt * l3, wq + dt * m3, wr + dt * n3, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz)
            d = dt / 6.0
            qw_ = qw + d * (e1 + 2 * (e2 + e3) + e4)
            qx_ = qx + d * (f1 + 2 * (f2 + f3) + f4)
            qy_ = qy + d * (g1 + 2 * (g2 + g3) + g4)
            qz_ = qz + d * (k1 + 2 * (k2 + k3) + k4)
            n = 1.0 / sqrt(qw_ * qw_ + qx_ * qx_ + qy_ * qy_ + qz_ * qz_)
            return ([px + d * (vx + 2 * (vx2 + vx3) + vx4), py + d * (vy + 2 * (vy2 + vy3) + vy4),
                     pz + d * (vz + 2 * (vz2 + vz3) + vz4),
                     vx + d * (a1 + 2 * (a2 + a3) + a4), vy + d * (b1 + 2 * (b2 + b3) + b4),
                     vz + d * (c1 + 2 * (c2 + c3) + c4),
                     qw_ * n, qx_ * n, qy_ * n, qz_ * n,
                     wp + d * (l1 + 2 * (l2 + l3) + l4), wq + d * (m1 + 2 * (m2 + m3) + m4),
                     wr + d * (n1 + 2 * (n2 + n3) + n4)],
                    [a1, b1, c1], [l1, m1, n1])

        self._rk4 = rk4

    def derivative(self, force_body_frd, torque_body_frd, force_world_ned=(0.0, 0.0, 0.0)
                   ) -> np.ndarray:
        """State derivative (13) at the current state, for tests and linearisation."""
        s = self.s
        new, acc, ang = self._rk4(s, 0.0, *force_body_frd, *force_world_ned, *torque_body_frd)
        return np.array([*s[3:6], *acc, *self._qdot(), *ang])

    def _qdot(self) -> tuple[float, float, float, float]:
        _, _, _, _, _, _, qw, qx, qy, qz, wp, wq, wr = self.s
        return (-0.5 * (qx * wp + qy * wq + qz * wr), 0.5 * (qw * wp + qy * wr - qz * wq),
                0.5 * (qw * wq + qz * wp - qx * wr), 0.5 * (qw * wr + qx * wq - qy * wp))

    def step(self, force_body_frd: tuple[float, float, float],
             torque_body_frd: tuple[float, float, float],
             force_world_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Advance one fixed step dt_s with the forces (N) and torque about the CG (N m) held."""
        fbx, fby, fbz = force_body_frd
        fwx, fwy, fwz = force_world_ned
        tx, ty, tz = torque_body_frd
        if self.grounded:
            if not self._lifts_off(fbx, fby, fbz, fwz):
                return
            self.grounded = False
        out, self.accel_ned, self.ang_accel_frd = self._rk4(
            self.s, self.dt_s, fbx, fby, fbz, fwx, fwy, fwz, tx, ty, tz)
        self.s = out
        if out[PZ] > self._rest_z and self.ground.enabled:
            self.last_touchdown_speed_m_s = math.sqrt(out[VX] ** 2 + out[VY] ** 2 + out[VZ] ** 2)
            self._touch_down()

    def _lifts_off(self, fbx: float, fby: float, fbz: float, fwz: float) -> bool:
        """On the floor (level): does the net vertical force point up?"""
        r = self.rotation()
        down = r[6] * fbx + r[7] * fby + r[8] * fbz + fwz + self.mass_kg * self.gravity
        return down < 0.0

    def _touch_down(self) -> None:
        """Rest on the floor: level, still, yaw kept (an inelastic landing)."""
        s = self.s
        qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        self.s = [s[PX], s[PY], self.rest_z(), 0.0, 0.0, 0.0,
                  math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2), 0.0, 0.0, 0.0]
        self.grounded = True
        self.accel_ned = [0.0, 0.0, 0.0]
        self.ang_accel_frd = [0.0, 0.0, 0.0]
