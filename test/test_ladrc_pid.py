"""LADRC and PID axis controllers (core/ladrc.py, core/pid.py) on the roll-axis reference loop.

The loop (controller.simulate_roll_load_step) is the rigid roll axis with the paper's inertia
(0.02 kg m^2), the allocator, a 20 ms servo lag with the 860 unit/s slew limit, 120 Hz mocap with
5 ms latency and 1e-4 rad noise, and a 30 Hz filtered rate, stepping the full AttitudeController.
"""
from __future__ import annotations

import math

import pytest

from ductopus_ros.core.controller import ControllerConfig, simulate_roll_load_step
from ductopus_ros.core.ladrc import ActuatorLag, LadrcAxis
from ductopus_ros.core.params import VehicleParams
from ductopus_ros.core.pid import PidAxis, pid_gains_for_bandwidth

V = VehicleParams()
LOAD_65G = 0.065 * 9.81 * 0.175     # 0.1116 N m: 65 g at the paper's 0.175 m lever
BIAS_45G = -0.045 * 9.81 * 0.175    # a 45 g load already on the opposite slot (the paper's spread)


def _run(kind: str, **kw):
    return simulate_roll_load_step(V, ControllerConfig(controller_type=kind), step_time_s=1.5,
                                   duration_s=3.5, **kw)


def test_ladrc_rejects_a_65g_attach_opposite_a_45g_load_on_the_roll_axis() -> None:
    r = _run("ladrc", load_torque_n_m=LOAD_65G, initial_load_torque_n_m=BIAS_45G)
    # The 0.11 N m step needs >= 92 ms of vane travel at the 860 unit/s slew: ~2.5 deg is the
    # physical floor with 15 ms detection delay; measured 3.52 deg, recovery 0.56 s.
    assert r.peak_deviation_deg < 3.8
    assert r.recovery_time_s < 0.8
    assert r.iae_rad_s < 0.023                  # measured 0.0189 rad s


def test_ladrc_rejects_a_0p05_nm_step_within_0p32s_and_beats_pid_on_iae() -> None:
    lad = _run("ladrc", load_torque_n_m=0.05)
    pid = _run("pid", load_torque_n_m=0.05)
    assert lad.peak_deviation_deg < 0.9          # measured 0.78 deg
    assert lad.recovery_time_s < 0.32            # measured 0.25 s
    assert pid.peak_deviation_deg < 1.1          # measured 0.95 deg
    assert pid.recovery_time_s < 0.75            # measured 0.60 s
    assert lad.iae_rad_s < 0.5 * pid.iae_rad_s   # measured ratio 0.35


def test_pid_rejects_the_65g_attach_with_its_integral() -> None:
    r = _run("pid", load_torque_n_m=LOAD_65G, initial_load_torque_n_m=BIAS_45G)
    assert r.peak_deviation_deg < 3.7            # measured 3.30 deg
    assert r.recovery_time_s < 1.0               # measured 0.89 s
    assert abs(math.degrees(r.roll_rad[-1])) < 0.5


def test_ladrc_law_is_the_papers_with_bandwidth_gains() -> None:
    ax = LadrcAxis(10.0, 50.0, b0=50.0)
    ax.eso.reset(0.1, -0.2, 3.0)
    u0, u = ax.law(0.3)
    assert u0 == pytest.approx(100.0 * (0.3 - 0.1) - 20.0 * (-0.2))
    assert u == pytest.approx((u0 - 3.0) / 50.0)


def test_yaw_error_wraps_across_pi() -> None:
    ax = LadrcAxis(6.0, 30.0, b0=1.0 / 0.03, wrap=True)
    ax.reset(math.pi - 0.02)
    u = ax.update(0.005, math.pi - 0.02, 0.0, -math.pi + 0.02)   # 0.04 rad ahead, across pi
    assert 0.0 < u < 36.0 * 0.05 * 0.03 + 1e-9                    # small and positive, not -2 pi
    pid = PidAxis(*pid_gains_for_bandwidth(5.0), inertia_kg_m2=0.03, integral_limit_n_m=0.2,
                  wrap=True)
    pid.reset(-math.pi + 0.01)
    assert pid.update(0.005, -math.pi + 0.01, 0.0, math.pi - 0.01) < 0.0   # short way back


def test_pid_integral_does_not_wind_up_while_saturated() -> None:
    pid = PidAxis(*pid_gains_for_bandwidth(10.0), inertia_kg_m2=0.02, integral_limit_n_m=0.12)
    pid.reset(0.0)
    pid.saturation = 1                     # the allocator clipped the last demand upwards
    for _ in range(100):
        pid.update(1 / 120, -0.2, 0.0, 0.0, rate_rad_s=0.0)   # error +0.2 pushes further up
    assert pid.integral == 0.0
    pid.saturation = 0
    for _ in range(100):
        pid.update(1 / 120, -0.2, 0.0, 0.0, rate_rad_s=0.0)
    assert 0.0 < pid.integral * 0.02 <= 0.12 + 1e-12           # grows, then clamps


def test_actuator_lag_model_follows_first_order_with_slew_limit() -> None:
    lag = ActuatorLag(0.02, 1.2)
    lag.advance(0.001, 0.1)
    assert lag.value == pytest.approx(0.0012)             # slew-limited: 1.2 N m/s x 1 ms
    lag = ActuatorLag(0.02, math.inf)
    lag.advance(0.02, 0.1)
    assert lag.value == pytest.approx(0.1 * (1 - math.exp(-1.0)))


def test_ladrc_beats_pid_under_realistic_mocap_noise() -> None:
    """With 1e-3 rad mocap attitude noise the PID's differentiated rate turns into torque noise
    that eats the servo slew; the ESO needs no rate measurement. Seeded noise: deterministic."""
    lad = _run("ladrc", load_torque_n_m=LOAD_65G, initial_load_torque_n_m=BIAS_45G,
               measurement_noise_rad=1e-3)
    pid = _run("pid", load_torque_n_m=LOAD_65G, initial_load_torque_n_m=BIAS_45G,
               measurement_noise_rad=1e-3)
    assert lad.peak_deviation_deg < 3.8 and lad.recovery_time_s < 0.8   # measured 3.43 / 0.57
    assert pid.peak_deviation_deg > 1.4 * lad.peak_deviation_deg        # measured 1.67 x
    assert pid.iae_rad_s > 1.8 * lad.iae_rad_s                          # measured 2.24 x
