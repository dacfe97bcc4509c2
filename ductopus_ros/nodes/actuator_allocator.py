"""actuator_allocator: control/wrench -> actuators/command (paper Sec. III-E allocation).

Thin wiring around :class:`ductopus_ros.core.allocation.actuator_allocator.Allocator`:

* ``control/eso`` (EsoState) gives the controller's mode: the rotors are commanded only while
  the mode is ARMED or FAILSAFE and that stream is fresh (``mode_timeout_s``). It is *polled*
  (taken before each allocation and at each watchdog tick, never a wake-up of its own): the
  controller publishes a mode change before the wrench of the same step, so the wrench that
  follows is allocated with the new mode; a change to a non-flying mode seen at a watchdog tick
  publishes a zero command at once;
* every ``control/wrench`` (WrenchStamped, body FRD, thrust = -force.z) is allocated immediately
  and published on ``actuators/command`` (rotor speeds, vane angles, requested and achieved
  wrench, saturation flags, armed, sequence, ``source_stamp`` = the wrench's header stamp, i.e.
  the state sample it derives from);
* a watchdog publishes zero commands while the wrench stream is missing (``wrench_timeout_s``),
  repeated at ``watchdog_rate_hz``; it is a timer restarted by every wrench, so while the stream
  flows it never wakes the node;
* NaN/inf wrenches are dropped and counted; /diagnostics once a second.
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import ActuatorCommand, EsoState
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node

from .. import names, node_util
from ..core.allocation.actuator_allocator import AllocationResult, Allocator, AllocatorConfig
from ..lean_executor import polled
from ..node_util import OK, WARN

FLYING_MODES = (EsoState.MODE_ARMED, EsoState.MODE_FAILSAFE)
MODE_TEXT = {EsoState.MODE_DISARMED: "DISARMED", EsoState.MODE_ARMED: "ARMED",
             EsoState.MODE_FAILSAFE: "FAILSAFE", EsoState.MODE_EMERGENCY: "EMERGENCY"}


class ActuatorAllocatorNode(Node):
    def __init__(self) -> None:
        super().__init__("actuator_allocator")
        self.vehicle = node_util.declare_vehicle(self)
        self.config = node_util.declare_dataclass(self, AllocatorConfig)
        self.core = Allocator(self.vehicle, self.config)
        node_util.on_dataclass_change(self, AllocatorConfig, "", self._apply_config)
        self._mode = EsoState.MODE_DISARMED
        self._mode_at = -math.inf
        self._eso_seen = 0
        self._wrench_at = -math.inf
        self._last_wrench: WrenchStamped | None = None
        self._sequence = 0
        self._rejected = 0
        self._timeouts = 0
        self._timed_out = True
        self._saturated = 0
        self._last_sat = 0
        self.pub = self.create_publisher(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self._eso = polled(self, EsoState, names.ESO, names.QOS_STREAM)
        self.create_subscription(WrenchStamped, names.WRENCH, self._on_wrench, names.QOS_STREAM)
        self._watchdog = self.create_timer(self.config.wrench_timeout_s, self._on_watchdog)
        self._arm_watchdog(True)      # no stream yet: zero commands at the repeat rate
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(
            f"actuator_allocator: {names.WRENCH} -> {names.ACTUATORS}, airspeed compensation "
            f"{'on' if self.config.compensate_airspeed else 'off'}, wrench timeout "
            f"{self.config.wrench_timeout_s * 1e3:.0f} ms")

    def _apply_config(self, config: AllocatorConfig) -> None:
        self.config = config
        self.core.set_params(config)
        self._arm_watchdog(self._timed_out)

    def _arm_watchdog(self, timed_out: bool) -> None:
        """Restart the watchdog: one wrench timeout from now, or (timed out) the repeat period."""
        period = 1.0 / self.config.watchdog_rate_hz if timed_out else self.config.wrench_timeout_s
        ns = int(period * 1e9)
        if self._watchdog.timer_period_ns != ns:
            self._watchdog.timer_period_ns = ns
        self._watchdog.reset()

    def _flying(self, now: float) -> bool:
        return self._mode in FLYING_MODES and now - self._mode_at <= self.config.mode_timeout_s

    # --- inputs -----------------------------------------------------------------------------
    def _poll_mode(self, now: float) -> bool:
        """Take the controller's newest mode; True when it just left the flying modes."""
        msg = self._eso.latest()
        if msg is None or self._eso.count == self._eso_seen:
            return False
        self._eso_seen = self._eso.count
        was_flying = self._mode in FLYING_MODES
        self._mode = msg.mode
        self._mode_at = now
        return was_flying and msg.mode not in FLYING_MODES

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        vals = (f.z, t.x, t.y, t.z)
        if not all(math.isfinite(v) for v in vals):
            self._rejected += 1
            self.get_logger().warning("control/wrench with NaN/inf dropped",
                                      throttle_duration_sec=2.0)
            return
        now = time.monotonic()
        self._poll_mode(now)
        self._wrench_at = now
        self._last_wrench = msg
        if self._timed_out:
            self._timed_out = False
        self._arm_watchdog(False)
        torque = np.array(vals[1:])
        res = self.core.allocate(-f.z, torque, self._flying(now))
        self._publish(res, -f.z, torque, msg.header.stamp)

    def _on_watchdog(self) -> None:
        now = time.monotonic()
        if self._poll_mode(now):
            self._publish_zero("mode " + MODE_TEXT.get(self._mode, str(self._mode)))
        if now - self._wrench_at >= self.config.wrench_timeout_s - 1e-3:
            if not self._timed_out:
                self._timed_out = True
                self._timeouts += 1
                self.get_logger().warning(
                    f"no {names.WRENCH} for {self.config.wrench_timeout_s * 1e3:.0f} ms: rotors zero")
                self._arm_watchdog(True)
            self._publish_zero("wrench timeout")

    # --- outputs ----------------------------------------------------------------------------
    def _publish_zero(self, why: str) -> None:
        stamp = self._last_wrench.header.stamp if self._last_wrench is not None else None
        res = self.core.allocate(0.0, np.zeros(3), False)
        self._publish(res, 0.0, np.zeros(3), stamp)

    def _publish(self, res: AllocationResult, thrust_req: float, torque_req: np.ndarray,
                 source_stamp) -> None:
        m = ActuatorCommand()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = "frd"
        m.rotor_speed = [float(res.rotor_speed_rad_s[0]), float(res.rotor_speed_rad_s[1])]
        m.vane_angle = [float(x) for x in res.vane_angle]
        m.torque_requested.x, m.torque_requested.y, m.torque_requested.z = (
            float(torque_req[0]), float(torque_req[1]), float(torque_req[2]))
        m.thrust_requested = float(thrust_req)
        m.torque_achieved.x, m.torque_achieved.y, m.torque_achieved.z = (
            float(res.torque_frd[0]), float(res.torque_frd[1]), float(res.torque_frd[2]))
        m.thrust_achieved = float(res.thrust_n)
        m.saturation = int(res.saturation)
        m.armed = bool(res.armed)
        m.sequence = self._sequence
        self._sequence += 1
        if source_stamp is not None:
            m.source_stamp = source_stamp
        if res.saturation:
            self._saturated += 1
        self._last_sat = res.saturation
        self.pub.publish(m)

    def _diagnostics(self) -> None:
        now = time.monotonic()
        age = now - self._wrench_at
        if self._timed_out and self._sequence > 0 and math.isfinite(age):
            level, text = WARN, "wrench stream timed out: rotors zero"
        elif not math.isfinite(age):
            level, text = OK, f"waiting for {names.WRENCH}"
        elif self._flying(now):
            level, text = OK, "allocating (armed)"
        else:
            level, text = OK, f"rotors zero (controller {MODE_TEXT.get(self._mode, self._mode)})"
        values = {
            "commands": self._sequence, "rejected_inputs": self._rejected,
            "wrench_timeouts": self._timeouts,
            "wrench_age_ms": f"{age * 1e3:.1f}" if math.isfinite(age) else "never",
            "controller_mode": MODE_TEXT.get(self._mode, str(self._mode)),
            "saturated_commands": self._saturated, "last_saturation": self._last_sat,
            "compensate_airspeed": self.config.compensate_airspeed,
        }
        node_util.publish_diagnostics(
            self, self.pub_diag, [node_util.diagnostic_status(self, level, text, values)])


def main(args: list[str] | None = None) -> int:
    return node_util.run(ActuatorAllocatorNode, args=args, robust=True)


if __name__ == "__main__":
    raise SystemExit(main())
