"""Three-axis attitude controller with its safety state machine - no ROS (paper Sec. V).

:class:`AttitudeController` is what the ``attitude_controller`` node wraps and what the core
simulator and the benchmarks run in a ROS-free closed loop. Call :meth:`AttitudeController.step`

* on every new state sample (``measurement`` given: ESO correction + control output), and
* on a fixed-rate tick in between (``measurement=None``: predict-only ESO step),

with ``now_s`` the time on one monotonic clock. The ESOs advance by the real elapsed time with
the input that was actually applied (the allocator's achieved torque), so irregular steps are
exact (see :mod:`.eso`).

Modes (the EsoState MODE_* values):

* DISARMED: zero thrust and torque; :meth:`arm` is refused with a reason unless the last state
  is fresh, valid, finite and nearly level. Arming resets the estimators to the measured state
  (bumpless).
* ARMED: LADRC (or the PID baseline) per axis; optional altitude / position hold outer loops.
* FAILSAFE: entered from ARMED when no fresh valid state arrived for ``failsafe.stale_frames``
  mocap periods. Level attitude (roll = pitch = 0, yaw held), thrust ramped down to
  ``failsafe.thrust_fraction`` of hover over ``failsafe.ramp_s``, then DISARMED after
  ``failsafe.timeout_s``. Latched: a returning state does not resume normal flight; the operator
  re-arms (``arm`` from FAILSAFE, with a fresh state) or disarms.
* EMERGENCY: :meth:`emergency_stop`: zero thrust and torque at once, latched; only
  :meth:`disarm` clears it (then ``arm`` again). Nothing here ever touches the magnets.

NaN/inf or invalid inputs are dropped and counted (``rejected_inputs``); they never reach the output.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..util.frames import wrap_angle
from ..util.params import ParameterError, VehicleParams, spec
from .eso import DISCRETIZATIONS
from .ladrc import ActuatorLag, LadrcAxis, ReferenceShaper, check_bandwidths
from .outer_loop import AltitudeConfig, AltitudeHold, PositionHold, PositionHoldConfig
from .pid import PidAxis, pid_gains_for_bandwidth

MODE_DISARMED = 0
MODE_ARMED = 1
MODE_FAILSAFE = 2
MODE_EMERGENCY = 3
MODE_NAMES = {MODE_DISARMED: "DISARMED", MODE_ARMED: "ARMED", MODE_FAILSAFE: "FAILSAFE",
              MODE_EMERGENCY: "EMERGENCY"}

CONTROLLER_LADRC = 0
CONTROLLER_PID = 1
CONTROLLER_TYPES = {"ladrc": CONTROLLER_LADRC, "pid": CONTROLLER_PID}

THRUST_DIRECT = 0
THRUST_ALTITUDE = 1

AXES = ("roll", "pitch", "yaw")


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------

def _pid_defaults(w: tuple[float, ...], a: float = 0.5) -> tuple[tuple[float, ...], ...]:
    g = [pid_gains_for_bandwidth(x, a) for x in w]
    return (tuple(round(v[0], 6) for v in g), tuple(round(v[1], 6) for v in g),
            tuple(round(v[2], 6) for v in g))


# Defaults: tuned on the roll-axis plant (core/sim/roll_axis.py: servo 20 ms lag + 860 unit/s
# slew; core/sim/load_step.py: 120 Hz mocap with 5 ms latency and 1e-4 rad noise, 30 Hz rate
# filter) by a sweep over the 65 g attach (ductopus_ros/bench/control.py --sweep), then checked
# in the 6-DOF core simulator (core/sim/sim.py) on the paper's 25/35/45/65 g sequence at mocap
# noise 1e-4 and 1e-3 rad:
# w_c = 10, w_o = 4 w_c meets peak <= 3 deg / recovery <= 1 s at both noise levels. Faster
# observers (w_o = 5..7 w_c) are better on the axis model at low noise but turn 1e-3 rad mocap
# noise into torque noise that eats the servo slew (limit cycles); w_c is bounded by the servo.
_W_C = (10.0, 10.0, 6.0)
_W_O = (40.0, 40.0, 24.0)
_PID_KP, _PID_KD, _PID_KI = _pid_defaults((8.0, 8.0, 5.0))


@dataclass(frozen=True)
class LadrcConfig:
    """LADRC per axis [roll, pitch, yaw] (parameters ``ladrc.*``)."""

    w_c_rad_s: tuple[float, ...] = spec(_W_C, "rad/s", "controller bandwidth per axis "
                                        "(k_p = w_c^2, k_d = 2 w_c)", lo=0.0, lo_open=True,
                                        hi=500.0, length=3)
    w_o_rad_s: tuple[float, ...] = spec(_W_O, "rad/s", "observer bandwidth per axis "
                                        "(poles at exp(-w_o h)); must be >= w_c, typically 3-5 x",
                                        lo=0.0, lo_open=True, hi=2000.0, length=3)
    b0_scale: tuple[float, ...] = spec((1.0, 1.0, 1.0), "1", "b0 = b0_scale / inertia per axis "
                                       "(1: the vehicle's inertia)", lo=0.1, hi=10.0, length=3)
    discretization: str = spec("current", "", "ESO discretisation: current (paper, exact ZOH) "
                               "or euler (comparison)", choices=DISCRETIZATIONS)
    actuator_model: bool = spec(True, "", "feed the ESO the achieved torque passed through the "
                                "vehicle's servo/rotor lag and slew model (vane.servo_*, "
                                "rotor.time_constant_s) instead of the raw demand")
    delay_compensation_max_s: float = spec(0.05, "s", "run the ESO at the capture time of each "
                                           "state sample (its age: header stamp to arrival) and "
                                           "predict to now with the applied torques, for ages up "
                                           "to this; 0: off (the paper's ESO, sample taken as "
                                           "current)", lo=0.0, hi=0.5)

    def __post_init__(self) -> None:
        for i, axis in enumerate(AXES):
            try:
                check_bandwidths(self.w_c_rad_s[i], self.w_o_rad_s[i], axis)
            except ValueError as exc:
                raise ParameterError(f"ladrc: {exc}") from exc


@dataclass(frozen=True)
class PidConfig:
    """PID baseline per axis [roll, pitch, yaw] in acceleration units times inertia (``pid.*``).

    Defaults place the rigid-body poles at -w, -w, -w/2 with w = 8 rad/s (roll, pitch) and
    5 rad/s (yaw), the best PID of the same tuning sweep as the LADRC defaults.
    """

    kp_1_s2: tuple[float, ...] = spec(_PID_KP, "1/s^2", "angle gain", lo=0.0, hi=1e6, length=3)
    kd_1_s: tuple[float, ...] = spec(_PID_KD, "1/s", "body-rate gain", lo=0.0, hi=1e4, length=3)
    ki_1_s3: tuple[float, ...] = spec(_PID_KI, "1/s^3", "integral gain", lo=0.0, hi=1e8, length=3)
    integral_limit_n_m: tuple[float, ...] = spec((0.12, 0.12, 0.2), "N m", "clamp of the integral "
                                                 "torque", lo=0.0, length=3)
    rate_max_rad_s: tuple[float, ...] = spec((3.0, 3.0, 2.0), "rad/s", "limit of the rate demand "
                                             "k_p/k_d e of the angle -> rate cascade", lo=0.0,
                                             lo_open=True, length=3)


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference shaping per axis [roll, pitch, yaw] (``reference.*``): see ladrc.ReferenceShaper."""

    enabled: bool = spec(True, "", "shape attitude references to what the vehicle can follow")
    bandwidth_rad_s: tuple[float, ...] = spec((8.0, 8.0, 6.0), "rad/s", "profile bandwidth",
                                              lo=0.0, lo_open=True, hi=1000.0, length=3)
    rate_max_rad_s: tuple[float, ...] = spec((1.5, 1.5, 1.5), "rad/s", "profile rate limit",
                                             lo=0.0, lo_open=True, length=3)
    accel_max_rad_s2: tuple[float, ...] = spec((3.0, 3.0, 4.0), "rad/s^2",
                                               "profile acceleration limit (roll/pitch: half the "
                                               "vane authority / inertia: the servo slew needs "
                                               "the rest)", lo=0.0, lo_open=True,
                                               length=3)


@dataclass(frozen=True)
class FailsafeConfig:
    """Stale-state failsafe (``failsafe.*``; docs/safety.md)."""

    mocap_period_s: float = spec(1.0 / 120.0, "s", "nominal period of the state stream",
                                 lo=0.0005, hi=1.0)
    stale_frames: int = spec(3, "", "no fresh valid state for this many periods -> FAILSAFE "
                             "(and arming refused)", lo=1, hi=1000)
    thrust_fraction: float = spec(0.8, "1", "thrust the failsafe ramps down to, fraction of the "
                                  "vehicle's hover thrust", lo=0.0, hi=1.0)
    ramp_s: float = spec(1.0, "s", "duration of the thrust ramp", lo=0.0, hi=60.0)
    timeout_s: float = spec(3.0, "s", "FAILSAFE -> DISARMED (rotors off) after this long",
                            lo=0.0, hi=600.0)
    pilot_lost_s: float = spec(3.0, "s", "pilot lost (teleop/pilot_lost true) this long while "
                               "ARMED -> FAILSAFE; 0 disables", lo=0.0, hi=600.0)

    @property
    def stale_after_s(self) -> float:
        return self.stale_frames * self.mocap_period_s


@dataclass(frozen=True)
class ControllerConfig:
    """All parameters of the attitude controller core (ROS parameters of attitude_controller)."""

    controller_type: str = spec("ladrc", "", "ladrc (paper) or pid (baseline)",
                                choices=tuple(CONTROLLER_TYPES))
    torque_limit_n_m: tuple[float, ...] = spec((0.12, 0.12, 0.2), "N m", "limit of the torque "
                                               "demand per axis (roll/pitch: vane authority)",
                                               lo=0.0, lo_open=True, length=3)
    thrust_max_n: float = spec(30.0, "N", "limit of the thrust demand", lo=0.0, lo_open=True)
    tilt_max_rad: float = spec(0.5, "rad", "limit of the roll/pitch reference", lo=0.0,
                               lo_open=True, hi=1.4)
    arm_tilt_max_rad: float = spec(0.35, "rad", "arming refused when |roll| or |pitch| exceeds this",
                                   lo=0.0, lo_open=True, hi=3.2)
    achieved_timeout_s: float = spec(0.05, "s", "an achieved wrench older than this is ignored and "
                                     "the ESO is fed the (limited) demand instead", lo=0.0)
    ladrc: LadrcConfig = field(default_factory=LadrcConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    altitude: AltitudeConfig = field(default_factory=AltitudeConfig)
    position: PositionHoldConfig = field(default_factory=PositionHoldConfig)


@dataclass(frozen=True)
class SchedulingConfig:
    """How the attitude_controller node runs the core (parameters ``scheduling.*``; node only).

    While flying (ARMED, FAILSAFE) the node steps the controller on every new state at once and,
    when no state has come for one period, on a tick (predict-only ESO steps), so commands leave
    at least at ``rate_hz`` and never more than one per period beyond the states. On the ground
    (DISARMED, EMERGENCY: the rotor demand is zero) it ticks and publishes at ``idle_rate_hz``
    only, mode changes at once.
    """

    rate_hz: float = spec(200.0, "Hz", "control rate while flying: at least one step and "
                          "command per 1/rate_hz (200 default, 500 supported)", lo=10.0, hi=2000.0)
    idle_rate_hz: float = spec(10.0, "Hz", "rate of ticks and of control/wrench + control/eso "
                               "while DISARMED or EMERGENCY (zero rotor demand; mode changes "
                               "are published at once)", lo=1.0, hi=2000.0)
    mode: str = spec("timer", "", "timer: an rclpy timer, restarted by every state step (one "
                     "thread); thread: a dedicated control thread sleeping to absolute monotonic "
                     "deadlines. With use_sim_time always timer. Read-only at run time",
                     choices=("thread", "timer"))
    gc_control: bool = spec(True, "", "freeze start-up objects and run the garbage collector "
                            "in small steps right after a tick instead of at random times "
                            "(read-only at run time)")
    eso_every: int = spec(1, "", "publish control/eso every N-th step (1: every step)", lo=1,
                          hi=1000)
    eso_rate_max_hz: float = spec(100.0, "Hz", "publish control/eso at most this often while "
                                  "flying (mode changes always at once; 0: no limit)", lo=0.0,
                                  hi=10000.0)
    diagnostics_rate_hz: float = spec(1.0, "Hz", "rate of /diagnostics", lo=0.1, hi=50.0)

    def __post_init__(self) -> None:
        if self.idle_rate_hz > self.rate_hz:
            raise ParameterError(f"scheduling.idle_rate_hz = {self.idle_rate_hz:g} Hz is above "
                                 f"scheduling.rate_hz = {self.rate_hz:g} Hz: the ground rate "
                                 "must not exceed the flight rate")

    @property
    def idle_period_s(self) -> float:
        return 1.0 / self.idle_rate_hz

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


# ----------------------------------------------------------------------------------------------
# inputs and outputs
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StateSample:
    """One state measurement (from AttitudeState): NED world, FRD body, ZYX Euler angles."""

    stamp_s: float
    roll: float
    pitch: float
    yaw: float
    rate_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    valid: bool = True
    #: how long before the step it is handed to the controller the sample was captured (s): mocap
    #: exposure to delivery plus transport. The LADRC observer corrects at the capture instant
    #: (up to ladrc.delay_compensation_max_s); 0: treated as captured now (the paper's ESO).
    age_s: float = 0.0

    def finite(self) -> bool:
        # One sum: NaN and inf propagate through it (and values near 1e308 overflow: garbage too).
        r, p, v = self.rate_frd, self.position_ned, self.velocity_ned
        return math.isfinite(self.stamp_s + self.roll + self.pitch + self.yaw + r[0] + r[1] + r[2]
                             + p[0] + p[1] + p[2] + v[0] + v[1] + v[2])


@dataclass(frozen=True)
class Setpoint:
    """Attitude reference (from AttitudeSetpoint)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    thrust_n: float = 0.0
    thrust_mode: int = THRUST_DIRECT
    altitude_m: float = 0.0
    climb_rate_m_s: float = 0.0
    position_hold: bool = False
    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def finite(self) -> bool:
        vals = (self.roll, self.pitch, self.yaw, self.yaw_rate, self.thrust_n)
        if not all(math.isfinite(v) for v in vals):
            return False
        if self.thrust_mode == THRUST_ALTITUDE and not (
                math.isfinite(self.altitude_m) and math.isfinite(self.climb_rate_m_s)):
            return False
        if self.position_hold and not all(math.isfinite(v) for v in self.position_ned):
            return False
        return self.thrust_mode in (THRUST_DIRECT, THRUST_ALTITUDE)


class EsoSnapshot(NamedTuple):
    """The per-axis signals published on control/eso (arrays indexed roll, pitch, yaw).
    A NamedTuple (immutable, cheap to build every tick)."""

    mode: int
    controller: int
    reference: tuple[float, float, float]
    z1: tuple[float, float, float]
    z2: tuple[float, float, float]
    z3: tuple[float, float, float]
    u0: tuple[float, float, float]
    u: tuple[float, float, float]
    b0: tuple[float, float, float]
    disturbance_torque: tuple[float, float, float]
    altitude_active: bool
    altitude_disturbance: float
    estimated_mass: float
    steps: int
    predict_only_steps: int
    rejected_inputs: int


class ControlOutput(NamedTuple):
    """What one step demands: thrust along body -z (N) and body FRD torque (N m). Immutable."""

    thrust_n: float
    torque_frd: np.ndarray
    mode: int
    eso: EsoSnapshot
    source_stamp_s: float     # stamp of the latest state sample used (NaN: none yet)
    measurement_used: bool    # this step corrected with a new measurement


# ----------------------------------------------------------------------------------------------
# the controller
# ----------------------------------------------------------------------------------------------

class AttitudeController:
    """LADRC / PID attitude control of the three axes with arming, failsafe and emergency stop."""

    def __init__(self, vehicle: VehicleParams, config: ControllerConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or ControllerConfig()
        self.inertia = tuple(float(i) for i in vehicle.body.inertia_kg_m2)
        self.mode = MODE_DISARMED
        self.mode_reason = "start-up"
        self.steps = 0
        self.predict_only_steps = 0
        self.rejected_inputs = 0
        self.failsafe_count = 0
        self._last_step_s: float | None = None
        self._last_meas: StateSample | None = None
        self._last_meas_arrival_s: float | None = None
        self._observed: StateSample | None = None    # accepted by observe(), not yet stepped
        self._last_rejected_reason = ""
        self._setpoint = Setpoint(thrust_n=0.0)
        self._setpoint_raw: Setpoint | None = None
        self._torque_cmd = [0.0, 0.0, 0.0]      # last (limited) torque demand
        self._torque_req = [0.0, 0.0, 0.0]      # last demand before limits
        self._thrust_cmd = 0.0
        self._failsafe_start_s = 0.0
        self._pilot_lost_since: float | None = None
        self._failsafe_thrust0 = 0.0
        self._failsafe_yaw = 0.0
        self._alt = AltitudeHold(self.config.altitude, vehicle.body.mass_kg, vehicle.body.gravity_m_s2,
                                 self.config.ladrc.discretization)
        self._pos = PositionHold(self.config.position, vehicle.body.gravity_m_s2)
        self._axes = self._make_axes(self.config)
        self._shapers = self._make_shapers(self.config)
        self._output = self._zero_output(measurement_used=False)

    # --- construction / parameters -----------------------------------------------------------
    def _make_axes(self, c: ControllerConfig) -> list:
        axes: list = []
        for i in range(3):
            wrap = i == 2
            if c.controller_type == "ladrc":
                axes.append(LadrcAxis(c.ladrc.w_c_rad_s[i], c.ladrc.w_o_rad_s[i],
                                      c.ladrc.b0_scale[i] / self.inertia[i], c.ladrc.discretization, wrap,
                                      self._actuator_lag(i) if c.ladrc.actuator_model else None,
                                      c.ladrc.delay_compensation_max_s))
            else:
                axes.append(PidAxis(c.pid.kp_1_s2[i], c.pid.kd_1_s[i], c.pid.ki_1_s3[i],
                                    self.inertia[i], c.pid.integral_limit_n_m[i], wrap,
                                    c.pid.rate_max_rad_s[i]))
        return axes

    @staticmethod
    def _make_shapers(c: ControllerConfig) -> list[ReferenceShaper]:
        r = c.reference
        return [ReferenceShaper(r.bandwidth_rad_s[i], r.rate_max_rad_s[i], r.accel_max_rad_s2[i],
                                wrap=(i == 2)) for i in range(3)]

    def _actuator_lag(self, axis: int) -> ActuatorLag:
        """Torque dynamics of an axis from the vehicle parameters: vanes for roll/pitch (servo lag,
        slew limit times C_Mdelta), rotor speed lag for yaw."""
        v = self.vehicle
        if axis < 2:
            return ActuatorLag(v.vane.servo_time_constant_s, v.vane.servo_rate_max * v.vane.c_m_delta)
        return ActuatorLag(v.rotor.time_constant_s, math.inf)

    @property
    def controller_id(self) -> int:
        return CONTROLLER_TYPES[self.config.controller_type]

    def set_config(self, config: ControllerConfig) -> None:
        """Apply new parameters without a jump in the output.

        Gains change in place; the disturbance estimate (LADRC z3) or the integral (PID) absorbs
        the change of the control law at this instant (bumpless transfer). A change of controller
        type starts the new controller from the measured state with the same output.
        """
        old = self.config
        self.config = config
        for i, sh in enumerate(self._shapers):
            sh.bandwidth = config.reference.bandwidth_rad_s[i]
            sh.rate_max = config.reference.rate_max_rad_s[i]
            sh.accel_max = config.reference.accel_max_rad_s2[i]
        self._alt.set_config(config.altitude)
        self._pos.set_config(config.position)
        if config.controller_type != old.controller_type or \
                config.ladrc.discretization != old.ladrc.discretization or \
                config.ladrc.actuator_model != old.ladrc.actuator_model:
            refs = [a.signals.reference for a in self._axes]
            self._axes = self._make_axes(config)
            meas = self._last_meas
            for i, ax in enumerate(self._axes):
                angle = (meas.roll, meas.pitch, meas.yaw)[i] if meas else 0.0
                rate = meas.rate_frd[i] if meas else 0.0
                ax.reset(angle, rate)
                if getattr(ax, "actuator", None) is not None:
                    ax.actuator.reset(self._torque_cmd[i])
                self._absorb(ax, refs[i], self._torque_req[i])
            return
        for i, ax in enumerate(self._axes):
            before = ax.law(ax.signals.reference)[1]
            if isinstance(ax, LadrcAxis):
                ax.set_gains(config.ladrc.w_c_rad_s[i], config.ladrc.w_o_rad_s[i],
                             config.ladrc.b0_scale[i] / self.inertia[i])
                ax.set_delay_compensation(config.ladrc.delay_compensation_max_s)
            else:
                ax.set_gains(config.pid.kp_1_s2[i], config.pid.kd_1_s[i], config.pid.ki_1_s3[i],
                             self.inertia[i], config.pid.integral_limit_n_m[i])
                ax.rate_max_rad_s = config.pid.rate_max_rad_s[i]
            self._absorb(ax, ax.signals.reference, before)

    @staticmethod
    def _absorb(ax, reference: float, torque_before: float) -> None:
        """Shift the axis' disturbance/integral state so its output equals ``torque_before``."""
        u0, u = ax.law(reference)
        if isinstance(ax, LadrcAxis):
            # u = (u0 - z3) / b0  ->  z3 = u0 - b0 u
            ax.set_disturbance(u0 - ax.b0 * torque_before)
        else:
            ax.integral += (torque_before - u) / ax.inertia

    # --- safety state machine ----------------------------------------------------------------
    def state_fresh(self, now_s: float) -> bool:
        t = self._last_meas_arrival_s
        return t is not None and (now_s - t) <= self.config.failsafe.stale_after_s + 1e-9

    def arm(self, now_s: float) -> tuple[bool, str]:
        """Arm if the state is fresh, valid and nearly level; returns (accepted, reason)."""
        if self.mode == MODE_EMERGENCY:
            return False, "emergency stop is latched: disarm (control/arm false) to clear it, then arm"
        if self.mode == MODE_ARMED:
            return True, "already armed"
        meas = self._last_meas
        if meas is None:
            reason = "no valid state received yet"
            if self._last_rejected_reason:
                reason += f" (last input rejected: {self._last_rejected_reason})"
            return False, reason
        if not self.state_fresh(now_s):
            age_ms = (now_s - self._last_meas_arrival_s) * 1e3
            return False, (f"state is stale: last valid sample {age_ms:.0f} ms ago, limit "
                           f"{self.config.failsafe.stale_after_s * 1e3:.0f} ms "
                           f"({self.config.failsafe.stale_frames} frames)")
        tilt = max(abs(meas.roll), abs(meas.pitch))
        if tilt > self.config.arm_tilt_max_rad:
            return False, (f"vehicle tilted {math.degrees(tilt):.1f} deg, arming allowed up to "
                           f"{math.degrees(self.config.arm_tilt_max_rad):.1f} deg")
        previous = self.mode
        for i, ax in enumerate(self._axes):
            ax.reset((meas.roll, meas.pitch, meas.yaw)[i], meas.rate_frd[i])
            self._shapers[i].reset((meas.roll, meas.pitch, meas.yaw)[i])
        self._alt.active = False
        self._pos.reset()
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._torque_req = [0.0, 0.0, 0.0]
        if previous == MODE_FAILSAFE:
            self._thrust_cmd = self._thrust_cmd  # keep flying from the failsafe thrust
        self.mode = MODE_ARMED
        self.mode_reason = "armed by operator" if previous == MODE_DISARMED else \
            f"re-armed from {MODE_NAMES[previous]}"
        return True, self.mode_reason

    def disarm(self, reason: str = "disarmed by operator") -> None:
        """Rotors off; clears FAILSAFE and EMERGENCY latches."""
        self.mode = MODE_DISARMED
        self.mode_reason = reason
        self._thrust_cmd = 0.0
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._alt.active = False

    def emergency_stop(self, now_s: float | None = None) -> ControlOutput:
        """Zero thrust and torque at once, latched. Returns the output to publish immediately."""
        self.mode = MODE_EMERGENCY
        self.mode_reason = "emergency stop"
        self._thrust_cmd = 0.0
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._alt.active = False
        self._output = self._zero_output(measurement_used=False)
        return self._output

    def set_pilot_lost(self, now_s: float, lost: bool) -> None:
        """The pilot's input stream is lost (teleop/pilot_lost). After ``failsafe.pilot_lost_s``
        of it while ARMED the controller enters FAILSAFE (the teleop only levels the setpoint)."""
        if not lost:
            self._pilot_lost_since = None
        elif self._pilot_lost_since is None:
            self._pilot_lost_since = now_s

    def _enter_failsafe(self, now_s: float, why: str) -> None:
        self.mode = MODE_FAILSAFE
        self.mode_reason = why
        self.failsafe_count += 1
        self._failsafe_start_s = now_s
        self._failsafe_thrust0 = self._thrust_cmd
        self._failsafe_yaw = self._axes[2].signals.z1 if isinstance(self._axes[2], LadrcAxis) \
            else (self._last_meas.yaw if self._last_meas else 0.0)
        self._alt.active = False

    # --- the step ----------------------------------------------------------------------------
    def _accept_measurement(self, m: StateSample) -> bool:
        if not m.finite():
            self.rejected_inputs += 1
            self._last_rejected_reason = "state with NaN/inf"
            return False
        if not m.valid:
            self.rejected_inputs += 1
            self._last_rejected_reason = "state not valid (tracking lost or stale)"
            return False
        last = self._last_meas
        if last is not None and m.stamp_s <= last.stamp_s:
            self.rejected_inputs += 1
            self._last_rejected_reason = "state stamp not newer than the previous one"
            return False
        return True

    def _accept_setpoint(self, sp: Setpoint) -> None:
        if sp is self._setpoint_raw:      # the same object as last step: already accepted
            return
        self._setpoint_raw = sp
        if not sp.finite():
            self.rejected_inputs += 1
            self._last_rejected_reason = "setpoint with NaN/inf or unknown thrust mode"
            return
        t = self.config.tilt_max_rad
        self._setpoint = replace(
            sp, roll=min(max(sp.roll, -t), t), pitch=min(max(sp.pitch, -t), t), yaw=wrap_angle(sp.yaw),
            thrust_n=min(max(sp.thrust_n, 0.0), self.config.thrust_max_n))

    def observe(self, now_s: float, measurement: StateSample,
                arrival_s: float | None = None) -> bool:
        """Take a measurement without stepping the estimators; True if it was accepted.

        The node's light path on the ground (DISARMED, EMERGENCY): arming and the freshness check
        need every sample, but nothing is flown and :meth:`arm` re-initialises the estimators
        from the measurement, so they are stepped only at the node's idle rate. The next
        :meth:`step` given this same sample uses it without checking or re-timing it.
        ``arrival_s`` (default ``now_s``): when the sample arrived, for a sample taken from a queue
        later than it came.
        """
        if not math.isfinite(now_s) or not self._accept_measurement(measurement):
            return False
        self._last_meas = measurement
        arrival = now_s if arrival_s is None or not math.isfinite(arrival_s) else arrival_s
        self._last_meas_arrival_s = min(arrival, now_s)
        self._observed = measurement
        return True

    def step(self, now_s: float, measurement: StateSample | None, setpoint: Setpoint | None,
             achieved: tuple[float, np.ndarray] | None = None) -> ControlOutput:
        """One control step at ``now_s``; see the module docstring."""
        if not math.isfinite(now_s):
            self.rejected_inputs += 1
            return self._output
        last = self._last_step_s
        h = 0.0 if last is None else min(max(now_s - last, 0.0), 0.1)
        self._last_step_s = now_s
        self.steps += 1

        meas = None
        if measurement is not None and measurement is self._observed:
            meas = measurement              # accepted and timed by observe()
        elif measurement is not None and self._accept_measurement(measurement):
            meas = measurement
            self._last_meas = measurement
            self._last_meas_arrival_s = now_s
        self._observed = None
        if meas is None:
            self.predict_only_steps += 1
        if setpoint is not None:
            self._accept_setpoint(setpoint)
        sp = self._setpoint

        flying = self.mode in (MODE_ARMED, MODE_FAILSAFE)
        # The torque that acted over the last interval (what the ESO must be fed).
        applied = self._torque_cmd
        thrust_applied = self._thrust_cmd
        if not flying:
            applied, thrust_applied = (0.0, 0.0, 0.0), 0.0
        elif achieved is not None:
            t_a, tau_a = achieved
            if math.isfinite(t_a) and all(math.isfinite(float(v)) for v in tau_a):
                applied = (float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))
                thrust_applied = float(t_a)
            else:
                self.rejected_inputs += 1

        # Safety transitions.
        if self.mode == MODE_ARMED and not self.state_fresh(now_s):
            fs = self.config.failsafe
            self._enter_failsafe(now_s, f"no fresh valid state for {fs.stale_frames} frames "
                                        f"({fs.stale_after_s * 1e3:.0f} ms)")
        lost = self._pilot_lost_since
        fs_cfg = self.config.failsafe
        if self.mode == MODE_ARMED and lost is not None and fs_cfg.pilot_lost_s > 0.0 and \
                now_s - lost >= fs_cfg.pilot_lost_s:
            self._enter_failsafe(now_s, f"pilot lost for {fs_cfg.pilot_lost_s:g} s")
        if self.mode == MODE_FAILSAFE and now_s - self._failsafe_start_s >= self.config.failsafe.timeout_s:
            self.disarm("failsafe timeout: disarmed")
            self.mode_reason = "failsafe timeout: disarmed (re-arm needs a fresh state)"

        # References.
        roll_r, pitch_r, yaw_r, yaw_rate_r = sp.roll, sp.pitch, sp.yaw, sp.yaw_rate
        last_m = self._last_meas
        if self.mode == MODE_ARMED and sp.position_hold and last_m is not None:
            roll_r, pitch_r = self._pos.update(h, last_m.position_ned, last_m.velocity_ned,
                                               sp.position_ned, last_m.yaw)
        if self.mode == MODE_FAILSAFE:
            roll_r, pitch_r, yaw_r, yaw_rate_r = 0.0, 0.0, self._failsafe_yaw, 0.0

        # Attitude axes (the estimators always run, so they are warm; output only when flying).
        y = (meas.roll, meas.pitch, meas.yaw) if meas is not None else (None, None, None)
        rates = meas.rate_frd if meas is not None else (None, None, None)
        refs = (roll_r, pitch_r, yaw_r)
        ref_rates = (0.0, 0.0, yaw_rate_r)
        ref_accels = (0.0, 0.0, 0.0)
        if self.config.reference.enabled and self.mode in (MODE_ARMED, MODE_FAILSAFE):
            sh = self._shapers
            r0, d0, a0 = sh[0].update(h, roll_r, 0.0)
            r1, d1, a1 = sh[1].update(h, pitch_r, 0.0)
            r2, d2, a2 = sh[2].update(h, yaw_r, yaw_rate_r)
            refs, ref_rates, ref_accels = (r0, r1, r2), (d0, d1, d2), (a0, a1, a2)
        lim = self.config.torque_limit_n_m
        torque = [0.0, 0.0, 0.0]
        age = meas.age_s if meas is not None else 0.0
        for i, ax in enumerate(self._axes):
            if isinstance(ax, LadrcAxis):
                u = ax.update(h, y[i], applied[i], refs[i], ref_rates[i], None, ref_accels[i],
                              age)
            else:
                req, app = self._torque_req[i], applied[i]
                tol = 1e-4 + 0.02 * abs(req)
                ax.saturation = 1 if req - app > tol else (-1 if app - req > tol else 0)
                if not flying:
                    ax.saturation = 0
                    ax.integral = 0.0
                u = ax.update(h, y[i], applied[i], refs[i], ref_rates[i], rates[i], ref_accels[i])
            self._torque_req[i] = u
            torque[i] = min(max(u, -lim[i]), lim[i])

        # Thrust.
        thrust = 0.0
        if self.mode == MODE_ARMED:
            if sp.thrust_mode == THRUST_ALTITUDE and last_m is not None:
                tilt_cos = math.cos(last_m.roll) * math.cos(last_m.pitch)
                if not self._alt.active:
                    # Bumpless start: from the thrust flying now, or (just armed, nothing applied
                    # yet) the setpoint's thrust, else hover thrust - never from 0 in the air.
                    start = thrust_applied if thrust_applied > 0.0 else (
                        sp.thrust_n if sp.thrust_n > 0.0 else self.vehicle.hover_thrust_n)
                    self._alt.reset(-last_m.position_ned[2], -last_m.velocity_ned[2],
                                    start * tilt_cos)
                    thrust_applied = start
                alt_meas = -meas.position_ned[2] if meas is not None else None
                thrust = self._alt.update(h, alt_meas, thrust_applied * tilt_cos, sp.altitude_m,
                                          sp.climb_rate_m_s, tilt_cos)
            else:
                self._alt.active = False
                thrust = sp.thrust_n
        elif self.mode == MODE_FAILSAFE:
            fs = self.config.failsafe
            target = min(self._failsafe_thrust0, fs.thrust_fraction * self.vehicle.hover_thrust_n)
            frac = 1.0 if fs.ramp_s <= 0.0 else min((now_s - self._failsafe_start_s) / fs.ramp_s, 1.0)
            thrust = self._failsafe_thrust0 + (target - self._failsafe_thrust0) * frac
        thrust = min(max(thrust, 0.0), self.config.thrust_max_n)

        if self.mode not in (MODE_ARMED, MODE_FAILSAFE):
            torque = [0.0, 0.0, 0.0]
            thrust = 0.0
        self._torque_cmd = torque
        self._thrust_cmd = thrust
        self._output = ControlOutput(
            thrust, np.array(torque), self.mode, self._snapshot(thrust_applied),
            self._last_meas.stamp_s if self._last_meas is not None else math.nan, meas is not None)
        return self._output

    # --- outputs -----------------------------------------------------------------------------
    def _snapshot(self, thrust_applied: float) -> EsoSnapshot:
        s = [ax.signals for ax in self._axes]
        alt = self._alt
        active = alt.active and self.mode == MODE_ARMED
        return EsoSnapshot(
            mode=self.mode, controller=self.controller_id,
            reference=(s[0].reference, s[1].reference, s[2].reference),
            z1=(s[0].z1, s[1].z1, s[2].z1), z2=(s[0].z2, s[1].z2, s[2].z2),
            z3=(s[0].z3, s[1].z3, s[2].z3), u0=(s[0].u0, s[1].u0, s[2].u0),
            u=(s[0].u, s[1].u, s[2].u), b0=(s[0].b0, s[1].b0, s[2].b0),
            disturbance_torque=(s[0].z3 / s[0].b0, s[1].z3 / s[1].b0, s[2].z3 / s[2].b0),
            altitude_active=active,
            altitude_disturbance=alt.disturbance_m_s2 if active else math.nan,
            estimated_mass=alt.estimated_mass_kg(thrust_applied) if active else math.nan,
            steps=self.steps, predict_only_steps=self.predict_only_steps,
            rejected_inputs=self.rejected_inputs)

    def _zero_output(self, measurement_used: bool) -> ControlOutput:
        return ControlOutput(0.0, np.zeros(3), self.mode, self._snapshot(0.0),
                             self._last_meas.stamp_s if self._last_meas is not None else math.nan,
                             measurement_used)

    @property
    def output(self) -> ControlOutput:
        """The last output (what to publish again if needed)."""
        return self._output

    @property
    def last_measurement(self) -> StateSample | None:
        return self._last_meas

    def measurement_age_s(self, now_s: float) -> float:
        t = self._last_meas_arrival_s
        return math.inf if t is None else now_s - t
