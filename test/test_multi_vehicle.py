"""Two vehicles in one sim, each graph in its own namespace, with no cross-talk.

One `sim` process hosts both airframes (``--vehicles ductopus1 ductopus2``: one simulator node per
namespace under one executor); each namespace runs its own mocap_ingest (ROS pose input),
attitude_controller, actuator_allocator and slot_manager, exactly as a single vehicle would with
``-r __ns:=/ductopusN``. Arming, magnetising and loading one vehicle must leave the other as it was.
"""
from __future__ import annotations

import math

import pytest
import yaml
from ductopus_interfaces.msg import ActuatorCommand, AttitudeState, EsoState, SlotArray
from ductopus_interfaces.srv import AttachLoad
from ductopus_interfaces.srv import SetSlot as SetSlotSrv
from std_srvs.srv import SetBool

from ductopus_ros import names
from harness import CONFIG, NodeProcess, wait_until

VEHICLES = ("ductopus1", "ductopus2")


def topic(ns: str, name: str) -> str:
    return f"/{ns}/{name}"


def test_two_namespaced_vehicles_in_one_sim_do_not_cross_talk(peer, procs, tmp_path):
    # per-vehicle sim parameters: two hovering airframes 2 m apart
    sim_params = tmp_path / "fleet.yaml"
    sim_params.write_text(yaml.safe_dump({
        f"/{ns}/sim": {"ros__parameters": {"initial": {"hovering": True, "altitude_m": 1.0,
                                                          "east_m": 2.0 * i}}}
        for i, ns in enumerate(VEHICLES)}))
    procs.append(NodeProcess("sim", args=["--vehicles", *VEHICLES], log_dir=tmp_path,
                             params_files=[CONFIG / "sim.yaml", sim_params]).start())
    for ns in VEHICLES:
        procs += [
            NodeProcess("mocap_ingest", namespace=ns, log_dir=tmp_path,
                        params_files=[CONFIG / "mocap_ingest.yaml"], params={"source": "topic"}).start(),
            NodeProcess("attitude_controller", namespace=ns,
                        params_files=[CONFIG / "attitude_controller.yaml"]).start(),
            NodeProcess("actuator_allocator", namespace=ns,
                        params_files=[CONFIG / "actuator_allocator.yaml"]).start(),
            NodeProcess("slot_manager", namespace=ns, params_files=[CONFIG / "slot_manager.yaml"],
                        params={"state_file": str(tmp_path / f"{ns}-slots.json")}).start(),
        ]
    for n in procs[1:]:
        n.wait_discoverable(peer, 40.0)
    state = {ns: peer.collect(AttitudeState, topic(ns, names.STATE), names.QOS_STREAM) for ns in VEHICLES}
    eso = {ns: peer.collect(EsoState, topic(ns, names.ESO), names.QOS_STREAM) for ns in VEHICLES}
    act = {ns: peer.collect(ActuatorCommand, topic(ns, names.ACTUATORS), names.QOS_STREAM) for ns in VEHICLES}
    slots = {ns: peer.collect(SlotArray, topic(ns, names.SLOT_STATE), names.QOS_LATCHED) for ns in VEHICLES}
    loads = {ns: peer.collect(SlotArray, topic(ns, names.SIM_LOADS), names.QOS_LATCHED) for ns in VEHICLES}

    # each vehicle's state comes from its own airframe: 2 m apart in east
    for ns in VEHICLES:
        state[ns].wait_for(lambda m: m.tracking_valid and not m.stale, 40.0, f"fresh state of {ns}")
    east = {ns: state[ns].last().position.y for ns in VEHICLES}
    assert east["ductopus2"] - east["ductopus1"] == pytest.approx(2.0, abs=0.05), east

    # arm vehicle 1 only (a request the controller refuses because ten processes on two cores
    # held up its state for a moment is asked again, as an operator would)
    answers = []

    def armed() -> bool:
        answers.append(peer.call(SetBool, topic("ductopus1", names.ARM), SetBool.Request(data=True),
                                 timeout=20.0))
        return answers[-1].success

    wait_until(armed, 20.0, 0.2, "ductopus1 arm accepted")
    assert all("stale" in a.message for a in answers[:-1]), [a.message for a in answers]
    eso["ductopus1"].wait_for(lambda m: m.mode == EsoState.MODE_ARMED, 20.0, "ductopus1 ARMED")
    act["ductopus1"].wait_for(lambda m: m.armed and min(m.rotor_speed) > 100.0, 20.0, "ductopus1 rotors")
    eso["ductopus2"].clear()
    act["ductopus2"].clear()
    m2 = eso["ductopus2"].wait_count(20, 20.0)
    assert all(m.mode == EsoState.MODE_DISARMED for m in m2)
    assert all(not m.armed and max(m.rotor_speed) == 0.0 for m in act["ductopus2"].wait_count(20, 20.0))

    # magnetise and load slot 1 of vehicle 1 only
    req = SetSlotSrv.Request(slot=1, action=SetSlotSrv.Request.MAGNETISE, declared_mass=0.025)
    r = peer.call(SetSlotSrv, topic("ductopus1", names.SLOT_SET), req, timeout=20.0)
    assert r.success, r.message
    a = peer.call(AttachLoad, topic("ductopus1", names.SIM_ATTACH_LOAD),
                  AttachLoad.Request(slots=[1], mass=0.025), timeout=10.0)
    assert a.success, a.message
    loads["ductopus1"].wait_for(lambda m: m.total_load == pytest.approx(0.025, abs=1e-6),
                                20.0, "25 g on ductopus1 in the sim")
    # vehicle 2: no magnet on, no load, and a load handed to it falls (its slot is not magnetised)
    s2 = slots["ductopus2"].wait_count(1, 10.0)[-1]
    assert all(s.duty == 0.0 for s in s2.slots) and s2.total_load == 0.0
    a2 = peer.call(AttachLoad, topic("ductopus2", names.SIM_ATTACH_LOAD),
                   AttachLoad.Request(slots=[1], mass=0.025), timeout=10.0)
    assert not a2.success and "magnetised" in a2.message
    s1 = slots["ductopus1"].wait_for(lambda m: m.slots[0].duty > 0.0, 20.0, "slot 1 of ductopus1 on")
    assert all(s.duty == 0.0 for s in s1.slots[1:])
    # the names exist once per namespace and nowhere else
    topics = {t for t, _ in peer.node.get_topic_names_and_types()}
    for name in (names.STATE, names.ESO, names.ACTUATORS, names.SLOT_STATE, names.MAGNETS, names.MOCAP_POSE):
        assert "/" + name not in topics, f"/{name} leaked into the root namespace"
        assert all(topic(ns, name) in topics for ns in VEHICLES)
    # the armed vehicle keeps its attitude with the load while the other one stays put
    ok = state["ductopus1"].wait_for(
        lambda m: abs(m.roll) < math.radians(5) and abs(m.pitch) < math.radians(5),
        20.0, "ductopus1 level")
    assert ok
    for n in procs:
        n.stop_clean()
