"""Ground/vehicle split across two network namespaces joined by a veth link.

vehicle namespace: sim (the airframe, its flight board over MAVLink on the vehicle's loopback, and
                   Motive streaming NatNet onto the link), mavlink_bridge, attitude_controller,
                   actuator_allocator
ground namespace:  mocap_ingest (NatNet from "Motive" across the link), slot_manager, bag_record

DDS discovers across the link through ROS_STATIC_PEERS (each side names the other's address) with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so nothing is multicast and no traffic can leave the two
namespaces this test creates. Cutting the link must put the controller in FAILSAFE (its state
comes from the ground); restoring it must let the operator re-arm.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from ductopus_interfaces.msg import EsoState

from ductopus_ros import names
from harness import CONFIG, NodeProcess

HERE = Path(__file__).resolve().parent
# its nodes run in the namespaces of its own fixture, not through peer/procs (test/conftest.py)
pytestmark = pytest.mark.process


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def two_hosts():
    """Two fresh network namespaces and a veth pair between them; removed afterwards."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.fail("the multi-host test needs root and iproute2 (ip netns); CI runs as root")
    tag = f"{os.getpid() % 10000}"
    veh, gnd = f"dveh{tag}", f"dgnd{tag}"
    subnet = f"10.213.{os.getpid() % 250}"
    hosts = {"vehicle": (veh, f"{subnet}.1", f"dv{tag}"), "ground": (gnd, f"{subnet}.2", f"dg{tag}")}
    for ns, _, _ in hosts.values():
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        ip("netns", "add", ns)
        ip("-n", ns, "link", "set", "lo", "up")
    ip("link", "add", hosts["vehicle"][2], "type", "veth", "peer", "name", hosts["ground"][2])
    for ns, addr, dev in hosts.values():
        ip("link", "set", dev, "netns", ns)
        ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
        ip("-n", ns, "link", "set", dev, "up")
    yield hosts
    for ns, _, _ in hosts.values():
        subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
        pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
        for pid in pids:
            subprocess.run(["kill", "-9", pid], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def in_ns(ns: str, peer_addr: str) -> list[str]:
    env = [f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}", "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST",
           f"ROS_STATIC_PEERS={peer_addr}"]
    return ["ip", "netns", "exec", ns, "env", *env]


class Probe:
    """graph_probe.py running inside a namespace, driven over its stdin/stdout."""

    def __init__(self, prefix: list[str]) -> None:
        self.proc = subprocess.Popen([*prefix, sys.executable, str(HERE / "graph_probe.py")],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def ask(self, line: str) -> dict:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        out = self.proc.stdout.readline()
        assert out, f"probe died on {line!r}"
        return json.loads(out)

    def close(self) -> None:
        try:
            self.ask("quit") if self.proc.poll() is None else None
        except (AssertionError, BrokenPipeError, json.JSONDecodeError):
            pass
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def test_ground_vehicle_split_over_veth_and_link_cut_triggers_then_clears_failsafe(two_hosts, tmp_path):
    veh_ns, veh_addr, veh_dev = two_hosts["vehicle"]
    gnd_ns, gnd_addr, _ = two_hosts["ground"]
    on_vehicle, on_ground = in_ns(veh_ns, gnd_addr), in_ns(gnd_ns, veh_addr)
    # Inside our own namespaces the ports are private, so the real defaults can be used.
    mav_port = 14560
    vehicle = [
        NodeProcess("sim", prefix=on_vehicle, log_dir=tmp_path, params_files=[CONFIG / "sim.yaml"], params={
            "initial.hovering": True, "initial.altitude_m": 1.0,
            "board.mode": "mavlink", "board.connection": f"udpin:127.0.0.1:{mav_port}",
            "natnet.enabled": True, "natnet.bind_address": veh_addr,
            "natnet.command_port": 1510, "natnet.data_port": 1511}),
        NodeProcess("mavlink_bridge", prefix=on_vehicle, log_dir=tmp_path,
                    params_files=[CONFIG / "mavlink_bridge.yaml"],
                    params={"link.connection": f"udpout:127.0.0.1:{mav_port}"}),
        NodeProcess("attitude_controller", prefix=on_vehicle, log_dir=tmp_path,
                    params_files=[CONFIG / "attitude_controller.yaml"]),
        NodeProcess("actuator_allocator", prefix=on_vehicle, log_dir=tmp_path,
                    params_files=[CONFIG / "actuator_allocator.yaml"]),
    ]
    bag = tmp_path / "ground_bag"
    ground = [
        NodeProcess("mocap_ingest", prefix=on_ground, log_dir=tmp_path,
                    params_files=[CONFIG / "mocap_ingest.yaml"], params={
                        "source": "natnet", "natnet.server_address": veh_addr,
                        "natnet.command_port": 1510, "natnet.local_interface": gnd_addr}),
        NodeProcess("slot_manager", prefix=on_ground, log_dir=tmp_path,
                    params_files=[CONFIG / "slot_manager.yaml"]),
        NodeProcess("bag_record", prefix=on_ground, vehicle_params=False, log_dir=tmp_path,
                    args=["-o", str(bag), names.STATE, names.ESO, names.ACTUATORS]),
    ]
    started = []
    probe = None
    try:
        for n in vehicle + ground:
            started.append(n.start())
        probe = Probe(on_vehicle)
        # state crosses from the ground (mocap_ingest) to the vehicle (controller side)
        r = probe.ask("wait_state 40")
        assert r["ok"], "no fresh state reached the vehicle namespace from the ground:\n" + "\n".join(
            n.log()[-1500:] for n in started)
        r = probe.ask("arm 10")
        assert r["ok"], f"arm refused across the link: {r}"
        assert probe.ask(f"wait_mode {EsoState.MODE_ARMED} 5")["ok"]
        # steady streaming: 120 Hz state across the link from the ground, the controller on board
        rates = probe.ask("watch 2.0")
        assert rates["state_hz"] > 60 and rates["eso_hz"] > 50, rates

        ip("-n", veh_ns, "link", "set", veh_dev, "down")          # cut the ground/vehicle link
        r = probe.ask(f"wait_mode {EsoState.MODE_FAILSAFE} 5")
        assert r["ok"], f"no FAILSAFE after the link was cut: {r}"
        # 3 frames at 120 Hz is 25 ms; allow for DDS/scheduling on a loaded 2-core machine
        assert r["t"] < 1.0, f"FAILSAFE took {r['t']:.3f} s"
        # latched: it stays in failsafe (or has disarmed) while the link is down
        assert probe.ask(f"wait_mode {EsoState.MODE_ARMED} 0.5")["ok"] is False

        ip("-n", veh_ns, "link", "set", veh_dev, "up")            # restore it
        assert probe.ask("wait_state 30")["ok"], "state did not resume after the link came back"
        r = probe.ask("arm 10")
        assert r["ok"], f"re-arm after the link came back was refused: {r}"
        assert probe.ask(f"wait_mode {EsoState.MODE_ARMED} 5")["ok"]
        # steady streaming again after the restore (and the ground recorder, whose discovery of
        # mocap_ingest's publisher took up to ~2 s in loaded runs, has it in the bag by now)
        rates = probe.ask("watch 2.0")
        assert rates["state_hz"] > 60 and rates["eso_hz"] > 50, rates
    finally:
        if probe:
            probe.close()
        for n in reversed(started):
            n.stop()
    # the ground recorder saw the vehicle's topics across the link
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    # 2 s of steady flight after the restore at least (the first 2 s may fall before the recorder
    # has discovered a publisher)
    assert counts.get("/" + names.ESO, 0) > 100, counts
    assert counts.get("/" + names.STATE, 0) > 60, counts
