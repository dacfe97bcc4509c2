"""Parameters of the attitude controller core: LADRC, PID baseline, reference shaping, the
stale-state failsafe, the outer loops and how the node schedules the core (ROS parameters of the
attitude_controller node, config/attitude_controller.yaml).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..util.params import ParameterError, spec
from .eso import DISCRETIZATIONS
from .ladrc import check_bandwidths
from .outer_loop import AltitudeConfig, PositionHoldConfig
from .pid import pid_gains_for_bandwidth

CONTROLLER_LADRC = 0
CONTROLLER_PID = 1
CONTROLLER_TYPES = {"ladrc": CONTROLLER_LADRC, "pid": CONTROLLER_PID}

THRUST_DIRECT = 0
THRUST_ALTITUDE = 1

AXES = ("roll", "pitch", "yaw")
# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------

def _pid_defaults(w: tuple[float, ...], a: float = 0.5) -> tuple[tuple[float, ...], ...]:
    g = [pid_gains_for_bandwidth(x, a) for x in w]
    return (tuple(round(v[0], 6) for v in g), tuple(round(v[1], 6) for v in g),
            tuple(round(v[2], 6) for v in g))


# Defaults: tuned on the roll-axis plant (core/sim/roll_axis.py: servo 20 ms lag + 860 unit/s
# slew; core/sim/load_step.py: 120 Hz mocap with 5 ms latency and 1e-4 rad noise, 30 Hz rate
# filter) by a sweep over the 65 g attach (ductopus_ros/bench/control.py --sweep), then checked
# in the 6-DOF core simulator (core/sim/sim.py) on the paper's 25/35/45/65 g sequence at mocap
# noise 1e-4 and 1e-3 rad:
# w_c = 10, w_o = 4 w_c meets peak <= 3 deg / recovery <= 1 s at both noise levels. Faster
# observers (w_o = 5..7 w_c) are better on the axis model at low noise but turn 1e-3 rad mocap
# noise into torque noise that eats the servo slew (limit cycles); w_c is bounded by the servo.
_W_C = (10.0, 10.0, 6.0)
_W_O = (40.0, 40.0, 24.0)
_PID_KP, _PID_KD, _PID_KI = _pid_defaults((8.0, 8.0, 5.0))


@dataclass(frozen=True)
class LadrcConfig:
    """LADRC per axis [roll, pitch, yaw] (parameters ``ladrc.*``)."""

    w_c_rad_s: tuple[float, ...] = spec(_W_C, "rad/s", "controller bandwidth per axis "
                                        "(k_p = w_c^2, k_d = 2 w_c)", lo=0.0, lo_open=True,
                                        hi=500.0, length=3)
    w_o_rad_s: tuple[float, ...] = spec(_W_O, "rad/s", "observer bandwidth per axis "
                                        "(poles at exp(-w_o h)); must be >= w_c, typically 3-5 x",
                                        lo=0.0, lo_open=True, hi=2000.0, length=3)
    b0_scale: tuple[float, ...] = spec((1.0, 1.0, 1.0), "1", "b0 = b0_scale / inertia per axis "
                                       "(1: the vehicle's inertia)", lo=0.1, hi=10.0, length=3)
    discretization: str = spec("current", "", "ESO discretisation: current (paper, exact ZOH) "
                               "or euler (comparison)", choices=DISCRETIZATIONS)
    actuator_model: bool = spec(True, "", "feed the ESO the achieved torque passed through the "
                                "vehicle's servo/rotor lag and slew model (vane.servo_*, "
                                "rotor.time_constant_s) instead of the raw demand")
    delay_compensation_max_s: float = spec(0.05, "s", "run the ESO at the capture time of each "
                                           "state sample (its age: header stamp to arrival) and "
                                           "predict to now with the applied torques, for ages up "
                                           "to this; 0: off (the paper's ESO, sample taken as "
                                           "current)", lo=0.0, hi=0.5)

    def __post_init__(self) -> None:
        for i, axis in enumerate(AXES):
            try:
                check_bandwidths(self.w_c_rad_s[i], self.w_o_rad_s[i], axis)
            except ValueError as exc:
                raise ParameterError(f"ladrc: {exc}") from exc


@dataclass(frozen=True)
class PidConfig:
    """PID baseline per axis [roll, pitch, yaw] in acceleration units times inertia (``pid.*``).

    Defaults place the rigid-body poles at -w, -w, -w/2 with w = 8 rad/s (roll, pitch) and
    5 rad/s (yaw), the best PID of the same tuning sweep as the LADRC defaults.
    """

    kp_1_s2: tuple[float, ...] = spec(_PID_KP, "1/s^2", "angle gain", lo=0.0, hi=1e6, length=3)
    kd_1_s: tuple[float, ...] = spec(_PID_KD, "1/s", "body-rate gain", lo=0.0, hi=1e4, length=3)
    ki_1_s3: tuple[float, ...] = spec(_PID_KI, "1/s^3", "integral gain", lo=0.0, hi=1e8, length=3)
    integral_limit_n_m: tuple[float, ...] = spec((0.12, 0.12, 0.2), "N m", "clamp of the integral "
                                                 "torque", lo=0.0, length=3)
    rate_max_rad_s: tuple[float, ...] = spec((3.0, 3.0, 2.0), "rad/s", "limit of the rate demand "
                                             "k_p/k_d e of the angle -> rate cascade", lo=0.0,
                                             lo_open=True, length=3)


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference shaping per axis [roll, pitch, yaw] (``reference.*``): see ladrc.ReferenceShaper."""

    enabled: bool = spec(True, "", "shape attitude references to what the vehicle can follow")
    bandwidth_rad_s: tuple[float, ...] = spec((8.0, 8.0, 6.0), "rad/s", "profile bandwidth",
                                              lo=0.0, lo_open=True, hi=1000.0, length=3)
    rate_max_rad_s: tuple[float, ...] = spec((1.5, 1.5, 1.5), "rad/s", "profile rate limit",
                                             lo=0.0, lo_open=True, length=3)
    accel_max_rad_s2: tuple[float, ...] = spec((3.0, 3.0, 4.0), "rad/s^2",
                                               "profile acceleration limit (roll/pitch: half the "
                                               "vane authority / inertia: the servo slew needs "
                                               "the rest)", lo=0.0, lo_open=True,
                                               length=3)


@dataclass(frozen=True)
class FailsafeConfig:
    """Stale-state failsafe (``failsafe.*``; docs/safety.md)."""

    mocap_period_s: float = spec(1.0 / 120.0, "s", "nominal period of the state stream",
                                 lo=0.0005, hi=1.0)
    stale_frames: int = spec(3, "", "no fresh valid state for this many periods -> FAILSAFE "
                             "(and arming refused)", lo=1, hi=1000)
    thrust_fraction: float = spec(0.8, "1", "thrust the failsafe ramps down to, fraction of the "
                                  "vehicle's hover thrust", lo=0.0, hi=1.0)
    ramp_s: float = spec(1.0, "s", "duration of the thrust ramp", lo=0.0, hi=60.0)
    timeout_s: float = spec(3.0, "s", "FAILSAFE -> DISARMED (rotors off) after this long",
                            lo=0.0, hi=600.0)
    pilot_lost_s: float = spec(3.0, "s", "pilot lost (teleop/pilot_lost true) this long while "
                               "ARMED -> FAILSAFE; 0 disables", lo=0.0, hi=600.0)

    @property
    def stale_after_s(self) -> float:
        return self.stale_frames * self.mocap_period_s


@dataclass(frozen=True)
class ControllerConfig:
    """All parameters of the attitude controller core (ROS parameters of attitude_controller)."""

    controller_type: str = spec("ladrc", "", "ladrc (paper) or pid (baseline)",
                                choices=tuple(CONTROLLER_TYPES))
    torque_limit_n_m: tuple[float, ...] = spec((0.12, 0.12, 0.2), "N m", "limit of the torque "
                                               "demand per axis (roll/pitch: vane authority)",
                                               lo=0.0, lo_open=True, length=3)
    thrust_max_n: float = spec(30.0, "N", "limit of the thrust demand", lo=0.0, lo_open=True)
    tilt_max_rad: float = spec(0.5, "rad", "limit of the roll/pitch reference", lo=0.0,
                               lo_open=True, hi=1.4)
    arm_tilt_max_rad: float = spec(0.35, "rad", "arming refused when |roll| or |pitch| exceeds this",
                                   lo=0.0, lo_open=True, hi=3.2)
    achieved_timeout_s: float = spec(0.05, "s", "an achieved wrench older than this is ignored and "
                                     "the ESO is fed the (limited) demand instead", lo=0.0)
    ladrc: LadrcConfig = field(default_factory=LadrcConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    altitude: AltitudeConfig = field(default_factory=AltitudeConfig)
    position: PositionHoldConfig = field(default_factory=PositionHoldConfig)


@dataclass(frozen=True)
class SchedulingConfig:
    """How the attitude_controller node runs the core (parameters ``scheduling.*``; node only).

    While flying (ARMED, FAILSAFE) the node steps the controller on every new state at once and,
    when no state has come for one period, on a tick (predict-only ESO steps), so commands leave
    at least at ``rate_hz`` and never more than one per period beyond the states. On the ground
    (DISARMED, EMERGENCY: the rotor demand is zero) it ticks and publishes at ``idle_rate_hz``
    only, mode changes at once.
    """

    rate_hz: float = spec(200.0, "Hz", "control rate while flying: at least one step and "
                          "command per 1/rate_hz (200 default, 500 supported)", lo=10.0, hi=2000.0)
    idle_rate_hz: float = spec(10.0, "Hz", "rate of ticks and of control/wrench + control/eso "
                               "while DISARMED or EMERGENCY (zero rotor demand; mode changes "
                               "are published at once)", lo=1.0, hi=2000.0)
    mode: str = spec("timer", "", "timer: an rclpy timer, restarted by every state step (one "
                     "thread); thread: a dedicated control thread sleeping to absolute monotonic "
                     "deadlines. With use_sim_time always timer. Read-only at run time",
                     choices=("thread", "timer"))
    gc_control: bool = spec(True, "", "freeze start-up objects and run the garbage collector "
                            "in small steps right after a tick instead of at random times "
                            "(read-only at run time)")
    eso_every: int = spec(1, "", "publish control/eso every N-th step (1: every step)", lo=1,
                          hi=1000)
    eso_rate_max_hz: float = spec(100.0, "Hz", "publish control/eso at most this often while "
                                  "flying (mode changes always at once; 0: no limit)", lo=0.0,
                                  hi=10000.0)
    diagnostics_rate_hz: float = spec(1.0, "Hz", "rate of /diagnostics", lo=0.1, hi=50.0)

    def __post_init__(self) -> None:
        if self.idle_rate_hz > self.rate_hz:
            raise ParameterError(f"scheduling.idle_rate_hz = {self.idle_rate_hz:g} Hz is above "
                                 f"scheduling.rate_hz = {self.rate_hz:g} Hz: the ground rate "
                                 "must not exceed the flight rate")

    @property
    def idle_period_s(self) -> float:
        return 1.0 / self.idle_rate_hz

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz
