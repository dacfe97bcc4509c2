"""Flight scenarios: the scenario-file schema, its validation, and the time-line of steps.

A scenario is the paper's flight experiment (Sec. VI-B) written down as data, so that the same
file drives the ROS graph (``scenario_runner``) and the ROS-free benchmarks (``ductopus_ros.bench.paper``).
No rclpy here.

File form (YAML)::

    scenario:
      name: paper_flight
      description: ...
      expect: completed          # or 'refused': the run must end at a slot-manager refusal
      thrust_mode: altitude      # altitude (controller's altitude hold) | pilot (runner's own
                                 # altitude loop, like a pilot with a remote) | direct (fixed thrust)
      setpoint_rate_hz: 50
      criteria: {attach_peak_deviation_deg: 3.0, attach_recovery_s: 1.0, recovery_threshold_deg: 0.5}
      steps:
        - stage: {name: I, label: take-off and free manoeuvres}
        - arm: {}
        - takeoff: {altitude_m: 1.0, duration_s: 3.0}
        - hover: {duration_s: 2.0}
        - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
        - sweep: {axis: pitch, amplitude_deg: 6, f0_hz: 0.2, f1_hz: 1.0, duration_s: 6.0}
        - slot_set: {slot: suggested, mass_g: 25}
        - attach: {mass_g: 25, settle_s: 3.0}
        - expect_refusal: {slot: 3, mass_g: 80}
        - land: {duration_s: 3.0}
        - disarm: {}

Every step is a mapping with exactly one key, the step kind. Validation reports the step
number, its kind, the field, the value and what was expected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

AXES = ("roll", "pitch", "yaw")
MANOEUVRES = ("step", "doublet", "sweep")
TIMED = ("wait", "hover", "takeoff", "land") + MANOEUVRES
INSTANT = ("stage", "arm", "disarm", "slot_set", "attach", "expect_refusal", "release")
KINDS = TIMED + INSTANT
THRUST_MODES = ("altitude", "pilot", "direct")


class ScenarioError(ValueError):
    """A scenario file or step that is malformed; the message says where and what was expected."""


@dataclass(frozen=True)
class Criteria:
    """Pass criteria checked on every attach (defaults: peak 3 deg, recovery 1 s, loads held)."""

    attach_peak_deviation_deg: float = 3.0
    attach_recovery_s: float = 1.0
    recovery_threshold_deg: float = 0.5
    loads_stay_attached: bool = True


@dataclass(frozen=True)
class Step:
    """One step of the time-line.

    ``kind`` is one of :data:`KINDS`. Timed steps have ``duration_s`` > 0; instantaneous steps
    (service calls, stage markers) have 0, except ``attach`` whose ``settle_s`` is a hover
    window in which the attach response is measured.
    """

    index: int                      # 1-based position in the file (for messages)
    kind: str
    duration_s: float = 0.0
    axis: str = ""                  # manoeuvres
    amplitude_rad: float = 0.0
    f0_hz: float = 0.0
    f1_hz: float = 0.0
    altitude_m: float = math.nan    # takeoff / land target
    slot: int | str = 0             # slot_set / expect_refusal / release: 1..8, 'suggested' or 'all'
    paired_slot: int | str = 0      # 0, an adjacent slot, or 'suggested' (best-balancing neighbour)
    slots: tuple[int, ...] = ()     # attach: explicit slots; () = those of the last slot_set
    mass_kg: float = 0.0
    force: bool = False
    settle_s: float = 0.0
    name: str = ""                  # stage
    label: str = ""

    @property
    def span_s(self) -> float:
        """Time this step occupies on the time-line."""
        return self.settle_s if self.kind == "attach" else self.duration_s

    def describe(self) -> str:
        if self.kind in MANOEUVRES:
            extra = f" {self.f0_hz:g}-{self.f1_hz:g} Hz" if self.kind == "sweep" else ""
            return (f"{self.kind} {self.axis} {math.degrees(self.amplitude_rad):g} deg{extra} "
                    f"for {self.duration_s:g} s")
        if self.kind in ("slot_set", "expect_refusal"):
            pair = f"+{self.paired_slot}" if self.paired_slot else ""
            return f"{self.kind} slot {self.slot}{pair} with {self.mass_kg * 1e3:g} g"
        if self.kind == "attach":
            where = list(self.slots) if self.slots else "the magnetised slot"
            return f"attach {self.mass_kg * 1e3:g} g on {where}, settle {self.settle_s:g} s"
        if self.kind == "stage":
            return f"stage {self.name}: {self.label}"
        if self.kind in ("takeoff", "land"):
            return f"{self.kind} to {self.altitude_m:g} m in {self.duration_s:g} s"
        if self.kind == "release":
            return f"release slot {self.slot}"
        if self.duration_s:
            return f"{self.kind} {self.duration_s:g} s"
        return self.kind

    def reference_offset(self, t_s: float) -> float:
        """Manoeuvre reference (rad) on ``axis`` at ``t_s`` seconds into the step."""
        if self.kind == "step":
            return self.amplitude_rad
        if self.kind == "doublet":
            return self.amplitude_rad if t_s < 0.5 * self.duration_s else -self.amplitude_rad
        if self.kind == "sweep":
            # Linear chirp: phase = 2 pi (f0 t + (f1 - f0) t^2 / (2 T)); starts and ends near 0.
            t = min(max(t_s, 0.0), self.duration_s)
            phase = 2.0 * math.pi * (self.f0_hz * t + (self.f1_hz - self.f0_hz) * t * t
                                     / (2.0 * self.duration_s))
            return self.amplitude_rad * math.sin(phase)
        return 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    steps: tuple[Step, ...]
    expect: str = "completed"           # or 'refused'
    thrust_mode: str = "altitude"
    hover_altitude_m: float = 1.0
    thrust_n: float = math.nan          # direct mode: fixed thrust (NaN: hover thrust of the mass)
    setpoint_rate_hz: float = 50.0
    criteria: Criteria = field(default_factory=Criteria)
    source: str = ""

    @property
    def duration_s(self) -> float:
        return sum(s.span_s for s in self.steps)

    def stages(self) -> list[Step]:
        return [s for s in self.steps if s.kind == "stage"]

    def attaches(self) -> list[Step]:
        return [s for s in self.steps if s.kind == "attach"]

    def timeline(self) -> list[tuple[float, Step]]:
        """(nominal start time s, step) for every step, service calls taking no time."""
        out, t = [], 0.0
        for s in self.steps:
            out.append((t, s))
            t += s.span_s
        return out


# ---------------------------------------------------------------------------------------------
# Parsing and validation
# ---------------------------------------------------------------------------------------------

_FIELDS: dict[str, set[str]] = {
    "stage": {"name", "label"},
    "wait": {"duration_s"},
    "hover": {"duration_s"},
    "arm": set(),
    "disarm": set(),
    "takeoff": {"altitude_m", "duration_s"},
    "land": {"altitude_m", "duration_s"},
    "step": {"axis", "amplitude_deg", "duration_s"},
    "doublet": {"axis", "amplitude_deg", "duration_s"},
    "sweep": {"axis", "amplitude_deg", "f0_hz", "f1_hz", "duration_s"},
    "slot_set": {"slot", "paired_slot", "mass_g", "mass_kg", "force"},
    "expect_refusal": {"slot", "paired_slot", "mass_g", "mass_kg", "force"},
    "attach": {"slots", "mass_g", "mass_kg", "settle_s"},
    "release": {"slot"},
}
_TOP = {"name", "description", "expect", "thrust_mode", "hover_altitude_m", "thrust_n",
        "setpoint_rate_hz", "criteria", "steps"}
MAX_SLOT = 8
MAX_AMPLITUDE_DEG = 30.0
MAX_LOAD_KG = 0.5


def _where(i: int, kind: str, key: str) -> str:
    return f"step {i} ({kind}): {key}"


def _number(value: Any, where: str, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, unit: str = "") -> float:
    bounds = []
    if lo is not None:
        bounds.append(("> " if lo_open else ">= ") + f"{lo:g}")
    if hi is not None:
        bounds.append(f"<= {hi:g}")
    expected = "a finite number" + (" " + " and ".join(bounds) if bounds else "") + (
        f" ({unit})" if unit else "")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where} = {value!r}: expected {expected}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ScenarioError(f"{where} = {value!r}: expected {expected}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{where} = {value!r}: expected {expected}")
    return float(value)


def _slot(value: Any, where: str, allow: tuple[str, ...] = ()) -> int | str:
    if isinstance(value, str) and value in allow:
        return value
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SLOT:
        extra = f" or one of {', '.join(repr(a) for a in allow)}" if allow else ""
        raise ScenarioError(f"{where} = {value!r}: expected a slot number 1..{MAX_SLOT}{extra}")
    return int(value)


def _mass(body: Mapping[str, Any], i: int, kind: str, required: bool = True) -> float:
    has_g, has_kg = "mass_g" in body, "mass_kg" in body
    if has_g and has_kg:
        raise ScenarioError(f"step {i} ({kind}): give mass_g or mass_kg, not both")
    if not (has_g or has_kg):
        if required:
            raise ScenarioError(f"step {i} ({kind}): mass_g (or mass_kg) is required")
        return 0.0
    if has_g:
        return _number(body["mass_g"], _where(i, kind, "mass_g"), lo=0.0, lo_open=True,
                       hi=MAX_LOAD_KG * 1e3, unit="g") / 1e3
    return _number(body["mass_kg"], _where(i, kind, "mass_kg"), lo=0.0, lo_open=True,
                   hi=MAX_LOAD_KG, unit="kg")


def parse_step(i: int, raw: Any, hover_altitude_m: float) -> Step:
    """One step from its YAML form (a single-key mapping); raises ScenarioError."""
    if isinstance(raw, str):
        raw = {raw: {}}
    if not isinstance(raw, Mapping) or len(raw) != 1:
        raise ScenarioError(
            f"step {i}: expected a mapping with exactly one step kind (one of {', '.join(KINDS)}), "
            f"got {raw!r}")
    (kind, body), = raw.items()
    if kind not in KINDS:
        raise ScenarioError(f"step {i}: unknown step kind {kind!r}; expected one of {', '.join(KINDS)}")
    if body is None:
        body = {}
    if not isinstance(body, Mapping):
        # Shorthands: `hover: 2.0`, `wait: 1`, `stage: II`.
        if kind in ("wait", "hover"):
            body = {"duration_s": body}
        elif kind == "stage":
            body = {"name": str(body)}
        else:
            raise ScenarioError(f"step {i} ({kind}): expected a mapping of fields, got {body!r}")
    unknown = set(body) - _FIELDS[kind]
    if unknown:
        raise ScenarioError(
            f"step {i} ({kind}): unknown field(s) {', '.join(sorted(map(str, unknown)))}; "
            f"expected {', '.join(sorted(_FIELDS[kind])) or 'none'}")

    def need(key: str) -> Any:
        if key not in body:
            raise ScenarioError(f"step {i} ({kind}): {key} is required")
        return body[key]

    kw: dict[str, Any] = {}
    if kind == "stage":
        kw["name"] = str(need("name"))
        kw["label"] = str(body.get("label", ""))
    elif kind in ("wait", "hover"):
        kw["duration_s"] = _number(need("duration_s"), _where(i, kind, "duration_s"), lo=0.0,
                                   lo_open=True, hi=3600.0, unit="s")
    elif kind in ("takeoff", "land"):
        kw["duration_s"] = _number(need("duration_s"), _where(i, kind, "duration_s"), lo=0.0,
                                   lo_open=True, hi=600.0, unit="s")
        default_alt = hover_altitude_m if kind == "takeoff" else 0.0
        kw["altitude_m"] = _number(body.get("altitude_m", default_alt),
                                   _where(i, kind, "altitude_m"), lo=0.0, hi=50.0, unit="m")
    elif kind in MANOEUVRES:
        axis = need("axis")
        if axis not in AXES:
            raise ScenarioError(f"{_where(i, kind, 'axis')} = {axis!r}: expected one of {', '.join(AXES)}")
        kw["axis"] = axis
        kw["amplitude_rad"] = math.radians(_number(
            need("amplitude_deg"), _where(i, kind, "amplitude_deg"), lo=-MAX_AMPLITUDE_DEG,
            hi=MAX_AMPLITUDE_DEG, unit="deg"))
        kw["duration_s"] = _number(need("duration_s"), _where(i, kind, "duration_s"), lo=0.0,
                                   lo_open=True, hi=600.0, unit="s")
        if kind == "sweep":
            kw["f0_hz"] = _number(need("f0_hz"), _where(i, kind, "f0_hz"), lo=0.0, lo_open=True,
                                  hi=20.0, unit="Hz")
            kw["f1_hz"] = _number(need("f1_hz"), _where(i, kind, "f1_hz"), lo=0.0, lo_open=True,
                                  hi=20.0, unit="Hz")
    elif kind in ("slot_set", "expect_refusal"):
        kw["slot"] = _slot(need("slot"), _where(i, kind, "slot"), allow=("suggested",))
        if "paired_slot" in body:
            pair = _slot(body["paired_slot"], _where(i, kind, "paired_slot"), allow=("suggested",))
            if isinstance(kw["slot"], int) and isinstance(pair, int):
                s, p = kw["slot"], int(pair)
                if (s - p) % MAX_SLOT not in (1, MAX_SLOT - 1):
                    raise ScenarioError(
                        f"{_where(i, kind, 'paired_slot')} = {p}: expected a slot adjacent to slot {s}")
            kw["paired_slot"] = pair
        kw["mass_kg"] = _mass(body, i, kind)
        force = body.get("force", False)
        if not isinstance(force, bool):
            raise ScenarioError(f"{_where(i, kind, 'force')} = {force!r}: expected true or false")
        kw["force"] = force
    elif kind == "attach":
        kw["mass_kg"] = _mass(body, i, kind)
        kw["settle_s"] = _number(body.get("settle_s", 3.0), _where(i, kind, "settle_s"), lo=0.0,
                                 lo_open=True, hi=600.0, unit="s")
        slots = body.get("slots", ())
        if isinstance(slots, int) and not isinstance(slots, bool):
            slots = (slots,)
        if not isinstance(slots, (list, tuple)) or len(slots) > 2:
            raise ScenarioError(
                f"{_where(i, kind, 'slots')} = {slots!r}: expected one slot or two adjacent slots")
        kw["slots"] = tuple(int(_slot(s, _where(i, kind, 'slots'))) for s in slots)
        if len(kw["slots"]) == 2:
            a, b = kw["slots"]
            if (a - b) % MAX_SLOT not in (1, MAX_SLOT - 1):
                raise ScenarioError(f"{_where(i, kind, 'slots')} = {list(kw['slots'])}: "
                                    "two slots sharing a load must be adjacent")
    elif kind == "release":
        kw["slot"] = _slot(need("slot"), _where(i, kind, "slot"), allow=("all",))
    return Step(index=i, kind=kind, **kw)


def parse(doc: Any, source: str = "<scenario>") -> Scenario:
    """A validated :class:`Scenario` from the loaded YAML document."""
    if not isinstance(doc, Mapping) or "scenario" not in doc:
        raise ScenarioError(f"{source}: expected a top-level 'scenario:' mapping")
    top = doc["scenario"]
    if not isinstance(top, Mapping):
        raise ScenarioError(f"{source}: 'scenario' must be a mapping, got {type(top).__name__}")
    unknown = set(top) - _TOP
    if unknown:
        raise ScenarioError(f"{source}: unknown scenario field(s) {', '.join(sorted(map(str, unknown)))}; "
                            f"expected {', '.join(sorted(_TOP))}")
    name = top.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: scenario.name must be a non-empty string")
    expect = top.get("expect", "completed")
    if expect not in ("completed", "refused"):
        raise ScenarioError(f"{source}: scenario.expect = {expect!r}: expected 'completed' or 'refused'")
    mode = top.get("thrust_mode", "altitude")
    if mode not in THRUST_MODES:
        raise ScenarioError(f"{source}: scenario.thrust_mode = {mode!r}: expected one of "
                            f"{', '.join(THRUST_MODES)}")
    hover_alt = _number(top.get("hover_altitude_m", 1.0), "scenario.hover_altitude_m", lo=0.0,
                        lo_open=True, hi=50.0, unit="m")
    thrust = top.get("thrust_n")
    thrust_n = math.nan if thrust is None else _number(thrust, "scenario.thrust_n", lo=0.0,
                                                       lo_open=True, hi=100.0, unit="N")
    rate = _number(top.get("setpoint_rate_hz", 50.0), "scenario.setpoint_rate_hz", lo=1.0,
                   hi=1000.0, unit="Hz")
    crit_raw = top.get("criteria", {}) or {}
    if not isinstance(crit_raw, Mapping):
        raise ScenarioError(f"{source}: scenario.criteria must be a mapping")
    known = set(Criteria.__dataclass_fields__)
    bad = set(crit_raw) - known
    if bad:
        raise ScenarioError(f"{source}: unknown criteria {', '.join(sorted(bad))}; "
                            f"expected {', '.join(sorted(known))}")
    ckw: dict[str, Any] = {}
    for key, value in crit_raw.items():
        if key == "loads_stay_attached":
            if not isinstance(value, bool):
                raise ScenarioError(f"scenario.criteria.{key} = {value!r}: expected true or false")
            ckw[key] = value
        else:
            ckw[key] = _number(value, f"scenario.criteria.{key}", lo=0.0, lo_open=True)
    steps_raw = top.get("steps")
    if not isinstance(steps_raw, Sequence) or isinstance(steps_raw, str) or not steps_raw:
        raise ScenarioError(f"{source}: scenario.steps must be a non-empty list of steps")
    steps = tuple(parse_step(i, raw, hover_alt) for i, raw in enumerate(steps_raw, start=1))
    _check_order(steps, source)
    return Scenario(name=name, description=str(top.get("description", "")).strip(), steps=steps,
                    expect=expect, thrust_mode=mode, hover_altitude_m=hover_alt, thrust_n=thrust_n,
                    setpoint_rate_hz=rate, criteria=Criteria(**ckw), source=source)


def _check_order(steps: Sequence[Step], source: str) -> None:
    """Consistency of the time-line: flying steps only while armed and airborne, attach after set."""
    armed = airborne = False
    last_set: Step | None = None
    for s in steps:
        if s.kind == "arm":
            armed = True
        elif s.kind == "disarm":
            armed = airborne = False
        elif s.kind == "takeoff":
            if not armed:
                raise ScenarioError(f"{source}: step {s.index} (takeoff) comes before 'arm'")
            airborne = True
        elif s.kind == "land":
            if not airborne:
                raise ScenarioError(f"{source}: step {s.index} (land) while not airborne")
            airborne = False
        elif s.kind in MANOEUVRES + ("hover",):
            if not airborne:
                raise ScenarioError(f"{source}: step {s.index} ({s.kind}) needs the vehicle in the "
                                    "air: put a 'takeoff' before it")
        elif s.kind == "slot_set":
            last_set = s
        elif s.kind == "attach":
            if not s.slots:
                if last_set is None:
                    raise ScenarioError(f"{source}: step {s.index} (attach) has no slots and no "
                                        "'slot_set' before it to take them from")
                if abs(last_set.mass_kg - s.mass_kg) > 1e-9:
                    raise ScenarioError(
                        f"{source}: step {s.index} (attach) hands {s.mass_kg * 1e3:g} g but step "
                        f"{last_set.index} declared {last_set.mass_kg * 1e3:g} g for the slot")
            last_set = None


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from exc
    return parse(doc, str(path))


# ---------------------------------------------------------------------------------------------
# Reference generation and the pilot's altitude loop
# ---------------------------------------------------------------------------------------------

@dataclass
class Reference:
    """Attitude reference (rad) and height target (m) at one instant."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    altitude_m: float = 0.0
    climb_rate_m_s: float = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.roll, self.pitch, self.yaw)


def reference_at(step: Step, t_s: float, start_altitude_m: float, hover_altitude_m: float,
                 yaw0_rad: float = 0.0) -> Reference:
    """The reference during ``step`` at ``t_s`` into it (level hover outside manoeuvres)."""
    ref = Reference(yaw=yaw0_rad, altitude_m=hover_altitude_m)
    if step.kind in ("takeoff", "land"):
        frac = min(max(t_s / step.duration_s, 0.0), 1.0)
        # Smooth (cosine) profile: no step in climb rate at either end.
        s = 0.5 - 0.5 * math.cos(math.pi * frac)
        ref.altitude_m = start_altitude_m + (step.altitude_m - start_altitude_m) * s
        ref.climb_rate_m_s = ((step.altitude_m - start_altitude_m) * 0.5 * math.pi
                              * math.sin(math.pi * frac) / step.duration_s) if frac < 1.0 else 0.0
    elif step.kind == "wait":
        ref.altitude_m = start_altitude_m
    elif step.kind in MANOEUVRES:
        offset = step.reference_offset(t_s)
        if step.axis == "roll":
            ref.roll = offset
        elif step.axis == "pitch":
            ref.pitch = offset
        else:
            ref.yaw = yaw0_rad + offset
    return ref


@dataclass(frozen=True)
class PilotGains:
    """The runner's altitude loop for ``thrust_mode: pilot`` (a pilot's throttle, not the paper's)."""

    kp_per_s2: float = 4.0      # (m/s^2) per m of height error
    kd_per_s: float = 3.0       # (m/s^2) per m/s of climb-rate error
    max_accel_m_s2: float = 3.0
    max_tilt_rad: float = math.radians(35.0)


def pilot_thrust_n(mass_kg: float, gravity_m_s2: float, ref: Reference, altitude_m: float,
                   climb_rate_m_s: float, roll_rad: float, pitch_rad: float,
                   gains: PilotGains = PilotGains()) -> float:
    """Collective thrust (N) holding the reference height: m (g + a) / (cos roll cos pitch).

    a = kp (h_ref - h) + kd (hdot_ref - hdot), clipped; the known mass (vehicle plus the loads
    the runner handed over) gives the feed-forward, the loop takes up the rest.
    """
    a = gains.kp_per_s2 * (ref.altitude_m - altitude_m) + gains.kd_per_s * (
        ref.climb_rate_m_s - climb_rate_m_s)
    a = min(max(a, -gains.max_accel_m_s2), gains.max_accel_m_s2)
    tilt = max(math.cos(min(abs(roll_rad), gains.max_tilt_rad)) *
               math.cos(min(abs(pitch_rad), gains.max_tilt_rad)), 0.3)
    return max(mass_kg * (gravity_m_s2 + a) / tilt, 0.0)


def best_partner(slot: int, free: Sequence[int], loads: Sequence[tuple[Sequence[int], float]],
                 mass_kg: float, geometry: Any, gravity_m_s2: float = 9.81) -> int:
    """The free neighbour of ``slot`` that, sharing a load of ``mass_kg`` with it, leaves the
    smallest worst-axis (roll/pitch) load torque with the ``loads`` already held (0: none free).

    Used for ``paired_slot: suggested`` (a load heavier than one magnet holds, paper Sec. IV:
    ~60 g on one magnet, ~110 g on two adjacent ones).
    """
    import numpy as np

    from ..payload.attachment import load_torque_frd

    count = geometry.count
    base = np.zeros(3)
    for group, m in loads:
        base = base + load_torque_frd(m, list(group), geometry, gravity_m_s2)
    best, best_used = 0, math.inf
    for k in sorted({(slot % count) + 1, ((slot - 2) % count) + 1}):
        if k == slot or k not in free:
            continue
        tau = base + load_torque_frd(mass_kg, [slot, k], geometry, gravity_m_s2)
        used = max(abs(float(tau[0])), abs(float(tau[1])))
        if used < best_used - 1e-12:
            best, best_used = k, used
    return best


def with_steps(base: Scenario, steps: Sequence[Step], name: str | None = None) -> Scenario:
    """A copy of ``base`` with other steps (used to build short variants in tests)."""
    return Scenario(name=name or base.name, description=base.description, steps=tuple(steps),
                    expect=base.expect, thrust_mode=base.thrust_mode,
                    hover_altitude_m=base.hover_altitude_m, thrust_n=base.thrust_n,
                    setpoint_rate_hz=base.setpoint_rate_hz, criteria=base.criteria,
                    source=base.source)
