"""The slot table the manager's parts share: state records, the event log, switching a slot off.

Owns the per-slot state (:class:`Slot`), the records the manager hands out (:class:`SlotView`,
:class:`StateView`, :class:`Reply`, :class:`Event`, :class:`SlotRecord`), the enums that equal
the interface constants, and :class:`SlotBook`: the slot list plus the manager-wide flags
(adopted, requested, board link), the warnings, the event log with its revision counter and the
releases recent enough for the estimator to confirm. :mod:`.slot_requests`,
:mod:`.adoption`, :mod:`.board` and :mod:`.load_estimator` read and write one ``SlotBook``;
:mod:`.slot_manager` creates it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from ..util.params import VehicleParams
from .slot_params import SlotManagerParams

MAX_SLOTS = 8          # the interfaces carry eight slots (MagnetCommand.duty is float32[8])
ON_THRESHOLD = 0.01    # a reported or commanded duty above this is a magnet switched on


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



def grams(m_kg: float) -> str:
    return f"{m_kg * 1000.0:.1f} g"


class SlotBook:
    """The slots and the manager-wide state every part of the manager reads and writes."""

    def __init__(self, vehicle: VehicleParams, params: SlotManagerParams) -> None:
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
        self.board_link_up: bool | None = None
        self.board_seen = False
        self.recent_releases: list[tuple[float, tuple[int, ...], float]] = []  # (t, slots, mass)
        self.revision = 0                 # bumps on every published change

    def slot(self, k: int) -> Slot:
        return self.slots[k - 1]

    @property
    def count(self) -> int:
        return len(self.slots)

    def event(self, level: Level, text: str, publish: bool = True) -> None:
        self.events.append(Event(level, text))
        if publish:
            self.last_event = text
            self.revision += 1

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    def decide_unknown(self) -> None:
        """The first operator request decides slots nobody reported: they are OFF from now on."""
        self.requested = True
        for s in self.slots:
            s.known = True

    def switch_off(self, s: Slot) -> None:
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
