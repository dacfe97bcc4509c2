"""Commands to the flight board that wait for a COMMAND_ACK: magnet duties per slot
(DO_SET_SERVO or DO_SET_RELAY, one magnet command in flight at a time, adoption of what the board
already drives from SERVO_OUTPUT_RAW) and arm/disarm (COMPONENT_ARM_DISARM), with the ACK
handling. Retries after ``command_timeout_s`` run in the link's timers (``mavlink_bridge``).

:class:`BoardCommands` is a mixin of :class:`~ductopus_ros.core.mavlink.mavlink_bridge.MavlinkLink`:
it holds no state of its own and works on the link's attributes (``p``, ``maps``, ``slots``,
``conn``, ``_inflight``, ``_desired``, ``_confirmed``, ``_slot_state``, ``_acked_at``,
``_next_slot``, ``_link_up``, ``_link_up_since``, ``_have_servo_report``, the counters) and its
``_send`` and ``_event``, all set up in ``MavlinkLink.__init__``.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink: MAVLink 2 framing (before importing it)

import math
from typing import Any, Sequence

from pymavlink.dialects.v20 import common as mav  # noqa: E402

from .link_state import SLOT_CONFIRMED, SLOT_FAULT, SLOT_PENDING, PendingCommand  # noqa: E402

#: COMPONENT_ARM_DISARM param2 that forces a disarm even in flight (PX4 and ArduPilot convention).
FORCE_DISARM_MAGIC = 21196.0


class BoardCommands:
    """Magnet and arm/disarm commands of :class:`MavlinkLink` (see the module docstring)."""

    def set_magnets(self, duty: Sequence[float], now: float) -> None:
        """The slot manager's desired duty per slot; changed slots get a command (in order)."""
        for i in range(min(self.slots, len(duty))):
            d = float(duty[i])
            d = 0.0 if not math.isfinite(d) or d < 0.0 else min(d, 1.0)
            if self._desired[i] is not None and self._same(self._desired[i], d):
                continue
            self._desired[i] = d
            if self._confirmed[i] is not None and self._same(self._confirmed[i], d):
                self._slot_state[i] = SLOT_CONFIRMED
            else:
                self._slot_state[i] = SLOT_PENDING
        self._pump_magnets(now)

    def _same(self, a: float, b: float) -> bool:
        m = self.maps.magnets
        return m.pwm_for(a) == m.pwm_for(b)

    def arm(self, arm: bool, now: float, force: bool = False) -> None:
        """COMPONENT_ARM_DISARM (param2 = 21196 forces a disarm, for emergency stop)."""
        cmd = int(mav.MAV_CMD_COMPONENT_ARM_DISARM)
        params = (1.0 if arm else 0.0, FORCE_DISARM_MAGIC if (force and not arm) else 0.0)
        self._inflight.pop(cmd, None)  # the newest arm/disarm request replaces an unanswered one
        self._command(cmd, params, ("arm", arm), now)

    def _command(self, command: int, params: tuple[float, ...], tag: Any, now: float) -> None:
        pend = PendingCommand(command, params, tag, now, now)
        self._inflight[command] = pend
        self._send_command(pend, now)

    def _send_command(self, pend: PendingCommand, now: float) -> None:
        p = list(pend.params) + [0.0] * (7 - len(pend.params))
        msg = mav.MAVLink_command_long_message(self.p.target_system, self.p.target_component,
                                               pend.command, pend.confirmation, *p)
        pend.last_sent = now
        self._send(msg, now)

    def _magnet_cmd_id(self) -> int:
        return int(mav.MAV_CMD_DO_SET_SERVO if self.maps.magnets.method == "servo"
                   else mav.MAV_CMD_DO_SET_RELAY)

    def _pump_magnets(self, now: float) -> None:
        """Send the next slot's pending duty if no magnet command is in flight."""
        if self.conn is None or self._magnet_cmd_id() in self._inflight or not self._link_up:
            return
        if (not self._have_servo_report and self._link_up_since is not None
                and now - self._link_up_since < self.p.magnet_adopt_wait_s):
            return  # give the board a moment to tell us what it already drives
        for k in range(self.slots):
            i = (self._next_slot + k) % self.slots
            if self._slot_state[i] != SLOT_PENDING or self._desired[i] is None:
                continue
            cmd, p1, p2 = self.maps.magnets.command(i, self._desired[i])
            self._next_slot = (i + 1) % self.slots
            self._command(int(cmd), (p1, p2), ("magnet", i, self._desired[i]), now)
            return

    def _on_servo_output_raw(self, m: Any, now: float) -> None:
        if m.port != 0:
            return
        raw = [getattr(m, f"servo{i}_raw") for i in range(1, 17)]
        duty = self.maps.magnets.reported_duty(raw)
        self.magnet_duty_reported = duty[: self.slots]
        first = not self._have_servo_report
        self._have_servo_report = True
        for i, d in enumerate(self.magnet_duty_reported):
            if not math.isfinite(d):
                continue
            inflight = self._inflight.get(self._magnet_cmd_id())
            if (inflight is not None and inflight.tag[1] == i) or now - self._acked_at[i] < 0.5:
                continue  # the ACK decides (a report may predate the command it confirms)
            self._confirmed[i] = float(d)
            if self._desired[i] is None:
                self._slot_state[i] = SLOT_CONFIRMED  # adopt what the board drives (restart)
            elif self._slot_state[i] != SLOT_FAULT:
                self._slot_state[i] = (SLOT_CONFIRMED if self._same(self._desired[i], d)
                                       else SLOT_PENDING)
        if first:
            self._pump_magnets(now)

    def _on_command_ack(self, m: Any, now: float) -> None:
        pend = self._inflight.get(m.command)
        if pend is None:
            return  # a late duplicate ACK of a retried command
        result = m.result
        if result == mav.MAV_RESULT_IN_PROGRESS:
            pend.last_sent = now  # keep waiting for the final ACK
            return
        if pend.confirmation == 0:
            self.rtt_s = now - pend.first_sent
        if result == mav.MAV_RESULT_TEMPORARILY_REJECTED:
            return  # the timeout will retry it
        del self._inflight[m.command]
        ok = result == mav.MAV_RESULT_ACCEPTED
        name = mav.enums["MAV_RESULT"][result].name if result in mav.enums["MAV_RESULT"] else str(result)
        if pend.tag[0] == "magnet":
            i, d = pend.tag[1], pend.tag[2]
            if ok:
                self._confirmed[i] = d
                self._acked_at[i] = now
                self._slot_state[i] = (SLOT_CONFIRMED if self._same(self._desired[i], d)
                                       else SLOT_PENDING)
            else:
                self._fault_slot(i, f"board answered {name}")
            self._pump_magnets(now)
        else:
            self._event("command", f"{'arm' if pend.tag[1] else 'disarm'}: {name}",
                        severity=6 if ok else 3, data={"command": m.command, "result": result})
            if not ok:
                self.command_failures += 1

    def _fault_slot(self, i: int, why: str) -> None:
        self.command_failures += 1
        self._slot_state[i] = SLOT_FAULT
        self._event("magnet_fault", f"slot {i + 1}: magnet command not confirmed ({why})",
                    severity=3, data={"slot": i + 1})
