"""Payloads on the eight electromagnet slots: mass properties, magnet field decay, hold checks.

Paper Sec. IV. A load of mass m hangs on one slot or on two adjacent slots; its CG sits at the
FRD position of :func:`attachment.load_position_frd` (radius l_3 + l_p, the slots' azimuths). The
vehicle with its loads is one rigid body: total mass, combined CG offset c from the airframe
reference point (the bare vehicle's CG, where the thrust line passes and mocap tracks) and the
inertia about the combined CG by the parallel-axis theorem. The load torque G_p (l_p + l_3) is
not put in by hand: thrust through the reference point and gravity at the shifted CG produce it.

Magnets: each slot's effective duty follows its commanded PWM duty at once when rising (pull-in)
and decays exponentially with ``magnet.release_decay_s`` when lowered (the coil field dies away),
so a released load falls after a short, configurable time. The hold condition is the one of
:mod:`attachment` (f_a = k_f (F_ea - G_p l_p / l_e) against G_pa) evaluated with the load's
specific force along body z — g at hover, more in a climb or a pull-up, less in a descent — so a
load also falls under acceleration in flight. No software path here releases a load except its
magnets losing their field or the physics failing the hold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..payload import attachment as A
from ..util.params import VehicleParams
from .dynamics import inertia_matrix

#: Effective duty below which a slot counts as not magnetised.
MAGNETISED_DUTY = 0.01


@dataclass
class Load:
    """One load held by the vehicle."""

    load_id: int
    mass_kg: float
    slots: tuple[int, ...]
    position_frd: np.ndarray            # m, CG of the load relative to the airframe reference point
    attached_at_s: float
    # hold margin is linear in the specific force s for fixed duties: margin = a - b s
    _coeff: tuple[float, float] = (0.0, 0.0)
    _coeff_duties: tuple[float, ...] = ()


@dataclass(frozen=True)
class AttachResult:
    success: bool
    message: str
    hold_margin_n: float
    load: Load | None = None


@dataclass(frozen=True)
class DropEvent:
    """A load that left the vehicle, and why."""

    time_s: float
    load: Load
    reason: str
    hold_margin_n: float


@dataclass(frozen=True)
class MassProperties:
    mass_kg: float
    cg_offset_frd: np.ndarray           # m, combined CG relative to the airframe reference point
    inertia_kg_m2: np.ndarray           # 3x3 about the combined CG, FRD axes


def point_mass_inertia(mass_kg: float, r: np.ndarray) -> np.ndarray:
    """Parallel-axis term m (|r|^2 I - r r^T)."""
    r = np.asarray(r, dtype=float)
    return mass_kg * (float(r @ r) * np.eye(3) - np.outer(r, r))


class Magnets:
    """Commanded and effective PWM duty per slot (index 0 = slot 1)."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.count = vehicle.slots.count
        self.decay_s = vehicle.magnet.release_decay_s
        self.commanded = [0.0] * 8
        self.effective = [0.0] * 8
        self._decaying = False

    def command(self, duty: Sequence[float]) -> int:
        """Set commanded duties (8 values, 0..1); non-finite values are ignored and counted."""
        bad = 0
        for i, d in enumerate(list(duty)[:8]):
            d = float(d)
            if not math.isfinite(d):
                bad += 1
                continue
            d = min(max(d, 0.0), 1.0)
            if i >= self.count:
                d = 0.0
            self.commanded[i] = d
            if d >= self.effective[i]:
                self.effective[i] = d          # pull-in: field rises within a physics step
            else:
                self._decaying = True
        return bad

    def advance(self, dt_s: float) -> bool:
        """Decay released fields; True if any effective duty changed."""
        if not self._decaying:
            return False
        if self.decay_s <= 0.0:
            self.effective = list(self.commanded)
            self._decaying = False
            return True
        k = math.exp(-dt_s / self.decay_s)
        still = False
        for i in range(8):
            c, e = self.commanded[i], self.effective[i]
            if e > c:
                e = c + (e - c) * k
                if e - c < 1e-4:
                    e = c
                else:
                    still = True
                self.effective[i] = e
        self._decaying = still
        return True

    def magnetised(self, slot: int) -> bool:
        return self.effective[slot - 1] >= MAGNETISED_DUTY


class Payloads:
    """The loads on the vehicle and their physics."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        self.magnets = Magnets(vehicle)
        self.loads: list[Load] = []
        self._next_id = 1
        body = vehicle.body
        self._j0 = inertia_matrix(body.inertia_kg_m2, body.inertia_products_kg_m2)
        self.mass_properties = self._compute_mass_properties()

    # --- mass properties ---------------------------------------------------------------------
    def _compute_mass_properties(self) -> MassProperties:
        m0 = self.vehicle.body.mass_kg
        total = m0 + sum(load.mass_kg for load in self.loads)
        moment = sum((load.mass_kg * load.position_frd for load in self.loads), np.zeros(3))
        c = moment / total
        j = self._j0 + point_mass_inertia(m0, -c)
        for load in self.loads:
            j = j + point_mass_inertia(load.mass_kg, load.position_frd - c)
        return MassProperties(total, c, j)

    @property
    def total_load_kg(self) -> float:
        return sum(load.mass_kg for load in self.loads)

    def load_on(self, slot: int) -> Load | None:
        for load in self.loads:
            if slot in load.slots:
                return load
        return None

    # --- hold model --------------------------------------------------------------------------
    def _duties(self, slots: Sequence[int]) -> list[float]:
        return [self.magnets.effective[k - 1] for k in slots]

    def margin_n(self, load: Load, specific_force_down_m_s2: float) -> float:
        return A.hold_margin_n(load.mass_kg, self._duties(load.slots), self.vehicle.magnet,
                               self.vehicle.slots, specific_force_down_m_s2)

    def _coefficients(self, load: Load) -> tuple[float, float]:
        """(a, b) with margin(s) = a - b s (exact: the hold model is affine in the weight)."""
        duties = tuple(self._duties(load.slots))
        if duties != load._coeff_duties:
            m0 = A.hold_margin_n(load.mass_kg, duties, self.vehicle.magnet, self.vehicle.slots, 0.0)
            m1 = A.hold_margin_n(load.mass_kg, duties, self.vehicle.magnet, self.vehicle.slots, 1.0)
            load._coeff = (float(m0), float(m0 - m1))
            load._coeff_duties = duties
        return load._coeff

    def attach(self, slots: Sequence[int], mass_kg: float, now_s: float,
               specific_force_down_m_s2: float) -> AttachResult:
        """A person hands a load to slot(s): it stays only if magnetised and the hold holds."""
        if not (isinstance(mass_kg, (int, float)) and math.isfinite(mass_kg) and mass_kg > 0.0):
            return AttachResult(False, f"mass {mass_kg!r} kg is not a positive finite number",
                                float("nan"))
        try:
            slots_t = A.check_slots(list(slots), self.vehicle.slots)
        except A.SlotError as exc:
            return AttachResult(False, str(exc), float("nan"))
        for k in slots_t:
            other = self.load_on(k)
            if other is not None:
                return AttachResult(False, f"slot {k} already carries a {other.mass_kg * 1e3:.0f} g "
                                    f"load; the new load falls", float("nan"))
        cold = [k for k in slots_t if not self.magnets.magnetised(k)]
        grams = mass_kg * 1e3
        if cold:
            which = " and ".join(str(k) for k in cold)
            verb = "is" if len(cold) == 1 else "are"
            return AttachResult(False, f"slot {which} {verb} not magnetised: the {grams:.0f} g load "
                                f"falls", float("nan"))
        duties = self._duties(slots_t)
        margin = float(A.hold_margin_n(mass_kg, duties, self.vehicle.magnet, self.vehicle.slots,
                                       specific_force_down_m_s2))
        if margin <= 0.0:
            n, duty = len(slots_t), min(duties)
            g = self.vehicle.body.gravity_m_s2
            cap = A.hold_capacity_kg(n, self.vehicle.magnet, self.vehicle.slots, duty=duty,
                                     gravity_m_s2=g)
            what = "a single magnet" if n == 1 else "the two magnets"
            now = ""
            s = specific_force_down_m_s2
            if abs(s - g) > 0.01 * g:
                cap_now = A.hold_capacity_kg(n, self.vehicle.magnet, self.vehicle.slots,
                                             duty=duty, gravity_m_s2=max(s, 1e-6))
                now = f" ({cap_now * 1e3:.0f} g at the present {s:.2f} m/s^2 apparent gravity)"
            return AttachResult(False, f"hold margin {margin:+.2f} N: {grams:.0f} g exceeds the "
                                f"{cap * 1e3:.0f} g {what} holds at duty {duty:.2f}{now}; the "
                                f"load falls", margin)
        load = Load(self._next_id, float(mass_kg), slots_t,
                    A.load_position_frd(slots_t, self.vehicle.slots), now_s)
        self._next_id += 1
        self.loads.append(load)
        self.mass_properties = self._compute_mass_properties()
        where = f"slot {slots_t[0]}" if len(slots_t) == 1 else f"slots {slots_t[0]}+{slots_t[1]}"
        return AttachResult(True, f"{grams:.0f} g load held on {where}, hold margin {margin:.2f} N",
                            margin, load)

    def check(self, now_s: float, specific_force_down: Sequence[float]) -> list[DropEvent]:
        """Drop every load whose hold margin is not positive; ``specific_force_down`` per load."""
        dropped: list[DropEvent] = []
        keep: list[Load] = []
        for load, s in zip(self.loads, specific_force_down, strict=True):
            a, b = self._coefficients(load)
            margin = a - b * max(s, 0.0)
            if margin > 0.0:
                keep.append(load)
                continue
            duties = self._duties(load.slots)
            if max(duties) < MAGNETISED_DUTY:
                reason = f"magnet(s) on slot {'+'.join(map(str, load.slots))} released"
            elif any(self.magnets.commanded[k - 1] < self.magnets.effective[k - 1] or
                     self.magnets.commanded[k - 1] < 1e-9 for k in load.slots):
                reason = (f"magnet field on slot {'+'.join(map(str, load.slots))} decayed to duty "
                          f"{min(duties):.2f}: hold margin {margin:+.2f} N")
            else:
                reason = (f"hold failed at {s:.1f} m/s^2 specific force (hold margin "
                          f"{margin:+.2f} N)")
            dropped.append(DropEvent(now_s, load, reason, margin))
        if dropped:
            self.loads = keep
            self.mass_properties = self._compute_mass_properties()
        return dropped

    def clear(self) -> None:
        self.loads = []
        self.mass_properties = self._compute_mass_properties()
