"""The board's reported magnet duties against the commands (ductopus_interfaces/BoardStatus).

Owns the confirmation of the magnet commands after adoption: a slot the board reports ON that
this instance never commanded is adopted ON (never released without a request); a slot
commanded ON that the board keeps reporting OFF becomes MAGNET_FAULT after
``board_confirm_timeout_s`` (the command keeps going), and a released slot the board still
reports ON is warned about; the bridge's per-slot fault mask marks a slot at once. Link loss
changes nothing but the diagnostics.
"""
from __future__ import annotations

import math
from typing import Sequence

from .slot_state import ON_THRESHOLD, Level, LoadStatus, SlotBook


def on_board(book: SlotBook, duties_reported: Sequence[float], link_up: bool, now_s: float,
             fault_mask: int = 0) -> bool:
    """Compare the board's reported duties with the commands; adopt what it reports ON.

    A slot the board reports ON that this instance never commanded is adopted ON (never
    released without a request). A slot commanded ON that the board keeps reporting OFF
    becomes MAGNET_FAULT after ``board_confirm_timeout_s`` (the command keeps going).
    A set bit k of ``fault_mask`` (the bridge gave up on slot k+1's command after its
    retries) marks the slot at once. Link loss changes nothing but the diagnostics.
    """
    changed = False
    if book.board_link_up is not None and link_up != book.board_link_up:
        book.event(Level.OK if link_up else Level.WARN,
                   "board link up" if link_up else
                   "board link lost: magnet commands unchanged, state unconfirmed")
        changed = True
    book.board_link_up = bool(link_up)
    if not link_up:
        return changed
    book.board_seen = True
    if not book.adopted:
        return changed
    changed = _apply_fault_mask(book, fault_mask) or changed
    return _compare_duties(book, duties_reported, now_s, fault_mask) or changed


def _apply_fault_mask(book: SlotBook, fault_mask: int) -> bool:
    """Mark the slots whose command the bridge gave up on; True if a warning was added."""
    changed = False
    for s in book.slots:
        if not fault_mask >> (s.number - 1) & 1:
            continue
        if s.on and not s.fault:
            s.fault = True
            book.warnings[s.number] = (f"slot {s.number}: the board did not confirm the magnet "
                                       "command after the bridge's retries")
            book.event(Level.ERROR, book.warnings[s.number])
            changed = True
        elif not s.on and s.number not in book.warnings:
            book.warnings[s.number] = (f"slot {s.number}: the board did not confirm the "
                                       "release after the bridge's retries")
            book.event(Level.WARN, book.warnings[s.number])
            changed = True
    return changed


def _compare_duties(book: SlotBook, duties_reported: Sequence[float], now_s: float,
                    fault_mask: int) -> bool:
    """Confirm, adopt ON or start the mismatch timer per slot; True if the state changed."""
    changed = False
    # BoardStatus carries 8 duties; a vehicle may have fewer slots
    for s, r in zip(book.slots, duties_reported, strict=False):
        r = float(r)
        if not math.isfinite(r) or fault_mask >> (s.number - 1) & 1:
            continue
        reported_on = r > ON_THRESHOLD
        if reported_on == s.on:
            if not s.on and s.number in book.warnings:
                book.warnings.pop(s.number)
                changed = True
            if s.fault:
                s.fault = False
                book.warnings.pop(s.number, None)
                book.event(Level.OK, f"slot {s.number}: the board confirms the magnet again")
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
            book.event(Level.WARN, f"slot {s.number}: the board reports the magnet ON "
                       "although this manager never switched it; adopted ON (a release "
                       "must be asked for)")
            changed = True
            continue
        if not math.isfinite(s.mismatch_since_s):
            s.mismatch_since_s = now_s
    return changed


def check_confirmation(book: SlotBook, now_s: float) -> bool:
    """Raise the fault or warning of a slot the board contradicted for the confirm timeout."""
    changed = False
    for s in book.slots:
        if s.on and not s.fault and math.isfinite(s.mismatch_since_s) and \
                now_s - s.mismatch_since_s >= book.p.board_confirm_timeout_s and book.board_link_up:
            s.fault = True
            book.warnings[s.number] = (f"slot {s.number}: the board does not confirm the magnet "
                                       "command")
            book.event(Level.ERROR, f"slot {s.number}: the board reports the magnet OFF "
                       f"for {now_s - s.mismatch_since_s:.1f} s although it is commanded ON")
            changed = True
        if not s.on and math.isfinite(s.mismatch_since_s) and s.number not in book.warnings \
                and now_s - s.mismatch_since_s >= book.p.board_confirm_timeout_s \
                and book.board_link_up:
            book.warnings[s.number] = (f"slot {s.number}: released, but the board still reports "
                                       "the magnet ON")
            book.event(Level.WARN, book.warnings[s.number])
            changed = True
    return changed
