"""Adoption at start-up: take over the slot state of the previous run.

Owns :func:`adopt`: the magnets' state per slot from the board's reported duties, a previous
instance's latched state and the crash-safe state file (:mod:`.state_file`), in that order of
trust; the load details from the previous instance or the file when they agree with the magnet;
pairings only when both partners agree. Nothing is ever switched off that nobody asked to
release: a slot no source mentions stays unknown.
"""
from __future__ import annotations

import math
from typing import Sequence

from .attachment import are_adjacent
from .slot_state import ON_THRESHOLD, Level, LoadStatus, SlotBook, SlotRecord


def adopt(book: SlotBook, now_s: float, board: Sequence[float] | None = None,
          previous: Sequence[SlotRecord] | None = None,
          saved: Sequence[SlotRecord] | None = None, reason: str = "") -> str:
    """Take over the slot state at start-up; returns a description of what was adopted.

    Per slot, the magnet is ON if the board reports it ON (a finite reported duty is the
    truth about the hardware); without a board report, if the previous instance's latched
    state (``previous``) or else the state file (``saved``) says ON. Load details (declared
    and estimated mass, pairing, load state) come from ``previous`` or else ``saved`` when
    those agree that the magnet is ON. Adopted magnets restart the hit-and-hold schedule at
    pull-in duty, which never lowers the hold force. A slot no source mentions stays unknown
    (see ``SlotManager.magnet_output_allowed``).
    """
    prev = {r.slot: r for r in previous or ()}
    file = {r.slot: r for r in saved or ()}
    notes = _adopt_slots(book, now_s, board, prev, file)
    _drop_broken_pairings(book)
    book.adopted = True
    on = [s.number for s in book.slots if s.on]
    unknown = [s.number for s in book.slots if not s.known]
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
    book.event(Level.WARN if notes or unknown else Level.OK, text)
    return text


def _adopt_slots(book: SlotBook, now_s: float, board: Sequence[float] | None,
                 prev: dict[int, SlotRecord], file: dict[int, SlotRecord]) -> list[str]:
    """Set every slot from the sources; returns the notes on sources the board contradicts."""
    notes = []
    for s in book.slots:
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
    return notes


def _drop_broken_pairings(book: SlotBook) -> None:
    """A pairing needs both partners on, adjacent, pointing at each other."""
    for s in book.slots:
        p = s.paired_slot
        if p and not (1 <= p <= book.count and are_adjacent(s.number, p, book.count)
                      and book.slot(p).on and book.slot(p).paired_slot == s.number and s.on):
            s.paired_slot = 0
