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

Real time runs on a thread of its own (:meth:`SimNode._realtime_loop`), not on an executor timer:
it sleeps to absolute monotonic deadlines — the next mocap frame's arrival, the next truth sample,
at most ``pacing_period_s`` — or until a MAVLink / NatNet command packet arrives (``select`` on
the sockets), then steps the physics up to the wall clock in one batch, serves the sockets and
publishes what is due. An rclpy timer at 500 Hz cost a wait-set rebuild per wake-up, which was
most of the node's CPU. The executor only serves services, parameters, ros-mode subscriptions,
lockstep and the 1 Hz diagnostics; one lock keeps its callbacks and the thread apart. SIGINT and
SIGTERM only set a flag (node_util ``robust``); the thread is stopped and joined before the
node's sockets close.
"""
from __future__ import annotations

import argparse
import math
import select
import sys
import threading
import time
import traceback
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import (
    ActuatorCommand,
    AttitudeState,
    BoardStatus,
    MagnetCommand,
    SlotArray,
    SlotState,
)
from ductopus_interfaces.srv import AttachLoad
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from .. import names
from ..core.payload import attachment as A
from ..core.sim.mocap_emulator import MocapFrame
from ..core.sim.payloads import MAGNETISED_DUTY
from ..core.sim.sim import ActuatorDemand, SimConfig, SimNodeParams, Simulator
from ..core.util import frames as F
from ..core.util import params as P
from ..core.util.stamps import stamp_to_s
from ..node_util import (
    OK,
    WARN,
    declare_dataclass,
    declare_vehicle,
    diagnostic_status,
    publish_diagnostics,
    read_dataclass,
    run_nodes,
)

#: Node parameters applied at once; every other node parameter needs a restart.
#: lockstep, before the first command answered: wall time between re-sends of the same instant
_LOCKSTEP_STARTUP_RETRY_S = 0.05
_LIVE_KEYS = ("real_time_factor", "publish_state", "truth_rate_hz", "lockstep_timeout_s",
              "board.status_rate_hz")


def _to_time(msg: TimeMsg, t: float) -> TimeMsg:
    sec = math.floor(t)
    msg.sec = int(sec)
    msg.nanosec = min(999_999_999, int(round((t - sec) * 1e9)))
    return msg


class SimNode(Node):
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

    # --- time --------------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        """The real-time thread: batch the physics up to the wall clock, serve the sockets,
        publish what is due, sleep to the next deadline (see the module docstring).

        The board and Motive's command port are read when their socket is readable and on each
        ``pacing_period_s`` tick (the board's watchdog runs in its poll); wake-ups for a truth
        sample or a mocap frame alone do not read them."""
        mono = time.monotonic
        next_tick = mono()
        fds: list[int] = []
        next_fds = -math.inf
        serve = True
        try:
            while not self._stop.is_set():
                t_work = mono()
                with self._lock:
                    t_locked = mono() - t_work
                    if t_locked > self._sect_max.get("lock", 0.0):
                        self._sect_max["lock"] = t_locked
                    self._pace(serve)
                    wake_sim = self._next_output_s()
                    wake = self._wall_start + (wake_sim - self._sim_start) / self.p.real_time_factor
                    period = self.p.pacing_period_s
                    now = mono()
                    if now >= next_fds:       # a TCP board link may change its descriptor
                        fds, next_fds = self._socket_fds(), now + 1.0
                work = now - t_work
                if work > self.work_max_s:
                    self.work_max_s = work
                if work > 0.010:
                    self.work_over_10ms += 1
                if serve:
                    next_tick += period
                    if next_tick <= now:      # late (a busy machine): no burst of catch-up ticks
                        next_tick = now + period
                timeout = min(next_tick, wake) - now
                readable = False
                if timeout > 0.0:
                    if fds:
                        readable = bool(select.select(fds, [], [], timeout)[0])
                    else:
                        self._stop.wait(timeout)
                    if not readable:
                        late = mono() - (now + timeout)
                        self.wake_late.add(late)
                        if late > self.wake_late_max_s:
                            self.wake_late_max_s = late
                        if late > 0.010:
                            self.wake_late_over_10ms += 1
                serve = readable or mono() >= next_tick
        except Exception:  # noqa: BLE001 - reported, and the process exits with status 1
            self.thread_error = traceback.format_exc()
            self.get_logger().fatal(f"real-time thread failed, the simulation stopped:\n"
                                    f"{self.thread_error}")
            import os
            import signal
            os.kill(os.getpid(), signal.SIGTERM)   # node_util's handler: a clean shutdown

    def _socket_fds(self) -> list[int]:
        fds = []
        for part in (self.board, self.natnet):
            fd = part.fileno() if part is not None else None
            if fd is not None and fd >= 0:
                fds.append(fd)
        return fds

    def _next_output_s(self) -> float:
        """Simulated time of the next output (a mocap frame's arrival or a truth sample), at
        least half a physics step ahead (an output already due waits for the next step)."""
        sim = self.sim
        return max(min(sim.mocap.next_arrival_s(), self._next_truth), sim.time() + 0.5 * sim.dt_s)

    def _pace(self, serve: bool = True) -> None:
        """Real-time pacing: advance to wall-elapsed x real_time_factor in one batch, then (with
        ``serve``) take what the board and Motive's command port received; publish what is due."""
        sim = self.sim
        t0 = time.monotonic()
        target = self._sim_start + (time.monotonic() - self._wall_start) * self.p.real_time_factor
        behind = target - sim.time()
        if behind > 0.25 * max(1.0, self.p.real_time_factor):
            # fell behind by more than 0.25 s of simulated time: drop the debt, don't spiral
            self.pacing_resets += 1
            self._wall_start = time.monotonic()
            self._sim_start = sim.time()
            if not self.p.clock.publish:
                # stamps are wall time at start + simulated time: move the origin by the dropped
                # debt so they keep matching the wall clock (mocap_ingest drops samples whose
                # capture stamp is older than health.max_age_s)
                self._origin_s = time.time() - sim.time()
            target = sim.time() + sim.dt_s
        n = int((target - sim.time()) / sim.dt_s + 0.5)
        if n > 0:
            trips = sim.watchdog_trips
            sim.advance(n)
            if sim.watchdog_trips != trips:
                self.get_logger().warning(
                    f"t = {sim.time():.3f} s: no actuator command for "
                    f"{self.p.board.watchdog_timeout_s:.3f} s: watchdog stopped the rotors")
        # Outputs first (mocap frames, truth): what the sockets bring below applies from the
        # next physics step either way, and a long board read (a backlog of frames after a
        # stall: up to 167 ms measured) must not hold up Motive's frames.
        t1 = time.monotonic()
        if n > 0:
            self._after_advance()
        t2 = time.monotonic()
        if serve:
            self._poll_board()
            t3 = time.monotonic()
            if self.natnet is not None:
                self.natnet.poll()
        else:
            t3 = t2
        t4 = time.monotonic()
        for k, v in (("physics", t1 - t0), ("out", t2 - t1), ("board", t3 - t2), ("natnet", t4 - t3)):
            if v > self._sect_max.get(k, 0.0):
                self._sect_max[k] = v

    def _lockstep_step(self) -> None:
        if self.natnet is not None:
            self.natnet.poll()
        trips = self.sim.watchdog_trips
        self.sim.advance(max(1, int(round(self.p.lockstep_period_s / self.sim.dt_s))))
        if self.sim.watchdog_trips != trips:
            self.get_logger().warning(
                f"t = {self.sim.time():.3f} s: no actuator command for "
                f"{self.p.board.watchdog_timeout_s:.3f} s: watchdog stopped the rotors")
        self.lockstep_steps += 1
        self._state_stamp_awaited = None
        self._after_advance()
        self._awaiting_since = time.monotonic()
        self._awaited_stamp = self._state_stamp_awaited

    def _lockstep_watch(self) -> None:
        if self.natnet is not None:
            self.natnet.poll()
        if self.board is not None and self._poll_board():
            # mavlink mode: the actuator target for the last step came over the link
            self._lockstep_answered = True
            self._lockstep_step()
            return
        since = self._awaiting_since
        # Until the first command answers, the state may have gone out before the controller
        # had matched (best effort, nobody to hear it): send the same instant again soon (clock
        # and state, the physics does not advance) rather than stepping without an answer after
        # the full timeout, so the graph's start-up is not stalled by seconds.
        timeout = self.p.lockstep_timeout_s if self._lockstep_answered else min(
            self.p.lockstep_timeout_s, _LOCKSTEP_STARTUP_RETRY_S)
        if since is not None and time.monotonic() - since > timeout:
            if not self._lockstep_answered:
                self._republish_instant()
                self._awaiting_since = time.monotonic()
                return
            self.lockstep_timeouts += 1
            self.get_logger().warning(
                f"lockstep: no command answering t = {self._awaited_stamp} within "
                f"{self.p.lockstep_timeout_s:.2f} s wall: stepping without it "
                f"({self.lockstep_timeouts} so far)", throttle_duration_sec=5.0)
            self._lockstep_step()

    # --- outputs -----------------------------------------------------------------------------
    def _stamp(self, t_sim: float) -> float:
        return self._origin_s + t_sim

    def _republish_instant(self) -> None:
        """Lockstep start-up: publish the current instant's clock and state again."""
        if self.clock_pub is not None:
            self.clock_pub.publish(self._clock_msg)
        if self.p.publish_state:
            self.state_pub.publish(self._truth_msg)

    def _after_advance(self) -> None:
        sim = self.sim
        now = sim.time()
        if self.clock_pub is not None:
            c = self._clock_msg
            _to_time(c.clock, now)
            self.clock_pub.publish(c)
        for frame in sim.pop_mocap():
            self._publish_frame(frame)
        if now + 1e-9 >= self._next_truth:
            self._next_truth = max(self._next_truth + self._truth_period, now - self._truth_period)
            self._publish_truth()
        if self.status_pub is not None and now + 1e-9 >= self._next_status:
            self._next_status = now + 1.0 / self.p.board.status_rate_hz
            self._publish_status()
        if self.board is not None and self.board.telemetry_due():
            _, _, q, w = sim.kinematics()
            roll, pitch, yaw = F.euler_zyx_from_quat(q)
            self.board.send_telemetry(now, roll=roll, pitch=pitch, yaw=yaw, rates_frd=w,
                                      battery_voltage=sim.battery_voltage_v,
                                      battery_current=sim.battery_current_a,
                                      magnet_duty=sim.payloads.magnets.commanded,
                                      armed=sim.armed, battery_remaining=sim.battery_remaining)
        self._handle_events()

    def _handle_events(self) -> None:
        """Log loads that fell and publish the new slot contents."""
        events = self.sim.pop_events()
        for ev in events:
            self.get_logger().warning(
                f"load {ev.load.mass_kg * 1e3:.0f} g on slot {'+'.join(map(str, ev.load.slots))} "
                f"fell at t = {ev.time_s:.3f} s: {ev.reason}")
        if events:
            ev = events[-1]
            self._publish_loads(f"{ev.load.mass_kg * 1e3:.0f} g load fell from slot "
                                f"{'+'.join(map(str, ev.load.slots))}: {ev.reason}")

    def _subscribed(self, pub: Any) -> bool:
        """Whether ``pub`` has subscribers, asked of rcl at most every 0.2 s wall (the query costs
        more than the rest of a truth sample): a new subscriber may miss up to 0.2 s."""
        now = time.monotonic()
        cached = self._sub_counts.get(pub)
        if cached is None or now >= cached[1]:
            cached = (pub.get_subscription_count() > 0, now + 0.2)
            self._sub_counts[pub] = cached
        return cached[0]

    def _publish_frame(self, frame: MocapFrame) -> None:
        stamp = self._stamp(frame.capture_time_s)
        # (conversion and publishing cost CPU in lockstep: skipped while nobody subscribes)
        if frame.tracking_valid and self._subscribed(self.pose_pub):
            p_enu, q_enu = F.ned_frd_to_enu_flu_f(frame.position_ned, frame.q_ned_frd)
            msg = PoseStamped()
            msg.header.frame_id = "world"
            _to_time(msg.header.stamp, stamp)
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p_enu
            o = msg.pose.orientation
            o.w, o.x, o.y, o.z = q_enu
            self.pose_pub.publish(msg)
            self.poses_published += 1
            if not self.p.publish_state:
                self._state_stamp_awaited = max(self._state_stamp_awaited or 0.0, stamp)
        if self.natnet is not None:
            pos, q = F.ned_to_motive_f(frame.position_ned, frame.q_ned_frd, self.p.natnet.up_axis)
            # Motive's pipeline delay, expressed on the server's (wall) clock
            delay_wall = (frame.arrival_time_s - frame.capture_time_s) / max(
                self.p.real_time_factor, 1e-6)
            mid = self.natnet.ticks_at(time.monotonic() - delay_wall)
            self.natnet.send_frame(frame.frame_number, frame.capture_time_s, pos,
                                   (q[1], q[2], q[3], q[0]),
                                   frame.tracking_valid, mean_error_m=frame.mean_error_m,
                                   mid_exposure_ticks=mid)
            self.natnet_frames += 1

    def _publish_truth(self) -> None:
        sim = self.sim
        p, v, q, w = sim.kinematics()
        roll, pitch, yaw = F.euler_zyx_from_quat(q)
        self._truth_count += 1
        msg = self._truth_msg           # one message object, refilled (cheaper than a new one)
        stamp = self._stamp(sim.time())
        _to_time(msg.header.stamp, stamp)
        o = msg.orientation
        o.w, o.x, o.y, o.z = q
        msg.roll, msg.pitch, msg.yaw = roll, pitch, yaw
        a = msg.angular_velocity
        a.x, a.y, a.z = w
        msg.position.x, msg.position.y, msg.position.z = p
        msg.velocity.x, msg.velocity.y, msg.velocity.z = v
        msg.frame_number = self._truth_count
        if self._subscribed(self.truth_pub):
            self.truth_pub.publish(msg)
        if self.p.publish_state:
            self.state_pub.publish(msg)
            self._state_stamp_awaited = max(self._state_stamp_awaited or 0.0, stamp)

    def _publish_status(self) -> None:
        sim = self.sim
        msg = BoardStatus()
        _to_time(msg.header.stamp, self._stamp(sim.time()))
        msg.link_up = True
        msg.armed = bool(sim.armed)
        msg.battery_voltage = float(sim.battery_voltage_v)
        msg.battery_current = float(sim.battery_current_a)
        msg.battery_remaining = float(sim.battery_remaining)
        msg.rtt = math.nan
        msg.heartbeat_age = 0.0
        msg.received = self.commands_received + self.magnet_commands
        msg.bad_frames = self.commands_rejected
        msg.signing = False
        msg.board_system_id = self.p.board.system_id
        msg.magnet_duty_reported = [float(d) for d in sim.payloads.magnets.commanded[:8]]
        self.status_pub.publish(msg)

    def _publish_loads(self, event: str) -> None:
        sim = self.sim
        v = self.vehicle
        mags = sim.payloads.magnets
        msg = SlotArray()
        _to_time(msg.header.stamp, self._stamp(sim.time()))
        torque = [0.0, 0.0, 0.0]
        for k in range(1, v.slots.count + 1):
            s = SlotState()
            s.slot = k
            duty = mags.effective[k - 1]
            s.duty = float(duty)
            s.magnet = SlotState.MAGNET_HOLD if duty >= MAGNETISED_DUTY else SlotState.MAGNET_OFF
            load = sim.payloads.load_on(k)
            s.declared_mass = float(load.mass_kg) if load else math.nan
            s.estimated_mass = math.nan
            s.load = SlotState.LOAD_ATTACHED if load else SlotState.LOAD_NONE
            s.paired_slot = next((o for o in load.slots if o != k), 0) if load else 0
            n = len(load.slots) if load else 1
            s.capacity = float(A.hold_capacity_kg(n, v.magnet, v.slots, duty=duty,
                                                  gravity_m_s2=v.body.gravity_m_s2)) if duty > 0 else 0.0
            s.azimuth = A.slot_azimuth_rad(k, v.slots)
            msg.slots.append(s)
        for load in sim.loads:
            t = A.load_torque_frd(load.mass_kg, load.slots, v.slots, v.body.gravity_m_s2)
            torque = [a + float(b) for a, b in zip(torque, t, strict=True)]
        msg.total_load = float(sim.payloads.total_load_kg)
        msg.load_torque.x, msg.load_torque.y, msg.load_torque.z = torque
        msg.vane_authority_used = max(abs(torque[0]), abs(torque[1])) / v.vane.max_torque_n_m
        msg.suggested_slot = 0
        msg.estimated_disturbance_mass = math.nan
        msg.last_event = event
        self._last_event = event
        self.loads_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            self._publish_diagnostics_locked()

    def _publish_diagnostics_locked(self) -> None:
        sim = self.sim
        wall, t_sim = time.monotonic(), sim.time()
        w0, s0 = self._diag_prev
        self._diag_prev = (wall, t_sim)
        rtf = (t_sim - s0) / (wall - w0) if wall > w0 else math.nan
        st = sim.true_state()
        m = sim.mocap
        values = {
            "sim_time_s": f"{t_sim:.3f}", "real_time_factor": f"{rtf:.2f}",
            "mode": "lockstep" if self.p.lockstep else "real-time",
            "altitude_m": f"{st.altitude_m:.3f}", "grounded": st.grounded, "armed": sim.armed,
            "loads": len(sim.loads), "total_load_kg": f"{sim.payloads.total_load_kg:.3f}",
            "commands_received": self.commands_received, "commands_rejected": self.commands_rejected,
            "watchdog_trips": sim.watchdog_trips, "lockstep_steps": self.lockstep_steps,
            "lockstep_timeouts": self.lockstep_timeouts,
            "lockstep_superseded": self.lockstep_superseded,
            "pacing_resets": self.pacing_resets,
            "thread_wake_late_p99_ms": f"{self.wake_late.percentiles((99.0,))[0] * 1e3:.2f}",
            "thread_wake_late_max_ms": f"{self.wake_late_max_s * 1e3:.2f}",
            "thread_wake_late_over_10ms": self.wake_late_over_10ms,
            "thread_work_max_ms": f"{self.work_max_s * 1e3:.2f}",
            "thread_work_over_10ms": self.work_over_10ms,
            "thread_sections_max_ms": " ".join(f"{k}={v * 1e3:.1f}" for k, v in self._sect_max.items()),
            "mocap_frames": m.frames_captured,
            "mocap_dropped": m.frames_dropped, "mocap_untracked": m.frames_untracked,
            "poses_published": self.poses_published, "natnet_frames": self.natnet_frames,
            "battery_v": f"{sim.battery_voltage_v:.2f}", "last_event": self._last_event,
        }
        level, text = OK, "running"
        if sim.watchdog_trips:
            level, text = WARN, f"actuator watchdog tripped {sim.watchdog_trips} times"
        publish_diagnostics(self, self.diag_pub, [diagnostic_status(self, level, text, values)])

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
