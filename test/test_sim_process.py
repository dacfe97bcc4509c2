"""The installed `sim` executable over DDS (and NatNet over UDP loopback), alone and closed loop
with the real attitude_controller and actuator_allocator."""
from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
from ductopus_interfaces.msg import (
    ActuatorCommand,
    AttitudeSetpoint,
    AttitudeState,
    BoardStatus,
    MagnetCommand,
    SlotArray,
    SlotState,
)
from ductopus_interfaces.srv import AttachLoad
from geometry_msgs.msg import PoseStamped
from std_srvs.srv import SetBool, Trigger

from ductopus_ros import names
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util.params import VehicleParams
from ductopus_ros.core.util.stamps import stamp_to_s
from harness import NodeProcess, wait_until

V = VehicleParams()
HOVERING = {"initial.altitude_m": 1.0, "initial.hovering": True}


def start(procs, peer, exe: str, params: dict) -> NodeProcess:
    node = NodeProcess(exe, params=params)
    procs.append(node)
    node.start().wait_discoverable(peer)
    return node


def magnets(peer, duty: list[float], seq: int = 1) -> None:
    pub = peer.publisher(MagnetCommand, names.MAGNETS, names.TOPIC_QOS[names.MAGNETS])
    wait_until(lambda: pub.get_subscription_count() > 0, 10, what="sim subscribed to slots/magnets")
    msg = MagnetCommand()
    msg.duty = [float(d) for d in duty]
    msg.sequence = seq
    pub.publish(msg)


def attach(peer, slots: list[int], mass_kg: float) -> AttachLoad.Response:
    req = AttachLoad.Request()
    req.slots = slots
    req.mass = mass_kg
    return peer.call(AttachLoad, names.SIM_ATTACH_LOAD, req)


def test_attach_refused_unless_magnetised_then_held_until_released(peer, procs):
    sim = start(procs, peer, "sim", HOVERING)
    loads = peer.collect(SlotArray, names.SIM_LOADS, names.QOS_LATCHED)
    status = peer.collect(BoardStatus, names.BOARD_STATUS, names.QOS_STREAM)

    r = attach(peer, [3], 0.025)
    assert not r.success
    assert r.message.startswith("slot 3 is not magnetised"), r.message
    assert math.isnan(r.hold_margin)

    magnets(peer, [0, 0, 1, 1, 0, 0, 0, 0])
    loads.wait_for(lambda m: m.slots[2].magnet == SlotState.MAGNET_HOLD, what="slot 3 magnetised")
    r = attach(peer, [3], 0.025)
    assert r.success, r.message
    assert r.hold_margin > 0.1
    held = loads.wait_for(lambda m: m.slots[2].load == SlotState.LOAD_ATTACHED, what="load held")
    assert held.total_load == pytest.approx(0.025)
    # slot 3 is on the left: the load torque rolls left, 0.025 g * 0.175 m
    assert held.load_torque.x == pytest.approx(-0.025 * V.body.gravity_m_s2 * 0.175, rel=1e-6)
    s = status.wait_for(lambda m: m.magnet_duty_reported[2] == 1.0, what="duty reported")
    assert s.link_up and s.armed        # hovering start: the board is armed

    r = attach(peer, [4], 0.080)        # overload on a magnetised single slot
    assert not r.success and "exceeds the 60 g a single magnet holds" in r.message
    assert r.hold_margin < 0

    magnets(peer, [0, 0, 0, 1, 0, 0, 0, 0], seq=2)   # release 3: the load falls as the field decays
    fell = loads.wait_for(lambda m: m.total_load == 0.0 and "fell" in m.last_event,
                          what="load fell after release")
    assert "slot 3" in fell.last_event

    assert attach(peer, [4], 0.030).success
    reset = peer.call(Trigger, names.SIM_RESET, Trigger.Request())
    assert reset.success and "no loads" in reset.message
    loads.wait_for(lambda m: m.last_event == "reset" and m.total_load == 0.0
                   and all(s.magnet == SlotState.MAGNET_OFF for s in m.slots), what="reset loads")
    sim.stop_clean()


def test_bad_parameter_stops_the_node_with_the_key_and_the_expectation(procs):
    node = NodeProcess("sim", params={"physics.rate_hz": -5.0, "natnet.version": [5, 0, 0, 0]})
    procs.append(node)
    node.start()
    assert node.popen.wait(60) == 2
    assert "physics.rate_hz = -5.0: expected a finite number >= 50.0" in node.log()
    assert "Traceback" not in node.log()


def test_watchdog_stops_rotors_without_commands_and_keeps_magnets(peer, procs):
    start(procs, peer, "sim", {**HOVERING, "board.watchdog_timeout_s": 0.1})
    truth = peer.collect(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
    status = peer.collect(BoardStatus, names.BOARD_STATUS, names.QOS_STREAM)
    magnets(peer, [1, 0, 0, 0, 0, 0, 0, 0])
    status.wait_for(lambda m: m.magnet_duty_reported[0] == 1.0, what="magnet on")
    cmd = peer.publisher(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
    wait_until(lambda: cmd.get_subscription_count() > 0, 10, what="sim subscribed to commands")
    w = math.sqrt(V.hover_thrust_n / (V.rotor.c_tz[0] + V.rotor.c_tz[1]))
    msg = ActuatorCommand()
    msg.rotor_speed = [w, w]
    msg.armed = True
    # best effort: repeat until the sim counts it (received = magnet + actuator messages)
    def delivered() -> bool:
        cmd.publish(msg)
        last = status.last()
        return last is not None and last.received >= 2
    wait_until(delivered, 10, 0.05, what="the actuator command to arrive")
    # then silence: the board's watchdog disarms, the vehicle comes down
    status.wait_for(lambda m: not m.armed, timeout=10, what="board disarmed by the watchdog")
    down = truth.wait_for(lambda m: m.position.z > -0.1201, timeout=15, what="vehicle on the floor")
    assert down.position.z == pytest.approx(-0.12, abs=1e-9)     # resting, not tunnelling
    assert (down.roll, down.pitch) == (0.0, 0.0)
    assert status.last().magnet_duty_reported[0] == 1.0      # magnets untouched
    # a NaN command is dropped, never applied
    msg.rotor_speed = [float("nan"), w]
    cmd.publish(msg)
    status.clear()
    assert not status.wait_count(3)[-1].armed


@pytest.mark.parametrize("version", [(3, 0, 0, 0), (4, 1, 0, 0)])
def test_mocap_pose_and_natnet_frames_decode_to_the_simulated_pose(peer, procs, version):
    sim = start(procs, peer, "sim", {**HOVERING, "initial.north_m": 0.5, "initial.east_m": -0.3,
                                     "initial.yaw_rad": 0.4, "natnet.enabled": True,
                                     "natnet.command_port": 0, "natnet.data_port": 0,
                                     "natnet.version": list(version)})
    poses = peer.collect(PoseStamped, names.MOCAP_POSE, names.QOS_SENSOR)
    truth = peer.collect(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
    sim.wait_log("command port")
    port = int(re.search(r"command port (\d+)", sim.log()).group(1))

    # ROS side: ENU PoseStamped in `world`, 120 Hz of capture stamps
    got = poses.wait_count(30)
    assert got[-1].header.frame_id == "world"
    p = got[-1].pose.position
    assert (p.x, p.y, p.z) == (pytest.approx(-0.3, abs=2e-3), pytest.approx(0.5, abs=2e-3),
                               pytest.approx(1.0, abs=2e-3))
    stamps = np.array([stamp_to_s(m.header.stamp) for m in got])
    assert np.median(np.diff(stamps)) == pytest.approx(1 / 120, abs=2e-4)
    t = truth.wait_count(1)[-1]
    assert t.source == AttitudeState.SOURCE_SIM_TRUTH and t.yaw == pytest.approx(0.4, abs=1e-9)

    # NatNet side: connect as a Motive client would, decode frames, convert Y-up -> NED
    from ductopus_ros.core.mocap.natnet_client import NatNetClient, NatNetClientConfig
    client = NatNetClient(NatNetClientConfig(command_port=port, rigid_body_name="ductopus"))
    frames = []
    try:
        deadline = time.monotonic() + 15
        while len(frames) < 20 and time.monotonic() < deadline:
            client.service()
            frames += client.poll(0.05)
        assert client.server_info is not None and client.version is not None
        assert (client.version.major, client.version.minor) == version[:2]
        assert client.body_id == 1           # found by name in the model definitions
    finally:
        client.close()
    assert len(frames) >= 20
    numbers = [f.frame.frame_number for f in frames]
    assert numbers == sorted(numbers)
    body = frames[-1].body
    assert body.tracking_valid
    qx, qy, qz, qw = body.orientation
    pos, q = F.motive_yup_to_ned(body.position, (qw, qx, qy, qz))
    assert np.allclose(pos, [0.5, -0.3, -1.0], atol=2e-3)
    roll, pitch, yaw = F.euler_zyx_from_quat(q)
    assert (roll, pitch, yaw) == (pytest.approx(0.0, abs=1e-3), pytest.approx(0.0, abs=1e-3),
                                  pytest.approx(0.4, abs=1e-3))
    sim.stop_clean()


def test_closed_loop_hover_through_ros_in_lockstep_for_10s(peer, procs):
    """sim (lockstep, truth on `state`, /clock, on the ground, torque gusts of 5 mN m)
    + attitude_controller + actuator_allocator on sim time: take-off with altitude hold to 1 m,
    then 10 s of simulated hover must stay within 0.5 deg of level and +-3 cm of 1 m; then a
    25 g load on an unmagnetised slot is refused. (From the ground: in lockstep the disarmed
    controller's zero commands step the sim, so a vehicle started hovering falls before the
    test can arm it - the test once passed only because a lost first state stalled the sim.)"""
    # a long lockstep timeout: on a loaded machine the sim waits for the controller instead of
    # stepping without it
    sim = start(procs, peer, "sim", {"lockstep": True, "publish_state": True,
                                     "clock.publish": True, "gust.torque_std_n_m": 0.005,
                                     "lockstep_timeout_s": 5.0})
    sim_time = {"use_sim_time": True}
    start(procs, peer, "attitude_controller", sim_time)
    start(procs, peer, "actuator_allocator", {"use_sim_time": True})
    truth = peer.collect(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
    commands = peer.collect(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)

    sp = AttitudeSetpoint()
    sp.thrust_mode = AttitudeSetpoint.THRUST_ALTITUDE
    sp.altitude = 1.0
    sp.thrust = V.hover_thrust_n
    pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    wait_until(lambda: pub.get_subscription_count() > 0, 10, what="controller subscribed")
    pub.publish(sp)
    req = SetBool.Request()
    req.data = True
    wait_until(lambda: peer.call(SetBool, names.ARM, req).success, 20, 0.1,
               what="control/arm accepted")

    def sim_t(m) -> float:
        return stamp_to_s(m.header.stamp)
    commands.wait_for(lambda m: m.armed, what="an armed actuator command")
    # take-off: from the first sample within 2 cm of 1 m, 3 s of simulated settling
    up = truth.wait_for(lambda m: abs(-m.position.z - 1.0) < 0.02, timeout=300,
                        what="the take-off to 1 m")
    t0 = sim_t(up) + 3.0
    truth.wait_for(lambda m: sim_t(m) > t0 + 10.0, timeout=300, what="10 s of simulated hover")
    hover = [m for m in list(truth.messages) if t0 <= sim_t(m) <= t0 + 10.0]
    # 200 Hz truth is best effort: a loaded test process loses some, the bounds below are the test
    assert len(hover) > 1000
    alt = np.array([-m.position.z for m in hover])
    tilt = np.degrees(np.array([max(abs(m.roll), abs(m.pitch)) for m in hover]))
    assert np.all(np.abs(alt - 1.0) < 0.03), (
        f"altitude {alt.min():.3f}..{alt.max():.3f} m; sim log:\n{sim.log()[-3000:]}")
    assert tilt.max() < 0.5, f"tilt up to {tilt.max():.2f} deg"
    assert tilt.max() > 0.005                 # the gusts did act: the loop was working
    assert sim_t(hover[-1]) - sim_t(hover[0]) == pytest.approx(10.0, abs=0.05)
    # every step was commanded: the controller was in the loop the whole time
    assert all(m.armed for m in list(commands.messages)[-100:])

    r = attach(peer, [3], 0.025)
    assert not r.success and "slot 3 is not magnetised" in r.message
    for node in procs[::-1]:
        node.stop_clean()


def _free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sim_as_mavlink_flight_board_flies_and_switches_magnets_for_the_bridge(peer, procs):
    """board.mode mavlink: the sim is the flight board behind mavlink_bridge — actuator targets
    and magnet commands cross a real MAVLink 2 link, telemetry comes back as board/status."""
    from ductopus_interfaces.msg import EsoState

    port = _free_udp_port()
    # this test process paces the commands itself: a 1 s board watchdog (not 0.2 s) keeps one
    # scheduling gap of a loaded machine from disarming the board mid-climb (the watchdog has
    # its own test: the bridge killed with -9 in test_mavlink_process.py)
    start(procs, peer, "sim", {"board.mode": "mavlink",
                               "board.connection": f"udpin:127.0.0.1:{port}",
                               "board.watchdog_timeout_s": 1.0})
    start(procs, peer, "mavlink_bridge", {"link.connection": f"udpout:127.0.0.1:{port}"})
    truth = peer.collect(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
    loads = peer.collect(SlotArray, names.SIM_LOADS, names.QOS_LATCHED)
    status = peer.collect(BoardStatus, names.BOARD_STATUS, names.TOPIC_QOS[names.BOARD_STATUS])
    status.wait_for(lambda m: m.link_up, timeout=15, what="bridge sees the sim's board")

    eso_pub = peer.publisher(EsoState, names.ESO, names.QOS_STREAM)
    cmd_pub = peer.publisher(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
    w = math.sqrt(1.3 * V.hover_thrust_n / (V.rotor.c_tz[0] + V.rotor.c_tz[1]))
    eso = EsoState()
    eso.mode = EsoState.MODE_DISARMED
    wait_until(lambda: eso_pub.get_subscription_count() > 0, 10, what="bridge subscribed")
    # the bridge arms the board on DISARMED -> ARMED: it must see DISARMED first (best effort,
    # the first messages after matching can be lost on a loaded machine)
    for _ in range(50):
        eso_pub.publish(eso)
        time.sleep(0.02)                   # publish pacing, not a wait for a condition
    eso.mode = EsoState.MODE_ARMED
    cmd = ActuatorCommand()
    cmd.rotor_speed = [w, w]
    cmd.armed = True

    def climbing() -> bool:
        eso_pub.publish(eso)
        cmd_pub.publish(cmd)
        last = truth.last()
        return last is not None and -last.position.z > 0.4
    wait_until(climbing, 60, 0.02, what="the sim to take off on MAVLink actuator targets")

    def reported_armed() -> bool:          # keep commanding: the board's watchdog is on
        eso_pub.publish(eso)
        cmd_pub.publish(cmd)
        last = status.last()
        return last is not None and last.armed and last.link_up
    wait_until(reported_armed, 30, 0.02, what="board/status to report the board armed")

    magnets(peer, [1, 0, 0, 0, 0, 0, 0, 0])
    loads.wait_for(lambda m: m.slots[0].magnet == SlotState.MAGNET_HOLD, timeout=15,
                   what="slot 1 magnetised over MAVLink")
    status.wait_for(lambda m: abs(m.magnet_duty_reported[0] - 1.0) < 0.01, timeout=10,
                    what="magnet duty reported back in SERVO_OUTPUT_RAW")
    r = attach(peer, [1], 0.025)
    assert r.success, r.message
    for node in procs[::-1]:
        node.stop_clean()
