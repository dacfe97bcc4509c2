"""The companion-computer side of the MAVLink 2 link to the flight board, without ROS.

:class:`MavlinkLink` owns one pymavlink connection (serial, UDP or TCP from a pymavlink connection
string) and does everything the ``mavlink_bridge`` node needs except the ROS wiring:

* link health: HEARTBEAT every ``heartbeat_period_s``; the board is *up* while its heartbeats
  arrive within ``link_timeout_s``; TIMESYNC requests (and COMMAND_LONG/ACK pairs) measure the
  round-trip time; counters for frames received, dropped (per-sender sequence gaps), bad frames
  (CRC, garbage, MAVLink 1, unknown ids) and signature rejections; the transport is reopened
  every ``reconnect_period_s`` after it failed (a serial device unplugged and plugged back);
  UDP needs no reopening, the link is up again as soon as heartbeats resume.
* actuators out: one SET_ACTUATOR_CONTROL_TARGET per call, sent at once and never queued
  (latest wins: nothing is buffered while the transport is down or a serial line is backed up).
* magnets out (paper Sec. II: magnets switched through PWM-driven relays): per-slot duty changes
  become COMMAND_LONG (DO_SET_SERVO or DO_SET_RELAY, see ``mavlink_maps``); one magnet command is
  in flight at a time (a COMMAND_ACK names only the command id, so this is what keeps an ACK
  attributable to its slot), retried with an incremented ``confirmation`` after
  ``command_timeout_s``, given up after ``command_retries`` retries and the slot reported FAULT.
  A slot's commands are never reordered; a newer duty for a busy slot replaces its pending one.
  On start the link waits (up to ``magnet_adopt_wait_s``) for the board's SERVO_OUTPUT_RAW and
  adopts what the board already drives, so a restarted bridge re-sends nothing and releases
  nothing.
* arm/disarm: COMPONENT_ARM_DISARM (force-disarm magic 21196 on emergency stop), with retries.
* mocap: ATT_POS_MOCAP (NED, quaternion w-first, time_usec of the capture).
* telemetry in: HEARTBEAT (armed), SYS_STATUS (battery), ATTITUDE, SERVO_OUTPUT_RAW (magnet
  duties really applied), COMMAND_ACK, STATUSTEXT and RC_CHANNELS (as :class:`LinkEvent`).
* security: MAVLink 2 signing with a 32-byte key file (permissions checked, see
  :func:`load_signing_key`); with ``require_signing`` unsigned or wrongly signed frames are
  rejected and counted.

All methods take ``now`` (monotonic seconds) so the logic is testable with any clock.

Modules of the link: parameters in ``bridge_params``, frame classification in ``framing``,
signing keys in ``signing``, events/status/slot states in ``link_state``, the ACKed commands
(magnets, arm/disarm) in ``commands`` (a mixin of :class:`MavlinkLink`); the transport, the
telemetry handlers, the timers and the status stay here.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink: MAVLink 2 framing (before importing it)

import math
from typing import Any, Callable, Sequence

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from .bridge_params import LinkParams  # noqa: E402
from .commands import BoardCommands  # noqa: E402
from .framing import FRAME_BAD, FRAME_SIGNATURE, classify_frame, drain, sequence_gap  # noqa: E402
from .link_state import SLOT_FAULT, SLOT_PENDING, SLOT_UNKNOWN, LinkEvent, LinkStatus, PendingCommand  # noqa: E402
from .maps import UINT16_MAX, MavlinkMaps  # noqa: E402
from .signing import SigningKeyError, load_signing_key  # noqa: E402


class MavlinkLink(BoardCommands):
    """The bridge's MAVLink logic over one pymavlink connection (see the module docstring)."""

    def __init__(self, params: LinkParams, maps: MavlinkMaps | None = None, *,
                 signing_key: bytes | None = None, slots: int = 8,
                 connection_factory: Callable[..., Any] | None = None) -> None:
        self.p = params
        self.maps = maps or MavlinkMaps()
        if signing_key is None and params.signing_key_file:
            signing_key = load_signing_key(params.signing_key_file)
        if signing_key is not None and len(signing_key) != 32:
            raise SigningKeyError(f"signing key has {len(signing_key)} bytes, expected 32")
        if params.require_signing and signing_key is None:
            raise SigningKeyError("require_signing is set but no signing key was given")
        self.signing_key = signing_key
        self._factory = connection_factory or mavutil.mavlink_connection
        self.conn: Any = None
        self.slots = slots
        # counters
        self.received = 0
        self.dropped = 0
        self.bad_frames = 0
        self.signature_rejected = 0
        self.command_retries = 0
        self.command_failures = 0
        self.actuator_frames_sent = 0
        self.actuator_frames_skipped = 0
        self.reconnects = 0
        # board telemetry
        self.armed: bool | None = None
        self.battery_voltage = math.nan
        self.battery_current = math.nan
        self.battery_remaining = math.nan
        self.attitude = (math.nan,) * 6
        self.magnet_duty_reported = np.full(slots, math.nan)
        self.rtt_s = math.nan
        self.board_system_id = 0
        self._last_heartbeat: float | None = None
        self._last_board_frame = -math.inf
        self._link_up = False
        self._link_up_since: float | None = None
        self._last_seq: dict[tuple[int, int], int] = {}
        self._have_servo_report = False
        # timers
        self._next_heartbeat = -math.inf
        self._next_timesync = -math.inf
        self._next_reconnect = -math.inf
        self._timesync_sent: dict[int, float] = {}
        # commands: one in flight per command id (COMMAND_ACK only names the command)
        self._inflight: dict[int, PendingCommand] = {}
        self._desired: list[float | None] = [None] * slots    # what the slot manager wants
        self._confirmed: list[float | None] = [None] * slots  # what the board confirmed/reports
        self._slot_state = [SLOT_UNKNOWN] * slots
        self._next_slot = 0
        self._acked_at = [-math.inf] * slots
        self._events: list[LinkEvent] = []

    # --- transport ----------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.conn is not None

    def open(self, now: float) -> bool:
        """(Re)open the transport; on failure schedule the next attempt. True when open."""
        if self.conn is not None:
            return True
        try:
            conn = self._factory(self.p.connection, baud=self.p.baud,
                                 source_system=self.p.system_id,
                                 source_component=self.p.component_id,
                                 autoreconnect=False, retries=0, dialect="common")
        except Exception as exc:  # serial.SerialException, OSError, socket errors, ValueError
            self._next_reconnect = now + self.p.reconnect_period_s
            self._event("transport", f"cannot open {self.p.connection}: {exc}", severity=4)
            return False
        conn.mav.robust_parsing = True
        if self.signing_key is not None:
            require = self.p.require_signing
            conn.setup_signing(self.signing_key, sign_outgoing=True,
                               allow_unsigned_callback=(lambda _mav, _msgid: not require),
                               link_id=self.p.signing_link_id)
        self.conn = conn
        self.reconnects += 1
        self._next_heartbeat = now
        self._event("transport", f"opened {self.p.connection}", severity=6)
        return True

    def _transport_failed(self, now: float, exc: BaseException | str) -> None:
        self._event("transport", f"{self.p.connection} failed: {exc}; reopening every "
                    f"{self.p.reconnect_period_s:g} s", severity=3)
        try:
            self.conn.close()
        except Exception:
            pass
        self.conn = None
        self._next_reconnect = now + self.p.reconnect_period_s

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None

    @property
    def local_port(self) -> int | None:
        """UDP/TCP: the local port of the socket (handy for tests)."""
        port = getattr(self.conn, "port", None)
        try:
            return port.getsockname()[1]
        except Exception:
            return None

    def _send(self, msg: Any, now: float) -> bool:
        if self.conn is None:
            return False
        try:
            self.conn.mav.send(msg)
        except Exception as exc:  # OSError, serial errors
            self._transport_failed(now, exc)
            return False
        if getattr(self.conn, "portdead", False):
            self._transport_failed(now, "serial device is gone")
            return False
        return True

    # --- outgoing -----------------------------------------------------------------------------
    def send_actuators(self, rotor_speed_rad_s: Sequence[float], vane_angle: Sequence[float],
                       time_usec: int, now: float) -> bool:
        """One SET_ACTUATOR_CONTROL_TARGET, now. False (counted as skipped) if it cannot go out."""
        if self.conn is None or self._serial_backlogged():
            self.actuator_frames_skipped += 1
            return False
        msg = mav.MAVLink_set_actuator_control_target_message(
            max(0, int(time_usec)), self.maps.actuators.actuator_group, self.p.target_system,
            self.p.target_component, self.maps.actuators.controls(rotor_speed_rad_s, vane_angle))
        if self._send(msg, now):
            self.actuator_frames_sent += 1
            return True
        self.actuator_frames_skipped += 1
        return False

    def _serial_backlogged(self) -> bool:
        port = getattr(self.conn, "port", None)
        waiting = getattr(port, "out_waiting", None)
        try:
            return waiting is not None and int(waiting) > self.p.serial_backlog_bytes
        except (TypeError, ValueError, OSError):
            return False

    def send_zero_rotors(self, time_usec: int, now: float) -> bool:
        """Rotors to zero and vanes neutral (disarm / emergency stop)."""
        return self.send_actuators((0.0, 0.0), self.maps.actuators.vane_trim, time_usec, now)

    def send_mocap(self, time_usec: int, q_ned_frd_wxyz: Sequence[float],
                   position_ned_m: Sequence[float], now: float) -> bool:
        """ATT_POS_MOCAP: quaternion w, x, y, z (FRD -> NED), NED position, capture time."""
        q = [float(v) for v in q_ned_frd_wxyz]
        pos = [float(v) for v in position_ned_m]
        if not all(math.isfinite(v) for v in q + pos):
            return False
        cov = [math.nan] + [0.0] * 20  # first element NaN: covariance unknown (MAVLink convention)
        msg = mav.MAVLink_att_pos_mocap_message(max(0, int(time_usec)), q, pos[0], pos[1], pos[2],
                                                cov)
        return self._send(msg, now)

    # --- incoming -----------------------------------------------------------------------------
    def poll(self, now: float) -> list[LinkEvent]:
        """Read every pending frame, run the timers; return the events since the last poll."""
        if self.conn is None and now >= self._next_reconnect:
            self.open(now)
        if self.conn is not None:
            self._read_all(now)
        self._timers(now)
        events, self._events = self._events, []
        return events

    def _read_all(self, now: float) -> None:
        try:
            for m in drain(self.conn):
                if m is None:
                    self.bad_frames += 1
                    continue
                self._handle(m, now)
                if self.conn is None:
                    return
        except Exception as exc:  # the transport failed (serial unplugged, TCP reset)
            self._transport_failed(now, exc)

    def _handle(self, m: Any, now: float) -> None:
        kind = classify_frame(m)
        if kind == FRAME_SIGNATURE:
            self.signature_rejected += 1
            return
        if kind == FRAME_BAD:
            self.bad_frames += 1
            return
        mtype = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == (self.p.system_id, self.p.component_id):
            return  # our own frame echoed back (broadcast set-ups)
        self.received += 1
        last = self._last_seq.get(src)
        if last is not None:
            self.dropped += sequence_gap(last, m.get_seq())
        self._last_seq[src] = m.get_seq()
        if mtype == "TIMESYNC":
            self._on_timesync(m, now)
            return
        if src[0] != self.p.target_system or (self.p.target_component
                                              and src[1] != self.p.target_component):
            return  # another system on the network: counted, not obeyed
        self._last_board_frame = now
        handler = _HANDLERS.get(mtype)
        if handler is not None:
            handler(self, m, now)

    def _on_heartbeat(self, m: Any, now: float) -> None:
        self._last_heartbeat = now
        self.board_system_id = m.get_srcSystem()
        self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def _on_sys_status(self, m: Any, now: float) -> None:
        self.battery_voltage = math.nan if m.voltage_battery == UINT16_MAX else m.voltage_battery / 1000.0
        self.battery_current = math.nan if m.current_battery == -1 else m.current_battery / 100.0
        self.battery_remaining = math.nan if m.battery_remaining < 0 else m.battery_remaining / 100.0

    def _on_attitude(self, m: Any, now: float) -> None:
        self.attitude = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)

    def _on_statustext(self, m: Any, now: float) -> None:
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        self._event("statustext", text, severity=int(m.severity))

    def _on_rc_channels(self, m: Any, now: float) -> None:
        raw = [getattr(m, f"chan{i}_raw") for i in range(1, 19)]
        sample = self.maps.rc.joy(m.chancount, raw)
        self._events.append(LinkEvent("rc", rc=sample, data={"rssi": m.rssi,
                                                              "time_boot_ms": m.time_boot_ms}))

    def _on_timesync(self, m: Any, now: float) -> None:
        if m.tc1 == 0:  # a request from the board: answer with our clock, mirror ts1
            self._send(mav.MAVLink_timesync_message(int(now * 1e9), m.ts1), now)
            return
        sent = self._timesync_sent.pop(m.ts1, None)
        if sent is not None:
            self.rtt_s = now - sent

    # --- timers -------------------------------------------------------------------------------
    def _timers(self, now: float) -> None:
        if self.conn is not None and now >= self._next_heartbeat:
            self._next_heartbeat = now + self.p.heartbeat_period_s
            self._send(mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                mav.MAV_STATE_ACTIVE, 3), now)
        if (self.conn is not None and self.p.timesync_period_s > 0 and self._link_up
                and now >= self._next_timesync):
            self._next_timesync = now + self.p.timesync_period_s
            ts1 = int(now * 1e9)
            self._timesync_sent = {k: v for k, v in self._timesync_sent.items() if now - v < 5.0}
            self._timesync_sent[ts1] = now
            self._send(mav.MAVLink_timesync_message(0, ts1), now)
        up = (self._last_heartbeat is not None
              and now - self._last_heartbeat < self.p.heartbeat_timeout_s
              and now - self._last_board_frame < self.p.link_timeout_s)
        if up != self._link_up:
            self._link_up = up
            self._link_up_since = now if up else None
            self._event("link", "board link up" if up else
                        "board link lost (no board frame for "
                        f"{self.p.link_timeout_s:g} s or no heartbeat for {self.p.heartbeat_timeout_s:g} s)",
                        severity=6 if up else 3, data={"up": up})
            if up:
                self._have_servo_report = False
                for i in range(self.slots):  # faults from the outage get another chance
                    if self._slot_state[i] == SLOT_FAULT:
                        self._slot_state[i] = SLOT_PENDING
        for cmd, pend in list(self._inflight.items()):
            if now - pend.last_sent < self.p.command_timeout_s:
                continue
            if pend.confirmation >= self.p.command_retries:
                del self._inflight[cmd]
                if pend.tag[0] == "magnet":
                    self._fault_slot(pend.tag[1], f"no COMMAND_ACK after {pend.confirmation + 1} tries")
                else:
                    self.command_failures += 1
                    self._event("command", f"{'arm' if pend.tag[1] else 'disarm'}: no COMMAND_ACK "
                                f"after {pend.confirmation + 1} tries", severity=3)
                continue
            pend.confirmation += 1
            self.command_retries += 1
            self._send_command(pend, now)
        self._pump_magnets(now)

    def _event(self, kind: str, text: str, severity: int = 6, data: dict | None = None) -> None:
        self._events.append(LinkEvent(kind, text=text, severity=severity, data=data or {}))

    # --- status -------------------------------------------------------------------------------
    def magnet_states(self) -> tuple[str, ...]:
        return tuple(self._slot_state)

    def status(self, now: float) -> LinkStatus:
        age = math.inf if self._last_heartbeat is None else now - self._last_heartbeat
        return LinkStatus(
            link_up=self._link_up, transport_open=self.conn is not None, armed=self.armed,
            battery_voltage=self.battery_voltage, battery_current=self.battery_current,
            battery_remaining=self.battery_remaining, rtt_s=self.rtt_s, heartbeat_age_s=age,
            received=self.received, dropped=self.dropped, bad_frames=self.bad_frames,
            signature_rejected=self.signature_rejected, command_retries=self.command_retries,
            command_failures=self.command_failures, actuator_frames_sent=self.actuator_frames_sent,
            actuator_frames_skipped=self.actuator_frames_skipped,
            signing=self.signing_key is not None, board_system_id=self.board_system_id,
            magnet_duty_reported=tuple(float(v) for v in self.magnet_duty_reported),
            magnet_states=self.magnet_states(), attitude=tuple(self.attitude),
            reconnects=max(0, self.reconnects - 1))


_HANDLERS: dict[str, Callable[[MavlinkLink, Any, float], None]] = {
    "HEARTBEAT": MavlinkLink._on_heartbeat,
    "SYS_STATUS": MavlinkLink._on_sys_status,
    "ATTITUDE": MavlinkLink._on_attitude,
    "SERVO_OUTPUT_RAW": MavlinkLink._on_servo_output_raw,
    "COMMAND_ACK": MavlinkLink._on_command_ack,
    "STATUSTEXT": MavlinkLink._on_statustext,
    "RC_CHANNELS": MavlinkLink._on_rc_channels,
}
