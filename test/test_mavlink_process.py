"""mavlink_bridge as a real process <-> the board stand-in in this test process, over UDP loopback.

The board stand-in (``core/sim/board_standin.py``, what the sim runs in board mode) is pumped by a
thread here; the installed ``mavlink_bridge`` executable talks to it on a free port; the test's
ROS peer publishes what the controller, allocator and slot manager would and watches
``board/status``, ``rc/joy``. Faults are caused, not mocked: SIGKILL of the bridge, forged frames
from a third socket, random bytes on the link.
"""
from __future__ import annotations

import math
import os
import random
import socket
import threading
import time

import numpy as np
import pytest

from ductopus_ros.core.util.stamps import stamp_to_s

os.environ.setdefault("MAVLINK20", "1")  # pymavlink reads it on import: the E402 imports below
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from ductopus_ros import names  # noqa: E402
from ductopus_ros.core.sim.board_standin import BoardStandin  # noqa: E402
from harness import CONFIG, NodeProcess, wait_until  # noqa: E402

KEY = bytes(range(100, 132))


class BoardPump:
    """Runs the board stand-in at 200 Hz in a thread and keeps a history of what it drove."""

    def __init__(self, board: BoardStandin, rc: list[int] | None = None) -> None:
        self.board = board
        self.rc = rc
        self.lock = threading.Lock()
        self.inputs = board.inputs()
        self.min_duty = np.full(8, np.inf)  # lowest duty seen per slot since watch_from()
        self._watch = False
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                inp = self.board.poll(now)
                self.inputs = inp
                if self._watch:
                    self.min_duty = np.minimum(self.min_duty, inp.magnet_duty)
                self.board.send_telemetry(now, roll=0.0, pitch=0.0, yaw=0.0, rates_frd=(0, 0, 0),
                                          battery_voltage=15.1, battery_current=6.0,
                                          magnet_duty=inp.magnet_duty, armed=inp.armed)
                if self.rc is not None and k % 10 == 0:
                    self.board.send_rc_channels(now, self.rc)
            k += 1
            self._stop.wait(0.005)

    def watch_from_now(self) -> None:
        with self.lock:
            self.min_duty = np.full(8, np.inf)
            self._watch = True

    def get(self):
        with self.lock:
            return self.inputs

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.board.close()


@pytest.fixture
def board_pump(request):
    pumps: list[BoardPump] = []

    def make(**kw) -> BoardPump:
        rc = kw.pop("rc", None)
        p = BoardPump(BoardStandin("udpin:127.0.0.1:0", **kw), rc=rc)
        pumps.append(p)
        return p

    yield make
    for p in pumps:
        p.close()


def bridge(port: int, **params) -> NodeProcess:
    base = {"link.connection": f"udpout:127.0.0.1:{port}", "link.magnet_adopt_wait_s": 0.5,
            "diagnostics_rate_hz": 10.0}
    base.update(params)
    return NodeProcess("mavlink_bridge", params=base, params_files=[CONFIG / "mavlink_bridge.yaml"])


class Commander:
    """The controller + allocator + slot manager stand-ins on the ROS side."""

    def __init__(self, peer) -> None:
        from ductopus_interfaces.msg import ActuatorCommand, EsoState, MagnetCommand

        self.peer = peer
        self.Act, self.Eso, self.Mag = ActuatorCommand, EsoState, MagnetCommand
        self.pub_act = peer.publisher(ActuatorCommand, names.ACTUATORS, names.TOPIC_QOS[names.ACTUATORS])
        self.pub_eso = peer.publisher(EsoState, names.ESO, names.TOPIC_QOS[names.ESO])
        self.pub_mag = peer.publisher(MagnetCommand, names.MAGNETS, names.TOPIC_QOS[names.MAGNETS])
        self.mode = EsoState.MODE_DISARMED
        self.rotor = (900.0, 880.0)
        self.seq = 0
        self.timer = peer.node.create_timer(0.005, self._tick)  # 200 Hz, like the controller

    def _tick(self) -> None:
        eso = self.Eso()
        eso.mode = self.mode
        self.pub_eso.publish(eso)
        a = self.Act()
        a.header.stamp = self.peer.node.get_clock().now().to_msg()
        a.armed = self.mode == self.Eso.MODE_ARMED
        a.rotor_speed = list(self.rotor) if a.armed else [0.0, 0.0]
        a.vane_angle = [5.0, -5.0, 2.0, -2.0]
        self.seq += 1
        a.sequence = self.seq
        self.pub_act.publish(a)

    def magnets(self, duty, seq: int) -> None:
        m = self.Mag()
        m.duty = [float(d) for d in duty]
        m.sequence = seq
        self.pub_mag.publish(m)

    def close(self) -> None:
        self.peer.node.destroy_timer(self.timer)


def wait_bridge_saw_mode(peer, mode: int, timeout: float = 10.0) -> None:
    """Wait until the bridge reports (in /diagnostics) that it has seen this controller mode, so a
    following mode change is a transition it observes (it never arms on its first sample)."""
    from diagnostic_msgs.msg import DiagnosticArray

    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    try:
        diag.wait_for(lambda a: any("mavlink_bridge" in st.name and any(
            kv.key == "controller_mode" and kv.value == str(mode) for kv in st.values)
            for st in a.status), timeout, f"bridge diagnostics controller_mode={mode}")
    finally:
        peer.node.destroy_subscription(diag.sub)


def status_collector(peer):
    from ductopus_interfaces.msg import BoardStatus

    return peer.collect(BoardStatus, names.BOARD_STATUS, names.TOPIC_QOS[names.BOARD_STATUS])


def raw_frame(msg, sysid=1, compid=1, key=None) -> bytes:
    out = bytearray()
    f = type("F", (), {"write": lambda self, b: out.extend(b)})()
    m = mav.MAVLink(f, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = key, True, 9
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    m.send(msg)
    return bytes(out)


def bridge_addresses(board: BoardStandin):
    return list(board.conn.clients)


# --------------------------------------------------------------------------------------------------
def test_magnets_acked_bridge_kill_trips_board_watchdog_keeps_magnets_restart_adopts(
        peer, procs, board_pump):
    pump = board_pump(watchdog_timeout_s=0.2)
    board = pump.board
    status = status_collector(peer)
    b1 = bridge(board.local_port)
    procs.append(b1.start())
    b1.wait_discoverable(peer)
    cmd = Commander(peer)
    try:
        status.wait_for(lambda s: s.link_up, 10.0, "link up")
        cmd.magnets([0, 0, 1.0, 0.6, 0, 0, 0, 0], 1)
        wait_until(lambda: np.allclose(pump.get().magnet_duty, [0, 0, 1.0, 0.6, 0, 0, 0, 0]), 5.0,
                   what="magnets applied on the board")
        st = status.wait_for(lambda s: np.allclose(np.nan_to_num(s.magnet_duty_reported, nan=-1),
                                                   [0, 0, 1.0, 0.6, 0, 0, 0, 0]), 5.0,
                             "SERVO_OUTPUT_RAW duties in board/status")
        assert st.command_failures == 0 and st.magnet_fault_mask == 0
        assert 0.0 < st.rtt < 0.5  # a measured round trip (loopback; generous for a loaded CI box)
        assert st.battery_voltage == pytest.approx(15.1, abs=1e-3)
        pump.watch_from_now()
        # fly: the controller arms, actuator targets stream at 200 Hz
        wait_bridge_saw_mode(peer, cmd.Eso.MODE_DISARMED)
        cmd.mode = cmd.Eso.MODE_ARMED
        wait_until(lambda: pump.get().armed and pump.get().rotor_speed_rad_s is not None
                   and abs(pump.get().rotor_speed_rad_s[0] - 900.0) < 1e-3, 5.0, what="rotors at 900")
        np.testing.assert_allclose(pump.get().rotor_speed_rad_s, [900.0, 880.0], rtol=1e-6)
        np.testing.assert_allclose(pump.get().vane_angle, [5.0, -5.0, 2.0, -2.0], rtol=1e-6)
        n_magnet_cmds = board.magnet_commands
        # kill -9 the bridge: only the board's watchdog can stop the rotors now
        b1.kill9()
        t_kill = time.monotonic()
        wait_until(lambda: pump.get().watchdog_tripped, 2.0, what="board watchdog")
        assert time.monotonic() - t_kill < 1.0
        inp = pump.get()
        np.testing.assert_array_equal(inp.rotor_speed_rad_s, [0.0, 0.0])
        with pump.lock:
            silence = board.tripped_at_s - board.last_target_s
        assert not inp.armed and 0.2 < silence < 0.3, silence  # timeout + one 5 ms board cycle
        np.testing.assert_allclose(inp.magnet_duty, [0, 0, 1.0, 0.6, 0, 0, 0, 0])
        # restart: link back, the latched magnet command and the board's report agree -> no command
        status.clear()
        b2 = bridge(board.local_port)
        procs.append(b2.start())
        b2.wait_discoverable(peer)
        try:
            st = status.wait_for(lambda s: s.link_up and np.allclose(
                np.nan_to_num(s.magnet_duty_reported, nan=-1), [0, 0, 1.0, 0.6, 0, 0, 0, 0]), 15.0,
                "restarted bridge: link up with the slot state")
        except TimeoutError:
            print("last status", status.last(), "board clients", board.conn.clients)
            print(b2.log()[-3000:])
            raise
        b2.wait_log("not arming it", 5.0)  # controller says ARMED, board disarmed: no surprise start
        wait_until(lambda: status.last() is not None and status.last().received > st.received + 20,
                   5.0, what="more traffic after restart")
        assert board.magnet_commands == n_magnet_cmds, "restart re-sent magnet commands"
        assert pump.min_duty[2] == 1.0 and pump.min_duty[3] == pytest.approx(0.6), pump.min_duty
        assert not pump.get().armed
        b2.stop_clean()
    finally:
        cmd.close()


def test_emergency_mode_sends_zero_rotors_and_force_disarm_at_once(peer, procs, board_pump):
    pump = board_pump(watchdog_timeout_s=0.5)
    status = status_collector(peer)
    b = bridge(pump.board.local_port)
    procs.append(b.start())
    b.wait_discoverable(peer)
    cmd = Commander(peer)
    try:
        status.wait_for(lambda s: s.link_up, 10.0, "link up")
        wait_bridge_saw_mode(peer, cmd.Eso.MODE_DISARMED)
        cmd.mode = cmd.Eso.MODE_ARMED
        wait_until(lambda: pump.get().armed and pump.get().rotor_speed_rad_s is not None
                   and pump.get().rotor_speed_rad_s[0] > 899.0, 5.0, what="flying")
        cmd.mode = cmd.Eso.MODE_EMERGENCY
        t0 = time.monotonic()
        wait_until(lambda: not pump.get().armed, 2.0, what="board disarmed")
        assert time.monotonic() - t0 < 0.3
        inp = pump.get()
        np.testing.assert_array_equal(inp.rotor_speed_rad_s, [0.0, 0.0])
        assert not inp.watchdog_tripped  # stopped by the bridge, not by the watchdog
        assert pump.board.disarm_forced   # COMPONENT_ARM_DISARM(0, 21196): forced, also in flight
        # the actuator stream continues (armed=False from the allocator): rotors stay at zero
        frames = inp.actuator_frames
        wait_until(lambda: pump.get().actuator_frames > frames + 20, 3.0, what="frames continue")
        np.testing.assert_array_equal(pump.get().rotor_speed_rad_s, [0.0, 0.0])
        b.stop_clean()
    finally:
        cmd.close()


def test_signing_rejects_forged_and_unsigned_frames_from_a_third_socket(
        peer, procs, board_pump, tmp_path):
    key_file = tmp_path / "board.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    pump = board_pump(signing_key=KEY, require_signing=True)
    board = pump.board
    status = status_collector(peer)
    b = bridge(board.local_port, **{"link.signing_key_file": str(key_file),
                                    "link.require_signing": True})
    procs.append(b.start())
    b.wait_discoverable(peer)
    cmd = Commander(peer)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        st = status.wait_for(lambda s: s.link_up, 10.0, "signed link up")
        assert st.signing and st.signature_rejected == 0
        cmd.magnets([0.9, 0, 0, 0, 0, 0, 0, 0], 1)
        wait_until(lambda: pump.get().magnet_duty[0] == pytest.approx(0.9), 5.0, what="signed command")
        release = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_SERVO, 0, 9.0, 1000.0,
                                                   0, 0, 0, 0, 0)
        attacker.sendto(raw_frame(release, 1, 191), ("127.0.0.1", board.local_port))
        attacker.sendto(raw_frame(release, 1, 191, key=bytes(32)), ("127.0.0.1", board.local_port))
        wait_until(lambda: board.signature_rejected >= 2, 3.0, what="board rejects forged frames")
        # forged telemetry into the bridge: an unsigned 'board' heartbeat claiming armed
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_COAXIAL, 0, mav.MAV_MODE_FLAG_SAFETY_ARMED,
                                           0, 4, 3)
        for addr in bridge_addresses(board):
            attacker.sendto(raw_frame(hb, 1, 1), addr)
            attacker.sendto(raw_frame(hb, 1, 1, key=bytes(32)), addr)
        st = status.wait_for(lambda s: s.signature_rejected >= 2, 5.0, "bridge rejects forged frames")
        assert not st.armed
        assert board.signature_rejected == 2 and pump.get().magnet_duty[0] == pytest.approx(0.9)
        assert st.link_up and st.command_failures == 0
        b.stop_clean()
    finally:
        attacker.close()
        cmd.close()


def test_bridge_refuses_to_start_when_signing_required_without_a_usable_key(tmp_path, procs):
    loose = tmp_path / "loose.key"
    loose.write_bytes(KEY)
    loose.chmod(0o644)
    for params, text in (({"link.require_signing": True}, "signing_key_file is empty"),
                         ({"link.require_signing": True, "link.signing_key_file": str(loose)},
                          "chmod 600")):
        p = bridge(9, **params)
        procs.append(p.start())
        wait_until(lambda p=p: not p.running(), 30.0, what="bridge to exit")
        assert p.popen.returncode == 2, p.log()
        assert text in p.log() and "Traceback" not in p.log()


def test_random_bytes_are_counted_not_fatal_and_a_refused_slot_is_reported_fault(
        peer, procs, board_pump):
    from ductopus_ros.core.mavlink.maps import MagnetMap, MavlinkMaps

    # this board has no output for slot 8 (channel 16): it answers DENIED
    pump = board_pump(maps=MavlinkMaps(magnets=MagnetMap(
        servo_channels=(9, 10, 11, 12, 13, 14, 15, 7))))
    board = pump.board
    status = status_collector(peer)
    b = bridge(board.local_port)
    procs.append(b.start())
    b.wait_discoverable(peer)
    cmd = Commander(peer)
    rng = random.Random(11)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        status.wait_for(lambda s: s.link_up, 10.0, "link up")
        targets = [("127.0.0.1", board.local_port)] + bridge_addresses(board)
        for _ in range(100):
            for t in targets:
                junk.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))), t)
        wait_until(lambda: board.bad_frames >= 50, 5.0, what="board counts junk")
        st = status.wait_for(lambda s: s.bad_frames >= 50, 5.0, "bridge counts junk")
        assert st.link_up and b.running()
        cmd.magnets([0, 0, 0, 0, 0, 0, 0.4, 0.5], 3)
        wait_until(lambda: pump.get().magnet_duty[6] == pytest.approx(0.4), 5.0,
                   what="commands still work after the junk")
        st = status.wait_for(lambda s: s.magnet_fault_mask, 5.0, "slot 8 FAULT")
        assert st.magnet_fault_mask == 1 << 7 and st.command_failures == 1
        assert pump.get().magnet_duty[7] == 0.0
        b.wait_log("slot 8: magnet command not confirmed (board answered MAV_RESULT_DENIED)", 5.0)
        b.stop_clean()
    finally:
        junk.close()
        cmd.close()


def test_rc_channels_become_joy_mocap_is_forwarded_ned_and_statustext_is_logged(
        peer, procs, board_pump):
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import Joy

    pump = board_pump(rc=[1750, 1500, 1000, 2000, 1900, 1100, 1500, 1500])
    joy = peer.collect(Joy, names.RC_JOY, names.TOPIC_QOS[names.RC_JOY])
    b = bridge(pump.board.local_port)
    procs.append(b.start())
    b.wait_discoverable(peer)
    msg = joy.wait_for(lambda m: len(m.axes) == 4, 10.0, "rc/joy")
    assert list(msg.axes) == pytest.approx([0.5, 0.0, -1.0, 1.0])
    assert list(msg.buttons) == [1, 0, 0, 0]
    # mocap/pose ENU/FLU, nose pointing north (ENU yaw +90 deg), at ENU (1, 2, 3)
    pub = peer.publisher(PoseStamped, names.MOCAP_POSE, names.TOPIC_QOS[names.MOCAP_POSE])
    pose = PoseStamped()
    pose.header.frame_id = "world"
    pose.header.stamp.sec, pose.header.stamp.nanosec = 1234, 567_000_000
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 1.0, 2.0, 3.0
    pose.pose.orientation.w = math.cos(math.pi / 4)
    pose.pose.orientation.z = math.sin(math.pi / 4)

    def forwarded():
        pub.publish(pose)
        return pump.get().mocap
    t_usec, q, pos = wait_until(forwarded, 10.0, 0.05, "ATT_POS_MOCAP on the board")
    assert t_usec == 1_234_567_000
    assert pos == pytest.approx((2.0, 1.0, -3.0), abs=1e-6)       # NED
    assert abs(abs(q[0]) - 1.0) < 1e-6                              # yaw 0 in NED: identity, w first
    with pump.lock:
        pump.board.statustext("magnet bank 12 V ok", mav.MAV_SEVERITY_WARNING)
    b.wait_log("board: magnet bank 12 V ok", 5.0)
    # run-time parameters: the RC map may change live, the link may not
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    def set_param(name, value):
        req = SetParameters.Request()
        v = ParameterValue()
        if isinstance(value, str):
            v.type, v.string_value = ParameterType.PARAMETER_STRING, value
        else:
            v.type, v.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
        req.parameters = [Parameter(name=name, value=v)]
        return peer.call(SetParameters, "/mavlink_bridge/set_parameters", req).results[0]
    r = set_param("link.connection", "udpout:127.0.0.1:9")
    assert not r.successful and "restart mavlink_bridge" in r.reason
    r = set_param("maps.rc.axis_reverse", [1, 0, 0, 0])
    assert r.successful, r.reason
    joy.clear()
    msg = joy.wait_for(lambda m: len(m.axes) == 4, 10.0, "rc/joy after the map change")
    assert msg.axes[0] == pytest.approx(-0.5)
    # a NaN actuator command is dropped whole, not sent as a guess
    from ductopus_interfaces.msg import ActuatorCommand
    act = peer.publisher(ActuatorCommand, names.ACTUATORS, names.TOPIC_QOS[names.ACTUATORS])
    bad = ActuatorCommand()
    bad.armed = True
    bad.rotor_speed = [float("nan"), 900.0]
    frames_before = pump.get().actuator_frames
    wait_until(lambda: (act.publish(bad), "non-finite values" in b.log())[1], 10.0, 0.05,
               "the bridge to drop the NaN command")
    assert pump.get().actuator_frames == frames_before
    b.stop_clean()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_closed_loop_hovers_through_mavlink(peer, procs):
    """sim in board mode (the MAVLink flight-board stand-in, lockstep) + attitude_controller +
    actuator_allocator + mavlink_bridge: arm through control/arm, take off with altitude hold to
    1 m, then 2 s of simulated hover within 1 deg of level and +-5 cm; every
    actuator target crossed the MAVLink link (board/status counts them, board reports armed)."""
    from ductopus_interfaces.msg import AttitudeSetpoint, AttitudeState
    from std_srvs.srv import SetBool

    port = _free_udp_port()

    def start(exe, params, files=()):
        n = NodeProcess(exe, params=params, params_files=files)
        procs.append(n)
        n.start().wait_discoverable(peer, 30.0)
        return n

    # lockstep: the sim advances one control period per actuator target that reaches its board
    # over MAVLink, so the test means the same on a loaded CI box as on an idle one
    start("sim", {"board.mode": "mavlink", "board.connection": f"udpin:127.0.0.1:{port}",
                  "lockstep": True, "publish_state": True, "clock.publish": True},
          [CONFIG / "sim.yaml"])
    start("mavlink_bridge", {"link.connection": f"udpout:127.0.0.1:{port}",
                             "diagnostics_rate_hz": 10.0}, [CONFIG / "mavlink_bridge.yaml"])
    start("attitude_controller", {"use_sim_time": True, "scheduling.eso_every": 10},
          [CONFIG / "attitude_controller.yaml"])
    start("actuator_allocator", {"use_sim_time": True}, [CONFIG / "actuator_allocator.yaml"])
    truth = peer.collect(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
    status = status_collector(peer)
    status.wait_for(lambda m: m.link_up, 20.0, "bridge sees the sim's board")
    wait_bridge_saw_mode(peer, 0)  # the controller's DISARMED, before arming

    sp = AttitudeSetpoint()
    sp.thrust_mode = AttitudeSetpoint.THRUST_ALTITUDE
    sp.altitude = 1.0
    from ductopus_ros.core.util.params import VehicleParams
    sp.thrust = VehicleParams().hover_thrust_n
    pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    wait_until(lambda: pub.get_subscription_count() > 0, 10, what="controller subscribed")
    pub.publish(sp)
    req = SetBool.Request()
    req.data = True
    wait_until(lambda: peer.call(SetBool, names.ARM, req).success, 20, 0.1,
               what="control/arm accepted")
    try:
        status.wait_for(lambda m: m.armed, 30.0, "the board armed over MAVLink")
    except TimeoutError:
        for n in procs:
            print(n.exe, n.log()[-2500:])
        raise

    def sim_t(m) -> float:
        return stamp_to_s(m.header.stamp)
    try:
        up = truth.wait_for(lambda m: -m.position.z > 0.9, 120.0, "take-off to 1 m")
    except TimeoutError:
        alts = [-m.position.z for m in list(truth.messages)]
        print("max altitude", max(alts) if alts else None, "last status", status.last())
        for n in procs:
            print("=====", n.exe, n.log()[-2000:])
        raise
    t0 = sim_t(up) + 1.0  # settle
    truth.wait_for(lambda m: sim_t(m) > t0 + 2.0, 120.0, "2 s of simulated hover")
    hover = [m for m in list(truth.messages) if t0 <= sim_t(m) <= t0 + 2.0]
    assert len(hover) > 200
    alt = np.array([-m.position.z for m in hover])
    tilt = np.degrees(np.array([max(abs(m.roll), abs(m.pitch)) for m in hover]))
    assert np.all(np.abs(alt - 1.0) < 0.05), f"altitude {alt.min():.3f}..{alt.max():.3f} m"
    assert tilt.max() < 1.0, f"tilt up to {tilt.max():.2f} deg"
    st = status.last()
    assert st.link_up and st.armed and st.actuator_frames_sent > 600 and st.bad_frames == 0
    for node in procs[::-1]:
        node.stop_clean()
