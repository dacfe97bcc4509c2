"""Capacity and balance of the loads on the slots (paper Sec. IV and IV-B, eq. 6).

Owns the limits a request is checked against and the quantities derived from the slot table:
the hold capacity per load (hold model of :mod:`.attachment` at the hold duty, divided by the
safety factor), the vane torque limit, the known loads and their summed gravity torque, the
share of the vane authority it uses, and the free slot (or adjacent pair) that balances best.
Pure functions of a :class:`~.slot_state.SlotBook`; nothing here changes it.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from .attachment import hold_capacity_kg, load_torque_frd, unilateral_capacity_kg
from .slot_state import SlotBook


def capacity_kg(book: SlotBook, n_magnets: int, duty: float | None = None) -> float:
    """Hold capacity of one load on n (1, 2) magnets at the hold duty (Sec. IV, eq. 5)."""
    d = book.p.hold_duty if duty is None else duty
    return hold_capacity_kg(n_magnets, book.vehicle.magnet, book.geometry, duty=d,
                            gravity_m_s2=book.g) / book.p.hold_safety_factor


def vane_torque_max_n_m(book: SlotBook) -> float:
    return book.vehicle.vane.max_torque_n_m


def torque_limit_n_m(book: SlotBook) -> float:
    return vane_torque_max_n_m(book) * book.p.max_vane_authority_fraction


def unilateral_limit_kg(book: SlotBook) -> float:
    """Heaviest single-side load the balance check accepts (paper: ~70 g at fraction 1)."""
    return unilateral_capacity_kg(book.vehicle.vane, book.geometry, book.g) * \
        book.p.max_vane_authority_fraction


def loads(book: SlotBook) -> list[tuple[tuple[int, ...], float]]:
    """Known loads as (slots, mass): a paired load once, with both slots."""
    out = []
    for s in book.slots:
        m = s.known_mass_kg()
        if m <= 0.0:
            continue
        if s.paired_slot and s.paired_slot < s.number and book.slot(s.paired_slot).on:
            continue  # counted with its lower-numbered partner
        group = (s.number,) if not s.paired_slot else tuple(sorted((s.number, s.paired_slot)))
        out.append((group, m))
    return out


def load_torque(book: SlotBook, extra: Iterable[tuple[tuple[int, ...], float]] = (),
                without: Iterable[int] = ()) -> np.ndarray:
    """Vector sum of r x (0, 0, m g) over the loads (plus ``extra``, minus slots ``without``)."""
    skip = set(without)
    tau = np.zeros(3)
    for group, m in loads(book):
        if not skip.intersection(group):
            tau += load_torque_frd(m, group, book.geometry, book.g)
    for group, m in extra:
        tau += load_torque_frd(m, group, book.geometry, book.g)
    return tau


def authority_used(book: SlotBook, tau: np.ndarray) -> float:
    """Worst-axis share of the vane torque the load torque needs (roll and pitch)."""
    return float(max(abs(tau[0]), abs(tau[1])) / vane_torque_max_n_m(book))


def free_slots(book: SlotBook) -> list[int]:
    return [s.number for s in book.slots if not s.on and s.known]


def suggest_slot(book: SlotBook, mass_kg: float | None = None, exclude: Iterable[int] = ()) -> int:
    """Free slot after which the worst-axis load torque is smallest (0: none free).

    An undeclared load (``mass_kg`` None or 0) is assumed to weigh ``nominal_load_kg``.
    Ties go to the lowest slot number.
    """
    m = mass_kg if mass_kg and mass_kg > 0.0 else book.p.nominal_load_kg
    skip = set(exclude)
    best, best_used = 0, math.inf
    for k in free_slots(book):
        if k in skip:
            continue
        used = authority_used(book, load_torque(book, extra=[((k,), m)]))
        if used < best_used - 1e-12:
            best, best_used = k, used
    return best


def suggest_pair(book: SlotBook, mass_kg: float,
                 exclude: Iterable[int] = ()) -> tuple[int, int] | None:
    """Free adjacent pair (lower, upper) after which the worst-axis load torque is smallest."""
    skip = set(exclude)
    free = [k for k in free_slots(book) if k not in skip]
    best, best_used = None, math.inf
    for a in free:
        b = a % book.count + 1
        if b not in free or b == a:
            continue
        group = tuple(sorted((a, b)))
        used = authority_used(book, load_torque(book, extra=[(group, mass_kg)]))
        if used < best_used - 1e-12:
            best, best_used = (a, b), used
    return best
