"""A stand-in for the Ductopus flight board (STM32) that speaks the same MAVLink 2 as the real one.

The ``sim`` node (board.mode = 'mavlink') owns one :class:`BoardStandin`, calls :meth:`poll` every
physics step to get what the board would drive (rotor speeds, vane angles, magnet duties, armed)
and :meth:`send_telemetry` to report back. Tests and ``ductopus_ros.bench.mavlink`` drive it
directly, without the sim. What it does is what the real firmware must do (docs/real-vehicle.md,
"what the flight-board firmware must implement"):

* HEARTBEAT at 1 Hz (MAV_TYPE_COAXIAL, armed flag in base_mode); SYS_STATUS (battery), ATTITUDE,
  SERVO_OUTPUT_RAW (rotors on 1-2, vanes on 3-6, magnets on their channels) at fixed rates.
* SET_ACTUATOR_CONTROL_TARGET addressed to it (and to the configured actuator group) is applied at
  once through :class:`~ductopus_ros.core.mavlink.maps.ActuatorMap`; rotors spin only while armed.
* Watchdog: armed and no actuator target for ``watchdog_timeout_s`` -> rotors to zero, vanes
  neutral, disarmed (re-arming needs a new COMPONENT_ARM_DISARM), STATUSTEXT warning.
* COMMAND_LONG DO_SET_SERVO / DO_SET_RELAY on a magnet channel -> magnet duty, ACK ACCEPTED
  (a retry with a higher ``confirmation`` is applied again and ACKed again: idempotent);
  COMPONENT_ARM_DISARM -> armed state, ACK; unknown channel -> DENIED; other commands UNSUPPORTED.
* Magnets keep their duty when the link dies: no timeout ever touches them.
* TIMESYNC requests are answered; ATT_POS_MOCAP is kept (``mocap``) for a board-side estimator.
* Signing: with a key every frame out is signed; with ``require_signing`` unsigned or wrongly
  signed frames are rejected and counted (``signature_rejected``); garbage is counted
  (``bad_frames``) and never stops the board.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")  # pymavlink reads it on import: the E402 imports below

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from ..mavlink.commands import FORCE_DISARM_MAGIC  # noqa: E402
from ..mavlink.framing import FRAME_BAD, FRAME_SIGNATURE, classify_frame, drain, sequence_gap  # noqa: E402
from ..mavlink.maps import UINT16_MAX, MavlinkMaps  # noqa: E402


@dataclass(frozen=True)
class BoardInputs:
    """What the board drives after a :meth:`BoardStandin.poll`."""

    rotor_speed_rad_s: np.ndarray | None  # (2,) rad/s; None before the first actuator target
    vane_angle: np.ndarray | None         # (4,) vane units; None before the first actuator target
    magnet_duty: np.ndarray               # (8,) 0..1, kept as they are when the link dies
    armed: bool
    watchdog_tripped: bool                # no actuator target for watchdog_timeout_s: rotors off
    actuator_time_usec: int = 0           # time_usec of the last applied actuator target
    actuator_frames: int = 0              # actuator targets applied so far
    mocap: tuple | None = None            # (time_usec, q_wxyz, (x, y, z) NED) of ATT_POS_MOCAP


@dataclass(frozen=True)
class TelemetryRates:
    heartbeat_hz: float = 1.0
    sys_status_hz: float = 5.0
    attitude_hz: float = 50.0
    servo_output_hz: float = 10.0


class BoardStandin:
    """The simulated flight board: one pymavlink connection, non-blocking, driven by the caller."""

    def __init__(self, connection: str, *, system_id: int = 1, component_id: int = 1,
                 watchdog_timeout_s: float = 0.2, signing_key: bytes | None = None,
                 require_signing: bool = False, maps: MavlinkMaps | None = None,
                 slots: int = 8, baud: int = 921600, require_arm: bool = True,
                 rates: TelemetryRates = TelemetryRates(), signing_link_id: int = 1,
                 on_actuator: Callable[[int, np.ndarray, np.ndarray], None] | None = None) -> None:
        if watchdog_timeout_s <= 0 or not math.isfinite(watchdog_timeout_s):
            raise ValueError(f"watchdog_timeout_s = {watchdog_timeout_s}: expected a positive time")
        if require_signing and signing_key is None:
            raise ValueError("require_signing needs a signing_key (32 bytes)")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key has {len(signing_key)} bytes, expected 32")
        self.system_id = system_id
        self.component_id = component_id
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self.maps = maps or MavlinkMaps()
        self.require_arm = require_arm
        self.rates = rates
        self.on_actuator = on_actuator
        self.conn = mavutil.mavlink_connection(connection, baud=baud, source_system=system_id,
                                               source_component=component_id, dialect="common")
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda _m, _id: not require_signing,
                                    link_id=signing_link_id)
        self.signing = signing_key is not None
        self._rotor: np.ndarray | None = None
        self._vane: np.ndarray | None = None
        self._magnet = np.zeros(slots)
        self._armed = False
        self._tripped = False
        self._last_target: float | None = None
        self._armed_at: float | None = None
        self._actuator_time_usec = 0
        self.mocap: tuple | None = None
        # counters
        self.received = 0
        self.dropped = 0
        self.bad_frames = 0
        self.signature_rejected = 0
        self.actuator_frames = 0
        self.commands_acked = 0
        self.magnet_commands = 0
        self.watchdog_trips = 0
        self.tripped_at_s: float | None = None  # poll time at which the watchdog last tripped
        self.last_arm_command: tuple[float, float] | None = None  # (param1, param2) of the last
        self.disarm_forced = False                                # COMPONENT_ARM_DISARM
        self.last_gcs_heartbeat: float | None = None
        self._last_seq: dict[tuple[int, int], int] = {}
        self._next: dict[str, float] = {}
        self._telemetry_next = -math.inf   # wall time the next telemetry message is due
        self._now = 0.0

    # --- addressing ---------------------------------------------------------------------------
    @property
    def local_port(self) -> int:
        """Local UDP/TCP port (bind ``udpin:127.0.0.1:0`` and hand this port to the bridge)."""
        return self.conn.port.getsockname()[1]

    def fileno(self) -> int | None:
        """File descriptor to wait on for incoming frames (select), or None if there is none."""
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    @property
    def last_target_s(self) -> float | None:
        """poll time (now_s) at which the last actuator target was applied."""
        return self._last_target

    def _for_me(self, target_system: int, target_component: int) -> bool:
        return (target_system in (0, self.system_id)
                and target_component in (0, self.component_id))

    # --- input --------------------------------------------------------------------------------
    def poll(self, now_s: float) -> BoardInputs:
        """Read and apply every pending frame; run the watchdog; return what the board drives."""
        self._now = now_s
        try:
            for m in drain(self.conn):
                if m is None:
                    self.bad_frames += 1
                    continue
                self._handle(m, now_s)
        except OSError:
            pass  # a UDP peer went away (ICMP refused); the board just keeps running
        self._watchdog(now_s)
        return self.inputs()

    def inputs(self) -> BoardInputs:
        rotor = None if self._rotor is None else self._rotor.copy()
        vane = None if self._vane is None else self._vane.copy()
        return BoardInputs(rotor, vane, self._magnet.copy(), self._armed, self._tripped,
                           self._actuator_time_usec, self.actuator_frames, self.mocap)

    def _handle(self, m: Any, now: float) -> None:
        kind = classify_frame(m)
        if kind == FRAME_SIGNATURE:
            self.signature_rejected += 1
            return
        if kind == FRAME_BAD:
            self.bad_frames += 1
            return
        self.received += 1
        src = (m.get_srcSystem(), m.get_srcComponent())
        last = self._last_seq.get(src)
        if last is not None:
            self.dropped += sequence_gap(last, m.get_seq())
        self._last_seq[src] = m.get_seq()
        mtype = m.get_type()
        if mtype == "SET_ACTUATOR_CONTROL_TARGET":
            if (self._for_me(m.target_system, m.target_component)
                    and m.group_mlx == self.maps.actuators.actuator_group):
                self._apply_actuators(m, now)
        elif mtype == "COMMAND_LONG":
            if self._for_me(m.target_system, m.target_component):
                self._on_command(m, src, now)
        elif mtype == "TIMESYNC":
            if m.tc1 == 0:
                self._send(mav.MAVLink_timesync_message(int(now * 1e9) or 1, m.ts1))
        elif mtype == "ATT_POS_MOCAP":
            self.mocap = (m.time_usec, tuple(m.q), (m.x, m.y, m.z))
        elif mtype == "HEARTBEAT":
            self.last_gcs_heartbeat = now

    def _apply_actuators(self, m: Any, now: float) -> None:
        a = self.maps.actuators
        self._last_target = now
        self._actuator_time_usec = int(m.time_usec)
        self.actuator_frames += 1
        self._vane = a.vane_angle(m.controls)
        if self._armed or not self.require_arm:
            self._rotor = a.rotor_speed(m.controls)
            self._tripped = False
        else:
            self._rotor = np.zeros(2)
        if self.on_actuator is not None:
            self.on_actuator(self._actuator_time_usec, self._rotor, self._vane)

    def _on_command(self, m: Any, src: tuple[int, int], now: float) -> None:
        cmd = m.command
        result = mav.MAV_RESULT_UNSUPPORTED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self.last_arm_command = (m.param1, m.param2)
            self.disarm_forced = m.param1 == 0.0 and m.param2 == FORCE_DISARM_MAGIC
            if m.param1 == 1.0:
                self._armed = True
                self._armed_at = now
                self._tripped = False
                result = mav.MAV_RESULT_ACCEPTED
            elif m.param1 == 0.0:
                self._disarm()
                result = mav.MAV_RESULT_ACCEPTED
            else:
                result = mav.MAV_RESULT_DENIED
        elif cmd in (mav.MAV_CMD_DO_SET_SERVO, mav.MAV_CMD_DO_SET_RELAY):
            hit = self.maps.magnets.decode_command(cmd, m.param1, m.param2)
            if hit is None or hit[0] >= len(self._magnet):
                result = mav.MAV_RESULT_DENIED
            else:
                self._magnet[hit[0]] = hit[1]
                self.magnet_commands += 1
                result = mav.MAV_RESULT_ACCEPTED
        self.commands_acked += 1
        self._send(mav.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1]))

    def _disarm(self) -> None:
        self._armed = False
        self._armed_at = None
        if self._rotor is not None:
            self._rotor = np.zeros(2)

    def _watchdog(self, now: float) -> None:
        if not self._armed:
            return
        ref = max(t for t in (self._last_target, self._armed_at) if t is not None)
        if now - ref > self.watchdog_timeout_s:
            self._tripped = True
            self.watchdog_trips += 1
            self.tripped_at_s = now
            self._disarm()
            self._vane = np.array(self.maps.actuators.vane_trim, dtype=float)
            self.statustext(f"actuator watchdog: no target for {self.watchdog_timeout_s:g} s, "
                            "rotors stopped and disarmed; magnets unchanged",
                            mav.MAV_SEVERITY_CRITICAL)

    # --- output -------------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        try:
            self.conn.mav.send(msg)
        except OSError:
            pass  # nobody listening (yet): telemetry is best effort

    def _due(self, name: str, rate_hz: float, now: float) -> bool:
        if rate_hz <= 0:
            return False
        if now >= self._next.get(name, -math.inf):
            nxt = self._next.get(name, now) + 1.0 / rate_hz
            self._next[name] = nxt if nxt > now else now + 1.0 / rate_hz
            return True
        return False

    def telemetry_due(self, wall_s: float | None = None) -> bool:
        """True if :meth:`send_telemetry` would send something now (wall clock, monotonic): the
        caller can skip gathering its arguments on the other steps."""
        return (time.monotonic() if wall_s is None else wall_s) >= self._telemetry_next

    def send_telemetry(self, now_s: float, *, roll: float, pitch: float, yaw: float,
                       rates_frd: Sequence[float], battery_voltage: float, battery_current: float,
                       magnet_duty: Sequence[float], armed: bool,
                       battery_remaining: float = math.nan) -> None:
        """Send whatever telemetry is due (HEARTBEAT 1 Hz, SYS_STATUS, ATTITUDE, SERVO_OUTPUT_RAW).

        ``now_s`` (the caller's clock, sim time in the sim) stamps the messages; the rates are kept
        on the wall clock, as a real board's are, so the companion's link timeouts hold also when
        the simulation runs slower or faster than real time (lockstep)."""
        wall = time.monotonic()
        if self._due("heartbeat", self.rates.heartbeat_hz, wall):
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            self._send(mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_COAXIAL, mav.MAV_AUTOPILOT_GENERIC, base, 0,
                mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY, 3))
        if self._due("sys_status", self.rates.sys_status_hz, wall):
            mv = UINT16_MAX if not math.isfinite(battery_voltage) else int(
                max(0, min(65534, round(battery_voltage * 1000))))
            ca = -1 if not math.isfinite(battery_current) else int(
                max(-32768, min(32767, round(battery_current * 100))))
            rem = -1 if not math.isfinite(battery_remaining) else int(
                max(0, min(100, round(battery_remaining * 100))))
            self._send(mav.MAVLink_sys_status_message(0, 0, 0, 0, mv, ca, rem, 0, 0, 0, 0, 0, 0))
        if self._due("attitude", self.rates.attitude_hz, wall):
            r = [float(v) for v in rates_frd]
            self._send(mav.MAVLink_attitude_message(int(now_s * 1000) & 0xFFFFFFFF, float(roll),
                                                    float(pitch), float(yaw), r[0], r[1], r[2]))
        if self._due("servo", self.rates.servo_output_hz, wall):
            self._send(self._servo_output(now_s, magnet_duty))
        r = self.rates
        self._telemetry_next = min(
            (self._next.get(name, -math.inf) for name, hz in (
                ("heartbeat", r.heartbeat_hz), ("sys_status", r.sys_status_hz),
                ("attitude", r.attitude_hz), ("servo", r.servo_output_hz)) if hz > 0),
            default=math.inf)

    def _servo_output(self, now_s: float, magnet_duty: Sequence[float]) -> Any:
        raw = [UINT16_MAX] * 16
        a = self.maps.actuators
        m = self.maps.magnets
        rotor = self._rotor if self._rotor is not None else np.zeros(2)
        for i in range(2):
            c = 0.0 if rotor[i] <= 0 else (rotor[i] / a.rotor_speed_full_rad_s) ** (1.0 / a.rotor_exponent)
            raw[i] = int(round(1000 + 1000 * min(1.0, c)))
        vane = self._vane if self._vane is not None else np.array(a.vane_trim)
        for i in range(4):
            c = a.vane_sign[i] * (vane[i] - a.vane_trim[i]) / a.vane_full_scale
            raw[2 + i] = int(round(1500 + 500 * max(-1.0, min(1.0, c))))
        for i, ch in enumerate(m.servo_channels[: len(magnet_duty)]):
            raw[ch - 1] = m.pwm_for(float(magnet_duty[i]))
        return mav.MAVLink_servo_output_raw_message(int(now_s * 1e6) & 0xFFFFFFFF, 0, *raw)

    def send_rc_channels(self, now_s: float, pwm_us: Sequence[int], rssi: int = 255) -> None:
        """RC_CHANNELS from the board's receiver (pulse widths in us, channel 1 first)."""
        raw = [int(v) for v in pwm_us][:18]
        count = len(raw)
        raw += [UINT16_MAX] * (18 - count)
        self._send(mav.MAVLink_rc_channels_message(int(now_s * 1000) & 0xFFFFFFFF, count, *raw,
                                                   rssi))

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self._send(mav.MAVLink_statustext_message(severity, text.encode("utf-8")[:50]))

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


__all__ = ["BoardInputs", "BoardStandin", "TelemetryRates", "FORCE_DISARM_MAGIC"]
