"""Parameters of the MAVLink bridge: the link's connection and protocol settings
(:class:`LinkParams`, ``link.*``) and all parameters of the ``mavlink_bridge`` node
(:class:`BridgeParams`, config/mavlink_bridge.yaml).
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink: MAVLink 2 framing (before importing it)

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav  # noqa: E402

from ..util.params import ParameterError, spec  # noqa: E402
from .maps import MavlinkMaps  # noqa: E402

_CONNECTION_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "/", "COM")


@dataclass(frozen=True)
class LinkParams:
    """Connection and protocol settings of the bridge (parameters ``link.*``)."""

    connection: str = spec(
        "udpout:127.0.0.1:14550", "", "pymavlink connection string: udpin:0.0.0.0:14550, "
        "udpout:HOST:PORT, tcp:HOST:PORT, or a serial device such as /dev/ttyACM0")
    baud: int = spec(921600, "bit/s", "serial baud rate (serial devices only)", lo=1200)
    system_id: int = spec(1, "", "our MAVLink system id (the vehicle's, as a companion computer)",
                          lo=1, hi=255)
    component_id: int = spec(int(mav.MAV_COMP_ID_ONBOARD_COMPUTER), "",
                             "our MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)",
                             lo=1, hi=255)
    target_system: int = spec(1, "", "the flight board's system id", lo=1, hi=255)
    target_component: int = spec(1, "", "the flight board's component id (1 = AUTOPILOT1; 0 = any)",
                                 lo=0, hi=255)
    heartbeat_period_s: float = spec(1.0, "s", "our HEARTBEAT period", lo=0.05, hi=10.0)
    link_timeout_s: float = spec(
        1.0, "s", "board is down when none of its frames came for this long (it streams "
        "ATTITUDE/SERVO_OUTPUT_RAW well above 1 Hz)", lo=0.05, hi=30.0)
    heartbeat_timeout_s: float = spec(
        3.0, "s", "board is down when its HEARTBEAT (1 Hz) stopped for this long, even if other "
        "frames still arrive", lo=0.1, hi=60.0)
    timesync_period_s: float = spec(1.0, "s", "TIMESYNC request period for the round-trip time "
                                    "(0 = off; COMMAND_LONG/ACK round trips still count)",
                                    lo=0.0, hi=60.0)
    command_timeout_s: float = spec(0.1, "s", "COMMAND_ACK wait before a retry", lo=0.005, hi=5.0)
    command_retries: int = spec(5, "", "retransmissions before a command is given up (FAULT)",
                                lo=0, hi=50)
    reconnect_period_s: float = spec(0.5, "s", "retry period to reopen a failed transport",
                                     lo=0.05, hi=30.0)
    magnet_adopt_wait_s: float = spec(
        2.0, "s", "after the link comes up, wait this long for SERVO_OUTPUT_RAW to adopt the "
        "magnet duties the board already drives before sending magnet commands", lo=0.0, hi=30.0)
    signing_key_file: str = spec("", "", "file with the 32-byte MAVLink 2 signing key (mode 0600); "
                                 "empty = no signing")
    require_signing: bool = spec(False, "", "reject (and count) unsigned or wrongly signed frames; "
                                 "refuse to start without a key")
    signing_link_id: int = spec(0, "", "MAVLink 2 signing link id of this link", lo=0, hi=255)
    serial_backlog_bytes: int = spec(
        256, "byte", "serial only: skip an actuator frame (latest wins) while more than this is "
        "still waiting in the output buffer", lo=0)

    def __post_init__(self) -> None:
        if not self.connection.startswith(_CONNECTION_PREFIXES):
            raise ParameterError(
                f"connection = {self.connection!r}: expected a pymavlink connection string "
                f"starting with one of {', '.join(_CONNECTION_PREFIXES)}")
        if self.require_signing and not self.signing_key_file:
            raise ParameterError("require_signing = true but signing_key_file is empty: "
                                 "give the path of a 32-byte key file (mode 0600)")


@dataclass(frozen=True)
class BridgeParams:
    """All parameters of the ``mavlink_bridge`` node (config/mavlink_bridge.yaml)."""

    link: LinkParams = field(default_factory=LinkParams)
    maps: MavlinkMaps = field(default_factory=MavlinkMaps)
    poll_rate_hz: float = spec(100.0, "Hz", "link timers (heartbeat, ACK timeouts, link loss) run "
                               "at least this often; frames are read as soon as they arrive",
                               lo=1.0, hi=2000.0)
    status_rate_hz: float = spec(10.0, "Hz", "board/status publish rate", lo=0.1, hi=200.0)
    mode_poll_rate_hz: float = spec(10.0, "Hz", "the controller's mode (control/eso) is read "
                                    "before every actuator command and at least this often",
                                    lo=1.0, hi=200.0)
    diagnostics_rate_hz: float = spec(1.0, "Hz", "/diagnostics publish rate", lo=0.1, hi=10.0)
    forward_mocap: bool = spec(True, "", "forward mocap/pose as ATT_POS_MOCAP")
    forward_mocap_rate_hz: float = spec(
        30.0, "Hz", "ATT_POS_MOCAP rate: the newest mocap/pose is forwarded this often (a board "
        "estimator wants 30-50 Hz; the pose is not in the control path); 0: every pose",
        lo=0.0, hi=1000.0)
    publish_rc: bool = spec(True, "", "publish RC_CHANNELS as sensor_msgs/Joy on rc/joy")
    rearm_on_restart: bool = spec(
        False, "", "on start-up with the controller ARMED but the board disarmed (its watchdog "
        "tripped while the bridge was away), arm the board again; false = warn and wait for the "
        "operator to disarm and re-arm (safe default: rotors never start by themselves)")
