"""Vehicle parameters: frozen dataclasses in SI units, loaded from a ROS parameter file and validated.

The defaults are the paper's values (``ductopus-paper.tex``); values the paper identifies but does
not print are marked ASSUMPTION here and in ``config/ductopus.yaml``. A test keeps the YAML and these
defaults equal. Every field carries its unit and bounds in ``metadata``; :func:`from_flat` checks
them and reports the key, the value and what was expected.

A ROS parameter file looks like ``{"/**": {"ros__parameters": {"vehicle": {"mass_kg": 1.59}}}}``;
nested keys become dotted parameter names (``vehicle.mass_kg``), which is how nodes declare them.
The same generic machinery (:func:`spec`, :func:`from_flat`, :func:`to_flat`) serves any frozen
dataclass of node parameters.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, TypeVar, get_type_hints

import yaml

T = TypeVar("T")


class ParameterError(ValueError):
    """A parameter is missing, of the wrong type or out of range. The message names the key."""


def spec(default: Any, unit: str, doc: str, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, hi_open: bool = False, length: int | None = None,
         choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field with its unit, description and bounds (inclusive unless ``*_open``)."""
    meta = dict(unit=unit, doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                length=length, choices=choices)
    if isinstance(default, (list, tuple)):
        return field(default=tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


def _bounds_text(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("lo") is not None:
        parts.append(("> " if meta["lo_open"] else ">= ") + repr(meta["lo"]))
    if meta.get("hi") is not None:
        parts.append(("< " if meta["hi_open"] else "<= ") + repr(meta["hi"]))
    return " and ".join(parts)


def _check_number(key: str, value: Any, meta: Mapping[str, Any], want_int: bool) -> float | int:
    what = "an integer" if want_int else "a finite number"
    bounds = _bounds_text(meta)
    expected = f"{what}{' ' + bounds if bounds else ''}{' (' + meta['unit'] + ')' if meta['unit'] else ''}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{key} = {value!r}: expected {expected}, got {type(value).__name__}")
    if want_int and not float(value).is_integer():
        raise ParameterError(f"{key} = {value!r}: expected {expected}")
    if not math.isfinite(value):
        raise ParameterError(f"{key} = {value!r}: expected {expected}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value <= lo if meta["lo_open"] else value < lo):
        raise ParameterError(f"{key} = {value!r}: expected {expected}")
    if hi is not None and (value >= hi if meta["hi_open"] else value > hi):
        raise ParameterError(f"{key} = {value!r}: expected {expected}")
    return int(value) if want_int else float(value)


def _check_value(key: str, value: Any, typ: Any, meta: Mapping[str, Any]) -> Any:
    text = str(typ)
    if typ is bool or text == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{key} = {value!r}: expected true or false")
        return value
    if typ is str or text == "str":
        if not isinstance(value, str):
            raise ParameterError(f"{key} = {value!r}: expected a string")
        if meta.get("choices") and value not in meta["choices"]:
            raise ParameterError(f"{key} = {value!r}: expected one of {', '.join(meta['choices'])}")
        return value
    if typ is int or text == "int":
        return _check_number(key, value, meta, want_int=True)
    if typ is float or text == "float":
        return _check_number(key, value, meta, want_int=False)
    if text.startswith("tuple"):
        if not isinstance(value, (list, tuple)):
            n = meta.get("length")
            raise ParameterError(f"{key} = {value!r}: expected a list of {str(n) + ' ' if n else ''}numbers")
        if meta.get("length") is not None and len(value) != meta["length"]:
            raise ParameterError(
                f"{key} = {value!r}: expected a list of {meta['length']} numbers, got {len(value)}")
        want_int = "int" in text
        return tuple(_check_number(f"{key}[{i}]", v, meta, want_int) for i, v in enumerate(value))
    if dataclasses.is_dataclass(typ):
        raise ParameterError(f"{key}: expected a group of parameters, got {value!r}")
    raise ParameterError(f"{key}: unsupported parameter type {typ}")


def from_flat(cls: type[T], flat: Mapping[str, Any], prefix: str = "", *,
              allow_unknown: bool = False) -> T:
    """Build a (nested) frozen dataclass from dotted keys; missing keys keep their defaults.

    Raises :class:`ParameterError` naming the dotted key for a bad type or value, and (unless
    ``allow_unknown``) for a key under ``prefix`` that the dataclass does not have, which catches
    typos in parameter files.
    """
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    known: set[str] = set()
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            kwargs[f.name] = from_flat(typ, flat, key + ".", allow_unknown=True)
            known.add(key + ".")
            continue
        known.add(key)
        if key in flat:
            kwargs[f.name] = _check_value(key, flat[key], typ, f.metadata)
    if not allow_unknown:
        for key in flat:
            if key.startswith(prefix) and key not in known and not any(
                    key.startswith(k) for k in known if k.endswith(".")):
                raise ParameterError(f"{key}: unknown parameter (expected one of {sorted(known)})")
    try:
        obj = cls(**kwargs)
    except ParameterError:
        raise
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{prefix or cls.__name__}: {exc}") from exc
    # Validate the defaults too, so a bad default can never slip through.
    for f in dataclasses.fields(obj):
        typ = hints[f.name]
        if not dataclasses.is_dataclass(typ):
            _check_value(f"{prefix}{f.name}", getattr(obj, f.name), typ, f.metadata)
    return obj


def to_flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted keys -> values (tuples as lists), the inverse of :func:`from_flat`."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(to_flat(value, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = list(value) if isinstance(value, tuple) else value
    return out


def describe(cls: type, prefix: str = "") -> dict[str, tuple[str, str]]:
    """Dotted key -> (unit, description), for declaring ROS parameters with descriptors."""
    out: dict[str, tuple[str, str]] = {}
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.update(describe(hints[f.name], f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = (f.metadata.get("unit", ""), f.metadata.get("doc", ""))
    return out


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML mapping -> dotted keys (how ROS turns parameter-file groups into names)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def read_parameter_file(path: str | Path, node_name: str = "/**") -> dict[str, Any]:
    """Read a ROS 2 parameter file; return the flat parameters for ``node_name``.

    Entries for ``/**`` apply to every node and are overlaid by the node's own entry, as rcl does.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(doc, Mapping):
        raise ParameterError(f"{path}: expected a mapping of node names to ros__parameters")
    flat: dict[str, Any] = {}
    names = ["/**"] if node_name == "/**" else ["/**", node_name.lstrip("/"), "/" + node_name.lstrip("/")]
    for name in names:
        entry = doc.get(name)
        if entry is None:
            continue
        if not isinstance(entry, Mapping) or "ros__parameters" not in entry:
            raise ParameterError(f"{path}: entry {name!r} must hold a 'ros__parameters' mapping")
        flat.update(flatten(entry["ros__parameters"] or {}))
    return flat


# ---------------------------------------------------------------------------------------------
# The vehicle
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyParams:
    """Rigid body without payloads (paper Sec. II / III-D)."""

    mass_kg: float = spec(1.59, "kg", "total take-off mass without payloads (paper: 1.59 kg)",
                          lo=0.0, lo_open=True)
    gravity_m_s2: float = spec(9.81, "m/s^2", "gravitational acceleration", lo=0.0, lo_open=True)
    inertia_kg_m2: tuple[float, ...] = spec(
        (0.02, 0.02, 0.03), "kg m^2",
        "diagonal inertia Ixx, Iyy, Izz about the CG in FRD (ASSUMPTION: paper does not print it)",
        lo=0.0, lo_open=True, length=3)
    inertia_products_kg_m2: tuple[float, ...] = spec(
        (0.0, 0.0, 0.0), "kg m^2", "products of inertia Ixy, Ixz, Iyz (paper assumes diagonal J)",
        lo=-1.0, hi=1.0, length=3)


@dataclass(frozen=True)
class RotorParams:
    """Coaxial contra-rotating rotors, 1 = upper, 2 = lower (paper Sec. III-A)."""

    c_tz: tuple[float, ...] = spec(
        (9.8e-6, 9.4e-6), "N/(rad/s)^2",
        "thrust coefficients C_Tz1, C_Tz2: T = C_Tz1 W1^2 + C_Tz2 W2^2 (ASSUMPTION: hover near "
        "900 rad/s)", lo=0.0, lo_open=True, length=2)
    c_mz: tuple[float, ...] = spec(
        (1.6e-7, -1.7e-7), "N m/(rad/s)^2",
        "yaw torque coefficients C_Mz1, C_Mz2 (opposite signs, contra-rotating; ASSUMPTION)",
        lo=-1e-3, hi=1e-3, length=2)
    speed_min_rad_s: float = spec(150.0, "rad/s", "lowest rotor speed while armed (idle)",
                                  lo=0.0)
    speed_max_rad_s: float = spec(1400.0, "rad/s",
                                  "highest rotor speed (2814 1100 kV on 4S under load; ASSUMPTION)",
                                  lo=0.0, lo_open=True)
    time_constant_s: float = spec(0.03, "s", "first-order rotor speed lag (ASSUMPTION)", lo=0.0)

    def __post_init__(self) -> None:
        if self.speed_max_rad_s <= self.speed_min_rad_s:
            raise ParameterError(
                f"rotor.speed_max_rad_s = {self.speed_max_rad_s}: expected > rotor.speed_min_rad_s "
                f"= {self.speed_min_rad_s}")
        if self.c_mz[0] * self.c_mz[1] >= 0:
            raise ParameterError(
                f"rotor.c_mz = {list(self.c_mz)}: expected coefficients of opposite sign "
                "(contra-rotating rotors), otherwise yaw cannot be controlled by speed difference")


@dataclass(frozen=True)
class VaneParams:
    """Four control vanes under the duct outlet (paper Sec. III-B, III-E, VI-A).

    The paper's identified C_Mdelta = 0.0014 and maximum vane torque 0.12 N m imply a
    deflection limit of 0.12 / 0.0014 = 85.7 *vane units*; the paper does not state the unit.
    We keep C_Mdelta and the limit in those units and map them to servo degrees by ``unit_deg``.
    """

    c_m_delta: float = spec(0.0014, "N m/unit",
                            "control effectiveness C_Mdelta: tau_x = C_Mdelta * ddelta_x (paper)",
                            lo=0.0, lo_open=True)
    deflection_max: float = spec(85.7, "unit",
                                 "vane deflection limit |delta_i|; C_Mdelta * limit = 0.12 N m, the "
                                 "paper's maximum vane torque near hover", lo=0.0, lo_open=True)
    unit_deg: float = spec(0.35, "deg/unit",
                           "servo degrees per vane unit (ASSUMPTION: 85.7 units = 30 deg)",
                           lo=0.0, lo_open=True)
    l2_over_l1: float = spec(0.0, "1",
                             "ratio l2/l1 of the vane moment matrix; the z row cancels for the "
                             "paper's opposite-vane allocation (0: neglect vane yaw coupling)",
                             lo=-10.0, hi=10.0)
    servo_time_constant_s: float = spec(0.02, "s", "first-order servo lag (ASSUMPTION)", lo=0.0)
    servo_rate_max: float = spec(860.0, "unit/s",
                                 "servo slew limit (ASSUMPTION: 0.1 s per 30 deg)", lo=0.0,
                                 lo_open=True)
    hover_speed_ref_rad_s: float = spec(
        900.0, "rad/s", "rotor speed at which C_Mdelta was identified; vane torque scales with "
        "the outlet airspeed squared, i.e. with (W/W_ref)^2", lo=0.0, lo_open=True)
    airspeed_scaling: bool = spec(True, "", "scale vane torque with (mean rotor speed / ref)^2 in "
                                  "the plant model (the allocator can compensate)")

    @property
    def max_torque_n_m(self) -> float:
        """Maximum roll or pitch vane torque near hover (paper: about 0.12 N m)."""
        return self.c_m_delta * self.deflection_max


@dataclass(frozen=True)
class SlotParams:
    """Geometry of the eight electromagnet slots round the duct (paper Sec. II, IV).

    Slot k (1..8) sits at azimuth (k-1) * 360/count degrees counter-clockwise seen from above,
    slot 1 at the nose. The load's weight acts at radius contact_radius + load_lever from the
    body z axis: G_p (l_p + l_3) is its torque, 0.175 m in the paper's 70 g example.
    """

    count: int = spec(8, "", "number of slots", lo=1, hi=8)
    contact_radius_m: float = spec(0.135, "m",
                                   "l_3: contact point to the body z axis (ASSUMPTION, with "
                                   "load_lever_m gives the paper's 0.175 m)", lo=0.0, lo_open=True)
    load_lever_m: float = spec(0.04, "m", "l_p: load CG to the contact pivot (ASSUMPTION)",
                               lo=0.0, lo_open=True)
    contact_spacing_m: float = spec(0.02, "m",
                                    "l_e: distance between the contact points A and B "
                                    "(ASSUMPTION)", lo=0.0, lo_open=True)
    mount_height_m: float = spec(0.0, "m",
                                 "FRD z of the load CG relative to the vehicle CG (down positive)",
                                 lo=-0.5, hi=0.5)
    module_mass_kg: float = spec(0.015, "kg",
                                 "mounting module (printed part + steel plate + cup; paper: 15 g)",
                                 lo=0.0)


@dataclass(frozen=True)
class MagnetParams:
    """Electromagnet hold model of Sec. IV: f_a = k_f (F_ea - G_p l_p / l_e) must exceed G_pa.

    Defaults are calibrated so one magnet at full duty holds 60 g and two adjacent magnets on one
    load 110 g, the paper's measurements (a test checks both).
    """

    force_full_duty_n: float = spec(1.766, "N",
                                    "effective attraction F_e of one magnet at duty 1 through the "
                                    "mounting gap (calibrated: 60 g single-magnet hold)",
                                    lo=0.0, lo_open=True)
    friction_coefficient: float = spec(0.5, "1", "k_f of the contact surface (ASSUMPTION)",
                                       lo=0.0, lo_open=True)
    hold_share: float = spec(0.5, "1",
                             "G_pa / G_p per magnet: the share of the weight contact A must carry "
                             "by friction (0 < share < 1)", lo=0.0, hi=1.0, lo_open=True,
                             hi_open=True)
    pair_efficiency: float = spec(0.9167, "1",
                                  "hold of two adjacent magnets on one load relative to twice one "
                                  "magnet (calibrated: 110 g)", lo=0.0, hi=1.0, lo_open=True)
    release_decay_s: float = spec(0.05, "s", "time for the field to decay after release", lo=0.0)
    force_duty_exponent: float = spec(1.0, "1",
                                      "attraction ~ duty^exponent (coil current ~ duty)", lo=0.1,
                                      hi=3.0)


@dataclass(frozen=True)
class VehicleParams:
    """Everything the models need about the Ductopus prototype."""

    body: BodyParams = field(default_factory=BodyParams)
    rotor: RotorParams = field(default_factory=RotorParams)
    vane: VaneParams = field(default_factory=VaneParams)
    slots: SlotParams = field(default_factory=SlotParams)
    magnet: MagnetParams = field(default_factory=MagnetParams)

    @property
    def hover_thrust_n(self) -> float:
        return self.body.mass_kg * self.body.gravity_m_s2


VEHICLE_PREFIX = ""  # the groups (body., rotor., ...) sit at the top of ros__parameters


def vehicle_from_flat(flat: Mapping[str, Any]) -> VehicleParams:
    """Vehicle parameters from dotted keys (``body.mass_kg`` ...); unknown vehicle keys are errors."""
    groups = ("body.", "rotor.", "vane.", "slots.", "magnet.")
    mine = {k: v for k, v in flat.items() if k.startswith(groups)}
    for key in mine:
        group, _, name = key.partition(".")
        cls = get_type_hints(VehicleParams)[group]
        if name not in {f.name for f in dataclasses.fields(cls)}:
            raise ParameterError(
                f"{key}: unknown vehicle parameter (expected one of "
                f"{', '.join(group + '.' + f.name for f in dataclasses.fields(cls))})")
    return from_flat(VehicleParams, mine, allow_unknown=True)


def load_vehicle(path: str | Path | None = None, node_name: str = "/**") -> VehicleParams:
    """Load and validate ``config/ductopus.yaml`` (or another parameter file); None = defaults."""
    if path is None:
        return VehicleParams()
    return vehicle_from_flat(read_parameter_file(path, node_name))


def default_config_dir() -> Path | None:
    """The package's config/ directory: the source tree's, or the install's share/ductopus_ros."""
    here = Path(__file__).resolve()
    candidates = [here.parents[3] / "config"]
    # install/<pkg>/lib/python3.X/site-packages/ductopus_ros/core/util/params.py -> install/<pkg>/share
    if len(here.parents) > 7:
        candidates.append(here.parents[6] / "share" / "ductopus_ros" / "config")
    for c in candidates:
        if (c / "ductopus.yaml").is_file():
            return c
    return None
