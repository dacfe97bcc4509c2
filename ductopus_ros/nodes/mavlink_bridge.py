"""mavlink_bridge: the ROS side of the MAVLink 2 link to the flight board (paper Sec. II).

Thin wiring around :class:`ductopus_ros.core.mavlink.mavlink_bridge.MavlinkLink`:

* ``actuators/command`` (ActuatorCommand) -> one SET_ACTUATOR_CONTROL_TARGET each, sent inside the
  callback (no queue; the subscription keeps only the latest sample).
* ``slots/magnets`` (MagnetCommand, latched) -> per-slot COMMAND_LONG with ACK/retry.
* ``mocap/pose`` (PoseStamped, ENU/FLU) -> ATT_POS_MOCAP (NED/FRD, w-first, capture time): the
  newest pose at ``forward_mocap_rate_hz`` (30 Hz; polled, so the 120 Hz stream costs no wake-ups),
  or every pose with 0.
* ``control/eso`` mode: entering ARMED arms the board; DISARMED or EMERGENCY sends the zero-rotor
  target at once and COMPONENT_ARM_DISARM (forced on EMERGENCY). FAILSAFE keeps the rotors: the
  controller is still flying the level, ramped-down descent. The ESO stream is *polled* - before
  each actuator command (the allocator follows every mode change with a command) and at
  ``mode_poll_rate_hz`` - so it costs no wake-up of its own.
* out: ``board/status`` (BoardStatus), ``rc/joy`` (sensor_msgs/Joy), ``/diagnostics``;
  STATUSTEXT goes to the ROS log.
"""
from __future__ import annotations

import array
import math
import select
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import ActuatorCommand, BoardStatus, EsoState, MagnetCommand
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Joy

from .. import names, node_util
from ..core.mavlink.bridge_params import BridgeParams
from ..core.mavlink.framing import stamp_to_usec
from ..core.mavlink.link_state import SLOT_FAULT
from ..core.mavlink.mavlink_bridge import MavlinkLink
from ..core.mavlink.signing import SigningKeyError, load_signing_key
from ..core.util import frames
from ..core.util.params import ParameterError
from ..lean_executor import polled
from ..node_util import ERROR, OK, WARN

_FLYING = (EsoState.MODE_ARMED, EsoState.MODE_FAILSAFE)
#: parameters that may change while running (everything else is fixed at start-up)
_LIVE_PREFIXES = ("maps.rc.", "publish_rc")


class MavlinkBridge(Node):
    def __init__(self) -> None:
        super().__init__("mavlink_bridge")
        self.params = node_util.declare_dataclass(self, BridgeParams)
        p = self.params.link
        key = None
        if p.signing_key_file:
            try:
                key = load_signing_key(p.signing_key_file)
            except SigningKeyError as exc:
                raise ParameterError(f"link.signing_key_file: {exc}") from exc
        self.link = MavlinkLink(p, self.params.maps, signing_key=key)
        self.link.open(time.monotonic())
        self._handle_events(self.link.poll(time.monotonic()))

        self.pub_status = self.create_publisher(BoardStatus, names.BOARD_STATUS,
                                                names.TOPIC_QOS[names.BOARD_STATUS])
        self.pub_joy = self.create_publisher(Joy, names.RC_JOY, names.TOPIC_QOS[names.RC_JOY])
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.create_subscription(ActuatorCommand, names.ACTUATORS, self._on_actuators,
                                 names.TOPIC_QOS[names.ACTUATORS])
        self.create_subscription(MagnetCommand, names.MAGNETS, self._on_magnets,
                                 names.TOPIC_QOS[names.MAGNETS])
        self._eso = polled(self, EsoState, names.ESO, names.TOPIC_QOS[names.ESO])
        self._eso_seen = 0
        if self.params.forward_mocap and self.params.forward_mocap_rate_hz > 0.0:
            self._poses = polled(self, PoseStamped, names.MOCAP_POSE,
                                 names.TOPIC_QOS[names.MOCAP_POSE])
            self._poses_seen = 0
            self.create_timer(1.0 / self.params.forward_mocap_rate_hz, self._forward_pose)
        elif self.params.forward_mocap:
            self.create_subscription(PoseStamped, names.MOCAP_POSE, self._on_pose,
                                     names.TOPIC_QOS[names.MOCAP_POSE])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._mode: int | None = None
        self._rotors_enabled = True
        self._rejected_inputs = 0
        self._last_magnet_seq: int | None = None
        self._pending_adopt = False
        # Incoming frames and link timers run in a reader thread that sleeps in select() on the
        # link's socket, so the executor only serves the subscriptions (lean command path).
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink_reader", daemon=True)
        self._reader.start()
        self.create_timer(1.0 / self.params.diagnostics_rate_hz, self._diagnostics)
        self.create_timer(1.0 / self.params.mode_poll_rate_hz, self._poll_mode)
        self.get_logger().info(
            f"mavlink_bridge: {p.connection} (baud {p.baud}) as {p.system_id}/{p.component_id} -> "
            f"board {p.target_system}/{p.target_component}, magnets by {self.params.maps.magnets.method}, "
            f"signing {'required' if p.require_signing else ('on' if key else 'off')}")

    def _on_set_parameters(self, changes: list) -> SetParametersResult:
        """Only the RC map and the RC/mocap switches change at run time; the link parameters
        (connection, ids, signing, timeouts, maps shared with the board) need a restart."""
        from ..core.util import params as P

        keys = set(P.to_flat(BridgeParams()))
        # array parameters arrive as array.array: give the validator lists
        mine = {c.name: (list(c.value) if isinstance(c.value, (array.array, tuple)) else c.value)
                for c in changes if c.name in keys}
        if not mine:
            return SetParametersResult(successful=True)
        fixed = sorted(k for k in mine if not k.startswith(_LIVE_PREFIXES))
        if fixed:
            return SetParametersResult(successful=False, reason=(
                f"{', '.join(fixed)}: applied at start-up only (the board must agree); "
                "restart mavlink_bridge with the new value"))
        try:
            new = node_util.read_dataclass(self, BridgeParams, overrides=mine)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        with self._lock:
            self.link.maps = new.maps
        return SetParametersResult(successful=True)

    # --- inputs ---------------------------------------------------------------------------------
    def _on_actuators(self, msg: ActuatorCommand) -> None:
        self._poll_mode()
        now = time.monotonic()
        rotor, vane = msg.rotor_speed, msg.vane_angle
        if not (math.isfinite(rotor[0]) and math.isfinite(rotor[1]) and math.isfinite(vane[0])
                and math.isfinite(vane[1]) and math.isfinite(vane[2]) and math.isfinite(vane[3])):
            # a NaN actuator command is dropped whole (the board keeps the last good target and
            # its watchdog stops the rotors if no good one follows)
            self._rejected_inputs += 1
            self.get_logger().error(f"ActuatorCommand {msg.sequence} has non-finite values "
                                    f"{list(rotor)} {list(vane)}: dropped",
                                    throttle_duration_sec=2.0)
            return
        usec = stamp_to_usec(msg.header.stamp.sec, msg.header.stamp.nanosec) or int(time.time() * 1e6)
        with self._lock:
            if not (msg.armed and self._rotors_enabled):
                self.link.send_zero_rotors(usec, now)
                return
            self.link.send_actuators(rotor, vane, usec, now)

    def _on_magnets(self, msg: MagnetCommand) -> None:
        duty = list(msg.duty)
        if not all(math.isfinite(d) for d in duty):
            self._rejected_inputs += 1
            self.get_logger().error(f"MagnetCommand {msg.sequence} has a non-finite duty {duty}: "
                                    "dropped (magnets unchanged)")
            return
        self._last_magnet_seq = msg.sequence
        with self._lock:
            self.link.set_magnets(duty, time.monotonic())

    def _forward_pose(self) -> None:
        msg = self._poses.latest()
        if msg is not None and self._poses.count != self._poses_seen:
            self._poses_seen = self._poses.count
            self._on_pose(msg)

    def _on_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        values = (p.x, p.y, p.z, q.w, q.x, q.y, q.z)
        if not all(math.isfinite(v) for v in values) or (q.w * q.w + q.x * q.x + q.y * q.y
                                                         + q.z * q.z) < 1e-6:
            self._rejected_inputs += 1
            return
        pos_ned, q_ned = frames.enu_flu_to_ned_frd((p.x, p.y, p.z), (q.w, q.x, q.y, q.z))
        usec = stamp_to_usec(msg.header.stamp.sec, msg.header.stamp.nanosec)
        with self._lock:
            self.link.send_mocap(usec, q_ned, pos_ned, time.monotonic())

    def _poll_mode(self) -> None:
        """Take the controller's newest mode (ESO stream) and act on a change."""
        msg = self._eso.latest()
        if msg is None or self._eso.count == self._eso_seen:
            return
        self._eso_seen = self._eso.count
        mode = int(msg.mode)
        if mode == self._mode:
            return
        with self._lock:
            self._mode_change(mode)

    def _mode_change(self, mode: int) -> None:
        was, self._mode = self._mode, mode
        now = time.monotonic()
        if mode in _FLYING:
            self._rotors_enabled = True
            if was is None and mode == EsoState.MODE_ARMED:
                self._adopt_armed(now)
            elif was not in _FLYING:
                self.get_logger().info("controller armed: arming the board")
                self.link.arm(True, now)
            return
        # DISARMED or EMERGENCY: rotors to zero at once, then disarm the board
        self._rotors_enabled = False
        self.link.send_zero_rotors(int(time.time() * 1e6), now)
        emergency = mode == EsoState.MODE_EMERGENCY
        if was is not None or self.link.armed:
            self.get_logger().warning(f"controller mode {mode}: zero rotors, "
                                      f"{'force-' if emergency else ''}disarming the board")
            self.link.arm(False, now, force=emergency)

    def _adopt_armed(self, now: float) -> None:
        """First ESO sample after a (re)start says ARMED: never start rotors by surprise."""
        if self.link.armed or self.params.rearm_on_restart:
            self.link.arm(True, now)
            return
        self.get_logger().warning(
            "controller is ARMED but the board is not (yet) reported armed: not arming it; "
            "disarm and re-arm through control/arm (or set rearm_on_restart)")
        self._pending_adopt = True

    # --- link -----------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        """Reader thread: wait for frames (or the next timer), poll the link, publish status."""
        next_status = 0.0
        status_period = 1.0 / self.params.status_rate_hz
        poll_period = 1.0 / self.params.poll_rate_hz
        while not self._stop.is_set():
            conn = self.link.conn
            port = getattr(conn, "port", None)
            try:
                fd = port.fileno() if port is not None else None
                if fd is not None and fd >= 0:
                    select.select([fd], [], [], poll_period)
                else:
                    self._stop.wait(poll_period)
            except (OSError, ValueError):
                self._stop.wait(poll_period)  # the transport is being reopened
            now = time.monotonic()
            try:
                with self._lock:
                    events = self.link.poll(now)
                    if self._pending_adopt and self.link.armed:
                        self._pending_adopt = False  # the board is armed after all
                self._handle_events(events)
                if now >= next_status:
                    next_status = now + status_period
                    self._publish_status()
            except Exception as exc:  # never let the reader die silently; the link stays usable
                if self._stop.is_set():
                    return
                self.get_logger().error(f"mavlink reader: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=5.0)

    def _handle_events(self, events) -> None:
        log = self.get_logger()
        for e in events:
            if e.kind == "rc":
                if self.params.publish_rc:
                    self._publish_joy(e.rc)
            elif e.kind == "statustext":
                sev = e.severity
                text = f"board: {e.text}"
                if sev <= 3:
                    log.error(text)
                elif sev == 4:
                    log.warning(text)
                elif sev <= 6:
                    log.info(text)
                else:
                    log.debug(text)
            elif e.severity <= 3:
                log.error(e.text)
            elif e.severity == 4:
                log.warning(e.text, throttle_duration_sec=5.0)
            else:
                log.info(e.text)

    def _publish_joy(self, sample) -> None:
        msg = Joy()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "rc"
        msg.axes = [float(a) for a in sample.axes]
        msg.buttons = [int(b) for b in sample.buttons]
        self.pub_joy.publish(msg)

    def _publish_status(self) -> None:
        with self._lock:
            s = self.link.status(time.monotonic())
        msg = BoardStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.link_up = s.link_up
        msg.armed = bool(s.armed)
        msg.battery_voltage = s.battery_voltage
        msg.battery_current = s.battery_current
        msg.battery_remaining = s.battery_remaining
        msg.rtt = s.rtt_s
        msg.heartbeat_age = s.heartbeat_age_s if math.isfinite(s.heartbeat_age_s) else math.nan
        msg.received = s.received
        msg.dropped = s.dropped
        msg.bad_frames = s.bad_frames
        msg.signature_rejected = s.signature_rejected
        msg.command_retries = s.command_retries
        msg.command_failures = s.command_failures
        msg.actuator_frames_sent = s.actuator_frames_sent
        msg.signing = s.signing
        msg.board_system_id = s.board_system_id
        duty = list(s.magnet_duty_reported)[:8]
        msg.magnet_duty_reported = duty + [math.nan] * (8 - len(duty))
        msg.magnet_fault_mask = sum(1 << i for i, st in enumerate(s.magnet_states[:8])
                                    if st == SLOT_FAULT)
        self.pub_status.publish(msg)

    def _diagnostics(self) -> None:
        with self._lock:
            s = self.link.status(time.monotonic())
        faults = [i + 1 for i, st in enumerate(s.magnet_states) if st == SLOT_FAULT]
        if not s.transport_open:
            level, text = ERROR, f"transport {self.params.link.connection} closed (reopening)"
        elif not s.link_up:
            level, text = ERROR, "no board heartbeat"
        elif faults:
            level, text = ERROR, f"magnet command not confirmed on slot(s) {faults}"
        elif s.signature_rejected or s.bad_frames:
            level, text = WARN, "link up; bad or unsigned frames seen"
        else:
            level, text = OK, "link up"
        values = {
            "connection": self.params.link.connection, "link_up": s.link_up, "armed": s.armed,
            "rtt_ms": f"{s.rtt_s * 1e3:.2f}", "heartbeat_age_s": f"{s.heartbeat_age_s:.2f}",
            "received": s.received, "dropped": s.dropped, "bad_frames": s.bad_frames,
            "signature_rejected": s.signature_rejected, "signing": s.signing,
            "command_retries": s.command_retries, "command_failures": s.command_failures,
            "actuator_frames_sent": s.actuator_frames_sent,
            "actuator_frames_skipped": s.actuator_frames_skipped, "reconnects": s.reconnects,
            "rejected_inputs": self._rejected_inputs, "controller_mode": self._mode,
            "battery_voltage": s.battery_voltage,
        }
        for i, st in enumerate(s.magnet_states):
            values[f"slot{i + 1}"] = f"{st} duty={s.magnet_duty_reported[i]:.2f}"
        node_util.publish_diagnostics(self, self.pub_diag, [
            node_util.diagnostic_status(self, level, text, values)])

    def close(self) -> None:
        """Shutdown: close the transport. Nothing is commanded: the board's watchdog stops the
        rotors when the actuator targets stop, and the magnets stay as they are."""
        self._stop.set()
        self._reader.join(2.0)
        with self._lock:
            self.link.close()


def main(args: list[str] | None = None) -> int:
    # robust: Ctrl-C only sets a flag; the spin ends between callbacks and close() stops the
    # reader thread before the context goes (at 200-500 commands/s a KeyboardInterrupt raised at a
    # random bytecode, or a shutdown from the signal handler, otherwise breaks the exit now and then)
    return node_util.run(MavlinkBridge, args=args, robust=True)


if __name__ == "__main__":
    raise SystemExit(main())
