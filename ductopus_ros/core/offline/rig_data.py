"""Synthetic test-rig logs: the paper's parameter-identification rig (Sec. VI-A), simulated.

The prototype is fixed upside-down on a six-axis force/torque sensor (the paper: Robotiq FT300)
and driven by commanded rotor speeds and vane angles. This module produces what that rig
would log, from the project's own plant model
(:func:`core.allocation.actuator_model.wrench_from_actuators`, the same one the simulator and the
allocator use), so the identification can be checked against known true coefficients:

* a command schedule: Test 1 holds both rotors at ``test1_speed_rad_s`` and deflects one vane
  pair at a time (1/3 for roll, 2/4 for pitch, ddelta = -delta_1 = delta_3) in a staircase to the
  mechanical limit and back; Test 2 sweeps each motor's speed in steps with the other held;
* the actuators as the plant has them: first-order rotor lag (``rotor.time_constant_s``), servo lag
  and slew limit, and a little rotor speed jitter;
* the sensor: the body wrench rotated into the sensor frame by the mount (``mount_rpy_deg``) and
  moved to the sensor origin (``mount_offset_m``), plus the vehicle's weight, a constant sensor
  bias, an optional linear drift and white noise; sampled at ``sensor_rate_hz``.

The log has two streams, as a bag has: commands (ActuatorCommand: time, rotor speeds, vane
angles) and F/T samples (WrenchStamped: time, force, torque, sensor frame). ``write_csv`` /
``write_bag`` store it in the forms the ``identify`` tool reads.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..allocation.actuator_model import wrench_from_actuators
from ..util.frames import quat_from_euler_zyx, quat_to_rotmat
from ..util.params import VehicleParams, spec

#: CSV columns, one row per F/T sample with the command in effect at that time.
CSV_COLUMNS = ("t_s", "rotor_speed_1_rad_s", "rotor_speed_2_rad_s", "vane_1", "vane_2",
               "vane_3", "vane_4", "force_x_n", "force_y_n", "force_z_n", "torque_x_n_m",
               "torque_y_n_m", "torque_z_n_m")


@dataclass(frozen=True)
class RigConfig:
    """How the synthetic rig session is run and how the sensor misbehaves."""

    sensor_rate_hz: float = spec(100.0, "Hz", "F/T sample rate (FT300: 100 Hz)", lo=1.0)
    command_rate_hz: float = spec(50.0, "Hz", "ActuatorCommand rate", lo=1.0)
    hold_s: float = spec(1.5, "s", "time each command step is held", lo=0.1)
    test1_speed_rad_s: float = spec(900.0, "rad/s", "both rotors during Test 1 (near hover)",
                                    lo=0.0)
    test1_levels: int = spec(5, "", "deflection steps from 0 to the limit (each side)", lo=1)
    test1_pairs: tuple[str, ...] = ("roll", "pitch")
    test2_speed_min_rad_s: float = spec(300.0, "rad/s", "Test 2 lowest swept speed", lo=0.0)
    test2_speed_max_rad_s: float = spec(1300.0, "rad/s", "Test 2 highest swept speed", lo=0.0)
    test2_levels: int = spec(6, "", "Test 2 speed steps per motor", lo=2)
    test2_other_speed_rad_s: float = spec(500.0, "rad/s", "the held motor's speed in Test 2",
                                          lo=0.0)
    mount_rpy_deg: tuple[float, ...] = spec(
        (0.0, 0.0, 0.0), "deg", "body FRD frame in the sensor frame (ZYX roll, pitch, yaw); zero "
        "for the inverted vehicle, nose along sensor x, on a z-up sensor", length=3)
    mount_offset_m: tuple[float, ...] = spec(
        (0.002, -0.001, 0.12), "m", "body wrench reference point (CG) in the sensor frame",
        length=3)
    force_noise_n: float = spec(0.1, "N", "white noise per force axis (1 sigma)", lo=0.0)
    torque_noise_n_m: float = spec(0.003, "N m", "white noise per torque axis (1 sigma)", lo=0.0)
    force_bias_n: tuple[float, ...] = spec((0.8, -0.5, 2.0), "N", "sensor force offset (not "
                                           "tared)", length=3)
    torque_bias_n_m: tuple[float, ...] = spec((0.02, -0.015, 0.01), "N m", "sensor torque offset",
                                              length=3)
    drift_per_s: tuple[float, ...] = spec((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "N/s, N m/s",
                                          "linear bias drift of Fx Fy Fz Tx Ty Tz", length=6)
    include_weight: bool = spec(True, "", "the vehicle's weight loads the sensor")
    rotor_speed_jitter: float = spec(0.002, "1", "relative rotor speed noise (1 sigma)", lo=0.0)
    seed: int = spec(1, "", "random seed", lo=0)


@dataclass
class RigLog:
    """A rig session: the command stream and the F/T stream (sensor frame)."""

    cmd_t_s: np.ndarray          # (Nc,)
    cmd_rotor_speed: np.ndarray  # (Nc, 2) rad/s, commanded
    cmd_vane: np.ndarray         # (Nc, 4) vane units, commanded
    ft_t_s: np.ndarray           # (Ns,)
    force_n: np.ndarray          # (Ns, 3) sensor frame
    torque_n_m: np.ndarray       # (Ns, 3) sensor frame

    def copy(self) -> "RigLog":
        return RigLog(*(np.array(a, dtype=float, copy=True) for a in (
            self.cmd_t_s, self.cmd_rotor_speed, self.cmd_vane, self.ft_t_s, self.force_n,
            self.torque_n_m)))


def schedule(vehicle: VehicleParams, cfg: RigConfig,
             tests: Sequence[int] = (1, 2)) -> list[tuple[float, tuple[float, float],
                                                           tuple[float, float, float, float]]]:
    """The step schedule: (duration s, rotor speeds, vane angles) per step."""
    steps: list[tuple[float, tuple[float, float], tuple[float, float, float, float]]] = []
    dmax = vehicle.vane.deflection_max
    zero4 = (0.0, 0.0, 0.0, 0.0)
    if 1 in tests:
        w = (cfg.test1_speed_rad_s, cfg.test1_speed_rad_s)
        n = cfg.test1_levels
        levels = [dmax * k / n for k in range(n + 1)]
        ladder = levels + levels[-2::-1] + [-x for x in levels[1:]] + [-x for x in levels[-2::-1]]
        for pair in cfg.test1_pairs:
            for dd in ladder:
                vane = (-dd, 0.0, dd, 0.0) if pair == "roll" else (0.0, -dd, 0.0, dd)
                steps.append((cfg.hold_s, w, vane))
        steps.append((cfg.hold_s, (0.0, 0.0), zero4))
    if 2 in tests:
        speeds = np.linspace(cfg.test2_speed_min_rad_s, cfg.test2_speed_max_rad_s,
                             cfg.test2_levels)
        other = cfg.test2_other_speed_rad_s
        for motor in (0, 1):
            for s in list(speeds) + list(speeds[-2::-1]):
                w2 = [other, other]
                w2[motor] = float(s)
                steps.append((cfg.hold_s, (w2[0], w2[1]), zero4))
        steps.append((cfg.hold_s, (0.0, 0.0), zero4))
    return steps


def mount_rotation(mount_rpy_deg: Sequence[float]) -> np.ndarray:
    """R_sensor_body from ZYX roll, pitch, yaw in degrees."""
    r, p, y = np.radians(np.asarray(mount_rpy_deg, dtype=float))
    return quat_to_rotmat(quat_from_euler_zyx(float(r), float(p), float(y)))


def simulate(vehicle: VehicleParams, cfg: RigConfig = RigConfig(),
             tests: Sequence[int] = (1, 2)) -> RigLog:
    """Run the rig session through the plant model and the sensor model."""
    rng = np.random.default_rng(cfg.seed)
    steps = schedule(vehicle, cfg, tests)
    t_end = sum(s[0] for s in steps)
    starts = np.cumsum([0.0] + [s[0] for s in steps[:-1]])
    step_w = np.array([s[1] for s in steps], dtype=float)
    step_d = np.array([s[2] for s in steps], dtype=float)

    cmd_t = np.arange(0.0, t_end, 1.0 / cfg.command_rate_hz)
    idx_c = np.searchsorted(starts, cmd_t, side="right") - 1
    cmd_w, cmd_d = step_w[idx_c], step_d[idx_c]

    dt = 1.0 / cfg.sensor_rate_hz
    ft_t = np.arange(0.5 * dt, t_end, dt)
    # The plant sees the latest command (zero-order hold) through its actuator dynamics.
    idx_s = np.searchsorted(cmd_t, ft_t, side="right") - 1
    tau_r = vehicle.rotor.time_constant_s
    tau_v = vehicle.vane.servo_time_constant_s
    a_r = 1.0 - np.exp(-dt / tau_r) if tau_r > 0 else 1.0
    a_v = 1.0 - np.exp(-dt / tau_v) if tau_v > 0 else 1.0
    slew = vehicle.vane.servo_rate_max * dt
    w = np.zeros(2)
    d = np.zeros(4)
    r_sb = mount_rotation(cfg.mount_rpy_deg)
    offset = np.asarray(cfg.mount_offset_m, dtype=float)
    # Gravity in the sensor frame: the sensor's z is up, so the weight pushes along -z_sensor.
    weight_s = np.array([0.0, 0.0, -vehicle.body.mass_kg * vehicle.body.gravity_m_s2])
    force = np.empty((ft_t.size, 3))
    torque = np.empty((ft_t.size, 3))
    for k, i in enumerate(idx_s):
        w = w + a_r * (cmd_w[i] - w)
        d = d + np.clip(a_v * (cmd_d[i] - d), -slew, slew)
        w_true = w * (1.0 + cfg.rotor_speed_jitter * rng.standard_normal(2))
        wr = wrench_from_actuators(w_true, d, vehicle.rotor, vehicle.vane)
        f_s = r_sb @ np.array([0.0, 0.0, -wr.thrust_n])
        if cfg.include_weight:
            f_s = f_s + weight_s
        tau_s = r_sb @ wr.torque_n_m + np.cross(offset, f_s)
        force[k], torque[k] = f_s, tau_s
    drift = np.asarray(cfg.drift_per_s, dtype=float)
    force += np.asarray(cfg.force_bias_n) + np.outer(ft_t, drift[:3])
    torque += np.asarray(cfg.torque_bias_n_m) + np.outer(ft_t, drift[3:])
    force += cfg.force_noise_n * rng.standard_normal(force.shape)
    torque += cfg.torque_noise_n_m * rng.standard_normal(torque.shape)
    return RigLog(cmd_t, cmd_w, cmd_d, ft_t, force, torque)


def with_true_coefficients(vehicle: VehicleParams, c_tz: Sequence[float], c_mz: Sequence[float],
                           c_m_delta: float, deflection_max: float) -> VehicleParams:
    """A vehicle whose rig would measure these coefficients (for tests against a truth)."""
    rotor = replace(vehicle.rotor, c_tz=tuple(c_tz), c_mz=tuple(c_mz))
    vane = replace(vehicle.vane, c_m_delta=c_m_delta, deflection_max=deflection_max)
    return replace(vehicle, rotor=rotor, vane=vane)


# --- storage ---------------------------------------------------------------------------------

def aligned_rows(log: RigLog) -> np.ndarray:
    """One row per F/T sample (CSV_COLUMNS order) with the command in effect (zero-order hold);
    samples before the first command are left out."""
    idx = np.searchsorted(log.cmd_t_s, log.ft_t_s, side="right") - 1
    keep = idx >= 0
    idx = idx[keep]
    return np.column_stack([log.ft_t_s[keep], log.cmd_rotor_speed[idx], log.cmd_vane[idx],
                            log.force_n[keep], log.torque_n_m[keep]])


def write_csv(log: RigLog, path: str | Path, comment: str = "") -> Path:
    """Write the CSV form: a header line of CSV_COLUMNS, optional leading ``#`` comment lines."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        for line in comment.splitlines():
            fh.write(f"# {line}\n")
        wr = csv.writer(fh)
        wr.writerow(CSV_COLUMNS)
        for row in aligned_rows(log):
            wr.writerow([f"{v:.9g}" for v in row])
    return path


def write_bag(log: RigLog, bag_dir: str | Path, command_topic: str, wrench_topic: str,
              frame_id: str = "ft_sensor", t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    """Write a rosbag2 bag (MCAP) with ActuatorCommand and geometry_msgs/WrenchStamped messages.

    CDR encoding with the ``rosbags`` type store (no ROS needed); the bag container with
    :mod:`core.recording.writer`; the ActuatorCommand definition from the installed interface files.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from ..recording.metadata import TopicInfo
    from ..recording.msg_definitions import concatenated_definition, split_concatenated
    from ..recording.writer import BagWriter

    ac_type, ws_type = "ductopus_interfaces/msg/ActuatorCommand", "geometry_msgs/msg/WrenchStamped"
    ac_def = concatenated_definition(ac_type)
    ws_def = concatenated_definition(ws_type)
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(split_concatenated(ac_def)[0][1], ac_type))
    T = store.types
    Header, Time, Vector3 = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"], \
        T["geometry_msgs/msg/Vector3"]

    def stamp(t_s: float) -> tuple[int, object]:
        ns = t0_ns + int(round(t_s * 1e9))
        return ns, Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    events: list[tuple[int, str, bytes]] = []
    for k in range(log.cmd_t_s.size):
        ns, tm = stamp(float(log.cmd_t_s[k]))
        msg = T[ac_type](
            header=Header(stamp=tm, frame_id="base_link"),
            rotor_speed=np.asarray(log.cmd_rotor_speed[k], dtype=np.float64),
            vane_angle=np.asarray(log.cmd_vane[k], dtype=np.float64),
            torque_requested=Vector3(x=0.0, y=0.0, z=0.0), thrust_requested=0.0,
            torque_achieved=Vector3(x=0.0, y=0.0, z=0.0), thrust_achieved=0.0, saturation=0,
            armed=bool(np.any(log.cmd_rotor_speed[k] > 0)), sequence=k, source_stamp=tm)
        events.append((ns, command_topic, bytes(store.serialize_cdr(msg, ac_type))))
    Wrench, WrenchStamped = T["geometry_msgs/msg/Wrench"], T[ws_type]
    for k in range(log.ft_t_s.size):
        ns, tm = stamp(float(log.ft_t_s[k]))
        f, tq = log.force_n[k], log.torque_n_m[k]
        msg = WrenchStamped(header=Header(stamp=tm, frame_id=frame_id), wrench=Wrench(
            force=Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2])),
            torque=Vector3(x=float(tq[0]), y=float(tq[1]), z=float(tq[2]))))
        events.append((ns, wrench_topic, bytes(store.serialize_cdr(msg, ws_type))))
    events.sort(key=lambda e: e[0])
    with BagWriter(bag_dir) as bag:
        bag.add_topic(TopicInfo(command_topic, ac_type, ac_def))
        bag.add_topic(TopicInfo(wrench_topic, ws_type, ws_def))
        for ns, topic, data in events:
            bag.write(topic, ns, data)
    return Path(bag_dir)
