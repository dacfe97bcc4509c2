"""Every topic and service name of the ductopus_ros contract, with its QoS, defined once.

Names are relative so that one namespace per vehicle works
(``--ros-args -r __ns:=/ductopus1``); only ``/diagnostics``, ``/clock`` and ``/tf`` are absolute,
as ROS conventions require. Nodes and tests import from here: no topic string appears twice.

QoS (docs/interfaces.md): streams best effort, keep last 1 (latest wins); services and events
reliable; latched state reliable + transient local, depth 1.
"""
from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

# --- topics -------------------------------------------------------------------------------
MOCAP_POSE = "mocap/pose"              # geometry_msgs/PoseStamped, ENU world
STATE = "state"                        # ductopus_interfaces/AttitudeState, NED/FRD
SETPOINT = "control/setpoint"          # ductopus_interfaces/AttitudeSetpoint
WRENCH = "control/wrench"              # geometry_msgs/WrenchStamped, body FRD
ESO = "control/eso"                    # ductopus_interfaces/EsoState
ACTUATORS = "actuators/command"        # ductopus_interfaces/ActuatorCommand
SLOT_STATE = "slots/state"             # ductopus_interfaces/SlotArray (latched)
MAGNETS = "slots/magnets"              # ductopus_interfaces/MagnetCommand
BOARD_STATUS = "board/status"          # ductopus_interfaces/BoardStatus
SIM_TRUE_STATE = "sim/true_state"      # ductopus_interfaces/AttitudeState (truth)
SIM_LOADS = "sim/loads"                # ductopus_interfaces/SlotArray (what the sim's slots carry)
JOY = "joy"                            # sensor_msgs/Joy (ROS joy driver default)
RC_JOY = "rc/joy"                      # sensor_msgs/Joy from the board's RC receiver
DIAGNOSTICS = "/diagnostics"           # diagnostic_msgs/DiagnosticArray
CLOCK = "/clock"                       # rosgraph_msgs/Clock
PILOT_LOST = "teleop/pilot_lost"       # std_msgs/Bool (latched): the teleop lost its Joy stream
SCENARIO_EVENT = "scenario/event"      # std_msgs/String, JSON: scenario_runner stage/attach/refusal markers

# --- services -----------------------------------------------------------------------------
ARM = "control/arm"                    # std_srvs/SetBool
EMERGENCY_STOP = "control/emergency_stop"  # std_srvs/Trigger
SLOT_SET = "slots/set"                 # ductopus_interfaces/SetSlot
SLOT_RELEASE_ALL = "slots/release_all"  # std_srvs/Trigger
SIM_ATTACH_LOAD = "sim/attach_load"    # ductopus_interfaces/AttachLoad
SIM_RESET = "sim/reset"                # std_srvs/Trigger
BAG_PAUSE = "bag_play/pause"           # std_srvs/Trigger
BAG_RESUME = "bag_play/resume"         # std_srvs/Trigger
BAG_TOGGLE_PAUSED = "bag_play/toggle_paused"  # std_srvs/Trigger

# --- QoS ----------------------------------------------------------------------------------
#: Streams (state, commands, wrench, ESO): best effort, keep last 1 — the latest sample wins.
QOS_STREAM = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Sensor input from third-party drivers (mocap poses, joy): best effort matches both
#: best-effort and reliable publishers.
QOS_SENSOR = qos_profile_sensor_data

#: Events and commands that must not be lost (magnet commands, setpoints): reliable.
QOS_RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Latched state (slot state, magnet drive, the sim's loads): reliable + transient local, depth 1.
QOS_LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Streams read in batches by a consumer that drains them periodically (the scenario runner):
#: best effort like the publisher, but the reader keeps the last 64 samples between drains.
QOS_STREAM_BATCH = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=64,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Which QoS each topic uses, so tests and the recorder can look it up.
TOPIC_QOS = {
    MOCAP_POSE: QOS_SENSOR,
    STATE: QOS_STREAM,
    SETPOINT: QOS_RELIABLE,
    WRENCH: QOS_STREAM,
    ESO: QOS_STREAM,
    ACTUATORS: QOS_STREAM,
    SLOT_STATE: QOS_LATCHED,
    MAGNETS: QOS_LATCHED,
    BOARD_STATUS: QOS_STREAM,
    SIM_TRUE_STATE: QOS_STREAM,
    SIM_LOADS: QOS_LATCHED,
    JOY: QOS_SENSOR,
    RC_JOY: QOS_SENSOR,
    PILOT_LOST: QOS_LATCHED,
    SCENARIO_EVENT: QOS_RELIABLE,
}

# --- tooling --------------------------------------------------------------------------------
#: interface_echo republishes every message it receives on ECHO_IN/<Type> to ECHO_OUT/<Type>.
ECHO_IN = "echo/in"
ECHO_OUT = "echo/out"
#: Test bench (paper Sec. VI-A): the 6-axis F/T sensor under the inverted vehicle, sensor frame.
BENCH_WRENCH = "bench/wrench"          # geometry_msgs/WrenchStamped (identify tool default)
