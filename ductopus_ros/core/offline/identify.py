"""Parameter identification on the test bench (paper Sec. VI-A), ROS-free.

The prototype is fixed upside-down on a six-axis force/torque sensor and driven with commanded
rotor speeds and vane angles:

* Test 1 holds both rotors near hover and deflects a vane pair to its mechanical limits: the
  torque vs the deflection difference gives C_Mdelta (``tau_x = C_Mdelta * ddelta_x``,
  ``ddelta_x = (delta_3 - delta_1) / 2``, ``ddelta_y = (delta_4 - delta_2) / 2``, eq. of Sec. III-E)
  and the maximum vane torque (the paper: 0.0014 and about 0.12 N m);
* Test 2 varies each motor's speed: the force along the rotor axis vs the speeds squared gives
  C_Tz1, C_Tz2 (``T = C_Tz1 W1^2 + C_Tz2 W2^2``), the torque about it C_Mz1, C_Mz2.

Every fit is linear least squares with an intercept per measured axis (it absorbs the sensor
bias and the vehicle's weight), robust to spikes (Tukey bisquare IRLS to find outliers, then
ordinary least squares on the inliers) with Student-t confidence intervals and residual figures.

The pipeline refuses bad logs instead of fitting them: no data, NaN/inf beyond a small
fraction, an input that never varies (constant speed in Test 2, no deflection in Test 1), both
motors moved together, too many outliers, and values that look like a unit off by 1000
(mN, N mm, rpm) — each as a :class:`Finding` with what was seen and what to do, raised together
in :class:`BadLogError`.

Sample selection (documented for the operator):

* each F/T sample gets the latest command (zero-order hold); samples less than ``settle_s`` after
  a command *change* are dropped (rotor and servo transients);
* Test 1 uses the samples whose rotor speeds are within ``test1_speed_tol`` of the median speed
  of the deflected samples; Test 2 the samples with all vanes neutral (|delta| <= ``neutral_vane_tol``).

The sensor wrench is brought into the body FRD frame by the mount rotation (``mount_rpy_deg``, the
body frame in the sensor frame) and moved from the sensor origin to the body reference point
(``mount_offset_m``): ``F_b = R^T F_s``, ``tau_b = R^T (tau_s - r x F_s)``. The thrust is ``-F_b,z``.

This module has the two tests' fits, the judging against the prior, :func:`identify` and the
parameter file; ``identify_prep.py`` the options, findings and log preparation,
``identify_fit.py`` the robust least squares. Their names are importable from here too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..util.params import ParameterError, VehicleParams, from_flat, to_flat
from .identify_fit import LinearFit, robust_linear_fit, t_quantile
from .identify_prep import (
    BadLogError,
    Finding,
    IdentifyOptions,
    Samples,
    command_change_points,
    prepare,
    spread_ok,
)
from .rig_data import RigLog

__all__ = ["BadLogError", "Finding", "IdentifyOptions", "IdentifyResult", "LinearFit", "Samples",
           "Test1Result", "Test2Result", "command_change_points", "identify",
           "parameter_file_text", "prepare", "recovery_errors", "robust_linear_fit", "t_quantile"]


# --- Test 1 ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    ci: float
    unit: str

    def __str__(self) -> str:
        return f"{self.name} = {self.value:.6g} +- {self.ci:.2g} {self.unit}"


@dataclass
class Test1Result:
    c_m_delta: Estimate
    deflection_max: Estimate
    max_torque: Estimate          # measured at the limits, intercept removed
    max_torque_model: float       # C_Mdelta * deflection_max * airspeed factor
    speed_rad_s: tuple[float, float]
    axes: tuple[str, ...]
    fit: LinearFit                # pooled fit
    per_axis: dict[str, LinearFit]
    deflection: dict[str, np.ndarray]   # per axis, the regressor (ddelta * airspeed factor)
    torque: dict[str, np.ndarray]       # per axis, measured body torque


def vane_deflection_differences(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ddelta_x, ddelta_y) = ((d3 - d1) / 2, (d4 - d2) / 2): the paper's allocation variables."""
    return 0.5 * (d[:, 2] - d[:, 0]), 0.5 * (d[:, 3] - d[:, 1])


def fit_test1(s: Samples, prior: VehicleParams, opts: IdentifyOptions,
              findings: list[Finding]) -> Test1Result | None:
    ddx, ddy = vane_deflection_differences(s.d)
    deflected = np.maximum(np.abs(ddx), np.abs(ddy)) > opts.neutral_vane_tol
    if not np.any(deflected):
        findings.append(Finding("error", "test1", "constant_input",
                                "constant input: no vane is ever deflected (all |delta| <= "
                                f"{opts.neutral_vane_tol:g} units), so C_Mdelta cannot be "
                                "identified. Test 1 deflects a vane pair (1/3 or 2/4) to its "
                                "limits at constant near-hover rotor speed."))
        return None
    w_ref = np.median(s.w[deflected], axis=0)
    at_speed = np.all(np.abs(s.w - w_ref) <= opts.test1_speed_tol * np.maximum(w_ref, 1.0),
                      axis=1)
    t1 = s.subset(at_speed)
    ddx, ddy = ddx[at_speed], ddy[at_speed]
    if prior.vane.airspeed_scaling:
        factor = np.mean(t1.w ** 2, axis=1) / prior.vane.hover_speed_ref_rad_s ** 2
    else:
        factor = np.ones(t1.n)
    if float(np.min(w_ref)) < 0.3 * prior.vane.hover_speed_ref_rad_s:
        findings.append(Finding("warning", "test1", "speed",
                                f"vanes deflected at rotor speeds {w_ref.round(0).tolist()} rad/s, "
                                f"far below hover ({prior.vane.hover_speed_ref_rad_s:g}); the "
                                "vane torque is small there and the fit noisy"))
    regs = {"roll": ddx * factor, "pitch": ddy * factor}
    torques = {"roll": t1.tau_b[:, 0], "pitch": t1.tau_b[:, 1]}
    axes = tuple(a for a in ("roll", "pitch") if spread_ok(regs[a], opts)
                 and np.max(np.abs(regs[a])) > opts.neutral_vane_tol * 0.5)
    if not axes:
        findings.append(Finding("error", "test1", "constant_input",
                                "constant input: the vane deflection hardly varies at the test "
                                f"speed {w_ref.round(0).tolist()} rad/s (ddelta_x spans "
                                f"{np.ptp(ddx):.3g}, ddelta_y {np.ptp(ddy):.3g} units); deflect a "
                                "vane pair through its range, both ways, at constant speed"))
        return None
    per_axis: dict[str, LinearFit] = {}
    for a in axes:
        f = robust_linear_fit(np.column_stack([regs[a], np.ones(t1.n)]), torques[a],
                              (f"C_Mdelta_{a}", f"bias_tau_{a}"), opts, "test1", findings)
        if f is None:
            return None
        per_axis[a] = f
    if len(axes) == 2:
        n = t1.n
        X = np.zeros((2 * n, 3))
        X[:n, 0], X[n:, 0] = regs["roll"], regs["pitch"]
        X[:n, 1], X[n:, 2] = 1.0, 1.0
        y = np.concatenate([torques["roll"], torques["pitch"]])
        pooled = robust_linear_fit(X, y, ("C_Mdelta", "bias_tau_x", "bias_tau_y"), opts, "test1",
                                   findings)
        if pooled is None:
            return None
        ratio = per_axis["roll"].coef[0] / per_axis["pitch"].coef[0]
        if abs(ratio - 1.0) > 0.1:
            findings.append(Finding("warning", "test1", "asymmetry",
                                    f"roll and pitch vane effectiveness differ by "
                                    f"{100 * (ratio - 1):+.1f} % (C_Mdelta roll "
                                    f"{per_axis['roll'].coef[0]:.4g}, pitch "
                                    f"{per_axis['pitch'].coef[0]:.4g}); the pooled value is used"))
    else:
        a = axes[0]
        f = per_axis[a]
        pooled = LinearFit(("C_Mdelta", f"bias_tau_{'x' if a == 'roll' else 'y'}"), f.coef, f.ci,
                           f.stderr, f.X, f.y, f.inlier, f.residual_rms, f.residual_max, f.r2,
                           f.confidence)
    c = pooled.value("C_Mdelta")
    # Deflection limit and maximum torque: the samples at the largest deflections.
    ext_d, ext_tau = [], []
    raw = {"roll": ddx, "pitch": ddy}
    for a in axes:
        fa = per_axis[a]
        dd = raw[a]
        ext = np.abs(dd) >= opts.extreme_fraction * float(np.max(np.abs(dd)))
        ext &= fa.inlier
        ext_d.append(np.abs(dd[ext]))
        ext_tau.append(np.abs(torques[a][ext] - fa.coef[1]))
    ed, et = np.concatenate(ext_d), np.concatenate(ext_tau)
    if ed.size < 2:
        findings.append(Finding("error", "test1", "limits",
                                f"only {ed.size} clean samples at the largest deflection: hold "
                                "the vanes at their limits longer (the paper's maximum torque)"))
        return None
    tq = t_quantile(0.5 + opts.confidence / 2.0, max(ed.size - 1, 1))
    dmax = Estimate("vane.deflection_max", float(ed.mean()),
                    float(tq * ed.std(ddof=1) / math.sqrt(ed.size)), "unit")
    tmax = Estimate("max vane torque", float(et.mean()),
                    float(tq * et.std(ddof=1) / math.sqrt(et.size)), "N m")
    model_tmax = c * dmax.value * float(np.mean(factor))
    return Test1Result(
        Estimate("vane.c_m_delta", c, pooled.interval("C_Mdelta"), "N m/unit"), dmax, tmax,
        model_tmax, (float(w_ref[0]), float(w_ref[1])), axes, pooled, per_axis,
        {a: regs[a] for a in axes}, {a: torques[a] for a in axes})


# --- Test 2 ------------------------------------------------------------------------------------

@dataclass
class Test2Result:
    thrust: LinearFit     # names C_Tz1, C_Tz2, bias_thrust
    torque: LinearFit     # names C_Mz1, C_Mz2, bias_tau_z

    def estimates(self) -> list[Estimate]:
        return [Estimate("rotor.c_tz[0] (C_Tz1)", self.thrust.value("C_Tz1"),
                         self.thrust.interval("C_Tz1"), "N/(rad/s)^2"),
                Estimate("rotor.c_tz[1] (C_Tz2)", self.thrust.value("C_Tz2"),
                         self.thrust.interval("C_Tz2"), "N/(rad/s)^2"),
                Estimate("rotor.c_mz[0] (C_Mz1)", self.torque.value("C_Mz1"),
                         self.torque.interval("C_Mz1"), "N m/(rad/s)^2"),
                Estimate("rotor.c_mz[1] (C_Mz2)", self.torque.value("C_Mz2"),
                         self.torque.interval("C_Mz2"), "N m/(rad/s)^2")]


def fit_test2(s: Samples, opts: IdentifyOptions, findings: list[Finding]) -> Test2Result | None:
    neutral = np.all(np.abs(s.d) <= opts.neutral_vane_tol, axis=1)
    t2 = s.subset(neutral)
    if t2.n == 0:
        findings.append(Finding("error", "test2", "empty",
                                "no sample with the vanes neutral: Test 2 sweeps the motor "
                                "speeds with all vanes at 0"))
        return None
    w2 = t2.w ** 2
    bad = False
    for k in (0, 1):
        if not spread_ok(w2[:, k], opts):
            w = t2.w[:, k]
            findings.append(Finding("error", "test2", "constant_input",
                                    f"constant input: rotor {k + 1} ({'upper' if k == 0 else 'lower'}"
                                    f") speed stays within {w.min():.1f}..{w.max():.1f} rad/s over "
                                    f"{t2.n} samples, so C_Tz{k + 1} and C_Mz{k + 1} cannot be "
                                    "identified. Test 2 varies each motor's speed (e.g. 300 to "
                                    "1300 rad/s in steps) while the other is held."))
            bad = True
    if bad:
        return None
    corr = float(np.corrcoef(w2[:, 0], w2[:, 1])[0, 1])
    if abs(corr) > opts.max_correlation:
        findings.append(Finding("error", "test2", "collinear",
                                f"the two motors' speeds moved together (correlation of W1^2 and "
                                f"W2^2 = {corr:.4f}): their coefficients cannot be told apart. "
                                "Vary one motor while the other is held, then the other."))
        return None
    X = np.column_stack([w2, np.ones(t2.n)])
    thrust = robust_linear_fit(X, -t2.f_b[:, 2], ("C_Tz1", "C_Tz2", "bias_thrust"), opts,
                               "test2", findings)
    torque = robust_linear_fit(X, t2.tau_b[:, 2], ("C_Mz1", "C_Mz2", "bias_tau_z"), opts,
                               "test2", findings)
    if thrust is None or torque is None:
        return None
    return Test2Result(thrust, torque)


# --- judging against the prior and assembling ---------------------------------------------------

def _judge(name: str, value: float, prior: float, opts: IdentifyOptions, where: str,
           positive: bool, findings: list[Finding]) -> None:
    if positive and value <= 0.0:
        findings.append(Finding("error", where, "sign",
                                f"{name} = {value:.4g} is not positive: the measured axis is "
                                "reversed; check mount_rpy_deg (the body frame in the sensor "
                                "frame) or the vane numbering"))
        return
    if prior == 0.0 or value == 0.0:
        return
    ratio = abs(value / prior)
    dec = math.log10(ratio)
    if 2.4 <= abs(dec) <= 3.6 or 5.4 <= abs(dec) <= 6.6:
        findings.append(Finding("error", where, "units",
                                f"{name} = {value:.4g} is {ratio:.3g} x the prior {prior:.4g}: a "
                                "unit off by 1000 (force in mN, torque in N mm, speed in mrad/s "
                                "or krpm -> 10^6)? Fix the log units (--*-scale options)"))
    elif ratio > opts.prior_factor_warn or ratio < 1.0 / opts.prior_factor_warn:
        findings.append(Finding("warning", where, "prior",
                                f"{name} = {value:.4g} is {ratio:.3g} x the prior {prior:.4g}; "
                                "check the units and the set-up before flying with it"))
    if not positive and np.sign(value) != np.sign(prior):
        findings.append(Finding("warning", where, "sign",
                                f"{name} = {value:.4g} has the opposite sign of the prior "
                                f"{prior:.4g}: rotor spin directions or the mount yaw flipped?"))


@dataclass
class IdentifyResult:
    prior: VehicleParams
    vehicle: VehicleParams            # the prior with the identified values in
    test1: Test1Result | None
    test2: Test2Result | None
    samples: Samples
    findings: list[Finding]
    options: IdentifyOptions

    def estimates(self) -> list[Estimate]:
        out: list[Estimate] = []
        if self.test1 is not None:
            out += [self.test1.c_m_delta, self.test1.deflection_max, self.test1.max_torque]
        if self.test2 is not None:
            out += self.test2.estimates()
        return out

    def summary(self) -> str:
        lines = [f"samples used: {self.samples.n} (dropped: "
                 + ", ".join(f"{k} {v}" for k, v in self.samples.dropped.items()) + ")"]
        if self.test1 is not None:
            t = self.test1
            lines.append(f"Test 1 (vanes, {', '.join(t.axes)}, rotors at "
                         f"{t.speed_rad_s[0]:.0f}/{t.speed_rad_s[1]:.0f} rad/s): "
                         f"n = {t.fit.n}, outliers {t.fit.n_outliers}, residual rms "
                         f"{t.fit.residual_rms:.3g} N m, R^2 {t.fit.r2:.5f}")
            lines += [f"  {e}" for e in (t.c_m_delta, t.deflection_max, t.max_torque)]
            lines.append(f"  model max torque C_Mdelta * deflection_max = "
                         f"{t.max_torque_model:.4g} N m")
        if self.test2 is not None:
            for label, f, unit in (("thrust", self.test2.thrust, "N"),
                                   ("yaw torque", self.test2.torque, "N m")):
                lines.append(f"Test 2 {label}: n = {f.n}, outliers {f.n_outliers}, residual rms "
                             f"{f.residual_rms:.3g} {unit}, max {f.residual_max:.3g} {unit}, "
                             f"R^2 {f.r2:.5f}")
            lines += [f"  {e}" for e in self.test2.estimates()]
        lines += [str(f) for f in self.findings]
        return "\n".join(lines)


#: the default options (a frozen dataclass: one shared instance is safe)
DEFAULT_OPTIONS = IdentifyOptions()


def identify(log: RigLog, prior: VehicleParams, opts: IdentifyOptions = DEFAULT_OPTIONS,
             tests: Sequence[int] = (1, 2)) -> IdentifyResult:
    """Fit the requested tests; raise :class:`BadLogError` with every finding if any is an error."""
    if not tests or any(t not in (1, 2) for t in tests):
        raise ValueError(f"tests = {list(tests)}: expected a selection of 1 and 2")
    samples, findings = prepare(log, opts)
    if samples is None:
        raise BadLogError(findings)
    t1 = fit_test1(samples, prior, opts, findings) if 1 in tests else None
    t2 = fit_test2(samples, opts, findings) if 2 in tests else None
    if t1 is not None:
        _judge("C_Mdelta", t1.c_m_delta.value, prior.vane.c_m_delta, opts, "test1", True,
               findings)
    if t2 is not None:
        for k in (0, 1):
            _judge(f"C_Tz{k + 1}", t2.thrust.coef[k], prior.rotor.c_tz[k], opts, "test2", True,
                   findings)
            _judge(f"C_Mz{k + 1}", t2.torque.coef[k], prior.rotor.c_mz[k], opts, "test2", False,
                   findings)
    if any(f.level == "error" for f in findings):
        raise BadLogError(findings)
    vehicle = prior
    try:
        if t1 is not None:
            vehicle = _validated(replace(vehicle, vane=replace(
                vehicle.vane, c_m_delta=t1.c_m_delta.value,
                deflection_max=t1.deflection_max.value)))
        if t2 is not None:
            vehicle = _validated(replace(vehicle, rotor=replace(
                vehicle.rotor, c_tz=(float(t2.thrust.coef[0]), float(t2.thrust.coef[1])),
                c_mz=(float(t2.torque.coef[0]), float(t2.torque.coef[1])))))
    except (ParameterError, ValueError) as exc:
        findings.append(Finding("error", "result", "validation",
                                f"the identified values do not pass the parameter validation: "
                                f"{exc}"))
        raise BadLogError(findings) from exc
    return IdentifyResult(prior, vehicle, t1, t2, samples, findings, opts)


def _validated(v: VehicleParams) -> VehicleParams:
    """Round-trip through the project's parameter validation (bounds, signs, lengths)."""
    return from_flat(VehicleParams, to_flat(v), allow_unknown=True)


# --- writing a parameter file -------------------------------------------------------------------

def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        text = f"{v:.10g}"
        return text if ("." in text or "e" in text or "inf" in text or "nan" in text) else text + ".0"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def parameter_file_text(result: IdentifyResult, sources: Sequence[str], prior_source: str,
                        stamp: str = "") -> str:
    """A ROS 2 parameter file in the form of config/ductopus.yaml (``/**: ros__parameters:``)
    with the identified values in and a comment saying where every identified value came from."""
    from ..util.params import describe

    v = result.vehicle
    flat = to_flat(v)
    docs = describe(VehicleParams)
    notes: dict[str, str] = {}
    conf = f"{100 * result.options.confidence:g} %"
    if result.test1 is not None:
        t = result.test1
        notes["vane.c_m_delta"] = (f"IDENTIFIED Test 1: {t.c_m_delta.value:.6g} +- "
                                   f"{t.c_m_delta.ci:.2g} ({conf}), rms {t.fit.residual_rms:.3g} N m")
        notes["vane.deflection_max"] = (f"IDENTIFIED Test 1: limit reached {t.deflection_max.value:.4g}"
                                        f" +- {t.deflection_max.ci:.2g}; max torque "
                                        f"{t.max_torque.value:.4g} +- {t.max_torque.ci:.2g} N m")
    if result.test2 is not None:
        th, tq = result.test2.thrust, result.test2.torque
        notes["rotor.c_tz"] = (f"IDENTIFIED Test 2: +- [{th.ci[0]:.2g}, {th.ci[1]:.2g}] ({conf}), "
                               f"rms {th.residual_rms:.3g} N")
        notes["rotor.c_mz"] = (f"IDENTIFIED Test 2: +- [{tq.ci[0]:.2g}, {tq.ci[1]:.2g}] ({conf}), "
                               f"rms {tq.residual_rms:.3g} N m")
    lines = [
        "# Ductopus vehicle parameters, ROS 2 parameter-file form (as config/ductopus.yaml),",
        "# written by the `identify` tool from bench logs (paper Sec. VI-A).",
        f"# Logs: {', '.join(sources)}",
        f"# Prior (all values not identified): {prior_source}",
    ]
    if stamp:
        lines.append(f"# Written: {stamp}")
    for f in result.findings:
        lines.append(f"# {f}")
    lines += ["/**:", "  ros__parameters:"]
    group = None
    for key, value in flat.items():
        g, _, name = key.partition(".")
        if g != group:
            lines.append(f"    {g}:")
            group = g
        unit, doc = docs[key]
        comment = notes.get(key, f"{unit}; {doc}" if unit else doc)
        lines.append(f"      {name}: {_fmt(value)}  # {comment}")
    return "\n".join(lines) + "\n"


def recovery_errors(result: IdentifyResult, truth: VehicleParams) -> dict[str, float]:
    """Relative error of every identified coefficient against a known truth (for tests/demos)."""
    out: dict[str, float] = {}
    if result.test1 is not None:
        out["c_m_delta"] = result.vehicle.vane.c_m_delta / truth.vane.c_m_delta - 1.0
        out["deflection_max"] = result.vehicle.vane.deflection_max / truth.vane.deflection_max - 1.0
        out["max_torque"] = result.test1.max_torque.value / truth.vane.max_torque_n_m - 1.0
    if result.test2 is not None:
        for k in (0, 1):
            out[f"c_tz{k + 1}"] = result.vehicle.rotor.c_tz[k] / truth.rotor.c_tz[k] - 1.0
            out[f"c_mz{k + 1}"] = result.vehicle.rotor.c_mz[k] / truth.rotor.c_mz[k] - 1.0
    return out

