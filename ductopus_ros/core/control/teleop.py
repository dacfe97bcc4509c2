"""Pilot input: a joystick (sensor_msgs/Joy as plain lists) -> attitude setpoint (paper Sec. VI-B).

The paper's flight tests give "the reference attitude signal ... by remote controller". This module
is that mapping, with no ROS in it, so it runs the same inside the ``teleop`` node and in tests:

* sticks -> roll / pitch angle references (rad), with a deadband (rescaled so the output is
  continuous at its edge), RC-style expo ``y = (1 - e) x + e x^3`` and a limit per axis;
* yaw stick -> yaw *rate*, integrated to a yaw reference wrapped to (-pi, pi]; while disarmed
  the reference follows the measured yaw (no yaw jump at take-off), and in flight it may lead the
  measured yaw by at most ``yaw_lead_max_rad`` (no wind-up when the vehicle cannot follow);
* throttle -> collective thrust (N), piecewise linear so that the stick centre is hover thrust,
  or, with altitude hold on, -> climb rate (m/s) integrated to an altitude reference;
* arm / disarm / kill switches on buttons or axes, acted on *edges only*: the first sample after
  start or after a lost stream only sets the baseline, so a switch left on never arms by itself;
* a Joy stream older than ``joy_timeout_s`` is a lost pilot: the reference returns to level,
  yaw is held, thrust follows ``lost_thrust_policy``, and :attr:`TeleopOutput.pilot_lost` tells
  the node to raise the lost-pilot flag (the controller owns the failsafe that follows).

Conventions: ROS joy drivers report sticks in [-1, 1] with left and up positive; the setpoint is
ZYX Euler in NED/FRD (roll right-wing-down positive, pitch nose-up positive, yaw clockwise seen
from above positive). The default ``invert_*`` flags turn a mode-2 gamepad into those signs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Sequence

from ..util.frames import wrap_angle
from ..util.params import ParameterError, spec

MAX_INDEX = 63  # highest axis/button index accepted in parameters; -1 means "not used"


@dataclass(frozen=True)
class TeleopParams:
    """Parameters of the ``teleop`` node (config/teleop.yaml). Defaults: a mode-2 gamepad through
    the ROS ``joy`` game_controller_node (axes LEFTX=0, LEFTY=1, RIGHTX=2, RIGHTY=3; buttons
    A=0, B=1, X=2, Y=3, BACK=4)."""

    rate_hz: float = spec(50.0, "Hz", "setpoint publish rate", lo=1.0, hi=500.0)
    joy_timeout_s: float = spec(0.5, "s", "no valid Joy for this long = lost pilot", lo=0.02,
                                hi=10.0)
    # --- axes -------------------------------------------------------------------------------
    axis_roll: int = spec(2, "", "Joy axis for roll (right stick x)", lo=0, hi=MAX_INDEX)
    axis_pitch: int = spec(3, "", "Joy axis for pitch (right stick y)", lo=0, hi=MAX_INDEX)
    axis_yaw: int = spec(0, "", "Joy axis for yaw rate (left stick x)", lo=0, hi=MAX_INDEX)
    axis_throttle: int = spec(1, "", "Joy axis for thrust / climb rate (left stick y)", lo=0,
                              hi=MAX_INDEX)
    invert_roll: bool = spec(True, "", "negate the roll axis (joy: stick left = +1; roll right "
                             "wing down = +)")
    invert_pitch: bool = spec(True, "", "negate the pitch axis (joy: stick up = +1; stick forward "
                              "must pitch the nose down = -)")
    invert_yaw: bool = spec(True, "", "negate the yaw axis (joy: stick left = +1; yaw clockwise "
                            "from above = +)")
    invert_throttle: bool = spec(False, "", "negate the throttle axis (joy: stick up = +1)")
    # --- shaping ----------------------------------------------------------------------------
    deadband: float = spec(0.05, "1", "stick deadband of roll, pitch and yaw (fraction of travel; "
                           "output rescaled to stay continuous)", lo=0.0, hi=0.5, hi_open=True)
    throttle_deadband: float = spec(0.05, "1", "throttle deadband round the stick centre (hover "
                                    "thrust, or zero climb rate)", lo=0.0, hi=0.5, hi_open=True)
    expo_roll_pitch: float = spec(0.3, "1", "expo of roll and pitch: y = (1-e) x + e x^3", lo=0.0,
                                  hi=1.0)
    expo_yaw: float = spec(0.2, "1", "expo of the yaw rate", lo=0.0, hi=1.0)
    expo_throttle: float = spec(0.0, "1", "expo of the throttle (each side of centre)", lo=0.0,
                                hi=1.0)
    # --- limits -----------------------------------------------------------------------------
    roll_max_rad: float = spec(0.35, "rad", "roll reference at full stick (0.35 rad = 20 deg)",
                               lo=0.0, hi=1.2, lo_open=True)
    pitch_max_rad: float = spec(0.35, "rad", "pitch reference at full stick", lo=0.0, hi=1.2,
                                lo_open=True)
    yaw_rate_max_rad_s: float = spec(1.5, "rad/s", "yaw rate at full stick", lo=0.0, hi=10.0,
                                     lo_open=True)
    yaw_lead_max_rad: float = spec(0.6, "rad", "largest lead of the yaw reference over the "
                                   "measured yaw while armed (0: no clamp)", lo=0.0, hi=math.pi)
    thrust_min_n: float = spec(0.0, "N", "thrust at throttle stick fully down", lo=0.0)
    thrust_hover_n: float = spec(15.6, "N", "thrust at throttle stick centre (1.59 kg x 9.81; the "
                                 "lost-pilot 'hover' thrust)", lo=0.0)
    thrust_max_n: float = spec(25.0, "N", "thrust at throttle stick fully up", lo=0.0,
                               lo_open=True)
    climb_rate_max_m_s: float = spec(1.0, "m/s", "climb rate at full throttle stick, altitude "
                                     "hold on", lo=0.0, hi=5.0, lo_open=True)
    altitude_min_m: float = spec(0.0, "m", "lowest altitude reference (up positive)", lo=-10.0,
                                 hi=100.0)
    altitude_max_m: float = spec(3.0, "m", "highest altitude reference (indoor flight arena)",
                                 lo=-10.0, hi=100.0)
    # --- switches ---------------------------------------------------------------------------
    altitude_hold: bool = spec(False, "", "start with altitude hold on (throttle = climb rate)")
    altitude_hold_button: int = spec(3, "", "button toggling altitude hold on its press edge "
                                     "(-1: none)", lo=-1, hi=MAX_INDEX)
    arm_mode: str = spec("momentary", "", "'momentary': press arm_button to arm, disarm_button "
                         "to disarm; 'switch': arm input on = arm, off = disarm (RC switch)",
                         choices=("momentary", "switch"))
    arm_button: int = spec(0, "", "arm button (-1: use arm_axis)", lo=-1, hi=MAX_INDEX)
    arm_axis: int = spec(-1, "", "arm switch on an axis (value > switch_axis_threshold = on; "
                         "-1: none)", lo=-1, hi=MAX_INDEX)
    disarm_button: int = spec(1, "", "disarm button in momentary mode (-1: none)", lo=-1,
                              hi=MAX_INDEX)
    kill_button: int = spec(4, "", "kill switch button: emergency stop (-1: use kill_axis)",
                            lo=-1, hi=MAX_INDEX)
    kill_axis: int = spec(-1, "", "kill switch on an axis (-1: none)", lo=-1, hi=MAX_INDEX)
    switch_axis_threshold: float = spec(0.5, "1", "an axis used as a switch is on above this",
                                        lo=-1.0, hi=1.0)
    arm_requires_throttle_low: bool = spec(True, "", "arm only with the throttle stick low "
                                           "(direct thrust mode)")
    throttle_low_max: float = spec(-0.8, "1", "throttle stick value counted as low for arming",
                                   lo=-1.0, hi=1.0)
    kill_retry_s: float = spec(0.5, "s", "re-send the emergency stop at this period while the "
                               "kill switch is on and no call has succeeded", lo=0.05, hi=10.0)
    # --- lost pilot -------------------------------------------------------------------------
    lost_thrust_policy: str = spec("hold_last", "", "thrust after a Joy timeout: 'hold_last' "
                                   "(last thrust, at most thrust_hover_n), 'hover' "
                                   "(thrust_hover_n), 'altitude_hold' (hold the measured altitude;"
                                   " falls back to hold_last without a fresh state)",
                                   choices=("hold_last", "hover", "altitude_hold"))
    state_timeout_s: float = spec(0.5, "s", "a vehicle state older than this is not used (yaw "
                                  "follow, altitude capture)", lo=0.01, hi=10.0)

    def __post_init__(self) -> None:
        if not self.thrust_min_n <= self.thrust_hover_n < self.thrust_max_n:
            raise ParameterError(
                f"thrust_min_n = {self.thrust_min_n}, thrust_hover_n = {self.thrust_hover_n}, "
                f"thrust_max_n = {self.thrust_max_n}: expected min <= hover < max (N)")
        if self.altitude_min_m >= self.altitude_max_m:
            raise ParameterError(
                f"altitude_min_m = {self.altitude_min_m}: expected < altitude_max_m = "
                f"{self.altitude_max_m}")
        if self.arm_button < 0 and self.arm_axis < 0:
            raise ParameterError("arm_button = arm_axis = -1: expected an arm input (a button "
                                 "index or an axis index)")
        if self.kill_button < 0 and self.kill_axis < 0:
            raise ParameterError("kill_button = kill_axis = -1: expected a kill switch input; "
                                 "flying without a kill switch is not allowed")
        sticks = [self.axis_roll, self.axis_pitch, self.axis_yaw, self.axis_throttle]
        if len(set(sticks)) != 4:
            raise ParameterError(f"axis_roll/pitch/yaw/throttle = {sticks}: expected four "
                                 "different axes")
        for name, axis in (("arm_axis", self.arm_axis), ("kill_axis", self.kill_axis)):
            if axis >= 0 and axis in sticks:
                raise ParameterError(f"{name} = {axis}: this axis is already a stick axis")
        buttons = {"arm_button": self.arm_button, "disarm_button": self.disarm_button,
                   "kill_button": self.kill_button,
                   "altitude_hold_button": self.altitude_hold_button}
        used = [(k, v) for k, v in buttons.items() if v >= 0]
        for i, (k1, v1) in enumerate(used):
            for k2, v2 in used[i + 1:]:
                if v1 == v2 and not ({k1, k2} == {"arm_button", "disarm_button"}
                                     and self.arm_mode == "switch"):
                    raise ParameterError(f"{k1} = {k2} = {v1}: expected different buttons")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


# --- stick shaping ----------------------------------------------------------------------------

def apply_deadband(x: float, deadband: float) -> float:
    """0 inside |x| <= deadband, then linear up to +-1 (continuous at the deadband edge)."""
    x = max(-1.0, min(1.0, x))
    a = abs(x)
    if a <= deadband:
        return 0.0
    return math.copysign((a - deadband) / (1.0 - deadband), x)


def apply_expo(x: float, expo: float) -> float:
    """RC expo: y = (1 - e) x + e x^3; y(+-1) = +-1, slope at 0 is 1 - e."""
    return (1.0 - expo) * x + expo * x ** 3


def shape_stick(x: float, deadband: float, expo: float, invert: bool = False) -> float:
    """Clip to [-1, 1], invert, deadband, expo: the normalised command in [-1, 1]."""
    x = -x if invert else x
    return apply_expo(apply_deadband(x, deadband), expo)


def throttle_to_thrust(u: float, p: TeleopParams) -> float:
    """Shaped throttle in [-1, 1] -> thrust (N): -1 min, 0 hover, +1 max, linear on each side."""
    if u >= 0.0:
        return p.thrust_hover_n + u * (p.thrust_max_n - p.thrust_hover_n)
    return p.thrust_hover_n + u * (p.thrust_hover_n - p.thrust_min_n)


# --- state machine ------------------------------------------------------------------------------

class PilotState(Enum):
    WAITING = "waiting"   # no valid Joy yet: nothing is published
    ACTIVE = "active"     # fresh Joy: sticks drive the setpoint
    LOST = "lost"         # Joy stream timed out: level setpoint, lost-pilot flag raised


class Action(Enum):
    ARM = "arm"
    DISARM = "disarm"
    EMERGENCY_STOP = "emergency_stop"


@dataclass(frozen=True)
class VehicleFeedback:
    """What the teleop needs from the vehicle state (AttitudeState), with its receive time."""

    yaw_rad: float
    altitude_m: float      # up positive (= -z NED)
    valid: bool            # tracking valid and not stale
    stamp_s: float         # receive time on the teleop's clock


@dataclass(frozen=True)
class TeleopOutput:
    """One setpoint tick. ``publish`` False before the first valid Joy (WAITING)."""

    publish: bool
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    thrust_n: float = 0.0
    altitude_hold: bool = False
    altitude_m: float = 0.0
    climb_rate_m_s: float = 0.0
    pilot_lost: bool = False
    state: PilotState = PilotState.WAITING


@dataclass
class TeleopCounters:
    joy_received: int = 0
    joy_rejected: int = 0
    timeouts: int = 0
    arm_requests: int = 0
    disarm_requests: int = 0
    kill_requests: int = 0
    arm_refused_throttle: int = 0
    arm_refused_kill: int = 0
    altitude_hold_refused: int = 0
    last_reject_reason: str = ""


@dataclass
class _Sticks:
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.0
    throttle_raw: float = -1.0


class Teleop:
    """Joy samples in (:meth:`on_joy`), a setpoint per tick out (:meth:`step`), switch actions out.

    Time is passed in explicitly (seconds on one monotonic clock) so tests run without ROS or
    sleeping. :meth:`on_joy` returns the switch actions its sample triggers; :meth:`step` may
    return a repeated EMERGENCY_STOP while the kill switch is on and not yet confirmed.
    """

    def __init__(self, params: TeleopParams) -> None:
        self.p = params
        self.counters = TeleopCounters()
        self.state = PilotState.WAITING
        self._sticks = _Sticks()
        self._last_joy_s: float | None = None
        self._prev_buttons: dict[str, bool] | None = None  # None: next sample sets the baseline
        self._yaw_ref = 0.0
        self._yaw_ref_initialised = False
        self._altitude_hold = params.altitude_hold
        self._altitude_ref = 0.0
        self._altitude_hold_by_failsafe = False
        self._last_thrust = params.thrust_min_n
        self._last_tick_s: float | None = None
        self._feedback: VehicleFeedback | None = None
        self.armed = False              # as far as the teleop knows (last confirmed arm call)
        self._kill_on = False
        self._kill_confirmed = False
        self._last_kill_request_s = -math.inf

    # --- configuration ------------------------------------------------------------------------
    def set_params(self, params: TeleopParams) -> None:
        """Apply new parameters at run time (references and switch baselines are kept)."""
        self.p = params

    # --- inputs -------------------------------------------------------------------------------
    def on_feedback(self, fb: VehicleFeedback) -> None:
        """The latest vehicle state (yaw, altitude); non-finite values are ignored."""
        if math.isfinite(fb.yaw_rad) and math.isfinite(fb.altitude_m):
            self._feedback = fb

    def on_arm_result(self, armed: bool) -> None:
        """The controller accepted an arm (True) or a disarm (False)."""
        if armed and not self.armed:
            self._yaw_ref_initialised = False  # capture the measured yaw at arming
        self.armed = armed

    def on_armed_state(self, armed: bool) -> None:
        """What the actuators report (ActuatorCommand.armed): the truth about arming, also when
        the controller disarmed itself (failsafe) or another client armed it."""
        self.on_arm_result(armed)

    def on_kill_result(self, success: bool) -> None:
        """The controller confirmed the emergency stop (stops the repeats)."""
        if success:
            self._kill_confirmed = True
            self.armed = False

    def _fresh_feedback(self, now_s: float) -> VehicleFeedback | None:
        fb = self._feedback
        if fb is None or not fb.valid or now_s - fb.stamp_s > self.p.state_timeout_s:
            return None
        return fb

    def _reject(self, reason: str) -> list[Action]:
        self.counters.joy_rejected += 1
        self.counters.last_reject_reason = reason
        return []

    def _switch(self, buttons: Sequence[int], axes: Sequence[float], button: int,
                axis: int) -> bool | None:
        """State of a switch on a button or an axis; None if the message lacks that index."""
        if button >= 0:
            return bool(buttons[button]) if button < len(buttons) else None
        if axis >= 0:
            return axes[axis] > self.p.switch_axis_threshold if axis < len(axes) else None
        return False

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int], now_s: float) -> list[Action]:
        """One Joy sample. A malformed sample (missing index, NaN) is dropped and counted and
        does not refresh the timeout."""
        p = self.p
        need_axes = max(p.axis_roll, p.axis_pitch, p.axis_yaw, p.axis_throttle, p.arm_axis,
                        p.kill_axis)
        if len(axes) <= need_axes:
            return self._reject(f"Joy has {len(axes)} axes; axis {need_axes} is configured")
        if not all(math.isfinite(a) for a in axes):
            return self._reject("Joy axes contain NaN or inf")
        switches = {}
        for name, b, a in (("arm", p.arm_button, p.arm_axis), ("kill", p.kill_button, p.kill_axis),
                           ("disarm", p.disarm_button if p.arm_mode == "momentary" else -1, -1),
                           ("alt", p.altitude_hold_button, -1)):
            s = self._switch(buttons, axes, b, a)
            if s is None:
                return self._reject(f"Joy has {len(buttons)} buttons; button {b} ({name}) is "
                                    "configured")
            switches[name] = s
        self.counters.joy_received += 1
        st = self._sticks
        st.roll = shape_stick(axes[p.axis_roll], p.deadband, p.expo_roll_pitch, p.invert_roll)
        st.pitch = shape_stick(axes[p.axis_pitch], p.deadband, p.expo_roll_pitch, p.invert_pitch)
        st.yaw = shape_stick(axes[p.axis_yaw], p.deadband, p.expo_yaw, p.invert_yaw)
        raw_t = max(-1.0, min(1.0, -axes[p.axis_throttle] if p.invert_throttle
                              else axes[p.axis_throttle]))
        st.throttle_raw = raw_t
        st.throttle = apply_expo(apply_deadband(raw_t, p.throttle_deadband), p.expo_throttle)
        self._last_joy_s = now_s
        if self.state is not PilotState.ACTIVE:
            if self._altitude_hold_by_failsafe:
                # The pilot is back: his throttle stick means what it meant before the loss.
                self._altitude_hold = False
                self._altitude_hold_by_failsafe = False
            self.state = PilotState.ACTIVE
        return self._edges(switches, now_s)

    def _edges(self, sw: dict[str, bool], now_s: float) -> list[Action]:
        prev = self._prev_buttons
        self._prev_buttons = dict(sw)
        actions: list[Action] = []
        # The kill switch acts on its level (also on the first sample): on = stop, until confirmed.
        if sw["kill"] and not self._kill_on:
            self._kill_on = True
            self._kill_confirmed = False
            self._last_kill_request_s = now_s
            self.counters.kill_requests += 1
            actions.append(Action.EMERGENCY_STOP)
        elif not sw["kill"]:
            self._kill_on = False
        if prev is None:
            return actions  # baseline sample: a switch already on does not arm
        rising = {k: sw[k] and not prev[k] for k in sw}
        falling = {k: prev[k] and not sw[k] for k in sw}
        if rising["alt"]:
            self._toggle_altitude_hold(now_s)
        if self.p.arm_mode == "switch":
            want_arm, want_disarm = rising["arm"], falling["arm"]
        else:
            want_arm, want_disarm = rising["arm"], rising["disarm"]
        if want_disarm:
            self.counters.disarm_requests += 1
            actions.append(Action.DISARM)
        elif want_arm:
            if self._kill_on:
                self.counters.arm_refused_kill += 1
            elif (self.p.arm_requires_throttle_low and not self._altitude_hold
                  and self._sticks.throttle_raw > self.p.throttle_low_max):
                self.counters.arm_refused_throttle += 1
            else:
                self.counters.arm_requests += 1
                actions.append(Action.ARM)
        return actions

    def _toggle_altitude_hold(self, now_s: float) -> None:
        self._altitude_hold_by_failsafe = False
        if self._altitude_hold:
            self._altitude_hold = False
            self._last_thrust = self.p.thrust_hover_n
            return
        fb = self._fresh_feedback(now_s)
        if fb is None:
            self.counters.altitude_hold_refused += 1  # no altitude to hold
            return
        self._altitude_hold = True
        self._altitude_ref = min(max(fb.altitude_m, self.p.altitude_min_m), self.p.altitude_max_m)

    @property
    def altitude_hold(self) -> bool:
        return self._altitude_hold

    @property
    def yaw_ref_rad(self) -> float:
        return self._yaw_ref

    # --- output -------------------------------------------------------------------------------
    def step(self, now_s: float) -> tuple[TeleopOutput, list[Action]]:
        """Advance to ``now_s``: check the timeout, integrate yaw and altitude, build the setpoint."""
        p = self.p
        dt = 0.0 if self._last_tick_s is None else max(0.0, min(now_s - self._last_tick_s, 0.5))
        self._last_tick_s = now_s
        actions: list[Action] = []
        if (self._kill_on and not self._kill_confirmed
                and now_s - self._last_kill_request_s >= p.kill_retry_s):
            self._last_kill_request_s = now_s
            self.counters.kill_requests += 1
            actions.append(Action.EMERGENCY_STOP)
        if self.state is PilotState.WAITING:
            return TeleopOutput(publish=False), actions
        if (self.state is PilotState.ACTIVE and self._last_joy_s is not None
                and now_s - self._last_joy_s > p.joy_timeout_s):
            self._enter_lost(now_s)
        fb = self._fresh_feedback(now_s)
        # Yaw reference: follow the vehicle while disarmed; capture it at arming.
        if fb is not None and (not self.armed or not self._yaw_ref_initialised):
            self._yaw_ref = wrap_angle(fb.yaw_rad)
            self._yaw_ref_initialised = True
        lost = self.state is PilotState.LOST
        st = self._sticks
        yaw_rate = 0.0 if lost else st.yaw * p.yaw_rate_max_rad_s
        if self.armed or fb is None:
            self._yaw_ref = wrap_angle(self._yaw_ref + yaw_rate * dt)
            if fb is not None and p.yaw_lead_max_rad > 0.0:
                lead = wrap_angle(self._yaw_ref - fb.yaw_rad)
                if abs(lead) > p.yaw_lead_max_rad:
                    self._yaw_ref = wrap_angle(fb.yaw_rad + math.copysign(p.yaw_lead_max_rad, lead))
        if lost:
            out = self._lost_output()
        else:
            out = self._active_output(dt, yaw_rate)
        return out, actions

    def _enter_lost(self, now_s: float) -> None:
        self.state = PilotState.LOST
        self.counters.timeouts += 1
        self._prev_buttons = None  # re-connection: the first sample is a baseline again
        self._sticks = _Sticks()
        if self.p.lost_thrust_policy == "altitude_hold" and not self._altitude_hold:
            fb = self._fresh_feedback(now_s)
            if fb is not None:
                self._altitude_hold = True
                self._altitude_hold_by_failsafe = True
                self._altitude_ref = min(max(fb.altitude_m, self.p.altitude_min_m),
                                         self.p.altitude_max_m)
        if self.p.lost_thrust_policy == "hover":
            self._last_thrust = self.p.thrust_hover_n
        else:
            self._last_thrust = min(self._last_thrust, self.p.thrust_hover_n)

    def _lost_output(self) -> TeleopOutput:
        if self._altitude_hold:
            return TeleopOutput(True, 0.0, 0.0, self._yaw_ref, 0.0, self.p.thrust_hover_n, True,
                                self._altitude_ref, 0.0, True, PilotState.LOST)
        return TeleopOutput(True, 0.0, 0.0, self._yaw_ref, 0.0, self._last_thrust, False, 0.0,
                            0.0, True, PilotState.LOST)

    def _active_output(self, dt: float, yaw_rate: float) -> TeleopOutput:
        p = self.p
        st = self._sticks
        roll = st.roll * p.roll_max_rad
        pitch = st.pitch * p.pitch_max_rad
        if self._altitude_hold:
            climb = st.throttle * p.climb_rate_max_m_s
            self._altitude_ref = min(max(self._altitude_ref + climb * dt, p.altitude_min_m),
                                     p.altitude_max_m)
            if ((climb > 0.0 and self._altitude_ref >= p.altitude_max_m)
                    or (climb < 0.0 and self._altitude_ref <= p.altitude_min_m)):
                climb = 0.0  # at the altitude limit: no feed-forward beyond it
            return TeleopOutput(True, roll, pitch, self._yaw_ref, yaw_rate, p.thrust_hover_n, True,
                                self._altitude_ref, climb, False, PilotState.ACTIVE)
        thrust = throttle_to_thrust(st.throttle, p)
        self._last_thrust = thrust
        return TeleopOutput(True, roll, pitch, self._yaw_ref, yaw_rate, thrust, False, 0.0, 0.0,
                            False, PilotState.ACTIVE)

