"""Attached-load estimation from the ESO disturbance torque (paper Sec. IV).

Owns :class:`LoadEstimator`: it feeds the ESO samples to the :mod:`.torque_steps` detector and
attributes each settled step. A load hung on slot k changes the ESO's roll/pitch disturbance
torque by r_k x (0, 0, m g): the step gives the mass |delta tau| / (g |r_xy|) and, from its
direction, the slot (an attach on a magnetised slot); an opposite step on a slot that still has
its magnet on is an unexpected drop (``LOAD_DROPPED``), one after a release confirms it. After
an attach the mass estimate follows the settled torque for ``refine_time_s``. It also keeps the
payload mass the altitude ESO sees. It changes only the load state and estimated masses of the
:class:`~.slot_state.SlotBook`, never a magnet.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from ..util.frames import wrap_angle
from . import balance as B
from .attachment import load_torque_frd, slot_azimuth_rad
from .slot_params import SlotManagerParams
from .slot_state import Level, LoadStatus, SlotBook, grams
from .torque_steps import EsoSample, TorqueStep, TorqueStepDetector


class LoadEstimator:
    """Torque steps -> attach, release confirmation, unexpected drop; see the module docstring."""

    def __init__(self, book: SlotBook) -> None:
        self.book = book
        self.detector = TorqueStepDetector(book.p, self._threshold_n_m(book.p))
        self.altitude_payload_kg = math.nan
        # The last attach: (group, torque level before it, ESO time of detection), for refining.
        self._refine: tuple[tuple[int, ...], np.ndarray, float] | None = None

    def _threshold_n_m(self, params: SlotManagerParams) -> float:
        return params.detect_mass_kg * self.book.g * self.book.lever_m

    def set_params(self, params: SlotManagerParams) -> None:
        """New parameters for the detector (and its threshold from ``detect_mass_kg``)."""
        self.detector.set_params(params, self._threshold_n_m(params))

    def _unit_torque(self, group: tuple[int, ...]) -> np.ndarray:
        return load_torque_frd(1.0, group, self.book.geometry, self.book.g)[:2]

    def _groups(self, want: Iterable[LoadStatus]) -> list[tuple[int, ...]]:
        want = set(want)
        out = []
        for s in self.book.slots:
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
            self.altitude_payload_kg = sample.estimated_mass_kg - self.book.vehicle.body.mass_kg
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
        if before is None or t_s - t0 > self.book.p.refine_time_s or not self.detector.active:
            self._refine = None
            return False
        s = self.book.slot(group[0])
        if not (s.on and s.load == LoadStatus.ATTACHED):
            self._refine = None
            return False
        u = self._unit_torque(group)
        m = float(np.hypot(*(self.detector.level - before))) / float(np.hypot(*u))
        if abs(m - s.estimated_mass_kg) < 0.05 * self.book.p.detect_mass_kg:
            return False
        for k in group:
            self.book.slot(k).estimated_mass_kg = m
        self.book.revision += 1  # republish without a new event
        return True

    def classify(self, step: TorqueStep, now_s: float) -> bool:
        """Attribute a torque step to an attach, an expected release or an unexpected drop."""
        self._refine = None
        book = self.book
        d = np.array(step.delta_n_m)
        mag = float(np.hypot(*d))
        m_eq = mag / (book.g * book.lever_m)
        az = math.atan2(-d[0], -d[1]) % (2.0 * math.pi)  # azimuth of an added load (CCW)
        tol = math.radians(book.p.azimuth_tolerance_deg)
        nearest = min(range(1, book.count + 1),
                      key=lambda k: abs(wrap_angle(slot_azimuth_rad(k, book.geometry) - az)))
        best_attach = self._attach_candidate(mag, az, tol)
        best_drop = self._drop_candidate(d, mag, tol)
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
            self._report_attach(group, m, step, az)
            return True
        if best_drop:
            _, group, m, released = best_drop
            self._report_drop(group, m, released, mag)
            return True
        book.event(Level.WARN if m_eq > 2 * book.p.detect_mass_kg else Level.OK,
                   f"unexplained disturbance step of {mag:.3f} N m (like {grams(m_eq)} at "
                   f"azimuth {round(math.degrees(az)) % 360} deg, nearest slot {nearest}, not "
                   "magnetised or not matching a held load)")
        return True

    def _attach_candidate(self, mag: float, az: float,
                          tol: float) -> tuple[float, tuple[int, ...], float] | None:
        """(azimuth error, group, mass): the magnetised group without a seen load nearest az."""
        best_attach = None
        for group in self._groups((LoadStatus.NONE, LoadStatus.EXPECTED, LoadStatus.DROPPED)):
            u = self._unit_torque(group)
            err = abs(wrap_angle(math.atan2(-u[0], -u[1]) - az))
            if err <= tol and (best_attach is None or err < best_attach[0]):
                best_attach = (err, group, mag / float(np.hypot(*u)))
        return best_attach

    def _drop_candidate(self, d: np.ndarray, mag: float,
                        tol: float) -> tuple[float, tuple[int, ...], float, bool] | None:
        """(score, group, mass, released): the known load whose torque the step cancels best."""
        book = self.book
        best_drop = None
        cands = [(g, book.slot(g[0]).known_mass_kg(), False)
                 for g in self._groups((LoadStatus.ATTACHED, LoadStatus.EXPECTED))]
        cands += [(g, m, True) for _, g, m in book.recent_releases if m > 0]
        for group, m, released in cands:
            if m <= 0:
                continue
            expect = -load_torque_frd(m, group, book.geometry, book.g)[:2]
            err = abs(wrap_angle(math.atan2(expect[1], expect[0]) - math.atan2(d[1], d[0])))
            ratio = mag / float(np.hypot(*expect))
            if err <= tol and abs(ratio - 1.0) <= book.p.drop_mass_tolerance:
                score = err + abs(ratio - 1.0)
                if best_drop is None or score < best_drop[0]:
                    best_drop = (score, group, m, released)
        return best_drop

    def _report_attach(self, group: tuple[int, ...], m: float, step: TorqueStep,
                       az: float) -> None:
        book = self.book
        dm = step.mass_change_kg
        for k in group:
            s = book.slot(k)
            s.estimated_mass_kg = m
            s.load = LoadStatus.ATTACHED
            book.warnings.pop(k, None)
        self._refine = (group, None, step.t_s)  # the level before is filled in by on_eso
        where = f"slot {group[0]}" if len(group) == 1 else f"slots {group[0]} and {group[1]}"
        text = (f"load attached on {where}: ESO sees {grams(m)} at azimuth "
                f"{round(math.degrees(az)) % 360} deg")
        s = book.slot(group[0])
        level = Level.OK
        if s.declared_mass_kg > 0:
            text += f" (declared {grams(s.declared_mass_kg)})"
            if abs(m - s.declared_mass_kg) > book.p.mass_mismatch_fraction * s.declared_mass_kg:
                level = Level.WARN
                text += ": estimate and declaration disagree"
        if math.isfinite(dm):
            text += f"; altitude ESO mass change {grams(dm)}"
        cap = B.capacity_kg(book, len(group))
        if m > cap:
            level = Level.WARN
            text += f"; ABOVE the {grams(cap)} hold capacity by {grams(m - cap)}"
        if not s.declared_mass_kg > 0:
            used = B.authority_used(book, B.load_torque(book))
            if used > book.p.max_vane_authority_fraction:
                level = Level.WARN
                text += (f"; the loads now use {used * 100:.0f} % of the vane authority (limit "
                         f"{book.p.max_vane_authority_fraction * 100:.0f} %)")
        book.event(level, text)

    def _report_drop(self, group: tuple[int, ...], m: float, released: bool, mag: float) -> None:
        book = self.book
        where = f"slot {group[0]}" if len(group) == 1 else f"slots {group[0]} and {group[1]}"
        if released:
            book.recent_releases = [r for r in book.recent_releases if r[1] != group]
            book.event(Level.OK, f"ESO confirms the released {grams(m)} load left {where}")
            return
        for k in group:
            s = book.slot(k)
            s.load = LoadStatus.DROPPED
            book.warnings[k] = f"slot {k}: load dropped while the magnet is on"
        book.event(Level.WARN, f"UNEXPECTED DROP on {where}: the {grams(m)} load's torque "
                   f"vanished ({mag:.3f} N m) while the magnet is on; magnet kept on")

    def estimated_disturbance_mass_kg(self) -> float:
        """Payload mass seen by the ESOs: the altitude ESO's total minus the vehicle when it is
        active; else the sum of the per-slot torque-step estimates (NaN when there is none)."""
        if math.isfinite(self.altitude_payload_kg):
            return self.altitude_payload_kg
        seen = {}
        for s in self.book.slots:
            if s.on and s.load == LoadStatus.ATTACHED and math.isfinite(s.estimated_mass_kg):
                key = tuple(sorted((s.number, s.paired_slot))) if s.paired_slot else (s.number,)
                seen[key] = s.estimated_mass_kg
        return float(sum(seen.values())) if seen else math.nan
