"""Process tests of mocap_ingest: the installed node fed by an emulated Motive over loopback
(unicast and multicast) and by a PoseStamped stream, checked over DDS against the true attitude.

The Motive emulator (core/natnet_server.MotiveServer) streams from a child process: the test
process runs a DDS peer whose executor threads hold the GIL often enough to make a sender in the
same process stutter by tens of milliseconds, and a steady frame clock matters for the stale
checks. The child streams a known attitude profile (the true attitude of any frame number is
computable here) and obeys commands sent over a pipe.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import AttitudeState
from geometry_msgs.msg import PoseStamped

from ductopus_ros import names
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util.stamps import stamp_to_s
from harness import NodeProcess, wait_until

RATE_HZ = 120.0
ANGLE_TOL_RAD = 1e-5        # float32 on the wire: ~1e-7 rad; Euler extraction adds nothing
POS_TOL_M = 1e-5
RATE_TOL_RAD_S = 0.06       # 30 Hz low-pass lag (5.3 ms) x profile angular acceleration (<3 rad/s^2)
S45 = math.sqrt(0.5)

def wobble(fn: int, rate_hz: float) -> tuple[float, float, float, np.ndarray]:
    """True NED attitude (roll, pitch, yaw) and position of frame ``fn``: a rolling/pitching
    wobble with a steady yaw rate of 0.8 rad/s."""
    t = fn / rate_hz
    roll = 0.3 * math.sin(2 * math.pi * 0.5 * t)
    pitch = 0.2 * math.sin(2 * math.pi * 0.3 * t + 1.0)
    yaw = math.atan2(math.sin(0.8 * t), math.cos(0.8 * t))
    pos = np.array([math.sin(0.5 * t), math.cos(0.5 * t), -1.0 - 0.1 * math.sin(t)])
    return roll, pitch, yaw, pos


def wobble_body_rate(fn: int, rate_hz: float) -> np.ndarray:
    """Analytic FRD body rate of :func:`wobble` (omega = Q^-1 eta_dot)."""
    from ductopus_ros.core.util import frames as F
    t = fn / rate_hz
    roll, pitch, _, _ = wobble(fn, rate_hz)
    eta_dot = np.array([0.3 * 2 * math.pi * 0.5 * math.cos(2 * math.pi * 0.5 * t),
                        0.2 * 2 * math.pi * 0.3 * math.cos(2 * math.pi * 0.3 * t + 1.0), 0.8])
    return np.linalg.solve(F.euler_rates_matrix(roll, pitch), eta_dot)


def _child(conn: Any, kwargs: dict, rate_hz: float, up_axis: str,
           static_quat_xyzw: Sequence[float] | None) -> None:
    from ductopus_ros.core.mocap.mocap_ingest import ned_to_motive
    from ductopus_ros.core.sim.motive_server import MotiveServer
    from ductopus_ros.core.util import frames as F

    srv = MotiveServer(**kwargs)
    conn.send(("ports", srv.command_port, srv.data_port))
    period = 1.0 / rate_hz
    fn = 0
    valid = True
    streaming = True
    last_valid_fn = 0
    # a steady capture clock, as a camera system has: frame fn is exposed at t0 + fn * period
    # (a sender that stutters sends late, it does not move the exposure times)
    t0 = time.monotonic()
    try:
        while True:
            while conn.poll():
                cmd, *args = conn.recv()
                if cmd == "quit":
                    return
                if cmd == "valid":
                    valid = bool(args[0])
                    conn.send(("valid", fn, last_valid_fn))
                elif cmd == "stream":
                    streaming = bool(args[0])
                    t0 = time.monotonic() - fn * period          # resume without a burst
                    conn.send(("stream", fn, time.monotonic()))
                elif cmd == "models":
                    srv.set_rigid_bodies(args[0])
                    conn.send(("models", fn))
                elif cmd == "raw":
                    packets, pps = args
                    t0 = time.monotonic()
                    for i, p in enumerate(packets):
                        while time.monotonic() < t0 + i / pps:
                            srv.poll(0.0)
                        srv.send_raw(p)
                    t0 = time.monotonic() - fn * period          # the stream paused meanwhile
                    conn.send(("raw", len(packets)))
                elif cmd == "status":
                    conn.send(("status", fn, dict(srv.clients), srv.stats.frames_sent))
            now = time.monotonic()
            if streaming and now >= t0 + (fn + 1) * period:
                fn += 1
                if static_quat_xyzw is not None:
                    pos_m, q_m = (0.5, 1.0, -0.25), tuple(static_quat_xyzw)
                else:
                    roll, pitch, yaw, pos = wobble(fn, rate_hz)
                    pos_m, q_m = ned_to_motive(pos, F.quat_from_euler_zyx(roll, pitch, yaw),
                                               up_axis)
                srv.send_frame(fn, fn * period, pos_m, q_m, valid,
                               mid_exposure_ticks=srv.ticks_at(t0 + fn * period))
                if valid:
                    last_valid_fn = fn
            wait = t0 + (fn + 1) * period - time.monotonic()
            srv.poll(max(0.0, min(wait, 0.01)) if streaming else 0.005)
    finally:
        srv.close()


@dataclass
class Streamer:
    """Parent-side handle of the streaming child process."""

    proc: Any
    conn: Any
    command_port: int
    data_port: int

    @classmethod
    def start(cls, rate_hz: float = 120.0, up_axis: str = "y_up",
              static_quat_xyzw: Sequence[float] | None = None, **server_kwargs: Any) -> "Streamer":
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child, server_kwargs, rate_hz, up_axis,
                                                static_quat_xyzw), daemon=True)
        proc.start()
        if not parent.poll(90.0):           # spawn + imports: slow on a loaded CI box
            proc.kill()
            raise TimeoutError("the Motive emulator process did not start")
        _, cport, dport = parent.recv()
        return cls(proc, parent, cport, dport)

    def ask(self, *cmd: Any, timeout: float = 30.0) -> tuple:
        self.conn.send(cmd)
        if not self.conn.poll(timeout):
            raise TimeoutError(f"the Motive emulator did not answer {cmd[0]!r}")
        return self.conn.recv()

    def close(self) -> None:
        try:
            self.conn.send(("quit",))
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(2.0)


# --- helpers ---------------------------------------------------------------------------------

def start_node(procs: list, peer, **params: Any) -> NodeProcess:
    params.setdefault("diagnostics_period_s", 0.25)
    node = NodeProcess("mocap_ingest", params=params).start()
    procs.append(node)
    node.wait_discoverable(peer, 45.0)       # generous: CI boxes run many suites at once
    # the first /diagnostics proves the executor spins: a SIGINT before that lands in
    # node_util.run's executor construction (reported to the integrator), not in the node
    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    diag.wait_for(lambda m: any("mocap_ingest" in s.name for s in m.status), 45.0,
                  "the first diagnostics of mocap_ingest")
    return node


def diag_values(col) -> dict[str, str]:
    msg = col.last()
    return {kv.key: kv.value for kv in msg.status[0].values} if msg else {}


def wait_diag(col, pred, timeout: float = 15.0, what: str = "diagnostics") -> dict[str, str]:
    return wait_until(lambda: (lambda d: d if d and pred(d) else None)(diag_values(col)),
                      timeout, 0.02, what)


def euler_err(m, fn: int) -> float:
    roll, pitch, yaw, _ = wobble(fn, RATE_HZ)
    return max(abs(m.roll - roll), abs(m.pitch - pitch), abs(F.wrap_angle(m.yaw - yaw)))


def euler_err_q(q_ned_frd, fn: int) -> float:
    roll, pitch, yaw = F.euler_zyx_from_quat(q_ned_frd)
    r0, p0, y0, _ = wobble(fn, RATE_HZ)
    return max(abs(roll - r0), abs(pitch - p0), abs(F.wrap_angle(yaw - y0)))


def check_tracks_true_attitude(msgs: list, n_check: int = 60) -> None:
    fresh = [m for m in msgs if m.tracking_valid and not m.stale]
    assert len(fresh) >= n_check, f"only {len(fresh)} fresh states"
    for m in fresh[-n_check:]:
        assert euler_err(m, m.frame_number) < ANGLE_TOL_RAD, (m.frame_number, m.roll, m.pitch, m.yaw)
        q = F.quat_from_euler_zyx(m.roll, m.pitch, m.yaw)
        o = m.orientation
        assert abs(abs(q @ np.array([o.w, o.x, o.y, o.z])) - 1.0) < 1e-9
        pos = wobble(m.frame_number, RATE_HZ)[3]
        assert np.allclose([m.position.x, m.position.y, m.position.z], pos, atol=POS_TOL_M)
        w = wobble_body_rate(m.frame_number, RATE_HZ)
        got = np.array([m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z])
        assert np.max(np.abs(got - w)) < RATE_TOL_RAD_S, (m.frame_number, got, w)
        assert 0.0 <= m.age < 0.5 and m.header.frame_id == "ned"   # < health.max_age_s


@pytest.fixture
def streamers():
    made: list[Streamer] = []
    yield made
    for s in made:
        s.close()


# --- NatNet, unicast ------------------------------------------------------------------------

def test_unicast_natnet_state_matches_truth_then_stale_on_invalid_and_on_stop(peer, procs, streamers):
    st = Streamer.start(natnet_version=(4, 1, 0, 0), rigid_body_name="ductopus", rigid_body_id=3)
    streamers.append(st)
    states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
    poses = peer.collect(PoseStamped, names.MOCAP_POSE, names.QOS_SENSOR)
    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    start_node(procs, peer, **{"natnet.command_port": st.command_port,
                                "natnet.rigid_body_name": "ductopus", "health.stale_frames": 3})
    states.wait_for(lambda m: m.tracking_valid and not m.stale, 20, "a fresh state")
    states.clear()
    states.wait_count(150, 20)
    check_tracks_true_attitude(states.messages)
    assert all(m.source == AttitudeState.SOURCE_NATNET for m in states.messages)
    # mocap/pose for the bridge: ENU world, FLU body, the same attitude
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in states.messages}
    pairs = [(p, by_stamp[(p.header.stamp.sec, p.header.stamp.nanosec)]) for p in poses.messages
             if (p.header.stamp.sec, p.header.stamp.nanosec) in by_stamp]
    assert len(pairs) >= 50               # both streams are best effort: a loaded peer loses some
    for p, m in pairs:
        p_ned, q_ned = F.enu_flu_to_ned_frd(
            (p.pose.position.x, p.pose.position.y, p.pose.position.z),
            (p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y,
             p.pose.orientation.z))
        assert euler_err_q(q_ned, m.frame_number) < ANGLE_TOL_RAD
        assert np.allclose(p_ned, wobble(m.frame_number, RATE_HZ)[3], atol=POS_TOL_M)
        assert p.header.frame_id == "world"
    d = wait_diag(diag, lambda d: int(d["accepted"]) > 100)
    assert d["natnet_version"] == "4.1.0.0" and d["rigid_body_id"] == "3"
    assert d["decode_errors"] == "0" and d["connected"] == "True"
    assert float(d["latency_p99_ms"]) > 0.0 and 80.0 < float(d["rate_hz"]) < 160.0

    # tracking-valid cleared: stale within the configured 3 frames
    _, last_valid_fn, _ = st.ask("valid", False)       # frames after this one are untracked
    states.wait_for(lambda m: m.frame_number - last_valid_fn >= 5, 5, "5 untracked frames")
    # (best-effort depth-1 delivery may skip messages on a loaded box: check each one received)
    after = [m for m in states.messages if m.frame_number > last_valid_fn]
    assert after and all(not m.tracking_valid for m in after)
    late = [m for m in after if m.frame_number - last_valid_fn >= 3]
    assert late and all(m.stale for m in late), [(m.frame_number - last_valid_fn, m.stale)
                                                 for m in after]
    st.ask("valid", True)
    states.clear()
    states.wait_for(lambda m: m.tracking_valid and not m.stale, 5, "tracking again")

    # stream stopped: stale within 3 frame periods (+ scheduling and DDS delivery)
    _, last_fn, t_stop = st.ask("stream", False)
    states.clear()
    m = states.wait_for(lambda m: m.stale, 5, "a stale state after the stream stopped")
    t_seen = states.times[states.messages.index(m)]
    assert m.frame_number <= last_fn
    assert t_seen - t_stop < 3 / RATE_HZ + 0.25, t_seen - t_stop   # + scheduling, DDS
    d = wait_diag(diag, lambda d: d["stale"] == "True")
    assert int(d["stale_events"]) >= 2
    procs[-1].stop_clean()


# --- NatNet, multicast --------------------------------------------------------------------------

def test_multicast_natnet_3_0_state_matches_truth(peer, procs, streamers):
    st = Streamer.start(natnet_version=(3, 0, 0, 0), multicast_address="239.255.42.99",
                        rigid_body_name="ductopus", rigid_body_id=1)
    streamers.append(st)
    states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    start_node(procs, peer, **{"natnet.command_port": st.command_port,
                                "natnet.transport": "multicast",
                                "natnet.local_interface": "127.0.0.1"})
    states.wait_for(lambda m: m.tracking_valid and not m.stale, 20, "a fresh state")
    states.clear()
    states.wait_count(100, 20)
    check_tracks_true_attitude(states.messages, 50)
    d = wait_diag(diag, lambda d: int(d["accepted"]) > 50)
    assert d["natnet_version"] == "3.0.0.0" and d["decode_errors"] == "0"
    assert st.ask("status")[2] == {}              # nobody subscribed by unicast
    procs[-1].stop_clean()


# --- the yaw convention -----------------------------------------------------------------------------

@pytest.mark.parametrize("up_axis,quat_xyzw", [
    ("y_up", (0.0, -S45, 0.0, S45)),      # Y-up: nose from +X (north) to +Z (east): -90 deg about +Y
    ("z_up", (0.0, 0.0, -S45, S45)),      # Z-up: nose from +X (north) to -Y (east): -90 deg about +Z
])
def test_body_yawed_90_deg_nose_east_is_ned_yaw_plus_90(peer, procs, streamers, up_axis, quat_xyzw):
    st = Streamer.start(static_quat_xyzw=quat_xyzw, natnet_version=(4, 0, 0, 0))   # Motive coords
    streamers.append(st)
    states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
    start_node(procs, peer, **{"natnet.command_port": st.command_port, "up_axis": up_axis})
    m = states.wait_for(lambda m: m.tracking_valid and not m.stale, 20, "a fresh state")
    assert m.yaw == pytest.approx(math.pi / 2, abs=ANGLE_TOL_RAD)
    assert abs(m.roll) < ANGLE_TOL_RAD and abs(m.pitch) < ANGLE_TOL_RAD
    procs[-1].stop_clean()


# --- models changed ---------------------------------------------------------------------------------

def test_models_changed_remaps_the_rigid_body_name_to_its_new_id(peer, procs, streamers):
    st = Streamer.start(rigid_body_name="ductopus", rigid_body_id=1)
    streamers.append(st)
    states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    start_node(procs, peer, **{"natnet.command_port": st.command_port})
    states.wait_for(lambda m: m.tracking_valid and not m.stale, 20, "a fresh state")
    # the streamed body becomes id 8 (its frames now carry id 8 and say models changed)
    st.ask("models", {"ductopus": 8})
    d = wait_diag(diag, lambda d: d["rigid_body_id"] == "8", what="the new id 8 in diagnostics")
    assert int(d["models_changed"]) >= 1 and int(d["model_requests"]) >= 2
    _, fn_now, *_ = st.ask("status")
    m = states.wait_for(lambda m: m.frame_number > fn_now + 5 and m.tracking_valid and not m.stale,
                        5, "fresh states after the model change")
    assert euler_err(m, m.frame_number) < ANGLE_TOL_RAD
    # run-time parameters: health/filter values are taken, bad ones and socket ones refused
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    def set_param(name: str, value: ParameterValue):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        return peer.call(SetParameters, "/mocap_ingest/set_parameters", req).results[0]
    ok = set_param("health.stale_frames", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                         integer_value=5))
    assert ok.successful
    bad = set_param("health.stale_frames", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                          integer_value=0))
    assert not bad.successful and "health.stale_frames" in bad.reason
    port = set_param("natnet.command_port", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                           integer_value=1510))
    assert not port.successful and "restart" in port.reason
    procs[-1].stop_clean()


# --- PoseStamped input ----------------------------------------------------------------------------

def test_pose_topic_from_a_reliable_publisher_gives_the_true_attitude(peer, procs):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
    start_node(procs, peer, source="topic")
    pub = peer.publisher(PoseStamped, names.MOCAP_POSE,
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    wait_until(lambda: pub.get_subscription_count() > 0, 10, what="mocap_ingest subscribing")
    rng = np.random.default_rng(3)
    sent = {}
    t0 = time.time()
    for k in range(60):
        roll, pitch, yaw = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)
        q_ned = F.quat_from_euler_zyx(roll, pitch, yaw)
        p_enu, q_enu = F.ned_frd_to_enu_flu([1.0, 2.0, -3.0], q_ned)
        msg = PoseStamped()
        stamp = t0 + k * 0.01
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int((stamp % 1) * 1e9)
        msg.header.frame_id = "world"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p_enu
        o = msg.pose.orientation
        o.w, o.x, o.y, o.z = (float(c) for c in q_enu)
        sent[k] = (roll, pitch, yaw)
        pub.publish(msg)
        deadline = time.monotonic() + 0.2
        while len(states) <= k and time.monotonic() < deadline:   # lock-step: one in, one out
            time.sleep(0.001)
    msgs = [m for m in states.messages if m.tracking_valid]
    assert len(msgs) >= 50 and all(m.source == AttitudeState.SOURCE_POSE_TOPIC for m in msgs)
    for m in msgs:
        k = int(round((stamp_to_s(m.header.stamp) - t0) / 0.01))
        roll, pitch, yaw = sent[k]
        assert abs(m.roll - roll) < 1e-6 and abs(m.pitch - pitch) < 1e-6
        assert abs(F.wrap_angle(m.yaw - yaw)) < 1e-6
        assert [m.position.x, m.position.y, m.position.z] == pytest.approx([1.0, 2.0, -3.0])
    # identity in ENU/FLU = nose east = yaw +90 deg in NED; stopping the stream -> stale
    msg = PoseStamped()
    stamp = max(time.time(), t0 + 0.7)
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int((stamp % 1) * 1e9)
    msg.pose.orientation.w = 1.0
    states.clear()
    pub.publish(msg)
    m = states.wait_for(lambda m: m.tracking_valid, 5, "the identity pose")
    assert m.yaw == pytest.approx(math.pi / 2, abs=1e-9)
    states.wait_for(lambda m: m.stale, 5, "stale after the poses stopped")
    procs[-1].stop_clean()


def test_bad_interface_address_stops_the_node_with_a_clear_message(procs):
    # (value checks of every parameter are unit-tested in test_mocap_pipeline.py)
    for params, text in (({"natnet.local_interface": "10.255.255.254"}, "local_interface"),):
        node = NodeProcess("mocap_ingest", params=params).start()
        procs.append(node)
        assert node.popen.wait(20) == 2
        assert "bad parameter" in node.log() and text in node.log()
        assert "Traceback" not in node.log()
