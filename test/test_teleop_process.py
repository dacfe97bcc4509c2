"""Process tests of the installed `teleop` executable over DDS: Joy in, setpoints, switch services
and the lost-pilot flag out."""
from __future__ import annotations

import threading

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Joy
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from ductopus_interfaces.msg import AttitudeSetpoint
from ductopus_ros import names
from harness import CONFIG, NodeProcess, wait_until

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
    setpoints.wait_count(n0 + 25, 5.0)
    rate = (len(setpoints) - n0) / (setpoints.times[-1] - t0)
    assert 30.0 < rate < 70.0, f"setpoint rate {rate:.1f} Hz, expected about 50"
    # Joy stream stops: after 0.5 s the setpoint is level, yaw held, flag raised
    joy.stop()
    stop_count = len(setpoints)
    lost.wait_for(lambda m: m.data is True, 5.0, "pilot_lost true after the Joy timeout")
    level = setpoints.wait_for(
        lambda m: m.roll == 0.0 and m.pitch == 0.0 and m.yaw_rate == 0.0, 5.0, "level setpoint")
    assert setpoints.messages.index(level) >= stop_count
    held = setpoints.wait_count(setpoints.messages.index(level) + 10, 5.0)[-1]
    assert held.yaw == pytest.approx(level.yaw, abs=1e-12)
    assert held.thrust == pytest.approx(15.6)             # hold_last, at most hover
    diags.wait_for(lambda m: any(s.level == b"\x01" and "pilot lost" in s.message
                                 for s in m.status), 5.0, "a WARN diagnostic")
    node.stop_clean()


def test_arm_and_kill_switches_reach_the_controller_services(peer, procs):
    calls: list[tuple[str, object]] = []

    def on_arm(req, resp):
        calls.append(("arm", req.data))
        resp.success, resp.message = True, "armed" if req.data else "disarmed"
        return resp

    def on_kill(req, resp):
        calls.append(("kill", None))
        resp.success, resp.message = True, "rotors stopped (latched)"
        return resp

    peer.node.create_service(SetBool, names.ARM, on_arm)
    peer.node.create_service(Trigger, names.EMERGENCY_STOP, on_kill)
    node = start_teleop(peer, procs)
    joy = JoyStream(peer)
    setpoints = peer.collect(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    setpoints.wait_count(3, 10.0)          # Joy flowing, baseline taken
    # arm with the throttle up is refused by the teleop itself: no call
    joy.set(axes=[0.0, 0.5, 0.0, 0.0])
    setpoints.wait_for(lambda m: m.thrust > 18.0, 5.0, "throttle up")
    joy.set(axes=[0.0, 0.5, 0.0, 0.0], pressed={ARM})
    node.wait_log("throttle stick is not low", 5.0)
    assert calls == []
    joy.set(axes=[0.0, -1.0, 0.0, 0.0])
    setpoints.clear()
    setpoints.wait_for(lambda m: m.thrust == 0.0, 5.0, "throttle low, arm released")
    joy.set(axes=[0.0, -1.0, 0.0, 0.0], pressed={ARM})

    def wait(what):
        wait_until(lambda: what in calls, 5.0, what=f"the call {what} at the controller")

    wait(("arm", True))
    joy.set(pressed={DISARM})
    wait(("arm", False))
    joy.set(pressed={KILL})
    wait(("kill", None))
    node.wait_log("emergency_stop: accepted", 5.0)
    assert calls == [("arm", True), ("arm", False), ("kill", None)]
    joy.stop()
    node.stop_clean()
