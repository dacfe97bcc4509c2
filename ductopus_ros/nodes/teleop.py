"""teleop: pilot input (sensor_msgs/Joy) -> control/setpoint, arm and kill switches (paper Sec. VI-B).

Thin wiring around :class:`ductopus_ros.core.control.teleop.Teleop`: Joy in (any ROS joystick driver on
``joy``, or the board's RC receiver by remapping ``joy:=rc/joy``), vehicle state in (yaw follow and
altitude capture), AttitudeSetpoint out at a fixed rate, ``control/arm`` / ``control/emergency_stop``
called on switch edges, and a latched lost-pilot flag plus /diagnostics when the Joy stream stops.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import ActuatorCommand, AttitudeSetpoint, AttitudeState
from rclpy.node import Node
from sensor_msgs.msg import Joy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from .. import names, node_util
from ..core.control.teleop import Action, PilotState, Teleop, TeleopOutput, TeleopParams, VehicleFeedback
from ..node_util import ERROR, OK, WARN

SERVICE_WAIT_S = 1.0       # an arm/kill request waits this long for its service to appear


class TeleopNode(Node):
    def __init__(self) -> None:
        super().__init__("teleop")
        self.params = node_util.declare_dataclass(self, TeleopParams)
        self.core = Teleop(self.params)
        node_util.on_dataclass_change(self, TeleopParams, "", self._apply_params)
        self.pub_setpoint = self.create_publisher(AttitudeSetpoint, names.SETPOINT,
                                                  names.QOS_RELIABLE)
        self.pub_lost = self.create_publisher(Bool, names.PILOT_LOST, names.QOS_LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.create_subscription(Joy, names.JOY, self._on_joy, names.QOS_SENSOR)
        self.create_subscription(AttitudeState, names.STATE, self._on_state, names.QOS_STREAM)
        self.create_subscription(ActuatorCommand, names.ACTUATORS, self._on_actuators,
                                 names.QOS_STREAM)
        self.cli_arm = self.create_client(SetBool, names.ARM)
        self.cli_kill = self.create_client(Trigger, names.EMERGENCY_STOP)
        self._lost_flag: bool | None = None
        self._service_failures = 0
        self._refusals = (0, 0)
        self._pending: dict[str, tuple] = {}
        self._services_ready: dict[str, bool] = {}
        self._publish_lost(False)
        self._timer = self.create_timer(self.params.period_s, self._tick)
        self.create_timer(1.0, self._diagnostics)
        self.create_timer(0.2, self._watch_services)
        self.get_logger().info(
            f"teleop: {names.JOY} -> {names.SETPOINT} at {self.params.rate_hz:g} Hz, "
            f"joy timeout {self.params.joy_timeout_s:g} s, arm mode {self.params.arm_mode}")

    def _apply_params(self, params: TeleopParams) -> None:
        rate_changed = params.rate_hz != self.params.rate_hz
        self.params = params
        self.core.set_params(params)
        if rate_changed:
            self._timer.cancel()
            self._timer = self.create_timer(params.period_s, self._tick)

    # --- inputs ---------------------------------------------------------------------------------
    def _on_joy(self, msg: Joy) -> None:
        rejected = self.core.counters.joy_rejected
        actions = self.core.on_joy(list(msg.axes), list(msg.buttons), time.monotonic())
        if self.core.counters.joy_rejected != rejected:
            self.get_logger().warning(f"Joy dropped: {self.core.counters.last_reject_reason}",
                                      throttle_duration_sec=2.0)
        self._act(actions)

    def _on_state(self, msg: AttitudeState) -> None:
        self.core.on_feedback(VehicleFeedback(
            yaw_rad=msg.yaw, altitude_m=-msg.position.z,
            valid=bool(msg.tracking_valid and not msg.stale), stamp_s=time.monotonic()))

    def _on_actuators(self, msg: ActuatorCommand) -> None:
        if bool(msg.armed) != self.core.armed:
            self.get_logger().info(f"actuators report {'armed' if msg.armed else 'disarmed'}")
            self.core.on_armed_state(bool(msg.armed))

    # --- outputs --------------------------------------------------------------------------------
    def _tick(self) -> None:
        was = self.core.state
        out, actions = self.core.step(time.monotonic())
        self._act(actions)
        self._retry_pending()
        if out.publish:
            self.pub_setpoint.publish(self._setpoint(out))
        if out.state is not was:
            if out.state is PilotState.LOST:
                self.get_logger().warning(
                    f"pilot lost: no valid Joy for {self.params.joy_timeout_s:g} s; setpoint "
                    f"levelled, yaw held at {out.yaw_rad:.3f} rad, thrust policy "
                    f"{self.params.lost_thrust_policy}")
            elif out.state is PilotState.ACTIVE:
                self.get_logger().info("pilot input active")
        self._publish_lost(out.pilot_lost)

    def _setpoint(self, out: TeleopOutput) -> AttitudeSetpoint:
        sp = AttitudeSetpoint()
        sp.header.stamp = self.get_clock().now().to_msg()
        sp.header.frame_id = "ned"
        sp.roll, sp.pitch, sp.yaw = out.roll_rad, out.pitch_rad, out.yaw_rad
        sp.yaw_rate = out.yaw_rate_rad_s
        sp.thrust = out.thrust_n
        if out.altitude_hold:
            sp.thrust_mode = AttitudeSetpoint.THRUST_ALTITUDE
            sp.altitude = out.altitude_m
            sp.climb_rate = out.climb_rate_m_s
        else:
            sp.thrust_mode = AttitudeSetpoint.THRUST_DIRECT
        sp.position_hold = False
        return sp

    def _publish_lost(self, lost: bool) -> None:
        if lost != self._lost_flag:
            self._lost_flag = lost
            self.pub_lost.publish(Bool(data=lost))
            self._diagnostics()

    # --- services -------------------------------------------------------------------------------
    def _act(self, actions: list[Action]) -> None:
        for action in actions:
            if action is Action.EMERGENCY_STOP:
                self._call(self.cli_kill, Trigger.Request(), action)
            else:
                self._call(self.cli_arm, SetBool.Request(data=action is Action.ARM), action)
        refusals = (self.core.counters.arm_refused_throttle, self.core.counters.arm_refused_kill)
        if refusals[0] > self._refusals[0]:
            self.get_logger().warning("arm switch ignored: throttle stick is not low")
        if refusals[1] > self._refusals[1]:
            self.get_logger().warning("arm switch ignored: the kill switch is on")
        self._refusals = refusals

    def _call(self, client, request, action: Action) -> None:
        """Send now, or hold the request up to SERVICE_WAIT_S while the service is not (yet)
        discovered; a newer arm/disarm replaces an older one."""
        key = "kill" if action is Action.EMERGENCY_STOP else "arm"
        if not client.service_is_ready():
            if key not in self._pending:
                self.get_logger().warning(f"{action.value}: service {client.srv_name} not "
                                          f"available yet; waiting up to {SERVICE_WAIT_S:g} s")
            self._pending[key] = (client, request, action, time.monotonic() + SERVICE_WAIT_S)
            return
        self._pending.pop(key, None)
        future = client.call_async(request)
        future.add_done_callback(lambda f: self._on_reply(f, action))

    def _watch_services(self) -> None:
        """Log when the controller's arm / kill services are discovered and when they vanish:
        a pilot looks for "ready" before using the switches."""
        for client in (self.cli_arm, self.cli_kill):
            ready = client.service_is_ready()
            if ready != self._services_ready.get(client.srv_name, False):
                if ready:
                    self.get_logger().info(f"service {client.srv_name} ready")
                else:
                    self.get_logger().warning(f"service {client.srv_name} lost")
                self._services_ready[client.srv_name] = ready
                self._diagnostics()

    def _retry_pending(self) -> None:
        now = time.monotonic()
        for key, (client, request, action, deadline) in list(self._pending.items()):
            if client.service_is_ready():
                self._call(client, request, action)
            elif now > deadline:
                del self._pending[key]
                self._service_failures += 1
                self.get_logger().error(f"{action.value}: service {client.srv_name} not "
                                        f"available after {SERVICE_WAIT_S:g} s: request dropped")

    def _on_reply(self, future, action: Action) -> None:
        try:
            reply = future.result()
        except Exception as exc:  # the middleware reports a failed call as an exception
            self._service_failures += 1
            self.get_logger().error(f"{action.value} call failed: {exc}")
            return
        if action is Action.EMERGENCY_STOP:
            self.core.on_kill_result(reply.success)
        elif reply.success:
            self.core.on_arm_result(action is Action.ARM)
        level = self.get_logger().info if reply.success else self.get_logger().warning
        level(f"{action.value}: {'accepted' if reply.success else 'refused'}: {reply.message}")

    # --- diagnostics ----------------------------------------------------------------------------
    def _diagnostics(self) -> None:
        c = self.core.counters
        state = self.core.state
        if state is PilotState.LOST:
            level, text = WARN, "pilot lost: Joy stream timed out"
        elif c.joy_rejected and c.joy_received == 0:
            level, text = ERROR, f"every Joy rejected: {c.last_reject_reason}"
        elif state is PilotState.WAITING:
            level, text = OK, f"waiting for Joy on {names.JOY}"
        else:
            level, text = OK, "pilot input active"
        values = {
            "state": state.value, "pilot_lost": state is PilotState.LOST,
            "armed_by_teleop": self.core.armed, "altitude_hold": self.core.altitude_hold,
            "yaw_ref_rad": f"{self.core.yaw_ref_rad:.4f}",
            "joy_received": c.joy_received, "joy_rejected": c.joy_rejected,
            "last_reject_reason": c.last_reject_reason, "timeouts": c.timeouts,
            "arm_requests": c.arm_requests, "disarm_requests": c.disarm_requests,
            "kill_requests": c.kill_requests, "arm_refused_throttle": c.arm_refused_throttle,
            "arm_refused_kill": c.arm_refused_kill, "service_failures": self._service_failures,
            "arm_service_ready": self._services_ready.get(self.cli_arm.srv_name, False),
            "kill_service_ready": self._services_ready.get(self.cli_kill.srv_name, False),
        }
        node_util.publish_diagnostics(
            self, self.pub_diag, [node_util.diagnostic_status(self, level, text, values)])


def main(args: list[str] | None = None) -> int:
    return node_util.run(TeleopNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
