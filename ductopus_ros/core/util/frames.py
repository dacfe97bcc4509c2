"""Quaternions, ZYX Euler angles and the frame conversions of the project.

Conventions (REP 103 for ROS data, aerospace inside the controller):

* Quaternions are numpy arrays ``(w, x, y, z)``, Hamilton product, and ``q_a_b`` rotates vectors
  from frame b to frame a: ``v_a = rotate(q_a_b, v_b)``.
* The controller works in NED world / FRD body. Attitude ``q_ned_frd``; ZYX Euler angles
  (yaw about down, then pitch, then roll) so that yaw 0 is nose north and positive yaw turns
  the nose east (clockwise seen from above).
* ROS mocap drivers publish ENU world / FLU body (REP 103).
* OptiTrack Motive streams Y-up (default) or Z-up, right-handed. With the rigid body's zero
  orientation as the body's nose and Motive's X as north, Y-up maps as
  ``x_n = x_m, y_n = z_m, z_n = -y_m`` (quaternion ``(w, x, z, -y)``) and Z-up as
  ``x_n = x_m, y_n = -y_m, z_n = -z_m`` (quaternion ``(w, x, -y, -z)``).

Each mapping is a proper rotation ``P`` applied to both world and body axes (or to world and body
separately for ENU/FLU -> NED/FRD); quaternions transform as ``q' = q_P q q_Pb^*``.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

ArrayLike = Sequence[float] | np.ndarray


# --- quaternion algebra ---------------------------------------------------------------------

def quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    return np.array([w, x, y, z], dtype=float)


IDENTITY = quat(1.0, 0.0, 0.0, 0.0)


def quat_mul(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conj(q: ArrayLike) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_normalize(q: ArrayLike) -> np.ndarray:
    """Unit quaternion; raises ValueError for a zero or non-finite quaternion."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"cannot normalise quaternion {q.tolist()}: norm {n}")
    return q / n


def quat_rotate(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Rotate vector v by unit quaternion q (v_a = q v_b q^*)."""
    return quat_to_rotmat(q) @ np.asarray(v, dtype=float)


def quat_from_axis_angle(axis: ArrayLike, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    s = math.sin(angle_rad / 2.0)
    return np.array([math.cos(angle_rad / 2.0), *(axis * s)])


def quat_to_rotmat(q: ArrayLike) -> np.ndarray:
    """Rotation matrix R_a_b of unit quaternion q_a_b."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a proper rotation matrix (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = quat_normalize(q)
    return q if q[0] >= 0 else -q


def quat_continuous(q: ArrayLike, q_prev: ArrayLike | None) -> np.ndarray:
    """q or -q, whichever is closer to q_prev (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    if q_prev is not None and float(np.dot(q, q_prev)) < 0.0:
        return -q
    return q


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi] (a float; :func:`wrap_angles` for arrays)."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def wrap_angles(angle: ArrayLike) -> np.ndarray | float:
    """Angles wrapped to (-pi, pi], element-wise; a float for a scalar."""
    a = np.asarray(angle, dtype=float)
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return float(out) if out.ndim == 0 else out


# --- Euler angles ---------------------------------------------------------------------------

def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """q_world_body = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_zyx_from_quat(q: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad; roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2]."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return wrap_angle(roll), pitch, wrap_angle(yaw)


def euler_rates_matrix(roll: float, pitch: float) -> np.ndarray:
    """Q in eta_dot = Q omega (paper eq. attitude dynamics), ZYX angles, FRD body rates."""
    sr, cr = math.sin(roll), math.cos(roll)
    tp, cp = math.tan(pitch), math.cos(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def body_rate_from_quats(q0: ArrayLike, q1: ArrayLike, dt: float) -> np.ndarray:
    """Mean body-frame angular velocity (rad/s) that takes q0 to q1 in dt seconds."""
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt}")
    dq = quat_mul(quat_conj(q0), q1)
    if dq[0] < 0:
        dq = -dq
    vec = dq[1:]
    s = float(np.linalg.norm(vec))
    if s < 1e-12:
        return 2.0 * vec / dt
    angle = 2.0 * math.atan2(s, dq[0])
    return vec / s * angle / dt


# --- frame conversions ----------------------------------------------------------------------

# Proper rotations between axis conventions (row i: which source axis gives target axis i).
_P_MOTIVE_YUP_TO_NED = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
_P_MOTIVE_ZUP_TO_NED = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
_P_ENU_TO_NED = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]])
_P_FLU_TO_FRD = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])

_Q_MOTIVE_YUP_TO_NED = rotmat_to_quat(_P_MOTIVE_YUP_TO_NED)
_Q_MOTIVE_ZUP_TO_NED = rotmat_to_quat(_P_MOTIVE_ZUP_TO_NED)
_Q_ENU_TO_NED = rotmat_to_quat(_P_ENU_TO_NED)
_Q_FLU_TO_FRD = rotmat_to_quat(_P_FLU_TO_FRD)


def _change(q_world: np.ndarray, q: ArrayLike, q_body: np.ndarray) -> np.ndarray:
    """q' = q_world q q_body^*: re-express q_a_b with new world (a) and body (b) axes."""
    return quat_mul(quat_mul(q_world, q), quat_conj(q_body))


def motive_yup_to_ned(position: ArrayLike, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Motive Y-up position and quaternion -> NED position and q_ned_frd."""
    p = np.asarray(position, dtype=float)
    qn = _change(_Q_MOTIVE_YUP_TO_NED, quat_normalize(q), _Q_MOTIVE_YUP_TO_NED)
    return _P_MOTIVE_YUP_TO_NED @ p, qn


def motive_zup_to_ned(position: ArrayLike, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Motive Z-up position and quaternion -> NED position and q_ned_frd."""
    p = np.asarray(position, dtype=float)
    qn = _change(_Q_MOTIVE_ZUP_TO_NED, quat_normalize(q), _Q_MOTIVE_ZUP_TO_NED)
    return _P_MOTIVE_ZUP_TO_NED @ p, qn


def enu_flu_to_ned_frd(position: ArrayLike, q_enu_flu: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """ROS (REP 103) ENU position / FLU attitude -> NED position / FRD attitude."""
    p = np.asarray(position, dtype=float)
    return _P_ENU_TO_NED @ p, _change(_Q_ENU_TO_NED, quat_normalize(q_enu_flu), _Q_FLU_TO_FRD)


def ned_frd_to_enu_flu(position: ArrayLike, q_ned_frd: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """NED position / FRD attitude -> ROS ENU position / FLU attitude (inverse of the above)."""
    p = np.asarray(position, dtype=float)
    q = _change(quat_conj(_Q_ENU_TO_NED), quat_normalize(q_ned_frd), quat_conj(_Q_FLU_TO_FRD))
    return _P_ENU_TO_NED.T @ p, q


def ned_to_motive_yup(position: ArrayLike, q_ned_frd: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`motive_yup_to_ned` (what a simulated Motive streams)."""
    p = np.asarray(position, dtype=float)
    q = _change(quat_conj(_Q_MOTIVE_YUP_TO_NED), quat_normalize(q_ned_frd),
                quat_conj(_Q_MOTIVE_YUP_TO_NED))
    return _P_MOTIVE_YUP_TO_NED.T @ p, q


def ned_to_motive_zup(position: ArrayLike, q_ned_frd: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`motive_zup_to_ned`."""
    p = np.asarray(position, dtype=float)
    q = _change(quat_conj(_Q_MOTIVE_ZUP_TO_NED), quat_normalize(q_ned_frd),
                quat_conj(_Q_MOTIVE_ZUP_TO_NED))
    return _P_MOTIVE_ZUP_TO_NED.T @ p, q


def vec_enu_to_ned(v: ArrayLike) -> np.ndarray:
    return _P_ENU_TO_NED @ np.asarray(v, dtype=float)


def vec_flu_to_frd(v: ArrayLike) -> np.ndarray:
    return _P_FLU_TO_FRD @ np.asarray(v, dtype=float)


vec_ned_to_enu = vec_enu_to_ned   # the swap is its own inverse
vec_frd_to_flu = vec_flu_to_frd


# --- the same conversions on plain floats (per-frame paths of the simulator) -----------------
# numpy's call overhead on 3- and 4-vectors costs more than the arithmetic; these give the
# results of the functions above (same products, in the same order) as tuples of floats.

def _qmul_f(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _unit_f(q: ArrayLike) -> tuple[float, float, float, float]:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"cannot normalise quaternion {[w, x, y, z]}: norm {n}")
    return (w / n, x / n, y / n, z / n)


def _conj_f(q: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q[0]), -float(q[1]), -float(q[2]), -float(q[3]))


def _tuple_f(q: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# _change(conj(Q), q, conj(Q)) = conj(Q) q Q: (left, right) factors per up axis
_QF_NED_TO_MOTIVE = {"y": (_conj_f(_Q_MOTIVE_YUP_TO_NED), _tuple_f(_Q_MOTIVE_YUP_TO_NED)),
                     "z": (_conj_f(_Q_MOTIVE_ZUP_TO_NED), _tuple_f(_Q_MOTIVE_ZUP_TO_NED))}
_PT_NED_TO_MOTIVE = {"y": tuple(tuple(float(c) for c in row) for row in _P_MOTIVE_YUP_TO_NED.T),
                     "z": tuple(tuple(float(c) for c in row) for row in _P_MOTIVE_ZUP_TO_NED.T)}
_QF_NED_TO_ENU = _conj_f(_Q_ENU_TO_NED)
_QF_FLU_TO_FRD = _tuple_f(_Q_FLU_TO_FRD)   # conj(conj(Q)): the body side of _change


def _rows_f(m: tuple, p: ArrayLike) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in p)
    return tuple(r[0] * x + r[1] * y + r[2] * z for r in m)  # type: ignore[return-value]


def ned_to_motive_f(position: ArrayLike, q_ned_frd: ArrayLike, up_axis: str = "y"
                    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """:func:`ned_to_motive_yup` (``up_axis`` "y") or :func:`ned_to_motive_zup` ("z") on floats:
    (Motive position, Motive quaternion (w, x, y, z))."""
    left, right = _QF_NED_TO_MOTIVE[up_axis]
    return (_rows_f(_PT_NED_TO_MOTIVE[up_axis], position),
            _qmul_f(_qmul_f(left, _unit_f(q_ned_frd)), right))


_PT_ENU_TO_NED = tuple(tuple(float(c) for c in row) for row in _P_ENU_TO_NED.T)


def ned_frd_to_enu_flu_f(position: ArrayLike, q_ned_frd: ArrayLike
                         ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """:func:`ned_frd_to_enu_flu` on floats."""
    return (_rows_f(_PT_ENU_TO_NED, position),
            _qmul_f(_qmul_f(_QF_NED_TO_ENU, _unit_f(q_ned_frd)), _QF_FLU_TO_FRD))
