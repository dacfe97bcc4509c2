"""Process tests of the installed `slot_manager` over DDS.

Part 1 runs the slot manager alone; the test plays the flight board (a stand-in that reports the
duties it was commanded, as the real board does through the MAVLink bridge) and the controller's
ESO. Part 2 (further down) runs it with the `sim` and the control nodes.
"""
from __future__ import annotations

import math
import threading

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import BoardStatus, EsoState, MagnetCommand, SlotArray, SlotState
from ductopus_interfaces.srv import SetSlot
from std_srvs.srv import Trigger

from ductopus_ros import names
from ductopus_ros.core.payload.attachment import load_torque_frd
from ductopus_ros.core.util.params import SlotParams
from ductopus_ros.core.util.stamps import stamp_to_s
from harness import CONFIG, NodeProcess, wait_until

SM_CONFIG = CONFIG / "slot_manager.yaml"


def slot_manager(tmp_path, name: str = "slot_manager", **params) -> NodeProcess:
    p = {"state_file": str(tmp_path / "slots.json"), "adoption_min_wait_s": 0.3,
         "adoption_timeout_s": 1.5}
    p.update(params)
    return NodeProcess("slot_manager", name=name if name != "slot_manager" else None,
                       params=p, params_files=[SM_CONFIG], log_dir=tmp_path)


def set_slot(peer, slot: int, action: int = SetSlot.Request.MAGNETISE, mass: float = 0.0,
             paired: int = 0, force: bool = False) -> SetSlot.Response:
    return peer.call(SetSlot, names.SLOT_SET, SetSlot.Request(
        slot=slot, action=action, declared_mass=mass, paired_slot=paired, force=force))


class EchoBoard:
    """Stand-in for the flight board: reports the last commanded duties at 20 Hz."""

    def __init__(self, peer, initial=(0.0,) * 8, link_up: bool = True) -> None:
        self.duty = list(initial)
        self.link_up = link_up
        self.enabled = True
        self._lock = threading.Lock()
        self.pub = peer.publisher(BoardStatus, names.BOARD_STATUS, names.QOS_STREAM)
        self.sub = peer.node.create_subscription(MagnetCommand, names.MAGNETS, self._on_cmd,
                                                 names.QOS_LATCHED)
        self.timer = peer.node.create_timer(0.05, self._report)

    def _on_cmd(self, msg: MagnetCommand) -> None:
        with self._lock:
            if self.link_up:
                self.duty = [float(d) for d in msg.duty]

    def _report(self) -> None:
        if not self.enabled:
            return
        with self._lock:
            msg = BoardStatus(link_up=self.link_up)
            msg.magnet_duty_reported = [float(d) if self.link_up else math.nan for d in self.duty]
        self.pub.publish(msg)


def slot(msg: SlotArray, k: int) -> SlotState:
    return msg.slots[k - 1]


def magnet_on(msg: SlotArray, k: int) -> bool:
    return slot(msg, k).magnet in (SlotState.MAGNET_PULL_IN, SlotState.MAGNET_HOLD)


# ---- part 1: the slot manager alone -------------------------------------------------------------

def test_services_answer_with_reasons_and_state_is_latched(peer, procs, tmp_path):
    board = EchoBoard(peer)
    sm = slot_manager(tmp_path).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "the adoption event")
    r = set_slot(peer, 1, mass=0.025)
    assert r.success, r.message
    assert r.suggested_slot == 5
    assert r.predicted_vane_authority_used == pytest.approx(0.025 * 9.81 * 0.175 / 0.12, rel=0.01)
    refused = set_slot(peer, 2, mass=0.080)
    assert not refused.success
    assert "slot 2 holds at most 60.0 g" in refused.message and "20.0 g over" in refused.message
    for bad, needle in [(dict(slot=9), "slot 9 does not exist"),
                        (dict(slot=0), "slot 0 does not exist"),
                        (dict(slot=3, mass=math.nan), "not a mass"),
                        (dict(slot=3, mass=-0.02), "not a mass"),
                        (dict(slot=3, mass=0.02, paired=5), "not adjacent"),
                        (dict(slot=1, mass=0.02), "already magnetised"),
                        (dict(slot=4, action=SetSlot.Request.RELEASE), "nothing to release")]:
        reply = set_slot(peer, **bad)
        assert not reply.success and needle in reply.message, (bad, reply.message)
    assert set_slot(peer, 5, mass=0.030).success
    # A late joiner gets the latched state and the latched magnet command.
    late_state = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    late_mag = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    st = late_state.wait_for(lambda m: magnet_on(m, 5), 5.0, "slot 5 on")
    assert len(st.slots) == 8 and [s.slot for s in st.slots] == list(range(1, 9))
    assert slot(st, 1).declared_mass == pytest.approx(0.025)
    assert slot(st, 1).capacity == pytest.approx(0.060, abs=0.001)
    assert slot(st, 3).azimuth == pytest.approx(math.pi / 2)
    assert st.total_load == pytest.approx(0.055)
    assert st.load_torque.y == pytest.approx(+0.005 * 9.81 * 0.175, rel=0.01)  # tail-heavy by 5 g
    assert st.suggested_slot in (2, 8)  # diagonal: the nominal 25 g splits over both axes
    mag = late_mag.wait_count(1, 5.0)[-1]
    assert mag.duty[0] == pytest.approx(1.0) and mag.duty[4] == pytest.approx(1.0)
    assert sum(mag.duty) == pytest.approx(2.0)
    wait_until(lambda: board.duty[0] == 1.0 and board.duty[4] == 1.0, 5.0, what="board echo")
    ra = peer.call(Trigger, names.SLOT_RELEASE_ALL, Trigger.Request())
    assert ra.success and "released slots 1, 5" in ra.message
    late_mag.wait_for(lambda m: sum(m.duty) == 0.0, 5.0, "all duties zero")
    # Run-time parameters: a bad value is rejected with the reason, a good one applies.
    bad = set_params(peer, max_vane_authority_fraction=1.5)
    assert not bad.successful and "max_vane_authority_fraction = 1.5" in bad.reason
    good = set_params(peer, hold_duty=0.5)
    assert good.successful, good.reason
    st = late_state.wait_for(lambda m: abs(slot(m, 1).capacity - 0.030) < 0.001, 5.0,
                             "capacity at half hold duty")
    r = set_slot(peer, 1, mass=0.040)
    assert not r.success and "slot 1 holds at most 30.0 g (one magnet at 50 % hold duty)" in r.message
    sm.stop_clean()


def set_params(peer, **values):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request(parameters=[
        Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v))
        for k, v in values.items()])
    return peer.call(SetParameters, "/slot_manager/set_parameters", req).results[0]


def test_kill9_and_restart_adopts_from_the_board_and_never_releases(peer, procs, tmp_path):
    board = EchoBoard(peer)
    sm = slot_manager(tmp_path).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption")
    assert set_slot(peer, 1, mass=0.025).success
    assert set_slot(peer, 5, mass=0.090, paired=6, force=True).success
    wait_until(lambda: board.duty[:6] == [1.0, 0.0, 0.0, 0.0, 1.0, 1.0], 5.0, what="board on")
    mags = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    mags.wait_count(1)
    sm.kill9()
    mags.clear()
    states.clear()
    # After a kill -9, Fast DDS here takes up to ~3 s to match the new process with the peer,
    # so the restarted manager gets a longer adoption window than the 1.5 s of the others.
    sm2 = slot_manager(tmp_path, adoption_timeout_s=8.0).start()
    procs.append(sm2)
    st = states.wait_for(lambda m: "adopted" in m.last_event, 12.0, "adoption after restart")
    assert "board" in st.last_event and "state file" in st.last_event
    assert [s.slot for s in st.slots if magnet_on(st, s.slot)] == [1, 5, 6]
    assert slot(st, 1).declared_mass == pytest.approx(0.025)
    assert slot(st, 5).paired_slot == 6 and slot(st, 6).paired_slot == 5
    assert st.total_load == pytest.approx(0.115)
    first = mags.wait_count(1, 5.0)[0]
    assert list(first.duty[:6]) == [1.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    # Held slots never saw a zero duty, the board never switched them off.
    r = set_slot(peer, 2, mass=0.010)
    assert r.success, r.message
    mags.wait_for(lambda m: m.duty[1] > 0, 5.0, "slot 2 on")
    assert all(m.duty[0] > 0 and m.duty[4] > 0 and m.duty[5] > 0 for m in mags.messages)
    assert board.duty[0] == 1.0 and board.duty[4] == 1.0
    sm2.stop_clean()


def test_restart_without_board_keeps_the_state_file_magnets_on(peer, procs, tmp_path):
    board = EchoBoard(peer)
    sm = slot_manager(tmp_path).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption")
    assert set_slot(peer, 3, mass=0.045).success
    wait_until(lambda: board.duty[2] == 1.0, 5.0, what="board on")
    board.enabled = False  # the bridge is down
    sm.kill9()
    mags = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    states.clear()
    sm2 = slot_manager(tmp_path).start()
    procs.append(sm2)
    st = states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption by timeout")
    assert "adoption timeout" in st.last_event and "state file" in st.last_event
    assert magnet_on(st, 3) and slot(st, 3).declared_mass == pytest.approx(0.045)
    m = mags.wait_count(1, 5.0)[0]
    assert m.duty[2] == pytest.approx(1.0)
    sm2.stop_clean()


def test_standby_instance_adopts_the_latched_state_of_a_running_one(peer, procs, tmp_path):
    # No board, no state file: the only source is the latched slots/state and slots/magnets
    # that instance A still serves when instance B starts.
    a = slot_manager(tmp_path, name="slot_manager", state_file="none").start()
    procs.append(a)
    a.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "A adopted")
    assert set_slot(peer, 2, mass=0.035).success
    states.wait_for(lambda m: magnet_on(m, 2), 5.0, "A holds slot 2")
    states.clear()
    b = slot_manager(tmp_path / "b", name="slot_manager_b", state_file="none",
                     adoption_timeout_s=8.0).start()
    procs.append(b)
    st = states.wait_for(lambda m: "previous instance" in m.last_event, 12.0, "B adopted")
    assert magnet_on(st, 2) and slot(st, 2).declared_mass == pytest.approx(0.035)
    assert not any(magnet_on(st, k) for k in (1, 3, 4, 5, 6, 7, 8))
    a.kill9()
    mags = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    m = mags.wait_count(1, 5.0)[-1]  # B's latched command
    assert m.duty[1] == pytest.approx(1.0)
    b.stop_clean()


def test_an_old_latched_state_of_a_gone_instance_is_not_adopted(peer, procs, tmp_path):
    # A latched slots/state stamped a minute ago (the last word of an instance that is gone: a
    # DDS reader can still be handed a killed writer's latched sample) must not be adopted as a
    # running previous instance: counted in /diagnostics, and with no board and no state file
    # the slots stay unknown until the adoption timeout.
    from rclpy.time import Duration
    stale = SlotArray()
    stale.header.stamp = (peer.node.get_clock().now() - Duration(seconds=60)).to_msg()
    for k in range(1, 9):
        st = SlotState(slot=k)
        if k == 2:
            st.magnet, st.declared_mass, st.load = SlotState.MAGNET_HOLD, 0.035, SlotState.LOAD_ATTACHED
        stale.slots.append(st)
    pub = peer.publisher(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    pub.publish(stale)
    diags = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    sm = slot_manager(tmp_path, state_file="none", adoption_timeout_s=2.0).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    st = states.wait_for(lambda m: "adopted" in m.last_event, 15.0, "adoption")
    assert "previous instance" not in st.last_event, st.last_event
    assert "adoption timeout" in st.last_event and not magnet_on(st, 2), st.last_event

    def ignored():
        for arr in diags.messages:
            for d in arr.status:
                kv = {v.key: v.value for v in d.values}
                if int(kv.get("stale_previous_ignored", 0)) >= 1:
                    return kv
        return None
    wait_until(ignored, 10.0, 0.05, "the old latched state counted as ignored")
    assert "ignoring a latched slots/state" in sm.log()
    sm.stop_clean()


def test_nothing_is_published_on_the_magnets_while_nothing_is_known(peer, procs, tmp_path):
    sm = slot_manager(tmp_path, adoption_timeout_s=1.0).start()
    procs.append(sm)
    mags = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    st = states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption by timeout")
    assert "unknown" in st.last_event
    states.clear()
    states.wait_count(1, 5.0)  # one more low-rate state: well after adoption
    assert len(mags) == 0
    # The board comes up and reports slot 7 ON: adopted and kept ON, others OFF.
    board = EchoBoard(peer, initial=(0.0,) * 6 + (1.0, 0.0))
    st = states.wait_for(lambda m: magnet_on(m, 7), 5.0, "slot 7 adopted from the board")
    m = mags.wait_count(1, 5.0)[0]
    assert list(m.duty) == [0.0] * 6 + [1.0, 0.0]
    assert board.duty[6] == 1.0
    sm.stop_clean()


def test_emergency_and_link_loss_do_not_release(peer, procs, tmp_path):
    board = EchoBoard(peer)
    sm = slot_manager(tmp_path).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    diags = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption")
    assert set_slot(peer, 4, mass=0.030).success
    mags = peer.collect(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
    mags.wait_for(lambda m: m.duty[3] == 1.0, 5.0, "slot 4 on")
    eso = peer.publisher(EsoState, names.ESO, names.QOS_STREAM)
    for _ in range(20):
        eso.publish(EsoState(mode=EsoState.MODE_EMERGENCY))
    board.link_up = False
    diags.wait_for(lambda d: any("slot_manager" in s.name and s.level == b"\x01"
                                 and "link" in s.message for s in d.status), 10.0,
                   "a link-loss WARN")
    st = states.last()
    assert magnet_on(st, 4)
    assert all(m.duty[3] == 1.0 for m in mags.messages)
    sm.stop_clean()


def test_eso_step_gives_mass_and_slot_and_a_drop_raises_a_warning(peer, procs, tmp_path):
    """Synthetic 100 Hz ESO (the controller's topic, stand-in): a 45 g load on slot 3, then it
    slips off with the magnet still on."""
    EchoBoard(peer)
    sm = slot_manager(tmp_path).start()
    procs.append(sm)
    sm.wait_discoverable(peer, 40.0)
    states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    diags = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
    states.wait_for(lambda m: "adopted" in m.last_event, 10.0, "adoption")
    assert set_slot(peer, 3, mass=0.040).success
    pub = peer.publisher(EsoState, names.ESO, names.QOS_STREAM)
    base = [0.002, -0.001]
    torque = list(base)
    sent = [0]
    lock = threading.Lock()

    def tick() -> None:
        msg = EsoState(mode=EsoState.MODE_ARMED)
        msg.header.stamp = peer.node.get_clock().now().to_msg()
        with lock:
            msg.disturbance_torque = [torque[0], torque[1], 0.0]
            sent[0] += 1
        pub.publish(msg)

    timer = peer.node.create_timer(0.01, tick)
    try:
        # 1 s of the base torque for the baseline (settle time 0.4 s), then the load.
        wait_until(lambda: sent[0] >= 100, 10.0, what="100 ESO samples")
        tau = load_torque_frd(0.045, (3,), SlotParams())
        with lock:
            torque[:] = [base[0] + tau[0], base[1] + tau[1]]
        st = states.wait_for(lambda m: slot(m, 3).load == SlotState.LOAD_ATTACHED, 10.0,
                             "slot 3 attached")
        assert slot(st, 3).estimated_mass == pytest.approx(0.045, rel=0.1)
        assert slot(st, 3).declared_mass == pytest.approx(0.040)
        assert "slot 3" in st.last_event
        with lock:
            torque[:] = base
        st = states.wait_for(lambda m: slot(m, 3).load == SlotState.LOAD_DROPPED, 10.0,
                             "slot 3 dropped")
        assert magnet_on(st, 3) and slot(st, 3).duty == pytest.approx(1.0)
        assert "UNEXPECTED DROP" in st.last_event
        diags.wait_for(lambda d: any(s.level == b"\x01" and "slot 3" in s.message
                                     for s in d.status), 5.0, "a drop WARN")
    finally:
        peer.node.destroy_timer(timer)
    sm.stop_clean()


def test_bad_parameter_exits_with_a_clear_message(tmp_path):
    sm = slot_manager(tmp_path, hold_duty=0.9, pull_in_duty=0.5).start()
    code = sm.popen.wait(20)
    assert code == 2
    assert "hold_duty = 0.9: expected <= pull_in_duty = 0.5" in sm.log()


# ---- part 2: with the sim and the control nodes ---------------------------------------------------

class Flight:
    """sim (hovering at 1 m, truth on `state`, board stand-in) + attitude_controller +
    actuator_allocator + slot_manager, armed, altitude hold at 1 m from a 50 Hz setpoint."""

    ALTITUDE_M = 1.0

    def __init__(self, peer, procs, tmp_path) -> None:
        from ductopus_interfaces.msg import AttitudeSetpoint
        from std_srvs.srv import SetBool

        self.peer = peer
        self.procs = procs
        self.tmp_path = tmp_path
        # Lockstep on simulated time (/clock): the loop stays closed however loaded the machine is.
        sim_time = {"use_sim_time": True}
        self.sim = NodeProcess("sim", params_files=[CONFIG / "sim.yaml"], log_dir=tmp_path, params={
            "initial.hovering": True, "initial.altitude_m": self.ALTITUDE_M, "publish_state": True,
            "lockstep": True, "clock.publish": True})
        self.ctl = NodeProcess("attitude_controller", params_files=[CONFIG / "attitude_controller.yaml"],
                               log_dir=tmp_path, params=sim_time)
        self.alloc = NodeProcess("actuator_allocator", params_files=[CONFIG / "actuator_allocator.yaml"],
                                 log_dir=tmp_path, params=sim_time)
        self.sm = slot_manager(tmp_path, **sim_time)
        self.eso = peer.collect(EsoState, names.ESO, names.QOS_STREAM)
        self.loads = peer.collect(SlotArray, names.SIM_LOADS, names.QOS_LATCHED)
        self.states = peer.collect(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
        for p in (self.sim, self.ctl, self.alloc, self.sm):
            procs.append(p.start())
        for p in (self.sim, self.ctl, self.alloc, self.sm):
            p.wait_discoverable(peer, 40.0)
        sp_pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)

        def setpoint() -> None:
            sp = AttitudeSetpoint(thrust_mode=AttitudeSetpoint.THRUST_ALTITUDE,
                                  altitude=self.ALTITUDE_M, thrust=1.59 * 9.81)
            sp.header.stamp = peer.node.get_clock().now().to_msg()
            sp_pub.publish(sp)

        self.sp_timer = peer.node.create_timer(0.02, setpoint)
        self.states.wait_for(lambda m: "adopted" in m.last_event, 15.0, "slot manager adopted")

        def arm() -> bool:
            r = peer.call(SetBool, names.ARM, SetBool.Request(data=True))
            return r.success
        wait_until(arm, 20.0, 0.2, "the controller to arm")
        self.eso.wait_for(lambda m: m.mode == EsoState.MODE_ARMED, 5.0, "ARMED on control/eso")
        self.wait_sim(2.0, timeout=120.0)  # the start-up transient of the altitude hold settles

    def wait_sim(self, seconds: float, timeout: float = 60.0) -> None:
        """Wait until ``seconds`` of simulated time passed (the lockstep sim may run slower)."""
        start = self.sim_time()
        wait_until(lambda: self.sim_time() >= start + seconds, timeout, 0.02,
                   f"{seconds} s of simulated time")

    def sim_time(self) -> float:
        """The newest ESO stamp: the controller stamps with the state's (simulated) time."""
        m = self.eso.last()
        return stamp_to_s(m.header.stamp)

    def attach(self, slots, mass: float):
        from ductopus_interfaces.srv import AttachLoad

        t0 = self.sim_time()
        r = self.peer.call(AttachLoad, names.SIM_ATTACH_LOAD, AttachLoad.Request(slots=slots, mass=mass))
        return r, t0

    def check_log(self) -> None:
        for p in (self.sim, self.ctl, self.alloc):
            assert "Traceback" not in p.log(), p.log()[-3000:]


def sim_slot_held(msg: SlotArray, k: int) -> bool:
    return slot(msg, k).load == SlotState.LOAD_ATTACHED


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One flying node graph shared by the flight tests (starting it is the expensive part)."""
    from harness import RosPeer

    peer = RosPeer("test_peer_flight")
    procs: list[NodeProcess] = []
    try:
        yield Flight(peer, procs, tmp_path_factory.mktemp("flight"))
    finally:
        for p in procs:
            if p.running():
                p.stop()
        peer.close()


def test_flight_25g_on_slot_1_estimated_then_released_and_80g_refused(flight):
    f = flight
    peer = f.peer
    assert set_slot(peer, 1).success  # no mass declared: the ESO must tell
    f.loads.wait_for(lambda m: slot(m, 1).duty > 0.5, 5.0, "sim sees slot 1 magnetised")
    r, t0 = f.attach([1], 0.025)
    assert r.success, r.message
    f.loads.wait_for(lambda m: sim_slot_held(m, 1), 5.0, "sim holds the 25 g load")
    st = f.states.wait_for(lambda m: slot(m, 1).load == SlotState.LOAD_ATTACHED, 30.0,
                           "the slot manager to see the load")
    t_seen = f.sim_time() - t0
    est = slot(st, 1).estimated_mass
    print(f"25 g on slot 1: estimated {est * 1e3:.1f} g after {t_seen:.2f} s of simulated time; "
          f"event: {st.last_event}")
    assert est == pytest.approx(0.025, rel=0.20)
    assert t_seen < 10.0
    assert not any(slot(st, k).load == SlotState.LOAD_ATTACHED for k in range(2, 9))
    # 80 g on one slot: refused with the reason.
    r80 = set_slot(peer, 3, mass=0.080)
    assert not r80.success and "slot 3 holds at most 60.0 g" in r80.message
    # Release: the sim's load falls.
    rel = set_slot(peer, 1, action=SetSlot.Request.RELEASE)
    assert rel.success, rel.message
    f.loads.wait_for(lambda m: not sim_slot_held(m, 1) and slot(m, 1).duty == 0.0, 5.0,
                     "the load to fall in the sim")
    f.check_log()


def test_flight_kill9_while_holding_loads_no_load_falls_and_state_matches_sim(flight):
    f = flight
    peer = f.peer
    assert set_slot(peer, 2, mass=0.035).success
    assert set_slot(peer, 6, mass=0.030).success
    f.loads.wait_for(lambda m: slot(m, 2).duty > 0.5 and slot(m, 6).duty > 0.5, 5.0, "magnets on")
    for slots, mass in (([2], 0.035), ([6], 0.030)):
        r, _ = f.attach(slots, mass)
        assert r.success, r.message
    f.loads.wait_for(lambda m: sim_slot_held(m, 2) and sim_slot_held(m, 6), 5.0, "sim holds both")
    f.sm.kill9()
    f.states.clear()
    f.loads.clear()
    sm2 = slot_manager(f.tmp_path, adoption_timeout_s=8.0, use_sim_time=True).start()
    f.procs.append(sm2)
    st = f.states.wait_for(lambda m: "adopted" in m.last_event, 15.0, "the restarted manager")
    f.loads.wait_count(1, 10.0)  # the sim got the restarted manager's magnet command
    # Fly on with the restarted manager: a magnet that went off would drop its load within the
    # field decay (magnet.release_decay_s = 0.05 s) plus one step.
    f.wait_sim(0.3, timeout=120.0)
    sim_now = f.loads.last()
    assert sim_slot_held(sim_now, 2) and sim_slot_held(sim_now, 6), sim_now.last_event
    # (the sim's latched loads keep their last event: the previous test's release of slot 1
    # can show up again as "25 g load fell from slot 1"; this test is about slots 2 and 6)
    assert not [m.last_event for m in f.loads.messages if "fell" in m.last_event
                and ("slot 2" in m.last_event or "slot 6" in m.last_event)]
    for k in range(1, 9):
        assert magnet_on(st, k) == (slot(sim_now, k).duty > 0.5), k
        if sim_slot_held(sim_now, k):
            assert slot(st, k).declared_mass == pytest.approx(slot(sim_now, k).declared_mass)
    assert st.total_load == pytest.approx(sim_now.total_load)
    assert st.load_torque.x == pytest.approx(sim_now.load_torque.x, abs=1e-6)
    assert st.load_torque.y == pytest.approx(sim_now.load_torque.y, abs=1e-6)
    f.check_log()
    sm2.stop_clean()
