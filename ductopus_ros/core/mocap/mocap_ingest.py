"""Mocap samples -> vehicle attitude state (NED/FRD), with health checks (gaps, repeats,
out-of-order samples, pose jumps, implausible stamps, staleness).

ROS-free: ``nodes/mocap_ingest.py`` feeds it samples from NatNet or from a PoseStamped topic and
publishes what comes out. The paper's controller runs on OptiTrack attitude (Sec. V); this is the
part that turns poses into the state the LADRC loop needs, and refuses to pass on bad poses.

Per accepted sample:

* frame conversion (``core/util/frames.py``): Motive Y-up or Z-up (Motive X = north, the rigid body's
  zero orientation = the body's nose) or ROS ENU/FLU -> NED position and ``q_ned_frd``, sign
  continuous;
* ZYX Euler angles (roll, pitch, yaw; yaw 0 = nose north, positive = nose east);
* body rates from the quaternion difference of consecutive accepted samples over the **capture**
  time step (Motive's mid-exposure clock, or the PoseStamped stamps), not the arrival step, so
  network jitter does not become rate noise; then a first-order low-pass, cut-off
  ``filter.rate_cutoff_hz`` (default 30 Hz: at 120-360 Hz capture this removes most of the
  differentiated marker noise while adding ~1/(2 pi fc) = 5.3 ms of lag, well below the
  attitude loop's time scale of a few tens of ms). Velocity likewise with
  ``filter.velocity_cutoff_hz``. The filter uses the actual step, alpha = 1 - exp(-2 pi fc dt).

Health (counted, never raised):

* tracking-valid flag honoured: an untracked frame is published with ``tracking_valid`` false
  and never updates attitude or rates;
* frame-number gaps (missed frames) and repeats (same number again, dropped) counted;
* out-of-order samples (capture stamp not newer than the last one; the capture clock is
  authoritative, frame numbers only tell repeats and gaps) dropped; after
  ``health.reaccept_frames`` consecutive ones the source is taken as restarted and followed again;
* jumps: position and attitude change bounded by ``jump_position_m + max_speed_m_s dt`` and
  ``jump_angle_rad + max_rate_rad_s dt``; a sample beyond is flagged and dropped; after
  ``health.reaccept_frames`` consecutive jumps the new pose is accepted as a re-acquisition
  (counted);
* stale after ``health.stale_frames`` frames without a fresh valid sample, counted by frame
  numbers (so invalid frames count) and by time (so a stopped stream counts), the frame period
  learned from the capture stamps;
* sample age: capture time mapped to our clock (:class:`ClockMapper`) to publish time; a sample
  older than ``health.max_age_s`` at arrival (or from the future) is dropped as implausible
  (replayed or forged datagram, or a source on another clock);
* latency percentiles (:class:`ductopus_ros.core.util.stats.LatencyStats`, used by the node).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..util import frames as F
from ..util.params import spec

UP_AXES = ("y_up", "z_up")   # not bare y / z: YAML 1.1 reads those as booleans
SOURCES = ("natnet", "topic")
TRANSPORTS = ("unicast", "multicast")

# ---------------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NatNetParams:
    server_address: str = spec("127.0.0.1", "", "Motive host (IPv4 address or name)")
    command_port: int = spec(1510, "", "Motive command port (Motive default 1510)", lo=1, hi=65535)
    transport: str = spec("unicast", "", "unicast (connect + keep-alive) or multicast (join group)",
                          choices=TRANSPORTS)
    multicast_address: str = spec("", "", "multicast group; empty = the one Motive announces "
                                  "(Motive default 239.255.42.99)")
    data_port: int = spec(0, "", "multicast data port; 0 = the one Motive announces (default 1511)",
                          lo=0, hi=65535)
    local_interface: str = spec("127.0.0.1", "", "our interface address towards Motive (bind and "
                                "multicast join)")
    rigid_body_name: str = spec("ductopus", "", "Motive rigid-body name, mapped to its streaming "
                                "id through the model definitions")
    rigid_body_id: int = spec(-1, "", "streaming id to use instead of the name lookup (-1 = look "
                              "the name up)", lo=-1, hi=2 ** 31 - 1)
    keepalive_period_s: float = spec(1.0, "s", "unicast keep-alive period", lo=0.05, hi=60.0)
    connect_retry_s: float = spec(0.5, "s", "period of CONNECT until Motive answers", lo=0.05,
                                  hi=60.0)
    echo_period_s: float = spec(1.0, "s", "echo (clock mapping) period; 0 = off", lo=0.0, hi=60.0)
    socket_buffer_bytes: int = spec(2097152, "bytes", "receive buffer of the sockets", lo=65536,
                                    hi=67108864)
    rt_priority: int = spec(0, "", "SCHED_FIFO priority of the receive thread (1-99, needs "
                            "CAP_SYS_NICE); 0 = normal scheduling", lo=0, hi=99)


@dataclass(frozen=True)
class TopicParams:
    input_topic: str = spec("", "", "PoseStamped to read when source is 'topic' (ENU world, FLU "
                            "body, REP 103); empty = the contract name mocap/pose")


@dataclass(frozen=True)
class HealthParams:
    stale_frames: int = spec(3, "frames", "frames without a fresh valid sample before the state "
                             "is stale (3 frames = 25 ms at 120 Hz)", lo=1, hi=1000)
    nominal_rate_hz: float = spec(120.0, "Hz", "mocap rate assumed until learned from the capture "
                                  "stamps", lo=1.0, hi=2000.0)
    jump_position_m: float = spec(0.10, "m", "position change allowed between samples beyond the "
                                  "speed bound", lo=0.0)
    max_speed_m_s: float = spec(10.0, "m/s", "speed bound for the position jump check", lo=0.0)
    jump_angle_rad: float = spec(0.25, "rad", "attitude change allowed between samples beyond the "
                                 "rate bound", lo=0.0, hi=math.pi)
    max_rate_rad_s: float = spec(30.0, "rad/s", "angular-rate bound for the attitude jump check",
                                 lo=0.0)
    reaccept_frames: int = spec(10, "frames", "consecutive jumps / out-of-order samples after "
                                "which the new pose or stream is accepted", lo=1, hi=100000)
    stale_republish_s: float = spec(0.1, "s", "period of re-publishing a stale state", lo=0.005,
                                    hi=10.0)
    max_age_s: float = spec(0.5, "s", "samples captured longer ago than this (or more than "
                            "future_tolerance_s in the future) are dropped as implausible; "
                            "0 = no check (e.g. replaying a bag with its original stamps)",
                            lo=0.0, hi=3600.0)
    future_tolerance_s: float = spec(0.05, "s", "how far in the future a capture stamp may be "
                                     "(clock mapping error)", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class FilterParams:
    rate_cutoff_hz: float = spec(30.0, "Hz", "first-order low-pass cut-off of the body rates "
                                 "(differentiated quaternions); lag ~ 1/(2 pi fc)", lo=0.1,
                                 hi=1000.0)
    velocity_cutoff_hz: float = spec(10.0, "Hz", "first-order low-pass cut-off of the velocity",
                                     lo=0.1, hi=1000.0)


@dataclass(frozen=True)
class MocapIngestParams:
    source: str = spec("natnet", "", "natnet (Motive directly) or topic (PoseStamped from a ROS "
                       "mocap driver)", choices=SOURCES)
    up_axis: str = spec("y_up", "", "Motive up axis: y_up (Motive default) or z_up", choices=UP_AXES)
    diagnostics_period_s: float = spec(1.0, "s", "period of /diagnostics", lo=0.05, hi=60.0)
    latency_window: int = spec(4096, "samples", "samples kept for latency percentiles", lo=16,
                               hi=1000000)
    natnet: NatNetParams = field(default_factory=NatNetParams)
    topic: TopicParams = field(default_factory=TopicParams)
    health: HealthParams = field(default_factory=HealthParams)
    filter: FilterParams = field(default_factory=FilterParams)


# ---------------------------------------------------------------------------------------------
# frame conversion
# ---------------------------------------------------------------------------------------------


def motive_to_ned(position: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float],
                  up_axis: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Motive position / quaternion (qx, qy, qz, qw as NatNet sends) -> NED position and
    q_ned_frd (w, x, y, z). The axis permutations of ``frames.motive_yup_to_ned`` /
    ``motive_zup_to_ned`` written out on scalars (the per-packet path; a test keeps them equal):
    Y-up (x, y, z) -> (x, z, -y), quaternion (w, x, z, -y); Z-up (x, -y, -z), (w, x, -y, -z).
    The quaternion is not normalised here (the pipeline does it)."""
    x, y, z = position
    qx, qy, qz, qw = quat_xyzw
    if up_axis in ("y_up", "y"):
        return (x, z, -y), (qw, qx, qz, -qy)
    if up_axis in ("z_up", "z"):
        return (x, -y, -z), (qw, qx, -qy, -qz)
    raise ValueError(f"up_axis = {up_axis!r}: expected 'y_up' or 'z_up'")


def ned_to_motive(position_ned, q_ned_frd, up_axis: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Inverse of :func:`motive_to_ned`: (position, (qx, qy, qz, qw)) in Motive coordinates."""
    if up_axis in ("y_up", "y"):
        p, q = F.ned_to_motive_yup(position_ned, q_ned_frd)
    elif up_axis in ("z_up", "z"):
        p, q = F.ned_to_motive_zup(position_ned, q_ned_frd)
    else:
        raise ValueError(f"up_axis = {up_axis!r}: expected 'y_up' or 'z_up'")
    return tuple(float(c) for c in p), (float(q[1]), float(q[2]), float(q[3]), float(q[0]))


# ---------------------------------------------------------------------------------------------
# clock mapping, statistics
# ---------------------------------------------------------------------------------------------


class _WindowMin:
    """Sliding-window minimum (or maximum) of (time, value) pairs, O(1) amortised."""

    def __init__(self, window_s: float, maximum: bool = False) -> None:
        self.window_s = window_s
        self.sign = -1.0 if maximum else 1.0
        self._q: deque[tuple[float, float]] = deque()

    def add(self, t: float, value: float) -> None:
        v = self.sign * value
        q = self._q
        while q and q[-1][1] >= v:
            q.pop()
        q.append((t, v))
        while q and q[0][0] < t - self.window_s:
            q.popleft()

    def value(self) -> float | None:
        return self.sign * self._q[0][1] if self._q else None

    def clear(self) -> None:
        self._q.clear()


class ClockMapper:
    """Maps Motive's high-resolution clock to our clock: ``local = ticks / f + offset``.

    The offset is bracketed from both sides and the midpoint used:

    * every frame gives an upper bound: it cannot arrive before it was sent, so
      ``offset <= t_recv - transmit_ticks / f`` (sliding minimum over ``window_s``);
    * every echo gives a lower bound: the server stamped the request after we sent it, so
      ``offset >= t_send - server_ticks / f`` (sliding maximum), and another upper bound
      ``offset <= t_recv - server_ticks / f``.

    With frames only (no echo), the estimate is the upper bound: ages then read short by the
    minimum network transit (tens of microseconds on a LAN). The window tracks clock drift.
    """

    def __init__(self, clock_frequency_hz: float, window_s: float = 5.0) -> None:
        if clock_frequency_hz <= 0:
            raise ValueError(f"clock frequency {clock_frequency_hz} Hz: expected > 0")
        self.inv_f = 1.0 / float(clock_frequency_hz)
        self._hi = _WindowMin(window_s)
        self._lo = _WindowMin(window_s * 4, maximum=True)

    def observe_frame(self, transmit_ticks: int, recv_local_s: float) -> None:
        if transmit_ticks > 0:
            self._hi.add(recv_local_s, recv_local_s - transmit_ticks * self.inv_f)

    def observe_echo(self, send_local_s: float, recv_local_s: float, server_ticks: int) -> None:
        s = server_ticks * self.inv_f
        self._lo.add(recv_local_s, send_local_s - s)
        self._hi.add(recv_local_s, recv_local_s - s)

    def offset_s(self) -> float | None:
        hi = self._hi.value()
        if hi is None:
            return None
        lo = self._lo.value()
        if lo is None or lo > hi:
            return hi
        return 0.5 * (lo + hi)

    def to_local(self, ticks: int) -> float | None:
        off = self.offset_s()
        if off is None or ticks <= 0:
            return None
        return ticks * self.inv_f + off


# ---------------------------------------------------------------------------------------------
# samples and state
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSample:
    """One pose, already in NED / FRD (see :func:`motive_to_ned`, ``frames.enu_flu_to_ned_frd``)."""

    position_ned: Sequence[float]    # m, NED
    q_ned_frd: Sequence[float]       # (w, x, y, z), any norm > 0
    tracking_valid: bool
    capture_stamp_s: float           # capture time on the source's clock (for dt)
    capture_local_s: float | None    # capture time on our clock (for age), None if unknown
    recv_local_s: float              # arrival on our clock
    frame_number: int | None = None  # None: the pipeline counts samples itself
    mean_error_m: float = 0.0


@dataclass(frozen=True)
class VehicleState:
    """What goes out on ``state`` (AttitudeState)."""

    q_ned_frd: np.ndarray
    roll: float
    pitch: float
    yaw: float
    body_rate_frd: np.ndarray
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    tracking_valid: bool
    stale: bool
    frame_number: int
    capture_local_s: float           # header stamp: capture time on our clock
    fresh: bool                      # this sample updated the attitude


@dataclass
class HealthCounters:
    samples: int = 0
    accepted: int = 0
    invalid_tracking: int = 0
    non_finite: int = 0
    gaps: int = 0                    # gap events
    missed_frames: int = 0           # frames missing in those gaps
    repeats: int = 0
    out_of_order: int = 0
    frame_number_resets: int = 0
    stream_restarts: int = 0
    jumps: int = 0
    jump_reacquisitions: int = 0
    implausible_stamps: int = 0
    stale_events: int = 0


class _LowPass:
    """First-order low-pass on a 3-tuple, y += (1 - exp(-2 pi fc dt)) (x - y), actual dt."""

    __slots__ = ("fc", "y")

    def __init__(self, cutoff_hz: float) -> None:
        self.fc = cutoff_hz
        self.y: tuple[float, float, float] | None = None

    def update(self, x: tuple[float, float, float], dt: float) -> tuple[float, float, float]:
        y = self.y
        if y is None:
            self.y = y = (x[0], x[1], x[2])
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * self.fc * dt)
            self.y = y = (y[0] + a * (x[0] - y[0]), y[1] + a * (x[1] - y[1]),
                          y[2] + a * (x[2] - y[2]))
        return y

    def reset(self) -> None:
        self.y = None


def _qconj_mul(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    """a^* b (Hamilton), quaternions (w, x, y, z)."""
    aw, ax, ay, az = a[0], -a[1], -a[2], -a[3]
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _rate_from_dq(dq: tuple, dt: float) -> tuple[float, float, float]:
    """Mean body rate of the body-frame delta rotation dq over dt (= frames.body_rate_from_quats)."""
    w, x, y, z = dq
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x / dt, 2.0 * y / dt, 2.0 * z / dt)
    k = 2.0 * math.atan2(s, w) / (s * dt)
    return (x * k, y * k, z * k)


_ZERO3 = np.zeros(3)


class MocapPipeline:
    """Health checks, conversion to Euler angles, rates and velocity (see module docstring)."""

    def __init__(self, health: HealthParams | None = None, filt: FilterParams | None = None) -> None:
        self.health = health or HealthParams()
        self.filt = filt or FilterParams()
        self.counters = HealthCounters()
        self._rate_lp = _LowPass(self.filt.rate_cutoff_hz)
        self._vel_lp = _LowPass(self.filt.velocity_cutoff_hz)
        self.period_s = 1.0 / self.health.nominal_rate_hz
        self._last_fn: int | None = None          # last frame number seen (any validity)
        self._last_stamp: float | None = None     # capture stamp of the last in-order sample
        self._last_valid_fn: int | None = None
        self._last_valid_recv: float | None = None
        self._ref: PoseSample | None = None       # last accepted sample
        self._q_prev: tuple[float, float, float, float] | None = None
        self._p_prev: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._last_state: VehicleState | None = None
        self._count = 0
        self._frames_since_valid = 0
        self._bad_order_run = 0
        self._jump_run = 0
        self.stale = True

    # --- configuration ---------------------------------------------------------------------
    def configure(self, health: HealthParams, filt: FilterParams) -> None:
        self.health = health
        self.filt = filt
        self._rate_lp.fc = filt.rate_cutoff_hz
        self._vel_lp.fc = filt.velocity_cutoff_hz

    @property
    def last_state(self) -> VehicleState | None:
        return self._last_state

    # --- staleness ---------------------------------------------------------------------------
    def stale_deadline(self) -> float | None:
        """Local time at which the state becomes stale if no fresh valid sample arrives."""
        if self._last_valid_recv is None:
            return None
        return self._last_valid_recv + self.health.stale_frames * self.period_s

    def check_stale(self, now_local_s: float) -> VehicleState | None:
        """Mark the state stale if the stream stopped; returns the stale state to publish the
        first time (None if nothing changed)."""
        deadline = self.stale_deadline()
        if self.stale or deadline is None or now_local_s < deadline:
            return None
        return self._go_stale()

    def _go_stale(self) -> VehicleState | None:
        if not self.stale:
            self.stale = True
            self.counters.stale_events += 1
        s = self._last_state
        if s is None:
            return None
        s = VehicleState(s.q_ned_frd, s.roll, s.pitch, s.yaw, s.body_rate_frd, s.position_ned,
                         s.velocity_ned, s.tracking_valid, True, s.frame_number,
                         s.capture_local_s, False)
        self._last_state = s
        return s

    # --- main entry --------------------------------------------------------------------------
    def process(self, s: PoseSample) -> VehicleState | None:
        """One sample in; the state to publish out, or None if the sample was dropped."""
        h = self.health
        c = self.counters
        c.samples += 1
        self._count += 1
        fn = s.frame_number if s.frame_number is not None else None

        # capture time against arrival: a replayed, forged or foreign-clock sample is dropped
        if h.max_age_s > 0.0 and s.capture_local_s is not None:
            age = s.recv_local_s - s.capture_local_s
            if not (-h.future_tolerance_s <= age <= h.max_age_s):
                c.implausible_stamps += 1
                return None

        # ordering by capture time (authoritative); the frame number tells repeats and gaps
        last_fn, last_stamp = self._last_fn, self._last_stamp
        if last_stamp is not None and s.capture_stamp_s <= last_stamp:
            if fn is not None and fn == last_fn and s.capture_stamp_s == last_stamp:
                c.repeats += 1
                return None
            c.out_of_order += 1
            self._bad_order_run += 1
            if self._bad_order_run < h.reaccept_frames:
                return None
            c.stream_restarts += 1      # the source restarted its clock: follow it from here
            self._restart()
            last_fn = last_stamp = None
        self._bad_order_run = 0

        # frame numbering for samples without one: from the capture step
        if fn is None:
            steps = 1 if last_stamp is None else max(
                1, int(round((s.capture_stamp_s - last_stamp) / self.period_s)))
            fn = (last_fn if last_fn is not None else 0) + steps
        step = 1
        if last_fn is not None:
            if fn > last_fn + 1:
                c.gaps += 1
                c.missed_frames += fn - last_fn - 1
                step = fn - last_fn
            elif fn <= last_fn:
                c.frame_number_resets += 1    # newer capture, older number: renumbered stream
        prev_stamp, prev_fn = last_stamp, last_fn
        self._last_fn = fn
        self._last_stamp = s.capture_stamp_s
        self._frames_since_valid += step

        # learn the frame period from consecutive capture stamps
        if prev_stamp is not None and prev_fn is not None and fn > prev_fn:
            dt_frame = (s.capture_stamp_s - prev_stamp) / (fn - prev_fn)
            if 0.0 < dt_frame < 1.0:
                self.period_s += 0.05 * (dt_frame - self.period_s)

        if not s.tracking_valid:
            c.invalid_tracking += 1
            return self._unfresh(fn, s, tracking_valid=False)
        # scalar math from here: numpy on 3- and 4-vectors costs more than it computes
        px, py, pz = (float(v) for v in s.position_ned)
        qw, qx, qy, qz = (float(v) for v in s.q_ned_frd)
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        if not (math.isfinite(px + py + pz) and math.isfinite(n2)) or n2 < 1e-12:
            c.non_finite += 1
            return self._unfresh(fn, s, tracking_valid=False)
        inv = 1.0 / math.sqrt(n2)
        q = (qw * inv, qx * inv, qy * inv, qz * inv)
        qp = self._q_prev
        if qp is not None and q[0] * qp[0] + q[1] * qp[1] + q[2] * qp[2] + q[3] * qp[3] < 0.0:
            q = (-q[0], -q[1], -q[2], -q[3])             # sign continuity

        ref = self._ref
        dt = s.capture_stamp_s - ref.capture_stamp_s if ref is not None else 0.0
        dq = None
        if ref is not None and dt > 0.0:
            # body-frame delta rotation dq = q_prev^* q; position step
            rx, ry, rz = self._p_prev
            dp = math.sqrt((px - rx) ** 2 + (py - ry) ** 2 + (pz - rz) ** 2)
            dq = _qconj_mul(qp, q)
            ang = 2.0 * math.atan2(math.sqrt(dq[1] ** 2 + dq[2] ** 2 + dq[3] ** 2), abs(dq[0]))
            if dp > h.jump_position_m + h.max_speed_m_s * dt or \
                    ang > h.jump_angle_rad + h.max_rate_rad_s * dt:
                c.jumps += 1
                self._jump_run += 1
                if self._jump_run < h.reaccept_frames:
                    return self._unfresh(fn, s, tracking_valid=True, publish=False)
                c.jump_reacquisitions += 1
                ref = None          # re-acquired: start the filters from this pose
        self._jump_run = 0

        if ref is not None and dt > 0.0 and dq is not None:
            rate = self._rate_lp.update(_rate_from_dq(dq, dt), dt)
            rx, ry, rz = self._p_prev
            vel = self._vel_lp.update(((px - rx) / dt, (py - ry) / dt, (pz - rz) / dt), dt)
        else:
            self._rate_lp.reset()
            self._vel_lp.reset()
            rate = vel = (0.0, 0.0, 0.0)
        roll, pitch, yaw = F.euler_zyx_from_quat(q)
        self._ref = s
        self._q_prev = q
        self._p_prev = (px, py, pz)
        self._last_valid_fn = fn
        self._frames_since_valid = 0
        self._last_valid_recv = s.recv_local_s
        if self.stale:
            self.stale = False
        c.accepted += 1
        stamp = s.capture_local_s if s.capture_local_s is not None else s.recv_local_s
        st = VehicleState(np.array(q), roll, pitch, yaw, np.array(rate), np.array((px, py, pz)),
                          np.array(vel), True, False, fn, stamp, True)
        self._last_state = st
        return st

    def _unfresh(self, fn: int, s: PoseSample, *, tracking_valid: bool,
                 publish: bool = True) -> VehicleState | None:
        """A sample that does not update the attitude: count towards staleness, and (for
        untracked frames) publish the last attitude with tracking_valid false."""
        if self._last_valid_fn is None or self._frames_since_valid >= self.health.stale_frames:
            self._go_stale()
        if not publish:
            return None
        last = self._last_state
        stamp = s.capture_local_s if s.capture_local_s is not None else s.recv_local_s
        if last is None:
            q = np.array(F.IDENTITY)
            st = VehicleState(q, 0.0, 0.0, 0.0, _ZERO3.copy(), _ZERO3.copy(), _ZERO3.copy(),
                              tracking_valid, True, fn, stamp, False)
        else:
            st = VehicleState(last.q_ned_frd, last.roll, last.pitch, last.yaw, last.body_rate_frd,
                              last.position_ned, last.velocity_ned, tracking_valid, self.stale,
                              fn, stamp, False)
        self._last_state = st
        return st

    def reject_implausible(self) -> None:
        """Count a sample the caller dropped because its capture stamps are impossible."""
        self.counters.samples += 1
        self.counters.implausible_stamps += 1

    def _restart(self) -> None:
        self._last_fn = None
        self._last_stamp = None
        self._last_valid_fn = None
        self._ref = None
        self._rate_lp.reset()
        self._vel_lp.reset()
