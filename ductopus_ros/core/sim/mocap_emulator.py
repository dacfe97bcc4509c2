"""Emulated OptiTrack system: pose frames at a fixed rate with latency, noise, dropouts, tracking loss.

The emulator samples the true pose of the rigid body (the airframe reference point, NED / q_ned_frd)
at ``rate_hz`` (Motive: 120 Hz default, 240 or 360 possible), adds white position noise and a
small random rotation (body-frame rotation vector), and delivers each frame ``latency_s`` (plus
uniform jitter) after its mid-exposure capture time. A dropout loses a frame on the way (its
frame number is skipped, as a lost UDP packet is); a tracking-loss period delivers frames whose
``tracking_valid`` is false and whose pose is the last tracked one, as Motive does when too few
markers are seen. Every random draw comes from one seeded generator, so a run is reproducible.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from ..util.params import spec


@dataclass(frozen=True)
class MocapParams:
    rate_hz: float = spec(120.0, "Hz", "Motive frame rate (120 default; 240 and 360 possible)",
                          lo=1.0, hi=1000.0)
    latency_s: float = spec(0.005, "s", "capture (mid-exposure) to delivery latency (ASSUMPTION: "
                            "Motive processing + network)", lo=0.0, hi=1.0)
    latency_jitter_s: float = spec(0.0005, "s", "uniform extra latency 0..jitter per frame",
                                   lo=0.0, hi=0.5)
    position_noise_m: float = spec(0.0002, "m", "white position noise, standard deviation per axis",
                                   lo=0.0, hi=0.1)
    attitude_noise_rad: float = spec(0.0001, "rad",
                                     "white attitude noise, standard deviation per body axis "
                                     "(ASSUMPTION: 0.006 deg, a well-marked rigid body)",
                                     lo=0.0, hi=0.2)
    dropout_probability: float = spec(0.0, "1", "probability that a frame is lost on the way",
                                      lo=0.0, hi=1.0)
    tracking_loss_rate_hz: float = spec(0.0, "1/s", "mean rate of tracking-loss periods (Poisson)",
                                        lo=0.0, hi=100.0)
    tracking_loss_duration_s: float = spec(0.2, "s", "mean duration of a tracking-loss period "
                                           "(exponentially distributed)", lo=0.0, hi=60.0)
    seed: int = spec(1, "", "random seed of noise, dropouts and tracking loss", lo=0, hi=2**31 - 1)


@dataclass(frozen=True)
class MocapFrame:
    """One frame as the mocap system delivers it (poses in NED / q_ned_frd)."""

    frame_number: int
    capture_time_s: float       # mid-exposure time on the simulation clock
    arrival_time_s: float       # when it reaches the receiver
    position_ned: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    tracking_valid: bool
    mean_error_m: float         # marker residual, as Motive reports it


class MocapEmulator:
    def __init__(self, params: MocapParams = MocapParams()) -> None:
        self.params = params
        self.reset(0.0)

    def reset(self, now_s: float) -> None:
        p = self.params
        self._rng = random.Random(p.seed)
        self.period_s = 1.0 / p.rate_hz
        self.next_capture_s = now_s
        self.frame_number = 0
        self._queue: deque[MocapFrame] = deque()
        self._lost_until_s = -1.0
        self._next_loss_s = self._draw_next_loss(now_s)
        self._last_valid: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None
        self.frames_captured = 0
        self.frames_dropped = 0
        self.frames_untracked = 0

    def _draw_next_loss(self, now_s: float) -> float:
        rate = self.params.tracking_loss_rate_hz
        return math.inf if rate <= 0.0 else now_s + self._rng.expovariate(rate)

    def due(self, now_s: float) -> bool:
        """True when a frame should be captured at (or before) now_s."""
        return now_s + 1e-12 >= self.next_capture_s

    def capture(self, now_s: float, position_ned, q_ned_frd) -> None:
        """Sample the true pose at now_s (call when :meth:`due`)."""
        p = self.params
        rng = self._rng
        self.frame_number += 1
        self.frames_captured += 1
        # The frame carries its scheduled exposure time (exact 1/rate spacing, as Motive's);
        # the pose is the one at the physics step at or just after it (< one step later).
        t_cap = self.next_capture_s if self.next_capture_s <= now_s + 1e-12 else now_s
        if now_s - t_cap > self.period_s:      # the caller skipped frames: restart the grid
            t_cap = now_s
        self.next_capture_s = t_cap + self.period_s
        # tracking-loss periods
        if t_cap >= self._next_loss_s:
            self._lost_until_s = t_cap + rng.expovariate(1.0 / p.tracking_loss_duration_s) \
                if p.tracking_loss_duration_s > 0 else t_cap
            self._next_loss_s = self._draw_next_loss(self._lost_until_s)
        tracked = t_cap >= self._lost_until_s
        sp, sa = p.position_noise_m, p.attitude_noise_rad
        g = rng.gauss
        px, py, pz = (float(position_ned[0]) + g(0.0, sp), float(position_ned[1]) + g(0.0, sp),
                      float(position_ned[2]) + g(0.0, sp))
        q = _perturb(q_ned_frd, g(0.0, sa), g(0.0, sa), g(0.0, sa))
        latency = p.latency_s + rng.uniform(0.0, p.latency_jitter_s)
        lost_on_way = rng.random() < p.dropout_probability
        if tracked:
            pose = ((px, py, pz), q)
            self._last_valid = pose
            err = abs(g(0.0, 0.0002)) + 0.0001
        else:
            self.frames_untracked += 1
            pose = self._last_valid or ((px, py, pz), q)
            err = 0.0
        if lost_on_way:
            self.frames_dropped += 1
            return
        self._queue.append(MocapFrame(self.frame_number, t_cap, t_cap + latency, pose[0], pose[1],
                                      tracked, err))

    def pop_ready(self, now_s: float) -> list[MocapFrame]:
        """Frames that have arrived by now_s, in order of arrival."""
        q = self._queue
        if not q:
            return []
        # jitter can reorder arrivals: deliver whatever has arrived, earliest first
        ready = [f for f in q if f.arrival_time_s <= now_s + 1e-12]
        for f in ready:
            q.remove(f)
        ready.sort(key=lambda f: f.arrival_time_s)
        return ready

    def next_arrival_s(self) -> float:
        """Earliest time the next frame can arrive: a queued frame's arrival, else the next
        capture plus the minimum latency (a lower bound: jitter may make it later)."""
        t = self.next_capture_s + self.params.latency_s
        for f in self._queue:
            if f.arrival_time_s < t:
                t = f.arrival_time_s
        return t

    @property
    def pending(self) -> int:
        return len(self._queue)


def _perturb(q, rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """q * exp(r/2): a small body-frame rotation (rad) applied to q (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    if ang < 1e-15:
        return (w, x, y, z)
    s = math.sin(ang / 2) / ang
    bw, bx, by, bz = math.cos(ang / 2), rx * s, ry * s, rz * s
    out = (w * bw - x * bx - y * by - z * bz,
           w * bx + x * bw + y * bz - z * by,
           w * by - x * bz + y * bw + z * bx,
           w * bz + x * by - y * bx + z * bw)
    n = math.sqrt(sum(c * c for c in out))
    return tuple(c / n for c in out)  # type: ignore[return-value]
