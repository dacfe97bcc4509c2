"""scenario_runner: fly a scenario file against a running ductopus graph, then score it.

    scenario_runner config/scenarios/paper_flight.yaml -o out/metrics.json --table out/results.txt
    scenario_runner paper_flight            # a name looks in the package's config/scenarios/

It is an ordinary client of the graph — topics and services only, names from ``names.py`` — so it
works against the sim and (with the sim-only steps left out) against the real vehicle. It acts as
the pilot with the remote and as the person handing loads (paper Sec. VI-B):

- publishes ``control/setpoint`` at the scenario's rate (attitude reference; thrust by the
  controller's altitude hold, by its own altitude loop, or fixed), and ``scenario/event`` markers
  (JSON in std_msgs/String) that the bag records and plot_bag labels;
- calls ``control/arm``, ``slots/set`` (with the slot manager's ``suggested_slot`` when the file
  says ``suggested``), ``sim/attach_load``, ``slots/release_all``;
- records ``state`` (or ``sim/true_state`` when the sim publishes the truth), ``actuators/command``,
  ``slots/state``, ``sim/loads`` and ``control/eso`` and computes the metrics of
  :mod:`ductopus_ros.core.offline.metrics` (per stage and axis tracking error, per attach deviation,
  recovery, vane authority, estimated vs true mass).

Progress is printed per step and stage; the results table at the end. Exit status: 0 when the
scenario passed its criteria, 1 when it failed, 2 for a bad scenario file or a graph that is not
there.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.offline import metrics as M
from ..core.offline import scenario as S
from ..core.util.params import ParameterError, default_config_dir, load_vehicle

SLOT_COUNT = 8


@dataclass
class Log:
    """Samples received from the graph, with receive times (s, node clock)."""

    att_t: list[float] = field(default_factory=list)
    att: list[tuple[float, float, float]] = field(default_factory=list)
    truth_t: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    ref_t: list[float] = field(default_factory=list)
    ref: list[tuple[float, float, float]] = field(default_factory=list)
    vane_t: list[float] = field(default_factory=list)
    vane: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class AttachRecord:
    number: int
    stage: str
    slots: tuple[int, ...]
    mass_kg: float
    t_attach: float
    t_end: float
    predicted_authority: float
    success: bool
    message: str


def resolve_scenario(arg: str) -> Path:
    """A path, or a bare name looked up in config/scenarios/ of the source tree or install."""
    p = Path(arg)
    if p.is_file():
        return p
    cfg = default_config_dir()
    if cfg is not None:
        for cand in (cfg / "scenarios" / arg, cfg / "scenarios" / f"{arg}.yaml"):
            if cand.is_file():
                return cand
    return p


class Runner:
    """The ROS side: publishers, subscribers, service clients, the setpoint timer."""

    def __init__(self, node: Any, scenario: S.Scenario, vehicle: Any, measure: str,
                 out: Callable[[str], None]) -> None:
        from ductopus_interfaces.msg import (
            ActuatorCommand,
            AttitudeSetpoint,
            AttitudeState,
            EsoState,
            SlotArray,
        )
        from ductopus_interfaces.srv import AttachLoad, SetSlot
        from std_msgs.msg import String
        from std_srvs.srv import SetBool, Trigger

        from .. import names as N

        self.node = node
        self.sc = scenario
        self.vehicle = vehicle
        self.measure = measure
        self.out = out
        self.log = Log()
        self.lock = threading.Lock()
        self.AttitudeSetpoint = AttitudeSetpoint
        self.String = String
        self.SetSlot = SetSlot
        self.AttachLoad = AttachLoad
        self.SetBool = SetBool
        self.Trigger = Trigger
        self.latest_state: Any = None
        self.latest_truth: Any = None
        self.latest_slots: Any = None
        self.estimates: dict[int, float] = {}   # slot -> last finite estimate while magnetised
        self.slots_t = -math.inf
        self.latest_loads: Any = None
        self.latest_eso: Any = None
        self.eso_modes: list[tuple[float, int]] = []
        self.ref = S.Reference()
        self.yaw0 = 0.0
        self.armed = False
        self.thrust_on = False
        self.load_mass_kg = 0.0

        from ..lean_executor import polled

        self.pub_sp = node.create_publisher(AttitudeSetpoint, N.SETPOINT, N.QOS_RELIABLE)
        self.pub_ev = node.create_publisher(String, N.SCENARIO_EVENT, N.QOS_RELIABLE)
        # The 100-240 Hz streams are drained in batches by the setpoint timer, not one wake-up
        # per sample (the runner shares the vehicle's computer); each sample is timed by when
        # its reception by DDS in this process (system clock), i.e. its arrival time.
        self._sim_time = bool(node.get_parameter("use_sim_time").value)
        self._streams = [polled(node, AttitudeState, N.STATE, N.QOS_STREAM_BATCH, self._on_state),
                         polled(node, AttitudeState, N.SIM_TRUE_STATE, N.QOS_STREAM_BATCH,
                                self._on_truth),
                         polled(node, ActuatorCommand, N.ACTUATORS, N.QOS_STREAM_BATCH,
                                self._on_act),
                         polled(node, EsoState, N.ESO, N.QOS_STREAM_BATCH, self._on_eso)]
        node.create_subscription(SlotArray, N.SLOT_STATE, self._on_slots, N.QOS_LATCHED)
        node.create_subscription(SlotArray, N.SIM_LOADS, self._on_loads, N.QOS_LATCHED)
        from ductopus_interfaces.msg import BoardStatus
        self.latest_board: Any = None
        node.create_subscription(BoardStatus, N.BOARD_STATUS,
                                 lambda m: setattr(self, "latest_board", m),
                                 N.TOPIC_QOS[N.BOARD_STATUS])
        self.cli_arm = node.create_client(SetBool, N.ARM)
        self.cli_slot = node.create_client(SetSlot, N.SLOT_SET)
        self.cli_attach = node.create_client(AttachLoad, N.SIM_ATTACH_LOAD)
        self.cli_release_all = node.create_client(Trigger, N.SLOT_RELEASE_ALL)
        self.timer = node.create_timer(1.0 / scenario.setpoint_rate_hz, self._publish_setpoint)

    # --- time and callbacks ----------------------------------------------------------------
    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def streams(self) -> list:
        """The subscriptions of the streams this runner reads (state, truth, commands, ESO)."""
        return [stream.subscription for stream in self._streams]

    def drain(self) -> None:
        """Take every sample the streams queued since the last drain (their callbacks log them)."""
        for stream in self._streams:
            stream.latest()

    def _sample_time(self, info: dict) -> float:
        """When the sample reached this process (DDS reception time, else its source time)."""
        ts = info.get("received_timestamp") or info.get("source_timestamp")
        return self.now() if self._sim_time or not ts else ts * 1e-9

    def _on_state(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.latest_state = msg
            self.log.att_t.append(t)
            self.log.att.append((msg.roll, msg.pitch, msg.yaw))

    def _on_truth(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.latest_truth = msg
            self.log.truth_t.append(t)
            self.log.truth.append((msg.roll, msg.pitch, msg.yaw))

    def _on_act(self, msg: Any, info: dict) -> None:
        t = self._sample_time(info)
        with self.lock:
            self.log.vane_t.append(t)
            self.log.vane.append((msg.torque_achieved.x, msg.torque_achieved.y))

    def _on_slots(self, msg: Any) -> None:
        with self.lock:
            self.latest_slots = msg
            self.slots_t = self.now()
            for s in msg.slots:
                if math.isfinite(s.estimated_mass) and s.magnet != s.MAGNET_OFF:
                    self.estimates[int(s.slot)] = float(s.estimated_mass)

    def _on_loads(self, msg: Any) -> None:
        with self.lock:
            self.latest_loads = msg

    def _on_eso(self, msg: Any, info: dict) -> None:
        with self.lock:
            if not self.eso_modes or self.eso_modes[-1][1] != msg.mode:
                self.eso_modes.append((self._sample_time(info), int(msg.mode)))
            self.latest_eso = msg

    # --- setpoints -------------------------------------------------------------------------
    def total_mass_kg(self) -> float:
        return self.vehicle.body.mass_kg + self.load_mass_kg

    def _publish_setpoint(self) -> None:
        self.drain()
        with self.lock:
            ref = S.Reference(self.ref.roll, self.ref.pitch, self.ref.yaw, self.ref.altitude_m,
                              self.ref.climb_rate_m_s)
            state = self.latest_state
            self.log.ref_t.append(self.now())
            self.log.ref.append(ref.as_tuple())
        msg = self.AttitudeSetpoint()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "ned"
        msg.roll, msg.pitch, msg.yaw = ref.roll, ref.pitch, ref.yaw
        g = self.vehicle.body.gravity_m_s2
        hover = self.total_mass_kg() * g
        mode = self.sc.thrust_mode
        if not self.thrust_on:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = 0.0
        elif mode == "altitude":
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_ALTITUDE
            msg.altitude = ref.altitude_m
            msg.climb_rate = ref.climb_rate_m_s
            msg.thrust = hover
        elif mode == "pilot" and state is not None:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = S.pilot_thrust_n(self.total_mass_kg(), g, ref, -state.position.z,
                                          -state.velocity.z, state.roll, state.pitch)
        else:
            msg.thrust_mode = self.AttitudeSetpoint.THRUST_DIRECT
            msg.thrust = self.sc.thrust_n if math.isfinite(self.sc.thrust_n) else hover
        self.pub_sp.publish(msg)

    def set_ref(self, ref: S.Reference) -> None:
        with self.lock:
            self.ref = ref

    def event(self, event_type: str, **data: Any) -> None:
        payload = dict(type=event_type, t=round(self.now(), 4), **data)
        self.pub_ev.publish(self.String(data=json.dumps(payload)))

    # --- services --------------------------------------------------------------------------
    def call(self, client: Any, request: Any, timeout: float = 10.0) -> Any:
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"service {client.srv_name} is not available (waited {timeout:g} s)")
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f"no reply from {client.srv_name} within {timeout:g} s")
            time.sleep(0.002)
        return future.result()

    def magnets_on(self, slots: tuple[int, ...], timeout: float = 2.0) -> bool:
        """Wait until the flight board reports the slots' magnets on (board/status duty), as a
        person handing over a load waits for the magnet; False after ``timeout`` (or when no
        board reports at all: a graph without a board link)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            board = self.latest_board
            if board is None:
                return False
            duty = list(board.magnet_duty_reported)
            if all(len(duty) >= s and duty[s - 1] >= 0.5 for s in slots):
                return True
            time.sleep(0.01)
        return False

    def slot_state(self, newer_than: float, timeout: float = 2.0) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.latest_slots is not None and self.slots_t > newer_than:
                    return self.latest_slots
            time.sleep(0.01)
        with self.lock:
            return self.latest_slots


class Flight:
    """Walks the time-line, then computes the results."""

    def __init__(self, runner: Runner, out: Callable[[str], None]) -> None:
        self.r = runner
        self.sc = runner.sc
        self.out = out
        self.t0 = 0.0
        self.altitude_m = 0.0
        self.stage = "-"
        self.stages: list[tuple[str, str, float]] = []
        self.attaches: list[AttachRecord] = []
        self.pending_set: dict[str, Any] | None = None
        self.results = M.Results(self.sc.name)
        self.refused_as_expected = False
        self.abort_reason = ""
        self.last_change_t = -math.inf
        self.before_release: tuple[Any, Any] | None = None

    def say(self, text: str) -> None:
        self.out(f"[{self.r.now() - self.t0:7.2f} s] {text}")

    def fail(self, text: str) -> None:
        self.results.failures.append(text)
        self.say("FAIL: " + text)

    # --- the walk ----------------------------------------------------------------------------
    def run(self, graph_timeout: float) -> M.Results:
        self.wait_for_graph(graph_timeout)
        self.t0 = self.r.now()
        steps = list(self.sc.steps)
        i = 0
        while i < len(steps):
            step = steps[i]
            try:
                jump = self.do(step)
            except RuntimeError as exc:
                self.fail(f"step {step.index} ({step.describe()}): {exc}")
                jump = "land"
            self.check_health(step)
            if jump == "land" or self.abort_reason:
                # Skip to the first landing after this point (nothing more is handed over).
                rest = [k for k in range(i + 1, len(steps)) if steps[k].kind in ("land", "disarm")]
                if not rest:
                    break
                i = rest[0]
                self.say(f"skipping to step {steps[i].index} ({steps[i].kind})")
                continue
            i += 1
        self.finish_stage()
        self.r.set_ref(S.Reference(yaw=self.r.yaw0, altitude_m=self.altitude_m))
        return self.score()

    def wait_for_graph(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        needed = [self.r.cli_arm, self.r.cli_slot]
        if any(s.kind == "attach" for s in self.sc.steps):
            needed.append(self.r.cli_attach)
        for cli in needed:
            left = max(deadline - time.monotonic(), 0.1)
            if not cli.wait_for_service(timeout_sec=left):
                raise RuntimeError(f"service {cli.srv_name} did not appear within {timeout:g} s: "
                                   "is the graph running, in this ROS_DOMAIN_ID and namespace?")
        while True:
            with self.r.lock:
                if self.r.latest_state is not None:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"no message on the state topic within {timeout:g} s")
            time.sleep(0.02)
        # Fly only once every stream this runner reads is matched, and a moment after: Fast DDS
        # blocks a publisher's write while it matches a new reader (326 ms measured with three
        # subscriber processes joining), and a sim or mocap_ingest held up like that in flight
        # is a 25 ms stale-state FAILSAFE.
        for stream in self.r.streams():
            while stream.get_publisher_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
        # ... and once the controller's ESO stream (its mode: 10 Hz on the ground) reaches us:
        # the bridge, matched at about the same time, must have seen DISARMED before ARMED, or
        # it takes the controller for one that was armed before the bridge started and will not
        # arm the board (its no-surprise-start rule)
        while time.monotonic() < deadline:
            with self.r.lock:
                if self.r.latest_eso is not None:
                    break
            time.sleep(0.02)
        settle = time.monotonic() + 1.0
        while time.monotonic() < min(settle, deadline):
            time.sleep(0.05)

    def check_health(self, step: S.Step) -> None:
        """Abort the flight if the controller left ARMED while it should fly."""
        with self.r.lock:
            eso = self.r.latest_eso
        if eso is None or not self.r.armed:
            return
        if eso.mode in (eso.MODE_FAILSAFE, eso.MODE_EMERGENCY):
            name = "FAILSAFE" if eso.mode == eso.MODE_FAILSAFE else "EMERGENCY"
            self.abort_reason = f"controller entered {name} during step {step.index}"
            self.fail(self.abort_reason)

    def timed(self, step: S.Step, duration: float, ref_of: Callable[[float], S.Reference]) -> None:
        start = self.r.now()
        period = 1.0 / self.sc.setpoint_rate_hz
        while True:
            t = self.r.now() - start
            if t >= duration:
                break
            self.r.set_ref(ref_of(t))
            time.sleep(min(period / 2, 0.01))
            if self.abort_reason:
                return
        self.r.set_ref(ref_of(duration))

    def do(self, step: S.Step) -> str | None:
        k = step.kind
        if k == "stage":
            self.finish_stage()
            self.stage = step.name
            self.stages.append((step.name, step.label, self.r.now()))
            self.say(f"== stage {step.name}: {step.label}")
            self.r.event("stage", name=step.name, label=step.label)
            return None
        self.r.event("step", index=step.index, step=k, text=step.describe())
        if k in S.TIMED:
            self.say(step.describe())
            alt0 = self.altitude_m
            if k in ("takeoff", "land"):
                self.r.thrust_on = True
                self.altitude_m = step.altitude_m
            self.timed(step, step.duration_s, lambda t: S.reference_at(
                step, t, alt0, self.altitude_m, self.r.yaw0))
            if k == "land":
                self.r.thrust_on = True
            return None
        if k == "arm":
            return self.arm(True)
        if k == "disarm":
            self.r.thrust_on = False
            return self.arm(False)
        if k == "slot_set":
            return self.slot_set(step)
        if k == "expect_refusal":
            return self.expect_refusal(step)
        if k == "attach":
            return self.attach(step)
        if k == "release":
            return self.release(step)
        raise RuntimeError(f"step kind {k!r} is not implemented by the runner")

    def arm(self, on: bool) -> str | None:
        req = self.r.SetBool.Request(data=on)
        deadline = time.monotonic() + 10.0
        while True:
            if on:
                with self.r.lock:
                    st = self.r.latest_state
                if st is not None:
                    self.r.yaw0 = st.yaw
                    self.altitude_m = max(-st.position.z, 0.0)
                    self.r.set_ref(S.Reference(yaw=self.r.yaw0, altitude_m=self.altitude_m))
            resp = self.r.call(self.r.cli_arm, req)
            if resp.success:
                self.r.armed = on
                self.say(f"{'armed' if on else 'disarmed'}: {resp.message}")
                self.r.event("arm" if on else "disarm", message=resp.message)
                return None
            if time.monotonic() > deadline:
                raise RuntimeError(f"{'arm' if on else 'disarm'} refused: {resp.message}")
            time.sleep(0.25)

    def resolve_slot(self, step: S.Step) -> int:
        if step.slot != "suggested":
            return int(step.slot)
        state = self.r.slot_state(self.last_change_t)
        deadline = time.monotonic() + 5.0
        # Right after start-up the slot manager may still be adopting (suggests nothing yet).
        while (state is None or not 1 <= state.suggested_slot <= SLOT_COUNT) and \
                time.monotonic() < deadline:
            time.sleep(0.05)
            state = self.r.slot_state(self.last_change_t, timeout=0.0)
        if state is None:
            raise RuntimeError("no slots/state received, so there is no suggested slot")
        if not 1 <= state.suggested_slot <= SLOT_COUNT:
            raise RuntimeError(f"the slot manager suggests no free slot (suggested_slot = "
                               f"{state.suggested_slot})")
        return int(state.suggested_slot)

    def resolve_pair(self, step: S.Step, slot: int) -> int:
        """``paired_slot``: 0, a number, or the free neighbour that balances best."""
        if step.paired_slot != "suggested":
            return int(step.paired_slot)
        state = self.r.slot_state(self.last_change_t)
        if state is None:
            raise RuntimeError("no slots/state received, so no neighbour can be suggested")
        free, loads, seen = [], [], set()
        for s in state.slots:
            k = int(s.slot)
            if s.magnet == s.MAGNET_OFF:
                free.append(k)
                continue
            if k in seen:
                continue
            m = s.declared_mass if math.isfinite(s.declared_mass) and s.declared_mass > 0 \
                else s.estimated_mass
            group = (k, int(s.paired_slot)) if s.paired_slot else (k,)
            seen.update(group)
            if math.isfinite(m) and m > 0:
                loads.append((group, float(m)))
        pair = S.best_partner(slot, free, loads, step.mass_kg, self.r.vehicle.slots,
                              self.r.vehicle.body.gravity_m_s2)
        if pair == 0:
            raise RuntimeError(f"slot {slot} has no free neighbour to share the "
                               f"{step.mass_kg * 1e3:g} g load")
        return pair

    def set_request(self, step: S.Step, slot: int, pair: int) -> Any:
        return self.r.SetSlot.Request(slot=slot, action=self.r.SetSlot.Request.MAGNETISE,
                                      declared_mass=step.mass_kg, paired_slot=pair,
                                      force=step.force)

    def slot_set(self, step: S.Step) -> str | None:
        slot = self.resolve_slot(step)
        paired = self.resolve_pair(step, slot)
        resp = self.r.call(self.r.cli_slot, self.set_request(step, slot, paired))
        self.last_change_t = self.r.now()
        pair = f"+{paired}" if paired else ""
        if resp.success:
            slots = (slot, paired) if paired else (slot,)
            self.pending_set = dict(slots=slots, mass_kg=step.mass_kg,
                                    predicted=resp.predicted_vane_authority_used)
            self.say(f"slots/set {slot}{pair} magnetise for {step.mass_kg * 1e3:g} g: accepted "
                     f"(predicted vane authority {resp.predicted_vane_authority_used * 100:.0f}%)"
                     f"{' - ' + resp.message if resp.message else ''}")
            self.r.event("slot_set", slot=slot, paired_slot=paired, mass_kg=step.mass_kg,
                         success=True, message=resp.message)
            return None
        self.r.event("refusal", slot=slot, mass_kg=step.mass_kg, reason=resp.message)
        expected = self.sc.expect == "refused"
        self.results.refusals.append(dict(step=step.index, slot=slot, mass_kg=step.mass_kg,
                                          reason=resp.message, expected=expected))
        self.say(f"slots/set {slot}{pair} for {step.mass_kg * 1e3:g} g REFUSED: {resp.message}")
        if expected:
            self.refused_as_expected = True
            self.say("refused as this scenario requires: the load is not handed over; landing")
        else:
            self.fail(f"step {step.index}: the slot manager refused slot {slot} for "
                      f"{step.mass_kg * 1e3:g} g: {resp.message}")
        return "land"

    def expect_refusal(self, step: S.Step) -> str | None:
        slot = self.resolve_slot(step)
        paired = self.resolve_pair(step, slot)
        resp = self.r.call(self.r.cli_slot, self.set_request(step, slot, paired))
        self.last_change_t = self.r.now()
        self.results.refusals.append(dict(step=step.index, slot=slot, mass_kg=step.mass_kg,
                                          reason=resp.message if not resp.success else
                                          f"ACCEPTED: {resp.message}", expected=True))
        if not resp.success:
            self.say(f"slots/set {slot} for {step.mass_kg * 1e3:g} g refused as expected: {resp.message}")
            self.r.event("refusal", slot=slot, mass_kg=step.mass_kg, reason=resp.message)
            return None
        self.fail(f"step {step.index}: the slot manager accepted {step.mass_kg * 1e3:g} g on slot "
                  f"{slot}, which should have been refused ({resp.message})")
        # Nothing was handed over: drop the magnetisation again so the bookkeeping stays true.
        rel = self.r.SetSlot.Request(slot=slot, action=self.r.SetSlot.Request.RELEASE)
        self.r.call(self.r.cli_slot, rel)
        return None

    def attach(self, step: S.Step) -> str | None:
        if step.slots:
            slots = step.slots
            predicted = math.nan
        else:
            assert self.pending_set is not None
            slots = tuple(self.pending_set["slots"])
            predicted = self.pending_set["predicted"]
        self.pending_set = None
        hover = S.Reference(yaw=self.r.yaw0, altitude_m=self.altitude_m)
        self.r.set_ref(hover)
        if not self.r.magnets_on(tuple(slots)) and self.r.latest_board is not None:
            self.say(f"the board does not report slot(s) {'+'.join(map(str, slots))} on after "
                     "2 s: handing the load over anyway")
        t_req = self.r.now()
        resp = self.r.call(self.r.cli_attach, self.r.AttachLoad.Request(slots=list(slots),
                                                                        mass=step.mass_kg))
        t_att = t_req
        number = len(self.attaches) + 1
        slot_text = "+".join(map(str, slots))
        if resp.success:
            self.r.load_mass_kg += step.mass_kg
            self.say(f"attach #{number}: {step.mass_kg * 1e3:g} g handed onto slot {slot_text}: held "
                     f"(hold margin {resp.hold_margin:.2f} N)")
        else:
            self.fail(f"attach #{number}: {step.mass_kg * 1e3:g} g on slot {slot_text} fell: {resp.message}")
        self.r.event("attach", slots=list(slots), mass_kg=step.mass_kg, success=bool(resp.success),
                     message=resp.message, number=number)
        self.timed(step, step.settle_s, lambda t: hover)
        t_end = self.r.now()
        rec = AttachRecord(number, self.stage, tuple(slots), step.mass_kg, t_att, t_end, predicted,
                           bool(resp.success), resp.message)
        self.attaches.append(rec)
        peak, axis, recov, _ = self.attach_numbers(rec)
        self.say(f"attach #{number} response: peak {peak:.2f} deg ({axis}), recovery to "
                 f"{self.sc.criteria.recovery_threshold_deg:g} deg "
                 f"{'not reached' if math.isinf(recov) else f'{recov:.3f} s'}")
        return None

    def release(self, step: S.Step) -> str | None:
        if self.before_release is None:
            # "every load stays attached" is judged up to the first requested release
            with self.r.lock:
                self.before_release = (self.r.latest_slots, self.r.latest_loads)
        if step.slot == "all":
            resp = self.r.call(self.r.cli_release_all, self.r.Trigger.Request())
        else:
            resp = self.r.call(self.r.cli_slot, self.r.SetSlot.Request(
                slot=int(step.slot), action=self.r.SetSlot.Request.RELEASE))
        self.last_change_t = self.r.now()
        self.say(f"release slot {step.slot}: {'done' if resp.success else 'REFUSED'} {resp.message}")
        if not resp.success:
            self.fail(f"step {step.index}: release of slot {step.slot} refused: {resp.message}")
        return None

    def finish_stage(self) -> None:
        if not self.stages or len(self.stages[-1]) > 3:
            return
        name, label, t0 = self.stages[-1]
        t1 = self.r.now()
        self.stages[-1] = (name, label, t0, t1)  # type: ignore[assignment]
        t, ref, meas = self.series()
        axes = M.stage_axis_metrics(t, ref, meas, [(name, t0, t1)])
        text = ", ".join(f"{a.axis} RMS {a.rms_deg:.2f} / peak {a.peak_deg:.2f} deg" for a in axes)
        self.say(f"== stage {name} done ({t1 - t0:.1f} s): {text}")

    # --- scoring ---------------------------------------------------------------------------
    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured attitude samples with the reference in force at each sample (zero-order hold)."""
        with self.r.lock:
            use_truth = self.r.measure == "truth" or (
                self.r.measure == "auto" and len(self.r.log.truth_t) > 10)
            mt = np.array(self.r.log.truth_t if use_truth else self.r.log.att_t)
            mv = np.array(self.r.log.truth if use_truth else self.r.log.att).reshape(-1, 3)
            rt = np.array(self.r.log.ref_t)
            rv = np.array(self.r.log.ref).reshape(-1, 3)
        if rt.size == 0 or mt.size == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        idx = np.searchsorted(rt, mt, side="right") - 1
        ok = idx >= 0
        return mt[ok], rv[idx[ok]], mv[ok]

    def attach_numbers(self, rec: AttachRecord) -> tuple[float, str, float, float]:
        t, ref, meas = self.series()
        return M.attach_response(t, ref, meas, rec.t_attach, rec.t_end,
                                 math.radians(self.sc.criteria.recovery_threshold_deg))

    def score(self) -> M.Results:
        res = self.results
        t, ref, meas = self.series()
        stages = [(s[0], s[2], s[3]) for s in self.stages if len(s) > 3]
        res.axes = M.stage_axis_metrics(t, ref, meas, stages)
        with self.r.lock:
            vt = np.array(self.r.log.vane_t)
            vv = np.array(self.r.log.vane).reshape(-1, 2)
            slots, loads = self.before_release or (self.r.latest_slots, self.r.latest_loads)
            truth_used = self.r.measure == "truth" or (
                self.r.measure == "auto" and len(self.r.log.truth_t) > 10)
        # A paired load shows its whole mass on both of its slots (slot manager and sim alike).
        with self.r.lock:
            est = dict(self.r.estimates)
        dropped = {int(x.slot) for x in slots.slots if x.load == x.LOAD_DROPPED} \
            if slots is not None else set()
        held_true: dict[int, float] = {}
        if loads is not None:
            for x in loads.slots:
                if x.load == x.LOAD_ATTACHED:
                    m = x.declared_mass if math.isfinite(x.declared_mass) else x.estimated_mass
                    held_true[int(x.slot)] = float(m)
        max_tau = self.r.vehicle.vane.max_torque_n_m
        for rec in self.attaches:
            if loads is not None:
                held = rec.success and all(k in held_true for k in rec.slots)
                true_mass = max(held_true[k] for k in rec.slots) if held else math.nan
            else:
                held = rec.success and not dropped.intersection(rec.slots)
                true_mass = rec.mass_kg if held else math.nan
            e = [est.get(k, math.nan) for k in rec.slots]
            e = [x for x in e if math.isfinite(x)]
            res.attaches.append(M.attach_metrics(
                rec.number, rec.stage, rec.slots, rec.mass_kg, t, ref, meas, rec.t_attach,
                rec.t_end, math.radians(self.sc.criteria.recovery_threshold_deg), vane_t=vt,
                vane_torque_xy=vv, max_vane_torque_n_m=max_tau, mass_true_kg=true_mass,
                mass_estimated_kg=max(e) if e else math.nan,
                vane_authority_predicted=rec.predicted_authority, held=held))
        res.check(self.sc.criteria)
        if self.sc.expect == "refused" and not self.refused_as_expected:
            res.failures.append("the scenario asks for a placement the slot manager must refuse, "
                                "but every placement was accepted")
        res.info = dict(
            measured="sim/true_state" if truth_used else "state",
            duration_s=round(self.r.now() - self.t0, 3), samples=int(t.size),
            vane_max_torque_n_m=max_tau, stages=[dict(name=s[0], label=s[1],
                                                      t0=s[2] - self.t0, t1=s[3] - self.t0)
                                                 for s in self.stages if len(s) > 3],
            controller_modes=[dict(t=tm - self.t0, mode=m) for tm, m in self.r.eso_modes],
            total_load_kg=self.r.load_mass_kg)
        for a in res.attaches:
            a_t = a.t_attach_s - self.t0
            res.events.append(dict(t=round(a_t, 3), attach=a.number, slots=list(a.slots),
                                   mass_kg=a.mass_declared_kg))
        return res


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args

    from ..lean_executor import LeanExecutor

    args_all = list(sys.argv if argv is None else argv)
    ap = argparse.ArgumentParser(prog="scenario_runner", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="scenario file, or a name in config/scenarios/")
    ap.add_argument("-o", "--metrics", help="write the metrics JSON here")
    ap.add_argument("--table", help="write the results table (text) here; a .md twin next to it")
    ap.add_argument("--stages", help="write the stage times here (plot_bag --stages, epoch seconds)")
    ap.add_argument("--series", help="write the sampled signals (t, reference, measured, vane "
                    "torque) as .npz here, for plots and checks")
    ap.add_argument("--vehicle", help="vehicle parameter file (default: the package's ductopus.yaml)")
    ap.add_argument("--measure", choices=("auto", "state", "truth"), default="auto",
                    help="score against `state` or the sim's truth (auto: truth when published)")
    ap.add_argument("--graph-timeout", type=float, default=30.0,
                    help="seconds to wait for the graph's services and state")
    ap.add_argument("--check", action="store_true", help="only validate the scenario file")
    opts = ap.parse_args(remove_ros_args(args_all)[1:])

    path = resolve_scenario(opts.scenario)
    try:
        sc = S.load(path)
        cfg = default_config_dir()
        vehicle_file = opts.vehicle or (cfg / "ductopus.yaml" if cfg else None)
        vehicle = load_vehicle(vehicle_file)
    except (S.ScenarioError, ParameterError) as exc:
        print(f"[scenario_runner] {exc}", file=sys.stderr)
        return 2
    print(f"[scenario_runner] {sc.name}: {len(sc.steps)} steps, {sc.duration_s:.1f} s nominal, "
          f"thrust by {sc.thrust_mode}, expect {sc.expect} ({path})", flush=True)
    if opts.check:
        return 0

    rclpy.init(args=args_all)
    node = rclpy.create_node("scenario_runner")

    def out(s: str) -> None:
        print(s, flush=True)

    runner = Runner(node, sc, vehicle, opts.measure, out)
    executor = LeanExecutor()
    executor.add_node(node)
    from ..node_util import freeze_startup_objects

    freeze_startup_objects()
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    code = 1
    flight = Flight(runner, out)
    try:
        res = flight.run(opts.graph_timeout)
        text = res.table()
        print("\n" + "=" * 100 + f"\nresults: {sc.name}\n" + "=" * 100, flush=True)
        print(text, flush=True)
        if opts.metrics:
            Path(opts.metrics).parent.mkdir(parents=True, exist_ok=True)
            res.dump(opts.metrics)
        if opts.table:
            Path(opts.table).parent.mkdir(parents=True, exist_ok=True)
            Path(opts.table).write_text(text + "\n")
            Path(opts.table).with_suffix(".md").write_text(res.table(markdown=True) + "\n")
        if opts.series:
            t, ref, meas = flight.series()
            with runner.lock:
                vt = np.array(runner.log.vane_t)
                vv = np.array(runner.log.vane).reshape(-1, 2)
            np.savez_compressed(opts.series, t=t, reference=ref, measured=meas, vane_t=vt,
                                vane_torque_xy=vv, attach_t=np.array([a.t_attach for a in flight.attaches]))
        if opts.stages:
            Path(opts.stages).parent.mkdir(parents=True, exist_ok=True)
            Path(opts.stages).write_text(json.dumps({"time_base": "epoch", "stages": [
                {"name": s[0], "label": s[1], "start": s[2], "end": s[3]}
                for s in flight.stages if len(s) > 3]}, indent=2))
        code = 0 if res.passed else 1
    except RuntimeError as exc:
        print(f"[scenario_runner] cannot run: {exc}", file=sys.stderr, flush=True)
        code = 2
    except KeyboardInterrupt:
        print("[scenario_runner] interrupted", file=sys.stderr)
        code = 130
    finally:
        # Leave a level hover reference behind (never a release, never a disarm on our own).
        runner.timer.cancel()
        executor.shutdown(timeout_sec=2.0)
        spin.join(timeout=3.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
