"""Electromagnet payload slot manager of paper Sec. IV, without ROS.

What it decides, for eight slots (numbered 1..8 counter-clockwise seen from above, slot 1 at the
nose, geometry and hold physics from :mod:`ductopus_ros.core.payload.attachment`):

* **Requests** (:meth:`SlotManager.request`, :meth:`SlotManager.release_all`): magnetise or
  release a slot, optionally with a declared load mass and an adjacent ``paired_slot`` sharing the
  load. Range errors (slot numbers, NaN or negative masses, releasing an empty slot, magnetising
  a slot that already holds a load) are always refused; capacity and balance limits are refused
  unless ``force``. Every reply says, in words, which slot, which limit and by how much.
* **Capacity** per load: ``hold_capacity_kg`` of the Sec. IV hold model at the *hold* duty (60 g
  for one magnet, 110 g for two adjacent magnets with the default parameters), divided by a
  configurable safety factor.
* **Balance** (Sec. IV-B, eq. 6): the loads' gravity torques r_k x (0, 0, m_k g), summed as
  vectors over all slots, must stay within ``max_vane_authority_fraction`` of the vane authority
  C_Mdelta * ddelta_max on each of the roll and pitch axes (the vanes balance the axes
  independently). With fraction 1 one unilateral load may weigh 0.12 / (g * 0.175) = 70 g.
* **Suggestion**: the free slot that leaves the smallest worst-axis load torque.
* **Hit and hold**: full pull-in duty for ``pull_in_time_s`` after magnetising, then the hold
  duty (kept at pull-in duty for a forced load heavier than the hold-duty capacity).
* **Attached-load estimation** (:class:`TorqueStepDetector` + :meth:`SlotManager.on_eso`): a load
  hung on slot k changes the ESO's roll/pitch disturbance torque by r_k x (0, 0, m g). A settled
  step of the low-pass-filtered torque gives the mass |delta tau| / (g |r_xy|) and, from its
  direction, the slot; an opposite step on a slot that still has its magnet on is an unexpected
  drop (``LOAD_DROPPED``).
* **Adoption** (:meth:`SlotManager.adopt`, :meth:`SlotManager.on_board`): at start-up the state
  is taken over from the board's reported duties, a previous instance's latched state and a
  crash-safe state file; nothing is ever switched off that nobody asked to release.

All times are seconds on the caller's clock; masses kg; torques N m in body FRD.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections import deque
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..util.frames import wrap_angle
from ..util.params import ParameterError, VehicleParams, spec
from .attachment import (
    SlotError,
    are_adjacent,
    check_slots,
    hold_capacity_kg,
    load_torque_frd,
    slot_azimuth_rad,
    unilateral_capacity_kg,
)

MAX_SLOTS = 8          # the interfaces carry eight slots (MagnetCommand.duty is float32[8])
ON_THRESHOLD = 0.01    # a reported or commanded duty above this is a magnet switched on


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SlotManagerParams:
    """Parameters of the slot manager node (``config/slot_manager.yaml``)."""

    # Magnet drive (hit and hold).
    pull_in_duty: float = spec(1.0, "1", "PWM duty right after magnetising (pull-in, 'hit')",
                               lo=0.0, hi=1.0, lo_open=True)
    pull_in_time_s: float = spec(0.3, "s", "how long the pull-in duty lasts before the hold duty",
                                 lo=0.0, hi=10.0)
    hold_duty: float = spec(1.0, "1",
                            "PWM duty while holding; the paper's 60 g / 110 g were measured at "
                            "full duty. Lower it to limit coil heating: capacity scales with it "
                            "(hold model) and requests are checked against the reduced capacity",
                            lo=0.0, hi=1.0, lo_open=True)
    # Limits.
    hold_safety_factor: float = spec(1.0, "1",
                                     "capacity = hold-model capacity at hold duty / this factor",
                                     lo=1.0, hi=10.0)
    max_vane_authority_fraction: float = spec(
        0.8, "1", "largest share of the vane torque C_Mdelta*ddelta_max (per roll/pitch axis) "
        "the loads may use; the rest is left for attitude control (1.0: the paper's ~70 g "
        "unilateral bound)", lo=0.0, hi=1.0, lo_open=True)
    nominal_load_kg: float = spec(0.025, "kg",
                                  "mass assumed when suggesting a slot for an undeclared load",
                                  lo=0.0, lo_open=True, hi=1.0)
    # Node timing.
    update_rate_hz: float = spec(50.0, "Hz", "hit-and-hold schedule and adoption timer", lo=1.0,
                                 hi=1000.0)
    state_rate_hz: float = spec(1.0, "Hz", "slots/state is re-published at this low rate (and on "
                                "every change)", lo=0.05, hi=50.0)
    # Adoption at start-up.
    adoption_timeout_s: float = spec(5.0, "s",
                                     "give up waiting for the board or a previous instance; then "
                                     "keep ON what anything reports ON, switch nothing off",
                                     lo=0.0, hi=120.0)
    adoption_min_wait_s: float = spec(1.0, "s",
                                      "wait at least this long for a previous instance's latched "
                                      "state before adopting (DDS discovery time)", lo=0.0,
                                      hi=60.0)
    state_file: str = spec("", "", "crash-safe state file, rewritten atomically on every change; "
                           "empty: $ROS_HOME/ductopus/<node name>_slots.json (ROS_HOME defaults "
                           "to ~/.ros); 'none': no file")
    state_file_max_age_s: float = spec(900.0, "s",
                                       "ignore a state file older than this at start-up", lo=0.0)
    board_confirm_timeout_s: float = spec(1.5, "s",
                                          "a board report that contradicts the command for this "
                                          "long marks the slot MAGNET_FAULT", lo=0.0, hi=60.0)
    # Estimation from the ESO disturbance torque.
    eso_filter_time_constant_s: float = spec(
        0.15, "s", "first-order low-pass on the ESO roll/pitch disturbance torque (the 200 Hz "
        "signal is noisy); 99 % of a step after 4.6 time constants", lo=0.0, lo_open=True, hi=5.0)
    settle_time_s: float = spec(0.4, "s", "the filtered torque must stay within the settle "
                                "tolerance this long before a step is evaluated", lo=0.0, hi=10.0)
    settle_tolerance_n_m: float = spec(0.003, "N m", "largest change between the means of the "
                                       "two halves of the settle window that counts as steady",
                                       lo=0.0, lo_open=True)
    detect_mass_kg: float = spec(0.010, "kg", "smallest load step detected (torque step "
                                 "m g (l_p + l_3)); smaller changes are tracked as drift",
                                 lo=0.0, lo_open=True)
    max_body_rate_rad_s: float = spec(0.6, "rad/s", "no step is evaluated while the ESO's roll or "
                                      "pitch rate estimate exceeds this (manoeuvres)", lo=0.0,
                                      lo_open=True)
    azimuth_tolerance_deg: float = spec(30.0, "deg", "largest angle between a torque step and a "
                                        "slot's torque direction to attribute it to that slot",
                                        lo=1.0, hi=90.0)
    drop_mass_tolerance: float = spec(0.5, "1", "relative mass tolerance for matching a negative "
                                      "torque step to a held load (drop detection)", lo=0.0,
                                      lo_open=True, hi=5.0)
    mass_mismatch_fraction: float = spec(0.3, "1", "warn when estimated and declared mass differ "
                                         "by more than this fraction", lo=0.0, lo_open=True)
    baseline_time_constant_s: float = spec(5.0, "s", "slow tracking of sub-threshold drift of the "
                                           "disturbance torque", lo=0.0, lo_open=True)
    refine_time_s: float = spec(3.0, "s", "after an attach, the mass estimate follows the settled "
                                "torque this long (the ESO keeps converging)", lo=0.0, hi=60.0)
    max_sample_gap_s: float = spec(0.5, "s", "an ESO gap longer than this restarts the filter",
                                   lo=0.0, lo_open=True)
    release_confirm_window_s: float = spec(5.0, "s", "a torque step within this time after a "
                                           "release is attributed to the released load", lo=0.0)

    def __post_init__(self) -> None:
        if self.hold_duty > self.pull_in_duty:
            raise ParameterError(
                f"hold_duty = {self.hold_duty}: expected <= pull_in_duty = {self.pull_in_duty} "
                "(hit and hold: the hold duty is the lower one)")


# ---------------------------------------------------------------------------------------------
# State records
# ---------------------------------------------------------------------------------------------

class MagnetPhase(IntEnum):
    """Equals ductopus_interfaces/SlotState MAGNET_* (a test checks it)."""

    OFF = 0
    PULL_IN = 1
    HOLD = 2
    FAULT = 3


class LoadStatus(IntEnum):
    """Equals ductopus_interfaces/SlotState LOAD_* (a test checks it)."""

    NONE = 0
    EXPECTED = 1
    ATTACHED = 2
    DROPPED = 3


class Level(IntEnum):
    """Equals diagnostic_msgs/DiagnosticStatus OK/WARN/ERROR."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass
class Slot:
    """One slot as the manager knows it. A paired load shows its whole mass on both slots."""

    number: int
    on: bool = False                     # magnet commanded on
    on_since_s: float = -math.inf        # when it was switched on (pull-in start)
    declared_mass_kg: float = math.nan
    estimated_mass_kg: float = math.nan
    load: LoadStatus = LoadStatus.NONE
    paired_slot: int = 0
    fault: bool = False                  # board contradicts the command
    mismatch_since_s: float = math.nan   # when the board report started to contradict
    known: bool = False                  # state known (adopted or commanded) since start-up
    touched: bool = False                # a request changed this slot since start-up

    def known_mass_kg(self) -> float:
        """Mass used for totals and checks: declared, else estimated; 0 when unknown/dropped."""
        if self.load == LoadStatus.DROPPED or not self.on:
            return 0.0
        if self.declared_mass_kg > 0.0:
            return self.declared_mass_kg
        if self.load == LoadStatus.ATTACHED and math.isfinite(self.estimated_mass_kg):
            return self.estimated_mass_kg
        return 0.0


@dataclass(frozen=True)
class SlotView:
    """What slots/state publishes for one slot."""

    slot: int
    magnet: MagnetPhase
    load: LoadStatus
    duty: float
    declared_mass_kg: float
    estimated_mass_kg: float
    paired_slot: int
    capacity_kg: float
    azimuth_rad: float


@dataclass(frozen=True)
class StateView:
    """What slots/state publishes (ductopus_interfaces/SlotArray)."""

    slots: tuple[SlotView, ...]
    total_load_kg: float
    load_torque_n_m: tuple[float, float, float]
    vane_authority_used: float
    suggested_slot: int
    estimated_disturbance_mass_kg: float
    last_event: str


@dataclass(frozen=True)
class Reply:
    """Answer to a request (ductopus_interfaces/SetSlot response or std_srvs/Trigger)."""

    success: bool
    message: str
    suggested_slot: int = 0
    predicted_vane_authority_used: float = 0.0


@dataclass(frozen=True)
class Event:
    level: Level
    text: str


@dataclass(frozen=True)
class SlotRecord:
    """One slot of a state snapshot (previous instance, state file)."""

    slot: int
    on: bool
    load: int = LoadStatus.NONE
    declared_mass_kg: float = math.nan
    estimated_mass_kg: float = math.nan
    paired_slot: int = 0


@dataclass(frozen=True)
class EsoSample:
    """The part of ductopus_interfaces/EsoState the estimator uses."""

    t_s: float
    armed: bool                                  # mode == MODE_ARMED (estimates meaningful)
    disturbance_torque_n_m: tuple[float, float, float]
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)   # z2
    estimated_mass_kg: float = math.nan          # altitude ESO total mass (NaN: inactive)


def _grams(m_kg: float) -> str:
    return f"{m_kg * 1000.0:.1f} g"


# ---------------------------------------------------------------------------------------------
# Estimation: steps of the ESO disturbance torque
# ---------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------
# The manager
# ---------------------------------------------------------------------------------------------

class SlotManager:
    """All slot decisions; the node only wires ROS to it (see the module docstring)."""

    def __init__(self, vehicle: VehicleParams, params: SlotManagerParams) -> None:
        if vehicle.slots.count > MAX_SLOTS:
            raise ParameterError(f"slots.count = {vehicle.slots.count}: expected <= {MAX_SLOTS}")
        self.vehicle = vehicle
        self.p = params
        self.geometry = vehicle.slots
        self.g = vehicle.body.gravity_m_s2
        self.lever_m = vehicle.slots.contact_radius_m + vehicle.slots.load_lever_m
        self.slots = [Slot(k) for k in range(1, vehicle.slots.count + 1)]
        self.adopted = False
        self.requested = False            # an operator request has been handled
        self.last_event = "starting: adopting the previous slot state"
        self.events: list[Event] = []     # drained by the node (log + diagnostics)
        self.warnings: dict[int, str] = {}  # slot -> active warning (drops, faults)
        self.detector = TorqueStepDetector(params, params.detect_mass_kg * self.g * self.lever_m)
        self.board_link_up: bool | None = None
        self.board_seen = False
        self.altitude_payload_kg = math.nan
        self._recent_releases: list[tuple[float, tuple[int, ...], float]] = []  # (t, slots, mass)
        # The last attach: (group, torque level before it, ESO time of detection), for refining.
        self._refine: tuple[tuple[int, ...], np.ndarray, float] | None = None
        self.revision = 0                 # bumps on every published change

    # ---- geometry and limits ----------------------------------------------------------------

    def slot(self, k: int) -> Slot:
        return self.slots[k - 1]

    @property
    def count(self) -> int:
        return len(self.slots)

    def capacity_kg(self, n_magnets: int, duty: float | None = None) -> float:
        """Hold capacity of one load on n (1, 2) magnets at the hold duty (Sec. IV, eq. 5)."""
        d = self.p.hold_duty if duty is None else duty
        return hold_capacity_kg(n_magnets, self.vehicle.magnet, self.geometry, duty=d,
                                gravity_m_s2=self.g) / self.p.hold_safety_factor

    @property
    def vane_torque_max_n_m(self) -> float:
        return self.vehicle.vane.max_torque_n_m

    @property
    def torque_limit_n_m(self) -> float:
        return self.vane_torque_max_n_m * self.p.max_vane_authority_fraction

    def unilateral_limit_kg(self) -> float:
        """Heaviest single-side load the balance check accepts (paper: ~70 g at fraction 1)."""
        return unilateral_capacity_kg(self.vehicle.vane, self.geometry, self.g) * \
            self.p.max_vane_authority_fraction

    def loads(self) -> list[tuple[tuple[int, ...], float]]:
        """Known loads as (slots, mass): a paired load once, with both slots."""
        out = []
        for s in self.slots:
            m = s.known_mass_kg()
            if m <= 0.0:
                continue
            if s.paired_slot and s.paired_slot < s.number and self.slot(s.paired_slot).on:
                continue  # counted with its lower-numbered partner
            group = (s.number,) if not s.paired_slot else tuple(sorted((s.number, s.paired_slot)))
            out.append((group, m))
        return out

    def load_torque(self, extra: Iterable[tuple[tuple[int, ...], float]] = (),
                    without: Iterable[int] = ()) -> np.ndarray:
        """Vector sum of r x (0, 0, m g) over the loads (plus ``extra``, minus slots ``without``)."""
        skip = set(without)
        tau = np.zeros(3)
        for group, m in self.loads():
            if not skip.intersection(group):
                tau += load_torque_frd(m, group, self.geometry, self.g)
        for group, m in extra:
            tau += load_torque_frd(m, group, self.geometry, self.g)
        return tau

    def authority_used(self, tau: np.ndarray) -> float:
        """Worst-axis share of the vane torque the load torque needs (roll and pitch)."""
        return float(max(abs(tau[0]), abs(tau[1])) / self.vane_torque_max_n_m)

    def free_slots(self) -> list[int]:
        return [s.number for s in self.slots if not s.on and s.known]

    def suggest_slot(self, mass_kg: float | None = None, exclude: Iterable[int] = ()) -> int:
        """Free slot after which the worst-axis load torque is smallest (0: none free).

        An undeclared load (``mass_kg`` None or 0) is assumed to weigh ``nominal_load_kg``.
        Ties go to the lowest slot number.
        """
        m = mass_kg if mass_kg and mass_kg > 0.0 else self.p.nominal_load_kg
        skip = set(exclude)
        best, best_used = 0, math.inf
        for k in self.free_slots():
            if k in skip:
                continue
            used = self.authority_used(self.load_torque(extra=[((k,), m)]))
            if used < best_used - 1e-12:
                best, best_used = k, used
        return best

    def suggest_pair(self, mass_kg: float, exclude: Iterable[int] = ()) -> tuple[int, int] | None:
        """Free adjacent pair (lower, upper) after which the worst-axis load torque is smallest."""
        skip = set(exclude)
        free = [k for k in self.free_slots() if k not in skip]
        best, best_used = None, math.inf
        for a in free:
            b = a % self.count + 1
            if b not in free or b == a:
                continue
            group = tuple(sorted((a, b)))
            used = self.authority_used(self.load_torque(extra=[(group, mass_kg)]))
            if used < best_used - 1e-12:
                best, best_used = (a, b), used
        return best

    # ---- magnet drive -----------------------------------------------------------------------

    def phase(self, s: Slot, now_s: float) -> MagnetPhase:
        if not s.on:
            return MagnetPhase.OFF
        if s.fault:
            return MagnetPhase.FAULT
        return MagnetPhase.PULL_IN if now_s - s.on_since_s < self.p.pull_in_time_s else MagnetPhase.HOLD

    def duty(self, s: Slot, now_s: float) -> float:
        """Hit and hold: pull-in duty first, then hold duty (pull-in duty for a forced overload)."""
        if not s.on:
            return 0.0
        if now_s - s.on_since_s < self.p.pull_in_time_s:
            return self.p.pull_in_duty
        n = 2 if s.paired_slot else 1
        if s.known_mass_kg() > self.capacity_kg(n):
            return self.p.pull_in_duty
        return self.p.hold_duty

    def duties(self, now_s: float) -> tuple[float, ...]:
        """Eight duties (index 0 = slot 1); slots beyond ``slots.count`` are 0."""
        d = [self.duty(s, now_s) for s in self.slots]
        return tuple(d + [0.0] * (MAX_SLOTS - len(d)))

    def magnet_output_allowed(self) -> bool:
        """May the node publish slots/magnets? Only once every slot's state is known.

        Before adoption nothing is published. After the adoption timeout with nothing heard, a
        slot whose state nobody reported stays unknown, and the node publishes only after the
        first operator request (which decides it), so a late board never receives a release it
        did not get asked for.
        """
        if not self.adopted:
            return False
        return self.requested or all(s.known for s in self.slots)

    # ---- requests ---------------------------------------------------------------------------

    def _refuse(self, text: str, suggested: int = 0, used: float | None = None) -> Reply:
        if used is None:
            used = self.authority_used(self.load_torque())
        self._event(Level.OK, f"refused: {text}", publish=False)
        return Reply(False, text, suggested, used)

    def request(self, slot: int, action: int, declared_mass_kg: float = 0.0, paired_slot: int = 0,
                force: bool = False, now_s: float = 0.0) -> Reply:
        """Handle one SetSlot request. Never raises on bad input: refusals say why."""
        if not self.adopted:
            return self._refuse(f"still adopting the slot state of the previous run (up to "
                                f"{self.p.adoption_timeout_s:.1f} s after start-up); try again "
                                "shortly")
        try:
            slot_i = int(slot)
            paired_i = int(paired_slot)
            action_i = int(action)
        except (TypeError, ValueError):
            return self._refuse(f"slot {slot!r}, paired_slot {paired_slot!r}, action {action!r}: "
                                "expected integers")
        if action_i == 0:
            return self._release(slot_i, force, now_s)
        if action_i != 1:
            return self._refuse(f"action {action_i} is unknown: use 0 (RELEASE) or 1 (MAGNETISE)")
        return self._magnetise(slot_i, declared_mass_kg, paired_i, force, now_s)

    def _check_range(self, slot: int, paired: int) -> tuple[int, ...] | str:
        group = (slot,) if paired == 0 else (slot, paired)
        try:
            return check_slots(group, self.geometry)
        except SlotError as exc:
            return str(exc)

    def _magnetise(self, slot: int, mass: Any, paired: int, force: bool, now_s: float) -> Reply:
        group = self._check_range(slot, paired)
        if isinstance(group, str):
            return self._refuse(group)
        try:
            mass = float(mass)
        except (TypeError, ValueError):
            return self._refuse(f"declared_mass {mass!r} is not a number: give the load's mass in "
                                "kg, or 0 if unknown")
        if not math.isfinite(mass) or mass < 0.0:
            return self._refuse(f"declared_mass {mass!r} kg is not a mass: give the load's mass "
                                "in kg (>= 0; 0 if unknown)")
        where = f"slot {slot}" if not paired else f"slots {group[0]} and {group[1]}"
        for k in group:
            s = self.slot(k)
            if not s.on:
                continue
            if s.load in (LoadStatus.ATTACHED, LoadStatus.EXPECTED):
                what = (f"holds a {_grams(s.known_mass_kg())} load" if s.load == LoadStatus.ATTACHED
                        and s.known_mass_kg() > 0 else
                        "holds a load" if s.load == LoadStatus.ATTACHED else
                        f"expects a {_grams(s.declared_mass_kg)} load")
                alt = self.suggest_slot(mass)
                return self._refuse(
                    f"slot {k} is already magnetised and {what}; release it first"
                    + (f", or use free slot {alt}" if alt else ""), alt)
            want_pair = (paired if k == slot else slot) if paired else 0
            if s.paired_slot != want_pair:
                return self._refuse(f"slot {k} is already magnetised with a different pairing "
                                    f"(paired_slot {s.paired_slot}); release it first")
        n = len(group)
        extra = [(group, mass)] if mass > 0.0 else []
        tau = self.load_torque(extra=extra, without=group)
        used = self.authority_used(tau)
        best = self.suggest_slot(mass if mass > 0.0 else None, exclude=group)
        problems = []
        if mass > 0.0:
            cap = self.capacity_kg(n)
            if mass > cap:
                over = mass - cap
                how = ("one magnet" if n == 1 else "two adjacent magnets") + \
                    f" at {self.p.hold_duty * 100:.0f} % hold duty"
                hint = ""
                if n == 1:
                    cap2 = self.capacity_kg(2)
                    nbrs = [k for k in (slot % self.count + 1, (slot - 2) % self.count + 1)
                            if not self.slot(k).on]
                    if mass <= cap2 and nbrs:
                        hint = (f"; pair it with adjacent slot {' or '.join(map(str, sorted(nbrs)))}"
                                f" (paired_slot, up to {_grams(cap2)})")
                problems.append(f"{where} holds at most {_grams(cap)} ({how}); the declared "
                                f"{_grams(mass)} is {_grams(over)} over{hint}")
            if used > self.p.max_vane_authority_fraction + 1e-12:
                axis = "roll" if abs(tau[0]) >= abs(tau[1]) else "pitch"
                need = max(abs(tau[0]), abs(tau[1]))
                over = need - self.torque_limit_n_m
                hint = ""
                pair = self.suggest_pair(mass, exclude=group) if n == 2 else None
                if pair:
                    best = pair[0]
                    after = self.authority_used(self.load_torque(
                        extra=[(tuple(sorted(pair)), mass)]))
                    hint = (f"; slots {pair[0]} and {pair[1]} balance best ({after * 100:.0f} % "
                            "after)")
                elif best and best not in group and n == 1:
                    after = self.authority_used(self.load_torque(extra=[((best,), mass)]))
                    hint = f"; slot {best} balances best ({after * 100:.0f} % after)"
                problems.append(
                    f"the loads would need {need:.3f} N m of {axis} torque, {used * 100:.0f} % of "
                    f"the {self.vane_torque_max_n_m:.3f} N m vane authority (limit "
                    f"{self.p.max_vane_authority_fraction * 100:.0f} %, {self.torque_limit_n_m:.3f} "
                    f"N m): {over:.3f} N m over{hint}")
        if problems and not force:
            return self._refuse("; ".join(problems) + "; refused (force to override)", best, used)
        # Accept.
        for k in group:
            s = self.slot(k)
            if not s.on:
                s.on = True
                s.on_since_s = now_s
                s.fault = False
                s.mismatch_since_s = math.nan
                s.estimated_mass_kg = math.nan
            s.known = True
            s.touched = True
            s.paired_slot = 0 if not paired else (group[1] if k == group[0] else group[0])
            s.declared_mass_kg = mass if mass > 0.0 else math.nan
            s.load = LoadStatus.EXPECTED if mass > 0.0 else LoadStatus.NONE
            self.warnings.pop(k, None)
        self._decide_unknown()
        text = f"{where} magnetised" + (f" for a declared {_grams(mass)} load" if mass > 0 else
                                         " (no mass declared: the ESO estimate will tell)")
        if problems:
            text += " — FORCED past: " + "; ".join(problems)
        used_after = self.authority_used(self.load_torque())
        text += f"; vane authority used {used_after * 100:.0f} %"
        self._event(Level.WARN if problems else Level.OK, text)
        return Reply(True, text, self.suggest_slot(), used_after)

    def _release(self, slot: int, force: bool, now_s: float) -> Reply:
        group = self._check_range(slot, 0)
        if isinstance(group, str):
            return self._refuse(group)
        s = self.slot(slot)
        if not s.on:
            return self._refuse(f"slot {slot} is not magnetised: nothing to release",
                                self.suggest_slot())
        group = (slot,) if not s.paired_slot else tuple(sorted((slot, s.paired_slot)))
        tau = self.load_torque(without=group)
        used = self.authority_used(tau)
        mass = s.known_mass_kg()
        where = (f"slot {slot}" if len(group) == 1
                 else f"slots {group[0]} and {group[1]} (one shared load)")
        forced = ""
        if used > self.p.max_vane_authority_fraction + 1e-12:
            axis = "roll" if abs(tau[0]) >= abs(tau[1]) else "pitch"
            text = (f"releasing {where} would leave the other loads unbalanced: "
                    f"{max(abs(tau[0]), abs(tau[1])):.3f} N m of {axis} torque, {used * 100:.0f} % "
                    f"of the vane authority (limit {self.p.max_vane_authority_fraction * 100:.0f} "
                    "%); release the opposite load first, use release_all, or force")
            if not force:
                return self._refuse(text, 0, used)
            forced = " — FORCED past: " + text
        for k in group:
            self._switch_off(self.slot(k))
        self._recent_releases.append((now_s, group, mass))
        self._decide_unknown()
        text = f"{where} released" + (f" ({_grams(mass)} load)" if mass > 0 else "") + forced + \
            f"; vane authority used {used * 100:.0f} %"
        self._event(Level.WARN if forced else Level.OK, text)
        return Reply(True, text, self.suggest_slot(), used)

    def _decide_unknown(self) -> None:
        """The first operator request decides slots nobody reported: they are OFF from now on."""
        self.requested = True
        for s in self.slots:
            s.known = True

    def _switch_off(self, s: Slot) -> None:
        s.on = False
        s.on_since_s = -math.inf
        s.declared_mass_kg = math.nan
        s.estimated_mass_kg = math.nan
        s.load = LoadStatus.NONE
        s.paired_slot = 0
        s.fault = False
        s.mismatch_since_s = math.nan
        s.known = True
        s.touched = True
        self.warnings.pop(s.number, None)

    def release_all(self, now_s: float) -> Reply:
        """Release every magnetised slot (asked for by the operator)."""
        if not self.adopted:
            return self._refuse("still adopting the slot state of the previous run; try again "
                                "shortly")
        held = [s for s in self.slots if s.on]
        self._decide_unknown()
        if not held:
            self._event(Level.OK, "release_all: no slot was magnetised, nothing released")
            return Reply(True, "no slot was magnetised: nothing to release", self.suggest_slot(), 0.0)
        total = sum(m for _, m in self.loads())
        names = [s.number for s in held]
        for s in held:
            self._recent_releases.append((now_s, (s.number,), s.known_mass_kg()))
        for s in self.slots:
            self._switch_off(s)
        text = (f"released slots {', '.join(map(str, names))}"
                + (f" ({_grams(total)} of known loads)" if total > 0 else ""))
        self._event(Level.OK, text)
        return Reply(True, text, self.suggest_slot(), 0.0)

    # ---- periodic ---------------------------------------------------------------------------

    def tick(self, now_s: float) -> bool:
        """Advance timers (adoption timeout is the node's; here: board confirmation)."""
        changed = False
        for s in self.slots:
            if s.on and not s.fault and math.isfinite(s.mismatch_since_s) and \
                    now_s - s.mismatch_since_s >= self.p.board_confirm_timeout_s and self.board_link_up:
                s.fault = True
                self.warnings[s.number] = (f"slot {s.number}: the board does not confirm the magnet "
                                           "command")
                self._event(Level.ERROR, f"slot {s.number}: the board reports the magnet OFF "
                            f"for {now_s - s.mismatch_since_s:.1f} s although it is commanded ON")
                changed = True
            if not s.on and math.isfinite(s.mismatch_since_s) and s.number not in self.warnings \
                    and now_s - s.mismatch_since_s >= self.p.board_confirm_timeout_s \
                    and self.board_link_up:
                self.warnings[s.number] = (f"slot {s.number}: released, but the board still reports "
                                           "the magnet ON")
                self._event(Level.WARN, self.warnings[s.number])
                changed = True
        cutoff = now_s - self.p.release_confirm_window_s
        self._recent_releases = [r for r in self._recent_releases if r[0] >= cutoff]
        return changed

    # ---- board ------------------------------------------------------------------------------

    def on_board(self, duties_reported: Sequence[float], link_up: bool, now_s: float,
                 fault_mask: int = 0) -> bool:
        """Compare the board's reported duties with the commands; adopt what it reports ON.

        A slot the board reports ON that this instance never commanded is adopted ON (never
        released without a request). A slot commanded ON that the board keeps reporting OFF
        becomes MAGNET_FAULT after ``board_confirm_timeout_s`` (the command keeps going).
        A set bit k of ``fault_mask`` (the bridge gave up on slot k+1's command after its
        retries) marks the slot at once. Link loss changes nothing but the diagnostics.
        """
        changed = False
        if self.board_link_up is not None and link_up != self.board_link_up:
            self._event(Level.OK if link_up else Level.WARN,
                        "board link up" if link_up else
                        "board link lost: magnet commands unchanged, state unconfirmed")
            changed = True
        self.board_link_up = bool(link_up)
        if not link_up:
            return changed
        self.board_seen = True
        if not self.adopted:
            return changed
        for s in self.slots:
            if not fault_mask >> (s.number - 1) & 1:
                continue
            if s.on and not s.fault:
                s.fault = True
                self.warnings[s.number] = (f"slot {s.number}: the board did not confirm the magnet "
                                           "command after the bridge's retries")
                self._event(Level.ERROR, self.warnings[s.number])
                changed = True
            elif not s.on and s.number not in self.warnings:
                self.warnings[s.number] = (f"slot {s.number}: the board did not confirm the "
                                           "release after the bridge's retries")
                self._event(Level.WARN, self.warnings[s.number])
                changed = True
        # BoardStatus carries 8 duties; a vehicle may have fewer slots
        for s, r in zip(self.slots, duties_reported, strict=False):
            r = float(r)
            if not math.isfinite(r) or fault_mask >> (s.number - 1) & 1:
                continue
            reported_on = r > ON_THRESHOLD
            if reported_on == s.on:
                if not s.on and s.number in self.warnings:
                    self.warnings.pop(s.number)
                    changed = True
                if s.fault:
                    s.fault = False
                    self.warnings.pop(s.number, None)
                    self._event(Level.OK, f"slot {s.number}: the board confirms the magnet again")
                    changed = True
                s.mismatch_since_s = math.nan
                if not s.known:
                    s.known = True
                    changed = True
                continue
            if reported_on and not s.on and not s.touched:
                s.on = True
                s.on_since_s = now_s
                s.known = True
                s.load = LoadStatus.NONE
                self._event(Level.WARN, f"slot {s.number}: the board reports the magnet ON "
                            "although this manager never switched it; adopted ON (a release "
                            "must be asked for)")
                changed = True
                continue
            if not math.isfinite(s.mismatch_since_s):
                s.mismatch_since_s = now_s
        return changed

    # ---- adoption ---------------------------------------------------------------------------

    def adopt(self, now_s: float, board: Sequence[float] | None = None,
              previous: Sequence[SlotRecord] | None = None,
              saved: Sequence[SlotRecord] | None = None, reason: str = "") -> str:
        """Take over the slot state at start-up; returns a description of what was adopted.

        Per slot, the magnet is ON if the board reports it ON (a finite reported duty is the
        truth about the hardware); without a board report, if the previous instance's latched
        state (``previous``) or else the state file (``saved``) says ON. Load details (declared
        and estimated mass, pairing, load state) come from ``previous`` or else ``saved`` when
        those agree that the magnet is ON. Adopted magnets restart the hit-and-hold schedule at
        pull-in duty, which never lowers the hold force. A slot no source mentions stays unknown
        (see :meth:`magnet_output_allowed`).
        """
        prev = {r.slot: r for r in previous or ()}
        file = {r.slot: r for r in saved or ()}
        notes = []
        for s in self.slots:
            k = s.number
            b = float(board[k - 1]) if board is not None and k - 1 < len(board) else math.nan
            detail = prev.get(k) or file.get(k)
            if math.isfinite(b):
                on = b > ON_THRESHOLD
                if detail is not None and detail.on != on:
                    notes.append(f"slot {k}: the {'previous instance' if k in prev else 'state file'}"
                                 f" said {'ON' if detail.on else 'OFF'}, the board reports "
                                 f"{'ON' if on else 'OFF'} (board wins)")
                    detail = None
                known = True
            elif detail is not None:
                on = detail.on
                known = True
            else:
                on, known = False, False
            s.known = known
            s.on = on
            s.on_since_s = now_s if on else -math.inf
            s.fault = False
            s.mismatch_since_s = math.nan
            if on and detail is not None and detail.on:
                s.declared_mass_kg = (detail.declared_mass_kg if detail.declared_mass_kg > 0
                                      else math.nan)
                s.estimated_mass_kg = detail.estimated_mass_kg
                try:
                    s.load = LoadStatus(int(detail.load))
                except ValueError:
                    s.load = LoadStatus.NONE
                s.paired_slot = int(detail.paired_slot or 0)
            else:
                s.declared_mass_kg = math.nan
                s.estimated_mass_kg = math.nan
                s.load = LoadStatus.NONE
                s.paired_slot = 0
        # A pairing needs both partners on, adjacent, pointing at each other.
        for s in self.slots:
            p = s.paired_slot
            if p and not (1 <= p <= self.count and are_adjacent(s.number, p, self.count)
                          and self.slot(p).on and self.slot(p).paired_slot == s.number and s.on):
                s.paired_slot = 0
        self.adopted = True
        on = [s.number for s in self.slots if s.on]
        unknown = [s.number for s in self.slots if not s.known]
        srcs = [n for n, v in (("board", board is not None), ("previous instance", bool(prev)),
                               ("state file", bool(file))) if v]
        text = (f"adopted slot state from {', '.join(srcs) if srcs else 'nothing (no source answered)'}"
                f"{' (' + reason + ')' if reason else ''}: magnets ON: "
                f"{', '.join(map(str, on)) if on else 'none'}")
        if unknown:
            text += (f"; unknown: {', '.join(map(str, unknown))} (nothing published on the magnets "
                     "until a request or the board reports)")
        if notes:
            text += "; " + "; ".join(notes)
        self._event(Level.WARN if notes or unknown else Level.OK, text)
        return text

    # ---- estimation -------------------------------------------------------------------------

    def _unit_torque(self, group: tuple[int, ...]) -> np.ndarray:
        return load_torque_frd(1.0, group, self.geometry, self.g)[:2]

    def _groups(self, want: Iterable[LoadStatus]) -> list[tuple[int, ...]]:
        want = set(want)
        out = []
        for s in self.slots:
            if not s.on or s.load not in want:
                continue
            if s.paired_slot:
                if s.paired_slot < s.number:
                    continue
                out.append((s.number, s.paired_slot))
            else:
                out.append((s.number,))
        return out

    def on_eso(self, sample: EsoSample, now_s: float) -> bool:
        """Feed one ESO sample; returns True when the slot state changed."""
        if math.isfinite(sample.estimated_mass_kg) and sample.armed:
            self.altitude_payload_kg = sample.estimated_mass_kg - self.vehicle.body.mass_kg
        elif not sample.armed:
            self.altitude_payload_kg = math.nan
        before = self.detector.baseline
        step = self.detector.update(sample)
        if step is None:
            return self._refine_estimate(sample.t_s)
        changed = self.classify(step, now_s)
        if self._refine is not None and self._refine[1] is None and before is not None:
            self._refine = (self._refine[0], before.copy(), sample.t_s)
        return changed

    def _refine_estimate(self, t_s: float) -> bool:
        """For ``refine_time_s`` after an attach, re-estimate the mass from each newer settled
        level (the ESO keeps converging after the first settled window)."""
        if self._refine is None or self.detector.level is None:
            return False
        group, before, t0 = self._refine
        if before is None or t_s - t0 > self.p.refine_time_s or not self.detector.active:
            self._refine = None
            return False
        s = self.slot(group[0])
        if not (s.on and s.load == LoadStatus.ATTACHED):
            self._refine = None
            return False
        u = self._unit_torque(group)
        m = float(np.hypot(*(self.detector.level - before))) / float(np.hypot(*u))
        if abs(m - s.estimated_mass_kg) < 0.05 * self.p.detect_mass_kg:
            return False
        for k in group:
            self.slot(k).estimated_mass_kg = m
        self.revision += 1  # republish without a new event
        return True

    def classify(self, step: TorqueStep, now_s: float) -> bool:
        """Attribute a torque step to an attach, an expected release or an unexpected drop."""
        self._refine = None
        d = np.array(step.delta_n_m)
        mag = float(np.hypot(*d))
        m_eq = mag / (self.g * self.lever_m)
        az = math.atan2(-d[0], -d[1]) % (2.0 * math.pi)  # azimuth of an added load (CCW)
        tol = math.radians(self.p.azimuth_tolerance_deg)
        nearest = min(range(1, self.count + 1),
                      key=lambda k: abs(wrap_angle(slot_azimuth_rad(k, self.geometry) - az)))
        # Attach candidates: magnetised groups without a seen load.
        best_attach = None
        for group in self._groups((LoadStatus.NONE, LoadStatus.EXPECTED, LoadStatus.DROPPED)):
            u = self._unit_torque(group)
            err = abs(wrap_angle(math.atan2(-u[0], -u[1]) - az))
            if err <= tol and (best_attach is None or err < best_attach[0]):
                best_attach = (err, group, mag / float(np.hypot(*u)))
        # Drop / release candidates: the step cancels a known load.
        best_drop = None
        cands = [(g, self.slot(g[0]).known_mass_kg(), False)
                 for g in self._groups((LoadStatus.ATTACHED, LoadStatus.EXPECTED))]
        cands += [(g, m, True) for _, g, m in self._recent_releases if m > 0]
        for group, m, released in cands:
            if m <= 0:
                continue
            expect = -load_torque_frd(m, group, self.geometry, self.g)[:2]
            err = abs(wrap_angle(math.atan2(expect[1], expect[0]) - math.atan2(d[1], d[0])))
            ratio = mag / float(np.hypot(*expect))
            if err <= tol and abs(ratio - 1.0) <= self.p.drop_mass_tolerance:
                score = err + abs(ratio - 1.0)
                if best_drop is None or score < best_drop[0]:
                    best_drop = (score, group, m, released)
        dm = step.mass_change_kg
        if best_attach and best_drop:
            # Same direction: an attach on one side looks like a drop from the opposite side.
            # The altitude ESO's mass change decides if it has one; else the attach wins when
            # its slot is waiting for a load, the drop when the load was just released.
            if math.isfinite(dm) and dm < -0.5 * m_eq:
                best_attach = None
            elif best_drop[3]:
                best_attach = None
            else:
                best_drop = None
        if best_attach:
            _, group, m = best_attach
            for k in group:
                s = self.slot(k)
                s.estimated_mass_kg = m
                s.load = LoadStatus.ATTACHED
                self.warnings.pop(k, None)
            self._refine = (group, None, step.t_s)  # the level before is filled in by on_eso
            where = f"slot {group[0]}" if len(group) == 1 else f"slots {group[0]} and {group[1]}"
            text = (f"load attached on {where}: ESO sees {_grams(m)} at azimuth "
                    f"{round(math.degrees(az)) % 360} deg")
            s = self.slot(group[0])
            level = Level.OK
            if s.declared_mass_kg > 0:
                text += f" (declared {_grams(s.declared_mass_kg)})"
                if abs(m - s.declared_mass_kg) > self.p.mass_mismatch_fraction * s.declared_mass_kg:
                    level = Level.WARN
                    text += ": estimate and declaration disagree"
            if math.isfinite(dm):
                text += f"; altitude ESO mass change {_grams(dm)}"
            cap = self.capacity_kg(len(group))
            if m > cap:
                level = Level.WARN
                text += f"; ABOVE the {_grams(cap)} hold capacity by {_grams(m - cap)}"
            if not s.declared_mass_kg > 0:
                used = self.authority_used(self.load_torque())
                if used > self.p.max_vane_authority_fraction:
                    level = Level.WARN
                    text += (f"; the loads now use {used * 100:.0f} % of the vane authority (limit "
                             f"{self.p.max_vane_authority_fraction * 100:.0f} %)")
            self._event(level, text)
            return True
        if best_drop:
            _, group, m, released = best_drop
            where = f"slot {group[0]}" if len(group) == 1 else f"slots {group[0]} and {group[1]}"
            if released:
                self._recent_releases = [r for r in self._recent_releases if r[1] != group]
                self._event(Level.OK, f"ESO confirms the released {_grams(m)} load left {where}")
                return True
            for k in group:
                s = self.slot(k)
                s.load = LoadStatus.DROPPED
                self.warnings[k] = f"slot {k}: load dropped while the magnet is on"
            self._event(Level.WARN, f"UNEXPECTED DROP on {where}: the {_grams(m)} load's torque "
                        f"vanished ({mag:.3f} N m) while the magnet is on; magnet kept on")
            return True
        self._event(Level.WARN if m_eq > 2 * self.p.detect_mass_kg else Level.OK,
                    f"unexplained disturbance step of {mag:.3f} N m (like {_grams(m_eq)} at "
                    f"azimuth {round(math.degrees(az)) % 360} deg, nearest slot {nearest}, not "
                    "magnetised or not matching a held load)")
        return True

    # ---- outputs ----------------------------------------------------------------------------

    def estimated_disturbance_mass_kg(self) -> float:
        """Payload mass seen by the ESOs: the altitude ESO's total minus the vehicle when it is
        active; else the sum of the per-slot torque-step estimates (NaN when there is none)."""
        if math.isfinite(self.altitude_payload_kg):
            return self.altitude_payload_kg
        seen = {}
        for s in self.slots:
            if s.on and s.load == LoadStatus.ATTACHED and math.isfinite(s.estimated_mass_kg):
                key = tuple(sorted((s.number, s.paired_slot))) if s.paired_slot else (s.number,)
                seen[key] = s.estimated_mass_kg
        return float(sum(seen.values())) if seen else math.nan

    def view(self, now_s: float) -> StateView:
        tau = self.load_torque()
        slots = []
        for s in self.slots:
            n = 2 if s.paired_slot else 1
            slots.append(SlotView(
                slot=s.number, magnet=self.phase(s, now_s), load=s.load, duty=self.duty(s, now_s),
                declared_mass_kg=s.declared_mass_kg, estimated_mass_kg=s.estimated_mass_kg,
                paired_slot=s.paired_slot, capacity_kg=self.capacity_kg(n),
                azimuth_rad=slot_azimuth_rad(s.number, self.geometry)))
        return StateView(
            slots=tuple(slots), total_load_kg=float(sum(m for _, m in self.loads())),
            load_torque_n_m=(float(tau[0]), float(tau[1]), float(tau[2])),
            vane_authority_used=self.authority_used(tau), suggested_slot=self.suggest_slot(),
            estimated_disturbance_mass_kg=self.estimated_disturbance_mass_kg(),
            last_event=self.last_event)

    def slot_summary(self, now_s: float) -> dict[str, str]:
        """One plain-text line per slot for /diagnostics."""
        out = {}
        for s in self.slots:
            parts = [self.phase(s, now_s).name, s.load.name, f"duty {self.duty(s, now_s):.2f}"]
            if s.declared_mass_kg > 0:
                parts.append(f"declared {_grams(s.declared_mass_kg)}")
            if math.isfinite(s.estimated_mass_kg):
                parts.append(f"estimated {_grams(s.estimated_mass_kg)}")
            if s.paired_slot:
                parts.append(f"paired with {s.paired_slot}")
            if not s.known:
                parts.append("unknown")
            out[f"slot{s.number}"] = ", ".join(parts)
        return out

    def records(self) -> list[SlotRecord]:
        return [SlotRecord(s.number, s.on, int(s.load), s.declared_mass_kg, s.estimated_mass_kg,
                           s.paired_slot) for s in self.slots]

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    def _event(self, level: Level, text: str, publish: bool = True) -> None:
        self.events.append(Event(level, text))
        if publish:
            self.last_event = text
            self.revision += 1

    def health(self) -> tuple[Level, str]:
        if any(s.fault for s in self.slots):
            return Level.ERROR, "; ".join(self.warnings.values())
        if self.warnings:
            return Level.WARN, "; ".join(self.warnings.values())
        if self.board_link_up is False:
            return Level.WARN, "board link lost: magnet state unconfirmed (nothing released)"
        if not self.adopted:
            return Level.OK, "adopting the previous slot state"
        return Level.OK, f"{sum(s.on for s in self.slots)} magnet(s) on"


# ---------------------------------------------------------------------------------------------
# Crash-safe state file
# ---------------------------------------------------------------------------------------------

STATE_FILE_VERSION = 1


def default_state_file(node_name: str, namespace: str = "/") -> Path:
    """``$ROS_HOME/ductopus/<ns>_<node>_slots.json`` (ROS_HOME defaults to ~/.ros)."""
    home = Path(os.environ.get("ROS_HOME") or Path.home() / ".ros")
    stem = (namespace.strip("/").replace("/", "_") + "_" if namespace.strip("/") else "") + node_name
    return home / "ductopus" / f"{stem}_slots.json"


def save_state(path: Path, records: Sequence[SlotRecord], wall_time_s: float) -> None:
    """Write the slot records atomically (temp file + fsync + rename): a crash leaves either the
    old or the new file, never a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    def num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    doc = {"version": STATE_FILE_VERSION, "written_unix_s": wall_time_s,
           "slots": [{"slot": r.slot, "on": r.on, "load": int(r.load),
                      "declared_mass_kg": num(r.declared_mass_kg),
                      "estimated_mass_kg": num(r.estimated_mass_kg),
                      "paired_slot": r.paired_slot} for r in records]}
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


class StateFileError(ValueError):
    """The state file exists but cannot be used; the message says why."""


def load_state(path: Path, wall_time_s: float, max_age_s: float, count: int) -> list[SlotRecord] | None:
    """Read a state file; None if absent. Raises StateFileError if unreadable, malformed or old."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f"cannot read {path}: {exc.strerror}") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise StateFileError(
            f"{path} is not valid JSON ({exc.msg} at char {exc.pos}); ignored") from exc
    if not isinstance(doc, Mapping) or doc.get("version") != STATE_FILE_VERSION:
        raise StateFileError(f"{path}: expected a version {STATE_FILE_VERSION} slot state; ignored")
    age = wall_time_s - float(doc.get("written_unix_s", -math.inf))
    if not age <= max_age_s:
        raise StateFileError(f"{path} is {age:.0f} s old (limit {max_age_s:.0f} s); ignored")
    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    out = []
    try:
        for e in doc["slots"]:
            k = int(e["slot"])
            if not 1 <= k <= count:
                raise StateFileError(f"{path}: slot {k} out of range 1..{count}; ignored")
            out.append(SlotRecord(
                slot=k, on=bool(e["on"]), load=int(e.get("load", 0)),
                declared_mass_kg=num(e.get("declared_mass_kg")),
                estimated_mass_kg=num(e.get("estimated_mass_kg")),
                paired_slot=int(e.get("paired_slot") or 0)))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, StateFileError):
            raise
        raise StateFileError(f"{path}: malformed slot entry ({exc}); ignored") from exc
    return out


def records_from_arrays(slot: Sequence[int], on: Sequence[bool], load: Sequence[int],
                        declared: Sequence[float], estimated: Sequence[float],
                        paired: Sequence[int]) -> list[SlotRecord]:
    """SlotRecords from per-slot columns (the node converts a SlotArray with this)."""
    return [SlotRecord(int(k), bool(o), int(ld), float(dm), float(em), int(p))
            for k, o, ld, dm, em, p in zip(slot, on, load, declared, estimated, paired,
                                                   strict=False)]

