"""scenario_runner's results: the sampled series, the metrics of a flown scenario, the output files.

:func:`series` pairs each measured attitude sample with the reference in force; :func:`score`
turns a finished :class:`scenario_flight.Flight` into :class:`ductopus_ros.core.offline.metrics.Results`
(per stage and axis tracking, per attach response and mass, the scenario's criteria);
:func:`write_outputs` writes the metrics JSON, the results table (text and markdown), the series
(.npz) and the stage times (plot_bag ``--stages``).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.offline import metrics as M
from .scenario_client import AttachRecord

if TYPE_CHECKING:
    from .scenario_flight import Flight


def series(flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured attitude samples with the reference in force at each sample (zero-order hold)."""
    with flight.r.lock:
        use_truth = flight.r.measure == "truth" or (
            flight.r.measure == "auto" and len(flight.r.log.truth_t) > 10)
        mt = np.array(flight.r.log.truth_t if use_truth else flight.r.log.att_t)
        mv = np.array(flight.r.log.truth if use_truth else flight.r.log.att).reshape(-1, 3)
        rt = np.array(flight.r.log.ref_t)
        rv = np.array(flight.r.log.ref).reshape(-1, 3)
    if rt.size == 0 or mt.size == 0:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    idx = np.searchsorted(rt, mt, side="right") - 1
    ok = idx >= 0
    return mt[ok], rv[idx[ok]], mv[ok]

def attach_numbers(flight: Flight, rec: AttachRecord) -> tuple[float, str, float, float]:
    t, ref, meas = series(flight)
    return M.attach_response(t, ref, meas, rec.t_attach, rec.t_end,
                             math.radians(flight.sc.criteria.recovery_threshold_deg))

def score(flight: Flight) -> M.Results:
    res = flight.results
    t, ref, meas = series(flight)
    stages = [(s[0], s[2], s[3]) for s in flight.stages if len(s) > 3]
    res.axes = M.stage_axis_metrics(t, ref, meas, stages)
    with flight.r.lock:
        vt = np.array(flight.r.log.vane_t)
        vv = np.array(flight.r.log.vane).reshape(-1, 2)
        slots, loads = flight.before_release or (flight.r.latest_slots, flight.r.latest_loads)
        truth_used = flight.r.measure == "truth" or (
            flight.r.measure == "auto" and len(flight.r.log.truth_t) > 10)
    # A paired load shows its whole mass on both of its slots (slot manager and sim alike).
    with flight.r.lock:
        est = dict(flight.r.estimates)
    dropped = {int(x.slot) for x in slots.slots if x.load == x.LOAD_DROPPED} \
        if slots is not None else set()
    held_true: dict[int, float] = {}
    if loads is not None:
        for x in loads.slots:
            if x.load == x.LOAD_ATTACHED:
                m = x.declared_mass if math.isfinite(x.declared_mass) else x.estimated_mass
                held_true[int(x.slot)] = float(m)
    max_tau = flight.r.vehicle.vane.max_torque_n_m
    for rec in flight.attaches:
        if loads is not None:
            held = rec.success and all(k in held_true for k in rec.slots)
            true_mass = max(held_true[k] for k in rec.slots) if held else math.nan
        else:
            held = rec.success and not dropped.intersection(rec.slots)
            true_mass = rec.mass_kg if held else math.nan
        e = [est.get(k, math.nan) for k in rec.slots]
        e = [x for x in e if math.isfinite(x)]
        res.attaches.append(M.attach_metrics(
            rec.number, rec.stage, rec.slots, rec.mass_kg, t, ref, meas, rec.t_attach,
            rec.t_end, math.radians(flight.sc.criteria.recovery_threshold_deg), vane_t=vt,
            vane_torque_xy=vv, max_vane_torque_n_m=max_tau, mass_true_kg=true_mass,
            mass_estimated_kg=max(e) if e else math.nan,
            vane_authority_predicted=rec.predicted_authority, held=held))
    res.check(flight.sc.criteria)
    if flight.sc.expect == "refused" and not flight.refused_as_expected:
        res.failures.append("the scenario asks for a placement the slot manager must refuse, "
                            "but every placement was accepted")
    res.info = dict(
        measured="sim/true_state" if truth_used else "state",
        duration_s=round(flight.r.now() - flight.t0, 3), samples=int(t.size),
        vane_max_torque_n_m=max_tau, stages=[dict(name=s[0], label=s[1],
                                                  t0=s[2] - flight.t0, t1=s[3] - flight.t0)
                                             for s in flight.stages if len(s) > 3],
        controller_modes=[dict(t=tm - flight.t0, mode=m) for tm, m in flight.r.eso_modes],
        total_load_kg=flight.r.load_mass_kg)
    for a in res.attaches:
        a_t = a.t_attach_s - flight.t0
        res.events.append(dict(t=round(a_t, 3), attach=a.number, slots=list(a.slots),
                               mass_kg=a.mass_declared_kg))
    return res


def write_outputs(flight: Flight, res: M.Results, opts: Any) -> None:
    """Print the results table; write the files ``opts`` names (metrics, table, series, stages)."""
    text = res.table()
    print("\n" + "=" * 100 + f"\nresults: {flight.sc.name}\n" + "=" * 100, flush=True)
    print(text, flush=True)
    if opts.metrics:
        Path(opts.metrics).parent.mkdir(parents=True, exist_ok=True)
        res.dump(opts.metrics)
    if opts.table:
        Path(opts.table).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.table).write_text(text + "\n")
        Path(opts.table).with_suffix(".md").write_text(res.table(markdown=True) + "\n")
    if opts.series:
        t, ref, meas = series(flight)
        with flight.r.lock:
            vt = np.array(flight.r.log.vane_t)
            vv = np.array(flight.r.log.vane).reshape(-1, 2)
        np.savez_compressed(opts.series, t=t, reference=ref, measured=meas, vane_t=vt,
                            vane_torque_xy=vv, attach_t=np.array([a.t_attach for a in flight.attaches]))
    if opts.stages:
        Path(opts.stages).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.stages).write_text(json.dumps({"time_base": "epoch", "stages": [
            {"name": s[0], "label": s[1], "start": s[2], "end": s[3]}
            for s in flight.stages if len(s) > 3]}, indent=2))
