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

Poses reported (truth and mocap) are of the airframe reference point — the bare vehicle's CG,
where the mocap rigid body's origin is defined — not of the shifting combined CG.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..allocation import actuator_model as AM
from ..payload.attachment import SlotError, check_slots, load_position_frd
from ..util import frames as F
from ..util.params import VehicleParams, spec
from .dynamics import GroundParams, GustParams, Gusts, PhysicsParams, RigidBody
from .mocap_emulator import MocapEmulator, MocapFrame, MocapParams
from .payloads import AttachResult, DropEvent, Load, Payloads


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

    def __init__(self, vehicle: VehicleParams = VehicleParams(), config: SimConfig = SimConfig(),
                 *, command_timeout_s: float = 0.0) -> None:
        """``command_timeout_s`` > 0: the board's watchdog — armed and no demand for that long
        (simulated time) stops the rotors (vanes and magnets stay as they are). It runs from the
        first demand on, so an ``initial.hovering`` start holds its hover speeds until then."""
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


# ----------------------------------------------------------------------------------------------
# ROS-free closed loop: the simulator with the project's own controller and allocator
# ----------------------------------------------------------------------------------------------

@dataclass
class ClosedLoopLog:
    """What :class:`CoreClosedLoop` recorded, one row per control step (numpy arrays)."""

    time_s: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    position_ned: np.ndarray
    thrust_n: np.ndarray
    torque_frd: np.ndarray
    mode: np.ndarray


class CoreClosedLoop:
    """Simulator + :class:`controller.AttitudeController` + :class:`allocation.Allocator`, no ROS.

    The controller steps on every mocap frame as it arrives (the state derived from the frame as
    mocap_ingest would: ZYX angles, body rates and velocity from consecutive frames) and on a
    fixed-rate tick between frames (predict-only), fed the allocator's achieved wrench — the
    node graph's timing, without the middleware. ``use_truth`` feeds the true state instead.
    """

    def __init__(self, sim: Simulator, controller, allocator, *, control_rate_hz: float = 200.0,
                 use_truth: bool = False) -> None:
        self.sim = sim
        self.controller = controller
        self.allocator = allocator
        self.tick_s = 1.0 / control_rate_hz
        self.use_truth = use_truth
        self._next_tick = sim.time()
        self._achieved = None
        self._prev_frame: MocapFrame | None = None
        self.control_steps = 0
        self.measurements = 0
        self._armed_once = False

    def _sample(self, frame: MocapFrame, now_s: float):
        from ..control.attitude_controller import StateSample

        prev = self._prev_frame
        self._prev_frame = frame
        q = np.array(frame.q_ned_frd)
        rate = (0.0, 0.0, 0.0)
        vel = (0.0, 0.0, 0.0)
        if prev is not None and frame.capture_time_s > prev.capture_time_s:
            dt = frame.capture_time_s - prev.capture_time_s
            rate = tuple(float(x) for x in F.body_rate_from_quats(prev.q_ned_frd, q, dt))
            vel = tuple((a - b) / dt for a, b in zip(frame.position_ned, prev.position_ned, strict=True))
        roll, pitch, yaw = F.euler_zyx_from_quat(q)
        return StateSample(frame.capture_time_s, roll, pitch, yaw, rate, frame.position_ned, vel,
                           frame.tracking_valid, age_s=now_s - frame.capture_time_s)

    def _truth_sample(self):
        from ..control.attitude_controller import StateSample

        st = self.sim.true_state()
        return StateSample(st.time_s, st.roll, st.pitch, st.yaw, tuple(st.body_rate_frd),
                           tuple(st.position_ned), tuple(st.velocity_ned), True)

    def run(self, duration_s: float, setpoint, *, arm: bool = True,
            log: bool = True) -> ClosedLoopLog | None:
        """Fly ``duration_s`` with a constant ``setpoint`` (controller.Setpoint)."""
        sim, ctl, alloc = self.sim, self.controller, self.allocator
        dt = sim.dt_s
        k_end = sim._k + int(round(duration_s / dt))
        rows: list[tuple] = []
        mocap = sim.mocap
        latency = sim.config.mocap.latency_s
        while sim._k < k_end:
            t = sim.time()
            measurements = []
            if self.use_truth:
                if t + 1e-12 >= self._next_tick:
                    measurements.append(self._truth_sample())
            elif mocap.pending:
                measurements = [self._sample(f, t) for f in sim.pop_mocap()]
            out = None
            for m in measurements:
                out = ctl.step(t, m, setpoint, self._achieved)
                self.measurements += 1
                if arm and not self._armed_once and ctl.mode == 0 and m.valid:
                    self._armed_once = ctl.arm(t)[0]
                    out = ctl.step(t, None, setpoint, self._achieved)
            if out is None and t + 1e-12 >= self._next_tick:
                out = ctl.step(t, None, setpoint, self._achieved)
            if t + 1e-12 >= self._next_tick:
                self._next_tick += self.tick_s
            if arm and not self._armed_once:
                out = None      # keep the initial condition until the controller is armed
            if out is not None:
                self.control_steps += 1
                res = alloc.allocate(out.thrust_n, out.torque_frd, out.mode in (1, 2))
                self._achieved = (res.thrust_n, res.torque_frd)
                sim.set_demand(res)
                if log:
                    s = sim.body.s
                    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
                    roll, pitch, yaw = F.euler_zyx_from_quat((qw, qx, qy, qz))
                    p, _ = sim._reference_pose()
                    rows.append((t, roll, pitch, yaw, p, out.thrust_n, tuple(out.torque_frd),
                                 out.mode))
            # advance to the next event in one call: a control tick, a frame's arrival, or the
            # earliest arrival of a frame captured meanwhile (same result as single steps)
            event = self._next_tick
            if not self.use_truth:
                if mocap.pending:
                    event = min(event, min(f.arrival_time_s for f in mocap._queue))
                event = min(event, mocap.next_capture_s + latency)
            n = max(1, math.ceil((event - t) / dt - 1e-9))
            sim.advance(min(n, k_end - sim._k))
        if not log:
            return None
        if not rows:
            z = np.zeros(0)
            return ClosedLoopLog(z, z, z, z, np.zeros((0, 3)), z, np.zeros((0, 3)), z)
        cols = list(zip(*rows, strict=True))
        return ClosedLoopLog(np.array(cols[0]), np.array(cols[1]), np.array(cols[2]),
                             np.array(cols[3]), np.array(cols[4]), np.array(cols[5]),
                             np.array(cols[6]), np.array(cols[7]))
