"""attitude_controller + actuator_allocator as real processes over DDS: arming, failsafe,
emergency stop, bad input, bad parameters, a killed controller."""
from __future__ import annotations

import math
import time

import pytest
from ductopus_interfaces.msg import ActuatorCommand, AttitudeSetpoint, EsoState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from std_srvs.srv import SetBool, Trigger

from ductopus_ros import names
from ductopus_ros.core.util.stamps import stamp_to_s
from harness import CONFIG, NodeProcess, StateSource, wait_until

STATE_RATE_HZ = 120.0


def _stream(setpoint: bool = True, stamp_age_s: float = 0.0, msg_age_s: float = 0.0) -> StateSource:
    """A level, valid AttitudeState at 120 Hz (the mocap stand-in, a process of its own) and a
    hover setpoint at 12 Hz (a setpoint source such as teleop or the scenario runner)."""
    return StateSource(STATE_RATE_HZ, stamp_age_s=stamp_age_s, msg_age_s=msg_age_s,
                       setpoint_thrust=_hover_setpoint().thrust if setpoint else None)


@pytest.fixture
def graph(peer, procs):
    ctl = NodeProcess("attitude_controller", params_files=[CONFIG / "attitude_controller.yaml"])
    alloc = NodeProcess("actuator_allocator", params_files=[CONFIG / "actuator_allocator.yaml"])
    procs.extend([ctl.start(), alloc.start()])
    ctl.wait_discoverable(peer, 60)    # the shared 2-core box can be slow to start nodes
    alloc.wait_discoverable(peer, 60)
    acts = peer.collect(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
    esos = peer.collect(EsoState, names.ESO, names.QOS_STREAM)
    sp_pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    yield ctl, alloc, acts, esos, sp_pub
    for p in (ctl, alloc):
        if p.running():
            p.stop_clean(30.0)   # shutdown can take seconds on the loaded shared box


def _first_after(collector, start: int, predicate, timeout: float, what: str) -> int:
    """Index of the first message at or after ``start`` matching ``predicate``."""
    def find():
        for i, m in enumerate(collector.messages[start:], start):
            if predicate(m):
                return i + 1          # +1: index 0 must count as found
        return None
    return wait_until(find, timeout, 0.005, what) - 1


def _hover_setpoint(thrust: float = 15.6) -> AttitudeSetpoint:
    sp = AttitudeSetpoint()
    sp.thrust = thrust
    sp.thrust_mode = AttitudeSetpoint.THRUST_DIRECT
    return sp


def _arm(peer, esos) -> None:
    esos.wait_for(lambda m: m.mode == EsoState.MODE_DISARMED, 10, "controller running")
    resp = wait_until(lambda: (lambda r: r if r.success else None)(
        peer.call(SetBool, names.ARM, SetBool.Request(data=True))), 10, 0.05, "arm accepted")
    assert "armed" in resp.message


def test_arm_refused_without_fresh_state(peer, graph) -> None:
    _, _, acts, _, _ = graph
    resp = peer.call(SetBool, names.ARM, SetBool.Request(data=True))
    assert not resp.success
    assert "no valid state" in resp.message
    acts.wait_count(3)
    assert not any(m.armed for m in acts.messages)
    assert all(m.rotor_speed[0] == 0.0 and m.rotor_speed[1] == 0.0 for m in acts.messages)


def test_arm_accepted_with_state_streaming_and_commands_trace_the_state(peer, graph) -> None:
    _, _, acts, esos, sp_pub = graph
    stream = _stream().start()
    try:
        sp_pub.publish(_hover_setpoint())
        _arm(peer, esos)
        # (a stalled state stream on a loaded box can put the controller in FAILSAFE for a while,
        # whose thrust ramps down: look for a command carrying the setpoint's thrust)
        # source_stamp carries the stamp of the state sample behind each command through
        # wrench -> command. Commands from before the first state step after arming carry their
        # own time instead (no sample behind them yet), so look from the first traced one on.
        def sent(m) -> bool:
            return (m.source_stamp.sec, m.source_stamp.nanosec) in set(list(stream.stamps))

        armed = acts.wait_for(lambda m: m.armed and m.rotor_speed[0] > 500.0
                              and abs(m.thrust_requested - 15.6) < 1e-9 and sent(m), 10,
                              "armed command at hover speed traced to a sent state")
        assert armed.thrust_achieved == pytest.approx(15.6, rel=1e-6)
        i = acts.messages.index(armed)
        later = acts.wait_count(i + 60, 10)[i:i + 60]
        # the source prints a stamp before publishing it; its pipe may be read a moment later
        wait_until(lambda: all(sent(m) for m in later), 5.0, what="every later command traced")
    finally:
        stream.stop()


def test_commands_at_the_idle_rate_on_the_ground_and_one_per_state_plus_ticks_when_armed(
        peer, graph) -> None:
    # The lean schedule, read from the controller's own step counters (control/eso `steps`,
    # `predict_only_steps`; the test's best-effort subscriber may miss samples on a loaded box):
    # disarmed, steps at scheduling.idle_rate_hz (10 Hz) although states stream at 120 Hz;
    # armed, a step for every state and a predict-only tick only when no state came for a 5 ms
    # period - at most one tick per 8.3 ms state interval, where a fixed 200 Hz tick on top of
    # the states would make 200 predict-only steps a second (1.7 per state).
    _, _, acts, esos, sp_pub = graph
    stream = _stream().start()

    def counters_over(seconds: float) -> tuple[float, float]:
        first = esos.wait_for(lambda m: True, 10, "an ESO sample")
        t_first = time.monotonic()
        wait_until(lambda: time.monotonic() - t_first > seconds, seconds + 5, 0.05, "a window")
        last = esos.last()
        dt = (stamp_to_s(last.header.stamp)) - (
            stamp_to_s(first.header.stamp))
        return ((last.steps - first.steps) / dt,
                (last.predict_only_steps - first.predict_only_steps) / dt)

    try:
        esos.wait_count(3, 10)
        esos.clear()
        ground_hz, _ = counters_over(3.0)
        assert 7.0 <= ground_hz <= 13.0, f"{ground_hz:.1f} steps/s on the ground"
        _arm(peer, esos)
        acts.wait_for(lambda m: m.armed, 10, "armed command")
        esos.clear()
        armed_hz, predict_hz = counters_over(3.0)
        measured_hz = armed_hz - predict_hz
        assert 150.0 <= armed_hz <= 260.0, f"{armed_hz:.1f} steps/s armed"
        assert predict_hz <= 1.2 * measured_hz, (
            f"{predict_hz:.0f} predict-only steps/s for {measured_hz:.0f} state steps/s")
    finally:
        peer.call(SetBool, names.ARM, SetBool.Request(data=False))
        stream.stop()


def test_stopping_the_state_stream_enters_failsafe_within_the_configured_frames(peer, graph) -> None:
    _, _, acts, esos, sp_pub = graph
    stream = _stream().start()
    sp_pub.publish(_hover_setpoint())
    _arm(peer, esos)
    acts.wait_for(lambda m: m.armed, 10, "armed command")
    esos.clear()
    stream.stop()
    stopped = stream.last_publish
    fs = esos.wait_for(lambda m: m.mode == EsoState.MODE_FAILSAFE, 5, "FAILSAFE")
    idx = esos.messages.index(fs)
    delay = esos.times[idx] - stopped
    # 3 frames at 120 Hz = 25 ms, plus one 5 ms tick and DDS/scheduling on a loaded box
    assert delay < 0.25, f"FAILSAFE {delay * 1e3:.0f} ms after the last state"
    assert delay > 0.020, f"FAILSAFE after only {delay * 1e3:.0f} ms: not 3 frames"
    # failsafe keeps the rotors turning (level, thrust ramping down) - it is not a cut
    acts.clear()
    acts.wait_for(lambda m: m.armed, 5, "armed commands during FAILSAFE")
    assert fs.reference[0] == 0.0 and fs.reference[1] == 0.0


def test_emergency_stop_zeroes_the_next_rotor_command_and_latches(peer, graph) -> None:
    _, _, acts, esos, sp_pub = graph
    stream = _stream().start()
    try:
        sp_pub.publish(_hover_setpoint())
        _arm(peer, esos)
        acts.wait_for(lambda m: m.armed and m.rotor_speed[0] > 500.0, 10, "spinning rotors")
        n = len(acts.messages)
        assert acts.messages[n - 1].armed
        resp = peer.call(Trigger, names.EMERGENCY_STOP, Trigger.Request())
        t_resp = peer.node.get_clock().now().nanoseconds * 1e-9
        assert resp.success and "latched" in resp.message
        first_zero = _first_after(acts, n, lambda m: not m.armed, 5, "zero command")
        acts.wait_count(first_zero + 20)
        after = acts.messages[first_zero:]
        assert all(not m.armed and m.rotor_speed[0] == 0.0 and m.rotor_speed[1] == 0.0 for m in after)
        # nothing computed after the reply was a non-zero command
        late = [m for m in acts.messages
                if stamp_to_s(m.header.stamp) > t_resp]
        assert late and all(not m.armed for m in late)
        esos.wait_for(lambda m: m.mode == EsoState.MODE_EMERGENCY, 2, "EMERGENCY mode")
        again = peer.call(SetBool, names.ARM, SetBool.Request(data=True))
        assert not again.success and "latched" in again.message
    finally:
        stream.stop()


def test_nan_setpoint_does_not_reach_actuator_commands(peer, graph) -> None:
    _, _, acts, esos, sp_pub = graph
    stream = _stream().start()
    try:
        sp_pub.publish(_hover_setpoint())
        _arm(peer, esos)
        acts.wait_for(lambda m: m.armed, 10, "armed command")
        acts.clear()
        for k in range(30):
            bad = _hover_setpoint(math.nan if k % 2 else 15.6)
            bad.roll = math.inf if k % 3 == 0 else 0.05
            sp_pub.publish(bad)
            time.sleep(0.01)   # paced: a burst can overflow the controller's setpoint queue
        acts.wait_count(60)
        for m in acts.messages:
            values = list(m.rotor_speed) + list(m.vane_angle) + [
                m.thrust_requested, m.thrust_achieved, m.torque_requested.x, m.torque_achieved.x]
            assert all(math.isfinite(v) for v in values), m
        # the vehicle kept flying through the bad setpoints (a zero command from the allocator's
        # watchdog can appear if this shared box stalls a process for > 0.2 s; not a failure)
        assert any(m.armed for m in acts.messages)
        esos.wait_for(lambda m: m.rejected_inputs >= 10, 5, "rejected inputs counted")
    finally:
        stream.stop()


def _set(peer, name: str, value: list[float]) -> object:
    p = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                                  double_array_value=value))
    return peer.call(SetParameters, "/attitude_controller/set_parameters",
                     SetParameters.Request(parameters=[p])).results[0]


def test_bad_parameter_rejected_over_the_parameter_service(peer, graph) -> None:
    r = _set(peer, "ladrc.w_o_rad_s", [5.0, 5.0, 5.0])
    assert not r.successful and "below the controller bandwidth" in r.reason
    r = _set(peer, "ladrc.w_c_rad_s", [-1.0, 10.0, 6.0])
    assert not r.successful and "ladrc.w_c_rad_s" in r.reason
    r = _set(peer, "ladrc.w_c_rad_s", [math.nan, 10.0, 6.0])
    assert not r.successful
    r = _set(peer, "ladrc.w_o_rad_s", [40.0, 40.0, 30.0])
    assert r.successful
    got = peer.call(GetParameters, "/attitude_controller/get_parameters",
                    GetParameters.Request(names=["ladrc.w_o_rad_s", "ladrc.w_c_rad_s"]))
    assert list(got.values[0].double_array_value) == [40.0, 40.0, 30.0]
    assert list(got.values[1].double_array_value) == [10.0, 10.0, 6.0]


def test_killed_controller_makes_the_allocator_zero_the_rotors(peer, graph) -> None:
    ctl, alloc, acts, esos, sp_pub = graph
    stream = _stream().start()
    try:
        sp_pub.publish(_hover_setpoint())
        _arm(peer, esos)
        acts.wait_for(lambda m: m.armed, 10, "armed command")
        n = len(acts.messages)
        ctl.kill9()
        i = _first_after(acts, n, lambda m: not m.armed, 5, "watchdog zero command")
        acts.wait_count(i + 5)        # the watchdog keeps sending zeros
        assert all(not m.armed and m.rotor_speed[0] == 0.0 for m in acts.messages[i:])
        assert alloc.running()
    finally:
        stream.stop()


def _controller_diag(diag, since: int, predicate, timeout: float, what: str) -> dict:
    def find():
        for arr in diag.messages[since:]:
            for st in arr.status:
                if "attitude_controller" in st.name:
                    kv = {v.key: v.value for v in st.values}
                    if predicate(kv):
                        return kv
        return None
    return wait_until(find, timeout, 0.05, what)


def test_sample_age_is_measured_from_the_stamps_and_foreign_clocks_are_counted(peer, graph) -> None:
    # The controller corrects its observer at each sample's capture instant: the age it uses is
    # its ROS clock minus the header stamp. States stamped 20 ms in the past read as ~20 ms old
    # (plus the DDS hop and, on the ground, the wait for the idle tick); stamps 1000 s off (another
    # clock: a host without clock sync, sim time against system time) are counted and the
    # message's own age field (6 ms) is used instead.
    from diagnostic_msgs.msg import DiagnosticArray
    diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    stream = _stream(stamp_age_s=0.020).start()
    try:
        kv = _controller_diag(diag, 0, lambda kv: kv.get("sample_age_p50_ms", "n/a") != "n/a"
                              and kv.get("sample_age_unusable") == "0", 20, "ages in diagnostics")
        assert 19.5 <= float(kv["sample_age_p50_ms"]) <= 45.0, kv
        assert kv["delay_compensation_max_ms"] == "50"
    finally:
        stream.stop()
    # another clock 1000 s ahead (the stamps stay newer than the ones seen so far, so the
    # samples are accepted and the controller can be armed)
    late = _stream(stamp_age_s=-1000.0, msg_age_s=0.006).start()
    try:
        # the controller sees the foreign-clock stream before it is asked to arm on it
        _controller_diag(diag, len(diag.messages),
                         lambda kv: int(kv.get("sample_age_unusable", 0)) >= 5, 20,
                         "the first foreign-clock stamps counted")
        # armed, so that every state is stepped (on the ground the idle tick takes 10 a second):
        # freshness works on the message's age too, so arming is accepted
        _arm(peer, graph[3])
        since = len(diag.messages)
        # the diagnostics' age percentiles cover the last 2000 samples: wait until they are
        # dominated by the foreign-clock stream
        kv = _controller_diag(diag, since, lambda kv: int(kv.get("sample_age_unusable", 0)) >= 1200,
                              40, "foreign-clock stamps counted")
        assert float(kv["sample_age_p50_ms"]) == pytest.approx(6.0, abs=0.01), kv
    finally:
        peer.call(SetBool, names.ARM, SetBool.Request(data=False))
        late.stop()
    ctl = graph[0]
    assert ctl.running()


def test_opt_in_events_executor_runs_the_control_chain(peer, procs) -> None:
    # DUCTOPUS_EXECUTOR=events puts the control nodes on rclpy's C++ events executor (lower
    # per-callback cost; opt-in, see node_util._make_robust_executor): arming, the command
    # stream, the e-stop service and a clean Ctrl-C must all work on it too.
    env = {"DUCTOPUS_EXECUTOR": "events"}
    ctl = NodeProcess("attitude_controller", params_files=[CONFIG / "attitude_controller.yaml"],
                      env=env)
    alloc = NodeProcess("actuator_allocator", params_files=[CONFIG / "actuator_allocator.yaml"],
                        env=env)
    procs.extend([ctl.start(), alloc.start()])
    ctl.wait_discoverable(peer, 60)
    alloc.wait_discoverable(peer, 60)
    acts = peer.collect(ActuatorCommand, names.ACTUATORS, names.QOS_STREAM)
    esos = peer.collect(EsoState, names.ESO, names.QOS_STREAM)
    stream = _stream().start()
    try:
        _arm(peer, esos)
        acts.wait_for(lambda m: m.armed and min(m.rotor_speed) > 100.0, 20, "rotors spinning")
        n0 = len(acts)
        acts.wait_count(n0 + 100, 20)               # the stream keeps flowing
        r = peer.call(Trigger, names.EMERGENCY_STOP, Trigger.Request())
        assert r.success
        acts.wait_for(lambda m: not m.armed and max(m.rotor_speed) == 0.0, 10, "rotors stopped")
    finally:
        stream.stop()
    assert "executor: rclpy EventsExecutor" in ctl.log()
    for p in (ctl, alloc):
        p.stop_clean(30.0)
