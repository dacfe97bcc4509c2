"""Allocation (core/allocation/actuator_allocator.py): exact inverse, the paper's vane pattern,
limits and priority."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ductopus_ros.core.allocation import actuator_allocator as AL
from ductopus_ros.core.allocation.actuator_allocator import Allocator, AllocatorConfig
from ductopus_ros.core.allocation.actuator_model import airspeed_factor, wrench_from_actuators
from ductopus_ros.core.util.params import VehicleParams, from_flat, read_parameter_file
from harness import CONFIG

V = VehicleParams()


def test_saturation_constants_mirror_the_actuator_command_message() -> None:
    from ductopus_interfaces.msg import ActuatorCommand
    for name in ("SAT_NONE", "SAT_ROLL", "SAT_PITCH", "SAT_YAW", "SAT_THRUST_LOW",
                 "SAT_THRUST_HIGH", "SAT_ROTOR1", "SAT_ROTOR2"):
        assert getattr(AL, name) == getattr(ActuatorCommand, name), name


@pytest.mark.parametrize("compensate,scaling", [(True, True), (False, False), (True, False)])
def test_any_feasible_wrench_is_reproduced_to_1e9(compensate: bool, scaling: bool) -> None:
    vehicle = dataclasses.replace(V, vane=dataclasses.replace(V.vane, airspeed_scaling=scaling))
    alloc = Allocator(vehicle, AllocatorConfig(compensate_airspeed=compensate))
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(400):
        thrust = rng.uniform(0.6, 1.6) * vehicle.hover_thrust_n
        lo, hi = alloc.yaw_range_n_m(thrust)
        tz = rng.uniform(0.9 * lo, 0.9 * hi)
        # keep roll/pitch inside the vane authority at this thrust
        auth = alloc.roll_pitch_authority_n_m(thrust) if scaling else vehicle.vane.max_torque_n_m
        w_sq_mean = thrust / sum(vehicle.rotor.c_tz)
        tx, ty = rng.uniform(-0.6, 0.6, 2) * min(auth, vehicle.vane.max_torque_n_m)
        res = alloc.allocate(thrust, np.array([tx, ty, tz]), True)
        if res.saturation:
            continue
        checked += 1
        assert res.thrust_n == pytest.approx(thrust, abs=1e-9)
        np.testing.assert_allclose(res.torque_frd, [tx, ty, tz], rtol=0, atol=1e-9)
        # independently recompute with the shared effectiveness model
        again = wrench_from_actuators(res.rotor_speed_rad_s, res.vane_angle, vehicle.rotor, vehicle.vane)
        np.testing.assert_allclose(again.torque_n_m, res.torque_frd, atol=1e-12)
        assert w_sq_mean > 0
    assert checked > 300


def test_vanes_follow_the_paper_pattern() -> None:
    res = Allocator(V).allocate(V.hover_thrust_n, np.array([0.05, -0.03, 0.0]), True)
    d1, d2, d3, d4 = res.vane_angle
    assert d1 == pytest.approx(-d3) and d2 == pytest.approx(-d4)
    scale = airspeed_factor(res.rotor_speed_rad_s, V.vane)
    assert d3 * V.vane.c_m_delta * scale == pytest.approx(0.05, abs=1e-12)   # ddelta_x = delta_3
    assert d4 * V.vane.c_m_delta * scale == pytest.approx(-0.03, abs=1e-12)  # ddelta_y = delta_4


def test_without_compensation_vane_torque_scales_with_airspeed() -> None:
    alloc = Allocator(V, AllocatorConfig(compensate_airspeed=False))
    thrust = 0.7 * V.hover_thrust_n
    res = alloc.allocate(thrust, np.array([0.05, 0.0, 0.0]), True)
    f = airspeed_factor(res.rotor_speed_rad_s, V.vane)
    assert f < 0.75
    assert res.torque_frd[0] == pytest.approx(0.05 * f, rel=1e-9)
    comp = Allocator(V).allocate(thrust, np.array([0.05, 0.0, 0.0]), True)
    assert comp.torque_frd[0] == pytest.approx(0.05, abs=1e-12)


def test_roll_pitch_clipped_at_the_vane_limit_and_flagged() -> None:
    res = Allocator(V).allocate(V.hover_thrust_n, np.array([0.5, -0.5, 0.0]), True)
    assert res.saturation & AL.SAT_ROLL and res.saturation & AL.SAT_PITCH
    assert np.max(np.abs(res.vane_angle)) == pytest.approx(V.vane.deflection_max)
    auth = Allocator(V).roll_pitch_authority_n_m()
    assert res.torque_frd[0] == pytest.approx(auth, rel=1e-9)
    assert auth == pytest.approx(0.12, abs=0.002)       # the paper's 0.12 N m near hover
    # the rotors are untouched by a vane saturation (roll/pitch have their own actuators)
    free = Allocator(V).allocate(V.hover_thrust_n, np.zeros(3), True)
    np.testing.assert_allclose(res.rotor_speed_rad_s, free.rotor_speed_rad_s, atol=1e-12)


def test_thrust_has_priority_over_yaw() -> None:
    alloc = Allocator(V)
    thrust = 1.8 * V.hover_thrust_n
    lo, hi = alloc.yaw_range_n_m(thrust)
    res = alloc.allocate(thrust, np.array([0.0, 0.0, hi + 0.5]), True)
    assert res.thrust_n == pytest.approx(thrust, abs=1e-9)          # thrust kept
    assert res.torque_frd[2] == pytest.approx(hi, abs=1e-9)         # yaw gets what is left
    assert res.saturation & AL.SAT_YAW
    assert res.saturation & (AL.SAT_ROTOR1 | AL.SAT_ROTOR2)
    assert np.all(res.rotor_speed_rad_s <= V.rotor.speed_max_rad_s + 1e-9)
    assert np.all(res.rotor_speed_rad_s >= V.rotor.speed_min_rad_s - 1e-9)


def test_thrust_clipped_to_the_rotor_range_and_flagged() -> None:
    alloc = Allocator(V)
    high = alloc.allocate(1e3, np.zeros(3), True)
    assert high.saturation & AL.SAT_THRUST_HIGH
    assert high.thrust_n == pytest.approx(alloc.thrust_max_n, rel=1e-9)
    low = alloc.allocate(0.0, np.zeros(3), True)
    assert low.saturation & AL.SAT_THRUST_LOW
    np.testing.assert_allclose(low.rotor_speed_rad_s, V.rotor.speed_min_rad_s, rtol=1e-9)


def test_disarmed_gives_zero_everything() -> None:
    res = Allocator(V).allocate(V.hover_thrust_n, np.array([0.1, 0.1, 0.1]), False)
    assert not res.armed and res.saturation == AL.SAT_NONE
    assert np.all(res.rotor_speed_rad_s == 0) and np.all(res.vane_angle == 0)
    assert res.thrust_n == 0 and np.all(res.torque_frd == 0)


def test_nan_request_never_produces_nan_actuators() -> None:
    res = Allocator(V).allocate(math.nan, np.array([math.nan, 0.02, math.inf]), True)
    assert np.all(np.isfinite(res.rotor_speed_rad_s)) and np.all(np.isfinite(res.vane_angle))
    assert res.saturation & AL.SAT_ROLL and res.saturation & AL.SAT_YAW
    assert res.vane_angle[0] == 0.0


def test_parameter_file_equals_the_defaults() -> None:
    flat = read_parameter_file(CONFIG / "actuator_allocator.yaml")
    assert from_flat(AllocatorConfig, flat) == AllocatorConfig()
