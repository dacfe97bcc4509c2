"""scenario_runner's ROS client of the graph: publishers, stream subscriptions, service clients.

:class:`Runner` publishes the setpoint (its own timer) and the scenario event markers, drains the
state / truth / actuator / ESO streams into a :class:`Log`, keeps the latest slot, load, board and
ESO messages and calls the graph's services with deadlines. :class:`AttachRecord` is one handed
over load as the flight (``scenario_flight.py``) saw it.
"""
from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ..core.offline import scenario as S

SLOT_COUNT = 8


@dataclass
class Log:
    """Samples received from the graph, with receive times (s, node clock)."""

    att_t: list[float] = field(default_factory=list)
    att: list[tuple[float, float, float]] = field(default_factory=list)
    truth_t: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    ref_t: list[float] = field(default_factory=list)
    ref: list[tuple[float, float, float]] = field(default_factory=list)
    vane_t: list[float] = field(default_factory=list)
    vane: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class AttachRecord:
    number: int
    stage: str
    slots: tuple[int, ...]
    mass_kg: float
    t_attach: float
    t_end: float
    predicted_authority: float
    success: bool
    message: str


class Runner:
    """The ROS side: publishers, subscribers, service clients, the setpoint timer."""

    def __init__(self, node: Any, scenario: S.Scenario, vehicle: Any, measure: str,
                 out: Callable[[str], None]) -> None:
        from ductopus_interfaces.msg import (
            ActuatorCommand,
            AttitudeSetpoint,
            AttitudeState,
            EsoState,
            SlotArray,
        )
        from ductopus_interfaces.srv import AttachLoad, SetSlot
        from std_msgs.msg import String
        from std_srvs.srv import SetBool, Trigger

        from .. import names as N

        self.node = node
        self.sc = scenario
        self.vehicle = vehicle
        self.measure = measure
        self.out = out
        self.log = Log()
        self.lock = threading.Lock()
        self.AttitudeSetpoint = AttitudeSetpoint
        self.String = String
        self.SetSlot = SetSlot
        self.AttachLoad = AttachLoad
        self.SetBool = SetBool
        self.Trigger = Trigger
        self.latest_state: Any = None
        self.latest_truth: Any = None
        self.latest_slots: Any = None
        self.estimates: dict[int, float] = {}   # slot -> last finite estimate while magnetised
        self.slots_t = -math.inf
        self.latest_loads: Any = None
        self.latest_eso: Any = None
        self.eso_modes: list[tuple[float, int]] = []
        self.ref = S.Reference()
        self.yaw0 = 0.0
        self.armed = False
        self.thrust_on = False
        self.load_mass_kg = 0.0

        from ..lean_executor import polled

        self.pub_sp = node.create_publisher(AttitudeSetpoint, N.SETPOINT, N.QOS_RELIABLE)
        self.pub_ev = node.create_publisher(String, N.SCENARIO_EVENT, N.QOS_RELIABLE)
        # The 100-240 Hz streams are drained in batches by the setpoint timer, not one wake-up
        # per sample (the runner shares the vehicle's computer); each sample is timed by when
        # its reception by DDS in this process (system clock), i.e. its arrival time.
        self._sim_time = bool(node.get_parameter("use_sim_time").value)
        self._streams = [polled(node, AttitudeState, N.STATE, N.QOS_STREAM_BATCH, self._on_state),
                         polled(node, AttitudeState, N.SIM_TRUE_STATE, N.QOS_STREAM_BATCH,
                                self._on_truth),
                         polled(node, ActuatorCommand, N.ACTUATORS, N.QOS_STREAM_BATCH,
                                self._on_act),
                         polled(node, EsoState, N.ESO, N.QOS_STREAM_BATCH, self._on_eso)]
        node.create_subscription(SlotArray, N.SLOT_STATE, self._on_slots, N.QOS_LATCHED)
        node.create_subscription(SlotArray, N.SIM_LOADS, self._on_loads, N.QOS_LATCHED)
        from ductopus_interfaces.msg import BoardStatus
        self.latest_board: Any = None
        node.create_subscription(BoardStatus, N.BOARD_STATUS,
                                 lambda m: setattr(self, "latest_board", m),
                                 N.TOPIC_QOS[N.BOARD_STATUS])
        self.cli_arm = node.create_client(SetBool, N.ARM)
        self.cli_slot = node.create_client(SetSlot, N.SLOT_SET)
        self.cli_attach = node.create_client(AttachLoad, N.SIM_ATTACH_LOAD)
        self.cli_release_all = node.create_client(Trigger, N.SLOT_RELEASE_ALL)
        self.timer = node.create_timer(1.0 / scenario.setpoint_rate_hz, self._publish_setpoint)

    # --- time and callbacks ----------------------------------------------------------------
    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def streams(self) -> list:
        """The subscriptions of the streams this runner reads (state, truth, commands, ESO)."""
        return [stream.subscription for stream in self._streams]

    def drain(self) -> None:
        """Take every sample the streams queued since the last drain (their callbacks log them)."""
        for stream in self._streams:
            stream.latest()

    def _sample_time(self, info: dict) -> float:
        """When the sample reached this process (DDS reception time, else its source time)."""
        ts = info.get("received_timestamp") or info.get("source_timestamp")
        return self.now() if self._sim_time or not ts else ts * 1e-9

    def _on_state(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.latest_state = msg
            self.log.att_t.append(t)
            self.log.att.append((msg.roll, msg.pitch, msg.yaw))

    def _on_truth(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.latest_truth = msg
            self.log.truth_t.append(t)
            self.log.truth.append((msg.roll, msg.pitch, msg.yaw))

    def _on_act(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.log.vane_t.append(t)
            self.log.vane.append((msg.torque_achieved.x, msg.torque_achieved.y))

    def _on_slots(self, msg: Any) -> None:
        with self.lock:
            self.latest_slots = msg
            self.slots_t = self.now()
            for s in msg.slots:
                if math.isfinite(s.estimated_mass) and s.magnet != s.MAGNET_OFF:
                    self.estimates[int(s.slot)] = float(s.estimated_mass)

    def _on_loads(self, msg: Any) -> None:
        with self.lock:
            self.latest_loads = msg

    def _on_eso(self, msg: Any, info: dict) -> None:
        with self.lock:
            if not self.eso_modes or self.eso_modes[-1][1] != msg.mode:
                self.eso_modes.append((self._sample_time(info), int(msg.mode)))
            self.latest_eso = msg

    # --- setpoints -------------------------------------------------------------------------
    def total_mass_kg(self) -> float:
        return self.vehicle.body.mass_kg + self.load_mass_kg

    def _publish_setpoint(self) -> None:
        self.drain()
        with self.lock:
            ref = S.Reference(self.ref.roll, self.ref.pitch, self.ref.yaw, self.ref.altitude_m,
                              self.ref.climb_rate_m_s)
            state = self.latest_state
            self.log.ref_t.append(self.now())
            self.log.ref.append(ref.as_tuple())
        msg = self.AttitudeSetpoint()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "ned"
        msg.roll, msg.pitch, msg.yaw = ref.roll, ref.pitch, ref.yaw
        g = self.vehicle.body.gravity_m_s2
        hover = self.total_mass_kg() * g
        mode = self.sc.thrust_mode
        if not self.thrust_on:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = 0.0
        elif mode == "altitude":
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_ALTITUDE
            msg.altitude = ref.altitude_m
            msg.climb_rate = ref.climb_rate_m_s
            msg.thrust = hover
        elif mode == "pilot" and state is not None:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = S.pilot_thrust_n(self.total_mass_kg(), g, ref, -state.position.z,
                                          -state.velocity.z, state.roll, state.pitch)
        else:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = self.sc.thrust_n if math.isfinite(self.sc.thrust_n) else hover
        self.pub_sp.publish(msg)

    def set_ref(self, ref: S.Reference) -> None:
        with self.lock:
            self.ref = ref

    def event(self, event_type: str, **data: Any) -> None:
        payload = dict(type=event_type, t=round(self.now(), 4), **data)
        self.pub_ev.publish(self.String(data=json.dumps(payload)))

    # --- services --------------------------------------------------------------------------
    def call(self, client: Any, request: Any, timeout: float = 10.0) -> Any:
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"service {client.srv_name} is not available (waited {timeout:g} s)")
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f"no reply from {client.srv_name} within {timeout:g} s")
            time.sleep(0.002)
        return future.result()

    def magnets_on(self, slots: tuple[int, ...], timeout: float = 2.0) -> bool:
        """Wait until the flight board reports the slots' magnets on (board/status duty), as a
        person handing over a load waits for the magnet; False after ``timeout`` (or when no
        board reports at all: a graph without a board link)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            board = self.latest_board
            if board is None:
                return False
            duty = list(board.magnet_duty_reported)
            if all(len(duty) >= s and duty[s - 1] >= 0.5 for s in slots):
                return True
            time.sleep(0.01)
        return False

    def slot_state(self, newer_than: float, timeout: float = 2.0) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.latest_slots is not None and self.slots_t > newer_than:
                    return self.latest_slots
            time.sleep(0.01)
        with self.lock:
            return self.latest_slots
