"""AttitudeController (core/control/attitude_controller.py): arming, failsafe, emergency stop, bad input,
bumpless parameter changes, altitude hold, parameter files."""
from __future__ import annotations

import dataclasses
import math
from itertools import pairwise

import numpy as np
import pytest

from ductopus_ros.core.control.attitude_controller import (
    MODE_ARMED,
    MODE_DISARMED,
    MODE_EMERGENCY,
    MODE_FAILSAFE,
    THRUST_ALTITUDE,
    AttitudeController,
    ControllerConfig,
    LadrcConfig,
    ReferenceConfig,
    SchedulingConfig,
    Setpoint,
    StateSample,
)
from ductopus_ros.core.util.params import ParameterError, VehicleParams, from_flat, read_parameter_file
from harness import CONFIG

V = VehicleParams()
PERIOD = 1.0 / 120.0
HOVER = Setpoint(thrust_n=V.hover_thrust_n)
RAW_REFS = ControllerConfig(reference=ReferenceConfig(enabled=False))   # references unshaped


def sample(t: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, valid: bool = True,
           z: float = -1.0) -> StateSample:
    return StateSample(t, roll, pitch, yaw, (0.0, 0.0, 0.0), (0.0, 0.0, z), (0.0, 0.0, 0.0), valid)


def armed_controller(config: ControllerConfig | None = None) -> tuple[AttitudeController, float]:
    c = AttitudeController(V, config)
    t = 0.0
    for _ in range(5):
        c.step(t, sample(t), HOVER)
        t += PERIOD
    ok, reason = c.arm(t)
    assert ok, reason
    return c, t


def test_arm_refused_without_any_state() -> None:
    c = AttitudeController(V)
    ok, reason = c.arm(0.0)
    assert not ok and "no valid state" in reason
    assert c.mode == MODE_DISARMED


def test_arm_refused_when_state_is_stale_invalid_nan_or_tilted() -> None:
    c = AttitudeController(V)
    c.step(0.0, sample(0.0), HOVER)
    ok, reason = c.arm(0.0 + 4 * PERIOD)
    assert not ok and "stale" in reason and "25 ms" in reason
    c = AttitudeController(V)
    c.step(0.0, sample(0.0, valid=False), HOVER)
    ok, reason = c.arm(0.001)
    assert not ok and "not valid" in reason
    c = AttitudeController(V)
    c.step(0.0, sample(0.0, roll=math.nan), HOVER)
    ok, reason = c.arm(0.001)
    assert not ok and "NaN" in reason and c.rejected_inputs == 1
    c = AttitudeController(V)
    c.step(0.0, sample(0.0, pitch=0.6), HOVER)
    ok, reason = c.arm(0.001)
    assert not ok and "tilted" in reason


def test_arm_accepted_with_fresh_state_and_bumpless() -> None:
    c, t = armed_controller()
    assert c.mode == MODE_ARMED
    out = c.step(t, sample(t), HOVER)
    assert out.thrust_n == pytest.approx(V.hover_thrust_n)
    assert np.max(np.abs(out.torque_frd)) < 1e-9     # no kick from stale estimator state


def test_disarmed_output_is_zero_whatever_the_setpoint() -> None:
    c = AttitudeController(V)
    out = c.step(0.0, sample(0.0, roll=0.3), Setpoint(roll=0.4, thrust_n=20.0))
    assert out.mode == MODE_DISARMED and out.thrust_n == 0.0
    assert np.all(out.torque_frd == 0.0)


def test_failsafe_after_three_missing_frames_levels_ramps_and_disarms() -> None:
    cfg = ControllerConfig()
    c, t = armed_controller(cfg)
    sp = Setpoint(roll=0.2, yaw=0.5, thrust_n=V.hover_thrust_n)
    c.step(t, sample(t), sp)
    last = t
    # predict-only steps at 200 Hz: still ARMED up to 3 periods, FAILSAFE right after
    tt = last
    while tt < last + 3 * PERIOD - 1e-6:
        tt += 0.005
        out = c.step(min(tt, last + 3 * PERIOD), None, sp)
    assert out.mode == MODE_ARMED
    out = c.step(last + 3 * PERIOD + 0.001, None, sp)
    assert out.mode == MODE_FAILSAFE
    t0 = last + 3 * PERIOD + 0.001
    thrusts = []
    for k in range(1, 250):
        out = c.step(t0 + k * 0.005, None, sp)
        thrusts.append(out.thrust_n)
    assert thrusts[-1] == pytest.approx(0.8 * V.hover_thrust_n, rel=1e-6)
    assert abs(out.eso.reference[0]) < 1e-4 and abs(out.eso.reference[1]) < 1e-4   # levelled
    assert all(a >= b - 1e-12 for a, b in pairwise(thrusts))       # monotone ramp down
    # a returning state does not end the failsafe: latched
    tr = t0 + 1.0
    out = c.step(tr, sample(tr), sp)
    assert out.mode == MODE_FAILSAFE
    # timeout -> DISARMED, rotors off
    out = c.step(t0 + cfg.failsafe.timeout_s + 0.01, None, sp)
    assert out.mode == MODE_DISARMED and out.thrust_n == 0.0
    assert c.failsafe_count == 1


def test_failsafe_clears_only_by_rearming_with_a_fresh_state() -> None:
    c, t = armed_controller()
    c.step(t + 0.1, None, HOVER)
    assert c.mode == MODE_FAILSAFE
    ok, reason = c.arm(t + 0.1)
    assert not ok and "stale" in reason
    t2 = t + 0.2
    c.step(t2, sample(t2), HOVER)
    ok, reason = c.arm(t2)
    assert ok and "FAILSAFE" in reason and c.mode == MODE_ARMED


def test_lost_pilot_leads_to_failsafe_after_the_configured_time() -> None:
    c, t = armed_controller()
    c.set_pilot_lost(t, True)
    for k in range(1, 400):
        tk = t + k * PERIOD
        out = c.step(tk, sample(tk), HOVER)
        if tk - t < 3.0 - 1e-6:
            assert out.mode == MODE_ARMED
    assert out.mode == MODE_FAILSAFE and "pilot lost" in c.mode_reason
    c2, t2 = armed_controller()
    c2.set_pilot_lost(t2, True)
    c2.set_pilot_lost(t2 + 1.0, False)          # the pilot came back in time
    out = c2.step(t2 + 4.0, sample(t2 + 4.0), HOVER)
    assert out.mode == MODE_ARMED


def test_emergency_stop_zeroes_at_once_and_latches() -> None:
    c, t = armed_controller()
    out = c.emergency_stop(t)
    assert out.mode == MODE_EMERGENCY and out.thrust_n == 0.0 and np.all(out.torque_frd == 0)
    out = c.step(t + PERIOD, sample(t + PERIOD), HOVER)
    assert out.mode == MODE_EMERGENCY and out.thrust_n == 0.0
    ok, reason = c.arm(t + PERIOD)
    assert not ok and "latched" in reason
    c.disarm()
    ok, _ = c.arm(t + PERIOD)
    assert ok


def test_nan_setpoint_and_state_are_dropped_and_counted() -> None:
    c, t = armed_controller(RAW_REFS)
    good = Setpoint(roll=0.1, thrust_n=V.hover_thrust_n)
    c.step(t, sample(t), good)
    for k in range(1, 20):
        tk = t + k * PERIOD
        bad_sp = Setpoint(roll=math.nan, thrust_n=math.inf)
        bad_m = sample(tk, roll=math.inf) if k % 2 else sample(tk)
        out = c.step(tk, bad_m, bad_sp)
        assert np.all(np.isfinite(out.torque_frd)) and math.isfinite(out.thrust_n)
        assert out.thrust_n == pytest.approx(V.hover_thrust_n)     # last good setpoint kept
        assert out.eso.reference[0] == pytest.approx(0.1)
    assert c.rejected_inputs == 19 + 10
    assert c.mode == MODE_ARMED


def test_setpoint_limits_are_applied() -> None:
    c, t = armed_controller(RAW_REFS)
    out = c.step(t, sample(t), Setpoint(roll=2.0, pitch=-2.0, thrust_n=1e3))
    assert out.eso.reference[0] == pytest.approx(0.5) and out.eso.reference[1] == pytest.approx(-0.5)
    assert out.thrust_n == pytest.approx(30.0)
    assert abs(out.torque_frd[0]) <= 0.12 + 1e-12


def test_gain_change_is_bumpless_and_type_switch_keeps_the_output() -> None:
    c, t = armed_controller()
    sp = Setpoint(roll=0.05, thrust_n=V.hover_thrust_n)
    for k in range(30):
        out = c.step(t + k * PERIOD, sample(t + k * PERIOD, roll=0.01 * k / 30), sp)
    before = out.torque_frd.copy()
    c.set_params(dataclasses.replace(c.config, ladrc=LadrcConfig(w_c_rad_s=(6.0, 6.0, 4.0),
                                                                 w_o_rad_s=(30.0, 30.0, 20.0))))
    tt = t + 30 * PERIOD
    out = c.step(tt, None, sp)
    assert np.max(np.abs(out.torque_frd - before)) < 0.005
    c.set_params(dataclasses.replace(c.config, controller_type="pid"))
    out2 = c.step(tt + 0.001, None, sp)
    assert out2.eso.controller == 1
    assert np.max(np.abs(out2.torque_frd - out.torque_frd)) < 0.005


def test_bad_gains_are_refused_with_a_reason() -> None:
    with pytest.raises(ParameterError, match="below the controller bandwidth"):
        LadrcConfig(w_c_rad_s=(20.0, 10.0, 6.0), w_o_rad_s=(10.0, 50.0, 30.0))
    with pytest.raises(ParameterError, match="ladrc.w_o_rad_s"):
        from_flat(ControllerConfig, {"ladrc.w_o_rad_s": [50.0, -1.0, 30.0]})
    with pytest.raises(ParameterError, match="ladrc.w_c_rad_s"):
        from_flat(ControllerConfig, {"ladrc.w_c_rad_s": [math.nan, 10.0, 6.0]})
    with pytest.raises(ParameterError, match="controller_type"):
        from_flat(ControllerConfig, {"controller_type": "mpc"})


def test_yaw_setpoint_across_pi_turns_the_short_way() -> None:
    c = AttitudeController(V, RAW_REFS)
    t = 0.0
    for _ in range(5):
        c.step(t, sample(t, yaw=math.pi - 0.05), HOVER)
        t += PERIOD
    assert c.arm(t)[0]
    out = c.step(t, sample(t, yaw=math.pi - 0.05), Setpoint(yaw=-math.pi + 0.05, thrust_n=10.0))
    # +0.1 rad the short way (clockwise, yaw +): I_z k_p e = 0.03 * 6^2 * 0.1
    assert out.torque_frd[2] == pytest.approx(0.03 * 36.0 * 0.1, rel=1e-6)


def test_altitude_hold_rejects_an_added_mass_and_estimates_it() -> None:
    """1-D vertical plant with a 30 ms thrust lag; 65 g added at 2 s."""
    c, t = armed_controller()
    sp = Setpoint(thrust_mode=THRUST_ALTITUDE, altitude_m=1.0, thrust_n=V.hover_thrust_n)
    m0, g = V.body.mass_kg, V.body.gravity_m_s2
    z, vz, thrust = -1.0, 0.0, V.hover_thrust_n
    dt = 0.001
    cmd = V.hover_thrust_n
    next_meas = t
    worst = 0.0
    out = None
    for k in range(int(5.0 / dt)):
        tk = t + k * dt
        m = m0 + (0.065 if k * dt >= 2.0 else 0.0)
        if tk >= next_meas:
            out = c.step(tk, StateSample(tk, 0.0, 0.0, 0.0, (0, 0, 0), (0.0, 0.0, z), (0.0, 0.0, vz)),
                         sp, (thrust, np.zeros(3)))
            cmd = out.thrust_n
            next_meas += PERIOD
        thrust += (cmd - thrust) * dt / 0.03
        acc_down = g - thrust / m
        vz += acc_down * dt
        z += vz * dt
        if k * dt >= 2.0:
            worst = max(worst, abs(-z - 1.0))
    assert out is not None and out.eso.altitude_active
    assert worst < 0.08                                  # sags < 8 cm
    assert abs(-z - 1.0) < 0.01                          # back within 1 cm after 3 s
    assert out.eso.estimated_mass == pytest.approx(m0 + 0.065, abs=0.01)


def test_reference_shaping_reaches_a_step_without_overshoot_and_limits() -> None:
    c, t = armed_controller()
    sp = Setpoint(roll=math.radians(10.0), thrust_n=V.hover_thrust_n)
    refs = []
    for k in range(1, 300):
        out = c.step(t + k * 0.005, None if k % 2 else sample(t + k * 0.005), sp)
        refs.append(out.eso.reference[0])
    steps = np.diff(refs) / 0.005
    assert max(refs) <= math.radians(10.0) + 1e-9                 # no overshoot of the profile
    assert refs[-1] == pytest.approx(math.radians(10.0), abs=1e-4)  # reached within 1.5 s
    assert np.max(np.abs(steps)) <= 1.5 + 1e-6                      # rate limit
    assert np.max(np.abs(np.diff(steps) / 0.005)) <= 3.0 + 1e-3     # acceleration limit


def test_parameter_file_equals_the_defaults() -> None:
    flat = read_parameter_file(CONFIG / "attitude_controller.yaml")
    core = {k: v for k, v in flat.items() if not k.startswith("scheduling.")}
    sched = {k[len("scheduling."):]: v for k, v in flat.items() if k.startswith("scheduling.")}
    assert from_flat(ControllerConfig, core) == ControllerConfig()
    assert from_flat(SchedulingConfig, sched) == SchedulingConfig()


def test_position_hold_tilts_towards_the_target_for_any_yaw() -> None:
    from ductopus_ros.core.control.outer_loop import PositionHold, PositionHoldConfig
    ph = PositionHold(PositionHoldConfig(ki_1_s3=0.0), 9.81)
    roll, pitch = ph.update(0.01, (0, 0, -1), (0, 0, 0), (0.1, 0, -1), yaw_rad=0.0)   # target north
    assert pitch < 0.0 and abs(roll) < 1e-12            # nose down to accelerate forward
    roll, pitch = ph.update(0.01, (0, 0, -1), (0, 0, 0), (0, 0.1, -1), yaw_rad=0.0)   # target east
    assert roll > 0.0 and abs(pitch) < 1e-12            # right wing down to accelerate right
    roll, pitch = ph.update(0.01, (0, 0, -1), (0, 0, 0), (0, 0.1, -1), yaw_rad=math.pi / 2)
    assert pitch < 0.0 and abs(roll) < 1e-9             # facing east: east is forward
    roll, pitch = ph.update(0.01, (0, 0, -1), (0, 0, 0), (50.0, 0, -1), yaw_rad=0.0)
    assert pitch == pytest.approx(-0.2)                 # tilt-limited


def test_position_hold_setpoint_drives_the_attitude_references() -> None:
    c, t = armed_controller(RAW_REFS)
    sp = Setpoint(thrust_n=V.hover_thrust_n, position_hold=True, position_ned=(0.5, 0.0, -1.0))
    out = c.step(t, sample(t), sp)
    assert out.eso.reference[1] < 0.0 and out.eso.reference[0] == pytest.approx(0.0, abs=1e-12)
