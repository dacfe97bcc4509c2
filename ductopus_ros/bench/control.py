"""Control benchmark: LADRC vs the PID baseline on the same simulated roll axis and load step.

Prints, per case and controller: peak attitude deviation (deg), recovery time to 0.5 deg (s),
IAE (mrad s) and the per-tick compute time of AttitudeController.step (median, p99 in us of
thread CPU time, so a preempted tick on a shared machine does not count as compute), plus
the PID/LADRC ratios. The scenario (ductopus_ros.core.sim.load_step.roll_load_step) flies the
one closed loop (core/sim/closed_loop.py) on the rigid roll axis (core/sim/roll_axis.py,
0.02 kg m^2, a 20 ms servo lag with the 860 unit/s slew limit) with the real allocator, emulated
120 Hz mocap with 5 ms latency and 1e-4 rad noise through the real mocap pipeline (30 Hz rate
filter), and the controller stepping on every sample and on a 200 Hz tick in between.

Cases:
  spread   65 g (0.112 N m) handed on opposite a 45 g load (the paper's spread placement)
  small    a 0.05 N m step (25-30 g at the lever)
  onesided 65 g on an otherwise empty vehicle: 0.112 of 0.12 N m authority - the servo slew and
           the 0.008 N m margin bound any controller (shown for the record)
  noisy    'spread' with 1e-3 rad mocap attitude noise (a realistic Motive figure)

Options: --graph [RATE_HZ ...] runs attitude_controller + actuator_allocator as processes and
measures state -> actuators/command latency and command gaps; --full also flies the
25/35/45/65 g attach sequence in the 6-DOF core simulator (core/sim/closed_loop.py);
--sweep runs the tuning sweep the defaults came from;
--servo-rate changes the servo slew (unit/s) to show how much of the result is the actuator.
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import time

import numpy as np

from ductopus_ros.core.allocation.actuator_allocator import Allocator
from ductopus_ros.core.control.attitude_controller import (
    AttitudeController,
    ControllerConfig,
    LadrcConfig,
    PidConfig,
    Setpoint,
)
from ductopus_ros.core.control.pid import pid_gains_for_bandwidth
from ductopus_ros.core.sim.load_step import roll_load_step
from ductopus_ros.core.util.params import VehicleParams

G = 9.81
LEVER_M = 0.175
CASES = {
    "spread": dict(load_torque_n_m=0.065 * G * LEVER_M, initial_load_torque_n_m=-0.045 * G * LEVER_M),
    "small": dict(load_torque_n_m=0.05),
    "onesided": dict(load_torque_n_m=0.065 * G * LEVER_M),
    "noisy": dict(load_torque_n_m=0.065 * G * LEVER_M, initial_load_torque_n_m=-0.045 * G * LEVER_M,
                  measurement_noise_rad=1e-3),
}


def run_case(vehicle: VehicleParams, config: ControllerConfig, case: str, time_ticks: bool):
    return roll_load_step(vehicle, config, step_time_s=1.5, duration_s=3.5,
                          time_ticks=time_ticks, **CASES[case])


def fmt_rec(x: float) -> str:
    return ">2.0" if not math.isfinite(x) else f"{x:.2f}"


def axis_table(vehicle: VehicleParams, cases: list[str]) -> None:
    print(f"roll axis, servo slew {vehicle.vane.servo_rate_max:g} unit/s "
          f"({vehicle.vane.servo_rate_max * vehicle.vane.c_m_delta:.2f} N m/s), lag "
          f"{vehicle.vane.servo_time_constant_s * 1e3:g} ms, inertia {vehicle.body.inertia_kg_m2[0]} kg m^2")
    print(f"{'case':9} {'controller':11} {'peak deg':>9} {'rec s':>6} {'IAE mrad s':>11} "
          f"{'tick p50 us':>12} {'tick p99 us':>12}")
    for case in cases:
        res = {}
        for kind in ("ladrc", "ladrc-euler", "pid"):
            gc.collect()
            if kind == "ladrc-euler":     # the forward-Euler ESO, same bandwidths, for comparison
                cfg = ControllerConfig(ladrc=dataclasses.replace(LadrcConfig(), discretization="euler"))
            else:
                cfg = ControllerConfig(controller_type=kind)
            r = run_case(vehicle, cfg, case, True)
            ticks = r.tick_times_s * 1e6
            res[kind] = r
            print(f"{case:9} {kind:11} {r.peak_deviation_deg:9.2f} {fmt_rec(r.recovery_time_s):>6} "
                  f"{r.iae_rad_s * 1e3:11.2f} {np.median(ticks):12.1f} {np.percentile(ticks, 99):12.1f}")
        lad, pid = res["ladrc"], res["pid"]
        print(f"{case:9} {'PID/LADRC':11} {pid.peak_deviation_deg / lad.peak_deviation_deg:9.2f} "
              f"{'':>6} {pid.iae_rad_s / lad.iae_rad_s:11.2f}")


def allocator_cost(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    tau = np.array([0.03, -0.02, 0.01])
    for _ in range(200):
        alloc.allocate(15.6, tau, True)
    n = 3000
    times = np.empty(n)
    for i in range(n):
        t0 = time.thread_time_ns()
        alloc.allocate(15.6, tau, True)
        times[i] = (time.thread_time_ns() - t0) * 1e-9
    print(f"Allocator.allocate CPU time: p50 {np.median(times) * 1e6:.1f} us, p99 "
          f"{np.percentile(times, 99) * 1e6:.1f} us")


def full_sim(vehicle: VehicleParams, noise_rad: float | None) -> None:
    try:
        from ductopus_ros.core.sim.closed_loop import ClosedLoop
        from ductopus_ros.core.sim.sim import InitialParams, SimConfig, Simulator
    except ImportError as exc:
        print(f"--full: core simulator not available ({exc})")
        return
    from ductopus_ros.core.control.attitude_controller import THRUST_ALTITUDE
    from ductopus_ros.core.sim.mocap_emulator import MocapParams
    mocap = MocapParams() if noise_rad is None else MocapParams(attitude_noise_rad=noise_rad)
    seq = [([1], 0.025), ([5], 0.035), ([3], 0.045), ([7, 8], 0.065)]
    print(f"6-DOF core simulator, altitude hold at 1 m, mocap noise {mocap.attitude_noise_rad:g} rad, "
          "loads spread round the duct (65 g on two adjacent magnets: one holds ~60 g)")
    print(f"{'load':14} {'controller':10} {'peak deg':>9} {'rec s':>6} {'IAE mrad s':>11}")
    sums = {}
    for kind in ("ladrc", "pid"):
        sim = Simulator(vehicle, SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True),
                                           mocap=mocap))
        ctl = AttitudeController(vehicle, ControllerConfig(controller_type=kind))
        loop = ClosedLoop(sim, ctl, Allocator(vehicle))
        sp = Setpoint(thrust_mode=THRUST_ALTITUDE, altitude_m=1.0, thrust_n=vehicle.hover_thrust_n)
        loop.run(2.0, sp)
        sim.set_magnets([1.0] * 8)
        for slots, mass in seq:
            ok = sim.attach_load(slots, mass)
            if not ok.success:
                print(f"attach {mass * 1e3:.0f} g on {slots} failed: {ok.message}")
                return
            lg = loop.run(2.0, sp)
            dev = np.degrees(np.hypot(lg.roll, lg.pitch))
            outside = np.nonzero(dev > 0.5)[0]
            rec = (lg.time_s[outside[-1]] - lg.time_s[0]) if outside.size else 0.0
            iae = float(np.trapezoid(np.radians(dev), lg.time_s)) if hasattr(np, "trapezoid") \
                else float(np.trapz(np.radians(dev), lg.time_s))
            sums.setdefault(kind, []).append((dev.max(), iae))
            label = f"{mass * 1e3:.0f} g slot {'+'.join(map(str, slots))}"
            print(f"{label:14} {kind:10} {dev.max():9.2f} {rec if rec < 1.99 else math.inf:6.2f} "
                  f"{iae * 1e3:11.2f}")
        print(f"{'':14} {kind:10} estimated mass {ctl.output.eso.estimated_mass:.3f} kg "
              f"(true {vehicle.body.mass_kg + sum(m for _, m in seq):.3f})")
    lp, pp = np.array(sums["ladrc"]), np.array(sums["pid"])
    print(f"{'65 g':14} {'PID/LADRC':10} {pp[-1, 0] / lp[-1, 0]:9.2f} {'':>6} {pp[-1, 1] / lp[-1, 1]:11.2f}")


def graph_latency(rate_hz: float, seconds: float) -> None:
    """attitude_controller + actuator_allocator as processes: state -> actuator command latency
    (matched by source_stamp) and the gap between consecutive commands."""
    import os
    import threading

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from ductopus_interfaces.msg import ActuatorCommand, AttitudeSetpoint, AttitudeState
    from std_srvs.srv import SetBool

    from ductopus_ros import names
    from ductopus_ros.bench import node_harness

    h = node_harness()
    CONFIG, NodeProcess, RosPeer = h.CONFIG, h.NodeProcess, h.RosPeer

    peer = RosPeer("bench_control")
    procs = [NodeProcess("attitude_controller", params_files=[CONFIG / "attitude_controller.yaml"],
                         params={"scheduling.rate_hz": rate_hz}),
             NodeProcess("actuator_allocator", params_files=[CONFIG / "actuator_allocator.yaml"])]
    sent: dict[tuple[int, int], float] = {}
    lat: list[float] = []
    arrivals: list[float] = []

    def on_cmd(m: ActuatorCommand) -> None:
        now = time.perf_counter()
        arrivals.append(now)
        t = sent.pop((m.source_stamp.sec, m.source_stamp.nanosec), None)
        if t is not None:
            lat.append(now - t)

    stop = threading.Event()
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.wait_discoverable(peer, 60)
        peer.node.create_subscription(ActuatorCommand, names.ACTUATORS, on_cmd, names.QOS_STREAM)
        pub = peer.publisher(AttitudeState, names.STATE, names.QOS_STREAM)
        sp_pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)

        def stream() -> None:
            deadline = time.monotonic()
            k = 0
            while not stop.is_set():
                m = AttitudeState()
                m.header.stamp = peer.node.get_clock().now().to_msg()
                m.orientation.w = 1.0
                m.tracking_valid = True
                sent[(m.header.stamp.sec, m.header.stamp.nanosec)] = time.perf_counter()
                pub.publish(m)
                if k % 12 == 0:
                    sp = AttitudeSetpoint()
                    sp.thrust = 15.6
                    sp_pub.publish(sp)
                k += 1
                deadline += 1.0 / 120.0
                stop.wait(max(deadline - time.monotonic(), 0.0))

        th = threading.Thread(target=stream, daemon=True)
        th.start()
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            if peer.call(SetBool, names.ARM, SetBool.Request(data=True)).success:
                break
            time.sleep(0.1)
        lat.clear()
        arrivals.clear()
        time.sleep(seconds)
        stop.set()
        th.join(2.0)
        lt = np.array(lat) * 1e3
        gaps = np.diff(np.array(arrivals)) * 1e3
        print(f"graph at {rate_hz:g} Hz tick, 120 Hz states, {seconds:g} s: state -> actuators/command "
              f"latency p50 {np.percentile(lt, 50):.2f} p99 {np.percentile(lt, 99):.2f} max "
              f"{lt.max():.2f} ms (n={lt.size}); command gap p50 {np.percentile(gaps, 50):.2f} p99 "
              f"{np.percentile(gaps, 99):.2f} max {gaps.max():.2f} ms (n={gaps.size})")
    finally:
        stop.set()
        for p in procs:
            if p.running():
                p.stop(30.0)
        peer.close()


def sweep(vehicle: VehicleParams) -> None:
    print("tuning sweep on the 'spread' case (sorted by IAE)")
    rows = []
    for wc in (8.0, 10.0, 12.0, 14.0, 16.0):
        for k in (3.0, 4.0, 5.0):
            c = ControllerConfig(controller_type="ladrc", ladrc=LadrcConfig(
                w_c_rad_s=(wc, wc, 6.0), w_o_rad_s=(k * wc, k * wc, 30.0)))
            r = run_case(vehicle, c, "spread", False)
            rows.append(("ladrc", f"w_c {wc:g} w_o {k * wc:g}", r))
    for w in (6.0, 8.0, 10.0, 12.0, 15.0):
        for a in (0.25, 0.5, 1.0):
            g = [pid_gains_for_bandwidth(x, a) for x in (w, w, 5.0)]
            gains = [tuple(v) for v in zip(*g, strict=True)]
            c = ControllerConfig(controller_type="pid", pid=PidConfig(*gains))
            r = run_case(vehicle, c, "spread", False)
            rows.append(("pid", f"w {w:g} a {a:g}", r))
    for kind in ("ladrc", "pid"):
        mine = sorted((r for r in rows if r[0] == kind), key=lambda r: r[2].iae_rad_s)
        for _, label, r in mine[:5]:
            print(f"{kind:6} {label:18} peak {r.peak_deviation_deg:5.2f} deg rec "
                  f"{fmt_rec(r.recovery_time_s):>5} s IAE {r.iae_rad_s * 1e3:6.2f} mrad s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", choices=sorted(CASES), action="append",
                    help="case(s) to run (default: all)")
    ap.add_argument("--servo-rate", type=float, default=None, help="servo slew, vane units/s")
    ap.add_argument("--full", action="store_true", help="also fly the 6-DOF core simulator")
    ap.add_argument("--sweep", action="store_true", help="run the tuning sweep")
    ap.add_argument("--graph", type=float, nargs="*", metavar="RATE_HZ",
                    help="also run the two nodes as processes and measure state -> command "
                         "latency and command gaps at these tick rates (default 200 500)")
    ap.add_argument("--graph-seconds", type=float, default=10.0)
    ap.add_argument("--mocap-noise", type=float, default=None,
                    help="--full: mocap attitude noise, rad (default: the emulator's)")
    args = ap.parse_args(argv)
    vehicle = VehicleParams()
    if args.servo_rate:
        vehicle = dataclasses.replace(vehicle, vane=dataclasses.replace(
            vehicle.vane, servo_rate_max=args.servo_rate))
    axis_table(vehicle, args.case or ["spread", "small", "noisy", "onesided"])
    allocator_cost(vehicle)
    if args.full:
        full_sim(vehicle, args.mocap_noise)
    if args.sweep:
        sweep(vehicle)
    if args.graph is not None:
        for rate in args.graph or [200.0, 500.0]:
            graph_latency(rate, args.graph_seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
