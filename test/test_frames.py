"""Frame conversions against hand-worked cases: where UAV stacks most often go wrong."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ductopus_ros.core.util import frames as F

S45 = math.sqrt(0.5)
DEG = math.pi / 180


def close(a, b, tol=1e-12):
    return np.allclose(np.asarray(a, float), np.asarray(b, float), atol=tol)


def same_rotation(qa, qb, tol=1e-12):
    return close(qa, qb, tol) or close(qa, -np.asarray(qb), tol)


def test_yaw_90_turns_the_nose_east_and_reads_back_as_yaw_90():
    q = F.quat_from_euler_zyx(0.0, 0.0, 90 * DEG)
    assert close(q, [S45, 0, 0, S45])
    assert close(F.quat_rotate(q, [1, 0, 0]), [0, 1, 0])       # nose north -> east
    assert close(F.quat_rotate(q, [0, 1, 0]), [-1, 0, 0])      # right wing east -> south
    assert close(F.euler_zyx_from_quat(q), [0, 0, 90 * DEG])


def test_pitch_30_raises_the_nose():
    q = F.quat_from_euler_zyx(0.0, 30 * DEG, 0.0)
    assert close(q, [math.cos(15 * DEG), 0, math.sin(15 * DEG), 0])
    assert close(F.quat_rotate(q, [1, 0, 0]), [math.cos(30 * DEG), 0, -0.5])  # z up is negative in NED
    assert close(F.euler_zyx_from_quat(q), [0, 30 * DEG, 0])


def test_roll_30_lowers_the_right_wing():
    q = F.quat_from_euler_zyx(30 * DEG, 0.0, 0.0)
    assert close(F.quat_rotate(q, [0, 1, 0]), [0, math.cos(30 * DEG), 0.5])   # right wing goes down (+z)
    assert close(F.euler_zyx_from_quat(q), [30 * DEG, 0, 0])


def test_composed_yaw_then_pitch_then_roll_matches_the_rotation_matrix_product():
    roll, pitch, yaw = 10 * DEG, -20 * DEG, 135 * DEG
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]])
    rx = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]])
    q = F.quat_from_euler_zyx(roll, pitch, yaw)
    assert close(F.quat_to_rotmat(q), rz @ ry @ rx)
    assert close(F.euler_zyx_from_quat(q), [roll, pitch, yaw])
    # the same rotation composed from axis-angle quaternions
    qc = F.quat_mul(F.quat_mul(F.quat_from_axis_angle([0, 0, 1], yaw),
                               F.quat_from_axis_angle([0, 1, 0], pitch)),
                    F.quat_from_axis_angle([1, 0, 0], roll))
    assert same_rotation(q, qc)
    # yaw 90 then pitch 30: the nose points east and up
    q2 = F.quat_from_euler_zyx(0, 30 * DEG, 90 * DEG)
    assert close(F.quat_rotate(q2, [1, 0, 0]), [0, math.cos(30 * DEG), -0.5])


def test_rotmat_round_trip_for_random_rotations_including_near_180_degrees():
    rng = np.random.default_rng(1)
    qs = [F.quat_normalize(rng.normal(size=4)) for _ in range(200)]
    qs += [F.quat_from_axis_angle([1, 2, 3], math.pi - 1e-9), F.quat(0, 1, 0, 0), F.quat(0, 0, 0, 1)]
    for q in qs:
        assert same_rotation(F.rotmat_to_quat(F.quat_to_rotmat(q)), q, 1e-9)


def test_motive_y_up_maps_axes_as_x_z_minus_y():
    p, q = F.motive_yup_to_ned([1.0, 2.0, 3.0], [1, 0, 0, 0])
    assert close(p, [1.0, 3.0, -2.0])                    # x_n = x_m, y_n = z_m, z_n = -y_m
    assert close(q, [1, 0, 0, 0])                        # zero orientation = nose north, level
    qm = F.quat_normalize([0.9, 0.1, 0.2, 0.3])
    _, qn = F.motive_yup_to_ned([0, 0, 0], qm)
    assert close(qn, [qm[0], qm[1], qm[3], -qm[2]])      # quaternion (w, x, z, -y)


def test_body_turned_to_motive_plus_z_reads_yaw_plus_90_in_ned():
    # Motive Y-up: +z_m is east. Turning the nose from +x_m to +z_m is -90 deg about +y_m (up).
    q_motive = F.quat_from_axis_angle([0, 1, 0], -90 * DEG)
    _, q_ned = F.motive_yup_to_ned([0, 0, 0], q_motive)
    assert close(F.euler_zyx_from_quat(q_ned), [0, 0, 90 * DEG])


def test_motive_z_up_maps_axes_as_x_minus_y_minus_z():
    p, q = F.motive_zup_to_ned([1.0, 2.0, 3.0], [1, 0, 0, 0])
    assert close(p, [1.0, -2.0, -3.0]) and close(q, [1, 0, 0, 0])
    qm = F.quat_normalize([0.9, 0.1, 0.2, 0.3])
    _, qn = F.motive_zup_to_ned([0, 0, 0], qm)
    assert close(qn, [qm[0], qm[1], -qm[2], -qm[3]])


def test_ros_enu_flu_facing_east_is_ned_yaw_90():
    p, q = F.enu_flu_to_ned_frd([1.0, 2.0, 3.0], [1, 0, 0, 0])
    assert close(p, [2.0, 1.0, -3.0])                    # N = y_e, E = x_e, D = -z_e
    assert close(F.euler_zyx_from_quat(q), [0, 0, 90 * DEG])
    # facing north in ENU is a +90 deg yaw about z_up, i.e. yaw 0 in NED
    _, q = F.enu_flu_to_ned_frd([0, 0, 0], F.quat_from_axis_angle([0, 0, 1], 90 * DEG))
    assert close(F.euler_zyx_from_quat(q), [0, 0, 0], 1e-12)


def test_ros_flu_pitch_about_left_axis_is_nose_down_in_frd():
    # +30 deg about FLU y (left) tips the nose down: FRD pitch -30 deg; facing east: yaw 90
    _, q = F.enu_flu_to_ned_frd([0, 0, 0], F.quat_from_axis_angle([0, 1, 0], 30 * DEG))
    assert close(F.euler_zyx_from_quat(q), [0, -30 * DEG, 90 * DEG])
    # +20 deg about FLU x (forward) takes y_left towards up: the left wing rises, the right wing
    # drops, which is FRD roll +20 (both frames share the forward axis and its sense)
    _, q = F.enu_flu_to_ned_frd([0, 0, 0], F.quat_from_axis_angle([1, 0, 0], 20 * DEG))
    r, p, y = F.euler_zyx_from_quat(q)
    assert r == pytest.approx(20 * DEG, abs=1e-12) and y == pytest.approx(90 * DEG)


@pytest.mark.parametrize("fwd,inv", [(F.motive_yup_to_ned, F.ned_to_motive_yup),
                                     (F.motive_zup_to_ned, F.ned_to_motive_zup),
                                     (F.ned_frd_to_enu_flu, F.enu_flu_to_ned_frd)])
def test_conversions_invert_each_other(fwd, inv):
    rng = np.random.default_rng(2)
    for _ in range(50):
        p = rng.normal(size=3)
        q = F.quat_normalize(rng.normal(size=4))
        p2, q2 = inv(*fwd(p, q))
        assert close(p2, p, 1e-12) and same_rotation(q2, q, 1e-12)


def test_vectors_enu_ned_and_flu_frd():
    assert close(F.vec_enu_to_ned([1, 2, 3]), [2, 1, -3])
    assert close(F.vec_flu_to_frd([1, 2, 3]), [1, -2, -3])
    assert close(F.vec_ned_to_enu(F.vec_enu_to_ned([4, 5, 6])), [4, 5, 6])


def test_quaternion_sign_continuity_keeps_the_hemisphere():
    q = F.quat_from_euler_zyx(0.1, 0.2, 3.1)
    assert close(F.quat_continuous(-q, q), q)
    assert close(F.quat_continuous(q, q), q)
    assert close(F.quat_continuous(q, None), q)
    # a yaw sweep across +-pi never flips sign with continuity applied
    prev = None
    for yaw in np.linspace(2.5, 3.8, 50):
        qn = F.quat_continuous(F.rotmat_to_quat(F.quat_to_rotmat(F.quat_from_euler_zyx(0, 0, yaw))), prev)
        if prev is not None:
            assert float(np.dot(qn, prev)) > 0.99
        prev = qn


def test_wrap_angle_to_half_open_interval():
    assert F.wrap_angle(math.pi) == pytest.approx(math.pi)
    assert F.wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert F.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert F.wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert F.wrap_angle(0.25 + 20 * math.pi) == pytest.approx(0.25)
    yaw_err = F.wrap_angle(179 * DEG - (-179 * DEG))
    assert yaw_err == pytest.approx(-2 * DEG)            # the short way round


def test_wrap_angles_for_arrays_agrees_with_wrap_angle():
    a = np.linspace(-7 * math.pi, 7 * math.pi, 1001)
    assert close(F.wrap_angles(a), np.array([F.wrap_angle(x) for x in a]), 1e-12)
    assert F.wrap_angles(-math.pi) == pytest.approx(math.pi) and isinstance(F.wrap_angles(1.0), float)


def test_stamp_to_s_reads_sec_and_nanosec():
    from types import SimpleNamespace

    from ductopus_ros.core.util.stamps import stamp_to_s
    assert stamp_to_s(SimpleNamespace(sec=12, nanosec=500_000_000)) == 12.5


def test_body_rate_from_quaternion_difference():
    q0 = F.quat_from_euler_zyx(0.2, -0.1, 1.0)
    for axis, rate in (([1, 0, 0], 1.0), ([0, 1, 0], -2.0), ([0, 0, 1], 0.5)):
        q1 = F.quat_mul(q0, F.quat_from_axis_angle(axis, rate * 0.01))   # body-frame increment
        assert close(F.body_rate_from_quats(q0, q1, 0.01), np.array(axis) * rate, 1e-9)
        assert close(F.body_rate_from_quats(q0, -q1, 0.01), np.array(axis) * rate, 1e-9)
    with pytest.raises(ValueError):
        F.body_rate_from_quats(q0, q0, 0.0)


def test_euler_rates_matrix_maps_body_rates_to_angle_rates():
    # level: identity; rolled 90 deg: body q (pitch rate) becomes yaw-rate-like
    assert close(F.euler_rates_matrix(0, 0), np.eye(3))
    roll, pitch = 0.3, 0.2
    q = F.quat_from_euler_zyx(roll, pitch, 0.4)
    w = np.array([0.1, -0.2, 0.3])
    dt = 1e-6
    q1 = F.quat_mul(q, F.quat_from_axis_angle(w / np.linalg.norm(w), np.linalg.norm(w) * dt))
    deta = (np.array(F.euler_zyx_from_quat(q1)) - np.array(F.euler_zyx_from_quat(q))) / dt
    assert close(F.euler_rates_matrix(roll, pitch) @ w, deta, 1e-5)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        F.quat_normalize([0, 0, 0, 0])
    with pytest.raises(ValueError):
        F.quat_normalize([float("nan"), 0, 0, 1])


def test_float_conversions_equal_the_numpy_ones_to_1e_15_and_reject_a_zero_quaternion():
    rng = np.random.default_rng(7)
    for _ in range(500):
        p, q = rng.normal(size=3) * 3.0, rng.normal(size=4)
        for axis, numpy_fn in (("y", F.ned_to_motive_yup), ("z", F.ned_to_motive_zup)):
            (pa, qa), (pb, qb) = numpy_fn(p, q), F.ned_to_motive_f(p, q, axis)
            assert np.max(np.abs(pa - pb)) < 1e-14 and np.max(np.abs(qa - qb)) < 1e-15
        (pa, qa), (pb, qb) = F.ned_frd_to_enu_flu(p, q), F.ned_frd_to_enu_flu_f(p, q)
        assert np.max(np.abs(pa - pb)) < 1e-14 and np.max(np.abs(qa - qb)) < 1e-15
    # a hand-worked case: NED (1, 2, 3) is Motive Y-up (1, -3, 2); yaw 90 deg about down is
    # a turn about Motive -Y
    pos, qm = F.ned_to_motive_f((1.0, 2.0, 3.0), F.quat_from_euler_zyx(0.0, 0.0, math.pi / 2))
    assert pos == (1.0, -3.0, 2.0)
    assert np.allclose(qm, [math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0], atol=1e-15)
    with pytest.raises(ValueError):
        F.ned_to_motive_f((0, 0, 0), (0, 0, 0, 0))
