"""What the MAVLink link reports and keeps: the per-slot magnet command states, the events
for the node (:class:`LinkEvent`), the status snapshot for BoardStatus and diagnostics
(:class:`LinkStatus`) and a command waiting for its COMMAND_ACK (:class:`PendingCommand`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .maps import RcSample

#: Slot command states reported by :meth:`MavlinkLink.magnet_states` (mirrors SlotState.MAGNET_*
#: only in spirit: the slot manager owns slot states, the link reports the command outcome).
SLOT_UNKNOWN = "unknown"      # neither commanded nor reported yet
SLOT_CONFIRMED = "confirmed"  # the board acknowledged (or reports) the desired duty
SLOT_PENDING = "pending"      # a command for this slot is queued or in flight
SLOT_FAULT = "fault"          # the board did not confirm after the retries, or refused


@dataclass(frozen=True)
class LinkEvent:
    """Something the node should log or publish: kind is 'statustext', 'rc', 'link',
    'command', 'magnet_fault', 'transport'."""

    kind: str
    text: str = ""
    severity: int = 6
    rc: RcSample | None = None
    data: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LinkStatus:
    """Snapshot for BoardStatus / diagnostics."""

    link_up: bool
    transport_open: bool
    armed: bool | None
    battery_voltage: float
    battery_current: float
    battery_remaining: float
    rtt_s: float
    heartbeat_age_s: float
    received: int
    dropped: int
    bad_frames: int
    signature_rejected: int
    command_retries: int
    command_failures: int
    actuator_frames_sent: int
    actuator_frames_skipped: int
    signing: bool
    board_system_id: int
    magnet_duty_reported: tuple[float, ...]
    magnet_states: tuple[str, ...]
    attitude: tuple[float, ...]
    reconnects: int


@dataclass
class PendingCommand:
    """A COMMAND_LONG in flight: what was sent, when, and its retransmission count."""

    command: int
    params: tuple[float, ...]
    tag: Any
    first_sent: float
    last_sent: float
    confirmation: int = 0
