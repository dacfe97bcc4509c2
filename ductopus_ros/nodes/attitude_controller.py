"""attitude_controller: LADRC (paper Sec. V) / PID attitude control with arming, failsafe, e-stop.

Thin wiring around :class:`ductopus_ros.core.control.attitude_controller.AttitudeController`:

* ``state`` (AttitudeState) -> a control step at once (ESO correction + output), so the
  pose-to-command latency is compute time, not a wait for the next tick;
  the sample's age (ROS clock minus header.stamp, the capture instant; the message's own
  ``age`` field when the stamp is on another clock) goes with it, so the LADRC observer corrects
  at the capture time and predicts to now (``ladrc.delay_compensation_max_s``);
* while flying, a tick when no state came for one period (``scheduling.rate_hz``, 200 Hz
  default) -> a predict-only step with the real elapsed time; every state step restarts the
  period, so at 120 Hz mocap the commands leave at ~240 Hz (each state at once, one tick between)
  and never more than one period apart. On the ground (DISARMED, EMERGENCY) ticks and outputs run
  at ``scheduling.idle_rate_hz`` (10 Hz) - the rotor demand is zero - and a mode change is
  published at once. With ``use_sim_time`` every state is stepped and answered and the tick runs
  at ``rate_hz`` in every mode: a lockstep simulator advances only when the command of the
  previous period arrived. The tick is an rclpy timer (``scheduling.mode: timer``, default, one thread)
  or a dedicated thread sleeping to absolute monotonic deadlines (``thread``);
* ``control/setpoint`` (AttitudeSetpoint) is stored for the next step; ``actuators/command`` (the
  allocator's achieved wrench, fed to the ESO) is *polled* at each step (it never wakes the
  node: one wake-up per command would double the node's cost);
* out: ``control/wrench`` (WrenchStamped, body FRD: force = (0, 0, -thrust_n), torque in N m;
  header.stamp = the stamp of the state sample the command derives from, for latency tracing;
  frame_id ``frd``), ``control/eso`` (EsoState incl. the mode; on a mode change published *before*
  the wrench of the same step, otherwise right after it), and /diagnostics;
* services ``control/arm`` (SetBool: true arms - refused with a reason unless the state is fresh,
  valid and level; false disarms and clears FAILSAFE / EMERGENCY latches) and
  ``control/emergency_stop`` (Trigger: the zero wrench and EMERGENCY mode are published inside
  the service call, before the response).
"""
from __future__ import annotations

import array
import gc
import math
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import ActuatorCommand, AttitudeSetpoint, AttitudeState, EsoState
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from .. import names, node_util
from ..core.control.attitude_controller import (
    MODE_ARMED,
    MODE_EMERGENCY,
    MODE_FAILSAFE,
    MODE_NAMES,
    AttitudeController,
    ControllerConfig,
    ControlOutput,
    SchedulingConfig,
    Setpoint,
    StateSample,
)
from ..core.util import params as P
from ..core.util.stamps import stamp_to_s
from ..core.util.stats import LatencyStats
from ..lean_executor import polled
from ..node_util import ERROR, OK, WARN

_FLYING = (MODE_ARMED, MODE_FAILSAFE)
BODY_FRAME = "frd"


def _plain(value):
    return list(value) if isinstance(value, (array.array, np.ndarray)) else value


def _fmt(value_s: float, scale: float, fmt: str) -> str:
    """A percentile for /diagnostics in the given unit; "n/a" before the first sample (NaN)."""
    return fmt.format(value_s * scale) if math.isfinite(value_s) else "n/a"


class AttitudeControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("attitude_controller")
        self.vehicle = node_util.declare_vehicle(self)
        self.config = node_util.declare_dataclass(self, ControllerConfig)
        self.sched = node_util.declare_dataclass(self, SchedulingConfig, "scheduling.")
        self.core = AttitudeController(self.vehicle, self.config)
        self._lock = threading.Lock()
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        if self._sim_time:
            self._now = lambda: self.get_clock().now().nanoseconds * 1e-9
        else:
            self._now = time.monotonic

        self._setpoint: Setpoint | None = None
        self._achieved: tuple[float, np.ndarray] | None = None
        self._achieved_at = -math.inf
        self._achieved_seen = 0
        self._published_at = -math.inf     # last control/wrench (idle-rate gating)
        self._flying = False
        self._full_rate = self._sim_time    # lockstep sims need a command every period
        self._states_waking = True
        self._observed: tuple[StateSample, object] | None = None   # on the ground, not stepped
        self._source_stamp = None          # builtin_interfaces/Time of the state behind the output
        self._source_stamp_s = math.nan
        self._published = 0
        self._eso_at = -math.inf
        self._rejected_msgs = 0
        self._last_mode = self.core.mode
        # the last 2000 of each, for /diagnostics percentiles
        self._tick_late = LatencyStats(2000)
        self._step_cost = LatencyStats(2000)
        self._sample_age = LatencyStats(2000)  # state sample ages on arrival (s)
        self._age_unusable = 0               # samples whose stamp is not on our clock
        self._overruns = 0
        self._ticks = 0

        self.pub_wrench = self.create_publisher(WrenchStamped, names.WRENCH, names.QOS_STREAM)
        self.pub_eso = self.create_publisher(EsoState, names.ESO, names.QOS_STREAM)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        # every state wakes the node while flying; on the ground the idle tick takes the newest
        self._states = polled(self, AttitudeState, names.STATE, names.QOS_STREAM, self._on_state)
        self._drained_at = -math.inf
        self.create_subscription(AttitudeSetpoint, names.SETPOINT, self._on_setpoint,
                                 names.QOS_RELIABLE)
        self._actuators = polled(self, ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
        self.create_subscription(Bool, names.PILOT_LOST, self._on_pilot_lost, names.QOS_LATCHED)
        self.create_service(SetBool, names.ARM, self._on_arm)
        self.create_service(Trigger, names.EMERGENCY_STOP, self._on_estop)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.create_timer(1.0 / self.sched.diagnostics_rate_hz, self._diagnostics)

        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._timer = None
        mode = "timer" if self._sim_time else self.sched.mode
        if mode == "thread":
            self._thread = threading.Thread(target=self._control_thread, name="control",
                                            daemon=True)
        else:
            self._timer = self.create_timer(self._tick_period_s(), self._tick)
        self._next_tick = time.monotonic() + self.sched.idle_period_s   # thread mode
        self._set_tick_period()          # on the ground: states taken by the idle tick
        if self.sched.gc_control:
            gc.collect()
            gc.freeze()
            gc.disable()
        if self._thread is not None:
            self._thread.start()
        self.get_logger().info(
            f"attitude_controller: {self.config.controller_type} at {self.sched.rate_hz:g} Hz "
            f"({mode}{', gc controlled' if self.sched.gc_control else ''}), w_c "
            f"{list(self.config.ladrc.w_c_rad_s)} w_o {list(self.config.ladrc.w_o_rad_s)} rad/s, "
            f"failsafe after {self.config.failsafe.stale_frames} frames "
            f"({self.config.failsafe.stale_after_s * 1e3:.0f} ms)")

    # --- parameters -------------------------------------------------------------------------
    def _read(self, cls, prefix: str, overrides: dict):
        """Current parameters + overrides as a validated dataclass. Array parameters set over the
        parameter service arrive as array('d'); they are turned into lists first."""
        flat = {k: _plain(self.get_parameter(k).value) for k in P.to_flat(cls(), prefix)}
        flat.update({k: _plain(v) for k, v in overrides.items()})
        return P.from_flat(cls, {k[len(prefix):]: v for k, v in flat.items()})

    def _on_parameters(self, changes: list) -> SetParametersResult:
        """Validate a run-time change; apply a good one without a jump, reject a bad one with
        the reason (negative or NaN bandwidth, w_o below w_c, unknown controller type...)."""
        ctl_keys = set(P.to_flat(ControllerConfig()))
        ctl = {p.name: p.value for p in changes if p.name in ctl_keys}
        sch = {p.name: p.value for p in changes if p.name.startswith("scheduling.")}
        for name in ("scheduling.mode", "scheduling.gc_control"):
            if name in sch and sch[name] != getattr(self.sched, name.split(".", 1)[1]):
                return SetParametersResult(
                    successful=False, reason=f"{name} is read-only at run time: restart the node")
        if any(p.name.startswith(("body.", "rotor.", "vane.", "slots.", "magnet.")) for p in changes):
            return SetParametersResult(
                successful=False, reason="vehicle parameters are read-only at run time: restart the node")
        try:
            config = self._read(ControllerConfig, "", ctl) if ctl else None
            sched = self._read(SchedulingConfig, "scheduling.", sch) if sch else None
        except P.ParameterError as exc:
            self.get_logger().warning(f"rejected parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        if config is not None:
            with self._lock:
                self.core.set_params(config)
                self.config = config
            self.get_logger().info(f"parameters applied: {', '.join(sorted(ctl))}")
        if sched is not None:
            self.sched = sched
            self._set_tick_period()
        return SetParametersResult(successful=True)

    # --- inputs -----------------------------------------------------------------------------
    def _sample_age_s(self, stamp_s: float, publisher_age_s: float) -> float:
        """Age of a state sample on arrival, for the observer's delay compensation.

        The ROS clock (system or /clock time, as the stamps) minus the header stamp (the capture
        instant) covers everything up to now, the DDS hop included. When that reads outside
        [-5 ms, 0.5 s], or below the publisher's own ``age`` field (capture -> publish, measured
        on its clock), the stamp is on another clock (a host without clock sync, sim time against
        system time): counted, and the sample's ``age`` field is used instead."""
        pub_age = publisher_age_s if 0.0 <= publisher_age_s <= 0.5 else 0.0
        age = self.get_clock().now().nanoseconds * 1e-9 - stamp_s
        if -0.005 <= age <= 0.5 and age >= pub_age - 0.002:
            age = max(age, pub_age)
        else:
            self._age_unusable += 1
            age = pub_age
        self._sample_age.add(age)
        return age

    def _on_state(self, msg: AttitudeState, info: dict) -> None:
        av, p, v = msg.angular_velocity, msg.position, msg.velocity
        stamp_s = stamp_to_s(msg.header.stamp)
        age = self._sample_age_s(stamp_s, msg.age)
        sample = StateSample(stamp_s, msg.roll, msg.pitch, msg.yaw,
                             (av.x, av.y, av.z), (p.x, p.y, p.z), (v.x, v.y, v.z),
                             bool(msg.tracking_valid and not msg.stale), age)
        with self._lock:
            t0 = time.perf_counter()
            if self.core.mode not in _FLYING and not self._full_rate:
                # on the ground: record it (freshness, arming); stepped at the next idle tick.
                # Taken from the queue (info given), it arrived when DDS received it (system
                # clock), and no earlier than the previous take.
                now = self._now()
                arrival = now
                received_ns = info.get("received_timestamp") if info else None
                if received_ns:
                    waited = max(0.0, time.time() - received_ns * 1e-9)
                    arrival = max(self._drained_at, now - waited)
                if self.core.observe(now, sample, arrival):
                    self._observed = (sample, msg.header.stamp)
                return
            out = self.core.step(self._now(), sample, self._setpoint, self._achieved_fresh())
            if out.measurement_used:
                self._source_stamp = msg.header.stamp
                self._source_stamp_s = out.source_stamp_s
            self._publish(out)
            if self._flying or self._full_rate:
                self._restart_period()
            self._record_cost(time.perf_counter() - t0)

    def _on_setpoint(self, msg: AttitudeSetpoint) -> None:
        sp = Setpoint(msg.roll, msg.pitch, msg.yaw, msg.yaw_rate, msg.thrust, int(msg.thrust_mode),
                      msg.altitude, msg.climb_rate, bool(msg.position_hold),
                      (msg.position.x, msg.position.y, msg.position.z))
        if not sp.finite():
            # Dropped and counted here too, so a NaN never replaces the last good setpoint.
            self._rejected_msgs += 1
            self.get_logger().warning("setpoint with NaN/inf or unknown thrust mode dropped",
                                      throttle_duration_sec=2.0)
            return
        self._setpoint = sp

    def _poll_actuators(self) -> None:
        """Take the allocator's newest command (if a new one came) as the achieved wrench."""
        msg = self._actuators.latest()
        if msg is None or self._actuators.count == self._achieved_seen:
            return
        self._achieved_seen = self._actuators.count
        tau = msg.torque_achieved
        vals = (msg.thrust_achieved, tau.x, tau.y, tau.z)
        if not all(math.isfinite(x) for x in vals):
            self._rejected_msgs += 1
            return
        self._achieved = (msg.thrust_achieved, np.array((tau.x, tau.y, tau.z)))
        self._achieved_at = self._now()

    def _on_pilot_lost(self, msg: Bool) -> None:
        with self._lock:
            self.core.set_pilot_lost(self._now(), bool(msg.data))
        if msg.data:
            self.get_logger().warning(
                f"pilot lost (teleop): FAILSAFE after {self.config.failsafe.pilot_lost_s:g} s "
                "unless the pilot returns")

    def _achieved_fresh(self) -> tuple[float, np.ndarray] | None:
        self._poll_actuators()
        if self._now() - self._achieved_at <= self.config.achieved_timeout_s:
            return self._achieved
        return None

    # --- ticks ------------------------------------------------------------------------------
    def _tick_period_s(self) -> float:
        return self.sched.period_s if self._flying or self._full_rate else self.sched.idle_period_s

    def _set_tick_period(self) -> None:
        """Flying: ticks at rate_hz and every state wakes the node; on the ground: ticks at
        idle_rate_hz, each taking the newest state (called on mode changes)."""
        self._states_waking = self._flying or self._full_rate
        self._states.set_waking(self._states_waking)
        period = self._tick_period_s()
        if self._timer is not None:
            self._timer.timer_period_ns = int(period * 1e9)
            self._timer.reset()
        self._next_tick = time.monotonic() + period

    def _restart_period(self) -> None:
        """A state step just published a command: the next tick is one period from now."""
        if self._timer is not None:
            self._timer.reset()
        else:
            self._next_tick = time.monotonic() + self.sched.period_s

    def _drain_states(self) -> None:
        """On the ground: take the newest queued state (the subscription does not wake us)."""
        if not self._states_waking:
            self._states.latest()
            self._drained_at = self._now()

    def _tick(self) -> None:
        self._drain_states()
        with self._lock:
            t0 = time.perf_counter()
            observed, self._observed = self._observed, None
            out = self.core.step(self._now(), observed[0] if observed else None, self._setpoint,
                                 self._achieved_fresh())
            if observed is not None and out.measurement_used:
                self._source_stamp = observed[1]
                self._source_stamp_s = out.source_stamp_s
            self._publish(out)
            self._record_cost(time.perf_counter() - t0)
        self._ticks += 1
        if self._timer is not None and self.sched.gc_control:
            self._collect_garbage()

    def _collect_garbage(self) -> None:
        # Young-generation collection right after a tick, when the next deadline is furthest
        # away; everything from start-up is frozen out of the collector.
        if self._ticks % 20 == 0:
            gc.collect(0)
        if self._ticks % 2000 == 0:
            gc.collect(1)

    def _control_thread(self) -> None:
        """Predict-only steps at absolute monotonic deadlines (no drift, no accumulated lateness);
        a state step moves the deadline to one period after it."""
        while not self._stop.is_set():
            deadline = self._next_tick
            delay = deadline - time.monotonic()
            if delay > 0.0:
                if self._stop.wait(delay):
                    break
                continue          # the deadline may have moved meanwhile: look again
            if not self.context.ok():      # shutting down: rclpy is gone, stop quietly
                break
            late = time.monotonic() - deadline
            with self._lock:
                if self._next_tick != deadline:     # a state step came first
                    continue
                period = self._tick_period_s()
                self._next_tick = deadline + period
            try:
                self._tick()
            except Exception as exc:  # never let the control thread die silently
                if self._stop.is_set() or not self.context.ok():
                    break
                self.get_logger().error(f"control tick failed: {exc!r}", throttle_duration_sec=1.0)
            self._tick_late.add(late)
            with self._lock:
                if time.monotonic() > self._next_tick:          # fell behind: skip, do not burst
                    self._overruns += 1
                    self._next_tick = time.monotonic() + period
            if self.sched.gc_control:
                self._collect_garbage()

    # --- outputs ----------------------------------------------------------------------------
    def _publish(self, out: ControlOutput, force: bool = False) -> None:
        """Publish control/wrench and control/eso for one step (caller holds the lock).

        On a mode change the ESO (carrying the mode the allocator gates the rotors on) goes first;
        otherwise the wrench goes first, so the pose-to-command path does not wait for the ESO
        message to be built."""
        changed = out.mode != self._last_mode
        now = time.monotonic()
        if not changed and not force and not self._flying and not self._full_rate and \
                now - self._published_at < self.sched.idle_period_s - 0.002:
            return      # on the ground: idle rate (the rotor demand is zero anyway)
        self._published += 1
        self._published_at = now
        if changed:
            self._log_mode(out.mode)
            self._eso_at = now
            self.pub_eso.publish(self._eso_msg(out))
            self._last_mode = out.mode
            self._flying = out.mode in (MODE_ARMED, MODE_FAILSAFE)
            self._set_tick_period()
        w = WrenchStamped()
        if self._source_stamp is not None:
            w.header.stamp = self._source_stamp
        else:
            w.header.stamp = self.get_clock().now().to_msg()
        w.header.frame_id = BODY_FRAME
        w.wrench.force.z = -out.thrust_n
        tau = out.torque_frd
        w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = float(tau[0]), float(tau[1]), float(tau[2])
        self.pub_wrench.publish(w)
        if not changed and self._published % self.sched.eso_every == 0:
            rate = self.sched.eso_rate_max_hz if self._flying else 0.0
            if rate <= 0.0 or now - self._eso_at >= 1.0 / rate:
                self._eso_at = now
                self.pub_eso.publish(self._eso_msg(out))

    def _eso_msg(self, out: ControlOutput) -> EsoState:
        e = out.eso
        m = EsoState()
        if self._source_stamp is not None:
            m.header.stamp = self._source_stamp
        else:
            m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = BODY_FRAME
        m.mode = e.mode
        m.controller = e.controller
        m.reference, m.z1, m.z2, m.z3 = list(e.reference), list(e.z1), list(e.z2), list(e.z3)
        m.u0, m.u, m.b0 = list(e.u0), list(e.u), list(e.b0)
        m.disturbance_torque = list(e.disturbance_torque)
        m.altitude_active = e.altitude_active
        m.altitude_disturbance = e.altitude_disturbance
        m.estimated_mass = e.estimated_mass
        m.steps = e.steps
        m.predict_only_steps = e.predict_only_steps
        m.rejected_inputs = e.rejected_inputs + self._rejected_msgs
        return m

    def _log_mode(self, mode: int) -> None:
        text = f"mode {MODE_NAMES[self._last_mode]} -> {MODE_NAMES[mode]}: {self.core.mode_reason}"
        if mode in (MODE_FAILSAFE, MODE_EMERGENCY):
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _record_cost(self, dt: float) -> None:
        self._step_cost.add(dt)

    # --- services ---------------------------------------------------------------------------
    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        if request.data:
            self._drain_states()     # on the ground the newest state decides whether it is fresh
        with self._lock:
            now = self._now()
            if request.data:
                was = self.core.mode
                ok, reason = self.core.arm(now)
                if ok and self.core.mode != was:
                    # the mode change goes out now (and the tick switches to the flight rate)
                    self._publish(self.core.step(now, None, self._setpoint, None), force=True)
            else:
                was = self.core.mode
                self.core.disarm()
                ok, reason = True, f"disarmed (was {MODE_NAMES[was]})"
                self._publish(self.core.step(now, None, self._setpoint, None), force=True)
        # (rclpy forbids one logging call site with two severities: two calls)
        if ok:
            self.get_logger().info(f"arm request {request.data}: accepted: {reason}")
        else:
            self.get_logger().warning(f"arm request {request.data}: refused: {reason}")
        response.success = ok
        response.message = reason
        return response

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            out = self.core.emergency_stop(self._now())
            self._publish(out, force=True)
        self.get_logger().warning("EMERGENCY STOP: rotors to zero, latched (disarm to clear)")
        response.success = True
        response.message = "emergency stop latched: zero rotor demand published; disarm to clear"
        return response

    # --- diagnostics ------------------------------------------------------------------------
    def _diagnostics(self) -> None:
        with self._lock:
            core = self.core
            mode = core.mode
            age = core.measurement_age_s(self._now())
            late_p99, = self._tick_late.percentiles((99.0,))
            cost_p50, cost_p99 = self._step_cost.percentiles((50.0, 99.0))
            age_p50, age_p99 = self._sample_age.percentiles((50.0, 99.0))
            values = {
                "mode": MODE_NAMES[mode], "reason": core.mode_reason,
                "controller": self.config.controller_type, "rate_hz": self.sched.rate_hz,
                "steps": core.steps, "predict_only_steps": core.predict_only_steps,
                "rejected_inputs": core.rejected_inputs + self._rejected_msgs,
                "failsafe_count": core.failsafe_count,
                "state_age_ms": f"{age * 1e3:.1f}" if math.isfinite(age) else "never",
                "tick_overruns": self._overruns,
                "tick_late_p99_us": _fmt(late_p99, 1e6, "{:.0f}"),
                "step_cost_p50_us": _fmt(cost_p50, 1e6, "{:.0f}"),
                "step_cost_p99_us": _fmt(cost_p99, 1e6, "{:.0f}"),
                "sample_age_p50_ms": _fmt(age_p50, 1e3, "{:.2f}"),
                "sample_age_p99_ms": _fmt(age_p99, 1e3, "{:.2f}"),
                "sample_age_unusable": self._age_unusable,
                "delay_compensation_max_ms": f"{self.config.ladrc.delay_compensation_max_s * 1e3:.0f}",
            }
        if mode == MODE_EMERGENCY:
            level, text = ERROR, "emergency stop latched"
        elif mode == MODE_FAILSAFE:
            level, text = ERROR, f"failsafe: {core.mode_reason}"
        elif mode == MODE_ARMED:
            level, text = OK, "armed"
        elif not math.isfinite(age) or age > self.config.failsafe.stale_after_s:
            level, text = WARN, "disarmed, no fresh state"
        else:
            level, text = OK, "disarmed, state fresh"
        node_util.publish_diagnostics(
            self, self.pub_diag, [node_util.diagnostic_status(self, level, text, values)])

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.sched.gc_control:
            gc.enable()


def main(args: list[str] | None = None) -> int:
    return node_util.run(AttitudeControllerNode, args=args, robust=True)


if __name__ == "__main__":
    raise SystemExit(main())
