"""scenario_runner's step executor: walks a scenario's time-line against the graph.

:class:`Flight` flies the steps in order through a :class:`scenario_client.Runner` (arm, timed
references, slot requests with suggested slots and balancing partners, expected refusals, load
hand-overs, releases), aborts to the next landing on a failure or a controller FAILSAFE, and
keeps the stages and attaches it flew for :mod:`scenario_results` to score.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

from ..core.offline import metrics as M
from ..core.offline import scenario as S
from . import scenario_results as R
from .scenario_client import SLOT_COUNT, AttachRecord, Runner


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
        return R.score(self)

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
        peak, axis, recov, _ = R.attach_numbers(self, rec)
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
        t, ref, meas = R.series(self)
        axes = M.stage_axis_metrics(t, ref, meas, [(name, t0, t1)])
        text = ", ".join(f"{a.axis} RMS {a.rms_deg:.2f} / peak {a.peak_deg:.2f} deg" for a in axes)
        self.say(f"== stage {name} done ({t1 - t0:.1f} s): {text}")
