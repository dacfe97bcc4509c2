"""sim: the physics stand-in for the vehicle, its payloads, the OptiTrack system and the flight board.

Thin wiring around :class:`ductopus_ros.core.sim.sim.Simulator` (all physics lives in core/).
The same attitude_controller / actuator_allocator / slot_manager run against it unchanged:

* mocap: emulated frames (rate, latency, noise, dropouts, tracking loss) go out on `mocap/pose`
  (ENU PoseStamped, frame `world`, sensor QoS, stamped with the capture time, nothing while
  tracking is lost — as a ROS mocap driver behaves) and, with ``natnet.enabled``, as NatNet
  frames from an emulated Motive (core/sim/motive_server.py) on loopback;
* board: ``board.mode: ros`` consumes `actuators/command` and `slots/magnets`, publishes
  `board/status` (with the magnet duties it applies, so a restarted slot manager can adopt
  them) and stops the rotors when commands stop for ``board.watchdog_timeout_s`` (magnets
  untouched); ``board.mode: mavlink`` is the flight board over MAVLink (core/sim/board_standin.py);
* truth: `sim/true_state` (and `state` with ``publish_state``), `sim/loads` (latched);
* time: real-time pacing with ``real_time_factor``, or ``lockstep`` (advance one control period
  when the command for the previous one arrived); `/clock` with ``clock.publish``;
* services: `sim/attach_load` (a person hands a load to one or two slots), `sim/reset`.

Real time runs on a thread of its own (:meth:`SimNode._realtime_loop`, in ``sim_time.py``), not
on an executor timer: it sleeps to absolute monotonic deadlines — the next mocap frame's arrival,
the next truth sample, at most ``pacing_period_s`` — or until a MAVLink / NatNet command packet
arrives (``select`` on the sockets), then steps the physics up to the wall clock in one batch,
serves the sockets and
publishes what is due. An rclpy timer at 500 Hz cost a wait-set rebuild per wake-up, which was
most of the node's CPU. The executor only serves services, parameters, ros-mode subscriptions,
lockstep and the 1 Hz diagnostics; one lock keeps its callbacks and the thread apart. SIGINT and
SIGTERM only set a flag (node_util ``robust``); the thread is stopped and joined before the
node's sockets close. Messages and publishing are in ``sim_io.py``.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import (
    ActuatorCommand,
    AttitudeState,
    BoardStatus,
    MagnetCommand,
    SlotArray,
)
from ductopus_interfaces.srv import AttachLoad
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from .. import names
from ..core.sim.sim import ActuatorDemand, SimConfig, SimNodeParams, Simulator
from ..core.util import params as P
from ..core.util.stamps import stamp_to_s
from ..node_util import (
    declare_dataclass,
    declare_vehicle,
    read_dataclass,
    run_nodes,
)
from .sim_io import SimOutputs
from .sim_time import SimPacing

#: Node parameters applied at once; every other node parameter needs a restart.
_LIVE_KEYS = ("real_time_factor", "publish_state", "truth_rate_hz", "lockstep_timeout_s",
              "board.status_rate_hz")


class SimNode(SimOutputs, SimPacing, Node):
    """The sim node: parameters, construction, inputs and services; its outputs (messages,
    publishing) are :class:`sim_io.SimOutputs`, its time (real-time thread, lockstep)
    :class:`sim_time.SimPacing`."""

    def __init__(self, namespace: str | None = None) -> None:
        if namespace:
            super().__init__("sim", namespace=namespace)
        else:
            super().__init__("sim")
        self.vehicle = declare_vehicle(self)
        self.cfg: SimConfig = declare_dataclass(self, SimConfig)
        self.p: SimNodeParams = declare_dataclass(self, SimNodeParams)
        self.add_on_set_parameters_callback(self._on_params)
        p = self.p
        # the real-time thread and the executor's callbacks both touch the simulator
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: set when the real-time thread died on an exception (main() then exits with 1)
        self.thread_error: str | None = None
        self.sim = self._make_sim()
        # Stamps: simulated time on /clock, else wall time at start + simulated time.
        self._origin_s = 0.0 if p.clock.publish else time.time()
        self._truth_period = 1.0 / p.truth_rate_hz
        self._next_truth = 0.0
        self._next_status = 0.0
        self._truth_count = 0
        self._state_stamp_awaited: float | None = None
        self._truth_msg = AttitudeState()
        self._truth_msg.header.frame_id = "ned"
        self._truth_msg.tracking_valid = True
        self._truth_msg.source = AttitudeState.SOURCE_SIM_TRUTH
        # counters for diagnostics
        self.commands_received = 0
        self.commands_rejected = 0
        self.magnet_commands = 0
        self.lockstep_steps = 0
        self.lockstep_timeouts = 0
        self.lockstep_superseded = 0
        self.pacing_resets = 0
        # how late the real-time thread woke for its deadlines (s): a late sim is late hardware
        from ..core.util.stats import LatencyStats
        self.wake_late = LatencyStats(4096)
        self.wake_late_max_s = 0.0
        self.wake_late_over_10ms = 0
        self.work_max_s = 0.0            # one iteration of the thread (physics batch, sockets)
        self.work_over_10ms = 0
        self._sect_max: dict[str, float] = {}
        self.poses_published = 0
        self.natnet_frames = 0
        self._diag_prev = (time.monotonic(), 0.0)
        self._last_event = "start"

        self.pose_pub = self.create_publisher(PoseStamped, names.MOCAP_POSE, names.QOS_SENSOR)
        self.truth_pub = self.create_publisher(AttitudeState, names.SIM_TRUE_STATE, names.QOS_STREAM)
        self.state_pub = self.create_publisher(AttitudeState, names.STATE, names.QOS_STREAM)
        self.loads_pub = self.create_publisher(SlotArray, names.SIM_LOADS, names.QOS_LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK, 10) if p.clock.publish else None
        self._clock_msg = Clock()
        self._sub_counts: dict[Any, tuple[bool, float]] = {}
        self.status_pub = None
        self.board = None
        self._board_frames = 0
        if p.board.mode == "ros":
            self.status_pub = self.create_publisher(BoardStatus, names.BOARD_STATUS,
                                                    names.TOPIC_QOS[names.BOARD_STATUS])
            self.create_subscription(ActuatorCommand, names.ACTUATORS, self._on_actuators,
                                     names.QOS_STREAM)
            self.create_subscription(MagnetCommand, names.MAGNETS, self._on_magnets,
                                     names.TOPIC_QOS[names.MAGNETS])
        else:
            self.board = self._make_board()
        self.natnet = self._make_natnet() if p.natnet.enabled else None

        self.create_service(AttachLoad, names.SIM_ATTACH_LOAD, self._on_attach)
        self.create_service(Trigger, names.SIM_RESET, self._on_reset)
        self.create_timer(1.0, self._publish_diagnostics)

        self._wall_start = time.monotonic()
        self._sim_start = self.sim.time()
        self._awaiting_since: float | None = None
        self._lockstep_answered = False     # a command has answered a lockstep state
        self._awaited_stamp: float | None = None
        if p.lockstep:
            # event-driven: each arriving command steps; this timer only handles the timeout
            # mavlink mode polls the link for the next target at 1 kHz
            watch = 0.001 if p.board.mode == "mavlink" else min(0.05, p.lockstep_timeout_s / 4)
            self.create_timer(watch, self._lockstep_watch)
            self._lockstep_step()
        else:
            self._thread = threading.Thread(target=self._realtime_loop, name="sim-realtime",
                                            daemon=True)
        self._publish_loads("start")
        self.get_logger().info(
            f"sim up: physics {self.cfg.physics.rate_hz:.0f} Hz, mocap {self.cfg.mocap.rate_hz:.0f} Hz, "
            f"board {p.board.mode}, {'lockstep' if p.lockstep else f'real-time x{p.real_time_factor:g}'}"
            f"{', /clock' if p.clock.publish else ''}{', truth on state' if p.publish_state else ''}"
            f", start {'hovering' if self.cfg.initial.hovering else 'at rest'} at "
            f"{self.sim.true_state().altitude_m:.2f} m")
        if self._thread is not None:
            self._thread.start()

    # --- construction ------------------------------------------------------------------------
    def _make_sim(self) -> Simulator:
        timeout = self.p.board.watchdog_timeout_s if self.p.board.mode == "ros" else 0.0
        return Simulator(self.vehicle, self.cfg, command_timeout_s=timeout)

    def _make_board(self) -> Any:
        from ..core.sim.board_standin import BoardStandin

        b = self.p.board
        key = None
        if b.signing_key_hex:
            try:
                key = bytes.fromhex(b.signing_key_hex)
            except ValueError as exc:
                raise P.ParameterError(f"board.signing_key_hex: not hex digits ({exc})") from exc
        board = BoardStandin(b.connection, system_id=b.system_id,
                             watchdog_timeout_s=b.watchdog_timeout_s, signing_key=key)
        self.get_logger().info(f"flight board stand-in on {b.connection}")
        return board

    def _make_natnet(self) -> Any:
        from ..core.sim.motive_server import MotiveServer

        n = self.p.natnet
        if tuple(n.version[:2]) not in ((3, 0), (3, 1), (4, 0), (4, 1)):
            raise P.ParameterError(f"natnet.version = {list(n.version)}: expected 3.0, 3.1, 4.0 "
                                   "or 4.1 as [major, minor, 0, 0]")
        try:
            server = MotiveServer(bind_address=n.bind_address, command_port=n.command_port,
                                  data_port=n.data_port,
                                  multicast_address=n.multicast_address or None,
                                  natnet_version=tuple(n.version),
                                  rigid_body_name=n.rigid_body_name,
                                  rigid_body_id=n.rigid_body_id,
                                  frame_rate_hz=self.cfg.mocap.rate_hz)
        except OSError as exc:
            raise P.ParameterError(
                f"natnet: cannot bind {n.bind_address} ports {n.command_port}/{n.data_port}: "
                f"{exc.strerror} (is Motive or another sim running? use port 0 for a free one)"
            ) from exc
        self.get_logger().info(
            f"NatNet {n.version[0]}.{n.version[1]} server (Motive emulation) on {n.bind_address} "
            f"command port {server.command_port} data port {server.data_port}"
            f"{' multicast ' + n.multicast_address if n.multicast_address else ' unicast'}")
        return server

    # --- parameters --------------------------------------------------------------------------
    def _on_params(self, changes: list) -> SetParametersResult:
        node_keys = set(P.to_flat(SimNodeParams()))
        sim_keys = set(P.to_flat(SimConfig()))
        mine = {c.name: c.value for c in changes if c.name in node_keys}
        sims = {c.name: c.value for c in changes if c.name in sim_keys}
        try:
            for k in mine:
                if k not in _LIVE_KEYS:
                    raise P.ParameterError(f"{k} is read at start-up: restart the sim node to change "
                                           "it")
            new_p = read_dataclass(self, SimNodeParams, overrides=mine) if mine else self.p
            new_cfg = read_dataclass(self, SimConfig, overrides=sims) if sims else self.cfg
        except P.ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if mine:
            with self._lock:
                self.p = new_p
                self._truth_period = 1.0 / new_p.truth_rate_hz
                # keep the pacing continuous across a real-time-factor change
                self._wall_start = time.monotonic()
                self._sim_start = self.sim.time()
        if sims:
            self.cfg = new_cfg      # applied on the next sim/reset
        return SetParametersResult(successful=True)

    # --- inputs ------------------------------------------------------------------------------
    def _on_actuators(self, msg: ActuatorCommand) -> None:
        with self._lock:
            self._apply_actuators(msg)

    def _apply_actuators(self, msg: ActuatorCommand) -> None:
        self.commands_received += 1
        gated = False
        if self.p.lockstep:
            # Only the command answering the state of the last step drives the next one; an
            # older step's command (a predict-only tick arriving late) is superseded, so every
            # step applies exactly one command and a closed-loop run is repeatable.
            awaited = self._awaited_stamp
            src = stamp_to_s(msg.source_stamp)
            if awaited is not None and src != 0.0 and src + 1e-9 < awaited:
                self.lockstep_superseded += 1
                return
            gated = True
        demand = ActuatorDemand(tuple(msg.rotor_speed), tuple(msg.vane_angle), bool(msg.armed))
        was_armed = self.sim.armed and not self.sim.holding_initial_hover
        if was_armed and not msg.armed:
            self.get_logger().warning(
                f"t = {self.sim.time():.3f} s: disarmed actuator command (sequence {msg.sequence}) "
                "while flying: rotors stop")
        if not self.sim.set_demand(demand):
            self.commands_rejected += 1
            self.get_logger().warning(
                f"dropped actuator command {self.commands_received}: non-finite or mis-shaped "
                f"(rotor {list(msg.rotor_speed)}, vanes {list(msg.vane_angle)})",
                throttle_duration_sec=2.0)
        if gated:
            self._lockstep_answered = True
            self._lockstep_step()

    def _on_magnets(self, msg: MagnetCommand) -> None:
        with self._lock:
            self.magnet_commands += 1
            bad = self.sim.set_magnets(list(msg.duty))
            if bad:
                self.get_logger().warning(f"magnet command {msg.sequence}: {bad} non-finite "
                                          "duties ignored (those slots keep their duty)")
            self._handle_events()
            self._publish_loads(f"magnets {[round(float(d), 2) for d in msg.duty]}")

    def _poll_board(self) -> bool:
        """mavlink mode: apply what the board stand-in drives; True if a new actuator target came."""
        if self.board is None:
            return False
        inputs = self.board.poll(self.sim.time())
        new = inputs.actuator_frames != self._board_frames
        self._board_frames = inputs.actuator_frames
        if inputs.rotor_speed_rad_s is not None and inputs.vane_angle is not None:
            if new or inputs.armed != self.sim.armed:
                self.sim.set_demand(ActuatorDemand(tuple(inputs.rotor_speed_rad_s),
                                                   tuple(inputs.vane_angle), inputs.armed))
        elif not inputs.armed and self.sim.armed and not self.sim.holding_initial_hover:
            self.sim.set_demand(ActuatorDemand((0.0, 0.0), tuple(self.sim.vane), False))
        duties = [float(d) for d in inputs.magnet_duty]
        if duties != self.sim.payloads.magnets.commanded[:len(duties)]:
            self.sim.set_magnets(duties + [0.0] * (8 - len(duties)))
            self._publish_loads("magnets (board)")
        return new

    # --- services ----------------------------------------------------------------------------
    def _on_attach(self, req: AttachLoad.Request, res: AttachLoad.Response) -> AttachLoad.Response:
        with self._lock:
            return self._attach(req, res)

    def _attach(self, req: AttachLoad.Request, res: AttachLoad.Response) -> AttachLoad.Response:
        slots = [int(k) for k in req.slots]
        r = self.sim.attach_load(slots, float(req.mass))
        res.success = bool(r.success)
        res.message = r.message
        res.hold_margin = float(r.hold_margin_n)
        text = f"attach {float(req.mass) * 1e3:.0f} g to slot(s) {slots}: {r.message}"
        if r.success:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self._publish_loads(r.message)
        return res

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            return self._reset(res)

    def _reset(self, res: Trigger.Response) -> Trigger.Response:
        self.sim = self._make_sim()
        self._next_truth = 0.0
        self._next_status = 0.0
        self._wall_start = time.monotonic()
        self._sim_start = 0.0
        self._publish_loads("reset")
        res.success = True
        st = self.sim.true_state()
        res.message = (f"reset to t = 0, {'hovering' if self.cfg.initial.hovering else 'at rest'} "
                       f"at {st.altitude_m:.2f} m, no loads, magnets off")
        self.get_logger().info(res.message)
        if self.p.lockstep:
            self._lockstep_step()
        return res

    def close(self) -> None:
        """Stop and join the real-time thread, then close the sockets (run() calls this before
        the node is destroyed, so the thread never publishes through a destroyed node)."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive() and \
                self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for part in (self.natnet, self.board):
            if part is not None:
                try:
                    part.close()
                except OSError:
                    pass


def main(args: list[str] | None = None) -> int:
    """``sim [--vehicles NS [NS ...]] [--ros-args ...]``.

    With ``--vehicles`` one process simulates several vehicles, each a sim node of its own in the
    namespace NS (relative names sit under the process namespace), sharing one executor. Give each
    vehicle its own values with node-specific entries in a parameter file (``/ductopus2/sim:``),
    e.g. its start position and its NatNet ports. Do not combine with a ``__ns`` remap, which
    would put every vehicle in the same namespace.
    """
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="sim", description="Ductopus physics stand-in")
    parser.add_argument("--vehicles", nargs="+", default=[], metavar="NS",
                        help="simulate one vehicle per namespace in this process")
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    if len(set(opts.vehicles)) != len(opts.vehicles):
        parser.error(f"--vehicles: each namespace once, got {opts.vehicles}")
    made: list[SimNode] = []

    def factory(ns: str | None) -> SimNode:
        node = SimNode(namespace=ns)
        made.append(node)
        return node

    # robust: SIGINT/SIGTERM set a flag and the spin returns between callbacks. rclpy's default
    # handling raises KeyboardInterrupt at whatever bytecode the main thread is running; landing
    # inside a finaliser (rclpy's Future.__del__, run after every callback) it is swallowed
    # ("Exception ignored in: Future.__del__"), landing inside pybind11's conversion of a taken
    # message it becomes "RuntimeError: Unable to convert call argument" out of spin: exit 1
    # (reproduced: 1 of 40 SIGINTs with a 200 Hz command stream; 0 of 40 with this).
    code = run_nodes([lambda ns=ns: factory(ns) for ns in (opts.vehicles or [None])], args=argv,
                     robust=True)
    if code == 0 and any(n.thread_error for n in made):
        code = 1
    return code


if __name__ == "__main__":
    raise SystemExit(main())
