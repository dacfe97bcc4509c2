"""Flight metrics of the paper's experiment (Sec. VI-B), from sampled signals. No rclpy.

Used by ``scenario_runner`` (on what it received from the graph) and by the benchmarks (on the
core simulator's output), so both report the same numbers in the same way:

- per stage and axis: RMS and peak attitude tracking error (reference minus measured, yaw
  wrapped to (-pi, pi]);
- per load attach: peak attitude deviation from the reference after the attach, recovery time
  (attach -> the deviation stays below the threshold, 0.5 deg by default), the vane authority
  used (|roll/pitch vane torque| / maximum vane torque, peak and settled), and the estimated vs
  true load mass;
- integral of absolute error (IAE) for controller comparisons.

Deviation is the largest absolute error over the three axes at each sample, so a load on any
slot is judged the same way.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from ..util.frames import wrap_angles
from .scenario import AXES, Criteria


def tracking_error(reference: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(N, 3) error reference - measured in rad; yaw (column 2) wrapped."""
    ref = np.asarray(reference, dtype=float).reshape(-1, 3)
    meas = np.asarray(measured, dtype=float).reshape(-1, 3)
    if ref.shape != meas.shape:
        raise ValueError(f"reference {ref.shape} and measured {meas.shape} must have the same shape")
    err = ref - meas
    err[:, 2] = wrap_angles(err[:, 2])
    return err


def iae(t: np.ndarray, err: np.ndarray) -> float:
    """Integral of |err| over time (trapezoid rule), in err units x s."""
    t = np.asarray(t, dtype=float)
    e = np.abs(np.asarray(err, dtype=float))
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(t)))


@dataclass(frozen=True)
class AxisMetrics:
    stage: str
    axis: str
    rms_deg: float
    peak_deg: float
    iae_deg_s: float
    samples: int


@dataclass(frozen=True)
class AttachMetrics:
    """Response to one load attach."""

    number: int                       # 1, 2, ... in scenario order
    stage: str
    slots: tuple[int, ...]
    mass_declared_kg: float
    mass_true_kg: float               # what the sim holds (NaN: unknown)
    mass_estimated_kg: float          # slot manager's estimate at the end of the window (NaN: none)
    t_attach_s: float
    peak_deviation_deg: float
    peak_axis: str
    recovery_s: float                 # inf: not back below the threshold within the window
    iae_deg_s: float
    vane_authority_peak: float        # 0..1 of the maximum vane torque, during the window
    vane_authority_settled: float     # mean over the last quarter of the window
    vane_authority_predicted: float   # slot manager's prediction after the attach (NaN: none)
    held: bool                        # the load was still attached at the end of the run

    @property
    def mass_error(self) -> float:
        """Relative error of the estimate against the true (else declared) mass."""
        truth = self.mass_true_kg if math.isfinite(self.mass_true_kg) else self.mass_declared_kg
        if not math.isfinite(self.mass_estimated_kg) or truth <= 0:
            return math.nan
        return (self.mass_estimated_kg - truth) / truth


def stage_axis_metrics(t: np.ndarray, reference: np.ndarray, measured: np.ndarray,
                       stages: Sequence[tuple[str, float, float]]) -> list[AxisMetrics]:
    """RMS, peak and IAE of the tracking error per stage (name, t0, t1) and axis."""
    t = np.asarray(t, dtype=float)
    err = tracking_error(reference, measured)
    out = []
    for name, t0, t1 in stages:
        sel = (t >= t0) & (t < t1)
        for k, axis in enumerate(AXES):
            e = err[sel, k]
            if e.size == 0:
                out.append(AxisMetrics(name, axis, math.nan, math.nan, math.nan, 0))
                continue
            out.append(AxisMetrics(
                stage=name, axis=axis, rms_deg=math.degrees(float(np.sqrt(np.mean(e * e)))),
                peak_deg=math.degrees(float(np.max(np.abs(e)))),
                iae_deg_s=math.degrees(iae(t[sel], e)), samples=int(e.size)))
    return out


def deviation(err: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: largest |error| over the axes (rad) and which axis it is on."""
    a = np.abs(np.asarray(err, dtype=float).reshape(-1, 3))
    return a.max(axis=1), a.argmax(axis=1)


def recovery_time(t: np.ndarray, dev: np.ndarray, t_event: float, threshold: float) -> float:
    """Time from ``t_event`` until ``dev`` stays below ``threshold`` to the end of the samples.

    0 if it never exceeded it after the event; inf if it is above it at the last sample.
    """
    t = np.asarray(t, dtype=float)
    dev = np.asarray(dev, dtype=float)
    sel = t >= t_event
    ts, ds = t[sel], dev[sel]
    if ts.size == 0:
        return math.inf
    above = np.nonzero(ds >= threshold)[0]
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == ts.size - 1:
        return math.inf
    return float(ts[last + 1] - t_event)


def vane_authority(torque_xy_n_m: np.ndarray, max_torque_n_m: float) -> np.ndarray:
    """|roll/pitch vane torque| per sample as a fraction of the maximum (worst axis)."""
    tau = np.abs(np.asarray(torque_xy_n_m, dtype=float).reshape(-1, 2))
    return tau.max(axis=1) / max_torque_n_m


def attach_response(t: np.ndarray, reference: np.ndarray, measured: np.ndarray, t_attach: float,
                    t_end: float, threshold_rad: float) -> tuple[float, str, float, float]:
    """(peak deviation deg, its axis, recovery s, IAE of the deviation deg s) in [t_attach, t_end]."""
    t = np.asarray(t, dtype=float)
    sel = (t >= t_attach) & (t <= t_end)
    if not np.any(sel):
        return math.nan, "", math.inf, math.nan
    err = tracking_error(np.asarray(reference)[sel], np.asarray(measured)[sel])
    dev, axis = deviation(err)
    i = int(np.argmax(dev))
    rec = recovery_time(t[sel], dev, t_attach, threshold_rad)
    return (math.degrees(float(dev[i])), AXES[int(axis[i])], rec,
            math.degrees(iae(t[sel], dev)))


def attach_metrics(number: int, stage: str, slots: Iterable[int], mass_declared_kg: float,
                   t: np.ndarray, reference: np.ndarray, measured: np.ndarray, t_attach: float,
                   t_end: float, threshold_rad: float, *, vane_t: np.ndarray | None = None,
                   vane_torque_xy: np.ndarray | None = None, max_vane_torque_n_m: float = 0.12,
                   mass_true_kg: float = math.nan, mass_estimated_kg: float = math.nan,
                   vane_authority_predicted: float = math.nan, held: bool = True) -> AttachMetrics:
    """All the numbers of one attach, from the samples of its settle window."""
    peak, axis, rec, iae_dev = attach_response(t, reference, measured, t_attach, t_end, threshold_rad)
    va_peak = va_settled = math.nan
    if vane_t is not None and vane_torque_xy is not None and len(vane_t):
        vt = np.asarray(vane_t, dtype=float)
        sel = (vt >= t_attach) & (vt <= t_end)
        if np.any(sel):
            va = vane_authority(np.asarray(vane_torque_xy)[sel], max_vane_torque_n_m)
            va_peak = float(va.max())
            late = vt[sel] >= t_end - 0.25 * (t_end - t_attach)
            va_settled = float(np.mean(va[late])) if np.any(late) else float(va[-1])
    return AttachMetrics(
        number=number, stage=stage, slots=tuple(int(s) for s in slots),
        mass_declared_kg=float(mass_declared_kg), mass_true_kg=float(mass_true_kg),
        mass_estimated_kg=float(mass_estimated_kg), t_attach_s=float(t_attach),
        peak_deviation_deg=peak, peak_axis=axis, recovery_s=rec, iae_deg_s=iae_dev,
        vane_authority_peak=va_peak, vane_authority_settled=va_settled,
        vane_authority_predicted=float(vane_authority_predicted), held=bool(held))


# ---------------------------------------------------------------------------------------------
# Results: pass/fail against the criteria, tables, JSON
# ---------------------------------------------------------------------------------------------

@dataclass
class Results:
    scenario: str
    axes: list[AxisMetrics] = field(default_factory=list)
    attaches: list[AttachMetrics] = field(default_factory=list)
    refusals: list[dict[str, Any]] = field(default_factory=list)   # {step, slot, mass_kg, reason, expected}
    events: list[dict[str, Any]] = field(default_factory=list)     # progress log
    failures: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return not self.failures

    def check(self, criteria: Criteria) -> list[str]:
        """Append and return the criteria failures of every attach."""
        new = []
        for a in self.attaches:
            tag = f"attach {a.number} ({a.mass_declared_kg * 1e3:g} g on slot {_slots(a.slots)})"
            if not math.isfinite(a.peak_deviation_deg):
                new.append(f"{tag}: no attitude samples in its window")
                continue
            if a.peak_deviation_deg > criteria.attach_peak_deviation_deg:
                new.append(f"{tag}: peak deviation {a.peak_deviation_deg:.2f} deg > "
                           f"{criteria.attach_peak_deviation_deg:g} deg")
            if not a.recovery_s <= criteria.attach_recovery_s:
                new.append(f"{tag}: recovery to {criteria.recovery_threshold_deg:g} deg took "
                           f"{_fmt_s(a.recovery_s)} > {criteria.attach_recovery_s:g} s")
            if criteria.loads_stay_attached and not a.held:
                new.append(f"{tag}: the load did not stay attached")
        self.failures.extend(new)
        return new

    def to_json(self) -> dict[str, Any]:
        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v
        return clean({
            "scenario": self.scenario, "passed": self.passed, "failures": self.failures,
            "tracking": [asdict(a) for a in self.axes],
            "attaches": [dict(asdict(a), mass_error=a.mass_error) for a in self.attaches],
            "refusals": self.refusals, "events": self.events, "info": self.info})

    def dump(self, path: str) -> None:
        with open(path, "w") as f:
            json.dump(self.to_json(), f, indent=2)

    def table(self, markdown: bool = False) -> str:
        """The results table: tracking per stage/axis, then per attach, then refusals."""
        lines: list[str] = []
        rows = [["stage", "axis", "RMS err (deg)", "peak err (deg)", "IAE (deg s)", "samples"]]
        for a in self.axes:
            rows.append([a.stage, a.axis, _f(a.rms_deg), _f(a.peak_deg), _f(a.iae_deg_s),
                         str(a.samples)])
        lines += _render(rows, markdown)
        lines.append("")
        rows = [["#", "stage", "slots", "mass decl/true (g)", "mass est (g)", "est err",
                 "peak dev (deg)", "axis", "recovery (s)", "vane auth peak/settled/pred", "held"]]
        for a in self.attaches:
            rows.append([
                str(a.number), a.stage, _slots(a.slots),
                f"{a.mass_declared_kg * 1e3:.0f}/{_f(a.mass_true_kg * 1e3, 0)}",
                _f(a.mass_estimated_kg * 1e3, 1),
                "-" if not math.isfinite(a.mass_error) else f"{a.mass_error * 100:+.0f}%",
                _f(a.peak_deviation_deg), a.peak_axis, _fmt_s(a.recovery_s),
                f"{_pct(a.vane_authority_peak)}/{_pct(a.vane_authority_settled)}/"
                f"{_pct(a.vane_authority_predicted)}",
                "yes" if a.held else "NO"])
        lines += _render(rows, markdown)
        if self.refusals:
            lines.append("")
            rows = [["step", "slot", "mass (g)", "expected", "slot manager's reason"]]
            for r in self.refusals:
                rows.append([str(r["step"]), str(r["slot"]), f"{r['mass_kg'] * 1e3:g}",
                             "refusal" if r["expected"] else "ACCEPT", r["reason"]])
            lines += _render(rows, markdown)
        lines.append("")
        lines.append("PASS" if self.passed else "FAIL: " + "; ".join(self.failures))
        return "\n".join(lines)


def _slots(slots: Sequence[int]) -> str:
    return "+".join(str(s) for s in slots) or "-"


def _f(v: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def _pct(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v * 100:.0f}%"


def _fmt_s(v: float) -> str:
    if math.isinf(v):
        return "not recovered"
    return _f(v, 3)


def _render(rows: list[list[str]], markdown: bool) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    if markdown:
        out = ["| " + " | ".join(rows[0]) + " |", "|" + "|".join("---" for _ in rows[0]) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
        return out
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*rows[0]), "  ".join("-" * w for w in widths)]
    out += [fmt.format(*r) for r in rows[1:]]
    return out
