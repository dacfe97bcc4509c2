"""mocap_ingest: motion-capture poses in, vehicle attitude state (NED/FRD) out.

``source: natnet`` reads OptiTrack Motive directly (core/mocap/natnet_client.py: unicast with
keep-alive, or multicast) on a dedicated receive thread that decodes, runs the pipeline and
publishes straight away (no executor hop on the per-packet path); it also republishes the pose
on ``mocap/pose`` (ENU/FLU) for the MAVLink bridge. ``source: topic`` reads a PoseStamped from any
ROS mocap driver (sensor-data QoS: matches best-effort and reliable publishers). Either way
core/mocap/mocap_ingest.py does conversion, Euler angles, filtered body rates and the health checks;
``state`` goes out per sample, and a stale state when the stream stops. /diagnostics reports
rate, drops and latency percentiles. A bad packet is counted, never fatal.
"""
from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import AttitudeState
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node

from .. import names
from ..core.mocap.mocap_ingest import (
    ClockMapper,
    MocapIngestParams,
    MocapPipeline,
    PoseSample,
    VehicleState,
    motive_to_ned,
)
from ..core.mocap.natnet_client import NatNetClient, NatNetClientConfig, ReceivedFrame
from ..core.util import frames as F
from ..core.util import params as P
from ..core.util.stamps import stamp_to_s
from ..core.util.stats import LatencyStats
from ..node_util import (
    OK,
    STALE,
    WARN,
    declare_dataclass,
    diagnostic_status,
    publish_diagnostics,
    read_dataclass,
    run,
)

MAX_MOTIVE_LATENCY_S = 1.0     # exposure -> transmit beyond this: the stamps are not trusted

#: Parameters that need a restart (sockets / subscriptions are built from them).
_RESTART_KEYS = ("source", "up_axis", "natnet.", "topic.", "latency_window")


def _stamp(msg_stamp, t: float) -> None:
    sec = math.floor(t)
    msg_stamp.sec = int(sec)
    msg_stamp.nanosec = min(999_999_999, int((t - sec) * 1e9))


class MocapIngest(Node):
    def __init__(self) -> None:
        super().__init__("mocap_ingest")
        self.p: MocapIngestParams = declare_dataclass(self, MocapIngestParams)
        self.add_on_set_parameters_callback(self._on_params)
        p = self.p
        self.pipeline = MocapPipeline(p.health, p.filter)
        self.latency = LatencyStats(p.latency_window)      # packet received -> state published
        self.age = LatencyStats(p.latency_window)          # capture -> state published
        self._lock = threading.Lock()                      # pipeline + publishers (topic mode)
        self._stop = threading.Event()
        self._state_msg = AttitudeState()
        self._state_msg.header.frame_id = "ned"
        self._pose_msg = PoseStamped()
        self._pose_msg.header.frame_id = "world"
        self._last_stale_pub = 0.0
        self._diag_prev = (time.monotonic(), 0, 0)
        self.state_pub = self.create_publisher(AttitudeState, names.STATE, names.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.pose_pub = None
        self.client: NatNetClient | None = None
        self.clock_map: ClockMapper | None = None
        self._echo_seen = 0
        self.unstamped = 0
        self.superseded = 0          # states not published: a newer frame was already queued
        self._pending: tuple[VehicleState, float] | None = None
        if p.source == "natnet":
            self.source_code = AttitudeState.SOURCE_NATNET
            n = p.natnet
            try:
                self.client = NatNetClient(NatNetClientConfig(
                    server_address=n.server_address, command_port=n.command_port,
                    multicast=n.transport == "multicast", multicast_address=n.multicast_address,
                    data_port=n.data_port, local_interface=n.local_interface,
                    rigid_body_name=n.rigid_body_name, rigid_body_id=n.rigid_body_id,
                    keepalive_period_s=n.keepalive_period_s, connect_retry_s=n.connect_retry_s,
                    echo_period_s=n.echo_period_s, socket_buffer_bytes=n.socket_buffer_bytes))
            except OSError as exc:
                raise P.ParameterError(
                    f"natnet: cannot reach server_address {n.server_address!r} or bind "
                    f"local_interface {n.local_interface!r}: {exc} (check the addresses; "
                    "local_interface must be an address of this machine)") from exc
            self.pose_pub = self.create_publisher(PoseStamped, names.MOCAP_POSE,
                                                  names.QOS_SENSOR)
            self._thread = threading.Thread(target=self._natnet_loop, name="natnet_rx",
                                            daemon=True)
            where = (f"{n.transport} from {n.server_address}:{n.command_port}, rigid body "
                     f"{n.rigid_body_name!r}" + (f" (id {n.rigid_body_id})"
                                                 if n.rigid_body_id >= 0 else ""))
        else:
            self.source_code = AttitudeState.SOURCE_POSE_TOPIC
            topic = p.topic.input_topic or names.MOCAP_POSE
            self.create_subscription(PoseStamped, topic, self._on_pose, names.QOS_SENSOR)
            self._thread = threading.Thread(target=self._watchdog_loop, name="mocap_watchdog",
                                            daemon=True)
            self._wake = threading.Event()
            where = f"PoseStamped on {self.resolve_topic_name(topic)}"
        self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self._thread.start()
        self.get_logger().info(
            f"mocap_ingest: {p.source} ({where}), Motive {p.up_axis}, stale after "
            f"{p.health.stale_frames} frames, rate cut-off {p.filter.rate_cutoff_hz} Hz")

    # --- parameters ------------------------------------------------------------------------
    def _on_params(self, changes: list) -> SetParametersResult:
        keys = set(P.to_flat(MocapIngestParams()))
        mine = {c.name: c.value for c in changes if c.name in keys}
        if not mine:
            return SetParametersResult(successful=True)
        for k in mine:
            if any(k == r or (r.endswith(".") and k.startswith(r)) for r in _RESTART_KEYS):
                return SetParametersResult(
                    successful=False, reason=f"{k} cannot change at run time: restart the node")
        try:
            value = read_dataclass(self, MocapIngestParams, "", overrides=mine)
        except P.ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self.p = value
            self.pipeline.configure(value.health, value.filter)
        return SetParametersResult(successful=True)

    # --- publishing ------------------------------------------------------------------------
    def _publish_state(self, st: VehicleState, recv_local: float | None) -> None:
        m = self._state_msg
        _stamp(m.header.stamp, st.capture_local_s)
        q = st.q_ned_frd
        o = m.orientation
        o.w, o.x, o.y, o.z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        m.roll, m.pitch, m.yaw = st.roll, st.pitch, st.yaw
        w = st.body_rate_frd
        av = m.angular_velocity
        av.x, av.y, av.z = float(w[0]), float(w[1]), float(w[2])
        pos = st.position_ned
        mp = m.position
        mp.x, mp.y, mp.z = float(pos[0]), float(pos[1]), float(pos[2])
        v = st.velocity_ned
        mv = m.velocity
        mv.x, mv.y, mv.z = float(v[0]), float(v[1]), float(v[2])
        m.tracking_valid = st.tracking_valid
        m.stale = st.stale
        m.frame_number = max(0, int(st.frame_number))
        m.source = self.source_code
        now = time.time()
        age = now - st.capture_local_s
        m.age = age if math.isfinite(age) else 0.0
        self.state_pub.publish(m)
        if recv_local is not None:
            self.latency.add(time.time() - recv_local)
            self.age.add(age)
        if st.fresh and self.pose_pub is not None:
            pm = self._pose_msg
            pm.header.stamp = m.header.stamp
            p_enu, q_flu = F.ned_frd_to_enu_flu(pos, q)
            pp = pm.pose.position
            pp.x, pp.y, pp.z = float(p_enu[0]), float(p_enu[1]), float(p_enu[2])
            po = pm.pose.orientation
            po.w, po.x, po.y, po.z = (float(q_flu[0]), float(q_flu[1]), float(q_flu[2]),
                                      float(q_flu[3]))
            self.pose_pub.publish(pm)

    def _check_stale(self, now: float) -> None:
        st = self.pipeline.check_stale(now)
        if st is not None:
            self._last_stale_pub = now
            self._publish_state(st, None)
        elif self.pipeline.stale and self.pipeline.last_state is not None and \
                now - self._last_stale_pub >= self.p.health.stale_republish_s:
            self._last_stale_pub = now
            self._publish_state(self.pipeline.last_state, None)

    def _next_wakeup(self, now: float) -> float:
        if not self.pipeline.stale:
            d = self.pipeline.stale_deadline()
            return max(0.0, d - now) if d is not None else 0.05
        if self.pipeline.last_state is None:
            return 0.05
        return max(0.0, self._last_stale_pub + self.p.health.stale_republish_s - now)

    # --- NatNet ----------------------------------------------------------------------------
    def _natnet_loop(self) -> None:
        prio = self.p.natnet.rt_priority
        if prio > 0:
            try:
                os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO,
                                      os.sched_param(prio))
                self.get_logger().info(f"NatNet receive thread at SCHED_FIFO priority {prio}")
            except (OSError, AttributeError) as exc:
                self.get_logger().warning(
                    f"natnet.rt_priority = {prio}: cannot set SCHED_FIFO ({exc}); running with "
                    "normal scheduling (grant CAP_SYS_NICE or set rtprio in limits.conf)")
        while not self._stop.is_set():
            try:
                self._natnet_step()
            except Exception as exc:  # never let the receive thread die: report and go on
                if self._stop.is_set() or not self.context.ok():
                    return    # shutting down (Ctrl-C shuts the context down before close())
                self.get_logger().error(f"NatNet receive step failed: {exc!r}",
                                        throttle_duration_sec=5.0)
                self._stop.wait(0.01)

    def _natnet_step(self) -> None:
        client = self.client
        assert client is not None
        now = time.time()
        due = client.service(now)
        timeout = min(due, 0.05, self._next_wakeup(now))
        client.poll(timeout, self._on_frame)
        if client.last_error:
            self.get_logger().error(client.last_error, throttle_duration_sec=5.0)
            client.last_error = ""
        if self.clock_map is None and client.server_info is not None:
            self.clock_map = ClockMapper(client.clock_frequency_hz() or 1)
            self.get_logger().info(
                f"connected to {client.server_info.app_name} {client.server_info.app_version}, "
                f"NatNet {client.version}, clock {client.clock_frequency_hz()} Hz")
        if self.clock_map is not None and client.echoes and \
                client.stats.echoes_received != self._echo_seen:
            self._echo_seen = client.stats.echoes_received
            e = client.echoes[-1]
            self.clock_map.observe_echo(e.send_time_s, e.recv_time_s, e.server_ticks)
        self._check_stale(time.time())

    def _on_frame(self, rf: ReceivedFrame, newest: bool = True) -> None:
        """One frame through the pipeline; published if it is the newest of what was queued
        (a node that fell behind catches up instead of publishing a backlog: latest wins)."""
        f = rf.frame
        b = rf.body
        cm = self.clock_map
        capture_local = None
        # Motive's clock stamps are used only when plausible (exposure-to-transmit under
        # 1 s): one corrupt datagram must not poison the clock mapping for its window.
        if cm is not None and f.mid_exposure_ticks > 0 and \
                0 <= (f.transmit_ticks - f.mid_exposure_ticks) * cm.inv_f < MAX_MOTIVE_LATENCY_S:
            cm.observe_frame(f.transmit_ticks, rf.recv_time_s)
            capture_local = cm.to_local(f.mid_exposure_ticks)
            capture_stamp = f.mid_exposure_ticks * cm.inv_f
        elif f.mid_exposure_ticks > 0 or cm is None:
            self.pipeline.reject_implausible()      # NatNet 3+ always sends the ticks
            return
        else:
            capture_stamp = f.timestamp_s
        if b.tracking_valid:
            pos, q = motive_to_ned(b.position, b.orientation, self.p.up_axis)
        else:
            pos, q = np.zeros(3), F.IDENTITY
        sample = PoseSample(pos, q, b.tracking_valid, capture_stamp, capture_local,
                            rf.recv_time_s, f.frame_number, b.mean_error_m)
        st = self.pipeline.process(sample)
        if st is not None:
            if self._pending is not None:
                self.superseded += 1
            self._pending = (st, rf.recv_time_s)
        if newest and self._pending is not None:
            st, recv = self._pending
            self._pending = None
            self._publish_state(st, recv)

    # --- PoseStamped -----------------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        recv = time.time()
        t = stamp_to_s(msg.header.stamp)
        if t <= 0.0:
            self.unstamped += 1
            t = recv
        p = msg.pose.position
        o = msg.pose.orientation
        try:
            pos, q = F.enu_flu_to_ned_frd((p.x, p.y, p.z), (o.w, o.x, o.y, o.z))
            valid = True
        except ValueError:      # zero / non-finite quaternion
            pos, q, valid = np.zeros(3), F.IDENTITY, False
        sample = PoseSample(pos, q, valid, t, t, recv, None)
        with self._lock:
            st = self.pipeline.process(sample)
            if st is not None:
                self._publish_state(st, recv)
        self._wake.set()

    def _watchdog_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                wait = self._next_wakeup(time.time())
            self._wake.wait(min(wait, 0.05))
            self._wake.clear()
            with self._lock:
                if self._stop.is_set() or not self.context.ok():
                    return           # Ctrl-C shut the context down before close() stopped us
                try:
                    self._check_stale(time.time())
                except RCLError:
                    if self.context.ok():
                        raise
                    return

    # --- diagnostics -----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        c = self.pipeline.counters
        now = time.monotonic()
        t0, acc0, samp0 = self._diag_prev
        dt = max(1e-6, now - t0)
        self._diag_prev = (now, c.accepted, c.samples)
        lat = self.latency.percentiles((50.0, 90.0, 99.0))
        age = self.age.percentiles((50.0, 99.0))
        values: dict[str, object] = {
            "source": self.p.source,
            "rate_hz": f"{(c.accepted - acc0) / dt:.1f}",
            "sample_rate_hz": f"{(c.samples - samp0) / dt:.1f}",
            "frame_period_s": f"{self.pipeline.period_s:.6f}",
            "stale": self.pipeline.stale,
            "samples": c.samples, "accepted": c.accepted,
            "invalid_tracking": c.invalid_tracking, "non_finite": c.non_finite,
            "gaps": c.gaps, "missed_frames": c.missed_frames, "repeats": c.repeats,
            "out_of_order": c.out_of_order, "frame_number_resets": c.frame_number_resets,
            "stream_restarts": c.stream_restarts,
            "jumps": c.jumps, "jump_reacquisitions": c.jump_reacquisitions,
            "implausible_stamps": c.implausible_stamps,
            "stale_events": c.stale_events,
            "latency_p50_ms": f"{lat[0] * 1e3:.3f}", "latency_p90_ms": f"{lat[1] * 1e3:.3f}",
            "latency_p99_ms": f"{lat[2] * 1e3:.3f}", "latency_max_ms": f"{self.latency.max() * 1e3:.3f}",
            "latency_samples": len(self.latency),
            "age_p50_ms": f"{age[0] * 1e3:.3f}", "age_p99_ms": f"{age[1] * 1e3:.3f}",
        }
        level = OK
        message = "tracking"
        dropped = (c.repeats + c.out_of_order + c.jumps + c.implausible_stamps + c.non_finite)
        if self.client is not None:
            cs = self.client.stats
            dropped += cs.decode_errors + cs.kernel_drops
            values.update({
                "connected": self.client.connected,
                "server": (f"{self.client.server_info.app_name} {self.client.server_info.app_version}"
                           if self.client.server_info else ""),
                "natnet_version": str(self.client.version) if self.client.version else "",
                "rigid_body_id": self.client.body_id if self.client.body_id is not None else -1,
                "packets": cs.packets, "frames": cs.frames, "decode_errors": cs.decode_errors,
                "foreign_packets": cs.foreign_packets,
                "frames_before_server_info": cs.frames_before_server_info,
                "frames_without_body": cs.frames_without_body,
                "model_requests": cs.model_requests, "models_changed": cs.models_changed_events,
                "echoes": cs.echoes_received, "socket_errors": cs.socket_errors,
                "socket_drops": cs.kernel_drops, "unsolicited": cs.unsolicited,
                "backlog_batches": cs.backlog_batches, "superseded": self.superseded,
                "clock_offset_s": (f"{self.clock_map.offset_s():.6f}" if self.clock_map and
                                   self.clock_map.offset_s() is not None else ""),
            })
            for k, v in sorted(cs.errors_by_type.items()):
                values[f"decode_errors.{k}"] = v
            if not self.client.connected:
                level, message = WARN, "waiting for Motive server info"
            elif self.client.body_id is None:
                level, message = WARN, (
                    f"rigid body {self.p.natnet.rigid_body_name!r} not in Motive's models")
        else:
            values["unstamped"] = self.unstamped
        values["dropped_total"] = dropped
        if level == OK and self.pipeline.stale:
            level, message = STALE, "no fresh valid pose"
        status = diagnostic_status(self, level, message, values)
        publish_diagnostics(self, self.diag_pub, [status])

    def close(self) -> None:
        self._stop.set()
        if self.p.source == "topic":
            self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self.client is not None:
            self.client.close()


def main(args: list[str] | None = None) -> int:
    return run(MocapIngest, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
