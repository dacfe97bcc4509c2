"""Rigid-body plant (core/sim/dynamics.py) against analytic results: free fall, hover, torques,
conservation of energy and angular momentum, ground contact, gusts."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ductopus_ros.core.sim.dynamics import (
    GroundParams,
    GustParams,
    Gusts,
    PhysicsParams,
    RigidBody,
    inertia_matrix,
)
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util.params import VehicleParams

V = VehicleParams()
G = V.body.gravity_m_s2
M = V.body.mass_kg
J = inertia_matrix(V.body.inertia_kg_m2, V.body.inertia_products_kg_m2)
FREE = GroundParams(enabled=False)
IDEAL = PhysicsParams(linear_drag_n_s_m=0.0, angular_drag_n_m_s=0.0)


def body(physics=IDEAL, ground=FREE, inertia=J, z=-10.0) -> RigidBody:
    b = RigidBody(M, inertia, G, physics, ground)
    b.set_state((0, 0, z), (0, 0, 0), F.IDENTITY, (0, 0, 0))
    return b


def run(b: RigidBody, seconds: float, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> None:
    for _ in range(int(round(seconds / b.dt_s))):
        b.step(force, torque)


def test_free_fall_matches_half_g_t_squared_to_1e9():
    b = body()
    run(b, 1.0)
    assert b.s[2] == pytest.approx(-10.0 + 0.5 * G, abs=1e-9)
    assert b.s[5] == pytest.approx(G, abs=1e-9)
    assert np.allclose(b.s[6:10], [1, 0, 0, 0], atol=1e-12)


def test_hover_thrust_equal_weight_holds_position_for_10s():
    b = body(physics=PhysicsParams())          # with drag: still an equilibrium
    run(b, 10.0, force=(0.0, 0.0, -M * G))
    assert np.allclose(b.s[0:6], [0, 0, -10, 0, 0, 0], atol=1e-9)


def test_tilted_thrust_accelerates_horizontally_by_g_tan_tilt():
    b = body()
    tilt = math.radians(10)
    b.set_state((0, 0, -10), (0, 0, 0), F.quat_from_euler_zyx(0.0, tilt, 0.0), (0, 0, 0))
    # pitch up (nose up) tilts thrust backwards: to hold altitude T = mg / cos(tilt)
    run(b, 1.0, force=(0.0, 0.0, -M * G / math.cos(tilt)))
    assert b.s[3] == pytest.approx(-G * math.tan(tilt), rel=1e-9)
    assert b.s[5] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_torque_gives_angular_acceleration_tau_over_inertia(axis):
    b = body()
    tau = [0.0, 0.0, 0.0]
    tau[axis] = 0.05
    run(b, 0.2, torque=tuple(tau))
    expected = 0.05 / V.body.inertia_kg_m2[axis] * 0.2
    assert b.s[10 + axis] == pytest.approx(expected, rel=1e-9)
    others = [b.s[10 + i] for i in range(3) if i != axis]
    assert np.allclose(others, 0.0, atol=1e-12)
    # the angle about that axis is 1/2 alpha t^2
    rpy = F.euler_zyx_from_quat(b.s[6:10])
    assert rpy[axis] == pytest.approx(0.5 * 0.05 / V.body.inertia_kg_m2[axis] * 0.2 ** 2, rel=1e-6)


def test_full_inertia_torque_response_is_inverse_inertia_times_torque():
    j = inertia_matrix((0.02, 0.025, 0.03), (0.002, -0.001, 0.0015))
    b = body(inertia=j)
    tau = np.array([0.01, -0.02, 0.015])
    d = b.derivative((0, 0, 0), tuple(tau))
    assert np.allclose(d[10:13], np.linalg.solve(j, tau), rtol=1e-12)


def test_free_rigid_body_conserves_energy_and_angular_momentum_over_20s():
    # asymmetric body with products of inertia, tumbling about an axis near the unstable middle one
    j = inertia_matrix((0.02, 0.025, 0.035), (0.003, -0.002, 0.001))
    b = body(inertia=j)
    b.set_state((0, 0, 0), (1.0, -2.0, 0.5), F.quat_from_euler_zyx(0.3, -0.2, 1.0), (2.0, 5.0, -1.0))
    b.gravity = 0.0
    b._build_stepper()
    e0, h0 = b.kinetic_energy_j(), b.angular_momentum_ned()
    run(b, 20.0)
    assert b.kinetic_energy_j() == pytest.approx(e0, rel=1e-7)
    assert np.allclose(b.angular_momentum_ned(), h0, rtol=0, atol=1e-8 * np.linalg.norm(h0))
    assert abs(np.linalg.norm(b.s[6:10]) - 1.0) < 1e-12


def test_falling_body_conserves_mechanical_energy():
    b = body()
    b.set_state((0, 0, -50.0), (3.0, 1.0, -4.0), F.IDENTITY, (0, 0, 0))
    def energy() -> float:
        return 0.5 * M * sum(v * v for v in b.s[3:6]) + M * G * (-b.s[2])   # KE + m g h
    e0 = energy()
    run(b, 2.0)
    assert energy() == pytest.approx(e0, abs=1e-9 * abs(e0))


def test_rests_on_the_floor_with_low_thrust_and_lifts_off_above_weight():
    b = body(ground=GroundParams(), z=0.0)
    assert b.grounded and b.s[2] == pytest.approx(-0.12)
    run(b, 1.0, force=(0.0, 0.0, -0.9 * M * G))
    assert b.grounded and b.s[2] == pytest.approx(-0.12) and b.s[5] == 0.0
    run(b, 1.0, force=(0.0, 0.0, -1.1 * M * G))
    assert not b.grounded
    assert -b.s[2] - 0.12 == pytest.approx(0.5 * 0.1 * G * 1.0, rel=2e-3)


def test_descent_stops_at_the_floor_without_tunnelling_and_records_impact():
    b = body(ground=GroundParams(), z=-2.0)
    lowest = -1e9
    for _ in range(2000):
        b.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        lowest = max(lowest, b.s[2])
    assert lowest <= -0.12 + 1e-12
    assert b.grounded
    v_impact = math.sqrt(2 * G * (2.0 - 0.12))
    assert b.last_touchdown_speed_m_s == pytest.approx(v_impact, rel=0.01)
    # landing tilted: it comes to rest level with its yaw kept
    b.set_state((0, 0, -1.0), (0, 0, 0), F.quat_from_euler_zyx(0.2, 0.1, 0.7), (0, 0, 0))
    run(b, 1.0)
    roll, pitch, yaw = F.euler_zyx_from_quat(b.s[6:10])
    assert (roll, pitch) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))
    assert yaw == pytest.approx(0.7, abs=1e-9)


def test_gusts_are_seeded_with_the_configured_spread():
    p = GustParams(force_std_n=0.5, torque_std_n_m=0.01, time_constant_s=0.2)
    a, b = Gusts(p, 0.001, seed=7), Gusts(p, 0.001, seed=7)
    c = Gusts(p, 0.001, seed=8)
    xs = []
    for _ in range(60000):
        a.advance()
        b.advance()
        c.advance()
        xs.append(a.force_ned[0])
    assert a.force_ned == b.force_ned and a.torque_frd == b.torque_frd
    assert a.force_ned != c.force_ned
    assert np.std(xs) == pytest.approx(0.5, rel=0.25)
    assert not Gusts(GustParams(), 0.001, 1).active


def test_bad_inertia_and_mass_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="positive definite"):
        RigidBody(M, np.diag([0.02, -0.02, 0.03]), G)
    with pytest.raises(ValueError, match="triangle inequality"):
        RigidBody(M, np.diag([0.01, 0.01, 0.05]), G)
    with pytest.raises(ValueError, match="mass"):
        RigidBody(float("nan"), J, G)
