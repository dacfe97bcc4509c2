"""Scenario files (schema, validation, time-line) and flight metrics, with numbers. No ROS."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ductopus_ros.core.offline import metrics as M
from ductopus_ros.core.offline import scenario as S
from ductopus_ros.core.payload.attachment import load_torque_frd
from ductopus_ros.core.util.params import SlotParams, VaneParams

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"


def _doc(*steps, **top):
    body = {"name": "t", "steps": list(steps)}
    body.update(top)
    return {"scenario": body}


FLY = [{"arm": {}}, {"takeoff": {"duration_s": 2.0}}]


# --- the shipped scenarios -------------------------------------------------------------------

def test_paper_flight_has_the_papers_stages_and_loads():
    sc = S.load(SCENARIOS / "paper_flight.yaml")
    assert [s.name for s in sc.stages()] == ["I", "II", "III", "IV", "V", "VI"]
    masses_g = [round(a.mass_kg * 1e3) for a in sc.attaches()]
    assert masses_g[:4] == [25, 35, 45, 65]           # the paper's loads in order
    sets = [s for s in sc.steps if s.kind == "slot_set"]
    # 65 g is over one magnet's 60 g: it shares two adjacent magnets; then every slot is used
    assert [s.paired_slot for s in sets] == [0, 0, 0, "suggested", 0, 0, 0]
    assert sum(2 if s.paired_slot else 1 for s in sets) == 8
    assert sum(masses_g) == 245
    # every manoeuvre axis is exercised in stage I
    stage1 = sc.steps[:[s.kind for s in sc.steps].index("slot_set")]
    assert {s.axis for s in stage1 if s.kind in S.MANOEUVRES} == set(S.AXES)
    assert any(s.kind == "expect_refusal" and s.mass_kg == pytest.approx(0.080) for s in sc.steps)
    assert sc.expect == "completed"
    assert 60.0 < sc.duration_s < 120.0


def test_unbalanced_scenario_asks_for_more_than_the_vane_authority():
    sc = S.load(SCENARIOS / "unbalanced.yaml")
    assert sc.expect == "refused"
    sets = [s for s in sc.steps if s.kind == "slot_set"]
    assert [s.slot for s in sets] == [1, 2, 3, 4]
    # the placement it asks for needs ~0.2 N m of vane torque; the vanes have 0.12 N m
    geometry, vane = SlotParams(), VaneParams()
    torque = sum(load_torque_frd(s.mass_kg, [s.slot], geometry) for s in sets)
    assert float(np.hypot(torque[0], torque[1])) == pytest.approx(0.199, abs=0.005)
    assert vane.max_torque_n_m == pytest.approx(0.12, abs=0.001)


# --- validation ------------------------------------------------------------------------------

@pytest.mark.parametrize("step, text", [
    ({"fly": {}}, "unknown step kind 'fly'"),
    ({"hover": {"duration_s": -1}}, "step 3 (hover): duration_s = -1: expected a finite number > 0"),
    ({"doublet": {"axis": "z", "amplitude_deg": 5, "duration_s": 1}}, "axis = 'z': expected one of roll"),
    ({"step": {"axis": "roll", "amplitude_deg": 45, "duration_s": 1}}, "amplitude_deg = 45"),
    ({"sweep": {"axis": "roll", "amplitude_deg": 5, "duration_s": 1, "f0_hz": 0.1}}, "f1_hz is required"),
    ({"slot_set": {"slot": 9, "mass_g": 25}}, "slot = 9: expected a slot number 1..8 or one of 'suggested'"),
    ({"slot_set": {"slot": 1, "mass_g": 25, "mass_kg": 0.025}}, "give mass_g or mass_kg, not both"),
    ({"slot_set": {"slot": 1, "mass_g": float("nan")}}, "mass_g = nan"),
    ({"slot_set": {"slot": 1, "paired_slot": 4, "mass_g": 25}}, "expected a slot adjacent to slot 1"),
    ({"attach": {"slots": [1, 3], "mass_g": 25}}, "two slots sharing a load must be adjacent"),
    ({"hover": {"duration_s": 1, "speed": 3}}, "unknown field(s) speed"),
    ({"release": {"slot": "some"}}, "expected a slot number 1..8 or one of 'all'"),
])
def test_bad_steps_are_refused_with_where_and_what(step, text):
    with pytest.raises(S.ScenarioError) as err:
        S.parse(_doc(*FLY, step))
    assert text in str(err.value)


def test_order_errors_name_the_step():
    with pytest.raises(S.ScenarioError, match=r"step 1 \(doublet\) needs the vehicle in the air"):
        S.parse(_doc({"doublet": {"axis": "roll", "amplitude_deg": 5, "duration_s": 1}}))
    with pytest.raises(S.ScenarioError, match=r"step 1 \(takeoff\) comes before 'arm'"):
        S.parse(_doc({"takeoff": {"duration_s": 1}}))
    with pytest.raises(S.ScenarioError, match=r"step 3 \(attach\) has no slots"):
        S.parse(_doc(*FLY, {"attach": {"mass_g": 25}}))
    with pytest.raises(S.ScenarioError, match=r"hands 35 g but step 3 declared 25 g"):
        S.parse(_doc(*FLY, {"slot_set": {"slot": 1, "mass_g": 25}}, {"attach": {"mass_g": 35}}))


def test_top_level_errors():
    with pytest.raises(S.ScenarioError, match="top-level 'scenario:'"):
        S.parse({"steps": []})
    with pytest.raises(S.ScenarioError, match="thrust_mode = 'rc'"):
        S.parse(_doc(*FLY, thrust_mode="rc"))
    with pytest.raises(S.ScenarioError, match="unknown criteria"):
        S.parse(_doc(*FLY, criteria={"peak": 3}))
    with pytest.raises(S.ScenarioError, match="non-empty list"):
        S.parse(_doc())


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(S.ScenarioError, match="cannot read scenario file"):
        S.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: [unclosed\n")
    with pytest.raises(S.ScenarioError, match="not valid YAML"):
        S.load(bad)


# --- references and the time-line --------------------------------------------------------------

def test_shorthands_and_timeline():
    sc = S.parse(_doc("arm", {"takeoff": {"duration_s": 2}}, {"hover": 1.5}, {"stage": "II"},
                      {"slot_set": {"slot": "suggested", "mass_g": 25}},
                      {"attach": {"mass_g": 25, "settle_s": 3}}))
    starts = [t for t, _ in sc.timeline()]
    assert starts == pytest.approx([0.0, 0.0, 2.0, 3.5, 3.5, 3.5])
    assert sc.duration_s == pytest.approx(6.5)
    assert sc.steps[3].name == "II"
    assert sc.steps[1].altitude_m == pytest.approx(1.0)   # hover altitude default


def test_doublet_step_and_sweep_references():
    a = math.radians(8)
    d = S.parse_step(1, {"doublet": {"axis": "pitch", "amplitude_deg": 8, "duration_s": 2}}, 1.0)
    assert d.reference_offset(0.5) == pytest.approx(a)
    assert d.reference_offset(1.5) == pytest.approx(-a)
    ref = S.reference_at(d, 1.5, 1.0, 1.0, yaw0_rad=0.3)
    assert (ref.roll, ref.pitch, ref.yaw) == pytest.approx((0.0, -a, 0.3))
    sw = S.parse_step(1, {"sweep": {"axis": "roll", "amplitude_deg": 6, "f0_hz": 0.5,
                                    "f1_hz": 1.5, "duration_s": 4}}, 1.0)
    assert sw.reference_offset(0.0) == pytest.approx(0.0)
    # linear chirp: instantaneous frequency f0 + (f1 - f0) t / T = 1.0 Hz at t = 2 s
    h = 1e-4
    phase_rate = (math.asin(sw.reference_offset(2.0 + h) / math.radians(6))
                  - math.asin(sw.reference_offset(2.0 - h) / math.radians(6))) / (2 * h)
    assert abs(phase_rate) / (2 * math.pi) == pytest.approx(1.0, rel=1e-3)
    # total phase over the sweep: (f0 + f1) / 2 * T = 4 cycles -> ends at 0
    assert sw.reference_offset(4.0) == pytest.approx(0.0, abs=1e-9)


def test_takeoff_profile_is_smooth_and_reaches_the_target():
    t = S.parse_step(1, {"takeoff": {"altitude_m": 1.2, "duration_s": 2}}, 1.0)
    assert S.reference_at(t, 0.0, 0.0, 1.2).altitude_m == pytest.approx(0.0)
    mid = S.reference_at(t, 1.0, 0.0, 1.2)
    assert mid.altitude_m == pytest.approx(0.6)
    assert mid.climb_rate_m_s == pytest.approx(1.2 * 0.5 * math.pi / 2)
    end = S.reference_at(t, 2.0, 0.0, 1.2)
    assert (end.altitude_m, end.climb_rate_m_s) == pytest.approx((1.2, 0.0))


def test_pilot_thrust_holds_weight_and_corrects_height():
    ref = S.Reference(altitude_m=1.0)
    assert S.pilot_thrust_n(1.7, 9.81, ref, 1.0, 0.0, 0.0, 0.0) == pytest.approx(1.7 * 9.81)
    # 10 deg of roll needs 1/cos(10 deg) more thrust for the same lift
    assert S.pilot_thrust_n(1.7, 9.81, ref, 1.0, 0.0, math.radians(10), 0.0) == pytest.approx(
        1.7 * 9.81 / math.cos(math.radians(10)))
    # 0.1 m low: kp 4 -> +0.4 m/s^2
    assert S.pilot_thrust_n(1.7, 9.81, ref, 0.9, 0.0, 0.0, 0.0) == pytest.approx(1.7 * (9.81 + 0.4))
    # large errors are clipped to max_accel
    assert S.pilot_thrust_n(1.7, 9.81, ref, -5.0, 0.0, 0.0, 0.0) == pytest.approx(1.7 * (9.81 + 3.0))


# --- metrics ---------------------------------------------------------------------------------

def test_rms_peak_and_iae_of_a_sine_error_per_stage():
    t = np.arange(0.0, 4.0, 0.001)
    ref = np.zeros((t.size, 3))
    meas = np.zeros((t.size, 3))
    meas[:, 0] = math.radians(2.0) * np.sin(2 * math.pi * 1.0 * t)      # roll: 2 deg sine
    meas[t >= 2.0, 1] = math.radians(1.0)                              # pitch: 1 deg offset in stage B
    out = M.stage_axis_metrics(t, ref, meas, [("A", 0.0, 2.0), ("B", 2.0, 4.0)])
    by = {(a.stage, a.axis): a for a in out}
    assert by["A", "roll"].rms_deg == pytest.approx(2.0 / math.sqrt(2), rel=1e-3)
    assert by["A", "roll"].peak_deg == pytest.approx(2.0, rel=1e-4)
    assert by["A", "roll"].iae_deg_s == pytest.approx(2 * 2.0 * 2 / math.pi, rel=1e-3)  # 2 s of |sin|
    assert by["A", "pitch"].rms_deg == pytest.approx(0.0)
    assert by["B", "pitch"].rms_deg == pytest.approx(1.0)
    assert by["B", "pitch"].iae_deg_s == pytest.approx(2.0, rel=1e-3)
    assert by["A", "yaw"].samples == 2000


def test_yaw_error_wraps_across_pi():
    err = M.tracking_error([[0, 0, math.radians(179)]], [[0, 0, math.radians(-179)]])
    assert math.degrees(err[0, 2]) == pytest.approx(-2.0)


def test_attach_response_peak_and_recovery_of_a_decaying_deviation():
    t = np.arange(0.0, 3.0, 0.001)
    ref = np.zeros((t.size, 3))
    meas = np.zeros((t.size, 3))
    t_attach = 1.0
    after = t >= t_attach
    # pitch deviation rising and decaying like a load-step response: 2 deg (s/tau) exp(1 - s/tau)
    tau = 0.1
    s = t[after] - t_attach
    meas[after, 1] = -math.radians(2.0) * (s / tau) * np.exp(1 - s / tau)  # peak 2 deg at s = tau
    peak, axis, rec, _ = M.attach_response(t, ref, meas, t_attach, 3.0, math.radians(0.5))
    assert peak == pytest.approx(2.0, rel=1e-3)
    assert axis == "pitch"
    # falls below 0.5 deg where (s/tau) exp(1 - s/tau) = 0.25 -> s/tau = 3.6935
    assert rec == pytest.approx(0.36935, abs=0.002)


def test_recovery_is_inf_when_still_off_and_zero_when_never_off():
    t = np.linspace(0, 1, 101)
    assert M.recovery_time(t, np.full(101, 0.02), 0.0, 0.01) == math.inf
    assert M.recovery_time(t, np.full(101, 0.001), 0.0, 0.01) == 0.0


def test_best_partner_balances_the_pair():
    geometry = SlotParams()
    # 45 g already on slot 3 (left side); a 65 g pair based on slot 7 (right side) should take
    # the neighbour that leaves the smaller worst-axis torque: 6 or 8 are symmetric about the
    # roll axis, so with an extra 25 g on slot 1 (nose) slot 6 (rear-right) balances it better.
    loads = [((3,), 0.045), ((1,), 0.025)]
    assert S.best_partner(7, [2, 4, 5, 6, 7, 8], loads, 0.065, geometry) == 6
    assert S.best_partner(7, [7, 8], loads, 0.065, geometry) == 8
    assert S.best_partner(7, [2, 3], loads, 0.065, geometry) == 0


def test_vane_authority_fraction():
    va = M.vane_authority([[0.06, -0.03], [0.0, -0.12]], 0.12)
    assert va == pytest.approx([0.5, 1.0])


def test_results_check_table_and_json(tmp_path):
    t = np.arange(0.0, 2.0, 0.01)
    ref = np.zeros((t.size, 3))
    meas = np.zeros((t.size, 3))
    meas[(t >= 0.5) & (t < 1.8), 0] = math.radians(4.0)    # 4 deg for 1.3 s: fails both criteria
    vane_t = t
    vane = np.column_stack([np.full(t.size, 0.03), np.zeros(t.size)])
    a = M.attach_metrics(1, "V", [7], 0.065, t, ref, meas, 0.5, 2.0, math.radians(0.5),
                         vane_t=vane_t, vane_torque_xy=vane, max_vane_torque_n_m=0.12,
                         mass_true_kg=0.065, mass_estimated_kg=0.0585, vane_authority_predicted=0.27)
    assert a.peak_deviation_deg == pytest.approx(4.0)
    assert a.recovery_s == pytest.approx(1.3, abs=0.011)
    assert a.vane_authority_peak == pytest.approx(0.25)
    assert a.mass_error == pytest.approx(-0.10)
    res = M.Results("x", attaches=[a])
    fails = res.check(S.Criteria())
    assert len(fails) == 2 and "peak deviation 4.00 deg > 3 deg" in fails[0]
    assert "took 1.300 > 1 s" in fails[1]
    assert not res.passed
    text = res.table()
    assert "65/65" in text and "-10%" in text and "25%/25%/27%" in text and text.endswith(fails[1])
    path = tmp_path / "m.json"
    res.dump(str(path))
    data = json.loads(path.read_text())
    assert data["passed"] is False and data["attaches"][0]["slots"] == [7]
    md = res.table(markdown=True)
    assert md.splitlines()[1].startswith("|---")


# --- the demo's process wiring (no processes started) -----------------------------------------

def test_demo_graph_overrides_win_over_node_specific_files(tmp_path):
    """rcl applies `/**/<node>` entries over `/**` and -p, so overrides go in such a file, last."""
    from ductopus_ros.tools.demo_graph import Graph, GraphOptions

    g = Graph(GraphOptions(out_dir=tmp_path, extra_params={"mocap_ingest": {"health.stale_frames": 7}}))
    cmd = g.command("mocap_ingest")
    files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
    assert files[0].endswith("config/mocap_ingest.yaml") and not any("ductopus.yaml" in f for f in files)
    override = yaml.safe_load(Path(files[-1]).read_text())
    params = override["/**/mocap_ingest"]["ros__parameters"]
    assert params["natnet"]["command_port"] == g.ports["natnet_command"]
    assert params["health"]["stale_frames"] == 7 and params["source"] == "natnet"
    sim = g.command("sim")
    assert any(f.endswith("config/ductopus.yaml") for f in sim)          # vehicle file to the sim
    assert "mocap/pose:=sim/mocap/pose" in sim                            # one mocap/pose only
    sim_params = yaml.safe_load(Path([sim[i + 1] for i, a in enumerate(sim)
                                      if a == "--params-file"][-1]).read_text())
    board = sim_params["/**/sim"]["ros__parameters"]["board"]
    assert board == {"mode": "mavlink", "connection": f"udpin:127.0.0.1:{g.ports['mavlink']}"}
    assert len(set(g.ports.values())) == 3
    # the run record's limits are the configured ones (and overrides, when a caller gives any)
    limits = g.safety_limits()
    assert limits["controller failsafe.stale_frames"] == 3
    assert limits["mocap_ingest health.stale_frames"] == 7
    assert limits["allocator wrench_timeout_s"] == pytest.approx(0.2)
    assert limits["board watchdog_timeout_s"] == pytest.approx(0.2)
