"""The simulator facade: plant + actuator lags + payloads + magnets + mocap emulation + battery.

One :class:`Simulator` stands in for the *vehicle, its payloads, the OptiTrack system and the
flight board*; the same controller, allocator and slot manager run against it unchanged. It has
the small backend interface of Crazyswarm2's simulator: :meth:`Simulator.time` and
:meth:`Simulator.step` over typed records (:class:`ActuatorDemand` in, :class:`TrueState` out),
plus the payload operations a person performs (:meth:`attach_load`) and what the board does
(:meth:`set_magnets`).

Per physics step (1 kHz default): rotor speeds follow their command with a first-order lag, vane
servos with a rate limit and a first-order lag; the wrench comes from the same effectiveness
model the allocator inverts (:mod:`actuator_model`); thrust acts through the airframe reference
point, so with loads the shifted CG turns it into the load torque of Sec. IV-B; the rigid body
(:mod:`dynamics`) advances by RK4; magnet fields decay; every load's hold is checked with the
specific force it feels (:mod:`payloads`); the mocap emulator samples the reference point's
pose on its own schedule.

The parameter records are in :mod:`.sim_params`; the closed loop with the controller, the
mocap pipeline and the slot manager is :mod:`.closed_loop`.

Poses reported (truth and mocap) are of the airframe reference point — the bare vehicle's CG,
where the mocap rigid body's origin is defined — not of the shifting combined CG.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..allocation import actuator_model as AM
from ..payload.attachment import SlotError, check_slots, load_position_frd
from ..util import frames as F
from ..util.params import VehicleParams
from .dynamics import Gusts, RigidBody
from .mocap_emulator import MocapEmulator, MocapFrame
from .payloads import AttachResult, DropEvent, Load, Payloads
from .sim_params import (
    ActuatorParams,
    BatteryParams,
    BoardParams,
    ClockParams,
    InitialParams,
    NatNetParams,
    SimConfig,
    SimNodeParams,
)

# the parameter records live in sim_params; imported from here by the sim node and the tools
__all__ = ["ActuatorDemand", "ActuatorParams", "BatteryParams", "BoardParams", "ClockParams",
           "InitialParams", "NatNetParams", "SimConfig", "SimNodeParams", "Simulator", "TrueState"]

@dataclass(frozen=True)
class ActuatorDemand:
    """What the flight board drives: rotor speeds (rad/s), vane angles (vane units), armed."""

    rotor_speed_rad_s: tuple[float, float] | np.ndarray = (0.0, 0.0)
    vane_angle: tuple[float, float, float, float] | np.ndarray = (0.0, 0.0, 0.0, 0.0)
    armed: bool = False


@dataclass(frozen=True)
class TrueState:
    """Truth of the airframe reference point at :attr:`time_s` (NED / FRD)."""

    time_s: float
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    q_ned_frd: np.ndarray
    roll: float
    pitch: float
    yaw: float
    body_rate_frd: np.ndarray
    accel_ned: np.ndarray               # CG acceleration
    grounded: bool
    rotor_speed_rad_s: np.ndarray       # actual (lagged) rotor speeds
    vane_angle: np.ndarray              # actual vane angles
    thrust_n: float
    torque_frd: np.ndarray              # actuator torque (without load torque)
    mass_kg: float                      # vehicle + loads
    cg_offset_frd: np.ndarray
    armed: bool

    @property
    def altitude_m(self) -> float:
        return -float(self.position_ned[2])


class Simulator:
    """Vehicle + loads + magnets + mocap + battery, advanced in fixed physics steps."""

    def __init__(self, vehicle: VehicleParams = VehicleParams(), config: SimConfig | None = None,
                 *, command_timeout_s: float = 0.0) -> None:
        """``command_timeout_s`` > 0: the board's watchdog — armed and no demand for that long
        (simulated time) stops the rotors (vanes and magnets stay as they are). It runs from the
        first demand on, so an ``initial.hovering`` start holds its hover speeds until then."""
        config = SimConfig() if config is None else config
        self.vehicle = vehicle
        self.config = config
        if not (command_timeout_s >= 0.0 and math.isfinite(command_timeout_s)):
            raise ValueError(f"command_timeout_s = {command_timeout_s}: expected a time >= 0 s")
        self.command_timeout_s = float(command_timeout_s)
        self.dt_s = 1.0 / config.physics.rate_hz
        r, v = vehicle.rotor, vehicle.vane
        # The effectiveness model, read once from actuator_model (the allocator's model) into
        # floats for the 1 kHz loop; test_simulator checks this path equals
        # actuator_model.wrench_from_actuators to 1e-12.
        self._vm = tuple(float(x) for x in AM.vane_moment_matrix(v).ravel())
        self._ctz = (float(r.c_tz[0]), float(r.c_tz[1]))
        self._cmz = (float(r.c_mz[0]), float(r.c_mz[1]))
        self._airspeed = bool(v.airspeed_scaling)
        self._wref2 = float(v.hover_speed_ref_rad_s) ** 2
        lag = config.actuators.lag_enabled
        self._rotor_alpha = 1.0 if (not lag or r.time_constant_s <= 0) else \
            1.0 - math.exp(-self.dt_s / r.time_constant_s)
        self._servo_alpha = 1.0 if (not lag or v.servo_time_constant_s <= 0) else \
            1.0 - math.exp(-self.dt_s / v.servo_time_constant_s)
        self._servo_step = math.inf if not lag else v.servo_rate_max * self.dt_s
        self.reset()

    # --- Crazyswarm2-style backend interface ------------------------------------------------
    def time(self) -> float:
        """Simulated time (s), an exact multiple of the physics step."""
        return self._k * self.dt_s

    @property
    def step_count(self) -> int:
        """Physics steps since the last reset (:meth:`time` = step_count * dt_s)."""
        return self._k

    def next_mocap_arrival_s(self) -> float:
        """Earliest time the next mocap frame can arrive (a lower bound: jitter may delay it)."""
        return self.mocap.next_arrival_s()

    def set_external_torque(self, torque_frd: Sequence[float]) -> None:
        """A disturbance torque about the CG (N m, FRD) held from now on (zeros: none); e.g. the
        load torque of a payload without modelling its mass."""
        tx, ty, tz = (float(x) for x in torque_frd)
        if not math.isfinite(tx + ty + tz):
            raise ValueError(f"external torque {torque_frd}: expected finite values")
        self._ext = (tx, ty, tz)

    def reset(self, initial: InitialParams | None = None) -> TrueState:
        """Back to the initial condition: no loads, magnets off, actuators as the condition says."""
        cfg = self.config
        init = initial or cfg.initial
        self._k = 0
        self.payloads = Payloads(self.vehicle)
        mp = self.payloads.mass_properties
        self.body = RigidBody(mp.mass_kg, mp.inertia_kg_m2, self.vehicle.body.gravity_m_s2,
                              cfg.physics, cfg.ground)
        self.gusts = Gusts(cfg.gust, self.dt_s, cfg.seed)
        self.mocap = MocapEmulator(cfg.mocap)
        self._c = (0.0, 0.0, 0.0)
        self._ext = (0.0, 0.0, 0.0)
        q = F.quat_from_euler_zyx(0.0, 0.0, init.yaw_rad)
        z = cfg.ground.floor_z_ned_m - init.altitude_m
        if cfg.ground.enabled:
            z = min(z, self.body.rest_z())
        self.body.set_state((init.north_m, init.east_m, z), (0, 0, 0), q, (0, 0, 0))
        self.demand = ActuatorDemand()
        self._cmd_w = [0.0, 0.0]
        self._cmd_d = [0.0, 0.0, 0.0, 0.0]
        self.rotor = [0.0, 0.0]
        self.vane = [0.0, 0.0, 0.0, 0.0]
        self._vane_rl = [0.0, 0.0, 0.0, 0.0]
        self.armed = False
        # the watchdog runs from the first demand on: a hovering start holds until then
        self._last_demand_s: float | None = None
        self.holding_initial_hover = False
        self.held_demands = 0
        if init.hovering and not self.body.grounded:
            self.holding_initial_hover = True
            w2 = AM.rotor_speed_sq_for(mp.mass_kg * self.vehicle.body.gravity_m_s2, 0.0,
                                       self.vehicle.rotor)
            w = [math.sqrt(max(float(x), 0.0)) for x in w2]
            self.rotor = list(w)
            self._cmd_w = list(w)
            self.armed = True
            self.demand = ActuatorDemand(tuple(w), (0.0, 0.0, 0.0, 0.0), True)
        self._wrench = self._wrench_now()
        self.events: list[DropEvent] = []
        self.charge_used_ah = 0.0
        self.battery_current_a = 0.0
        self.watchdog_trips = 0
        self.rejected_demands = 0
        self.demands = 0
        self.mocap.reset(0.0)
        return self.true_state()

    def set_demand(self, demand: ActuatorDemand | object) -> bool:
        """Take a new actuator demand (anything with rotor_speed_rad_s, vane_angle, armed).

        Non-finite or mis-shaped demands are dropped and counted (the last good one stays)."""
        try:
            w = [float(x) for x in demand.rotor_speed_rad_s]  # type: ignore[attr-defined]
            d = [float(x) for x in demand.vane_angle]  # type: ignore[attr-defined]
            armed = bool(demand.armed)  # type: ignore[attr-defined]
        except (AttributeError, TypeError, ValueError):
            self.rejected_demands += 1
            return False
        if len(w) != 2 or len(d) != 4 or not all(map(math.isfinite, w + d)):
            self.rejected_demands += 1
            return False
        if self.holding_initial_hover:
            if not armed:
                # a hovering start is flown (as by a safety pilot) until the first armed demand:
                # the disarmed output of a controller that is not armed yet is not applied
                self.held_demands += 1
                return True
            self.holding_initial_hover = False
        wmax = self.vehicle.rotor.speed_max_rad_s
        dmax = self.vehicle.vane.deflection_max
        self.armed = armed
        self._cmd_w = [min(max(x, 0.0), wmax) if armed else 0.0 for x in w]
        self._cmd_d = [min(max(x, -dmax), dmax) for x in d]
        self.demand = demand  # type: ignore[assignment]
        self._last_demand_s = self.time()
        self.demands += 1
        return True

    def step(self, action: ActuatorDemand | object | None = None,
             duration_s: float | None = None) -> TrueState:
        """Apply ``action`` (None: keep the last demand) and advance ``duration_s`` (None: 1 step)."""
        if action is not None:
            self.set_demand(action)
        n = 1 if duration_s is None else max(0, int(round(duration_s / self.dt_s)))
        self.advance(n)
        return self.true_state()

    def advance(self, n_steps: int) -> None:
        """The physics loop, ``n_steps`` fixed steps (no TrueState built: fast)."""
        body = self.body
        gusts = self.gusts
        mocap = self.mocap
        pay = self.payloads
        dt = self.dt_s
        timeout = self.command_timeout_s
        magnets = pay.magnets
        step = body.step
        zero3 = (0.0, 0.0, 0.0)
        for _ in range(n_steps):
            if timeout > 0.0 and self.armed and self._last_demand_s is not None and \
                    self._k * dt - self._last_demand_s > timeout:
                self.armed = False
                self._cmd_w = [0.0, 0.0]
                self.watchdog_trips += 1
            if self._advance_actuators():
                self._wrench = self._wrench_now()
            thrust, tx, ty, tz = self._wrench
            ex, ey, ez = self._ext
            if ex or ey or ez:
                tx, ty, tz = tx + ex, ty + ey, tz + ez
            cx, cy, _ = self._c
            # thrust (0, 0, -T) through the reference point at -c from the CG: (-c) x F
            if gusts.active:
                gusts.advance()
                gt = gusts.torque_frd
                step((0.0, 0.0, -thrust),
                     (tx + cy * thrust + gt[0], ty - cx * thrust + gt[1], tz + gt[2]),
                     gusts.force_ned)
            else:
                step((0.0, 0.0, -thrust), (tx + cy * thrust, ty - cx * thrust, tz), zero3)
            self._k += 1
            if magnets._decaying:
                magnets.advance(dt)
            if pay.loads:
                self._check_loads()
            now = self._k * dt
            if mocap.next_capture_s <= now + 1e-12:
                p, q = self._reference_pose()
                mocap.capture(now, p, q)
        # battery, integrated per call with the current thrust
        self._battery_update(n_steps * dt)

    # --- actuators ---------------------------------------------------------------------------
    def _advance_actuators(self) -> bool:
        """Rotor lag, servo rate limit + lag; True if any actual actuator value changed."""
        changed = False
        w, cw = self.rotor, self._cmd_w
        if w[0] != cw[0] or w[1] != cw[1]:
            a = self._rotor_alpha
            for i in (0, 1):
                e = cw[i] - w[i]
                w[i] = cw[i] if -1e-9 < e < 1e-9 else w[i] + a * e
            changed = True
        v, cd = self.vane, self._cmd_d
        if v != cd:
            rl = self._vane_rl
            b, smax = self._servo_alpha, self._servo_step
            for i in range(4):
                e = cd[i] - rl[i]
                rl[i] = rl[i] + (e if -smax <= e <= smax else (smax if e > 0 else -smax))
                e = rl[i] - v[i]
                v[i] = rl[i] if -1e-9 < e < 1e-9 else v[i] + b * e
            changed = True
        return changed

    def _wrench_now(self) -> tuple[float, float, float, float]:
        """(thrust, tau_x, tau_y, tau_z) of the actual actuators, actuator_model's equations."""
        w1, w2 = self.rotor
        s1, s2 = w1 * w1, w2 * w2
        d1, d2, d3, d4 = self.vane
        m = self._vm
        k = 0.5 * (s1 + s2) / self._wref2 if self._airspeed else 1.0
        thrust = self._ctz[0] * s1 + self._ctz[1] * s2
        tx = (m[0] * d1 + m[1] * d2 + m[2] * d3 + m[3] * d4) * k
        ty = (m[4] * d1 + m[5] * d2 + m[6] * d3 + m[7] * d4) * k
        tz = (m[8] * d1 + m[9] * d2 + m[10] * d3 + m[11] * d4) * k + \
            self._cmz[0] * s1 + self._cmz[1] * s2
        return thrust, tx, ty, tz

    # --- loads -------------------------------------------------------------------------------
    def _specific_force_down(self, position_frd: Sequence[float],
                             r: tuple[float, ...] | None = None) -> float:
        """Body-z component of (g - a) at a load CG (FRD from the reference point), m/s^2.

        The load's apparent weight per kg: g at hover, more when accelerating upwards, and the
        rotational part w_dot x rho + w x (w x rho) of the load point's acceleration included."""
        b = self.body
        s = b.s
        if r is None:
            r = b.rotation()
        ax, ay, az = b.accel_ned
        wp, wq, wr = s[10], s[11], s[12]
        dp, dq, _ = b.ang_accel_frd
        cx, cy, cz = self._c
        px, py, pz = position_frd[0] - cx, position_frd[1] - cy, position_frd[2] - cz
        # z of w x (w x rho) + w_dot x rho
        ux, uy = wq * pz - wr * py, wr * px - wp * pz
        rel_z = dp * py - dq * px + wp * uy - wq * ux
        return r[2] * (-ax) + r[5] * (-ay) + r[8] * (b.gravity - az) - rel_z

    def _check_loads(self) -> None:
        pay = self.payloads
        if not pay.loads:
            return
        r = self.body.rotation()
        forces = [self._specific_force_down(load.position_frd, r) for load in pay.loads]
        dropped = pay.check(self._k * self.dt_s, forces)
        if dropped:
            self.events.extend(dropped)
            self._apply_mass_properties()

    def attach_load(self, slots: Sequence[int], mass_kg: float) -> AttachResult:
        """A person hands a load of ``mass_kg`` to one slot or two adjacent slots."""
        try:
            where = load_position_frd(check_slots(list(slots), self.vehicle.slots),
                                      self.vehicle.slots)
        except (SlotError, TypeError, ValueError):
            where = np.zeros(3)      # Payloads.attach reports the bad slot list
        result = self.payloads.attach(slots, mass_kg, self.time(), self._specific_force_down(where))
        if result.success:
            self._apply_mass_properties()
        return result

    def set_magnets(self, duty: Sequence[float]) -> int:
        """The board's magnet outputs (8 duties 0..1, index 0 = slot 1); returns values rejected."""
        bad = self.payloads.magnets.command(duty)
        if self.payloads.loads:
            self._check_loads()
        return bad

    def _apply_mass_properties(self) -> None:
        """Re-anchor the CG after a load change: reference-point pose and velocity, rates kept."""
        mp = self.payloads.mass_properties
        b = self.body
        s = b.s
        r = np.array(b.rotation()).reshape(3, 3)
        w = np.array(s[10:13])
        c_old = np.array(self._c)
        c_new = np.asarray(mp.cg_offset_frd, dtype=float)
        p_ref = np.array(s[0:3]) - r @ c_old
        v_ref = np.array(s[3:6]) - r @ np.cross(w, c_old)
        p_cg = p_ref + r @ c_new
        v_cg = v_ref + r @ np.cross(w, c_new)
        grounded = b.grounded
        b.set_mass_properties(mp.mass_kg, mp.inertia_kg_m2)
        b.s = [*map(float, p_cg), *map(float, v_cg), *s[6:10], *s[10:13]]
        b.grounded = grounded
        self._c = tuple(float(x) for x in c_new)

    def pop_events(self) -> list[DropEvent]:
        out, self.events = self.events, []
        return out

    # --- outputs -----------------------------------------------------------------------------
    def _reference_pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        s = self.body.s
        cx, cy, cz = self._c
        if cx == 0.0 and cy == 0.0 and cz == 0.0:
            return (s[0], s[1], s[2]), (s[6], s[7], s[8], s[9])
        r = self.body.rotation()
        return ((s[0] - (r[0] * cx + r[1] * cy + r[2] * cz),
                 s[1] - (r[3] * cx + r[4] * cy + r[5] * cz),
                 s[2] - (r[6] * cx + r[7] * cy + r[8] * cz)), (s[6], s[7], s[8], s[9]))

    def pop_mocap(self, now_s: float | None = None) -> list[MocapFrame]:
        """Mocap frames delivered by ``now_s`` (default: the current simulated time)."""
        return self.mocap.pop_ready(self.time() if now_s is None else now_s)

    def kinematics(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                  tuple[float, float, float, float], tuple[float, float, float]]:
        """Reference-point position and velocity (NED), q_ned_frd and body rates (FRD) as plain
        floats: the fast subset of :meth:`true_state` for publishing at high rates."""
        s = self.body.s
        p, q = self._reference_pose()
        wp, wq, wr = s[10], s[11], s[12]
        cx, cy, cz = self._c
        vx, vy, vz = s[3], s[4], s[5]
        if cx or cy or cz:
            r = self.body.rotation()
            ux, uy, uz = wq * cz - wr * cy, wr * cx - wp * cz, wp * cy - wq * cx   # w x c
            vx -= r[0] * ux + r[1] * uy + r[2] * uz
            vy -= r[3] * ux + r[4] * uy + r[5] * uz
            vz -= r[6] * ux + r[7] * uy + r[8] * uz
        return p, (vx, vy, vz), q, (wp, wq, wr)

    def true_state(self) -> TrueState:
        b = self.body
        s = b.s
        p, q = self._reference_pose()
        qa = np.array(q)
        r = np.array(b.rotation()).reshape(3, 3)
        w = np.array(s[10:13])
        c = np.array(self._c)
        v_ref = np.array(s[3:6]) - r @ np.cross(w, c)
        roll, pitch, yaw = F.euler_zyx_from_quat(qa)
        thrust, tx, ty, tz = self._wrench
        mp = self.payloads.mass_properties
        return TrueState(self.time(), np.array(p), v_ref, qa, roll, pitch, yaw, w,
                         np.array(b.accel_ned), b.grounded, np.array(self.rotor),
                         np.array(self.vane), thrust, np.array([tx, ty, tz]), mp.mass_kg, c,
                         self.armed)

    @property
    def loads(self) -> tuple[Load, ...]:
        return tuple(self.payloads.loads)

    # --- battery -----------------------------------------------------------------------------
    def _battery_update(self, dt_s: float) -> None:
        bp = self.config.battery
        hover = self.vehicle.hover_thrust_n
        t = max(self._wrench[0], 0.0)
        self.battery_current_a = bp.idle_current_a + bp.hover_current_a * (t / hover) ** 1.5
        self.charge_used_ah += self.battery_current_a * dt_s / 3600.0

    @property
    def battery_voltage_v(self) -> float:
        bp = self.config.battery
        frac = min(max(self.charge_used_ah / bp.capacity_ah, 0.0), 1.0)
        ocv = bp.voltage_full_v - (bp.voltage_full_v - bp.voltage_empty_v) * frac
        return ocv - bp.internal_resistance_ohm * self.battery_current_a

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.charge_used_ah / self.config.battery.capacity_ah)
