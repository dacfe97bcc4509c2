"""Bench parameter identification (paper Sec. VI-A): recovery of known coefficients from synthetic
bench data with noise and bias, refusal of bad logs, the CLI on a bag and a CSV, and the written
parameter file through the project's own validation."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from ductopus_ros.core.offline import rig_data
from ductopus_ros.core.offline.identify import (
    BadLogError,
    IdentifyOptions,
    identify,
    recovery_errors,
    robust_linear_fit,
    t_quantile,
)
from ductopus_ros.core.offline.rig_data import RigConfig
from ductopus_ros.core.util.params import load_vehicle
from ductopus_ros.tools import identify as tool
from harness import LIB, VEHICLE_PARAMS

PRIOR = load_vehicle(VEHICLE_PARAMS)
# A vehicle that differs from the prior: the fit must find these, not echo the config.
OTHER = rig_data.with_true_coefficients(PRIOR, c_tz=(1.06e-5, 8.7e-6), c_mz=(1.45e-7, -1.9e-7),
                                          c_m_delta=0.00162, deflection_max=78.0)
MOUNT = dict(mount_rpy_deg=(0.0, 0.0, 90.0), mount_offset_m=(0.003, -0.002, 0.12))


@pytest.fixture(scope="module")
def base_log():
    """The config vehicle on the bench: noise 0.1 N / 0.003 N m, biases, weight, mount offset."""
    return rig_data.simulate(PRIOR, RigConfig(seed=7))


def refused(log, tests=(1, 2), opts=IdentifyOptions()):
    with pytest.raises(BadLogError) as err:
        identify(log, PRIOR, opts, tests)
    return err.value, str(err.value)


@pytest.mark.parametrize("truth_name", ["config", "other"])
def test_recovers_true_coefficients_within_2pct_from_noisy_biased_rig_data(truth_name, base_log):
    truth = PRIOR if truth_name == "config" else OTHER
    if truth_name == "config":
        log, opts = base_log, IdentifyOptions()
    else:   # another vehicle, nose along the sensor y, an offset and a slow bias drift
        cfg = RigConfig(seed=3, drift_per_s=(0.002, 0.0, 0.004, 0.0, 0.0, 0.0),
                          force_bias_n=(-1.0, 2.0, -3.0), torque_bias_n_m=(0.05, 0.03, -0.02),
                          **MOUNT)
        log, opts = rig_data.simulate(truth, cfg), IdentifyOptions(**MOUNT)
    res = identify(log, PRIOR, opts)
    errors = recovery_errors(res, truth)
    assert set(errors) == {"c_m_delta", "deflection_max", "max_torque", "c_tz1", "c_tz2",
                           "c_mz1", "c_mz2"}
    worst = max(abs(e) for e in errors.values())
    assert worst < 0.02, f"relative errors {errors}"
    # the intervals are tight and honest: under 1 % wide, and the truth within 4 half-widths
    est = {e.name: e for e in res.estimates()}
    c = est["vane.c_m_delta"]
    assert c.ci < 0.01 * c.value
    assert abs(c.value - truth.vane.c_m_delta) < 4 * c.ci + 1e-3 * truth.vane.c_m_delta
    for k in (0, 1):
        assert res.test2.thrust.ci[k] < 0.01 * res.test2.thrust.coef[k]
    assert res.test1.max_torque.value == pytest.approx(truth.vane.max_torque_n_m, rel=0.02)
    assert not [f for f in res.findings if f.level != "info"], res.findings


def test_constant_motor_speed_in_test2_is_refused_with_a_clear_message(base_log):
    log = base_log.copy()
    log.cmd_rotor_speed[:, 1] = 900.0                   # lower motor never varied
    err, text = refused(log, tests=(2,))
    assert [f.code for f in err.findings if f.level == "error"] == ["constant_input"]
    assert "constant input: rotor 2 (lower) speed stays within 900.0..900.0 rad/s" in text
    assert "C_Tz2 and C_Mz2 cannot be identified" in text


def test_no_vane_deflection_in_test1_is_refused(base_log):
    log = base_log.copy()
    log.cmd_vane[:] = 0.0
    err, text = refused(log, tests=(1,))
    assert "constant input: no vane is ever deflected" in text


def test_both_motors_moved_together_is_refused_as_collinear(base_log):
    log = base_log.copy()
    log.cmd_rotor_speed[:, 1] = log.cmd_rotor_speed[:, 0]
    err, text = refused(log, tests=(2,))
    assert "speeds moved together" in text and err.findings[-1].code == "collinear"


def test_empty_log_is_refused_naming_what_is_missing():
    empty = rig_data.RigLog(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0),
                                np.zeros((0, 3)), np.zeros((0, 3)))
    err, text = refused(empty)
    assert "the log is empty" in text and "no actuator commands" in text and "--wrench-topic" in text


def test_a_few_nan_rows_are_dropped_and_reported_many_are_refused(base_log):
    log = base_log.copy()
    rng = np.random.default_rng(0)
    few = rng.choice(log.ft_t_s.size, 50, replace=False)
    log.force_n[few, 2] = np.nan
    res = identify(log, PRIOR)
    nan = [f for f in res.findings if f.code == "nonfinite"]
    assert nan and nan[0].level == "warning" and "50 of 9900 F/T samples" in nan[0].message
    assert res.samples.dropped["nonfinite_ft"] == 50
    assert max(abs(e) for e in recovery_errors(res, PRIOR).values()) < 0.02
    many = rng.choice(log.ft_t_s.size, 2000, replace=False)
    log.torque_n_m[many, 0] = np.inf
    err, text = refused(log)
    assert "NaN/inf" in text and "broken logger" in text


def test_sparse_spikes_are_left_out_and_reported_dense_ones_refused(base_log):
    log = base_log.copy()
    rng = np.random.default_rng(1)
    spikes = rng.choice(log.ft_t_s.size, 40, replace=False)
    log.force_n[spikes, 2] += rng.choice([-1, 1], 40) * 25.0          # 25 N sensor spikes
    log.torque_n_m[spikes, 2] += rng.choice([-1, 1], 40) * 0.8
    res = identify(log, PRIOR)
    out = [f for f in res.findings if f.code == "outliers"]
    assert out and all(f.level == "warning" for f in out)
    neutral = np.all(np.abs(res.samples.d) <= IdentifyOptions().neutral_vane_tol, axis=1)
    in_test2 = int(np.isin(log.ft_t_s[spikes], res.samples.t_s[neutral]).sum())
    assert in_test2 >= 5
    assert res.test2.thrust.n_outliers == in_test2      # exactly the spikes among Test 2 samples
    assert res.test2.torque.n_outliers == in_test2
    assert max(abs(e) for e in recovery_errors(res, PRIOR).values()) < 0.02
    dense = rng.choice(log.ft_t_s.size, 1500, replace=False)
    log.force_n[dense, 2] += rng.uniform(5.0, 40.0, 1500)
    err, text = refused(log, tests=(2,))
    assert "robust sigmas" in text and "bad log" in text


@pytest.mark.parametrize("what, scale, expect", [
    ("force", 1000.0, "looks like mN"),
    ("torque", 1000.0, "looks like N mm"),
    ("speed", 60 / (2 * np.pi), "rpm"),
    ("force", 0.001, "kN"),
])
def test_units_off_by_1000_are_detected_not_fitted(base_log, what, scale, expect):
    log = base_log.copy()
    if what == "force":
        log.force_n *= scale
    elif what == "torque":
        log.torque_n_m *= scale
    else:
        log.cmd_rotor_speed *= scale
    err, text = refused(log)
    assert any(f.code == "units" for f in err.findings)
    assert expect in text


def test_coefficient_off_by_1000_from_prior_is_refused_as_units(base_log):
    # vane angles logged in milli-units: plausible range, but C_Mdelta comes out 1000x small
    log = base_log.copy()
    log.cmd_vane *= 1000.0
    opts = IdentifyOptions(vane_max_plausible=1e6, neutral_vane_tol=500.0)
    err, text = refused(log, tests=(1,), opts=opts)
    assert "a unit off by 1000" in text


def test_wrong_mount_orientation_is_refused_as_a_reversed_axis(base_log):
    err, text = refused(base_log, tests=(2,), opts=IdentifyOptions(mount_rpy_deg=(180.0, 0, 0)))
    assert "C_Tz1" in text and "not positive" in text and "mount_rpy_deg" in text


def test_t_quantile_matches_tables():
    assert t_quantile(0.975, 10) == pytest.approx(2.228, abs=2e-3)
    assert t_quantile(0.975, 30) == pytest.approx(2.042, abs=1e-3)
    assert t_quantile(0.995, 20) == pytest.approx(2.845, abs=3e-3)
    assert t_quantile(0.975, 100000) == pytest.approx(1.95996, abs=1e-4)


def test_confidence_intervals_cover_the_truth_about_95pct_of_the_time():
    rng = np.random.default_rng(5)
    opts = IdentifyOptions(min_samples=10, outlier_threshold=50.0)
    hits, trials = 0, 400
    x = np.linspace(0.0, 1.0, 40)
    X = np.column_stack([x, np.ones_like(x)])
    for _ in range(trials):
        y = 2.5 * x + 0.3 + 0.1 * rng.standard_normal(x.size)
        f = robust_linear_fit(X, y, ("slope", "bias"), opts, "t", [])
        hits += abs(f.coef[0] - 2.5) <= f.ci[0]
    assert opts.confidence == 0.95
    assert 0.92 <= hits / trials <= 0.98, f"coverage {hits / trials:.3f}"


def test_cli_on_a_bag_writes_plots_and_a_parameter_file_that_loads(tmp_path):
    bag = tmp_path / "bench_bag"
    log = rig_data.simulate(OTHER, RigConfig(seed=11, **MOUNT))
    rig_data.write_bag(log, bag, tool.COMMAND_TOPIC, tool.WRENCH_TOPIC)
    out = tmp_path / "identified.yaml"
    rc = tool.main([str(bag), "--out", str(out), "--plots", str(tmp_path / "plots"),
                    "--prior", str(VEHICLE_PARAMS), "--mount-rpy-deg", "0,0,90",
                    "--mount-offset-m", "0.003,-0.002,0.12"])
    assert rc == 0
    v = load_vehicle(out)                      # the project's own validation
    for got, want in ((v.vane.c_m_delta, 0.00162), (v.vane.deflection_max, 78.0),
                      (v.rotor.c_tz[0], 1.06e-5), (v.rotor.c_tz[1], 8.7e-6),
                      (v.rotor.c_mz[0], 1.45e-7), (v.rotor.c_mz[1], -1.9e-7)):
        assert got == pytest.approx(want, rel=0.02)
    assert v.body == PRIOR.body and v.slots == PRIOR.slots and v.magnet == PRIOR.magnet
    text = out.read_text()
    assert text.count("IDENTIFIED") == 4 and "/**:\n  ros__parameters:\n" in text
    for png in ("test1_vane_torque.png", "test2_rotors.png"):
        assert (tmp_path / "plots" / png).stat().st_size > 20_000
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["fits"]["test2_thrust"]["outliers"] == 0
    assert {e["name"] for e in report["estimates"]} >= {"vane.c_m_delta", "rotor.c_tz[0] (C_Tz1)"}


def test_installed_identify_refuses_a_constant_input_csv_with_exit_2(tmp_path, base_log):
    log = base_log.copy()
    log.cmd_rotor_speed[:, 0] = 650.0
    csv_path = rig_data.write_csv(log, tmp_path / "bench.csv", comment="rotor 1 stuck")
    out = tmp_path / "never.yaml"
    proc = subprocess.run([str(LIB / "identify"), str(csv_path), "--tests", "2", "--out",
                           str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "REFUSED" in proc.stderr and "constant input: rotor 1 (upper)" in proc.stderr
    assert not out.exists()


def test_csv_with_a_missing_column_is_an_input_error(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("t_s,rotor_speed_1_rad_s\n0,1\n")
    assert tool.main([str(p), "--out", str(tmp_path / "x.yaml")]) == 1
    assert "missing CSV columns" in capsys.readouterr().err


def test_bag_without_the_topics_is_refused_as_empty(tmp_path, capsys, base_log):
    bag = tmp_path / "other_topics"
    rig_data.write_bag(base_log, bag, "some/cmd", "some/wrench")
    assert tool.main([str(bag), "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert "topics in the bag: some/cmd" in err and "the log is empty" in err


def test_settle_window_drops_transients(base_log):
    res = identify(base_log, PRIOR, IdentifyOptions(settle_s=0.3))
    steps = rig_data.schedule(PRIOR, RigConfig())
    changes = 1 + sum(steps[i][1:] != steps[i - 1][1:] for i in range(1, len(steps)))
    # 0.3 s after every command change at 100 Hz = 30 samples each
    assert res.samples.dropped["settling"] == changes * 30
    assert res.samples.n == base_log.ft_t_s.size - changes * 30


def test_truncated_bag_is_an_input_error_and_fits_after_bag_recover(tmp_path, capsys, base_log):
    from ductopus_ros.core.recording.recovery import recover_bag

    bag = tmp_path / "killed"
    rig_data.write_bag(base_log, bag, tool.COMMAND_TOPIC, tool.WRENCH_TOPIC)
    f = next(bag.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])     # the recorder was killed
    assert tool.main([str(bag), "--out", str(tmp_path / "x.yaml")]) == 1
    assert f"run `bag_recover {bag}` first" in capsys.readouterr().err
    recover_bag(bag)
    out = tmp_path / "t1.yaml"
    assert tool.main([str(bag), "--tests", "1", "--out", str(out)]) == 0   # Test 1 survived
    assert load_vehicle(out).vane.c_m_delta == pytest.approx(PRIOR.vane.c_m_delta, rel=0.02)


def test_command_jitter_is_not_a_change_but_a_ramp_makes_change_points():
    from ductopus_ros.core.offline.identify import command_change_points

    rng = np.random.default_rng(2)
    n = 200
    w = np.full((n, 2), 900.0) + rng.normal(0.0, 0.3, (n, 2))     # republished with jitter
    d = np.zeros((n, 4))
    assert np.all(command_change_points(w, d, IdentifyOptions()) == 0)
    w[:, 0] = np.linspace(300.0, 500.0, n)                         # 1 rad/s per command
    pts = np.unique(command_change_points(w, d, IdentifyOptions()))
    assert 90 <= pts.size <= 110                                   # a change every ~2 rad/s
