"""Process tests of the installed `teleop` executable over DDS: Joy in, setpoints, switch services
and the lost-pilot flag out."""
from __future__ import annotations

import os
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import AttitudeSetpoint
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import Joy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from ductopus_ros import names
from harness import CONFIG, NodeProcess, StateSource, wait_until

ARM, DISARM, KILL = 0, 1, 4


class JoyStream:
    """A joystick driver stand-in: publishes the current axes/buttons at 50 Hz until stopped."""

    def __init__(self, peer) -> None:
        self.pub = peer.publisher(Joy, names.JOY, names.QOS_SENSOR)
        self.axes = [0.0, -1.0, 0.0, 0.0]   # yaw, throttle (low), roll, pitch
        self.buttons = [0] * 11
        self._lock = threading.Lock()
        self._running = True
        self.timer = peer.node.create_timer(0.02, self._tick)

    def set(self, axes=None, pressed=()):
        with self._lock:
            if axes is not None:
                self.axes = list(axes)
            self.buttons = [1 if i in pressed else 0 for i in range(11)]

    def _tick(self) -> None:
        if not self._running:
            return
        with self._lock:
            self.pub.publish(Joy(axes=self.axes, buttons=self.buttons))

    def stop(self) -> None:
        self._running = False
        self.timer.cancel()


def start_teleop(peer, procs, **params) -> NodeProcess:
    node = NodeProcess("teleop", params_files=[CONFIG / "teleop.yaml"], params=params)
    procs.append(node.start())
    node.wait_discoverable(peer)
    return node


def test_joy_maps_to_limited_setpoint_and_timeout_levels_it_with_lost_flag(peer, procs):
    setpoints = peer.collect(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    lost = peer.collect(Bool, names.PILOT_LOST, names.QOS_LATCHED)
    diags = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    node = start_teleop(peer, procs)
    lost.wait_for(lambda m: m.data is False, 10.0, "pilot_lost false at start")
    assert len(setpoints) == 0            # no Joy yet: the teleop stays silent
    joy = JoyStream(peer)
    # right stick full right and forward, yaw stick half right, throttle centre
    joy.set(axes=[-0.5, 0.0, -1.0, 1.0])
    sp = setpoints.wait_for(lambda m: abs(m.roll - 0.35) < 1e-9, 10.0, "full-stick roll")
    assert sp.pitch == pytest.approx(-0.35)
    u = (0.5 - 0.05) / 0.95
    assert sp.yaw_rate == pytest.approx(1.5 * (0.8 * u + 0.2 * u ** 3), rel=1e-9)
    assert sp.thrust == pytest.approx(15.6)
    assert sp.thrust_mode == AttitudeSetpoint.THRUST_DIRECT
    # the yaw reference integrates the yaw rate
    later = setpoints.wait_for(lambda m: m.yaw > 0.3, 10.0, "yaw reference integrating")
    assert later.yaw_rate == pytest.approx(sp.yaw_rate)
    # publish rate: 50 Hz configured -> ~0.02 s between setpoints
    n0 = len(setpoints)
    t0 = setpoints.times[-1]
    setpoints.wait_count(n0 + 25, 10.0)
    rate = (len(setpoints) - n0) / (setpoints.times[-1] - t0)
    # a fixed-rate stream, not a timing benchmark: a loaded 2-core box delays the test peer
    assert 15.0 < rate < 70.0, f"setpoint rate {rate:.1f} Hz, expected about 50"
    # run-time parameters: a good change applies, a bad one is refused with the reason
    req = SetParameters.Request(parameters=[
        Parameter("roll_max_rad", value=0.2).to_parameter_msg()])
    assert peer.call(SetParameters, "/teleop/set_parameters", req).results[0].successful
    setpoints.clear()
    setpoints.wait_for(lambda m: abs(m.roll - 0.2) < 1e-9, 10.0, "roll limit 0.2 rad applied")
    req = SetParameters.Request(parameters=[
        Parameter("thrust_hover_n", value=40.0).to_parameter_msg()])
    result = peer.call(SetParameters, "/teleop/set_parameters", req).results[0]
    assert not result.successful and "min <= hover < max" in result.reason
    # Joy stream stops: after 0.5 s the setpoint is level, yaw held, flag raised
    joy.stop()
    stop_count = len(setpoints)
    lost.wait_for(lambda m: m.data is True, 10.0, "pilot_lost true after the Joy timeout")
    level = setpoints.wait_for(
        lambda m: m.roll == 0.0 and m.pitch == 0.0 and m.yaw_rate == 0.0, 10.0, "level setpoint")
    assert setpoints.messages.index(level) >= stop_count
    held = setpoints.wait_count(setpoints.messages.index(level) + 10, 10.0)[-1]
    assert held.yaw == pytest.approx(level.yaw, abs=1e-12)
    assert held.thrust == pytest.approx(15.6)             # hold_last, at most hover
    diags.wait_for(lambda m: any(s.level == b"\x01" and "pilot lost" in s.message
                                 for s in m.status), 10.0, "a WARN diagnostic")
    node.stop_clean(20.0)


def _arm_answers(ctrl) -> list[str]:
    return [line for line in ctrl.log().splitlines() if "arm request True:" in line]


def _wait_arm_accepted(ctrl, n: int, what: str) -> None:
    """Wait for the controller's n-th answer to an arm request and require it to be an accept
    (a refusal fails at once, with the controller's reason)."""
    answers = wait_until(lambda: (lambda a: a if len(a) >= n else None)(_arm_answers(ctrl)), 20.0,
                         what=what)
    assert all("accepted" in a for a in answers[:n]), answers


def test_arm_and_kill_switches_reach_the_real_attitude_controller(peer, procs):
    """teleop + the installed attitude_controller: the switches arm, disarm and e-stop it, and
    the sticks' thrust reaches its wrench output."""
    wrench = peer.collect(WrenchStamped, names.WRENCH, names.QOS_STREAM)
    lost = peer.collect(Bool, names.PILOT_LOST, names.QOS_LATCHED)
    # a mocap stand-in in a process of its own: level, valid, 1 m up, yaw 0.4 rad, 120 Hz
    state = StateSource(120.0, yaw_rad=0.4, min_subscribers=0).start()   # before the nodes start
    ctrl = NodeProcess("attitude_controller", params_files=[CONFIG / "attitude_controller.yaml"],
                       params={"failsafe.pilot_lost_s": 1.0})
    procs.append(ctrl.start())
    ctrl.wait_discoverable(peer)
    node = start_teleop(peer, procs)
    # like a pilot, use the switches once the teleop reports the controller's services found
    # (discovery takes a few hundred ms to seconds; a request before it waits only 1 s)
    node.wait_log(f"service {names.ARM} ready", 20.0)
    node.wait_log(f"service {names.EMERGENCY_STOP} ready", 20.0)
    joy = JoyStream(peer)
    setpoints = peer.collect(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    # disarmed: the yaw reference follows the measured yaw (no yaw jump at arming)
    setpoints.wait_for(lambda m: abs(m.yaw - 0.4) < 1e-9, 10.0, "yaw reference = measured yaw")
    # arming with the throttle up is refused by the teleop itself: no call reaches the controller
    joy.set(axes=[0.0, 0.5, 0.0, 0.0])
    setpoints.wait_for(lambda m: m.thrust > 18.0, 10.0, "throttle up")
    joy.set(axes=[0.0, 0.5, 0.0, 0.0], pressed={ARM})
    node.wait_log("throttle stick is not low", 10.0)
    assert "arm request" not in ctrl.log()
    joy.set(axes=[0.0, -1.0, 0.0, 0.0])
    setpoints.clear()
    setpoints.wait_for(lambda m: m.thrust == 0.0, 10.0, "throttle low, arm released")
    joy.set(axes=[0.0, -1.0, 0.0, 0.0], pressed={ARM})
    _wait_arm_accepted(ctrl, 1, "the first arm at the controller")
    node.wait_log("arm: accepted", 10.0)
    # throttle to the centre: hover thrust reaches the controller's wrench demand
    joy.set(axes=[0.0, 0.0, 0.0, 0.0])
    wrench.clear()
    w = wrench.wait_for(lambda m: abs(-m.wrench.force.z - 15.6) < 0.3, 10.0, "hover thrust demand")
    assert abs(w.wrench.torque.z) < 0.2
    joy.set(pressed={DISARM})
    ctrl.wait_log("arm request False: accepted", 10.0)
    joy.set(axes=[0.0, -1.0, 0.0, 0.0])
    setpoints.clear()
    setpoints.wait_for(lambda m: m.thrust == 0.0, 10.0, "throttle low again")
    joy.set(axes=[0.0, -1.0, 0.0, 0.0], pressed={ARM})
    _wait_arm_accepted(ctrl, 2, "the second arm at the controller")
    joy.set(axes=[0.0, 0.0, 0.0, 0.0])
    wrench.clear()
    wrench.wait_for(lambda m: -m.wrench.force.z > 15.0, 10.0, "flying again")
    # lost pilot: the Joy stream stops -> teleop raises the flag -> the controller's failsafe
    joy.stop()
    ctrl.wait_log("pilot lost (teleop)", 10.0)
    ctrl.wait_log("mode ARMED -> FAILSAFE: pilot lost for 1 s", 10.0)
    # the pilot is back; re-arm from the failsafe with the throttle low, then the kill switch
    lost.wait_for(lambda m: m.data is True, 10.0, "pilot_lost true")
    lost.clear()
    joy = JoyStream(peer)
    lost.wait_for(lambda m: m.data is False, 10.0, "pilot back (baseline sample taken)")
    joy.set(axes=[0.0, -1.0, 0.0, 0.0], pressed={ARM})
    _wait_arm_accepted(ctrl, 3, "re-arm after the lost-pilot failsafe")
    # kill switch: emergency stop latched, demand to zero
    joy.set(axes=[0.0, 0.0, 0.0, 0.0], pressed={KILL})
    ctrl.wait_log("EMERGENCY STOP", 10.0)
    node.wait_log("emergency_stop: accepted", 10.0)
    wrench.clear()
    wrench.wait_count(5, 10.0)
    assert all(m.wrench.force.z == 0.0 for m in wrench.messages[-3:])
    joy.stop()
    state.stop()
    node.stop_clean(20.0)
    ctrl.stop_clean(20.0)


class RcBoard:
    """The flight board with its RC receiver: the project's board stand-in (core/sim/board_standin.py)
    pumped in a thread, sending RC_CHANNELS at 20 Hz while the transmitter is on."""

    def __init__(self) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from ductopus_ros.core.sim.board_standin import BoardStandin

        self.board = BoardStandin("udpin:127.0.0.1:0")
        self.pwm = [1500, 1500, 1000, 1500, 1100, 1100, 1100, 1100]   # sticks centred, throttle low
        self.transmitter_on = True
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                inp = self.board.poll(now)
                self.board.send_telemetry(now, roll=0.0, pitch=0.0, yaw=0.0, rates_frd=(0, 0, 0),
                                          battery_voltage=15.0, battery_current=5.0,
                                          magnet_duty=inp.magnet_duty, armed=inp.armed)
                if self.transmitter_on and k % 10 == 0:
                    self.board.send_rc_channels(now, self.pwm)
            k += 1
            self._stop.wait(0.005)

    def set(self, **channels: int) -> None:
        with self.lock:
            for name, value in channels.items():
                self.pwm[int(name[2:]) - 1] = value

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.board.close()


RC_TELEOP = {"axis_roll": 0, "axis_pitch": 1, "axis_throttle": 2, "axis_yaw": 3,
             "invert_roll": False, "invert_yaw": False, "invert_pitch": True,
             "arm_mode": "switch", "arm_button": 0, "disarm_button": -1, "kill_button": 1,
             "altitude_hold_button": -1}


def test_rc_transmitter_through_mavlink_bridge_drives_teleop_and_its_loss_levels(peer, procs):
    """RC_CHANNELS from the board -> installed mavlink_bridge -> rc/joy -> installed teleop
    (remapped joy:=rc/joy, RC parameters as in docs/nodes.md) -> setpoint and arm calls; switching the
    transmitter off is a lost pilot."""
    calls: list[tuple[str, object]] = []

    def on_arm(req, resp):
        calls.append(("arm", req.data))
        resp.success, resp.message = True, "ok"
        return resp

    peer.node.create_service(SetBool, names.ARM, on_arm)
    board = RcBoard()
    try:
        bridge = NodeProcess("mavlink_bridge", params_files=[CONFIG / "mavlink_bridge.yaml"],
                             params={"link.connection":
                                     f"udpout:127.0.0.1:{board.board.local_port}"})
        procs.append(bridge.start())
        bridge.wait_discoverable(peer)
        setpoints = peer.collect(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
        lost = peer.collect(Bool, names.PILOT_LOST, names.QOS_LATCHED)
        teleop = NodeProcess("teleop", params_files=[CONFIG / "teleop.yaml"], params=RC_TELEOP,
                             remaps={names.JOY: names.RC_JOY})
        procs.append(teleop.start())
        teleop.wait_discoverable(peer)
        setpoints.wait_count(3, 10.0)
        board.set(ch1=1750, ch2=1250, ch3=1500)      # roll right half, pitch back half, mid throttle
        sp = setpoints.wait_for(lambda m: m.roll > 0.1, 10.0, "roll from the transmitter")
        u = (0.5 - 0.05) / 0.95
        assert sp.roll == pytest.approx(0.35 * (0.7 * u + 0.3 * u ** 3), rel=1e-6)
        assert sp.pitch == pytest.approx(sp.roll, rel=1e-6)     # stick back: nose up
        assert sp.thrust == pytest.approx(15.6)
        board.set(ch1=1500, ch2=1500, ch3=1000)
        setpoints.clear()
        setpoints.wait_for(lambda m: m.thrust == 0.0, 10.0, "throttle low")
        board.set(ch5=1900)                             # arm switch up
        wait_until(lambda: ("arm", True) in calls, 10.0, what="arm from the RC switch")
        board.set(ch5=1100)                             # arm switch down
        wait_until(lambda: ("arm", False) in calls, 10.0, what="disarm from the RC switch")
        board.set(ch1=1900)
        setpoints.wait_for(lambda m: m.roll > 0.2, 10.0, "roll before the loss")
        with board.lock:
            board.transmitter_on = False                # the pilot's transmitter is off
        lost.wait_for(lambda m: m.data is True, 10.0, "pilot_lost after RC loss")
        setpoints.clear()
        level = setpoints.wait_for(lambda m: m.roll == 0.0, 10.0, "level after the RC loss")
        assert level.pitch == 0.0 and level.yaw_rate == 0.0
        assert calls == [("arm", True), ("arm", False)]
        teleop.stop_clean(20.0)
        bridge.stop_clean(20.0)
    finally:
        board.close()
