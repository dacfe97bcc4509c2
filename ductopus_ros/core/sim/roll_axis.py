"""The rigid roll axis at hover: the reduced plant the controller defaults were tuned on.

:class:`RollAxisPlant` is I_x phi'' = tau_vane + tau_load with the real actuator path: the vane
angles the allocator demands, a first-order servo lag whose rate is clipped at the servo slew
limit, and :func:`actuator_model.wrench_from_actuators` for the roll torque the vanes produce at
hover rotor speed. It presents the part of :class:`.sim.Simulator`'s interface the closed loop
uses (:mod:`.closed_loop`), with its own :class:`.mocap_emulator.MocapEmulator` sampling the roll
attitude, so the same loop - mocap pipeline, controller, allocator - flies either plant.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..allocation import actuator_model as AM
from ..util import frames as F
from ..util.params import VehicleParams
from .mocap_emulator import MocapEmulator, MocapFrame, MocapParams


@dataclass(frozen=True)
class RollAxisConfig:
    """Integration step and the mocap of the roll-axis plant. The attitude noise is on the roll
    angle only (``roll_noise_rad``, white, seeded by ``seed``): the emulator's own noise, which
    perturbs all three axes, is off, so the other axes' controllers see no noise to spend the
    shared vanes' slew on."""

    physics_dt_s: float = 0.0005
    mocap: MocapParams = MocapParams(latency_jitter_s=0.0, attitude_noise_rad=0.0,
                                     position_noise_m=0.0)
    roll_noise_rad: float = 0.0001
    seed: int = 1


class RollAxisPlant:
    """Roll axis of the hovering vehicle; rotor speeds stay at hover, only the vanes act."""

    def __init__(self, vehicle: VehicleParams, config: RollAxisConfig = RollAxisConfig()) -> None:
        self.vehicle = vehicle
        self.config = config
        self.dt_s = config.physics_dt_s
        self.mocap = MocapEmulator(config.mocap)
        self._inertia = float(vehicle.body.inertia_kg_m2[0])
        w2 = AM.rotor_speed_sq_for(vehicle.hover_thrust_n, 0.0, vehicle.rotor)
        self._rotor = np.sqrt(np.maximum(np.asarray(w2, dtype=float), 0.0))
        self._k = 0
        self.roll = 0.0
        self.rate = 0.0
        self._vanes = np.zeros(4)
        self._vane_cmd = np.zeros(4)
        self._load = 0.0
        self._torque = 0.0
        self._rng = np.random.default_rng(config.seed)

    @property
    def step_count(self) -> int:
        return self._k

    def time(self) -> float:
        return self._k * self.dt_s

    def set_external_torque(self, torque_frd: Sequence[float]) -> None:
        """The load torque about the roll axis (only the x component acts)."""
        self._load = float(torque_frd[0])

    def set_demand(self, demand) -> bool:
        """The allocator's vane angles (rotor speeds are held at hover)."""
        self._vane_cmd = np.asarray(demand.vane_angle, dtype=float).copy()
        return True

    def set_magnets(self, duty: Sequence[float]) -> int:
        return 0

    def advance(self, n_steps: int) -> None:
        v = self.vehicle.vane
        dt = self.dt_s
        tau_servo = v.servo_time_constant_s
        slew = v.servo_rate_max * dt
        for _ in range(n_steps):
            t = self._k * dt
            if self.mocap.due(t):
                sigma = self.config.roll_noise_rad
                noise = float(self._rng.normal(0.0, sigma)) if sigma > 0 else 0.0
                self.mocap.capture(t, (0.0, 0.0, 0.0),
                                   F.quat_from_euler_zyx(self.roll + noise, 0.0, 0.0))
            dv = (self._vane_cmd - self._vanes) * (dt / max(tau_servo, dt)) if tau_servo > 0 \
                else self._vane_cmd - self._vanes
            self._vanes = self._vanes + np.clip(dv, -slew, slew)
            self._torque = float(AM.wrench_from_actuators(self._rotor, self._vanes,
                                                           self.vehicle.rotor, v).torque_n_m[0])
            self.rate += (self._torque + self._load) / self._inertia * dt
            self.roll += self.rate * dt
            self._k += 1

    def next_mocap_arrival_s(self) -> float:
        return self.mocap.next_arrival_s()

    def pop_mocap(self, now_s: float | None = None) -> list[MocapFrame]:
        return self.mocap.pop_ready(self.time() if now_s is None else now_s)

    def kinematics(self):
        q = F.quat_from_euler_zyx(self.roll, 0.0, 0.0)
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tuple(float(x) for x in q), (self.rate, 0.0, 0.0)
