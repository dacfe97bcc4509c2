"""The load-step scenario of the closed loop: hovering, a load torque about the roll axis steps on.

:func:`roll_load_step` flies :class:`.closed_loop.ClosedLoop` (emulated mocap -> mocap pipeline
-> attitude controller -> allocator -> servo model -> plant) at hover and applies a roll torque
step - a load handed onto a slot, without its mass - through ``set_external_torque``. The plant
is the rigid roll axis (:class:`.roll_axis.RollAxisPlant`, the model the controller defaults were
tuned on) or, with ``plant="6dof"``, the full :class:`.sim.Simulator` hovering at 1 m.
It measures the roll deviation after the step: peak,
recovery into a band and IAE. The tuning benchmark (ductopus_ros/bench/control.py) and the
controller tests use it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..allocation.actuator_allocator import Allocator
from ..control.attitude_controller import AttitudeController, ControllerConfig, Setpoint
from ..mocap.mocap_ingest import FilterParams
from ..util.params import VehicleParams
from .closed_loop import ClosedLoop, LoopConfig
from .dynamics import PhysicsParams
from .mocap_emulator import MocapParams
from .roll_axis import RollAxisConfig, RollAxisPlant
from .sim import Simulator
from .sim_params import InitialParams, SimConfig

PLANTS = ("roll_axis", "6dof")


@dataclass(frozen=True)
class LoadStepResult:
    """Roll response of :func:`roll_load_step` (one row per control step)."""

    t_s: np.ndarray
    roll_rad: np.ndarray
    torque_cmd_n_m: np.ndarray
    load_torque_n_m: float
    step_time_s: float
    peak_deviation_deg: float
    recovery_time_s: float           # after the step, until |roll| stays below recovery_band
    iae_rad_s: float                 # integral of |roll| from the step to the end
    tick_times_s: np.ndarray         # CPU time of each AttitudeController.step (time_ticks)


class _TimedController:
    """The controller with the thread CPU time of every step recorded."""

    def __init__(self, controller: AttitudeController) -> None:
        self._ctl = controller
        self.ticks: list[float] = []

    def step(self, *args, **kwargs):
        t0 = time.thread_time_ns()
        out = self._ctl.step(*args, **kwargs)
        self.ticks.append((time.thread_time_ns() - t0) * 1e-9)
        return out

    def __getattr__(self, name):
        return getattr(self._ctl, name)


def roll_load_step(vehicle: VehicleParams, config: ControllerConfig, *,
                   load_torque_n_m: float = 0.11, step_time_s: float = 0.5,
                   initial_load_torque_n_m: float = 0.0,
                   duration_s: float = 2.5, mocap_rate_hz: float = 120.0,
                   mocap_latency_s: float = 0.005, control_rate_hz: float = 200.0,
                   physics_dt_s: float = 0.0005, recovery_band_deg: float = 0.5,
                   measurement_noise_rad: float = 0.0001, rate_cutoff_hz: float = 30.0,
                   seed: int = 1, time_ticks: bool = False,
                   plant: str = "roll_axis") -> LoadStepResult:
    """Hover at 1 m, a roll load torque ``initial_load_torque_n_m`` from the start and
    ``load_torque_n_m`` more from ``step_time_s``; mocap at ``mocap_rate_hz`` with
    ``mocap_latency_s`` (no jitter) and white attitude noise ``measurement_noise_rad`` (roll only
    on the roll-axis plant), body rates
    low-passed at ``rate_cutoff_hz`` by the mocap pipeline; the controller steps on each state and
    on a ``control_rate_hz`` tick, armed on the first state."""
    mocap = MocapParams(rate_hz=mocap_rate_hz, latency_s=mocap_latency_s, latency_jitter_s=0.0,
                        attitude_noise_rad=measurement_noise_rad, seed=seed)
    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r}: expected one of {PLANTS}")
    if plant == "6dof":
        sim = Simulator(vehicle, SimConfig(
            physics=replace(PhysicsParams(), rate_hz=1.0 / physics_dt_s),
            initial=InitialParams(altitude_m=1.0, hovering=True), mocap=mocap, seed=seed))
    else:
        sim = RollAxisPlant(vehicle, RollAxisConfig(
            physics_dt_s, replace(mocap, attitude_noise_rad=0.0, position_noise_m=0.0),
            roll_noise_rad=measurement_noise_rad, seed=seed))
    ctl = AttitudeController(vehicle, config)
    timed = _TimedController(ctl) if time_ticks else ctl
    loop = ClosedLoop(sim, timed, Allocator(vehicle),  # type: ignore[arg-type]
                      config=LoopConfig(control_rate_hz=control_rate_hz,
                                        filter=FilterParams(rate_cutoff_hz=rate_cutoff_hz)))
    sim.set_external_torque((initial_load_torque_n_m, 0.0, 0.0))
    loop.at(step_time_s, lambda: sim.set_external_torque(
        (initial_load_torque_n_m + load_torque_n_m, 0.0, 0.0)))
    log = loop.run(duration_s, Setpoint(thrust_n=vehicle.hover_thrust_n))
    t, roll = log.time_s, log.roll
    after = t >= step_time_s
    dev = np.abs(roll[after])
    ta = t[after]
    band = math.radians(recovery_band_deg)
    outside = np.nonzero(dev > band)[0]
    recovery = 0.0 if outside.size == 0 else float(ta[min(outside[-1] + 1, ta.size - 1)]
                                                   - step_time_s)
    if outside.size and outside[-1] == dev.size - 1:
        recovery = math.inf
    iae = float(np.sum(0.5 * (dev[1:] + dev[:-1]) * np.diff(ta))) if dev.size > 1 else 0.0
    ticks = np.array(timed.ticks) if time_ticks else np.zeros(0)
    return LoadStepResult(t, roll, log.torque_frd[:, 0], load_torque_n_m, step_time_s,
                          math.degrees(float(dev.max())) if dev.size else 0.0, recovery, iae, ticks)
