"""slot_manager: the eight electromagnet payload slots (paper Sec. IV), safe by construction.

Thin wiring around :class:`ductopus_ros.core.payload.slot_manager.SlotManager`:

* services ``slots/set`` (SetSlot) and ``slots/release_all`` (Trigger), answered with reasons;
* ``slots/state`` (SlotArray, latched) on every change and at ``state_rate_hz``;
* ``slots/magnets`` (MagnetCommand, latched) whenever a duty changes (hit and hold);
* ``control/eso`` in: attached-load estimation and unexpected-drop detection;
* ``board/status`` in: the board's reported duties (adoption, confirmation, link loss);
* its own latched ``slots/state`` / ``slots/magnets`` in, only until it has adopted the state of a
  previous instance, plus a crash-safe state file: nothing is published on the magnets before
  the state is adopted, and nothing is ever released without a request (e-stop, link loss,
  restart and crashes do not release).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import BoardStatus, EsoState, MagnetCommand, SlotArray, SlotState
from ductopus_interfaces.srv import SetSlot
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger

from .. import names, node_util
from ..core.payload.slot_manager import SlotManager
from ..core.payload.slot_params import SlotManagerParams
from ..core.payload.slot_state import ON_THRESHOLD, Level, SlotRecord
from ..core.payload.state_file import StateFileError, default_state_file, load_state, save_state
from ..core.payload.torque_steps import EsoSample
from ..core.util.stamps import stamp_to_s


class SlotManagerNode(Node):
    def __init__(self) -> None:
        super().__init__("slot_manager")
        self.vehicle = node_util.declare_vehicle(self)
        self.params = node_util.declare_dataclass(self, SlotManagerParams)
        self.core = SlotManager(self.vehicle, self.params)
        node_util.on_dataclass_change(self, SlotManagerParams, "", self._apply_params)
        self.state_file = self._state_file_path(self.params.state_file)
        self._saved = self._read_state_file()
        self._start = time.monotonic()
        self._prev_state: SlotArray | None = None
        self._prev_magnets: MagnetCommand | None = None
        self._stale_previous = 0     # latched slots/state samples ignored as too old
        self._board: list[float] | None = None
        self._published_duties: tuple[float, ...] | None = None
        self._magnet_sequence = 0
        self._published_revision = -1
        self._published_phases: tuple[int, ...] = ()
        self._file_errors = 0
        self._eso_msgs = 0

        self.pub_state = self.create_publisher(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
        self.pub_magnets = self.create_publisher(MagnetCommand, names.MAGNETS, names.QOS_LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        # A previous instance's latched state (if it is still being served): adoption only.
        self._sub_prev_state = self.create_subscription(
            SlotArray, names.SLOT_STATE, self._on_prev_state, names.QOS_LATCHED)
        self._sub_prev_magnets = self.create_subscription(
            MagnetCommand, names.MAGNETS, self._on_prev_magnets, names.QOS_LATCHED)
        self.create_subscription(EsoState, names.ESO, self._on_eso, names.QOS_STREAM)
        self.create_subscription(BoardStatus, names.BOARD_STATUS, self._on_board, names.QOS_STREAM)
        self.create_service(SetSlot, names.SLOT_SET, self._on_set)
        self.create_service(Trigger, names.SLOT_RELEASE_ALL, self._on_release_all)
        # Timers on the steady clock: with use_sim_time and no /clock yet, adoption and the
        # low-rate state must still run (time stamps and the hit-and-hold schedule use ROS time).
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._tick_timer = self.create_timer(1.0 / self.params.update_rate_hz, self._tick,
                                             clock=self._steady)
        self._state_timer = self.create_timer(1.0 / self.params.state_rate_hz, self._publish_state,
                                              clock=self._steady)
        self.create_timer(1.0, self._diagnostics, clock=self._steady)
        self.get_logger().info(
            f"slot_manager: {self.core.count} slots, capacity {self.core.capacity_kg(1) * 1e3:.0f} g "
            f"single / {self.core.capacity_kg(2) * 1e3:.0f} g paired at hold duty "
            f"{self.params.hold_duty:g}, loads may use {self.params.max_vane_authority_fraction:.0%}"
            f" of {self.core.vane_torque_max_n_m:.3f} N m vane torque (unilateral "
            f"{self.core.unilateral_limit_kg() * 1e3:.0f} g); state file "
            f"{self.state_file or 'disabled'}; adopting the previous state")

    # --- parameters ---------------------------------------------------------------------------
    def _apply_params(self, params: SlotManagerParams) -> None:
        old = self.params
        self.params = params
        self.core.set_params(params)  # republishes: capacities may have changed
        if params.update_rate_hz != old.update_rate_hz:
            self._tick_timer.cancel()
            self._tick_timer = self.create_timer(1.0 / params.update_rate_hz, self._tick,
                                                 clock=self._steady)
        if params.state_rate_hz != old.state_rate_hz:
            self._state_timer.cancel()
            self._state_timer = self.create_timer(1.0 / params.state_rate_hz, self._publish_state,
                                                  clock=self._steady)
        if params.state_file != old.state_file:
            self.state_file = self._state_file_path(params.state_file)

    def _state_file_path(self, text: str) -> Path | None:
        if text.strip().lower() == "none":
            return None
        if text.strip():
            return Path(text).expanduser()
        return default_state_file(self.get_name(), self.get_namespace())

    def _read_state_file(self) -> list[SlotRecord] | None:
        if self.state_file is None:
            return None
        try:
            return load_state(self.state_file, time.time(), self.params.state_file_max_age_s,
                                self.core.count)
        except StateFileError as exc:
            self.get_logger().warning(f"state file not used: {exc}")
            return None

    # --- clock ---------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # --- adoption -----------------------------------------------------------------------------
    def _on_prev_state(self, msg: SlotArray) -> None:
        """A previous instance's latched slots/state, trusted only when fresh.

        A running instance re-publishes slots/state at ``state_rate_hz``, so its latched sample
        is at most one period old. An older one is the last word of an instance that is gone
        (a DDS reader can still be handed a killed writer's latched sample while its lease has
        not run out - seen here seconds after a ``kill -9``) or a stamp on another clock: it is
        counted and ignored, and the board and the state file decide."""
        if self.core.adopted:
            return
        age = self._now() - stamp_to_s(msg.header.stamp)
        limit = max(3.0 / self.params.state_rate_hz, 3.0)
        if -1.0 <= age <= limit:
            self._prev_state = msg
        else:
            self._stale_previous += 1
            self.get_logger().warning(
                f"ignoring a latched slots/state {age:.1f} s old (limit {limit:.1f} s): an "
                "instance that is no longer running, or a stamp on another clock",
                throttle_duration_sec=5.0)

    def _on_prev_magnets(self, msg: MagnetCommand) -> None:
        if not self.core.adopted:
            self._prev_magnets = msg

    def _previous_records(self) -> list[SlotRecord] | None:
        # the latched magnet command is re-published only on change, so its age says nothing:
        # a previous instance counts only with its fresh slots/state
        if self._prev_state is None:
            return None
        duty = list(self._prev_magnets.duty) if self._prev_magnets is not None else None
        records = []
        by_slot = {int(s.slot): s for s in (self._prev_state.slots if self._prev_state else [])}
        for k in range(1, self.core.count + 1):
            s = by_slot.get(k)
            if duty is not None:
                on = float(duty[k - 1]) > ON_THRESHOLD
            elif s is not None:
                on = s.magnet != SlotState.MAGNET_OFF
            else:
                continue
            if s is not None:
                records.append(SlotRecord(k, on, int(s.load), float(s.declared_mass),
                                            float(s.estimated_mass), int(s.paired_slot)))
            else:
                records.append(SlotRecord(k, on))
        return records

    def _try_adopt(self) -> None:
        waited = time.monotonic() - self._start
        have = self._board is not None or self._prev_state is not None
        if have and waited >= self.params.adoption_min_wait_s:
            reason = ""
        elif waited >= self.params.adoption_timeout_s:
            reason = f"adoption timeout {self.params.adoption_timeout_s:g} s"
        else:
            return
        self.core.adopt(self._now(), board=self._board, previous=self._previous_records(),
                        saved=self._saved, reason=reason)
        self.destroy_subscription(self._sub_prev_state)
        self.destroy_subscription(self._sub_prev_magnets)

    # --- inputs -------------------------------------------------------------------------------
    def _on_board(self, msg: BoardStatus) -> None:
        reported = [float(v) for v in msg.magnet_duty_reported]
        if msg.link_up and any(math.isfinite(v) for v in reported):
            self._board = reported
        mask = int(getattr(msg, "magnet_fault_mask", 0))
        if self.core.on_board(reported, bool(msg.link_up), self._now(), mask):
            self._publish_if_changed()

    def _on_eso(self, msg: EsoState) -> None:
        self._eso_msgs += 1
        tau = [float(v) for v in msg.disturbance_torque]
        if not all(math.isfinite(v) for v in tau[:2]):
            # Fall back on z3 / b0: with y'' = b0 u + f, an external torque tau gives f = b0 tau
            # at steady state, which is what attitude_controller publishes as disturbance_torque.
            tau = [(float(z) / float(b)) if b else math.nan for z, b in zip(msg.z3, msg.b0, strict=True)]
        stamp = stamp_to_s(msg.header.stamp)
        sample = EsoSample(
            t_s=stamp if stamp > 0.0 else self._now(),
            armed=msg.mode == EsoState.MODE_ARMED,
            disturbance_torque_n_m=(tau[0], tau[1], tau[2]),
            rate_rad_s=(float(msg.z2[0]), float(msg.z2[1]), float(msg.z2[2])),
            estimated_mass_kg=float(msg.estimated_mass) if msg.altitude_active else math.nan)
        if self.core.on_eso(sample, self._now()):
            self._publish_if_changed()

    # --- services -----------------------------------------------------------------------------
    def _on_set(self, req: SetSlot.Request, res: SetSlot.Response) -> SetSlot.Response:
        reply = self.core.request(req.slot, req.action, req.declared_mass, req.paired_slot,
                                  req.force, self._now())
        self._publish_if_changed()
        res.success = reply.success
        res.message = reply.message
        res.suggested_slot = reply.suggested_slot
        res.predicted_vane_authority_used = float(reply.predicted_vane_authority_used)
        return res

    def _on_release_all(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        reply = self.core.release_all(self._now())
        self._publish_if_changed()
        res.success = reply.success
        res.message = reply.message
        return res

    # --- outputs ------------------------------------------------------------------------------
    def _tick(self) -> None:
        if not self.core.adopted:
            self._try_adopt()
            if not self.core.adopted:
                return
        self.core.tick(self._now())
        self._publish_if_changed()

    def _publish_if_changed(self) -> None:
        self._log_events()
        if not self.core.adopted:
            return
        now = self._now()
        duties = self.core.duties(now)
        if self.core.magnet_output_allowed() and duties != self._published_duties:
            self._magnet_sequence += 1
            cmd = MagnetCommand()
            cmd.header.stamp = self.get_clock().now().to_msg()
            cmd.duty = [float(d) for d in duties]
            cmd.sequence = self._magnet_sequence
            self.pub_magnets.publish(cmd)
            self._published_duties = duties
        phases = tuple(int(self.core.phase(s, now)) for s in self.core.slots)
        if self.core.revision != self._published_revision or phases != self._published_phases:
            self._published_revision = self.core.revision
            self._published_phases = phases
            self._publish_state()
            self._write_state_file()

    def _publish_state(self) -> None:
        if not self.core.adopted:
            return
        v = self.core.view(self._now())
        msg = SlotArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "frd"
        for s in v.slots:
            msg.slots.append(SlotState(
                slot=s.slot, magnet=int(s.magnet), load=int(s.load), duty=float(s.duty),
                declared_mass=float(s.declared_mass_kg), estimated_mass=float(s.estimated_mass_kg),
                paired_slot=s.paired_slot, capacity=float(s.capacity_kg),
                azimuth=float(s.azimuth_rad)))
        msg.total_load = v.total_load_kg
        msg.load_torque.x, msg.load_torque.y, msg.load_torque.z = v.load_torque_n_m
        msg.vane_authority_used = v.vane_authority_used
        msg.suggested_slot = v.suggested_slot
        msg.estimated_disturbance_mass = v.estimated_disturbance_mass_kg
        msg.last_event = v.last_event
        self.pub_state.publish(msg)

    def _write_state_file(self) -> None:
        if self.state_file is None:
            return
        try:
            save_state(self.state_file, self.core.records(), time.time())
        except OSError as exc:
            self._file_errors += 1
            self.get_logger().error(f"cannot write the state file {self.state_file}: {exc}",
                                    throttle_duration_sec=10.0)

    def _log_events(self) -> None:
        log = self.get_logger()
        for e in self.core.drain_events():
            if e.level >= Level.ERROR:
                log.error(e.text)
            elif e.level == Level.WARN:
                log.warning(e.text)
            else:
                log.info(e.text)

    def _diagnostics(self) -> None:
        self._log_events()
        level, text = self.core.health()
        v = self.core.view(self._now())
        values = {
            "adopted": self.core.adopted,
            "magnets_on": ",".join(str(s.slot) for s in v.slots if s.magnet) or "none",
            "total_load_kg": f"{v.total_load_kg:.4f}",
            "vane_authority_used": f"{v.vane_authority_used:.3f}",
            "estimated_disturbance_mass_kg": f"{v.estimated_disturbance_mass_kg:.4f}",
            "altitude_eso_payload_kg": f"{self.core.altitude_payload_kg:.4f}",
            "estimator_active": self.core.estimator_active,
            "eso_messages": self._eso_msgs,
            "eso_samples_rejected": self.core.eso_samples_rejected,
            "board_link_up": self.core.board_link_up,
            "state_file": self.state_file or "disabled",
            "state_file_errors": self._file_errors,
            "stale_previous_ignored": self._stale_previous,
            "last_event": v.last_event,
            **self.core.slot_summary(self._now()),
        }
        node_util.publish_diagnostics(self, self.pub_diag, [
            node_util.diagnostic_status(self, int(level), text, values)])


def main(args: list[str] | None = None) -> int:
    return node_util.run(SlotManagerNode, args=args, robust=True)


if __name__ == "__main__":
    raise SystemExit(main())
