"""Unit tests of core/control/teleop.py: stick shaping, yaw integration, thrust/climb mapping, switch edges,
lost pilot. No ROS; time is passed explicitly."""
from __future__ import annotations

import dataclasses
import math

import pytest

from ductopus_ros.core.control.teleop import (
    Action,
    PilotState,
    Teleop,
    TeleopParams,
    VehicleFeedback,
    apply_deadband,
    apply_expo,
    shape_stick,
    throttle_to_thrust,
)
from ductopus_ros.core.util import params as P
from harness import CONFIG

# Default gamepad map: axes [yaw(0), throttle(1), roll(2), pitch(3)], buttons A=arm B=disarm Y=alt BACK=kill
NB = 11


def joy(roll=0.0, pitch=0.0, yaw=0.0, throttle=-1.0, pressed=()):
    """Joy axes/buttons in the driver's convention (left/up positive) for the default map."""
    axes = [yaw, throttle, roll, pitch]
    buttons = [1 if i in pressed else 0 for i in range(NB)]
    return axes, buttons


ARM, DISARM, ALT, KILL = 0, 1, 3, 4


def make(**kw) -> Teleop:
    return Teleop(dataclasses.replace(TeleopParams(), **kw))


def test_config_file_equals_dataclass_defaults():
    flat = P.read_parameter_file(CONFIG / "teleop.yaml")
    assert P.to_flat(P.from_flat(TeleopParams, flat)) == P.to_flat(TeleopParams())
    assert set(flat) == set(P.to_flat(TeleopParams()))


def test_deadband_zero_inside_and_continuous_at_edge():
    assert apply_deadband(0.049, 0.05) == 0.0
    assert apply_deadband(-0.05, 0.05) == 0.0
    assert apply_deadband(0.0501, 0.05) == pytest.approx(0.0001 / 0.95, abs=1e-9)
    assert apply_deadband(1.0, 0.05) == 1.0
    assert apply_deadband(-1.7, 0.05) == -1.0     # clipped to the stick range
    assert apply_deadband(0.525, 0.05) == pytest.approx(0.5)


def test_expo_keeps_endpoints_and_softens_centre():
    assert apply_expo(1.0, 0.3) == pytest.approx(1.0)
    assert apply_expo(-1.0, 0.3) == pytest.approx(-1.0)
    assert apply_expo(0.5, 0.3) == pytest.approx(0.7 * 0.5 + 0.3 * 0.125)  # 0.3875
    assert apply_expo(0.5, 0.0) == 0.5
    assert shape_stick(0.5, 0.0, 0.0, invert=True) == -0.5


def test_sticks_map_to_limited_roll_pitch_with_frd_signs():
    t = make()
    # right stick full right (joy x = -1) -> roll right wing down = +max
    t.on_joy(*joy(roll=-1.0, pitch=1.0), now_s=0.0)
    out, _ = t.step(0.02)
    assert out.roll_rad == pytest.approx(0.35)
    assert out.pitch_rad == pytest.approx(-0.35)   # stick forward: nose down
    # beyond full travel stays at the limit
    t.on_joy(*joy(roll=-3.0, pitch=-2.0), now_s=0.04)
    out, _ = t.step(0.06)
    assert out.roll_rad == pytest.approx(0.35) and out.pitch_rad == pytest.approx(0.35)
    # half stick: deadband 0.05 then expo 0.3 -> 0.35 * shaped(0.5)
    t.on_joy(*joy(roll=-0.5), now_s=0.08)
    out, _ = t.step(0.1)
    u = (0.5 - 0.05) / 0.95
    assert out.roll_rad == pytest.approx(0.35 * (0.7 * u + 0.3 * u ** 3), rel=1e-9)
    # inside the deadband: level
    t.on_joy(*joy(roll=0.04, pitch=-0.04), now_s=0.12)
    out, _ = t.step(0.14)
    assert out.roll_rad == 0.0 and out.pitch_rad == 0.0


def test_throttle_centre_is_hover_and_ends_are_thrust_limits():
    p = TeleopParams()
    assert throttle_to_thrust(0.0, p) == pytest.approx(15.6)
    assert throttle_to_thrust(-1.0, p) == pytest.approx(0.0)
    assert throttle_to_thrust(1.0, p) == pytest.approx(25.0)
    assert throttle_to_thrust(0.5, p) == pytest.approx(15.6 + 0.5 * 9.4)
    t = make()
    t.on_joy(*joy(throttle=0.02), now_s=0.0)     # inside the throttle deadband
    out, _ = t.step(0.02)
    assert out.thrust_n == pytest.approx(15.6) and not out.altitude_hold


def test_yaw_rate_integrates_and_wraps_at_pi():
    t = make(expo_yaw=0.0, deadband=0.0, yaw_lead_max_rad=0.0)
    t.on_joy(*joy(yaw=-1.0), now_s=0.0)           # full right: +1.5 rad/s clockwise
    now = 0.0
    t.step(now)
    for _ in range(100):                            # 2.0 s at 50 Hz, re-feeding the stick
        now += 0.02
        t.on_joy(*joy(yaw=-1.0), now_s=now)
        out, _ = t.step(now)
    assert out.yaw_rate_rad_s == pytest.approx(1.5)
    # 3.0 rad integrated -> still 3.0; 1 more second -> 4.5 rad wraps to 4.5 - 2 pi
    assert out.yaw_rad == pytest.approx(3.0, abs=1e-9)
    for _ in range(50):
        now += 0.02
        t.on_joy(*joy(yaw=-1.0), now_s=now)
        out, _ = t.step(now)
    assert out.yaw_rad == pytest.approx(4.5 - 2 * math.pi, abs=1e-9)
    assert -math.pi < out.yaw_rad <= math.pi


def test_yaw_reference_follows_vehicle_while_disarmed_and_is_clamped_in_flight():
    t = make(expo_yaw=0.0, deadband=0.0)
    t.on_feedback(VehicleFeedback(yaw_rad=2.0, altitude_m=0.0, valid=True, stamp_s=0.0))
    t.on_joy(*joy(yaw=-1.0), now_s=0.0)
    out, _ = t.step(0.02)
    assert out.yaw_rad == pytest.approx(2.0)       # disarmed: follows the measured yaw
    t.on_arm_result(True)
    now = 0.02
    for _ in range(50):                            # 1 s at full yaw rate, vehicle does not turn
        now += 0.02
        t.on_feedback(VehicleFeedback(2.0, 0.0, True, now))
        t.on_joy(*joy(yaw=-1.0), now_s=now)
        out, _ = t.step(now)
    assert out.yaw_rad == pytest.approx(2.0 + 0.6, abs=1e-9)   # lead clamp, no wind-up


def test_arm_needs_an_edge_not_a_switch_left_on():
    t = make()
    acts = t.on_joy(*joy(pressed={ARM}), now_s=0.0)   # first sample: baseline only
    assert acts == []
    assert t.on_joy(*joy(pressed={ARM}), now_s=0.02) == []
    assert t.on_joy(*joy(), now_s=0.04) == []
    assert t.on_joy(*joy(pressed={ARM}), now_s=0.06) == [Action.ARM]
    assert t.on_joy(*joy(pressed={ARM}), now_s=0.08) == []            # held: once
    assert t.on_joy(*joy(pressed={DISARM}), now_s=0.10) == [Action.DISARM]


def test_arm_refused_with_throttle_up_or_kill_on():
    t = make()
    t.on_joy(*joy(throttle=0.0), now_s=0.0)
    assert t.on_joy(*joy(throttle=0.0, pressed={ARM}), now_s=0.02) == []
    assert t.counters.arm_refused_throttle == 1
    t.on_joy(*joy(pressed={KILL}), now_s=0.04)
    assert t.on_joy(*joy(pressed={KILL, ARM}), now_s=0.06) == []
    assert t.counters.arm_refused_kill == 1


def test_switch_mode_arms_on_rising_and_disarms_on_falling_edge_of_an_axis():
    t = make(arm_mode="switch", arm_button=-1, arm_axis=5, disarm_button=-1)
    axes, buttons = joy()
    assert t.on_joy(axes + [0.0, -1.0], buttons, 0.0) == []
    assert t.on_joy(axes + [0.0, 1.0], buttons, 0.02) == [Action.ARM]
    assert t.on_joy(axes + [0.0, 0.9], buttons, 0.04) == []
    assert t.on_joy(axes + [0.0, -1.0], buttons, 0.06) == [Action.DISARM]


def test_kill_switch_stops_at_once_and_repeats_until_confirmed():
    t = make(kill_retry_s=0.5)
    t.on_joy(*joy(), now_s=0.0)
    assert t.on_joy(*joy(pressed={KILL}), now_s=0.1) == [Action.EMERGENCY_STOP]
    assert t.step(0.3)[1] == []
    assert t.step(0.61)[1] == [Action.EMERGENCY_STOP]    # no confirmation yet: again
    t.on_kill_result(True)
    assert t.step(1.2)[1] == []
    assert t.on_joy(*joy(pressed={KILL}), now_s=1.21) == []   # held: no new request


def test_kill_switch_on_at_first_sample_still_stops():
    t = make()
    assert t.on_joy(*joy(pressed={KILL}), now_s=0.0) == [Action.EMERGENCY_STOP]


def test_joy_timeout_levels_setpoint_holds_yaw_and_flags_lost_pilot():
    t = make(expo_yaw=0.0, deadband=0.0, yaw_lead_max_rad=0.0)
    t.on_joy(*joy(roll=-1.0, pitch=1.0, yaw=-1.0, throttle=0.5), now_s=0.0)
    out, _ = t.step(0.0)
    out, _ = t.step(0.2)
    assert out.roll_rad == pytest.approx(0.35) and not out.pilot_lost
    yaw_before = out.yaw_rad
    out, _ = t.step(0.49)
    assert out.state is PilotState.ACTIVE
    out, _ = t.step(0.52)                      # > 0.5 s since the last Joy
    assert out.state is PilotState.LOST and out.pilot_lost
    assert out.roll_rad == 0.0 and out.pitch_rad == 0.0 and out.yaw_rate_rad_s == 0.0
    out2, _ = t.step(1.5)
    assert out2.yaw_rad == pytest.approx(out.yaw_rad)       # yaw held
    assert out.yaw_rad == pytest.approx(yaw_before + 1.5 * 0.29, abs=1e-9)  # up to the last ACTIVE tick
    assert out.thrust_n == pytest.approx(15.6)    # hold_last, capped at hover (was 20.3 N)
    assert t.counters.timeouts == 1
    # a fresh Joy resumes; a switch held across the gap does not arm (new baseline)
    assert t.on_joy(*joy(pressed={ARM}), now_s=2.0) == []
    out, _ = t.step(2.02)
    assert out.state is PilotState.ACTIVE and not out.pilot_lost


def test_malformed_joy_is_dropped_and_does_not_refresh_timeout():
    t = make()
    t.on_joy(*joy(), now_s=0.0)
    t.on_joy([0.0, 0.0], [0] * NB, now_s=0.3)                 # too few axes
    t.on_joy([0.0, float("nan"), 0.0, 0.0], [0] * NB, now_s=0.4)
    t.on_joy([0.0, 0.0, 0.0, 0.0], [0, 0], now_s=0.45)         # too few buttons
    assert t.counters.joy_rejected == 3 and t.counters.joy_received == 1
    out, _ = t.step(0.55)
    assert out.pilot_lost


def test_altitude_hold_captures_altitude_and_integrates_climb_rate():
    t = make(throttle_deadband=0.0, expo_throttle=0.0)
    t.on_feedback(VehicleFeedback(0.0, 1.2, True, 0.0))
    t.on_joy(*joy(throttle=0.0), now_s=0.0)
    t.on_joy(*joy(throttle=0.0, pressed={ALT}), now_s=0.01)
    assert t.altitude_hold
    now = 0.01
    out, _ = t.step(now)
    for _ in range(50):                        # 1 s at half stick: 0.5 m/s
        now += 0.02
        t.on_feedback(VehicleFeedback(0.0, 1.2, True, now))
        t.on_joy(*joy(throttle=0.5), now_s=now)
        out, _ = t.step(now)
    assert out.altitude_hold and out.climb_rate_m_s == pytest.approx(0.5)
    assert out.altitude_m == pytest.approx(1.2 + 0.5 * 1.0, abs=1e-9)
    # climbing into the ceiling stops there with zero feed-forward
    for _ in range(200):
        now += 0.02
        t.on_joy(*joy(throttle=1.0), now_s=now)
        t.on_feedback(VehicleFeedback(0.0, 1.2, True, now))
        out, _ = t.step(now)
    assert out.altitude_m == pytest.approx(3.0) and out.climb_rate_m_s == 0.0


def test_altitude_hold_refused_without_fresh_state():
    t = make()
    t.on_joy(*joy(), now_s=0.0)
    t.on_joy(*joy(pressed={ALT}), now_s=0.02)
    assert not t.altitude_hold and t.counters.altitude_hold_refused == 1


def test_lost_pilot_altitude_hold_policy_holds_measured_altitude():
    t = make(lost_thrust_policy="altitude_hold")
    t.on_feedback(VehicleFeedback(0.3, 1.7, True, 0.0))
    t.on_joy(*joy(throttle=0.3), now_s=0.0)
    t.step(0.0)
    t.on_feedback(VehicleFeedback(0.3, 1.7, True, 0.5))
    out, _ = t.step(0.6)
    assert out.pilot_lost and out.altitude_hold
    assert out.altitude_m == pytest.approx(1.7) and out.climb_rate_m_s == 0.0


@pytest.mark.parametrize("change, text", [
    (dict(thrust_hover_n=30.0), "min <= hover < max"),
    (dict(kill_button=-1), "kill switch"),
    (dict(axis_yaw=2), "four different axes"),
    (dict(kill_button=0), "different buttons"),
    (dict(arm_mode="toggle"), "momentary, switch"),
])
def test_bad_parameters_are_refused_with_a_reason(change, text):
    flat = P.to_flat(TeleopParams())
    flat.update(change)
    with pytest.raises(P.ParameterError, match=text):
        P.from_flat(TeleopParams, flat)


def test_rc_receiver_channel_map_of_the_bridge_flies_the_same_node():
    """mavlink_bridge's default rc/joy map (axes roll, pitch, throttle, yaw right/up positive;
    buttons arm, kill) with the parameters docs/nodes.md gives."""
    t = make(axis_roll=0, axis_pitch=1, axis_throttle=2, axis_yaw=3, invert_roll=False,
             invert_yaw=False, invert_pitch=True, arm_mode="switch", arm_button=0,
             disarm_button=-1, kill_button=1, altitude_hold_button=-1, deadband=0.0,
             expo_roll_pitch=0.0)
    assert t.on_joy([0.0, 0.0, -1.0, 0.0], [0, 0, 0, 0], 0.0) == []
    assert t.on_joy([0.0, 0.0, -1.0, 0.0], [1, 0, 0, 0], 0.02) == [Action.ARM]   # switch up
    t.on_joy([0.5, -1.0, 0.0, 1.0], [1, 0, 0, 0], 0.04)
    out, _ = t.step(0.04)
    assert out.roll_rad == pytest.approx(0.175)        # stick right: right wing down
    assert out.pitch_rad == pytest.approx(0.35)        # stick pulled back: nose up
    assert out.thrust_n == pytest.approx(15.6)         # throttle mid-travel: hover
    assert out.yaw_rate_rad_s == pytest.approx(1.5)      # full right: clockwise
    assert t.on_joy([0.0, 0.0, -1.0, 0.0], [0, 0, 0, 0], 0.06) == [Action.DISARM]  # switch down
    assert t.on_joy([0.0, 0.0, -1.0, 0.0], [0, 1, 0, 0], 0.08) == [Action.EMERGENCY_STOP]


def test_actuators_reporting_disarmed_makes_the_yaw_reference_follow_again():
    t = make(expo_yaw=0.0, deadband=0.0, yaw_lead_max_rad=0.0)
    t.on_feedback(VehicleFeedback(1.0, 0.0, True, 0.0))
    t.on_joy(*joy(yaw=-1.0), now_s=0.0)
    t.on_armed_state(True)
    out, _ = t.step(0.0)
    assert out.yaw_rad == pytest.approx(1.0)           # captured at arming
    t.on_feedback(VehicleFeedback(1.0, 0.0, True, 0.2))
    t.on_joy(*joy(yaw=-1.0), now_s=0.2)
    out, _ = t.step(0.2)
    assert out.yaw_rad == pytest.approx(1.3)           # integrating while armed
    t.on_armed_state(False)                             # e.g. the controller's failsafe disarmed
    t.on_feedback(VehicleFeedback(-0.5, 0.0, True, 0.22))
    out, _ = t.step(0.22)
    assert out.yaw_rad == pytest.approx(-0.5) and not t.armed


def test_pilot_back_after_altitude_hold_failsafe_gets_direct_thrust_again():
    t = make(lost_thrust_policy="altitude_hold")
    t.on_feedback(VehicleFeedback(0.0, 1.5, True, 0.0))
    t.on_joy(*joy(throttle=0.0), now_s=0.0)
    t.step(0.0)
    t.on_feedback(VehicleFeedback(0.0, 1.5, True, 0.55))
    out, _ = t.step(0.6)
    assert out.pilot_lost and out.altitude_hold
    t.on_joy(*joy(throttle=0.0), now_s=1.0)
    out, _ = t.step(1.02)
    assert not out.pilot_lost and not out.altitude_hold and out.thrust_n == pytest.approx(15.6)
