"""mocap_pipeline (no ROS): frame conversion, Euler angles, body rates over the capture step,
low-pass, health counters, staleness, clock mapping, latency statistics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ductopus_ros.core.mocap.mocap_ingest import (
    ClockMapper,
    FilterParams,
    HealthParams,
    MocapIngestParams,
    MocapPipeline,
    PoseSample,
    motive_to_ned,
    ned_to_motive,
)
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util import params as P
from ductopus_ros.core.util.stats import LatencyStats

S45 = math.sqrt(0.5)


def sample(t: float, q=(1.0, 0.0, 0.0, 0.0), p=(0.0, 0.0, 0.0), fn: int | None = None,
           valid: bool = True, recv: float | None = None) -> PoseSample:
    return PoseSample(np.asarray(p, float), np.asarray(q, float), valid, t, t,
                      t if recv is None else recv, fn)


# --- conversion -----------------------------------------------------------------------------------

def test_motive_y_up_yaw_90_nose_east_is_ned_yaw_plus_90():
    # Motive Y-up, X north: east is +Z; turning the nose from +X to +Z is -90 deg about +Y.
    p, q = motive_to_ned((1.0, 2.0, 3.0), (0.0, -S45, 0.0, S45), "y_up")
    roll, pitch, yaw = F.euler_zyx_from_quat(q)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-12)
    assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)
    assert p == pytest.approx([1.0, 3.0, -2.0])      # north, east, down = x, z, -y


def test_motive_z_up_yaw_90_nose_east_is_ned_yaw_plus_90():
    # Motive Z-up, X north, so Y is west: east is -Y, i.e. -90 deg about +Z.
    p, q = motive_to_ned((1.0, 2.0, 3.0), (0.0, 0.0, -S45, S45), "z_up")
    assert F.euler_zyx_from_quat(q)[2] == pytest.approx(math.pi / 2, abs=1e-12)
    assert p == pytest.approx([1.0, -2.0, -3.0])


def test_enu_identity_is_nose_east_yaw_plus_90_and_pitch_up_is_positive():
    _, q = F.enu_flu_to_ned_frd((0, 0, 0), (1.0, 0.0, 0.0, 0.0))
    assert F.euler_zyx_from_quat(q)[2] == pytest.approx(math.pi / 2)
    # FLU pitch: nose up is a negative rotation about +y_left ... i.e. q about +Y(left) by -a
    a = 0.3
    _, q = F.enu_flu_to_ned_frd((0, 0, 0), (math.cos(-a / 2), 0.0, math.sin(-a / 2), 0.0))
    roll, pitch, yaw = F.euler_zyx_from_quat(q)
    assert pitch == pytest.approx(a) and roll == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("up", ["y_up", "z_up"])
def test_ned_to_motive_inverts_motive_to_ned(up):
    q = F.quat_from_euler_zyx(0.2, -0.3, 2.5)
    pm, qm = ned_to_motive((1.0, -2.0, -0.5), q, up)
    p, q2 = motive_to_ned(pm, qm, up)
    assert p == pytest.approx([1.0, -2.0, -0.5])
    assert abs(abs(float(np.dot(q, q2))) - 1.0) < 1e-12


# --- rates and filtering --------------------------------------------------------------------------

def test_body_rate_uses_capture_step_not_arrival_jitter():
    rate = np.array([0.5, -1.0, 2.0])      # rad/s, body FRD
    pipe = MocapPipeline(HealthParams(), FilterParams(rate_cutoff_hz=1000.0))
    rng = np.random.default_rng(1)
    q = F.IDENTITY
    dt = 1 / 240
    out = None
    for k in range(200):
        arrival = k * dt + rng.uniform(0.0, 0.004)           # up to 4 ms network jitter
        out = pipe.process(PoseSample(np.zeros(3), q, True, k * dt, k * dt, arrival, k + 1))
        q = F.quat_mul(q, F.quat_from_axis_angle(rate, float(np.linalg.norm(rate)) * dt))
    assert out.body_rate_frd == pytest.approx(rate, rel=1e-6)


def test_rate_low_pass_has_the_documented_time_constant():
    fc = 10.0
    pipe = MocapPipeline(HealthParams(max_rate_rad_s=100.0), FilterParams(rate_cutoff_hz=fc))
    dt = 1 / 360
    q = F.IDENTITY
    w = 3.0                                                   # step in yaw rate at t = 0
    tau = 1.0 / (2 * math.pi * fc)
    n_tau = int(round(tau / dt))
    outs = []
    for k in range(4 * n_tau):
        outs.append(pipe.process(sample(k * dt, q, fn=k + 1)).body_rate_frd[2])
        q = F.quat_mul(q, F.quat_from_axis_angle([0, 0, 1], w * dt))
    # the first sample has no rate; the filter starts at the first difference, so a constant
    # rate is passed without lag
    assert outs[0] == 0.0 and outs[1:] == pytest.approx([w] * (len(outs) - 1))
    # a step after steady zero: 63 % after one time constant
    pipe = MocapPipeline(HealthParams(max_rate_rad_s=100.0), FilterParams(rate_cutoff_hz=fc))
    q = F.IDENTITY
    for k in range(20):
        pipe.process(sample(k * dt, q, fn=k + 1))
    outs = []
    for k in range(20, 20 + n_tau + 1):
        q = F.quat_mul(q, F.quat_from_axis_angle([0, 0, 1], w * dt))
        outs.append(pipe.process(sample(k * dt, q, fn=k + 1)).body_rate_frd[2])
    assert outs[n_tau - 1] / w == pytest.approx(1 - math.exp(-n_tau * dt / tau), abs=1e-9)
    assert 0.60 < outs[n_tau - 1] / w < 0.66


def test_velocity_from_position_differences():
    pipe = MocapPipeline(HealthParams(), FilterParams(velocity_cutoff_hz=1000.0))
    v = np.array([1.0, -2.0, 0.5])
    out = None
    for k in range(50):
        out = pipe.process(sample(k / 120, p=v * k / 120, fn=k + 1))
    assert out.velocity_ned == pytest.approx(v, rel=1e-6)


def test_sign_continuity_of_published_quaternion():
    pipe = MocapPipeline()
    q = F.quat_from_euler_zyx(0.1, 0.2, 0.3)
    a = pipe.process(sample(0.0, q, fn=1)).q_ned_frd
    b = pipe.process(sample(1 / 120, -q, fn=2)).q_ned_frd
    assert np.dot(a, b) > 0 and b == pytest.approx(a)


# --- health ---------------------------------------------------------------------------------------

def test_gaps_repeats_and_out_of_order_are_counted_and_dropped():
    pipe = MocapPipeline()
    dt = 1 / 120
    assert pipe.process(sample(1 * dt, fn=1)) is not None
    assert pipe.process(sample(2 * dt, fn=2)) is not None
    assert pipe.process(sample(2 * dt, fn=2)) is None             # repeat
    assert pipe.process(sample(6 * dt, fn=6)) is not None         # 3 missed frames
    assert pipe.process(sample(4 * dt, fn=4)) is None             # late, out of order
    assert pipe.process(sample(5.5 * dt, fn=7)) is None           # newer number, older stamp
    c = pipe.counters
    assert (c.repeats, c.gaps, c.missed_frames, c.out_of_order) == (1, 1, 3, 2)
    assert c.accepted == 3 and c.samples == 6


def test_stream_restart_is_followed_after_reaccept_frames():
    pipe = MocapPipeline(HealthParams(reaccept_frames=5))
    for k in range(1, 50):
        pipe.process(sample(100 + k / 120, fn=1000 + k))
    outs = [pipe.process(sample(k / 120, fn=k)) for k in range(1, 10)]
    assert outs[:4] == [None] * 4 and outs[4] is not None and all(o is not None for o in outs[4:])
    assert pipe.counters.stream_restarts == 1


def test_position_and_attitude_jumps_are_dropped_then_reacquired():
    h = HealthParams(jump_position_m=0.1, max_speed_m_s=10.0, jump_angle_rad=0.2,
                     max_rate_rad_s=20.0, reaccept_frames=4)
    pipe = MocapPipeline(h)
    dt = 1 / 120
    for k in range(1, 11):
        assert pipe.process(sample(k * dt, fn=k)).fresh
    # 0.5 m in one frame is beyond 0.1 + 10 / 120 = 0.183 m: dropped
    assert pipe.process(sample(11 * dt, p=(0.5, 0, 0), fn=11)) is None
    assert pipe.process(sample(12 * dt, fn=12)).fresh             # back in line: accepted
    # 60 deg yaw in one frame is beyond 0.2 + 20 / 120 = 0.37 rad
    yawed = F.quat_from_euler_zyx(0.0, 0.0, math.radians(60))
    outs = [pipe.process(sample(k * dt, q=yawed, fn=k)) for k in range(13, 18)]
    assert outs[:3] == [None] * 3                                 # dropped 3 times
    assert outs[3] is not None and outs[3].yaw == pytest.approx(math.radians(60))  # re-acquired
    assert pipe.counters.jumps == 5 and pipe.counters.jump_reacquisitions == 1
    assert outs[3].body_rate_frd == pytest.approx([0, 0, 0])     # filters restarted, no spike


def test_untracked_frames_keep_last_attitude_and_go_stale_after_n_frames():
    pipe = MocapPipeline(HealthParams(stale_frames=3))
    q = F.quat_from_euler_zyx(0.0, 0.0, 1.0)
    good = pipe.process(sample(0.0, q, fn=10))
    assert good.tracking_valid and not good.stale
    outs = [pipe.process(sample(k / 120, fn=10 + k, valid=False)) for k in range(1, 5)]
    assert [o.tracking_valid for o in outs] == [False] * 4
    assert [o.stale for o in outs] == [False, False, True, True]   # 3rd frame without a valid one
    assert outs[0].yaw == pytest.approx(1.0) and not outs[0].fresh
    assert pipe.counters.invalid_tracking == 4 and pipe.counters.stale_events == 1
    back = pipe.process(sample(5 / 120, q, fn=15))
    assert back.fresh and not back.stale and not pipe.stale


def test_stale_when_the_stream_stops_after_n_learned_frame_periods():
    pipe = MocapPipeline(HealthParams(stale_frames=3, nominal_rate_hz=60.0))
    dt = 1 / 240
    for k in range(400):                                   # learn 240 Hz from the stamps
        pipe.process(sample(k * dt, fn=k + 1))
    assert pipe.period_s == pytest.approx(dt, rel=1e-3)
    last = 399 * dt
    assert pipe.stale_deadline() == pytest.approx(last + 3 * dt, rel=1e-6)
    assert pipe.check_stale(last + 2.9 * dt) is None and not pipe.stale
    st = pipe.check_stale(last + 3.01 * dt)
    assert st is not None and st.stale and st.frame_number == 400
    assert pipe.check_stale(last + 10 * dt) is None         # reported once


def test_non_finite_pose_is_dropped_not_published_as_valid():
    pipe = MocapPipeline()
    pipe.process(sample(0.0, fn=1))
    out = pipe.process(sample(1 / 120, p=(float("nan"), 0, 0), fn=2))
    assert out is not None and not out.tracking_valid and pipe.counters.non_finite == 1


def test_topic_samples_without_frame_numbers_count_gaps_from_stamps():
    pipe = MocapPipeline(HealthParams(nominal_rate_hz=100.0))
    for t in (0.00, 0.01, 0.02, 0.05, 0.06):
        pipe.process(sample(t))
    assert pipe.counters.gaps == 1 and pipe.counters.missed_frames == 2
    assert pipe.last_state.frame_number == 7


# --- clock mapping and statistics --------------------------------------------------------------------

def test_clock_mapper_brackets_the_offset_with_frames_and_echoes():
    f = 10_000_000
    offset = 1_700_000_000.25                   # our clock = motive seconds + offset
    cm = ClockMapper(f)
    rng = np.random.default_rng(2)
    for k in range(500):
        motive_tx = 50.0 + k / 240
        transit = 80e-6 + rng.exponential(200e-6)
        cm.observe_frame(int(motive_tx * f), motive_tx + offset + transit)
    frames_only = cm.offset_s()
    assert 0.0 <= frames_only - offset < 100e-6         # upper bound: min transit (80 us)
    for k in range(20):
        send = 52.0 + offset + k * 0.1
        up, down = 70e-6 + rng.exponential(50e-6), 70e-6 + rng.exponential(50e-6)
        cm.observe_echo(send, send + up + down, int((send + up - offset) * f))
    assert abs(cm.offset_s() - offset) < 30e-6
    mid_ticks = int(52.0 * f)
    assert cm.to_local(mid_ticks) == pytest.approx(52.0 + offset, abs=30e-6)
    assert cm.to_local(0) is None


def test_latency_stats_percentiles():
    s = LatencyStats(100)
    for i in range(1, 201):
        s.add(i * 1e-3)                          # keeps the last 100: 101..200 ms
    p50, p99 = s.percentiles((50.0, 99.0))
    assert len(s) == 100 and p50 == pytest.approx(0.1505) and p99 == pytest.approx(0.19901)


def test_parameter_defaults_validate_and_bad_values_are_rejected():
    flat = P.to_flat(MocapIngestParams())
    assert P.from_flat(MocapIngestParams, flat) == MocapIngestParams()
    with pytest.raises(P.ParameterError, match="source"):
        P.from_flat(MocapIngestParams, {"source": "vicon"})
    with pytest.raises(P.ParameterError, match="health.stale_frames"):
        P.from_flat(MocapIngestParams, {"health.stale_frames": 0})
    with pytest.raises(P.ParameterError, match="natnet.transport"):
        P.from_flat(MocapIngestParams, {"natnet.transport": "broadcast"})


def test_config_file_matches_the_dataclass_defaults():
    from pathlib import Path

    import yaml
    path = Path(__file__).resolve().parents[1] / "config" / "mocap_ingest.yaml"
    doc = yaml.safe_load(path.read_text())
    flat = P.flatten(doc["/**/mocap_ingest"]["ros__parameters"])
    assert set(flat) == set(P.to_flat(MocapIngestParams()))
    assert P.from_flat(MocapIngestParams, flat) == MocapIngestParams()


def test_scalar_rate_math_equals_the_frames_reference():
    from ductopus_ros.core.mocap.mocap_ingest import _qconj_mul, _rate_from_dq
    rng = np.random.default_rng(7)
    for _ in range(200):
        q0 = F.quat_normalize(rng.normal(size=4))
        q1 = F.quat_normalize(rng.normal(size=4))
        dt = float(rng.uniform(1e-3, 0.1))
        want = F.body_rate_from_quats(q0, q1, dt)
        got = _rate_from_dq(_qconj_mul(tuple(q0), tuple(q1)), dt)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("up,ref", [("y_up", F.motive_yup_to_ned), ("z_up", F.motive_zup_to_ned)])
def test_scalar_motive_conversion_equals_the_frames_reference(up, ref):
    rng = np.random.default_rng(8)
    for _ in range(100):
        p = tuple(rng.normal(size=3))
        q = F.quat_normalize(rng.normal(size=4))             # (w, x, y, z)
        want_p, want_q = ref(p, q)
        got_p, got_q = motive_to_ned(p, (q[1], q[2], q[3], q[0]), up)
        assert got_p == pytest.approx(want_p, abs=1e-12)
        assert abs(abs(float(np.dot(got_q, want_q))) - 1.0) < 1e-12
