"""The attitude controller's mode / safety state machine (DISARMED, ARMED, FAILSAFE, EMERGENCY).

:class:`SafetyStateMachine` is the part of :class:`.attitude_controller.AttitudeController` that
decides the mode: arming checks (fresh, valid, nearly level state; estimators reset to it),
disarm, the latched emergency stop, the pilot-lost timer and, on every step
(:meth:`SafetyStateMachine._update_mode`), the stale-state and pilot-lost failsafes and the
failsafe timeout. A mixin: it works on the controller's own state (the module docstring of
:mod:`.attitude_controller` describes the modes).
"""
from __future__ import annotations

import math

from .controller_io import (
    MODE_ARMED,
    MODE_DISARMED,
    MODE_EMERGENCY,
    MODE_FAILSAFE,
    MODE_NAMES,
    ControlOutput,
)
from .ladrc import LadrcAxis


class SafetyStateMachine:
    """Mode transitions of the attitude controller (mixed into AttitudeController)."""

    # --- safety state machine ----------------------------------------------------------------
    def state_fresh(self, now_s: float) -> bool:
        t = self._last_meas_arrival_s
        return t is not None and (now_s - t) <= self.config.failsafe.stale_after_s + 1e-9

    def arm(self, now_s: float) -> tuple[bool, str]:
        """Arm if the state is fresh, valid and nearly level; returns (accepted, reason)."""
        if self.mode == MODE_EMERGENCY:
            return False, "emergency stop is latched: disarm (control/arm false) to clear it, then arm"
        if self.mode == MODE_ARMED:
            return True, "already armed"
        meas = self._last_meas
        if meas is None:
            reason = "no valid state received yet"
            if self._last_rejected_reason:
                reason += f" (last input rejected: {self._last_rejected_reason})"
            return False, reason
        if not self.state_fresh(now_s):
            age_ms = (now_s - self._last_meas_arrival_s) * 1e3
            return False, (f"state is stale: last valid sample {age_ms:.0f} ms ago, limit "
                           f"{self.config.failsafe.stale_after_s * 1e3:.0f} ms "
                           f"({self.config.failsafe.stale_frames} frames)")
        tilt = max(abs(meas.roll), abs(meas.pitch))
        if tilt > self.config.arm_tilt_max_rad:
            return False, (f"vehicle tilted {math.degrees(tilt):.1f} deg, arming allowed up to "
                           f"{math.degrees(self.config.arm_tilt_max_rad):.1f} deg")
        previous = self.mode
        for i, ax in enumerate(self._axes):
            ax.reset((meas.roll, meas.pitch, meas.yaw)[i], meas.rate_frd[i])
            self._shapers[i].reset((meas.roll, meas.pitch, meas.yaw)[i])
        self._alt.active = False
        self._pos.reset()
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._torque_req = [0.0, 0.0, 0.0]
        if previous == MODE_FAILSAFE:
            self._thrust_cmd = self._thrust_cmd  # keep flying from the failsafe thrust
        self.mode = MODE_ARMED
        self.mode_reason = "armed by operator" if previous == MODE_DISARMED else \
            f"re-armed from {MODE_NAMES[previous]}"
        return True, self.mode_reason

    def disarm(self, reason: str = "disarmed by operator") -> None:
        """Rotors off; clears FAILSAFE and EMERGENCY latches."""
        self.mode = MODE_DISARMED
        self.mode_reason = reason
        self._thrust_cmd = 0.0
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._alt.active = False

    def emergency_stop(self, now_s: float | None = None) -> ControlOutput:
        """Zero thrust and torque at once, latched. Returns the output to publish immediately."""
        self.mode = MODE_EMERGENCY
        self.mode_reason = "emergency stop"
        self._thrust_cmd = 0.0
        self._torque_cmd = [0.0, 0.0, 0.0]
        self._alt.active = False
        self._output = self._zero_output(measurement_used=False)
        return self._output

    def set_pilot_lost(self, now_s: float, lost: bool) -> None:
        """The pilot's input stream is lost (teleop/pilot_lost). After ``failsafe.pilot_lost_s``
        of it while ARMED the controller enters FAILSAFE (the teleop only levels the setpoint)."""
        if not lost:
            self._pilot_lost_since = None
        elif self._pilot_lost_since is None:
            self._pilot_lost_since = now_s

    def _enter_failsafe(self, now_s: float, why: str) -> None:
        self.mode = MODE_FAILSAFE
        self.mode_reason = why
        self.failsafe_count += 1
        self._failsafe_start_s = now_s
        self._failsafe_thrust0 = self._thrust_cmd
        self._failsafe_yaw = self._axes[2].signals.z1 if isinstance(self._axes[2], LadrcAxis) \
            else (self._last_meas.yaw if self._last_meas else 0.0)
        self._alt.active = False

    def _update_mode(self, now_s: float) -> None:
        """Safety transitions: stale state or lost pilot -> FAILSAFE, failsafe timeout -> DISARMED."""
        fs = self.config.failsafe
        if self.mode == MODE_ARMED and not self.state_fresh(now_s):
            self._enter_failsafe(now_s, f"no fresh valid state for {fs.stale_frames} frames "
                                        f"({fs.stale_after_s * 1e3:.0f} ms)")
        lost = self._pilot_lost_since
        if self.mode == MODE_ARMED and lost is not None and fs.pilot_lost_s > 0.0 and \
                now_s - lost >= fs.pilot_lost_s:
            self._enter_failsafe(now_s, f"pilot lost for {fs.pilot_lost_s:g} s")
        if self.mode == MODE_FAILSAFE and now_s - self._failsafe_start_s >= fs.timeout_s:
            self.disarm("failsafe timeout: disarmed")
            self.mode_reason = "failsafe timeout: disarmed (re-arm needs a fresh state)"
