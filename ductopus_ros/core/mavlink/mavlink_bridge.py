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
"""
from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")  # pymavlink: MAVLink 2 framing (before importing it)

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from ..util.params import ParameterError, spec  # noqa: E402
from .maps import UINT16_MAX, MavlinkMaps, RcSample  # noqa: E402

#: COMPONENT_ARM_DISARM param2 that forces a disarm even in flight (PX4 and ArduPilot convention).
FORCE_DISARM_MAGIC = 21196.0
#: pymavlink's reason text for a frame whose signature check failed.
_INVALID_SIGNATURE = "Invalid signature"
_CONNECTION_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "/", "COM")

#: Slot command states reported by :meth:`MavlinkLink.magnet_states` (mirrors SlotState.MAGNET_*
#: only in spirit: the slot manager owns slot states, the link reports the command outcome).
SLOT_UNKNOWN = "unknown"      # neither commanded nor reported yet
SLOT_CONFIRMED = "confirmed"  # the board acknowledged (or reports) the desired duty
SLOT_PENDING = "pending"      # a command for this slot is queued or in flight
SLOT_FAULT = "fault"          # the board did not confirm after the retries, or refused


class SigningKeyError(ValueError):
    """The signing key file is missing, unreadable, too open, or not 32 bytes."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key from ``path``.

    The file holds the raw 32 bytes, or 64 hex digits (optionally with a trailing newline). It
    must be a regular file readable by its owner only (mode 0600 or 0400): a key that other users
    can read is no secret, so it is refused with a message saying how to fix it.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: {exc.strerror}; create it with "
                              f"`head -c 32 /dev/urandom > {p} && chmod 600 {p}`") from exc
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key file {p} has mode {stat.S_IMODE(st.st_mode):04o}: group/other may read "
            f"it; run `chmod 600 {p}`")
    data = p.read_bytes()
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(
        f"signing key file {p} holds {len(data)} bytes: expected 32 raw bytes or 64 hex digits")


FRAME_OK = "ok"
FRAME_BAD = "bad"              # CRC error, garbage, MAVLink 1, unknown message id
FRAME_SIGNATURE = "signature"  # rejected by the signature check (unsigned or wrongly signed)


def classify_frame(m: Any) -> str:
    """What a message from pymavlink's robust parser is: a good MAVLink 2 frame or a reject."""
    mtype = m.get_type()
    if mtype == "BAD_DATA":
        return FRAME_SIGNATURE if getattr(m, "reason", "") == _INVALID_SIGNATURE else FRAME_BAD
    buf = getattr(m, "_msgbuf", None)
    if mtype.startswith("UNKNOWN_") or not buf or buf[0] != mav.PROTOCOL_MARKER_V2:
        return FRAME_BAD  # unknown ids cannot be CRC-checked; MAVLink 1 is not spoken here
    return FRAME_OK


def drain(conn: Any, max_reads: int = 1000):
    """Yield every frame pymavlink can parse from what is waiting on ``conn`` (non-blocking).

    Transport errors propagate (the caller reopens); a parser exception drops the buffer and
    yields None so the caller can count a bad frame.
    """
    tcp = isinstance(conn, mavutil.mavtcp)
    for _ in range(max_reads):
        data = _recv_tcp(conn) if tcp else conn.recv(4096)
        if not data:
            return
        try:
            msgs = conn.mav.parse_buffer(data) or []
        except Exception:  # a corner robust parsing does not cover: drop the buffer
            conn.mav.buf = bytearray()
            conn.mav.buf_index = 0
            yield None
            continue
        yield from msgs


def _recv_tcp(conn: Any) -> bytes:
    """TCP read that reports the peer closing (pymavlink's mavtcp only prints it)."""
    if conn.port is None:
        raise ConnectionError("TCP socket closed")
    try:
        data = conn.port.recv(4096)
    except BlockingIOError:
        return b""
    if not data:
        raise ConnectionError("TCP peer closed the connection")
    return data


def sequence_gap(last_seq: int, seq: int) -> int:
    """Frames missing between two consecutive MAVLink sequence numbers (mod 256)."""
    return (seq - last_seq - 1) & 0xFF


@dataclass(frozen=True)
class LinkParams:
    """Connection and protocol settings of the bridge (parameters ``link.*``)."""

    connection: str = spec(
        "udpout:127.0.0.1:14550", "", "pymavlink connection string: udpin:0.0.0.0:14550, "
        "udpout:HOST:PORT, tcp:HOST:PORT, or a serial device such as /dev/ttyACM0")
    baud: int = spec(921600, "bit/s", "serial baud rate (serial devices only)", lo=1200)
    system_id: int = spec(1, "", "our MAVLink system id (the vehicle's, as a companion computer)",
                          lo=1, hi=255)
    component_id: int = spec(int(mav.MAV_COMP_ID_ONBOARD_COMPUTER), "",
                             "our MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)",
                             lo=1, hi=255)
    target_system: int = spec(1, "", "the flight board's system id", lo=1, hi=255)
    target_component: int = spec(1, "", "the flight board's component id (1 = AUTOPILOT1; 0 = any)",
                                 lo=0, hi=255)
    heartbeat_period_s: float = spec(1.0, "s", "our HEARTBEAT period", lo=0.05, hi=10.0)
    link_timeout_s: float = spec(
        1.0, "s", "board is down when none of its frames came for this long (it streams "
        "ATTITUDE/SERVO_OUTPUT_RAW well above 1 Hz)", lo=0.05, hi=30.0)
    heartbeat_timeout_s: float = spec(
        3.0, "s", "board is down when its HEARTBEAT (1 Hz) stopped for this long, even if other "
        "frames still arrive", lo=0.1, hi=60.0)
    timesync_period_s: float = spec(1.0, "s", "TIMESYNC request period for the round-trip time "
                                    "(0 = off; COMMAND_LONG/ACK round trips still count)",
                                    lo=0.0, hi=60.0)
    command_timeout_s: float = spec(0.1, "s", "COMMAND_ACK wait before a retry", lo=0.005, hi=5.0)
    command_retries: int = spec(5, "", "retransmissions before a command is given up (FAULT)",
                                lo=0, hi=50)
    reconnect_period_s: float = spec(0.5, "s", "retry period to reopen a failed transport",
                                     lo=0.05, hi=30.0)
    magnet_adopt_wait_s: float = spec(
        2.0, "s", "after the link comes up, wait this long for SERVO_OUTPUT_RAW to adopt the "
        "magnet duties the board already drives before sending magnet commands", lo=0.0, hi=30.0)
    signing_key_file: str = spec("", "", "file with the 32-byte MAVLink 2 signing key (mode 0600); "
                                 "empty = no signing")
    require_signing: bool = spec(False, "", "reject (and count) unsigned or wrongly signed frames; "
                                 "refuse to start without a key")
    signing_link_id: int = spec(0, "", "MAVLink 2 signing link id of this link", lo=0, hi=255)
    serial_backlog_bytes: int = spec(
        256, "byte", "serial only: skip an actuator frame (latest wins) while more than this is "
        "still waiting in the output buffer", lo=0)

    def __post_init__(self) -> None:
        if not self.connection.startswith(_CONNECTION_PREFIXES):
            raise ParameterError(
                f"connection = {self.connection!r}: expected a pymavlink connection string "
                f"starting with one of {', '.join(_CONNECTION_PREFIXES)}")
        if self.require_signing and not self.signing_key_file:
            raise ParameterError("require_signing = true but signing_key_file is empty: "
                                 "give the path of a 32-byte key file (mode 0600)")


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
class _Pending:
    command: int
    params: tuple[float, ...]
    tag: Any
    first_sent: float
    last_sent: float
    confirmation: int = 0


class MavlinkLink:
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
        self._inflight: dict[int, _Pending] = {}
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
        pend = _Pending(command, params, tag, now, now)
        self._inflight[command] = pend
        self._send_command(pend, now)

    def _send_command(self, pend: _Pending, now: float) -> None:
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


@dataclass(frozen=True)
class BridgeParams:
    """All parameters of the ``mavlink_bridge`` node (config/mavlink_bridge.yaml)."""

    link: LinkParams = field(default_factory=LinkParams)
    maps: MavlinkMaps = field(default_factory=MavlinkMaps)
    poll_rate_hz: float = spec(100.0, "Hz", "link timers (heartbeat, ACK timeouts, link loss) run "
                               "at least this often; frames are read as soon as they arrive",
                               lo=1.0, hi=2000.0)
    status_rate_hz: float = spec(10.0, "Hz", "board/status publish rate", lo=0.1, hi=200.0)
    mode_poll_rate_hz: float = spec(10.0, "Hz", "the controller's mode (control/eso) is read "
                                    "before every actuator command and at least this often",
                                    lo=1.0, hi=200.0)
    diagnostics_rate_hz: float = spec(1.0, "Hz", "/diagnostics publish rate", lo=0.1, hi=10.0)
    forward_mocap: bool = spec(True, "", "forward mocap/pose as ATT_POS_MOCAP")
    forward_mocap_rate_hz: float = spec(
        30.0, "Hz", "ATT_POS_MOCAP rate: the newest mocap/pose is forwarded this often (a board "
        "estimator wants 30-50 Hz; the pose is not in the control path); 0: every pose",
        lo=0.0, hi=1000.0)
    publish_rc: bool = spec(True, "", "publish RC_CHANNELS as sensor_msgs/Joy on rc/joy")
    rearm_on_restart: bool = spec(
        False, "", "on start-up with the controller ARMED but the board disarmed (its watchdog "
        "tripped while the bridge was away), arm the board again; false = warn and wait for the "
        "operator to disarm and re-arm (safe default: rotors never start by themselves)")


def stamp_to_usec(sec: int, nanosec: int) -> int:
    """builtin_interfaces/Time -> microseconds (MAVLink time_usec)."""
    return int(sec) * 1_000_000 + int(nanosec) // 1000
