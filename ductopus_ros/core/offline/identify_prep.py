"""Preparing a bench log for the identification (``identify.py``), ROS-free.

The options (:class:`IdentifyOptions`), the findings a refused or doubtful log gets
(:class:`Finding`, :class:`BadLogError`), and :func:`prepare`: every F/T sample with the latest
command (zero-order hold), the samples right after a command change dropped, the wrench in the
body frame, and the checks for empty, non-finite or unit-confused logs, as :class:`Samples`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..util.params import spec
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


def spread_ok(x: np.ndarray, opts: IdentifyOptions) -> bool:
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    return peak > 0.0 and float(np.ptp(x)) / peak >= opts.min_relative_spread


