"""Steps of the ESO's roll/pitch disturbance torque: the attached-load estimator's detector.

Owns :class:`EsoSample` (what the estimator takes from ductopus_interfaces/EsoState),
:class:`TorqueStepDetector` (low-pass filter, settle test, slowly tracked baseline) and the
:class:`TorqueStep` it reports. Knows nothing about slots: :mod:`.load_estimator` attributes the
steps to slots.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .slot_params import SlotManagerParams


@dataclass(frozen=True)
class EsoSample:
    """The part of ductopus_interfaces/EsoState the estimator uses."""

    t_s: float
    armed: bool                                  # mode == MODE_ARMED (estimates meaningful)
    disturbance_torque_n_m: tuple[float, float, float]
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)   # z2
    estimated_mass_kg: float = math.nan          # altitude ESO total mass (NaN: inactive)


@dataclass(frozen=True)
class TorqueStep:
    """A settled change of the filtered roll/pitch disturbance torque."""

    t_s: float
    delta_n_m: tuple[float, float]          # (roll, pitch) N m, body FRD
    mass_change_kg: float                   # altitude-ESO mass change over the step (NaN: none)


class TorqueStepDetector:
    """Low-pass filter + settle detector on the ESO roll/pitch disturbance torque.

    The filtered torque tau_f follows tau_f += (1 - exp(-dt/T)) (tau - tau_f) with T =
    ``eso_filter_time_constant_s`` and dt from the sample stamps (so it works on sim time and at
    any ESO rate). tau_f is *settled* when it stayed within ``settle_tolerance_n_m`` over
    ``settle_time_s`` (slope test on the window means) and the body rates are small. A settled
    window mean that differs from the baseline (the last settled level) by more than the
    detection threshold is a :class:`TorqueStep`; smaller differences are drift, followed
    slowly. Disarming or a gap in the samples restarts everything (a baseline is only valid in
    one continuous flight).
    """

    def __init__(self, params: SlotManagerParams, threshold_n_m: float) -> None:
        self.p = params
        self.threshold_n_m = threshold_n_m
        self.filtered: np.ndarray | None = None
        self.baseline: np.ndarray | None = None
        self.mass_filtered = math.nan
        self.mass_baseline = math.nan
        self._t: float | None = None
        self._window = _HalvedWindow()
        self.level: np.ndarray | None = None   # settled window mean, None while not settled
        self.rejected = 0
        self.samples = 0

    def reset(self) -> None:
        self.filtered = None
        self.baseline = None
        self.mass_filtered = math.nan
        self.mass_baseline = math.nan
        self._t = None
        self.level = None
        self._window.clear()

    @property
    def active(self) -> bool:
        return self.baseline is not None

    def set_params(self, params: SlotManagerParams, threshold_n_m: float) -> None:
        """New parameters and detection threshold; the filter state is kept."""
        self.p = params
        self.threshold_n_m = threshold_n_m

    def update(self, s: EsoSample) -> TorqueStep | None:
        tau = np.array(s.disturbance_torque_n_m[:2], dtype=float)
        if not (math.isfinite(s.t_s) and np.all(np.isfinite(tau))):
            self.rejected += 1
            return None
        if not s.armed:
            self.reset()
            return None
        if self._t is not None and not (0.0 <= s.t_s - self._t <= self.p.max_sample_gap_s):
            self.reset()
        self.samples += 1
        if self.filtered is None or self._t is None:
            self.filtered = tau.copy()
            self.mass_filtered = s.estimated_mass_kg
            self._t = s.t_s
            self._window.push(s.t_s, self.filtered)
            return None
        dt = s.t_s - self._t
        self._t = s.t_s
        a = 1.0 - math.exp(-dt / self.p.eso_filter_time_constant_s)
        self.filtered = self.filtered + a * (tau - self.filtered)
        if math.isfinite(s.estimated_mass_kg):
            self.mass_filtered = (s.estimated_mass_kg if not math.isfinite(self.mass_filtered)
                                  else self.mass_filtered
                                  + a * (s.estimated_mass_kg - self.mass_filtered))
        else:
            self.mass_filtered = math.nan
        self._window.push(s.t_s, self.filtered)
        self._window.expire(s.t_s - self.p.settle_time_s)
        level = self._settled(s)
        self.level = level
        if level is None:
            return None
        if self.baseline is None:
            self.baseline = level
            self.mass_baseline = self.mass_filtered
            return None
        delta = level - self.baseline
        if float(np.hypot(*delta)) < self.threshold_n_m:
            b = min(dt / self.p.baseline_time_constant_s, 1.0)
            self.baseline = self.baseline + b * delta
            # The mass just before a transient (the altitude ESO converges on its own).
            self.mass_baseline = self.mass_filtered
            return None
        dm = self.mass_filtered - self.mass_baseline
        self.baseline = level
        self.mass_baseline = self.mass_filtered
        return TorqueStep(s.t_s, (float(delta[0]), float(delta[1])), float(dm))

    def _settled(self, s: EsoSample) -> np.ndarray | None:
        """Mean of the filtered torque over the settle window if it is steady, else None.

        Steady: the window spans the settle time, the roll/pitch rates are small, and the means of
        its two halves differ by at most the tolerance (a slope test that noise does not fool).
        """
        w = self._window
        if w.span_s() < 0.95 * self.p.settle_time_s:
            return None
        if max(abs(s.rate_rad_s[0]), abs(s.rate_rad_s[1])) > self.p.max_body_rate_rad_s:
            return None
        if len(w.first) < 2:
            return None
        first, second = w.sum1 / len(w.first), w.sum2 / len(w.second)
        if float(np.hypot(*(second - first))) > self.p.settle_tolerance_n_m:
            return None
        return (w.sum1 + w.sum2) / (len(w.first) + len(w.second))


class _HalvedWindow:
    """Time window of 2-vectors split into two halves (by count) with running sums, so the
    settle test costs O(1) per sample. ``first`` holds the older floor(n/2) samples."""

    def __init__(self) -> None:
        self.first: deque[tuple[float, np.ndarray]] = deque()
        self.second: deque[tuple[float, np.ndarray]] = deque()
        self.sum1 = np.zeros(2)
        self.sum2 = np.zeros(2)

    def clear(self) -> None:
        self.first.clear()
        self.second.clear()
        self.sum1 = np.zeros(2)
        self.sum2 = np.zeros(2)

    def push(self, t_s: float, v: np.ndarray) -> None:
        v = np.array(v, dtype=float)
        self.second.append((t_s, v))
        self.sum2 = self.sum2 + v
        self._balance()

    def expire(self, t_oldest_s: float) -> None:
        while self.first and self.first[0][0] < t_oldest_s:
            self.sum1 = self.sum1 - self.first.popleft()[1]
            self._balance()
        while not self.first and self.second and self.second[0][0] < t_oldest_s:
            self.sum2 = self.sum2 - self.second.popleft()[1]
            self._balance()

    def span_s(self) -> float:
        oldest = self.first[0][0] if self.first else self.second[0][0] if self.second else None
        return 0.0 if oldest is None else self.second[-1][0] - oldest

    def _balance(self) -> None:
        while len(self.second) - len(self.first) > 1:
            item = self.second.popleft()
            self.sum2 = self.sum2 - item[1]
            self.sum1 = self.sum1 + item[1]
            self.first.append(item)
        while len(self.first) > len(self.second):
            item = self.first.pop()
            self.sum1 = self.sum1 - item[1]
            self.sum2 = self.sum2 + item[1]
            self.second.appendleft(item)
        if not self.first and not self.second:
            self.sum1 = np.zeros(2)
            self.sum2 = np.zeros(2)
