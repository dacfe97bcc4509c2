"""Normalisation maps between our SI actuator values and the flight board's MAVLink commands.

Everything the bridge (``core/mavlink/mavlink_bridge.py``) and the board stand-in
(``core/sim/board_standin.py``) must agree on lives here, once, as frozen dataclasses of
ROS parameters (``maps.*`` in
``config/mavlink_bridge.yaml``). The real STM32 firmware must implement the same maps
(docs/real-vehicle.md, "what the flight-board firmware must implement").

SET_ACTUATOR_CONTROL_TARGET (common dialect, id 139): ``controls[8]`` normalised, 0 = neutral.

==========  ====================================================================================
index       meaning
==========  ====================================================================================
0, 1        rotor 1 (upper), rotor 2 (lower) ESC command, 0..1 (single direction motors)
            ``cmd = clip((w / rotor_speed_full_rad_s) ** (1 / rotor_exponent), 0, 1)``;
            rotor_exponent = 1 is linear in speed, 2 linear in thrust (an ESC "throttle")
2 .. 5      vane delta_1 .. delta_4 servo command, -1..+1:
            ``cmd = clip(sign_i * (delta_i - trim_i) / vane_full_scale, -1, 1)``
6, 7        unused, sent as 0
==========  ====================================================================================

Magnets (paper Sec. II: relays driven by PWM signals) go out as COMMAND_LONG, per slot:

* ``servo`` (default): MAV_CMD_DO_SET_SERVO, param1 = output channel of the slot
  (``servo_channels``, default 9..16, the AUX outputs), param2 = pulse width in microseconds,
  ``pwm = pwm_off_us + duty * (pwm_full_us - pwm_off_us)`` rounded to 1 us. The board reports the
  channels back in SERVO_OUTPUT_RAW, which gives the duty actually applied.
* ``relay``: MAV_CMD_DO_SET_RELAY, param1 = relay instance (``relay_instances``, default 0..7),
  param2 = 1 when ``duty >= relay_on_threshold`` else 0. A relay has no hold duty; the board
  still reports the relay on its servo channel (pwm_full_us on, pwm_off_us off).

RC_CHANNELS (id 65) -> sensor_msgs/Joy, default channel map (AETR, mode 2 transmitter):

========  =========  ============================================================================
Joy       channel    value
========  =========  ============================================================================
axes[0]   1          roll stick (aileron), +1 = right
axes[1]   2          pitch stick (elevator), +1 = pulse above centre (set axis_reverse per radio)
axes[2]   3          throttle, -1 = low stick .. +1 = full
axes[3]   4          yaw stick (rudder), +1 = right
buttons   5, 6, 7, 8 1 when the pulse is >= button_threshold_us (arm switch, kill switch, aux)
========  =========  ============================================================================

Axes are ``(pwm - rc_center_us) / rc_half_range_us`` clipped to -1..1, sign-flipped for channels
listed in ``axis_reverse``. A channel the receiver does not deliver (beyond ``chancount`` or
UINT16_MAX) reads 0.0 / not pressed and is reported in ``RcSample.missing``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..util.params import ParameterError, spec

#: MAVLink's "channel not used" marker in RC_CHANNELS / SERVO_OUTPUT_RAW.
UINT16_MAX = 65535


@dataclass(frozen=True)
class ActuatorMap:
    """Rotor speed <-> ESC command and vane angle <-> servo command (SET_ACTUATOR_CONTROL_TARGET)."""

    rotor_speed_full_rad_s: float = spec(
        1400.0, "rad/s", "rotor speed at ESC command 1.0 (default = rotor.speed_max_rad_s)",
        lo=0.0, lo_open=True)
    rotor_exponent: float = spec(
        1.0, "1", "ESC command curve: cmd = (w / w_full)^(1/exponent); 1 linear in speed, "
        "2 linear in thrust", lo=0.5, hi=3.0)
    vane_full_scale: float = spec(
        85.7, "vane unit", "vane deflection at servo command +-1.0 (default = vane.deflection_max)",
        lo=0.0, lo_open=True)
    vane_sign: tuple[float, ...] = spec(
        (1.0, 1.0, 1.0, 1.0), "1", "servo direction per vane delta_1..delta_4 (+1 or -1)",
        length=4, lo=-1.0, hi=1.0)
    vane_trim: tuple[float, ...] = spec(
        (0.0, 0.0, 0.0, 0.0), "vane unit", "vane angle at servo command 0 per vane", length=4,
        lo=-90.0, hi=90.0)
    actuator_group: int = spec(
        0, "", "group_mlx of SET_ACTUATOR_CONTROL_TARGET the board's pass-through mixer reads",
        lo=0, hi=255)

    def __post_init__(self) -> None:
        if any(s not in (-1.0, 1.0) for s in self.vane_sign):
            raise ParameterError(f"vane_sign = {list(self.vane_sign)}: each entry must be +1 or -1")

    # --- bridge side -------------------------------------------------------------------------
    def controls(self, rotor_speed_rad_s, vane_angle) -> list[float]:
        """The 8 normalised controls for one actuator frame. Non-finite inputs read as 0 (safe)."""
        out = [0.0] * 8
        for i in range(2):
            w = float(rotor_speed_rad_s[i])
            if not math.isfinite(w) or w <= 0.0:
                continue
            c = w / self.rotor_speed_full_rad_s
            if self.rotor_exponent != 1.0:
                c = c ** (1.0 / self.rotor_exponent)
            out[i] = 1.0 if c > 1.0 else c
        for i in range(4):
            d = float(vane_angle[i])
            if not math.isfinite(d):
                continue
            c = self.vane_sign[i] * (d - self.vane_trim[i]) / self.vane_full_scale
            out[2 + i] = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)
        return out

    # --- board side ----------------------------------------------------------------------------
    def rotor_speed(self, controls) -> np.ndarray:
        """Rotor speeds (rad/s) from controls[0:2]; NaN / negative commands read as 0 (stopped)."""
        out = np.zeros(2)
        for i in range(2):
            c = float(controls[i])
            if math.isfinite(c) and c > 0.0:
                out[i] = self.rotor_speed_full_rad_s * min(c, 1.0) ** self.rotor_exponent
        return out

    def vane_angle(self, controls) -> np.ndarray:
        """Vane angles (vane units) from controls[2:6]; NaN reads as neutral (trim)."""
        out = np.array(self.vane_trim, dtype=float)
        for i in range(4):
            c = float(controls[2 + i])
            if math.isfinite(c):
                c = max(-1.0, min(1.0, c))
                out[i] = self.vane_trim[i] + self.vane_sign[i] * c * self.vane_full_scale
        return out


@dataclass(frozen=True)
class MagnetMap:
    """Magnet duty 0..1 <-> PWM pulse width / relay state, one output per slot."""

    method: str = spec("servo", "", "how a slot is switched: 'servo' = MAV_CMD_DO_SET_SERVO "
                       "with a PWM width, 'relay' = MAV_CMD_DO_SET_RELAY on/off",
                       choices=("servo", "relay"))
    servo_channels: tuple[int, ...] = spec(
        (9, 10, 11, 12, 13, 14, 15, 16), "", "board output channel (1-based, SERVO_OUTPUT_RAW "
        "servoN_raw) of slots 1..8", length=8, lo=1, hi=16)
    relay_instances: tuple[int, ...] = spec(
        (0, 1, 2, 3, 4, 5, 6, 7), "", "relay instance (DO_SET_RELAY param1) of slots 1..8",
        length=8, lo=0, hi=255)
    pwm_off_us: int = spec(1000, "us", "pulse width at duty 0 (magnet off)", lo=0, hi=3000)
    pwm_full_us: int = spec(2000, "us", "pulse width at duty 1 (full current)", lo=1, hi=3000)
    relay_on_threshold: float = spec(0.05, "1", "relay mode: duty at or above which the relay is on",
                                     lo=0.0, lo_open=True, hi=1.0)

    def __post_init__(self) -> None:
        if self.pwm_full_us == self.pwm_off_us:
            raise ParameterError(
                f"pwm_full_us = pwm_off_us = {self.pwm_off_us}: the duty map needs two distinct widths")
        if len(set(self.servo_channels)) != len(self.servo_channels):
            raise ParameterError(f"servo_channels = {list(self.servo_channels)}: channels must differ")
        if len(set(self.relay_instances)) != len(self.relay_instances):
            raise ParameterError(f"relay_instances = {list(self.relay_instances)}: instances must differ")

    def pwm_for(self, duty: float) -> int:
        """Pulse width (us) for a duty; non-finite or negative duty is off, above 1 is full."""
        d = float(duty)
        d = 0.0 if not math.isfinite(d) or d < 0.0 else min(d, 1.0)
        if self.method == "relay":
            d = 1.0 if d >= self.relay_on_threshold else 0.0
        return int(round(self.pwm_off_us + d * (self.pwm_full_us - self.pwm_off_us)))

    def duty_for_pwm(self, pwm_us: int) -> float:
        """Duty 0..1 from a reported pulse width; 0 or UINT16_MAX (not driven) is NaN."""
        if pwm_us in (0, UINT16_MAX):
            return math.nan
        d = (float(pwm_us) - self.pwm_off_us) / (self.pwm_full_us - self.pwm_off_us)
        return max(0.0, min(1.0, d))

    def command(self, slot_index: int, duty: float) -> tuple[int, float, float]:
        """(MAV_CMD, param1, param2) switching slot ``slot_index`` (0-based) to ``duty``."""
        from pymavlink.dialects.v20 import common as mav

        if self.method == "servo":
            return (mav.MAV_CMD_DO_SET_SERVO, float(self.servo_channels[slot_index]),
                    float(self.pwm_for(duty)))
        on = self.pwm_for(duty) != self.pwm_off_us
        return mav.MAV_CMD_DO_SET_RELAY, float(self.relay_instances[slot_index]), 1.0 if on else 0.0

    def decode_command(self, command: int, param1: float, param2: float) -> tuple[int, float] | None:
        """Board side: (slot index, duty) of a magnet command, or None if it addresses no slot."""
        from pymavlink.dialects.v20 import common as mav

        if not (math.isfinite(param1) and math.isfinite(param2)):
            return None
        if command == mav.MAV_CMD_DO_SET_SERVO and self.method == "servo":
            ch = int(round(param1))
            if ch not in self.servo_channels:
                return None
            pwm = int(round(param2))
            lo, hi = sorted((self.pwm_off_us, self.pwm_full_us))
            if not lo <= pwm <= hi:
                return None
            return self.servo_channels.index(ch), self.duty_for_pwm(pwm)
        if command == mav.MAV_CMD_DO_SET_RELAY and self.method == "relay":
            inst = int(round(param1))
            if inst not in self.relay_instances or param2 not in (0.0, 1.0):
                return None
            return self.relay_instances.index(inst), float(param2)
        return None

    def reported_duty(self, servo_raw) -> np.ndarray:
        """Duty per slot from SERVO_OUTPUT_RAW's servo1_raw..servo16_raw (a 16-long sequence)."""
        return np.array([self.duty_for_pwm(int(servo_raw[ch - 1])) for ch in self.servo_channels])


@dataclass(frozen=True)
class RcMap:
    """RC_CHANNELS -> sensor_msgs/Joy axes and buttons."""

    axis_channels: tuple[int, ...] = spec(
        (1, 2, 3, 4), "", "RC channel (1-based) of Joy axes[0..]: roll, pitch, throttle, yaw",
        lo=1, hi=18)
    axis_reverse: tuple[int, ...] = spec(
        (0, 0, 0, 0), "", "1 flips the sign of the axis at the same index", lo=0, hi=1)
    button_channels: tuple[int, ...] = spec(
        (5, 6, 7, 8), "", "RC channel (1-based) of Joy buttons[0..]: arm, kill, aux1, aux2",
        lo=1, hi=18)
    rc_center_us: float = spec(1500.0, "us", "pulse width of a centred stick", lo=500.0, hi=2500.0)
    rc_half_range_us: float = spec(500.0, "us", "pulse width from centre to full stick",
                                   lo=0.0, lo_open=True)
    button_threshold_us: float = spec(1700.0, "us", "a switch channel at or above this is pressed",
                                      lo=500.0, hi=2500.0)

    def __post_init__(self) -> None:
        if len(self.axis_reverse) != len(self.axis_channels):
            raise ParameterError(
                f"axis_reverse has {len(self.axis_reverse)} entries, axis_channels "
                f"{len(self.axis_channels)}: give one 0/1 per axis")

    def joy(self, chancount: int, raw) -> "RcSample":
        """Axes and buttons from RC_CHANNELS chan1_raw..chan18_raw (an 18-long sequence)."""
        missing: list[int] = []

        def pulse(ch: int) -> int | None:
            v = int(raw[ch - 1])
            if ch > chancount or v in (0, UINT16_MAX):
                missing.append(ch)
                return None
            return v

        axes = []
        for ch, rev in zip(self.axis_channels, self.axis_reverse, strict=True):
            v = pulse(ch)
            a = 0.0 if v is None else (v - self.rc_center_us) / self.rc_half_range_us
            a = max(-1.0, min(1.0, a))
            axes.append(-a if rev else a)
        buttons = []
        for ch in self.button_channels:
            v = pulse(ch)
            buttons.append(1 if v is not None and v >= self.button_threshold_us else 0)
        return RcSample(tuple(axes), tuple(buttons), tuple(missing))


@dataclass(frozen=True)
class RcSample:
    axes: tuple[float, ...]
    buttons: tuple[int, ...]
    missing: tuple[int, ...] = ()


@dataclass(frozen=True)
class MavlinkMaps:
    """All maps shared by the bridge and the board (parameters ``maps.actuators.*`` etc.)."""

    actuators: ActuatorMap = field(default_factory=ActuatorMap)
    magnets: MagnetMap = field(default_factory=MagnetMap)
    rc: RcMap = field(default_factory=RcMap)
