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
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from statistics import NormalDist
from typing import Sequence

import numpy as np

from ..util.params import ParameterError, VehicleParams, from_flat, spec, to_flat
from .rig_data import RigLog, mount_rotation


class BadLogError(ValueError):
    """The log cannot be fitted honestly; ``findings`` says why (each with what to do)."""

    def __init__(self, findings: Sequence["Finding"]) -> None:
        self.findings = list(findings)
        errors = [f for f in self.findings if f.level == "error"]
        super().__init__("bench log refused:\n" + "\n".join(f"  - {f}" for f in errors))


@dataclass(frozen=True)
class Finding:
    level: str      # "error" (refused), "warning" (fitted, look at it), "info"
    where: str      # "log", "test1", "test2"
    code: str       # empty, nonfinite, constant_input, collinear, outliers, units, prior, sign, ...
    message: str

    def __str__(self) -> str:
        return f"[{self.level}] {self.where}: {self.message}"


@dataclass(frozen=True)
class IdentifyOptions:
    """How bench logs are cut, transformed, fitted and judged."""

    settle_s: float = spec(0.3, "s", "drop F/T samples this soon after a command change", lo=0.0)
    mount_rpy_deg: tuple[float, ...] = spec(
        (0.0, 0.0, 0.0), "deg", "body FRD frame in the sensor frame (ZYX roll, pitch, yaw); zero "
        "for the inverted vehicle, nose along the sensor x, on a z-up sensor", length=3)
    mount_offset_m: tuple[float, ...] = spec(
        (0.0, 0.0, 0.0), "m", "body wrench reference point in the sensor frame (lever arm)",
        length=3)
    change_tol_rad_s: float = spec(2.0, "rad/s", "a rotor speed command moving more than this "
                                   "is a command change (starts a settle window)", lo=0.0)
    change_tol_vane: float = spec(0.2, "unit", "a vane command moving more than this is a "
                                  "command change", lo=0.0)
    confidence: float = spec(0.95, "1", "confidence level of the intervals", lo=0.5, hi=0.9999)
    outlier_threshold: float = spec(6.0, "sigma", "residual beyond this many robust sigmas = "
                                    "outlier", lo=2.0)
    max_outlier_fraction: float = spec(0.05, "1", "refuse a fit with more outliers than this",
                                       lo=0.0, hi=0.5)
    max_nonfinite_fraction: float = spec(0.05, "1", "refuse a log with more NaN/inf rows", lo=0.0,
                                         hi=0.5)
    min_samples: int = spec(30, "", "fewest samples a fit accepts", lo=5)
    neutral_vane_tol: float = spec(0.5, "unit", "|delta| at or below this counts as neutral",
                                   lo=0.0)
    test1_speed_tol: float = spec(0.03, "1", "Test 1: rotor speed within this fraction of the "
                                  "deflection speed", lo=0.001, hi=0.5)
    extreme_fraction: float = spec(0.98, "1", "Test 1: deflections within this fraction of the "
                                   "largest count as 'at the limit'", lo=0.5, hi=1.0)
    min_relative_spread: float = spec(0.1, "1", "an input whose (max - min) / max|x| is below "
                                      "this is constant", lo=0.0, hi=1.0)
    max_correlation: float = spec(0.995, "1", "Test 2: refuse when W1^2 and W2^2 correlate more",
                                  lo=0.5, hi=1.0)
    prior_factor_warn: float = spec(5.0, "1", "warn when a coefficient differs from the prior "
                                    "by more than this factor", lo=1.0)
    force_max_plausible_n: float = spec(300.0, "N", "larger forces mean a unit error (mN?)",
                                        lo=0.0, lo_open=True)
    torque_max_plausible_n_m: float = spec(30.0, "N m", "larger torques mean N mm", lo=0.0,
                                           lo_open=True)
    speed_max_plausible_rad_s: float = spec(6000.0, "rad/s", "faster rotor speeds mean rpm or "
                                            "x1000", lo=0.0, lo_open=True)
    vane_max_plausible: float = spec(1000.0, "unit", "larger vane angles mean a unit error",
                                     lo=0.0, lo_open=True)
    force_min_plausible_n: float = spec(0.05, "N", "a force range below this while the rotors "
                                        "spin means kN (or a dead sensor)", lo=0.0)


# --- statistics -------------------------------------------------------------------------------

def t_quantile(p: float, dof: int) -> float:
    """Student-t quantile (Cornish-Fisher expansion, Abramowitz & Stegun 26.7.5; error < 1e-4
    for dof >= 5)."""
    if dof < 1:
        raise ValueError(f"dof = {dof}: expected >= 1")
    z = NormalDist().inv_cdf(p)
    n = float(dof)
    g1 = (z ** 3 + z) / 4.0
    g2 = (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96.0
    g3 = (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384.0
    g4 = (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / 92160.0
    return z + g1 / n + g2 / n ** 2 + g3 / n ** 3 + g4 / n ** 4


@dataclass
class LinearFit:
    """y = X beta, fitted on the inliers; CIs at ``confidence``."""

    names: tuple[str, ...]
    coef: np.ndarray
    ci: np.ndarray            # half-width of the confidence interval
    stderr: np.ndarray
    X: np.ndarray
    y: np.ndarray
    inlier: np.ndarray        # bool mask
    residual_rms: float       # inliers
    residual_max: float       # inliers, absolute
    r2: float
    confidence: float

    @property
    def n(self) -> int:
        return int(self.y.size)

    @property
    def n_outliers(self) -> int:
        return int(np.count_nonzero(~self.inlier))

    def predict(self, X: np.ndarray | None = None) -> np.ndarray:
        return (self.X if X is None else X) @ self.coef

    @property
    def residuals(self) -> np.ndarray:
        return self.y - self.predict()

    def value(self, name: str) -> float:
        return float(self.coef[self.names.index(name)])

    def interval(self, name: str) -> float:
        return float(self.ci[self.names.index(name)])


def robust_linear_fit(X: np.ndarray, y: np.ndarray, names: Sequence[str], opts: IdentifyOptions,
                      where: str, findings: list[Finding]) -> LinearFit | None:
    """Least squares with outlier detection; appends findings; None when the fit is refused."""
    n, p = X.shape
    if n < max(opts.min_samples, p + 5):
        findings.append(Finding("error", where, "too_few_samples",
                                f"{n} usable samples for {', '.join(names)}; need at least "
                                f"{max(opts.min_samples, p + 5)}. Log longer holds, or lower "
                                "settle_s if the transients are short."))
        return None
    scale = np.max(np.abs(X), axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    beta = np.linalg.lstsq(Xs, y, rcond=None)[0]
    c = 4.685
    sigma = 0.0
    for _ in range(50):  # Tukey bisquare IRLS
        r = y - Xs @ beta
        sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        if sigma <= 1e-15:
            break
        u = r / (c * sigma)
        w = np.where(np.abs(u) < 1.0, (1.0 - u ** 2) ** 2, 0.0)
        sw = np.sqrt(w)
        new = np.linalg.lstsq(Xs * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, beta, rtol=1e-10, atol=1e-14):
            beta = new
            break
        beta = new
    r = y - Xs @ beta
    inlier = np.ones(n, dtype=bool) if sigma <= 1e-15 else np.abs(r) <= opts.outlier_threshold * sigma
    n_out = n - int(np.count_nonzero(inlier))
    if n_out:
        frac = n_out / n
        level = "error" if frac > opts.max_outlier_fraction else "warning"
        findings.append(Finding(level, where, "outliers",
                                f"{n_out} of {n} samples ({100 * frac:.1f} %) lie more than "
                                f"{opts.outlier_threshold:g} robust sigmas ({sigma:.3g}) off the "
                                f"fit of {names[0]}; "
                                + ("they were left out of the fit (marked in the plots)"
                                   if level == "warning" else
                                   f"more than {100 * opts.max_outlier_fraction:g} % means a bad "
                                   "log (sensor spikes, loose mount, wrong topic?)")))
        if level == "error":
            return None
    Xi, yi = Xs[inlier], y[inlier]
    dof = Xi.shape[0] - p
    if dof < 3 or np.linalg.matrix_rank(Xi) < p:
        findings.append(Finding("error", where, "singular",
                                f"the inputs of {', '.join(names)} do not determine the fit "
                                f"({Xi.shape[0]} inlier samples, rank {np.linalg.matrix_rank(Xi)}"
                                f" of {p}): vary every input independently"))
        return None
    bs, *_ = np.linalg.lstsq(Xi, yi, rcond=None)
    res = yi - Xi @ bs
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.inv(Xi.T @ Xi)
    se = np.sqrt(np.diag(cov)) / scale
    coef = bs / scale
    tq = t_quantile(0.5 + opts.confidence / 2.0, dof)
    ss_tot = float(np.sum((yi - yi.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else 1.0
    return LinearFit(tuple(names), coef, tq * se, se, X, y, inlier,
                     float(np.sqrt(np.mean(res ** 2))), float(np.max(np.abs(res))), r2,
                     opts.confidence)


# --- preparing a log ----------------------------------------------------------------------------

@dataclass
class Samples:
    """F/T samples with the command in effect, body frame, after cleaning."""

    t_s: np.ndarray
    w: np.ndarray        # (n, 2) commanded rotor speeds, rad/s
    d: np.ndarray        # (n, 4) commanded vane angles, units
    f_b: np.ndarray      # (n, 3) N, body FRD (includes bias and weight)
    tau_b: np.ndarray    # (n, 3) N m, body FRD
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.t_s.size)

    def subset(self, mask: np.ndarray) -> "Samples":
        return Samples(self.t_s[mask], self.w[mask], self.d[mask], self.f_b[mask],
                       self.tau_b[mask], dict(self.dropped))


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        a2 = a.reshape(a.shape[0], -1)
        ok &= np.all(np.isfinite(a2), axis=1)
    return ok


def _unit_checks(log: RigLog, opts: IdentifyOptions, findings: list[Finding]) -> None:
    w_max = float(np.max(np.abs(log.cmd_rotor_speed))) if log.cmd_rotor_speed.size else 0.0
    d_max = float(np.max(np.abs(log.cmd_vane))) if log.cmd_vane.size else 0.0
    f_max = float(np.max(np.abs(log.force_n))) if log.force_n.size else 0.0
    t_max = float(np.max(np.abs(log.torque_n_m))) if log.torque_n_m.size else 0.0
    f_range = float(np.max(np.ptp(log.force_n, axis=0))) if log.force_n.size else 0.0
    if w_max > opts.speed_max_plausible_rad_s:
        findings.append(Finding("error", "log", "units",
                                f"rotor speeds up to {w_max:.4g}: expected rad/s (at most "
                                f"{opts.speed_max_plausible_rad_s:g}); rpm (x 9.55) or a factor "
                                "1000? Rescale with --speed-scale (rpm: 0.10472)."))
    if d_max > opts.vane_max_plausible:
        findings.append(Finding("error", "log", "units",
                                f"vane angles up to {d_max:.4g}: expected vane units (limit near "
                                "86); a factor 1000 (milli-units)? Rescale with --vane-scale."))
    if f_max > opts.force_max_plausible_n:
        findings.append(Finding("error", "log", "units",
                                f"forces up to {f_max:.4g}: expected N (this vehicle makes about "
                                f"30 N); the log looks like mN. Rescale with --force-scale 0.001."))
    if t_max > opts.torque_max_plausible_n_m:
        findings.append(Finding("error", "log", "units",
                                f"torques up to {t_max:.4g}: expected N m (vanes make about "
                                "0.12 N m); the log looks like N mm. Rescale with --torque-scale "
                                "0.001."))
    if w_max > 200.0 and f_range < opts.force_min_plausible_n:
        findings.append(Finding("error", "log", "units",
                                f"the force varies by only {f_range:.3g} while the rotors reach "
                                f"{w_max:.0f} rad/s: expected N; kN (factor 1000), or a dead "
                                "sensor? Rescale with --force-scale 1000 if the log is in kN."))


def command_change_points(w: np.ndarray, d: np.ndarray, opts: IdentifyOptions) -> np.ndarray:
    """For each command, the index of the last command *change* at or before it.

    A change is a rotor speed more than ``change_tol_rad_s`` or a vane angle more than
    ``change_tol_vane`` away from the command at the previous change, so republished or jittering
    commands are not changes and a slow ramp makes a change point every tolerance step.
    """
    out = np.zeros(w.shape[0], dtype=np.int64)
    ref = 0
    for i in range(1, w.shape[0]):
        if (np.any(np.abs(w[i] - w[ref]) > opts.change_tol_rad_s)
                or np.any(np.abs(d[i] - d[ref]) > opts.change_tol_vane)):
            ref = i
        out[i] = ref
    return out


def prepare(log: RigLog, opts: IdentifyOptions) -> tuple[Samples | None, list[Finding]]:
    """Clean, align and transform a log; (None, findings) when it is unusable."""
    findings: list[Finding] = []
    nc, ns = log.cmd_t_s.size, log.ft_t_s.size
    if nc == 0 or ns == 0:
        what = []
        if nc == 0:
            what.append("no actuator commands (ActuatorCommand messages / command columns)")
        if ns == 0:
            what.append("no force/torque samples (WrenchStamped messages / F/T columns)")
        findings.append(Finding("error", "log", "empty",
                                "the log is empty: " + " and ".join(what) +
                                "; check the topic names (--command-topic, --wrench-topic)"))
        return None, findings
    ok_c = _finite_rows(log.cmd_t_s, log.cmd_rotor_speed, log.cmd_vane)
    ok_s = _finite_rows(log.ft_t_s, log.force_n, log.torque_n_m)
    bad_c, bad_s = nc - int(ok_c.sum()), ns - int(ok_s.sum())
    if bad_c or bad_s:
        frac = max(bad_c / nc, bad_s / ns)
        level = "error" if frac > opts.max_nonfinite_fraction else "warning"
        findings.append(Finding(level, "log", "nonfinite",
                                f"NaN/inf in {bad_c} of {nc} commands and {bad_s} of {ns} F/T "
                                f"samples ({100 * frac:.1f} %); "
                                + ("those rows were dropped" if level == "warning" else
                                   f"more than {100 * opts.max_nonfinite_fraction:g} % means a "
                                   "broken logger or sensor link: fix the log, do not fit it")))
        if level == "error":
            return None, findings
    log = RigLog(log.cmd_t_s[ok_c], log.cmd_rotor_speed[ok_c], log.cmd_vane[ok_c],
                   log.ft_t_s[ok_s], log.force_n[ok_s], log.torque_n_m[ok_s])
    if log.cmd_t_s.size == 0 or log.ft_t_s.size == 0:
        findings.append(Finding("error", "log", "empty", "no finite samples left"))
        return None, findings
    _unit_checks(log, opts, findings)
    if any(f.level == "error" for f in findings):
        return None, findings
    oc, os_ = np.argsort(log.cmd_t_s, kind="stable"), np.argsort(log.ft_t_s, kind="stable")
    cmd_t, cmd_w, cmd_d = log.cmd_t_s[oc], log.cmd_rotor_speed[oc], log.cmd_vane[oc]
    ft_t, f_s, tau_s = log.ft_t_s[os_], log.force_n[os_], log.torque_n_m[os_]
    idx = np.searchsorted(cmd_t, ft_t, side="right") - 1
    before = int(np.count_nonzero(idx < 0))
    change_idx = command_change_points(cmd_w, cmd_d, opts)
    keep = idx >= 0
    idx_k = np.where(keep, idx, 0)
    since = ft_t - cmd_t[change_idx[idx_k]]
    settling = keep & (since < opts.settle_s)
    keep &= ~settling
    r = mount_rotation(opts.mount_rpy_deg)
    offset = np.asarray(opts.mount_offset_m, dtype=float)
    f_b = f_s @ r                                 # rows: R^T f
    tau_b = (tau_s - np.cross(offset, f_s)) @ r
    s = Samples(ft_t[keep], cmd_w[idx[keep]], cmd_d[idx[keep]], f_b[keep], tau_b[keep],
                {"nonfinite_commands": bad_c, "nonfinite_ft": bad_s,
                 "before_first_command": before, "settling": int(np.count_nonzero(settling))})
    if s.n == 0:
        findings.append(Finding("error", "log", "empty",
                                f"no F/T sample is {opts.settle_s:g} s after a command change "
                                "while a command is in effect; do the two streams overlap in "
                                "time?"))
        return None, findings
    return s, findings


def _spread_ok(x: np.ndarray, opts: IdentifyOptions) -> bool:
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    return peak > 0.0 and float(np.ptp(x)) / peak >= opts.min_relative_spread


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
    axes = tuple(a for a in ("roll", "pitch") if _spread_ok(regs[a], opts)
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
        if not _spread_ok(w2[:, k], opts):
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


def identify(log: RigLog, prior: VehicleParams, opts: IdentifyOptions = IdentifyOptions(),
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

