"""Control quality on the paper's flight: LADRC vs the PID baseline, in the core simulator (no ROS).

    python -m ductopus_ros.bench.paper [--scenario config/scenarios/paper_flight.yaml] [--json out.json]

Flies the same scenario file the demo flies (``core.offline.scenario`` time-line) in a ROS-free
closed loop made of the very classes the nodes run: :class:`core.sim.sim.Simulator` (plant,
actuator lags, payloads, magnets, mocap emulation at 120 Hz with latency and noise),
:class:`core.control.attitude_controller.AttitudeController` (LADRC or PID, altitude hold),
:class:`core.allocation.actuator_allocator.Allocator` and
:class:`core.payload.slot_manager.SlotManager` (balance/capacity checks, slot suggestions,
hit-and-hold duties).
The loop is core.sim.closed_loop.ClosedLoop: every emulated mocap frame goes through the real
mocap pipeline (core.mocap.mocap_ingest.MocapPipeline: rates and velocity as mocap_ingest
publishes them); the controller steps on every state at its arrival and on a 200 Hz tick between
states, fed the allocator's achieved wrench, as in the node graph.

Prints, per controller, the per-attach peak deviation and recovery time and the IAE, then the
ratios PID / LADRC (goal: LADRC at least 2x better). Then the same flight again with the mocap
latency at ``--stress-latency`` (15 ms: a busy computer, a slow mocap link), where the LADRC's
measurement-delay compensation (ladrc.delay_compensation_max_s) matters and the PID baseline has
none. The last line of stdout is a JSON summary that scripts/bench collects.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ductopus_ros.bench import ROOT
from ductopus_ros.core.allocation.actuator_allocator import Allocator
from ductopus_ros.core.control.attitude_controller import (
    THRUST_ALTITUDE,
    AttitudeController,
    ControllerConfig,
    Setpoint,
)
from ductopus_ros.core.offline import metrics as M
from ductopus_ros.core.offline import scenario as S
from ductopus_ros.core.payload.slot_manager import SlotManager
from ductopus_ros.core.payload.slot_params import SlotManagerParams
from ductopus_ros.core.sim.closed_loop import ClosedLoop, ClosedLoopLog, LoopConfig
from ductopus_ros.core.sim.sim import SimConfig, Simulator
from ductopus_ros.core.util.params import from_flat, load_vehicle, read_parameter_file


def controller_config(controller_type: str, overrides: dict | None = None) -> ControllerConfig:
    """The attitude_controller node's parameters (config/attitude_controller.yaml when present)."""
    path = ROOT / "config" / "attitude_controller.yaml"
    flat = {}
    if path.is_file():
        flat = read_parameter_file(path, "attitude_controller")
    flat = {k: v for k, v in flat.items() if k.split(".")[0] in ControllerConfig.__dataclass_fields__}
    flat.update(overrides or {})
    flat["controller_type"] = controller_type
    return from_flat(ControllerConfig, flat, allow_unknown=True)


def sim_config() -> SimConfig:
    """The sim node's SimConfig values (config/sim.yaml), so the bench flies the demo's plant."""
    path = ROOT / "config" / "sim.yaml"
    flat = read_parameter_file(path, "sim") if path.is_file() else {}
    flat = {k: v for k, v in flat.items() if k.split(".")[0] in SimConfig.__dataclass_fields__}
    return from_flat(SimConfig, flat, allow_unknown=True)


def fly(sc: S.Scenario, controller_type: str, control_rate_hz: float = 200.0,
        seed: int = 1, overrides: dict | None = None,
        mocap_latency_s: float | None = None) -> tuple[M.Results, dict]:
    """Fly ``sc`` in the core closed loop; returns the metrics and run info. ``mocap_latency_s``
    replaces the sim's mocap latency (config/sim.yaml: 5 ms)."""
    vehicle = load_vehicle(ROOT / "config" / "ductopus.yaml")
    base = sim_config()
    mocap = replace(base.mocap, seed=seed)
    if mocap_latency_s is not None:
        mocap = replace(mocap, latency_s=mocap_latency_s)
    sim = Simulator(vehicle, replace(base, seed=seed, mocap=mocap))
    ctl = AttitudeController(vehicle, controller_config(controller_type, overrides))
    mgr = SlotManager(vehicle, SlotManagerParams(state_file="none"))
    mgr.adopt(0.0, board=[0.0] * 8)
    loop = ClosedLoop(sim, ctl, Allocator(vehicle), slot_manager=mgr,
                      config=LoopConfig(control_rate_hz=control_rate_hz, auto_arm=False))
    logs: list[ClosedLoopLog] = []
    thrust_on = False
    st = {"alt": 0.0}
    res = M.Results(sc.name)
    attaches = []
    stages = []
    pending = None
    refused_expected = False

    def advance(duration: float, ref_of) -> None:
        def setpoint(t: float) -> Setpoint:
            r = ref_of(t)
            return Setpoint(roll=r.roll, pitch=r.pitch, yaw=r.yaw,
                            thrust_n=(vehicle.body.mass_kg + sim.payloads.total_load_kg) * 9.81
                            if thrust_on else 0.0,
                            thrust_mode=THRUST_ALTITUDE if thrust_on else 0,
                            altitude_m=r.altitude_m, climb_rate_m_s=r.climb_rate_m_s)
        logs.append(loop.run(duration, setpoint))

    steps = list(sc.steps)
    i = 0
    yaw0 = 0.0
    while i < len(steps):
        s = steps[i]
        i += 1
        now = sim.time()
        if s.kind == "stage":
            if stages:
                stages[-1][2] = now
            stages.append([s.name, now, math.inf])
            continue
        if s.kind in S.TIMED:
            alt0 = st["alt"]
            if s.kind in ("takeoff", "land"):
                thrust_on = True
                st["alt"] = s.altitude_m
            advance(s.duration_s, lambda t, s=s, alt0=alt0: S.reference_at(s, t, alt0, st["alt"], yaw0))
            continue
        if s.kind == "arm":
            advance(0.05, lambda t: S.Reference())
            ok, why = loop.arm()
            if not ok:
                raise RuntimeError(f"arm refused: {why}")
            continue
        if s.kind == "disarm":
            ctl.disarm()
            thrust_on = False
            continue
        if s.kind in ("slot_set", "expect_refusal"):
            slot = mgr.suggest_slot(s.mass_kg) if s.slot == "suggested" else int(s.slot)
            pair = s.paired_slot
            if pair == "suggested":
                pair = S.best_partner(slot, mgr.free_slots(), mgr.loads(), s.mass_kg,
                                      vehicle.slots, vehicle.body.gravity_m_s2)
            rep = mgr.request(slot, 1, s.mass_kg, int(pair), s.force, now_s=now)
            if s.kind == "expect_refusal":
                res.refusals.append(dict(step=s.index, slot=slot, mass_kg=s.mass_kg,
                                         reason=rep.message, expected=True))
                if rep.success:
                    res.failures.append(f"step {s.index}: {s.mass_kg * 1e3:g} g on slot {slot} accepted")
                continue
            if not rep.success:
                res.refusals.append(dict(step=s.index, slot=slot, mass_kg=s.mass_kg,
                                         reason=rep.message, expected=sc.expect == "refused"))
                if sc.expect == "refused":
                    refused_expected = True
                else:
                    res.failures.append(f"step {s.index}: refused: {rep.message}")
                rest = [k for k in range(i, len(steps)) if steps[k].kind in ("land", "disarm")]
                i = rest[0] if rest else len(steps)
                continue
            pending = ((slot, int(pair)) if pair else (slot,), rep.predicted_vane_authority_used)
            advance(0.5, lambda t: S.Reference(yaw=yaw0, altitude_m=st["alt"]))  # pull-in
            continue
        if s.kind == "attach":
            slots, pred = (s.slots, math.nan) if s.slots else pending
            r = sim.attach_load(list(slots), s.mass_kg)
            t_att = sim.time()
            advance(s.settle_s, lambda t: S.Reference(yaw=yaw0, altitude_m=st["alt"]))
            attaches.append((len(attaches) + 1, stages[-1][0] if stages else "-", slots,
                             s.mass_kg, t_att, sim.time(), pred, r.success))
            continue
        if s.kind == "release":
            if s.slot == "all":
                mgr.release_all(now)
            else:
                mgr.request(int(s.slot), 0, now_s=now)
            continue
    if stages:
        stages[-1][2] = sim.time()
    evaluate(sc, res, logs, stages, attaches, sim, mgr, vehicle)
    if sc.expect == "refused" and not refused_expected:
        res.failures.append("no placement was refused")
    return res, summary(res, logs, controller_type, sim.time())


def evaluate(sc: S.Scenario, res: M.Results, logs: list[ClosedLoopLog],
             stages: list, attaches: list, sim: Simulator, mgr: SlotManager, vehicle) -> None:
    """Per-stage axis metrics and per-attach metrics of a flown scenario into ``res``; checked
    against the scenario's criteria."""
    t = np.concatenate([lg.time_s for lg in logs])
    refa = np.concatenate([lg.reference for lg in logs])
    meas = np.stack([np.concatenate([lg.roll for lg in logs]),
                     np.concatenate([lg.pitch for lg in logs]),
                     np.concatenate([lg.yaw for lg in logs])], axis=1)
    vane = np.concatenate([lg.achieved_torque_frd[:, :2] for lg in logs])
    res.axes = M.stage_axis_metrics(t, refa, meas, [tuple(x) for x in stages])
    held = ({tuple(sorted(load.slots)) for load in sim.loads}
            if sim.loads and hasattr(sim.loads[0], "slots") else None)
    for num, stage, slots, mass, t0, t1, pred, ok in attaches:
        keep = ok and (held is None or tuple(sorted(slots)) in held)
        est = max((mgr.slot(k).estimated_mass_kg for k in slots), default=math.nan)
        res.attaches.append(M.attach_metrics(
            num, stage, slots, mass, t, refa, meas, t0, t1,
            math.radians(sc.criteria.recovery_threshold_deg), vane_t=t, vane_torque_xy=vane,
            max_vane_torque_n_m=vehicle.vane.max_torque_n_m, mass_true_kg=mass,
            mass_estimated_kg=est, vane_authority_predicted=pred, held=keep))
    res.check(sc.criteria)


def summary(res: M.Results, logs: list[ClosedLoopLog], controller_type: str,
            sim_time_s: float) -> dict:
    """The run info main() compares: IAEs, attach peaks and recoveries."""
    t = np.concatenate([lg.time_s for lg in logs])
    refa = np.concatenate([lg.reference for lg in logs])
    meas = np.stack([np.concatenate([lg.roll for lg in logs]),
                     np.concatenate([lg.pitch for lg in logs]),
                     np.concatenate([lg.yaw for lg in logs])], axis=1)
    err = M.tracking_error(refa, meas)
    return dict(controller=controller_type, sim_time_s=sim_time_s,
                iae_total_deg_s=math.degrees(sum(M.iae(t, err[:, k]) for k in range(3))),
                iae_attach_deg_s=sum(a.iae_deg_s for a in res.attaches),
                peak_attach_deg=max((a.peak_deviation_deg for a in res.attaches), default=math.nan),
                mean_peak_attach_deg=float(np.mean([a.peak_deviation_deg for a in res.attaches]))
                if res.attaches else math.nan,
                mean_recovery_s=float(np.mean([a.recovery_s for a in res.attaches]))
                if res.attaches else math.nan)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "config" / "scenarios" / "paper_flight.yaml"))
    ap.add_argument("--json", help="write the full metrics of both runs here")
    ap.add_argument("--rate", type=float, default=200.0, help="control tick rate, Hz")
    ap.add_argument("--stress-latency", type=float, default=0.015, metavar="S",
                    help="also fly both controllers with this mocap latency (a busy computer or "
                         "a slow mocap link; 0: skip), default 0.015 s")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="KEY=VALUE",
                    help="override a controller parameter, e.g. ladrc.w_c_rad_s=[10,10,6]")
    opts = ap.parse_args()
    import yaml
    overrides = {k: yaml.safe_load(v) for k, v in (p.split("=", 1) for p in opts.param)}
    sc = S.load(opts.scenario)
    runs = {}
    for ctype in ("ladrc", "pid"):
        t0 = time.perf_counter()
        res, info = fly(sc, ctype, opts.rate, overrides=overrides)
        info["wall_s"] = time.perf_counter() - t0
        runs[ctype] = (res, info)
        print(f"\n=== {ctype.upper()} on {sc.name}: {info['sim_time_s']:.1f} s simulated in "
              f"{info['wall_s']:.1f} s ({info['sim_time_s'] / info['wall_s']:.0f}x real time)")
        print(res.table())
    lad, pid = runs["ladrc"][1], runs["pid"][1]
    ratio_peak = pid["mean_peak_attach_deg"] / lad["mean_peak_attach_deg"]
    ratio_peak_max = pid["peak_attach_deg"] / lad["peak_attach_deg"]
    ratio_iae = pid["iae_attach_deg_s"] / lad["iae_attach_deg_s"]
    ratio_iae_total = pid["iae_total_deg_s"] / lad["iae_total_deg_s"]
    ratio_rec = pid["mean_recovery_s"] / lad["mean_recovery_s"]
    print("\n=== PID / LADRC (goal >= 2)")
    print(f"peak attach deviation (mean over attaches): {pid['mean_peak_attach_deg']:.2f} / "
          f"{lad['mean_peak_attach_deg']:.2f} deg = {ratio_peak:.2f}x")
    print(f"peak attach deviation (worst attach):       {pid['peak_attach_deg']:.2f} / "
          f"{lad['peak_attach_deg']:.2f} deg = {ratio_peak_max:.2f}x")
    print(f"IAE of the attach windows:                  {pid['iae_attach_deg_s']:.2f} / "
          f"{lad['iae_attach_deg_s']:.2f} deg s = {ratio_iae:.2f}x")
    print(f"recovery to 0.5 deg (mean over attaches):   {pid['mean_recovery_s']:.3f} / "
          f"{lad['mean_recovery_s']:.3f} s = {ratio_rec:.2f}x")
    print(f"IAE of the whole flight (3 axes):           {pid['iae_total_deg_s']:.2f} / "
          f"{lad['iae_total_deg_s']:.2f} deg s = {ratio_iae_total:.2f}x")
    if opts.json:
        Path(opts.json).write_text(json.dumps({k: dict(metrics=v[0].to_json(), info=v[1])
                                               for k, v in runs.items()}, indent=2))
    rows = [
        ["LADRC vs PID (paper flight, core sim)", "peak attach deviation, mean (deg)",
         f"{lad['mean_peak_attach_deg']:.2f}", f"{pid['mean_peak_attach_deg']:.2f}",
         f"{ratio_peak:.2f}x", ">= 2x", "PASS" if ratio_peak >= 2 else "FAIL"],
        ["LADRC vs PID (paper flight, core sim)", "peak attach deviation, worst (deg)",
         f"{lad['peak_attach_deg']:.2f}", f"{pid['peak_attach_deg']:.2f}",
         f"{ratio_peak_max:.2f}x", ">= 2x", "PASS" if ratio_peak_max >= 2 else "FAIL"],
        ["LADRC vs PID (paper flight, core sim)", "IAE attach windows (deg s)",
         f"{lad['iae_attach_deg_s']:.2f}", f"{pid['iae_attach_deg_s']:.2f}",
         f"{ratio_iae:.2f}x", ">= 2x", "PASS" if ratio_iae >= 2 else "FAIL"],
        ["LADRC vs PID (paper flight, core sim)", "recovery to 0.5 deg, mean (s)",
         f"{lad['mean_recovery_s']:.3f}", f"{pid['mean_recovery_s']:.3f}", f"{ratio_rec:.2f}x", "-",
         "-"],
        ["LADRC vs PID (paper flight, core sim)", "IAE whole flight (deg s)",
         f"{lad['iae_total_deg_s']:.2f}", f"{pid['iae_total_deg_s']:.2f}",
         f"{ratio_iae_total:.2f}x", "-", "-"],
        ["LADRC paper flight criteria", "attach peak <= 3 deg, recovery <= 1 s",
         f"{lad['peak_attach_deg']:.2f} deg", "-", "-", "all attaches",
         "PASS" if runs["ladrc"][0].passed else "FAIL"],
    ]
    if opts.stress_latency > 0:
        lat_ms = opts.stress_latency * 1e3
        name = f"LADRC vs PID (paper flight, core sim, {lat_ms:.0f} ms mocap latency)"
        stressed = {}
        for ctype in ("ladrc", "pid"):
            res, info = fly(sc, ctype, opts.rate, overrides=overrides,
                            mocap_latency_s=opts.stress_latency)
            stressed[ctype] = (res, info)
            print(f"\n=== {ctype.upper()} on {sc.name} with {lat_ms:.0f} ms mocap latency")
            print(res.table())
        sl, sp = stressed["ladrc"][1], stressed["pid"][1]
        r_peak = sp["peak_attach_deg"] / sl["peak_attach_deg"]
        r_iae = sp["iae_attach_deg_s"] / sl["iae_attach_deg_s"]
        print(f"\n=== PID / LADRC at {lat_ms:.0f} ms latency: worst attach peak "
              f"{sp['peak_attach_deg']:.2f} / {sl['peak_attach_deg']:.2f} deg = {r_peak:.2f}x, "
              f"attach IAE {sp['iae_attach_deg_s']:.2f} / {sl['iae_attach_deg_s']:.2f} deg s = "
              f"{r_iae:.2f}x")
        rows += [
            [name, "peak attach deviation, worst (deg)", f"{sl['peak_attach_deg']:.2f}",
             f"{sp['peak_attach_deg']:.2f}", f"{r_peak:.2f}x", ">= 2x",
             "PASS" if r_peak >= 2 else "FAIL"],
            [name, "IAE attach windows (deg s)", f"{sl['iae_attach_deg_s']:.2f}",
             f"{sp['iae_attach_deg_s']:.2f}", f"{r_iae:.2f}x", ">= 2x",
             "PASS" if r_iae >= 2 else "FAIL"],
            [name, "attach peak <= 3 deg, recovery <= 1 s",
             "PASS" if stressed["ladrc"][0].passed else "FAIL",
             "PASS" if stressed["pid"][0].passed else "FAIL", "-", "all attaches", "-"],
        ]
    print(json.dumps({"bench": "paper", "header": ["benchmark", "metric", "LADRC", "PID", "ratio",
                                                   "goal", "result"], "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
