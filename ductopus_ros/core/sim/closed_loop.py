"""The one ROS-free closed loop: the node graph's pieces wired without the middleware.

Per physics step of :class:`.sim.Simulator` the loop does what the nodes do, in their order:

* the emulated mocap (:mod:`.mocap_emulator`, inside the simulator) delivers frames at their
  arrival time; each goes through the real mocap pipeline
  (:class:`core.mocap.mocap_ingest.MocapPipeline`: health checks, Euler angles, filtered rates and
  velocity) and becomes the controller's :class:`StateSample` exactly as the attitude_controller
  node builds it from ``state`` (valid = tracking valid and not stale, age = arrival - capture);
  ``measurement="truth"`` feeds the true state on the control tick instead (sim publish_state);
* the :class:`AttitudeController` steps on every state at its arrival and on a fixed-rate tick
  between states (predict-only), fed the allocator's achieved wrench of the previous step;
* the :class:`Allocator` turns thrust and torque into rotor speeds and vane angles, which the
  simulator takes as the board's actuator demand (its actuator model: rotor lag, servo slew + lag);
* with a :class:`SlotManager` the board's magnets follow the manager's duties and the manager is
  fed every step's ESO output and ticked (the slot_manager node).

Between events (a control tick, a frame's earliest arrival, a scheduled action) the simulator
advances in one call: the same result as single steps, much faster. Scheduled actions
(:meth:`ClosedLoop.at`, :meth:`ClosedLoop.attach_at`) run at their time: a person handing a load
over, a magnet browning out on the board, a disturbance torque switched on.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..allocation.actuator_allocator import AllocationResult, Allocator
from ..control.attitude_controller import (
    MODE_ARMED,
    MODE_DISARMED,
    MODE_FAILSAFE,
    AttitudeController,
    ControlOutput,
    Setpoint,
    StateSample,
)
from ..mocap.mocap_ingest import FilterParams, HealthParams, MocapPipeline, PoseSample
from ..payload.slot_manager import EsoSample, SlotManager
from ..util import frames as F
from .mocap_emulator import MocapFrame
from .roll_axis import RollAxisPlant
from .sim import Simulator

MEASUREMENTS = ("mocap", "truth")
_FLYING = (MODE_ARMED, MODE_FAILSAFE)


@dataclass(frozen=True)
class LoopConfig:
    """How the loop runs the pieces (the mocap itself is configured in the simulator's
    ``SimConfig.mocap``: rate, latency, jitter, noise, dropouts)."""

    control_rate_hz: float = 200.0      # the controller's tick between states (scheduling.rate_hz)
    measurement: str = "mocap"          # mocap: emulator -> MocapPipeline; truth: the true state
    auto_arm: bool = True               # arm on the first valid state; no demand applied before
    health: HealthParams | None = None  # mocap_ingest health.*; None: defaults, nominal rate = sim
    filter: FilterParams | None = None  # mocap_ingest filter.* (rate and velocity low-passes)

    def __post_init__(self) -> None:
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"measurement = {self.measurement!r}: expected one of {MEASUREMENTS}")
        if not (self.control_rate_hz > 0.0 and math.isfinite(self.control_rate_hz)):
            raise ValueError(f"control_rate_hz = {self.control_rate_hz}: expected > 0")


@dataclass
class ClosedLoopLog:
    """One row per control step (numpy arrays): truth of the airframe reference point, the
    reference flown, the controller's demand and what the allocator achieved."""

    time_s: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    position_ned: np.ndarray
    reference: np.ndarray          # setpoint roll, pitch, yaw
    thrust_n: np.ndarray
    torque_frd: np.ndarray         # controller demand
    achieved_torque_frd: np.ndarray
    mode: np.ndarray


#: called after every control step with (now_s, controller output, allocation result)
StepObserver = Callable[[float, ControlOutput, AllocationResult], None]
SetpointSource = Setpoint | Callable[[float], Setpoint]


class ClosedLoop:
    """Simulator + mocap pipeline + controller + allocator (+ slot manager), see module docstring.

    ``sim`` is the 6-DOF :class:`.sim.Simulator` or the reduced :class:`.roll_axis.RollAxisPlant`
    (mocap measurement only; no loads, so no slot manager)."""

    def __init__(self, sim: Simulator | RollAxisPlant, controller: AttitudeController,
                 allocator: Allocator, *, config: LoopConfig = LoopConfig(),
                 slot_manager: SlotManager | None = None) -> None:
        self.sim = sim
        self.controller = controller
        self.allocator = allocator
        self.slot_manager = slot_manager
        self.config = config
        self.tick_s = 1.0 / config.control_rate_hz
        self.use_truth = config.measurement == "truth"
        health = config.health or HealthParams(nominal_rate_hz=sim.config.mocap.rate_hz)
        self.pipeline = MocapPipeline(health, config.filter or FilterParams())
        self.observers: list[StepObserver] = []
        self.control_steps = 0
        self.measurements = 0
        self._next_tick = sim.time()
        self._achieved: tuple[float, np.ndarray] | None = None
        self._armed_once = not config.auto_arm
        self._magnet_override: dict[int, float] = {}
        self._actions: list[tuple[float, int, Callable[[], None]]] = []
        self._action_seq = 0
        self._rows: list[tuple] = []

    # --- scenario -------------------------------------------------------------------------------
    def at(self, t_s: float, action: Callable[[], None]) -> None:
        """Run ``action()`` at simulated time ``t_s`` (at the first physics step at or after it,
        before that step's control step)."""
        heapq.heappush(self._actions, (float(t_s), self._action_seq, action))
        self._action_seq += 1

    def attach_at(self, t_s: float, slots: Sequence[int], mass_kg: float) -> None:
        """A person hands ``mass_kg`` to ``slots`` at ``t_s``."""
        self.at(t_s, lambda: self.sim.attach_load(list(slots), mass_kg))

    def force_magnet(self, slot: int, duty: float | None) -> None:
        """The board drives magnet ``slot`` (1-based) at ``duty`` whatever is commanded (a brown-out:
        0.0); None: follow the command again."""
        if duty is None:
            self._magnet_override.pop(slot, None)
        else:
            self._magnet_override[slot] = float(duty)
        if self.slot_manager is not None:
            self.drive_magnets()

    def arm(self) -> tuple[bool, str]:
        """Arm the controller now (as the operator does); returns (accepted, reason)."""
        ok, why = self.controller.arm(self.sim.time())
        self._armed_once = self._armed_once or ok
        return ok, why

    # --- running -------------------------------------------------------------------------------
    def run(self, duration_s: float, setpoint: SetpointSource, *,
            log: bool = True) -> ClosedLoopLog | None:
        """Fly ``duration_s`` of simulated time. ``setpoint``: a :class:`Setpoint`, or a function
        of the time since this call began returning one (evaluated at every control step)."""
        sim = self.sim
        dt = sim.dt_s
        t_start = sim.time()
        k_end = sim.step_count + int(round(duration_s / dt))
        sp_of = setpoint if callable(setpoint) else (lambda _t, sp=setpoint: sp)
        self._rows = []
        while sim.step_count < k_end:
            event = self._next_tick
            if not self.use_truth:
                event = min(event, sim.next_mocap_arrival_s())
            if self._actions:
                event = min(event, self._actions[0][0])
            sim.advance(min(self._steps_to(event), k_end - sim.step_count))
            now = sim.time()
            while self._actions and self._actions[0][0] <= now + 1e-12:
                heapq.heappop(self._actions)[2]()
            self._control(now, sp_of, t_start, log)
        if not log:
            return None
        return self._log()

    def _steps_to(self, event_s: float) -> int:
        """Physics steps (>= 1) to the first step at which ``event_s`` is due, by the very test
        the control step applies (``now + 1e-12 >= event``, now = step_count * dt_s)."""
        k, dt = self.sim.step_count, self.sim.dt_s
        n = max(1, math.ceil((event_s - k * dt) / dt))
        while n > 1 and (k + n - 1) * dt + 1e-12 >= event_s:
            n -= 1
        while (k + n) * dt + 1e-12 < event_s:
            n += 1
        return n

    def _measurements(self, now: float) -> list[StateSample]:
        if self.use_truth:
            if now + 1e-12 < self._next_tick:
                return []
            st = self.sim.true_state()
            return [StateSample(st.time_s, st.roll, st.pitch, st.yaw, tuple(st.body_rate_frd),
                                tuple(st.position_ned), tuple(st.velocity_ned), True)]
        out = []
        for frame in self.sim.pop_mocap(now):
            state = self.pipeline.process(self._pose_sample(frame, now))
            if state is not None:
                out.append(self._state_sample(state, now))
        stale = self.pipeline.check_stale(now)
        if stale is not None:
            out.append(self._state_sample(stale, now))
        return out

    @staticmethod
    def _pose_sample(frame: MocapFrame, now: float) -> PoseSample:
        """What mocap_ingest hands its pipeline for a NatNet frame (clocks already mapped)."""
        return PoseSample(frame.position_ned, frame.q_ned_frd, frame.tracking_valid,
                          frame.capture_time_s, frame.capture_time_s, now, frame.frame_number,
                          frame.mean_error_m)

    @staticmethod
    def _state_sample(st, now: float) -> StateSample:
        """The attitude_controller node's conversion of ``state`` (AttitudeState)."""
        return StateSample(st.capture_local_s, st.roll, st.pitch, st.yaw,
                           tuple(float(x) for x in st.body_rate_frd),
                           tuple(float(x) for x in st.position_ned),
                           tuple(float(x) for x in st.velocity_ned),
                           bool(st.tracking_valid and not st.stale),
                           age_s=now - st.capture_local_s)

    def _control(self, now: float, sp_of, t_start: float, log: bool) -> None:
        """The controller's steps at ``now`` (on states and on the tick), then the outputs."""
        ctl = self.controller
        measurements = self._measurements(now)
        tick_due = now + 1e-12 >= self._next_tick
        if not measurements and not tick_due:
            return
        sp = sp_of(now - t_start)
        out = None
        for m in measurements:
            out = ctl.step(now, m, sp, self._achieved)
            self.measurements += 1
            if not self._armed_once and ctl.mode == MODE_DISARMED and m.valid:
                self._armed_once = ctl.arm(now)[0]
                out = ctl.step(now, None, sp, self._achieved)
        if out is None and tick_due:
            out = ctl.step(now, None, sp, self._achieved)
        if tick_due:
            self._next_tick += self.tick_s
        if out is None or not self._armed_once:
            return      # auto_arm: keep the initial condition until the controller is armed
        self._output(now, out, sp, log)

    def _output(self, now: float, out: ControlOutput, sp: Setpoint, log: bool) -> None:
        sim = self.sim
        self.control_steps += 1
        res = self.allocator.allocate(out.thrust_n, out.torque_frd, out.mode in _FLYING)
        self._achieved = (res.thrust_n, res.torque_frd)
        sim.set_demand(res)
        mgr = self.slot_manager
        if mgr is not None:
            self.drive_magnets(now)
            e = out.eso
            mgr.on_eso(EsoSample(now, out.mode == MODE_ARMED, tuple(e.disturbance_torque),
                                 tuple(e.z2), e.estimated_mass), now)
            mgr.tick(now)
        for obs in self.observers:
            obs(now, out, res)
        if log:
            p, _, q, _ = sim.kinematics()
            roll, pitch, yaw = F.euler_zyx_from_quat(q)
            self._rows.append((now, roll, pitch, yaw, p, (sp.roll, sp.pitch, sp.yaw), out.thrust_n,
                               tuple(out.torque_frd), tuple(res.torque_frd), out.mode))

    def drive_magnets(self, now: float | None = None) -> None:
        """Set the board's magnets to the slot manager's duties now (the loop does it on every
        control step; call it right after a request that must act before the next one)."""
        now = self.sim.time() if now is None else now
        duties = list(self.slot_manager.duties(now))
        for slot, duty in self._magnet_override.items():
            duties[slot - 1] = duty
        self.sim.set_magnets(duties)

    def _log(self) -> ClosedLoopLog:
        rows = self._rows
        self._rows = []
        if not rows:
            z, z3 = np.zeros(0), np.zeros((0, 3))
            return ClosedLoopLog(z, z, z, z, z3, z3, z, z3, z3, z)
        cols = list(zip(*rows, strict=True))
        return ClosedLoopLog(*(np.array(c) for c in cols))
