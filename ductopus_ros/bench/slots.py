"""Benchmark of the slot manager's attached-load estimation, ROS-free.

Flies the core closed loop (core.sim.closed_loop.ClosedLoop: the simulator, the mocap pipeline,
core.control.attitude_controller.AttitudeController and core.allocation.actuator_allocator.Allocator,
hovering at 1 m) with core.payload.slot_manager.SlotManager in it: every control step's ESO
output goes to the manager and the board's magnets follow its duties, as in the node graph. For
each of the paper's loads (25, 35, 45 g on one magnet, 65 g on two adjacent magnets) on every
slot: magnetise (undeclared), hand the load to the sim, and measure whether the manager
attributes it to the right slot, the mass error and the detection delay in simulated time; then
drop it by switching the magnet off on the board behind the manager's back
(ClosedLoop.force_magnet) and check that the drop is detected.

    python -m ductopus_ros.bench.slots [--gust-torque 0.002] [--quick]

Prints one row per case and percentiles; exit status 1 if a case is misattributed or missed.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from ductopus_ros.core.allocation.actuator_allocator import Allocator
from ductopus_ros.core.control.attitude_controller import AttitudeController, Setpoint
from ductopus_ros.core.payload.slot_manager import SlotManager
from ductopus_ros.core.payload.slot_params import SlotManagerParams
from ductopus_ros.core.payload.slot_state import LoadStatus
from ductopus_ros.core.sim.closed_loop import ClosedLoop
from ductopus_ros.core.sim.dynamics import GustParams
from ductopus_ros.core.sim.sim import InitialParams, SimConfig, Simulator
from ductopus_ros.core.util.params import VehicleParams


class Watch:
    """After every control step: the first time (sim) a predicate on the manager held."""

    def __init__(self) -> None:
        self.predicate = None
        self.hit_s = math.nan

    def arm(self, predicate) -> None:
        self.predicate, self.hit_s = predicate, math.nan

    def __call__(self, now_s: float, out, res) -> None:
        if self.predicate is not None and math.isnan(self.hit_s) and self.predicate():
            self.hit_s = now_s


def run_case(v: VehicleParams, slots: tuple[int, ...], mass: float, gust_torque: float,
             seed: int) -> dict:
    cfg = SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True),
                    gust=GustParams(torque_std_n_m=gust_torque), seed=seed)
    sim = Simulator(v, cfg)
    m = SlotManager(v, SlotManagerParams())
    m.adopt(0.0, board=[0.0] * 8)
    loop = ClosedLoop(sim, AttitudeController(v), Allocator(v), slot_manager=m)
    watch = Watch()
    loop.observers.append(watch)
    g = v.body.gravity_m_s2
    load = 0.0

    def fly(seconds: float) -> None:
        loop.run(seconds, Setpoint(thrust_n=(v.body.mass_kg + load) * g), log=False)

    fly(1.5)
    paired = slots[1] if len(slots) == 2 else 0
    reply = m.request(slots[0], 1, 0.0, paired, force=True, now_s=sim.time())
    assert reply.success, reply.message
    loop.drive_magnets()
    watch.arm(lambda: m.slot(slots[0]).load == LoadStatus.ATTACHED)
    t0 = sim.time()
    res = sim.attach_load(list(slots), mass)
    if not res.success:
        return dict(ok=False, why=f"sim refused the load: {res.message}")
    load += mass
    fly(4.0)
    s = m.slot(slots[0])
    attached = sorted(x.number for x in m.slots if x.load == LoadStatus.ATTACHED)
    out = dict(slots=slots, mass=mass, attached=attached, est=s.estimated_mass_kg,
               delay=watch.hit_s - t0, event=m.last_event)
    out["ok"] = attached == sorted(slots) and math.isfinite(s.estimated_mass_kg)
    # Drop: the board loses the magnet(s) while the manager still commands them on.
    for k in slots:
        loop.force_magnet(k, 0.0)
    load -= mass
    watch.arm(lambda: m.slot(slots[0]).load == LoadStatus.DROPPED)
    t1 = sim.time()
    fly(3.0)
    out["drop_seen"] = m.slot(slots[0]).load == LoadStatus.DROPPED
    out["drop_delay"] = watch.hit_s - t1
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gust-torque", type=float, default=0.0,
                    help="sim gust torque std per axis, N m (Gauss-Markov; 0: calm air)")
    ap.add_argument("--quick", action="store_true", help="slots 1 and 4 only")
    opts = ap.parse_args()
    v = VehicleParams()
    cases = []
    slot_list = (1, 4) if opts.quick else tuple(range(1, 9))
    for k in slot_list:
        for mass in (0.025, 0.035, 0.045):
            cases.append(((k,), mass))
        cases.append(((k, k % 8 + 1), 0.065))
    rows = []
    wall = time.monotonic()
    print(f"{'slots':>6} {'mass g':>7} {'est g':>7} {'err %':>6} {'delay s':>8} {'drop':>5} "
          f"{'drop s':>7}  attached")
    for i, (slots, mass) in enumerate(cases):
        r = run_case(v, slots, mass, opts.gust_torque, seed=i + 1)
        if "est" not in r:
            print(f"{'+'.join(map(str, slots)):>6} {mass * 1e3:7.0f}  {r['why']}")
            rows.append(r)
            continue
        err = (r["est"] / mass - 1.0) * 100.0 if math.isfinite(r["est"]) else math.nan
        r["err"] = err
        rows.append(r)
        print(f"{'+'.join(map(str, slots)):>6} {mass * 1e3:7.0f} {r['est'] * 1e3:7.1f} {err:+6.1f} "
              f"{r['delay']:8.2f} {'yes' if r['drop_seen'] else 'NO':>5} {r['drop_delay']:7.2f}  "
              f"{r['attached']}")
    good = [r for r in rows if r.get("ok")]
    errs = np.array([abs(r["err"]) for r in good])
    delays = np.array([r["delay"] for r in good])
    drops = [r for r in rows if "drop_seen" in r]
    drop_delays = np.array([r["drop_delay"] for r in drops if r["drop_seen"]])
    print()
    print(f"cases {len(rows)}, right slot {len(good)}/{len(rows)}, drops seen "
          f"{sum(r['drop_seen'] for r in drops)}/{len(drops)}, gust torque {opts.gust_torque} N m, "
          f"wall {time.monotonic() - wall:.1f} s")
    if len(errs):
        print(f"|mass error| %: p50 {np.percentile(errs, 50):.1f}  p90 {np.percentile(errs, 90):.1f}  "
              f"max {errs.max():.1f}")
        print(f"attach detection delay s (sim): p50 {np.percentile(delays, 50):.2f}  "
              f"p90 {np.percentile(delays, 90):.2f}  max {delays.max():.2f}")
    if len(drop_delays):
        print(f"drop detection delay s (sim): p50 {np.percentile(drop_delays, 50):.2f}  "
              f"p90 {np.percentile(drop_delays, 90):.2f}  max {drop_delays.max():.2f}")
    return 0 if len(good) == len(rows) and all(r["drop_seen"] for r in drops) else 1


if __name__ == "__main__":
    sys.exit(main())
