"""The sim node's outputs: simulated state to ROS messages, and publishing what is due.

:class:`SimOutputs` is a mixin of :class:`ductopus_ros.nodes.sim.SimNode` (it uses the node's
simulator, publishers and counters): mocap frames as ENU ``PoseStamped`` and NatNet frames, the
truth (``sim/true_state``, ``state``), the board status, the slot contents (``sim/loads``), the
clock and the diagnostics. :func:`to_time` fills a ``builtin_interfaces/Time``.
"""
from __future__ import annotations

import math
import time
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from ductopus_interfaces.msg import BoardStatus, SlotArray, SlotState
from geometry_msgs.msg import PoseStamped

from ..core.payload import attachment as A
from ..core.sim.mocap_emulator import MocapFrame
from ..core.sim.payloads import MAGNETISED_DUTY
from ..core.util import frames as F
from ..node_util import OK, WARN, diagnostic_status, publish_diagnostics


def to_time(msg: TimeMsg, t: float) -> TimeMsg:
    """Fill ``msg`` with ``t`` seconds."""
    sec = math.floor(t)
    msg.sec = int(sec)
    msg.nanosec = min(999_999_999, int(round((t - sec) * 1e9)))
    return msg


class SimOutputs:
    """Messages and publishing of the sim node (a mixin: see the module docstring)."""

    def _stamp(self, t_sim: float) -> float:
        return self._origin_s + t_sim

    def _republish_instant(self) -> None:
        """Lockstep start-up: publish the current instant's clock and state again."""
        if self.clock_pub is not None:
            self.clock_pub.publish(self._clock_msg)
        if self.p.publish_state:
            self.state_pub.publish(self._truth_msg)

    def _after_advance(self) -> None:
        sim = self.sim
        now = sim.time()
        if self.clock_pub is not None:
            c = self._clock_msg
            to_time(c.clock, now)
            self.clock_pub.publish(c)
        for frame in sim.pop_mocap():
            self._publish_frame(frame)
        if now + 1e-9 >= self._next_truth:
            self._next_truth = max(self._next_truth + self._truth_period, now - self._truth_period)
            self._publish_truth()
        if self.status_pub is not None and now + 1e-9 >= self._next_status:
            self._next_status = now + 1.0 / self.p.board.status_rate_hz
            self._publish_status()
        if self.board is not None and self.board.telemetry_due():
            _, _, q, w = sim.kinematics()
            roll, pitch, yaw = F.euler_zyx_from_quat(q)
            self.board.send_telemetry(now, roll=roll, pitch=pitch, yaw=yaw, rates_frd=w,
                                      battery_voltage=sim.battery_voltage_v,
                                      battery_current=sim.battery_current_a,
                                      magnet_duty=sim.payloads.magnets.commanded,
                                      armed=sim.armed, battery_remaining=sim.battery_remaining)
        self._handle_events()

    def _handle_events(self) -> None:
        """Log loads that fell and publish the new slot contents."""
        events = self.sim.pop_events()
        for ev in events:
            self.get_logger().warning(
                f"load {ev.load.mass_kg * 1e3:.0f} g on slot {'+'.join(map(str, ev.load.slots))} "
                f"fell at t = {ev.time_s:.3f} s: {ev.reason}")
        if events:
            ev = events[-1]
            self._publish_loads(f"{ev.load.mass_kg * 1e3:.0f} g load fell from slot "
                                f"{'+'.join(map(str, ev.load.slots))}: {ev.reason}")

    def _subscribed(self, pub: Any) -> bool:
        """Whether ``pub`` has subscribers, asked of rcl at most every 0.2 s wall (the query costs
        more than the rest of a truth sample): a new subscriber may miss up to 0.2 s."""
        now = time.monotonic()
        cached = self._sub_counts.get(pub)
        if cached is None or now >= cached[1]:
            cached = (pub.get_subscription_count() > 0, now + 0.2)
            self._sub_counts[pub] = cached
        return cached[0]

    def _publish_frame(self, frame: MocapFrame) -> None:
        stamp = self._stamp(frame.capture_time_s)
        # (conversion and publishing cost CPU in lockstep: skipped while nobody subscribes)
        if frame.tracking_valid and self._subscribed(self.pose_pub):
            p_enu, q_enu = F.ned_frd_to_enu_flu_f(frame.position_ned, frame.q_ned_frd)
            msg = PoseStamped()
            msg.header.frame_id = "world"
            to_time(msg.header.stamp, stamp)
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p_enu
            o = msg.pose.orientation
            o.w, o.x, o.y, o.z = q_enu
            self.pose_pub.publish(msg)
            self.poses_published += 1
            if not self.p.publish_state:
                self._state_stamp_awaited = max(self._state_stamp_awaited or 0.0, stamp)
        if self.natnet is not None:
            pos, q = F.ned_to_motive_f(frame.position_ned, frame.q_ned_frd, self.p.natnet.up_axis)
            # Motive's pipeline delay, expressed on the server's (wall) clock
            delay_wall = (frame.arrival_time_s - frame.capture_time_s) / max(
                self.p.real_time_factor, 1e-6)
            mid = self.natnet.ticks_at(time.monotonic() - delay_wall)
            self.natnet.send_frame(frame.frame_number, frame.capture_time_s, pos,
                                   (q[1], q[2], q[3], q[0]),
                                   frame.tracking_valid, mean_error_m=frame.mean_error_m,
                                   mid_exposure_ticks=mid)
            self.natnet_frames += 1

    def _publish_truth(self) -> None:
        sim = self.sim
        p, v, q, w = sim.kinematics()
        roll, pitch, yaw = F.euler_zyx_from_quat(q)
        self._truth_count += 1
        msg = self._truth_msg           # one message object, refilled (cheaper than a new one)
        stamp = self._stamp(sim.time())
        to_time(msg.header.stamp, stamp)
        o = msg.orientation
        o.w, o.x, o.y, o.z = q
        msg.roll, msg.pitch, msg.yaw = roll, pitch, yaw
        a = msg.angular_velocity
        a.x, a.y, a.z = w
        msg.position.x, msg.position.y, msg.position.z = p
        msg.velocity.x, msg.velocity.y, msg.velocity.z = v
        msg.frame_number = self._truth_count
        if self._subscribed(self.truth_pub):
            self.truth_pub.publish(msg)
        if self.p.publish_state:
            self.state_pub.publish(msg)
            self._state_stamp_awaited = max(self._state_stamp_awaited or 0.0, stamp)

    def _publish_status(self) -> None:
        sim = self.sim
        msg = BoardStatus()
        to_time(msg.header.stamp, self._stamp(sim.time()))
        msg.link_up = True
        msg.armed = bool(sim.armed)
        msg.battery_voltage = float(sim.battery_voltage_v)
        msg.battery_current = float(sim.battery_current_a)
        msg.battery_remaining = float(sim.battery_remaining)
        msg.rtt = math.nan
        msg.heartbeat_age = 0.0
        msg.received = self.commands_received + self.magnet_commands
        msg.bad_frames = self.commands_rejected
        msg.signing = False
        msg.board_system_id = self.p.board.system_id
        msg.magnet_duty_reported = [float(d) for d in sim.payloads.magnets.commanded[:8]]
        self.status_pub.publish(msg)

    def _publish_loads(self, event: str) -> None:
        sim = self.sim
        v = self.vehicle
        mags = sim.payloads.magnets
        msg = SlotArray()
        to_time(msg.header.stamp, self._stamp(sim.time()))
        torque = [0.0, 0.0, 0.0]
        for k in range(1, v.slots.count + 1):
            s = SlotState()
            s.slot = k
            duty = mags.effective[k - 1]
            s.duty = float(duty)
            s.magnet = SlotState.MAGNET_HOLD if duty >= MAGNETISED_DUTY else SlotState.MAGNET_OFF
            load = sim.payloads.load_on(k)
            s.declared_mass = float(load.mass_kg) if load else math.nan
            s.estimated_mass = math.nan
            s.load = SlotState.LOAD_ATTACHED if load else SlotState.LOAD_NONE
            s.paired_slot = next((o for o in load.slots if o != k), 0) if load else 0
            n = len(load.slots) if load else 1
            s.capacity = float(A.hold_capacity_kg(n, v.magnet, v.slots, duty=duty,
                                                  gravity_m_s2=v.body.gravity_m_s2)) if duty > 0 else 0.0
            s.azimuth = A.slot_azimuth_rad(k, v.slots)
            msg.slots.append(s)
        for load in sim.loads:
            t = A.load_torque_frd(load.mass_kg, load.slots, v.slots, v.body.gravity_m_s2)
            torque = [a + float(b) for a, b in zip(torque, t, strict=True)]
        msg.total_load = float(sim.payloads.total_load_kg)
        msg.load_torque.x, msg.load_torque.y, msg.load_torque.z = torque
        msg.vane_authority_used = max(abs(torque[0]), abs(torque[1])) / v.vane.max_torque_n_m
        msg.suggested_slot = 0
        msg.estimated_disturbance_mass = math.nan
        msg.last_event = event
        self._last_event = event
        self.loads_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            self._publish_diagnostics_locked()

    def _publish_diagnostics_locked(self) -> None:
        sim = self.sim
        wall, t_sim = time.monotonic(), sim.time()
        w0, s0 = self._diag_prev
        self._diag_prev = (wall, t_sim)
        rtf = (t_sim - s0) / (wall - w0) if wall > w0 else math.nan
        st = sim.true_state()
        m = sim.mocap
        values = {
            "sim_time_s": f"{t_sim:.3f}", "real_time_factor": f"{rtf:.2f}",
            "mode": "lockstep" if self.p.lockstep else "real-time",
            "altitude_m": f"{st.altitude_m:.3f}", "grounded": st.grounded, "armed": sim.armed,
            "loads": len(sim.loads), "total_load_kg": f"{sim.payloads.total_load_kg:.3f}",
            "commands_received": self.commands_received, "commands_rejected": self.commands_rejected,
            "watchdog_trips": sim.watchdog_trips, "lockstep_steps": self.lockstep_steps,
            "lockstep_timeouts": self.lockstep_timeouts,
            "lockstep_superseded": self.lockstep_superseded,
            "pacing_resets": self.pacing_resets,
            "thread_wake_late_p99_ms": f"{self.wake_late.percentiles((99.0,))[0] * 1e3:.2f}",
            "thread_wake_late_max_ms": f"{self.wake_late_max_s * 1e3:.2f}",
            "thread_wake_late_over_10ms": self.wake_late_over_10ms,
            "thread_work_max_ms": f"{self.work_max_s * 1e3:.2f}",
            "thread_work_over_10ms": self.work_over_10ms,
            "thread_sections_max_ms": " ".join(f"{k}={v * 1e3:.1f}" for k, v in self._sect_max.items()),
            "mocap_frames": m.frames_captured,
            "mocap_dropped": m.frames_dropped, "mocap_untracked": m.frames_untracked,
            "poses_published": self.poses_published, "natnet_frames": self.natnet_frames,
            "battery_v": f"{sim.battery_voltage_v:.2f}", "last_event": self._last_event,
        }
        level, text = OK, "running"
        if sim.watchdog_trips:
            level, text = WARN, f"actuator watchdog tripped {sim.watchdog_trips} times"
        publish_diagnostics(self, self.diag_pub, [diagnostic_status(self, level, text, values)])

