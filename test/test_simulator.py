"""The Simulator facade (core/sim/sim.py): actuator model and lags, equilibrium, mocap emulation,
determinism, and the ROS-free closed loop with the project's controller and allocator."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ductopus_ros.core.allocation import actuator_model as AM
from ductopus_ros.core.allocation.actuator_allocator import Allocator
from ductopus_ros.core.control.attitude_controller import AttitudeController, Setpoint
from ductopus_ros.core.sim.closed_loop import ClosedLoop
from ductopus_ros.core.sim.dynamics import GustParams
from ductopus_ros.core.sim.mocap_emulator import MocapEmulator, MocapParams
from ductopus_ros.core.sim.sim import (
    ActuatorDemand,
    ActuatorParams,
    InitialParams,
    SimConfig,
    Simulator,
)
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util.params import VehicleParams

V = VehicleParams()
G = V.body.gravity_m_s2
HOVER = SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True))


def test_plant_wrench_equals_the_allocators_actuator_model_to_1e12():
    sim = Simulator(V, dataclasses.replace(HOVER, actuators=ActuatorParams(lag_enabled=False)))
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = rng.uniform(0, V.rotor.speed_max_rad_s, 2)
        d = rng.uniform(-V.vane.deflection_max, V.vane.deflection_max, 4)
        sim.step(ActuatorDemand(tuple(w), tuple(d), True))
        ref = AM.wrench_from_actuators(w, d, V.rotor, V.vane)
        st = sim.true_state()
        assert st.thrust_n == pytest.approx(ref.thrust_n, rel=1e-12)
        assert np.allclose(st.torque_frd, ref.torque_n_m, rtol=1e-12, atol=1e-15)


def test_rotor_speed_follows_a_step_with_the_configured_first_order_lag():
    sim = Simulator(V, HOVER)
    w0 = sim.true_state().rotor_speed_rad_s.copy()
    target = w0 + 100.0
    tau = V.rotor.time_constant_s
    sim.step(ActuatorDemand(tuple(target), (0, 0, 0, 0), True), tau)
    frac = (sim.true_state().rotor_speed_rad_s - w0) / 100.0
    assert np.allclose(frac, 1.0 - math.exp(-1.0), atol=0.01)


def test_servo_slews_at_the_rate_limit_then_settles_with_its_lag():
    sim = Simulator(V, HOVER)
    w = tuple(sim.true_state().rotor_speed_rad_s)
    sim.step(ActuatorDemand(w, (80.0, 0, 0, 0), True), 0.05)
    # rate limited: after 50 ms the rate-limited reference is at 43 units, the vane lags behind
    d = sim.true_state().vane_angle[0]
    assert d < V.vane.servo_rate_max * 0.05 + 1e-9
    assert d > 0.5 * V.vane.servo_rate_max * 0.05
    sim.step(None, 0.3)
    assert sim.true_state().vane_angle[0] == pytest.approx(80.0, abs=0.01)
    # beyond the mechanical limit: clipped
    sim.step(ActuatorDemand(w, (500.0, 0, 0, 0), True), 0.5)
    assert sim.true_state().vane_angle[0] == pytest.approx(V.vane.deflection_max, abs=1e-6)


def test_initial_hover_is_an_equilibrium_for_5s():
    sim = Simulator(V, HOVER)
    st = sim.step(None, 5.0)
    assert np.allclose(st.position_ned, [0, 0, -1.0], atol=1e-9)
    assert np.allclose(st.body_rate_frd, 0.0, atol=1e-12)
    assert st.armed and not st.grounded
    assert st.thrust_n == pytest.approx(V.hover_thrust_n, rel=1e-12)


def test_starts_on_the_ground_and_takes_off_when_thrust_exceeds_weight():
    sim = Simulator(V, SimConfig())
    assert sim.true_state().grounded
    w2 = AM.rotor_speed_sq_for(0.8 * V.hover_thrust_n, 0.0, V.rotor)
    st = sim.step(ActuatorDemand(tuple(np.sqrt(w2)), (0, 0, 0, 0), True), 1.0)
    assert st.grounded and st.altitude_m == pytest.approx(V.body.mass_kg * 0 + 0.12)
    w2 = AM.rotor_speed_sq_for(1.2 * V.hover_thrust_n, 0.0, V.rotor)
    st = sim.step(ActuatorDemand(tuple(np.sqrt(w2)), (0, 0, 0, 0), True), 1.0)
    assert not st.grounded and st.altitude_m > 0.8


def test_disarm_stops_the_rotors_and_bad_demands_are_dropped_and_counted():
    sim = Simulator(V, HOVER)
    assert not sim.set_demand(ActuatorDemand((float("nan"), 900.0), (0, 0, 0, 0), True))
    assert not sim.set_demand(object())
    assert sim.rejected_demands == 2
    assert sim.true_state().armed         # the last good demand (hover) stays
    # a hovering start is held until the first armed demand: disarmed ones before it do nothing
    sim.step(ActuatorDemand((0.0, 0.0), (0, 0, 0, 0), False), 0.3)
    assert sim.held_demands == 1 and np.all(sim.true_state().rotor_speed_rad_s > 800.0)
    sim.step(ActuatorDemand((900.0, 900.0), (0, 0, 0, 0), True))
    sim.step(ActuatorDemand((900.0, 900.0), (0, 0, 0, 0), False), 0.3)
    assert np.all(sim.true_state().rotor_speed_rad_s < 1.0)


def test_core_command_watchdog_stops_rotors_but_keeps_magnets():
    sim = Simulator(V, HOVER, command_timeout_s=0.1)
    sim.set_magnets([1.0] * 8)
    assert sim.attach_load([1], 0.03).success
    sim.step(None, 0.3)
    assert sim.watchdog_trips == 0 and sim.armed        # hover start: holds until a first demand
    sim.step(sim.demand, 0.09)
    assert sim.armed
    sim.step(None, 0.02)
    assert sim.watchdog_trips == 1 and not sim.armed
    assert sim.payloads.magnets.commanded == [1.0] * 8


def test_mocap_rate_latency_noise_are_as_configured():
    p = MocapParams(rate_hz=240.0, latency_s=0.004, latency_jitter_s=0.001,
                    position_noise_m=0.001, attitude_noise_rad=0.002, seed=5)
    sim = Simulator(V, dataclasses.replace(HOVER, mocap=p))
    frames = []
    for _ in range(2000):
        sim.step(None)
        frames += sim.pop_mocap()
    assert len(frames) == pytest.approx(2.0 * 240, abs=2)
    caps = np.array([f.capture_time_s for f in frames])
    assert np.allclose(np.diff(caps), 1 / 240, atol=1e-3 + 1e-9)
    lat = np.array([f.arrival_time_s - f.capture_time_s for f in frames])
    assert lat.min() >= 0.004 and lat.max() <= 0.005 + 1e-12
    pos = np.array([f.position_ned for f in frames])
    assert np.std(pos[:, 0]) == pytest.approx(0.001, rel=0.15)
    rolls = np.array([F.euler_zyx_from_quat(f.q_ned_frd)[0] for f in frames])
    assert np.std(rolls) == pytest.approx(0.002, rel=0.15)
    assert all(f.tracking_valid for f in frames)
    assert [f.frame_number for f in frames] == list(range(1, len(frames) + 1))


def test_mocap_dropouts_and_tracking_loss_are_seeded_and_reproducible():
    p = MocapParams(dropout_probability=0.1, tracking_loss_rate_hz=1.0,
                    tracking_loss_duration_s=0.2, seed=11)

    def run(params: MocapParams):
        m = MocapEmulator(params)
        out = []
        t = 0.0
        for k in range(120 * 20):
            t = k / 120.0
            m.capture(t, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
            out += m.pop_ready(t + 1.0)
        return m, out

    m1, a = run(p)
    _, b = run(p)
    _, c = run(dataclasses.replace(p, seed=12))
    assert a == b and a != c
    assert m1.frames_dropped / m1.frames_captured == pytest.approx(0.1, abs=0.03)
    untracked = sum(1 for f in a if not f.tracking_valid) / len(a)
    assert untracked == pytest.approx(0.2 / 1.2, abs=0.08)       # rate x duration duty cycle
    numbers = [f.frame_number for f in a]
    assert len(numbers) < numbers[-1]                            # gaps where frames were lost
    lost = next(f for f in a if not f.tracking_valid)
    assert lost.position_ned == (0.0, 0.0, -1.0) or np.allclose(lost.position_ned, (0, 0, -1),
                                                                   atol=0.01)


def test_same_seed_same_trajectory_with_gusts():
    cfg = dataclasses.replace(HOVER, gust=GustParams(force_std_n=0.3, torque_std_n_m=0.003), seed=4)
    a, b = Simulator(V, cfg), Simulator(V, cfg)
    sa, sb = a.step(None, 1.0), b.step(None, 1.0)
    assert np.array_equal(sa.position_ned, sb.position_ned)
    assert not np.allclose(sa.position_ned, [0, 0, -1], atol=1e-4)   # the gusts did push it
    a.reset()
    assert np.allclose(a.true_state().position_ned, [0, 0, -1]) and a.time() == 0.0


def _closed_loop(cfg: SimConfig = HOVER) -> tuple[Simulator, ClosedLoop]:
    sim = Simulator(V, cfg)
    return sim, ClosedLoop(sim, AttitudeController(V), Allocator(V))


def test_closed_loop_with_core_controller_hovers_10s_within_half_a_degree():
    sim, loop = _closed_loop()
    log = loop.run(10.0, Setpoint(thrust_n=V.hover_thrust_n))
    assert loop.measurements == pytest.approx(1200, abs=3)          # 120 Hz mocap for 10 s
    assert np.all(log.mode == 1)
    assert np.degrees(np.abs(log.roll).max()) < 0.5
    assert np.degrees(np.abs(log.pitch).max()) < 0.5
    assert np.degrees(np.abs(log.yaw).max()) < 0.5
    assert abs(log.position_ned[-1][2] + 1.0) < 0.1                 # altitude within 10 cm


def test_closed_loop_rejects_a_45g_load_handed_to_slot_3():
    sim, loop = _closed_loop()
    sp = Setpoint(thrust_n=V.hover_thrust_n)
    loop.run(1.0, sp)
    sim.set_magnets([0, 0, 1, 0, 0, 0, 0, 0])
    assert sim.attach_load([3], 0.045).success
    log = loop.run(3.0, Setpoint(thrust_n=V.hover_thrust_n + 0.045 * G))
    roll_deg = np.degrees(log.roll)
    # slot 3 is on the left: the load rolls the vehicle left (negative roll) until the ESO
    # estimates it; the vanes then hold the 0.077 N m load torque
    assert roll_deg.min() < -0.2
    assert np.abs(roll_deg).max() < 5.0
    assert np.abs(roll_deg[log.time_s > log.time_s[0] + 1.5]).max() < 0.5
    held = log.torque_frd[log.time_s > log.time_s[0] + 2.0, 0]
    assert np.mean(held) == pytest.approx(0.045 * G * 0.175, rel=0.1)


def test_config_sim_yaml_is_valid_and_equals_the_dataclass_defaults():
    from pathlib import Path

    from ductopus_ros.core.sim.sim import SimNodeParams
    from ductopus_ros.core.util import params as P

    flat = P.read_parameter_file(Path(__file__).resolve().parents[1] / "config" / "sim.yaml")
    sim_keys = set(P.to_flat(SimConfig()))
    node_keys = set(P.to_flat(SimNodeParams()))
    assert set(flat) == sim_keys | node_keys             # every parameter documented, no typo
    assert P.from_flat(SimConfig, {k: v for k, v in flat.items() if k in sim_keys}) == SimConfig()
    assert P.from_flat(SimNodeParams, {k: v for k, v in flat.items() if k in node_keys}) == \
        SimNodeParams()
    with pytest.raises(P.ParameterError, match="mocap.rate_hz"):
        P.from_flat(SimConfig, {"mocap.rate_hz": 0.0})
    with pytest.raises(P.ParameterError, match="board.mode"):
        P.from_flat(SimNodeParams, {"board.mode": "serial"})


def test_core_closed_loop_is_reproducible_with_the_same_seeds():
    cfg = dataclasses.replace(HOVER, gust=GustParams(torque_std_n_m=0.005), seed=3,
                              mocap=MocapParams(attitude_noise_rad=1e-4, dropout_probability=0.05,
                                                seed=9))
    logs = []
    for _ in range(2):
        sim, loop = _closed_loop(cfg)
        logs.append(loop.run(1.0, Setpoint(thrust_n=V.hover_thrust_n)))
    a, b = logs
    assert np.array_equal(a.time_s, b.time_s) and np.array_equal(a.roll, b.roll)
    assert np.array_equal(a.torque_frd, b.torque_frd)
    assert np.abs(a.roll).max() > 0.0          # the gusts and noise did act


def test_fast_kinematics_equal_true_state_with_a_load_off_the_cg():
    sim = Simulator(V, HOVER)
    sim.set_magnets([1.0] * 8)
    assert sim.attach_load([2], 0.05).success
    sim.step(None, 0.3)                            # tumbling a little under the load torque
    p, v, q, w = sim.kinematics()
    st = sim.true_state()
    assert np.allclose(p, st.position_ned, atol=1e-15) and np.allclose(q, st.q_ned_frd, atol=1e-15)
    assert np.allclose(v, st.velocity_ned, atol=1e-12) and np.allclose(w, st.body_rate_frd)
    assert np.linalg.norm(st.body_rate_frd) > 0.1
