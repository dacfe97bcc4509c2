"""Vehicle parameter file: loads, equals the documented defaults, rejects bad values with the key."""
from __future__ import annotations

import math

import pytest

from ductopus_ros.core.payload import attachment
from ductopus_ros.core.util import params as P
from harness import CONFIG, VEHICLE_PARAMS


def write(tmp_path, text):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    return f


def test_config_file_equals_the_dataclass_defaults():
    assert P.load_vehicle(VEHICLE_PARAMS) == P.VehicleParams()


def test_paper_numbers_follow_from_the_defaults():
    v = P.VehicleParams()
    assert v.vane.max_torque_n_m == pytest.approx(0.12, abs=0.001)           # Sec. VI-A
    assert v.slots.contact_radius_m + v.slots.load_lever_m == pytest.approx(0.175)
    assert attachment.unilateral_capacity_kg(v.vane, v.slots) == pytest.approx(0.070, abs=0.001)
    w_hover = math.sqrt(v.hover_thrust_n / sum(v.rotor.c_tz))
    assert 850 < w_hover < 950                                                # "hover near 900 rad/s"


def test_every_config_file_is_a_ros_parameter_file():
    for path in sorted(CONFIG.glob("*.yaml")):
        import yaml
        doc = yaml.safe_load(path.read_text())
        assert isinstance(doc, dict) and doc, path
        for node, entry in doc.items():
            assert isinstance(entry, dict) and "ros__parameters" in entry, f"{path.name}: {node}"


def test_partial_file_keeps_defaults_for_the_rest(tmp_path):
    f = write(tmp_path, "/**:\n  ros__parameters:\n    body:\n      mass_kg: 1.7\n")
    v = P.load_vehicle(f)
    assert v.body.mass_kg == 1.7 and v.rotor == P.RotorParams()


def test_node_entry_overlays_the_wildcard_entry(tmp_path):
    f = write(tmp_path, "/**:\n  ros__parameters:\n    body: {mass_kg: 1.7}\n"
                        "sim:\n  ros__parameters:\n    body: {mass_kg: 1.8}\n")
    assert P.load_vehicle(f, "sim").body.mass_kg == 1.8
    assert P.load_vehicle(f, "other").body.mass_kg == 1.7


@pytest.mark.parametrize("key,value,words", [
    ("body.mass_kg", -1.0, ["body.mass_kg", "-1.0", "> 0.0", "kg"]),
    ("body.mass_kg", float("nan"), ["body.mass_kg", "nan", "finite"]),
    ("body.mass_kg", "heavy", ["body.mass_kg", "'heavy'", "str"]),
    ("body.mass_kg", True, ["body.mass_kg", "True"]),
    ("body.inertia_kg_m2", [0.02, 0.02], ["body.inertia_kg_m2", "3 numbers", "got 2"]),
    ("body.inertia_kg_m2", [0.02, -0.02, 0.03], ["body.inertia_kg_m2[1]", "-0.02"]),
    ("rotor.c_mz", [1e-7, 2e-7], ["rotor.c_mz", "opposite sign"]),
    ("rotor.speed_max_rad_s", 100.0, ["rotor.speed_max_rad_s", "speed_min_rad_s"]),
    ("vane.c_m_delta", 0.0, ["vane.c_m_delta", "> 0.0"]),
    ("magnet.hold_share", 1.0, ["magnet.hold_share", "< 1.0"]),
    ("slots.count", 9, ["slots.count", "<= 8"]),
    ("slots.count", 7.5, ["slots.count", "integer"]),
    ("body.mas_kg", 1.0, ["body.mas_kg", "unknown", "body.mass_kg"]),
])
def test_bad_values_are_reported_with_key_value_and_expectation(key, value, words):
    with pytest.raises(P.ParameterError) as err:
        P.vehicle_from_flat({key: value})
    for w in words:
        assert w in str(err.value), str(err.value)


def test_missing_and_malformed_files_give_clear_errors(tmp_path):
    with pytest.raises(P.ParameterError, match="cannot read parameter file"):
        P.load_vehicle(tmp_path / "nope.yaml")
    with pytest.raises(P.ParameterError, match="not valid YAML"):
        P.load_vehicle(write(tmp_path, "/**: [unclosed"))
    with pytest.raises(P.ParameterError, match="ros__parameters"):
        P.load_vehicle(write(tmp_path, "/**:\n  body: {mass_kg: 1}\n"))
    with pytest.raises(P.ParameterError, match="mapping"):
        P.load_vehicle(write(tmp_path, "- 1\n- 2\n"))


def test_flat_round_trip_and_descriptions():
    v = P.VehicleParams()
    flat = P.to_flat(v)
    assert flat["rotor.c_tz"] == [9.8e-6, 9.4e-6]
    assert P.vehicle_from_flat(flat) == v
    unit, doc = P.describe(P.VehicleParams)["vane.c_m_delta"]
    assert unit == "N m/unit" and "C_Mdelta" in doc
    assert all(P.describe(P.VehicleParams)[k][1] for k in flat)   # every parameter documented
