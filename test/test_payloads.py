"""Payloads and electromagnets (core/sim/payloads.py through the Simulator): the paper's calibration
(60 g single, 110 g pair, ~0.12 N m for 70 g at one slot), mass properties by the parallel-axis
theorem, release with field decay, and loads falling under acceleration."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ductopus_ros.core.payload import attachment as A
from ductopus_ros.core.sim.dynamics import inertia_matrix
from ductopus_ros.core.sim.payloads import Payloads, point_mass_inertia
from ductopus_ros.core.sim.sim import ActuatorDemand, InitialParams, SimConfig, Simulator
from ductopus_ros.core.util.params import VehicleParams

V = VehicleParams()
G = V.body.gravity_m_s2
HOVER = SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True))


def hovering_sim(vehicle: VehicleParams = V, duties=(1.0,) * 8) -> Simulator:
    sim = Simulator(vehicle, HOVER)
    sim.set_magnets(list(duties))
    return sim


@pytest.mark.parametrize("grams,held", [(55, True), (59, True), (61, False), (80, False)])
def test_single_magnet_holds_about_60g(grams, held):
    sim = hovering_sim()
    r = sim.attach_load([2], grams / 1e3)
    assert r.success is held, r.message
    assert (r.hold_margin_n > 0) is held


def test_single_magnet_capacity_is_60g_within_1g_and_the_refusal_says_why():
    cap = A.hold_capacity_kg(1, V.magnet, V.slots)
    assert cap == pytest.approx(0.060, abs=0.001)
    r = hovering_sim().attach_load([3], 0.080)
    assert not r.success
    assert "exceeds the 60 g a single magnet holds" in r.message
    expected = A.hold_margin_n(0.080, [1.0], V.magnet, V.slots, G)
    assert expected < 0 and r.hold_margin_n == pytest.approx(expected, abs=1e-12)
    assert f"hold margin {expected:+.2f} N" in r.message


@pytest.mark.parametrize("grams,held", [(105, True), (109, True), (112, False)])
def test_two_adjacent_magnets_hold_about_110g(grams, held):
    sim = hovering_sim()
    r = sim.attach_load([4, 5], grams / 1e3)
    assert r.success is held, r.message
    assert A.hold_capacity_kg(2, V.magnet, V.slots) == pytest.approx(0.110, abs=0.001)


def test_attach_to_a_slot_that_is_not_magnetised_fails_with_the_reason():
    sim = hovering_sim(duties=(1, 1, 0, 1, 1, 1, 1, 1))
    r = sim.attach_load([3], 0.025)
    assert not r.success and r.message.startswith("slot 3 is not magnetised")
    r = sim.attach_load([3, 4], 0.025)
    assert not r.success and "slot 3 is not magnetised" in r.message
    assert sim.loads == ()


def test_bad_attach_requests_are_refused_not_raised():
    sim = hovering_sim()
    for slots, mass, text in [([9], 0.02, "does not exist"), ([1, 3], 0.02, "not adjacent"),
                              ([1], float("nan"), "positive finite"), ([1], -0.01, "positive"),
                              ([1, 2, 3], 0.02, "one slot or two")]:
        r = sim.attach_load(slots, mass)
        assert not r.success and text in r.message
    assert sim.attach_load([1], 0.02).success
    r = sim.attach_load([1], 0.02)
    assert not r.success and "already carries" in r.message


def test_mass_cg_and_inertia_follow_the_parallel_axis_theorem():
    pay = Payloads(V)
    pay.magnets.command([1.0] * 8)
    assert pay.attach([1], 0.05, 0.0, G).success
    assert pay.attach([4, 5], 0.10, 0.0, G).success
    mp = pay.mass_properties
    r1 = A.load_position_frd([1], V.slots)
    r2 = A.load_position_frd([4, 5], V.slots)
    m0 = V.body.mass_kg
    total = m0 + 0.15
    c = (0.05 * r1 + 0.10 * r2) / total
    assert mp.mass_kg == pytest.approx(total)
    assert np.allclose(mp.cg_offset_frd, c, atol=1e-15)
    # inertia about the new CG, by hand: J0 + m0 (c.c I - c c^T) + sum m_i (d.d I - d d^T)
    j0 = inertia_matrix(V.body.inertia_kg_m2, V.body.inertia_products_kg_m2)
    expected = j0 + point_mass_inertia(m0, -c) + point_mass_inertia(0.05, r1 - c) \
        + point_mass_inertia(0.10, r2 - c)
    assert np.allclose(mp.inertia_kg_m2, expected, atol=1e-15)
    # a 50 g load at the nose at 0.175 m adds m r^2 (1 - m/M) to Iyy and Izz
    assert point_mass_inertia(0.05, r1)[1, 1] == pytest.approx(0.05 * 0.175 ** 2)
    pay.clear()
    assert pay.mass_properties.mass_kg == m0 and np.allclose(pay.mass_properties.cg_offset_frd, 0)


def _stronger_magnets() -> VehicleParams:
    return dataclasses.replace(V, magnet=dataclasses.replace(V.magnet, force_full_duty_n=3.0))


def test_70g_at_one_slot_needs_about_0p12_nm_of_vane_torque_at_equilibrium():
    """Paper Sec. IV-B: C_Mdelta ddelta_x = G_p (l_p + l_3) ~ 0.12 N m for 70 g.

    The torque comes out of the plant's geometry (thrust through the reference point, weight at
    the shifted CG); we find the vane deflection that zeroes the roll acceleration at hover."""
    vehicle = _stronger_magnets()       # 70 g exceeds one real magnet: a stronger one holds it
    thrust = (vehicle.body.mass_kg + 0.070) * G     # slot 3: 90 deg CCW, the left side (-y FRD)
    w2 = np.linalg.solve([[vehicle.rotor.c_tz[0], vehicle.rotor.c_tz[1]],
                          [vehicle.rotor.c_mz[0], vehicle.rotor.c_mz[1]]], [thrust, 0.0])
    w = np.sqrt(w2)

    instant = dataclasses.replace(HOVER, actuators=dataclasses.replace(HOVER.actuators,
                                                                        lag_enabled=False))

    def roll_accel(ddx: float) -> float:
        """Roll acceleration (rad/s^2) at level hover with the load and ddelta_x = ddx."""
        s = Simulator(vehicle, instant)
        s.set_magnets([1.0] * 8)
        assert s.attach_load([3], 0.070).success
        s.step(ActuatorDemand(tuple(w), (-ddx, 0.0, ddx, 0.0), True))
        return s.body.ang_accel_frd[0]

    # linear in ddx: solve for zero roll acceleration
    a0, a1 = roll_accel(0.0), roll_accel(50.0)
    ddx = -a0 * 50.0 / (a1 - a0)
    # airspeed factor at these rotor speeds scales C_Mdelta
    k = float(np.mean(w ** 2)) / vehicle.vane.hover_speed_ref_rad_s ** 2
    torque = vehicle.vane.c_m_delta * ddx * k
    assert a0 < 0.0                               # the load rolls the vehicle to its side
    assert torque == pytest.approx(0.12, abs=0.005)
    assert torque == pytest.approx(0.070 * G * 0.175, rel=0.01)
    assert A.unilateral_capacity_kg(vehicle.vane, vehicle.slots) == pytest.approx(0.070, abs=0.001)


def test_released_magnet_drops_its_load_after_the_field_decays():
    sim = Simulator(V, SimConfig())       # parked on the floor: the load feels exactly g
    sim.set_magnets([1.0] * 8)
    assert sim.attach_load([5], 0.025).success
    sim.step(None, 0.1)
    assert len(sim.loads) == 1
    t_release = sim.time()
    sim.set_magnets([1, 1, 1, 1, 0, 1, 1, 1])
    # the field decays as exp(-t / tau): 25 g falls when duty < 25/60
    tau = V.magnet.release_decay_s
    cap = A.hold_capacity_kg(1, V.magnet, V.slots)
    t_expected = tau * math.log(1.0 / (0.025 / cap))
    dropped_at = None
    for _ in range(500):
        sim.step(None)
        ev = sim.pop_events()
        if ev:
            dropped_at = ev[0].time_s - t_release
            assert "slot 5" in ev[0].reason
            break
    assert dropped_at == pytest.approx(t_expected, abs=0.002)
    assert sim.loads == () and sim.payloads.mass_properties.mass_kg == V.body.mass_kg


def test_loads_fall_under_upward_acceleration_when_the_hold_fails():
    # 50 g on one magnet (60 g capacity) holds at hover and falls when the specific force
    # exceeds g * 60/50: an upward acceleration of about 2 m/s^2
    sim = hovering_sim()
    assert sim.attach_load([1], 0.050).success
    assert sim.attach_load([4, 5], 0.050).success   # the pair has plenty of margin
    s_fall = G * A.hold_capacity_kg(1, V.magnet, V.slots) / 0.050
    sim.step(None, 0.5)
    assert len(sim.loads) == 2
    mass = sim.payloads.mass_properties.mass_kg
    # climb at 4 m/s^2 with a level attitude: equal rotor speeds scaled up
    t = mass * (G + 4.0)
    w2 = np.linalg.solve([[V.rotor.c_tz[0], V.rotor.c_tz[1]], [V.rotor.c_mz[0], V.rotor.c_mz[1]]],
                         [t, 0.0])
    sim.set_demand(ActuatorDemand(tuple(np.sqrt(w2)), (0, 0, 0, 0), True))
    events = []
    for _ in range(1000):
        sim.step(None)
        events += sim.pop_events()
        if events:
            break
    assert len(events) == 1 and events[0].load.slots == (1,)
    assert "specific force" in events[0].reason
    # it fell as the climb acceleration reached the limit (the rotors spin up with their lag)
    accel_up = -sim.true_state().accel_ned[2]
    assert G + accel_up == pytest.approx(s_fall, abs=0.3)
    assert [load.slots for load in sim.loads] == [(4, 5)]


def test_loads_are_not_released_by_free_fall():
    sim = hovering_sim()
    assert sim.attach_load([2], 0.05).success
    sim.step(ActuatorDemand((0.0, 0.0), (0, 0, 0, 0), False), 0.3)   # rotors off: falling
    assert len(sim.loads) == 1
