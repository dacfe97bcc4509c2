"""ductopus_interfaces: every type builds, round-trips through CDR intact, and crosses processes intact."""
from __future__ import annotations

import random
import subprocess

import ductopus_interfaces.msg as M
import ductopus_interfaces.srv as S
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from ductopus_ros import names
from harness import ROOT, NodeProcess
from msg_fill import as_plain, differences, fill

MSG_TYPES = [M.AttitudeState, M.AttitudeSetpoint, M.EsoState, M.ActuatorCommand, M.SlotState,
             M.SlotArray, M.MagnetCommand, M.BoardStatus]
SRV_PARTS = [S.SetSlot.Request, S.SetSlot.Response, S.AttachLoad.Request, S.AttachLoad.Response]


def test_colcon_lists_both_packages():
    out = subprocess.run(["colcon", "list", "--base-paths", ".", "msg_defs"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    listed = {line.split()[0]: line.split()[2] for line in out.splitlines() if line.strip()}
    assert listed == {"ductopus_ros": "(ros.ament_python)", "ductopus_interfaces": "(ros.ament_cmake)"}


@pytest.mark.parametrize("cls", MSG_TYPES + SRV_PARTS, ids=lambda c: c.__qualname__)
def test_every_field_round_trips_through_cdr(cls):
    for seed in range(5):
        msg = fill(cls(), random.Random(seed))
        back = deserialize_message(serialize_message(msg), cls)
        assert differences(as_plain(msg), as_plain(back)) == []


def test_enum_constants_are_distinct_and_documented():
    eso = M.EsoState
    modes = [eso.MODE_DISARMED, eso.MODE_ARMED, eso.MODE_FAILSAFE, eso.MODE_EMERGENCY]
    assert modes == [0, 1, 2, 3]
    slot = M.SlotState
    assert len({slot.MAGNET_OFF, slot.MAGNET_PULL_IN, slot.MAGNET_HOLD, slot.MAGNET_FAULT}) == 4
    assert len({slot.LOAD_NONE, slot.LOAD_EXPECTED, slot.LOAD_ATTACHED, slot.LOAD_DROPPED}) == 4
    sat = M.ActuatorCommand
    flags = [sat.SAT_ROLL, sat.SAT_PITCH, sat.SAT_YAW, sat.SAT_THRUST_LOW, sat.SAT_THRUST_HIGH,
             sat.SAT_ROTOR1, sat.SAT_ROTOR2]
    assert all(f & (f - 1) == 0 for f in flags) and len(set(flags)) == len(flags)  # one bit each
    # every field of every message carries a comment with its unit or meaning
    for path in sorted((ROOT / "msg_defs").glob("*/*.*")):
        for line in path.read_text().splitlines():
            text = line.strip()
            if text and not text.startswith("#") and text != "---" and "=" not in text.split("#")[0]:
                assert "#" in text or text.startswith("std_msgs/Header") or "SlotState[]" in text, (
                    f"{path.name}: field without a comment: {text}")


def test_each_custom_type_crosses_between_two_processes_intact(peer, procs):
    echo = NodeProcess("interface_echo", vehicle_params=False)
    procs.append(echo.start())
    echo.wait_discoverable(peer)
    for i, cls in enumerate(MSG_TYPES):
        name = cls.__name__
        out = peer.collect(cls, f"{names.ECHO_OUT}/{name}", names.QOS_RELIABLE)
        pub = peer.publisher(cls, f"{names.ECHO_IN}/{name}", names.QOS_RELIABLE)
        from harness import wait_until
        wait_until(lambda pub=pub, out=out: (pub.get_subscription_count() > 0
                                             and out.sub.get_publisher_count() > 0),
                   10.0, what=f"echo of {name} to be matched")
        sent = [fill(cls(), random.Random(100 * i + k)) for k in range(3)]
        for m in sent:
            pub.publish(m)
        got = out.wait_count(3, timeout=10.0)
        for a, b in zip(sent, got, strict=False):   # got: the first 3 or more
            assert differences(as_plain(a), as_plain(b)) == [], name
    echo.stop_clean()
