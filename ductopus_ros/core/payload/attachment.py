"""Payload slot geometry and the electromagnet hold model of paper Sec. IV.

Slot k (1..count) sits at azimuth psi_k = (k-1) * 2 pi / count counter-clockwise seen from above,
slot 1 at the nose. Seen from above with z up, counter-clockwise runs from the nose (+x) towards
the left (-y in FRD), so the load's weight acts at FRD position
r_k = (l_3 + l_p) (cos psi_k, -sin psi_k, h).

Hold (Sec. IV, eq. 5): for a load of weight G_p carried by n magnets, each magnet's upper contact
must satisfy f_a = k_f (F_ea - G_n l_p / l_e) > G_pa with G_n = G_p / n the share of that magnet
and G_pa = hold_share * G_n. Two magnets on one load hold ``pair_efficiency`` times twice one.
Under acceleration the weight is replaced by the load's specific-force load m |g - a| along body z.

Load torque (eq. 6): the weight at r_k gives the body torque r_k x (0, 0, m g) in FRD; the vanes
must balance it, C_Mdelta ddelta = G_p (l_p + l_3).
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

from ..util.params import MagnetParams, SlotParams, VaneParams


class SlotError(ValueError):
    """A slot number or slot combination that does not exist on the vehicle."""


def check_slots(slots: Sequence[int], geometry: SlotParams) -> tuple[int, ...]:
    """Validate one slot or two adjacent slots (1..count); returns them as a sorted tuple."""
    s = tuple(int(k) for k in slots)
    if not 1 <= len(s) <= 2:
        raise SlotError(f"a load sits on one slot or two adjacent slots, got {len(s)} slots {list(s)}")
    for k in s:
        if not 1 <= k <= geometry.count:
            raise SlotError(f"slot {k} does not exist: slots are numbered 1..{geometry.count}")
    if len(s) == 2:
        a, b = s
        if a == b or not are_adjacent(a, b, geometry.count):
            raise SlotError(f"slots {a} and {b} are not adjacent: a shared load needs neighbouring slots")
    return tuple(sorted(s))


def are_adjacent(a: int, b: int, count: int = 8) -> bool:
    return (a - b) % count in (1, count - 1)


def slot_azimuth_rad(slot: int, geometry: SlotParams) -> float:
    """Counter-clockwise angle from the nose, seen from above."""
    return (slot - 1) * 2.0 * math.pi / geometry.count


def load_position_frd(slots: Iterable[int], geometry: SlotParams) -> np.ndarray:
    """FRD position (m) of the CG of a load hung on the given slot(s), relative to the vehicle CG."""
    arm = geometry.contact_radius_m + geometry.load_lever_m
    vecs = [np.array([math.cos(slot_azimuth_rad(k, geometry)), -math.sin(slot_azimuth_rad(k, geometry))])
            for k in slots]
    xy = arm * np.mean(vecs, axis=0)
    return np.array([xy[0], xy[1], geometry.mount_height_m])


def load_torque_frd(mass_kg: float, slots: Iterable[int], geometry: SlotParams,
                    gravity_m_s2: float = 9.81) -> np.ndarray:
    """Body torque (N m, FRD) of a load's weight at hover: r x (0, 0, m g)."""
    r = load_position_frd(slots, geometry)
    return np.cross(r, np.array([0.0, 0.0, mass_kg * gravity_m_s2]))


def magnet_force_n(duty: float, magnet: MagnetParams) -> float:
    """Attraction of one magnet at PWM duty 0..1."""
    d = min(max(float(duty), 0.0), 1.0)
    return magnet.force_full_duty_n * d ** magnet.force_duty_exponent


def hold_margin_n(mass_kg: float, duties: Sequence[float], magnet: MagnetParams,
                  geometry: SlotParams, specific_force_down_m_s2: float = 9.81) -> float:
    """Friction margin f_a - G_pa (N) at the weakest contact; negative means the load slips.

    ``duties`` are the PWM duties of the one or two magnets carrying the load;
    ``specific_force_down_m_s2`` is the load's apparent gravity along body z (g at hover).
    """
    n = len(duties)
    if n not in (1, 2):
        raise SlotError(f"a load is held by one or two magnets, got {n}")
    weight = mass_kg * max(specific_force_down_m_s2, 0.0)
    share = weight / n
    efficiency = magnet.pair_efficiency if n == 2 else 1.0
    margins = []
    for duty in duties:
        f_e = magnet_force_n(duty, magnet) * efficiency
        f_a = magnet.friction_coefficient * (f_e - share * geometry.load_lever_m / geometry.contact_spacing_m)
        margins.append(f_a - magnet.hold_share * share)
    return min(margins)


def hold_capacity_kg(n_magnets: int, magnet: MagnetParams, geometry: SlotParams,
                     duty: float = 1.0, gravity_m_s2: float = 9.81) -> float:
    """Largest load mass held at hover by n (1 or 2) magnets at the given duty (margin = 0)."""
    if n_magnets not in (1, 2):
        raise SlotError(f"a load is held by one or two magnets, got {n_magnets}")
    efficiency = magnet.pair_efficiency if n_magnets == 2 else 1.0
    f_e = magnet_force_n(duty, magnet) * efficiency
    k_f = magnet.friction_coefficient
    per_magnet_weight = k_f * f_e / (magnet.hold_share
                                     + k_f * geometry.load_lever_m / geometry.contact_spacing_m)
    return n_magnets * per_magnet_weight / gravity_m_s2


def unilateral_capacity_kg(vane: VaneParams, geometry: SlotParams, gravity_m_s2: float = 9.81) -> float:
    """Largest single-side load the vanes can balance: C_Mdelta ddelta_max = G_p (l_p + l_3)."""
    return vane.max_torque_n_m / (gravity_m_s2 * (geometry.contact_radius_m + geometry.load_lever_m))
