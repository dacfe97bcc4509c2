"""Operator requests: magnetise, release, release all (ductopus_interfaces/SetSlot, Trigger).

Owns the validation of a request and its reply: range errors (slot numbers, NaN or negative
masses, releasing an empty slot, magnetising a slot that already holds a load) are always
refused; the capacity and balance limits of :mod:`.balance` are refused unless ``force``. Every
reply says, in words, which slot, which limit and by how much. An accepted request changes the
:class:`~.slot_state.SlotBook` (the magnet schedule follows from it) and logs an event; a
release is remembered for the estimator to confirm.
"""
from __future__ import annotations

import math
from typing import Any

from . import balance as B
from .attachment import SlotError, check_slots
from .slot_state import Level, LoadStatus, Reply, SlotBook, grams


def refuse(book: SlotBook, text: str, suggested: int = 0, used: float | None = None) -> Reply:
    if used is None:
        used = B.authority_used(book, B.load_torque(book))
    book.event(Level.OK, f"refused: {text}", publish=False)
    return Reply(False, text, suggested, used)


def request(book: SlotBook, slot: int, action: int, declared_mass_kg: float = 0.0,
            paired_slot: int = 0, force: bool = False, now_s: float = 0.0) -> Reply:
    """Handle one SetSlot request. Never raises on bad input: refusals say why."""
    if not book.adopted:
        return refuse(book, f"still adopting the slot state of the previous run (up to "
                            f"{book.p.adoption_timeout_s:.1f} s after start-up); try again "
                            "shortly")
    try:
        slot_i = int(slot)
        paired_i = int(paired_slot)
        action_i = int(action)
    except (TypeError, ValueError):
        return refuse(book, f"slot {slot!r}, paired_slot {paired_slot!r}, action {action!r}: "
                            "expected integers")
    if action_i == 0:
        return release(book, slot_i, force, now_s)
    if action_i != 1:
        return refuse(book, f"action {action_i} is unknown: use 0 (RELEASE) or 1 (MAGNETISE)")
    return magnetise(book, slot_i, declared_mass_kg, paired_i, force, now_s)


def _check_range(book: SlotBook, slot: int, paired: int) -> tuple[int, ...] | str:
    group = (slot,) if paired == 0 else (slot, paired)
    try:
        return check_slots(group, book.geometry)
    except SlotError as exc:
        return str(exc)


def _refuse_occupied(book: SlotBook, slot: int, group: tuple[int, ...], paired: int,
                     mass: float) -> Reply | None:
    """The refusal if a slot of ``group`` is already magnetised for another load or pairing."""
    for k in group:
        s = book.slot(k)
        if not s.on:
            continue
        if s.load in (LoadStatus.ATTACHED, LoadStatus.EXPECTED):
            what = (f"holds a {grams(s.known_mass_kg())} load" if s.load == LoadStatus.ATTACHED
                    and s.known_mass_kg() > 0 else
                    "holds a load" if s.load == LoadStatus.ATTACHED else
                    f"expects a {grams(s.declared_mass_kg)} load")
            alt = B.suggest_slot(book, mass)
            return refuse(book,
                f"slot {k} is already magnetised and {what}; release it first"
                + (f", or use free slot {alt}" if alt else ""), alt)
        want_pair = (paired if k == slot else slot) if paired else 0
        if s.paired_slot != want_pair:
            return refuse(book, f"slot {k} is already magnetised with a different pairing "
                                f"(paired_slot {s.paired_slot}); release it first")
    return None


def _limit_problems(book: SlotBook, slot: int, group: tuple[int, ...], mass: float,
                    where: str) -> tuple[list[str], int, float]:
    """(capacity and balance problems in words, suggested slot, vane authority used after)."""
    n = len(group)
    extra = [(group, mass)] if mass > 0.0 else []
    tau = B.load_torque(book, extra=extra, without=group)
    used = B.authority_used(book, tau)
    best = B.suggest_slot(book, mass if mass > 0.0 else None, exclude=group)
    problems = []
    if mass > 0.0:
        cap = B.capacity_kg(book, n)
        if mass > cap:
            over = mass - cap
            how = ("one magnet" if n == 1 else "two adjacent magnets") + \
                f" at {book.p.hold_duty * 100:.0f} % hold duty"
            hint = ""
            if n == 1:
                cap2 = B.capacity_kg(book, 2)
                nbrs = [k for k in (slot % book.count + 1, (slot - 2) % book.count + 1)
                        if not book.slot(k).on]
                if mass <= cap2 and nbrs:
                    hint = (f"; pair it with adjacent slot {' or '.join(map(str, sorted(nbrs)))}"
                            f" (paired_slot, up to {grams(cap2)})")
            problems.append(f"{where} holds at most {grams(cap)} ({how}); the declared "
                            f"{grams(mass)} is {grams(over)} over{hint}")
        if used > book.p.max_vane_authority_fraction + 1e-12:
            axis = "roll" if abs(tau[0]) >= abs(tau[1]) else "pitch"
            need = max(abs(tau[0]), abs(tau[1]))
            over = need - B.torque_limit_n_m(book)
            hint = ""
            pair = B.suggest_pair(book, mass, exclude=group) if n == 2 else None
            if pair:
                best = pair[0]
                after = B.authority_used(book, B.load_torque(
                    book, extra=[(tuple(sorted(pair)), mass)]))
                hint = (f"; slots {pair[0]} and {pair[1]} balance best ({after * 100:.0f} % "
                        "after)")
            elif best and best not in group and n == 1:
                after = B.authority_used(book, B.load_torque(book, extra=[((best,), mass)]))
                hint = f"; slot {best} balances best ({after * 100:.0f} % after)"
            problems.append(
                f"the loads would need {need:.3f} N m of {axis} torque, {used * 100:.0f} % of "
                f"the {B.vane_torque_max_n_m(book):.3f} N m vane authority (limit "
                f"{book.p.max_vane_authority_fraction * 100:.0f} %, "
                f"{B.torque_limit_n_m(book):.3f} N m): {over:.3f} N m over{hint}")
    return problems, best, used


def magnetise(book: SlotBook, slot: int, mass: Any, paired: int, force: bool,
              now_s: float) -> Reply:
    group = _check_range(book, slot, paired)
    if isinstance(group, str):
        return refuse(book, group)
    try:
        mass = float(mass)
    except (TypeError, ValueError):
        return refuse(book, f"declared_mass {mass!r} is not a number: give the load's mass in "
                            "kg, or 0 if unknown")
    if not math.isfinite(mass) or mass < 0.0:
        return refuse(book, f"declared_mass {mass!r} kg is not a mass: give the load's mass "
                            "in kg (>= 0; 0 if unknown)")
    where = f"slot {slot}" if not paired else f"slots {group[0]} and {group[1]}"
    occupied = _refuse_occupied(book, slot, group, paired, mass)
    if occupied is not None:
        return occupied
    problems, best, used = _limit_problems(book, slot, group, mass, where)
    if problems and not force:
        return refuse(book, "; ".join(problems) + "; refused (force to override)", best, used)
    # Accept.
    for k in group:
        s = book.slot(k)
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
        book.warnings.pop(k, None)
    book.decide_unknown()
    text = f"{where} magnetised" + (f" for a declared {grams(mass)} load" if mass > 0 else
                                     " (no mass declared: the ESO estimate will tell)")
    if problems:
        text += " — FORCED past: " + "; ".join(problems)
    used_after = B.authority_used(book, B.load_torque(book))
    text += f"; vane authority used {used_after * 100:.0f} %"
    book.event(Level.WARN if problems else Level.OK, text)
    return Reply(True, text, B.suggest_slot(book), used_after)


def release(book: SlotBook, slot: int, force: bool, now_s: float) -> Reply:
    group = _check_range(book, slot, 0)
    if isinstance(group, str):
        return refuse(book, group)
    s = book.slot(slot)
    if not s.on:
        return refuse(book, f"slot {slot} is not magnetised: nothing to release",
                      B.suggest_slot(book))
    group = (slot,) if not s.paired_slot else tuple(sorted((slot, s.paired_slot)))
    tau = B.load_torque(book, without=group)
    used = B.authority_used(book, tau)
    mass = s.known_mass_kg()
    where = (f"slot {slot}" if len(group) == 1
             else f"slots {group[0]} and {group[1]} (one shared load)")
    forced = ""
    if used > book.p.max_vane_authority_fraction + 1e-12:
        axis = "roll" if abs(tau[0]) >= abs(tau[1]) else "pitch"
        text = (f"releasing {where} would leave the other loads unbalanced: "
                f"{max(abs(tau[0]), abs(tau[1])):.3f} N m of {axis} torque, {used * 100:.0f} % "
                f"of the vane authority (limit {book.p.max_vane_authority_fraction * 100:.0f} "
                "%); release the opposite load first, use release_all, or force")
        if not force:
            return refuse(book, text, 0, used)
        forced = " — FORCED past: " + text
    for k in group:
        book.switch_off(book.slot(k))
    book.recent_releases.append((now_s, group, mass))
    book.decide_unknown()
    text = f"{where} released" + (f" ({grams(mass)} load)" if mass > 0 else "") + forced + \
        f"; vane authority used {used * 100:.0f} %"
    book.event(Level.WARN if forced else Level.OK, text)
    return Reply(True, text, B.suggest_slot(book), used)


def release_all(book: SlotBook, now_s: float) -> Reply:
    """Release every magnetised slot (asked for by the operator)."""
    if not book.adopted:
        return refuse(book, "still adopting the slot state of the previous run; try again "
                            "shortly")
    held = [s for s in book.slots if s.on]
    book.decide_unknown()
    if not held:
        book.event(Level.OK, "release_all: no slot was magnetised, nothing released")
        return Reply(True, "no slot was magnetised: nothing to release", B.suggest_slot(book),
                     0.0)
    total = sum(m for _, m in B.loads(book))
    names = [s.number for s in held]
    for s in held:
        book.recent_releases.append((now_s, (s.number,), s.known_mass_kg()))
    for s in book.slots:
        book.switch_off(s)
    text = (f"released slots {', '.join(map(str, names))}"
            + (f" ({grams(total)} of known loads)" if total > 0 else ""))
    book.event(Level.OK, text)
    return Reply(True, text, B.suggest_slot(book), 0.0)
