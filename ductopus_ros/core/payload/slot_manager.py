"""Electromagnet payload slot manager of paper Sec. IV, without ROS.

What it decides, for eight slots (numbered 1..8 counter-clockwise seen from above, slot 1 at the
nose, geometry and hold physics from :mod:`ductopus_ros.core.payload.attachment`):

* **Requests** (:meth:`SlotManager.request`, :meth:`SlotManager.release_all`;
  :mod:`.slot_requests`): magnetise or release a slot, optionally with a declared load mass
  and an adjacent ``paired_slot`` sharing the load. Range errors (slot numbers, NaN or negative
  masses, releasing an empty slot, magnetising a slot that already holds a load) are always
  refused; capacity and balance limits are refused unless ``force``. Every reply says, in words,
  which slot, which limit and by how much.
* **Capacity** per load (:mod:`.balance`): ``hold_capacity_kg`` of the Sec. IV hold model at
  the *hold* duty (60 g for one magnet, 110 g for two adjacent magnets with the default
  parameters), divided by a configurable safety factor.
* **Balance** (Sec. IV-B, eq. 6; :mod:`.balance`): the loads' gravity torques r_k x (0, 0, m_k g),
  summed as vectors over all slots, must stay within ``max_vane_authority_fraction`` of the vane
  authority C_Mdelta * ddelta_max on each of the roll and pitch axes (the vanes balance the axes
  independently). With fraction 1 one unilateral load may weigh 0.12 / (g * 0.175) = 70 g.
* **Suggestion** (:mod:`.balance`): the free slot that leaves the smallest worst-axis load torque.
* **Hit and hold** (here): full pull-in duty for ``pull_in_time_s`` after magnetising, then the
  hold duty (kept at pull-in duty for a forced load heavier than the hold-duty capacity).
* **Attached-load estimation** (:meth:`SlotManager.on_eso`; :mod:`.torque_steps`,
  :mod:`.load_estimator`): a load hung on slot k changes the ESO's roll/pitch disturbance torque
  by r_k x (0, 0, m g). A settled step of the low-pass-filtered torque gives the mass
  |delta tau| / (g |r_xy|) and, from its direction, the slot; an opposite step on a slot that
  still has its magnet on is an unexpected drop (``LOAD_DROPPED``).
* **Adoption** (:meth:`SlotManager.adopt`, :meth:`SlotManager.on_board`; :mod:`.adoption`,
  :mod:`.board`, :mod:`.state_file`): at start-up the state is taken over from the board's
  reported duties, a previous instance's latched state and a crash-safe state file; nothing is
  ever switched off that nobody asked to release.

This module owns :class:`SlotManager`, the one object the node talks to: it ties those parts
to one :class:`~.slot_state.SlotBook`, drives the magnets (hit and hold, when output is
allowed), applies new parameters (:meth:`SlotManager.set_params`) and builds the published
views. Parameters: :mod:`.slot_params`; records and enums: :mod:`.slot_state`.

All times are seconds on the caller's clock; masses kg; torques N m in body FRD.
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

from ..util.params import ParameterError, SlotParams, VehicleParams
from . import adoption, slot_requests
from . import balance as B
from . import board as BR
from .attachment import slot_azimuth_rad
from .load_estimator import LoadEstimator
from .slot_params import SlotManagerParams
from .slot_state import (
    MAX_SLOTS,
    Event,
    Level,
    MagnetPhase,
    Reply,
    Slot,
    SlotBook,
    SlotRecord,
    SlotView,
    StateView,
    grams,
)
from .torque_steps import EsoSample, TorqueStep


class SlotManager:
    """All slot decisions; the node only wires ROS to it (see the module docstring)."""

    def __init__(self, vehicle: VehicleParams, params: SlotManagerParams) -> None:
        if vehicle.slots.count > MAX_SLOTS:
            raise ParameterError(f"slots.count = {vehicle.slots.count}: expected <= {MAX_SLOTS}")
        self._book = SlotBook(vehicle, params)
        self._estimator = LoadEstimator(self._book)

    def set_params(self, params: SlotManagerParams) -> None:
        """Apply changed parameters at run time (the node's parameter callback).

        The detector gets them too, with its threshold recomputed from ``detect_mass_kg``; the
        revision bumps, so the state (capacities may have changed) is republished.
        """
        self._book.p = params
        self._estimator.set_params(params)
        self._book.revision += 1

    # ---- read-only state --------------------------------------------------------------------

    @property
    def params(self) -> SlotManagerParams:
        return self._book.p

    @property
    def vehicle(self) -> VehicleParams:
        return self._book.vehicle

    @property
    def geometry(self) -> SlotParams:
        return self._book.geometry

    @property
    def slots(self) -> list[Slot]:
        return self._book.slots

    def slot(self, k: int) -> Slot:
        return self._book.slot(k)

    @property
    def count(self) -> int:
        return self._book.count

    @property
    def adopted(self) -> bool:
        return self._book.adopted

    @property
    def revision(self) -> int:
        """Bumps on every change that must be published."""
        return self._book.revision

    @property
    def last_event(self) -> str:
        return self._book.last_event

    @property
    def warnings(self) -> dict[int, str]:
        """Slot -> active warning (drops, faults)."""
        return self._book.warnings

    @property
    def board_link_up(self) -> bool | None:
        return self._book.board_link_up

    @property
    def altitude_payload_kg(self) -> float:
        return self._estimator.altitude_payload_kg

    @property
    def estimator_active(self) -> bool:
        """The torque-step detector has a baseline (armed, settled once)."""
        return self._estimator.detector.active

    @property
    def eso_samples_rejected(self) -> int:
        """ESO samples with a non-finite stamp or torque."""
        return self._estimator.detector.rejected

    # ---- geometry and limits ----------------------------------------------------------------

    def capacity_kg(self, n_magnets: int, duty: float | None = None) -> float:
        """Hold capacity of one load on n (1, 2) magnets at the hold duty (Sec. IV, eq. 5)."""
        return B.capacity_kg(self._book, n_magnets, duty)

    @property
    def vane_torque_max_n_m(self) -> float:
        return B.vane_torque_max_n_m(self._book)

    @property
    def torque_limit_n_m(self) -> float:
        return B.torque_limit_n_m(self._book)

    def unilateral_limit_kg(self) -> float:
        """Heaviest single-side load the balance check accepts (paper: ~70 g at fraction 1)."""
        return B.unilateral_limit_kg(self._book)

    def loads(self) -> list[tuple[tuple[int, ...], float]]:
        """Known loads as (slots, mass): a paired load once, with both slots."""
        return B.loads(self._book)

    def load_torque(self, extra: Iterable[tuple[tuple[int, ...], float]] = (),
                    without: Iterable[int] = ()) -> np.ndarray:
        """Vector sum of r x (0, 0, m g) over the loads (plus ``extra``, minus slots ``without``)."""
        return B.load_torque(self._book, extra, without)

    def authority_used(self, tau: np.ndarray) -> float:
        """Worst-axis share of the vane torque the load torque needs (roll and pitch)."""
        return B.authority_used(self._book, tau)

    def free_slots(self) -> list[int]:
        return B.free_slots(self._book)

    def suggest_slot(self, mass_kg: float | None = None, exclude: Iterable[int] = ()) -> int:
        """Free slot after which the worst-axis load torque is smallest (0: none free)."""
        return B.suggest_slot(self._book, mass_kg, exclude)

    def suggest_pair(self, mass_kg: float, exclude: Iterable[int] = ()) -> tuple[int, int] | None:
        """Free adjacent pair (lower, upper) after which the worst-axis load torque is smallest."""
        return B.suggest_pair(self._book, mass_kg, exclude)

    # ---- magnet drive -----------------------------------------------------------------------

    def phase(self, s: Slot, now_s: float) -> MagnetPhase:
        if not s.on:
            return MagnetPhase.OFF
        if s.fault:
            return MagnetPhase.FAULT
        return MagnetPhase.PULL_IN if now_s - s.on_since_s < self.params.pull_in_time_s else MagnetPhase.HOLD

    def duty(self, s: Slot, now_s: float) -> float:
        """Hit and hold: pull-in duty first, then hold duty (pull-in duty for a forced overload)."""
        if not s.on:
            return 0.0
        if now_s - s.on_since_s < self.params.pull_in_time_s:
            return self.params.pull_in_duty
        n = 2 if s.paired_slot else 1
        if s.known_mass_kg() > self.capacity_kg(n):
            return self.params.pull_in_duty
        return self.params.hold_duty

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
        return self._book.requested or all(s.known for s in self.slots)

    # ---- requests ---------------------------------------------------------------------------

    def request(self, slot: int, action: int, declared_mass_kg: float = 0.0, paired_slot: int = 0,
                force: bool = False, now_s: float = 0.0) -> Reply:
        """Handle one SetSlot request. Never raises on bad input: refusals say why."""
        return slot_requests.request(self._book, slot, action, declared_mass_kg, paired_slot, force,
                                     now_s)

    def release_all(self, now_s: float) -> Reply:
        """Release every magnetised slot (asked for by the operator)."""
        return slot_requests.release_all(self._book, now_s)

    # ---- periodic ---------------------------------------------------------------------------

    def tick(self, now_s: float) -> bool:
        """Advance timers (adoption timeout is the node's; here: board confirmation)."""
        changed = BR.check_confirmation(self._book, now_s)
        cutoff = now_s - self.params.release_confirm_window_s
        self._book.recent_releases = [r for r in self._book.recent_releases if r[0] >= cutoff]
        return changed

    # ---- board and adoption -----------------------------------------------------------------

    def on_board(self, duties_reported: Sequence[float], link_up: bool, now_s: float,
                 fault_mask: int = 0) -> bool:
        """Compare the board's reported duties with the commands (see :func:`.board.on_board`)."""
        return BR.on_board(self._book, duties_reported, link_up, now_s, fault_mask)

    def adopt(self, now_s: float, board: Sequence[float] | None = None,
              previous: Sequence[SlotRecord] | None = None,
              saved: Sequence[SlotRecord] | None = None, reason: str = "") -> str:
        """Take over the slot state at start-up (see :func:`.adoption.adopt`)."""
        return adoption.adopt(self._book, now_s, board, previous, saved, reason)

    # ---- estimation -------------------------------------------------------------------------

    def on_eso(self, sample: EsoSample, now_s: float) -> bool:
        """Feed one ESO sample; returns True when the slot state changed."""
        return self._estimator.on_eso(sample, now_s)

    def classify(self, step: TorqueStep, now_s: float) -> bool:
        """Attribute a torque step to an attach, an expected release or an unexpected drop."""
        return self._estimator.classify(step, now_s)

    # ---- outputs ----------------------------------------------------------------------------

    def estimated_disturbance_mass_kg(self) -> float:
        """Payload mass seen by the ESOs (see :meth:`.LoadEstimator.estimated_disturbance_mass_kg`)."""
        return self._estimator.estimated_disturbance_mass_kg()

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
                parts.append(f"declared {grams(s.declared_mass_kg)}")
            if math.isfinite(s.estimated_mass_kg):
                parts.append(f"estimated {grams(s.estimated_mass_kg)}")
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
        """The events since the last call (the node logs them)."""
        return self._book.drain_events()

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
