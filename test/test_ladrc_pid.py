"""LADRC and PID axis controllers (core/control/ladrc.py, core/control/pid.py) on the roll-axis
load step.

The scenario (core/sim/load_step.py roll_load_step) flies the one closed loop on the rigid roll
axis with the paper's inertia (0.02 kg m^2, core/sim/roll_axis.py): the allocator, a 20 ms servo
lag with the 860 unit/s slew limit, emulated 120 Hz mocap with 5 ms latency and 1e-4 rad noise
through the real mocap pipeline (30 Hz filtered rate), stepping the full AttitudeController.
"""
from __future__ import annotations

import math

import pytest

from ductopus_ros.core.control.attitude_controller import ControllerConfig
from ductopus_ros.core.control.ladrc import ActuatorLag, LadrcAxis
from ductopus_ros.core.control.pid import PidAxis, pid_gains_for_bandwidth
from ductopus_ros.core.sim.load_step import roll_load_step
from ductopus_ros.core.util.params import VehicleParams

V = VehicleParams()
LOAD_65G = 0.065 * 9.81 * 0.175     # 0.1116 N m: 65 g at the paper's 0.175 m lever
BIAS_45G = -0.045 * 9.81 * 0.175    # a 45 g load already on the opposite slot (the paper's spread)


def _run(kind: str, **kw):
    return roll_load_step(V, ControllerConfig(controller_type=kind), step_time_s=1.5,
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


# --- measurement delay compensation (ladrc.delay_compensation_max_s) ------------------------

def _delayed_open_loop(max_s: float, age_s: float, duration_s: float = 0.6):
    """A LADRC axis observing a frictionless axis driven by a known torque profile, every 120 Hz
    sample delivered ``age_s`` after capture and ticks at 200 Hz in between. Returns the largest
    |z1 - true angle| and |z2 - true rate| (at the present instant) over the last half."""
    b0 = 50.0
    ax = LadrcAxis(10.0, 40.0, b0, delay_compensation_max_s=max_s)
    ax.reset(0.0)
    dt = 0.0005
    angle = rate = 0.0
    pending: list[tuple[float, float, float]] = []    # (arrival, capture, angle)
    next_capture = next_tick = 0.0
    last = 0.0
    err1 = err2 = 0.0
    for k in range(int(duration_s / dt)):
        t = k * dt
        u = 0.04 * math.sin(2 * math.pi * 1.5 * t)       # N m, what the allocator achieved
        if t + 1e-12 >= next_capture:
            pending.append((t + age_s, t, angle))
            next_capture += 1 / 120
        meas = None
        if pending and t + 1e-12 >= pending[0][0]:
            meas = pending.pop(0)
        if meas is not None or t + 1e-12 >= next_tick:
            ax.update(t - last, None if meas is None else meas[2], u, 0.0,
                      measurement_age_s=0.0 if meas is None else t - meas[1])
            last = t
            if t + 1e-12 >= next_tick:
                next_tick += 1 / 200
            if t > duration_s / 2:
                err1 = max(err1, abs(ax.signals.z1 - angle))
                err2 = max(err2, abs(ax.signals.z2 - rate))
        rate += b0 * u * dt
        angle += rate * dt
    return err1, err2


def test_delay_compensation_estimates_the_present_state_from_late_samples() -> None:
    # 20 ms old samples of an axis swinging at 1.5 Hz (peak rate ~0.4 rad/s): the paper's ESO
    # (samples taken as current) sits about rate x delay behind; corrected at the capture time
    # and predicted forward with the applied torque, the estimate is the present state.
    plain1, plain2 = _delayed_open_loop(0.0, 0.020)
    comp1, comp2 = _delayed_open_loop(0.05, 0.020)
    assert plain1 > 5e-3 and plain2 > 0.03           # measured 8.5e-3 rad, 0.046 rad/s
    # compensated: measured 2.7e-5 rad, 9.3e-4 rad/s (the ESO's own disturbance lag)
    assert comp1 < plain1 / 10 and comp2 < plain2 / 10
    # ages beyond the limit are treated as the limit: 40 ms old samples with a 20 ms limit
    # still beat no compensation
    lim1, _ = _delayed_open_loop(0.02, 0.040)
    off1, _ = _delayed_open_loop(0.0, 0.040)
    assert lim1 < 0.7 * off1                          # measured 8.7e-3 vs 17.0e-3 rad


def test_age_zero_or_compensation_off_is_exactly_the_papers_observer() -> None:
    a = LadrcAxis(10.0, 40.0, 50.0)                               # off
    b = LadrcAxis(10.0, 40.0, 50.0, delay_compensation_max_s=0.05)  # on, but samples are fresh
    c = LadrcAxis(10.0, 40.0, 50.0, delay_compensation_max_s=0.0)
    for ax in (a, b, c):
        ax.reset(0.01)
    t_prev = 0.0
    for k in range(1, 400):
        t = k * 0.0025
        y = 0.02 * math.sin(3 * t) if k % 3 == 0 else None
        u = 0.01 * math.cos(5 * t)
        ua = a.update(t - t_prev, y, u, 0.05)
        ub = b.update(t - t_prev, y, u, 0.05, measurement_age_s=0.0)
        uc = c.update(t - t_prev, y, u, 0.05, measurement_age_s=0.03)   # age ignored when off
        t_prev = t
        assert ub == pytest.approx(ua, rel=1e-12, abs=1e-15)
        assert uc == pytest.approx(ua, rel=1e-12, abs=1e-15)


def test_bad_ages_do_not_break_the_observer() -> None:
    ax = LadrcAxis(10.0, 40.0, 50.0, delay_compensation_max_s=0.05)
    ax.reset(0.0)
    for age in (math.nan, -1.0, 10.0, math.inf, 0.003):
        u = ax.update(0.005, 0.001, 0.0, 0.0, measurement_age_s=age)
        assert math.isfinite(u)
        assert 0.0 <= ax.last_age_s <= 0.05


def test_delay_compensation_keeps_the_loop_damped_at_30ms_latency() -> None:
    # The roll axis at 30 ms mocap latency (a busy computer): with the paper's ESO a 0.05 N m
    # step takes ~1.9 s to settle (measured recovery 1.93 s, IAE 27.5 mrad s); compensated it is
    # back within 0.5 deg in ~0.36 s (IAE 5.9 mrad s) - close to its 5 ms latency figures.
    from ductopus_ros.core.control.attitude_controller import LadrcConfig
    off = roll_load_step(V, ControllerConfig(ladrc=LadrcConfig(delay_compensation_max_s=0.0)),
                         step_time_s=1.5, duration_s=3.5, mocap_latency_s=0.03,
                         load_torque_n_m=0.05)
    on = roll_load_step(V, ControllerConfig(ladrc=LadrcConfig(delay_compensation_max_s=0.05)),
                        step_time_s=1.5, duration_s=3.5, mocap_latency_s=0.03,
                        load_torque_n_m=0.05)
    assert off.recovery_time_s > 1.0 and off.iae_rad_s > 0.015
    assert on.recovery_time_s < 0.5 and on.iae_rad_s < 0.009
    assert on.peak_deviation_deg < 0.8 * off.peak_deviation_deg
