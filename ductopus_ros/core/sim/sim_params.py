"""Parameters of the simulator: :class:`SimConfig` (what the core :class:`.sim.Simulator` needs
besides the vehicle) and :class:`SimNodeParams` (what only the sim node uses: lockstep, pacing,
/clock, the board interface, the NatNet server). Both are the sim node's ROS parameters of the
same names (config/sim.yaml).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..util.params import spec
from .dynamics import GroundParams, GustParams, PhysicsParams
from .mocap_emulator import MocapParams


@dataclass(frozen=True)
class ActuatorParams:
    """Actuator dynamics of the plant (time constants and slew rate come from the vehicle file)."""

    lag_enabled: bool = spec(True, "", "apply rotor.time_constant_s and the vane servo rate limit "
                             "+ lag (false: actuators follow commands instantly)")


@dataclass(frozen=True)
class InitialParams:
    """Initial condition applied at start and on reset."""

    altitude_m: float = spec(0.0, "m", "height of the airframe reference point above the mocap "
                             "origin (up positive); at or below ground.rest_height_m: on the floor",
                             lo=0.0, hi=100.0)
    hovering: bool = spec(False, "", "start with the rotors at hover speed for the start mass "
                          "(so attach tests need no take-off); held until the first armed "
                          "actuator demand, disarmed demands before it are not applied")
    north_m: float = spec(0.0, "m", "initial NED north", lo=-100.0, hi=100.0)
    east_m: float = spec(0.0, "m", "initial NED east", lo=-100.0, hi=100.0)
    yaw_rad: float = spec(0.0, "rad", "initial yaw (0 = nose north)", lo=-math.pi, hi=math.pi)


@dataclass(frozen=True)
class BatteryParams:
    """A simple 4S LiPo: open-circuit voltage linear in charge used, ohmic sag (ASSUMPTION)."""

    capacity_ah: float = spec(10.0, "Ah", "capacity (paper: 10000 mAh)", lo=0.01, hi=100.0)
    voltage_full_v: float = spec(16.8, "V", "open-circuit voltage full", lo=1.0, hi=60.0)
    voltage_empty_v: float = spec(14.0, "V", "open-circuit voltage empty", lo=1.0, hi=60.0)
    internal_resistance_ohm: float = spec(0.015, "ohm", "internal resistance", lo=0.0, hi=1.0)
    hover_current_a: float = spec(22.0, "A", "current at hover thrust of the bare vehicle "
                                  "(ASSUMPTION); current ~ thrust^1.5", lo=0.0, hi=200.0)
    idle_current_a: float = spec(0.5, "A", "avionics current", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class SimConfig:
    """Everything the core simulator needs besides the vehicle (node parameters of the same names)."""

    physics: PhysicsParams = field(default_factory=PhysicsParams)
    ground: GroundParams = field(default_factory=GroundParams)
    gust: GustParams = field(default_factory=GustParams)
    mocap: MocapParams = field(default_factory=MocapParams)
    actuators: ActuatorParams = field(default_factory=ActuatorParams)
    initial: InitialParams = field(default_factory=InitialParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    seed: int = spec(1, "", "random seed of gusts (mocap has mocap.seed)", lo=0, hi=2**31 - 1)


@dataclass(frozen=True)
class ClockParams:
    publish: bool = spec(False, "", "publish /clock with the simulated time and stamp every "
                         "message with it (run the other nodes with use_sim_time:=true)")


@dataclass(frozen=True)
class BoardParams:
    """Which flight-board interface the sim presents."""

    mode: str = spec("ros", "", "ros: consume actuators/command + slots/magnets and publish "
                     "board/status; mavlink: act as the flight board over MAVLink "
                     "(core/sim/board_standin.py) for mavlink_bridge", choices=("ros", "mavlink"))
    connection: str = spec("udpin:127.0.0.1:14560", "", "pymavlink connection string of the "
                           "board side (mavlink mode)")
    system_id: int = spec(1, "", "MAVLink system id of the board (mavlink mode)", lo=1, hi=255)
    watchdog_timeout_s: float = spec(0.2, "s", "armed and no actuator command for this long "
                                     "(simulated time) -> rotors stop; magnets stay as they are",
                                     lo=0.001, hi=10.0)
    status_rate_hz: float = spec(10.0, "Hz", "board/status rate (ros mode)", lo=0.1, hi=200.0)
    signing_key_hex: str = spec("", "", "64 hex digits: MAVLink 2 signing key (mavlink mode; "
                                "empty: unsigned)")


@dataclass(frozen=True)
class NatNetParams:
    """Stream the emulated mocap as OptiTrack Motive does (core/sim/motive_server.py)."""

    enabled: bool = spec(False, "", "serve NatNet on UDP (loopback by default)")
    bind_address: str = spec("127.0.0.1", "", "local address of the command and data sockets")
    command_port: int = spec(1510, "", "command port (Motive: 1510; 0: any free port, logged)",
                             lo=0, hi=65535)
    data_port: int = spec(1511, "", "data port (Motive: 1511; 0: any free port, logged)",
                          lo=0, hi=65535)
    multicast_address: str = spec("", "", "multicast group for frames (e.g. 239.255.42.99); "
                                  "empty: unicast to connected clients")
    version: tuple[int, ...] = spec((4, 1, 0, 0), "", "NatNet bitstream version streamed "
                                    "[major, minor, build, revision]: 3.0, 3.1, 4.0 or 4.1",
                                    lo=0, hi=255, length=4)
    rigid_body_name: str = spec("ductopus", "", "rigid body name in the model definitions")
    rigid_body_id: int = spec(1, "", "streaming id of the rigid body", lo=0, hi=65535)
    up_axis: str = spec("y", "", "Motive up axis: y (default) or z", choices=("y", "z"))


@dataclass(frozen=True)
class SimNodeParams:
    """Parameters of the ``sim`` node besides :class:`SimConfig` and the vehicle."""

    publish_state: bool = spec(False, "", "also publish the true state on `state` "
                               "(source SOURCE_SIM_TRUTH) so control nodes run without mocap_ingest")
    truth_rate_hz: float = spec(200.0, "Hz", "rate of sim/true_state (and `state`)",
                                lo=1.0, hi=1000.0)
    lockstep: bool = spec(False, "", "advance one lockstep_period_s only when the actuator command "
                          "for the previous step has arrived (deterministic closed loop)")
    lockstep_period_s: float = spec(0.005, "s", "simulated time per lockstep step (a control "
                                    "period)", lo=0.0005, hi=0.1)
    lockstep_timeout_s: float = spec(0.5, "s", "wall time to wait for the command before "
                                     "stepping anyway (counted)", lo=0.001, hi=60.0)
    real_time_factor: float = spec(1.0, "1", "simulated seconds per wall second (not lockstep)",
                                   lo=0.01, hi=100.0)
    pacing_period_s: float = spec(0.002, "s", "wall period of the real-time pacing timer",
                                  lo=0.0005, hi=0.1)
    clock: ClockParams = field(default_factory=ClockParams)
    board: BoardParams = field(default_factory=BoardParams)
    natnet: NatNetParams = field(default_factory=NatNetParams)
