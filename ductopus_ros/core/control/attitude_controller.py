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
from dataclasses import replace

import numpy as np

from ..util.frames import wrap_angle
from ..util.params import VehicleParams
from .controller_config import (
    AXES,
    CONTROLLER_LADRC,
    CONTROLLER_PID,
    CONTROLLER_TYPES,
    THRUST_ALTITUDE,
    THRUST_DIRECT,
    ControllerConfig,
    FailsafeConfig,
    LadrcConfig,
    PidConfig,
    ReferenceConfig,
    SchedulingConfig,
)
from .controller_io import (
    MODE_ARMED,
    MODE_DISARMED,
    MODE_EMERGENCY,
    MODE_FAILSAFE,
    MODE_NAMES,
    ControlOutput,
    EsoSnapshot,
    Setpoint,
    StateSample,
)
from .ladrc import ActuatorLag, LadrcAxis, ReferenceShaper
from .outer_loop import AltitudeHold, PositionHold
from .pid import PidAxis
from .safety import SafetyStateMachine

# the parameter and input/output records live in controller_config and controller_io; the nodes,
# the simulator and the benchmarks import them from here
__all__ = ["AXES", "CONTROLLER_LADRC", "CONTROLLER_PID", "CONTROLLER_TYPES", "MODE_ARMED",
           "MODE_DISARMED", "MODE_EMERGENCY", "MODE_FAILSAFE", "MODE_NAMES", "THRUST_ALTITUDE",
           "THRUST_DIRECT", "AttitudeController", "ControlOutput", "ControllerConfig",
           "EsoSnapshot", "FailsafeConfig", "LadrcConfig", "PidConfig", "ReferenceConfig",
           "SchedulingConfig", "Setpoint", "StateSample"]

# ----------------------------------------------------------------------------------------------
# the controller
# ----------------------------------------------------------------------------------------------

class AttitudeController(SafetyStateMachine):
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

    def set_params(self, config: ControllerConfig) -> None:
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
        """One control step at ``now_s``; see the module docstring.

        The phases: measurement update, the input that acted over the last interval, the
        mode/safety state machine, the control law (references, attitude torque, thrust) and
        the output."""
        if not math.isfinite(now_s):
            self.rejected_inputs += 1
            return self._output
        last = self._last_step_s
        h = 0.0 if last is None else min(max(now_s - last, 0.0), 0.1)
        self._last_step_s = now_s
        self.steps += 1
        meas = self._take_measurement(now_s, measurement)
        if setpoint is not None:
            self._accept_setpoint(setpoint)
        sp = self._setpoint
        flying = self.mode in (MODE_ARMED, MODE_FAILSAFE)
        applied, thrust_applied = self._applied_input(flying, achieved)
        self._update_mode(now_s)
        refs, ref_rates, ref_accels = self._references(h, sp)
        torque = self._attitude_torque(h, meas, applied, refs, ref_rates, ref_accels, flying)
        thrust, thrust_applied = self._thrust(h, now_s, sp, meas, thrust_applied)
        return self._emit(torque, thrust, thrust_applied, meas is not None)

    # --- the step's phases -------------------------------------------------------------------
    def _take_measurement(self, now_s: float, measurement: StateSample | None) -> StateSample | None:
        """Measurement update: the sample this step corrects with (None: predict-only)."""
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
        return meas

    def _applied_input(self, flying: bool, achieved: tuple[float, np.ndarray] | None
                       ) -> tuple[tuple[float, ...] | list[float], float]:
        """The torque and thrust that acted over the last interval (what the ESO must be fed):
        the allocator's achieved wrench when given and finite, else the last demand."""
        if not flying:
            return (0.0, 0.0, 0.0), 0.0
        applied, thrust_applied = self._torque_cmd, self._thrust_cmd
        if achieved is not None:
            t_a, tau_a = achieved
            if math.isfinite(t_a) and all(math.isfinite(float(v)) for v in tau_a):
                return (float(tau_a[0]), float(tau_a[1]), float(tau_a[2])), float(t_a)
            self.rejected_inputs += 1
        return applied, thrust_applied

    def _references(self, h: float, sp: Setpoint) -> tuple[tuple, tuple, tuple]:
        """Attitude references, rates and accelerations: setpoint, position hold or failsafe
        level, then the reference shapers."""
        roll_r, pitch_r, yaw_r, yaw_rate_r = sp.roll, sp.pitch, sp.yaw, sp.yaw_rate
        last_m = self._last_meas
        if self.mode == MODE_ARMED and sp.position_hold and last_m is not None:
            roll_r, pitch_r = self._pos.update(h, last_m.position_ned, last_m.velocity_ned,
                                               sp.position_ned, last_m.yaw)
        if self.mode == MODE_FAILSAFE:
            roll_r, pitch_r, yaw_r, yaw_rate_r = 0.0, 0.0, self._failsafe_yaw, 0.0
        refs = (roll_r, pitch_r, yaw_r)
        ref_rates = (0.0, 0.0, yaw_rate_r)
        ref_accels = (0.0, 0.0, 0.0)
        if self.config.reference.enabled and self.mode in (MODE_ARMED, MODE_FAILSAFE):
            sh = self._shapers
            r0, d0, a0 = sh[0].update(h, roll_r, 0.0)
            r1, d1, a1 = sh[1].update(h, pitch_r, 0.0)
            r2, d2, a2 = sh[2].update(h, yaw_r, yaw_rate_r)
            refs, ref_rates, ref_accels = (r0, r1, r2), (d0, d1, d2), (a0, a1, a2)
        return refs, ref_rates, ref_accels

    def _attitude_torque(self, h: float, meas: StateSample | None, applied, refs, ref_rates,
                         ref_accels, flying: bool) -> list[float]:
        """The control law of the three axes (the estimators always run, so they are warm;
        output only when flying), limited per axis."""
        y = (meas.roll, meas.pitch, meas.yaw) if meas is not None else (None, None, None)
        rates = meas.rate_frd if meas is not None else (None, None, None)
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
        return torque

    def _thrust(self, h: float, now_s: float, sp: Setpoint, meas: StateSample | None,
                thrust_applied: float) -> tuple[float, float]:
        """Thrust: direct, altitude hold (bumpless start) or the failsafe ramp; also returns the
        applied thrust the altitude hold started from."""
        thrust = 0.0
        last_m = self._last_meas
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
        return min(max(thrust, 0.0), self.config.thrust_max_n), thrust_applied

    def _emit(self, torque: list[float], thrust: float, thrust_applied: float,
              measurement_used: bool) -> ControlOutput:
        """The output: zero unless flying; remembered as the demand that acts next."""
        if self.mode not in (MODE_ARMED, MODE_FAILSAFE):
            torque = [0.0, 0.0, 0.0]
            thrust = 0.0
        self._torque_cmd = torque
        self._thrust_cmd = thrust
        self._output = ControlOutput(
            thrust, np.array(torque), self.mode, self._snapshot(thrust_applied),
            self._last_meas.stamp_s if self._last_meas is not None else math.nan, measurement_used)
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
