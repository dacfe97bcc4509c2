"""Simulator real-time factors: the core (no ROS) and the ROS graph in lockstep.

Prints, for the core simulator at its default 1 kHz RK4:
  * plant only (open-loop hover, no controller),
  * closed loop (core/sim/closed_loop.py) with the project's mocap pipeline, AttitudeController
    and Allocator (mocap at 120 Hz, control on every frame + 200 Hz ticks), with the share of
    wall time spent in each part,
and for the ROS graph: sim (lockstep, truth on `state`, /clock) + attitude_controller +
actuator_allocator on simulated time, armed and hovering, measured from /clock over wall time.
Targets: core closed loop >= 200x, ROS lockstep >= 1x.

Usage: source env.sh; ROS_DOMAIN_ID=<id> python -m ductopus_ros.bench.sim [--seconds 20] [--ros-seconds 10]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from ductopus_ros.bench import ROOT
from ductopus_ros.core.allocation.actuator_allocator import Allocator
from ductopus_ros.core.control.attitude_controller import AttitudeController, Setpoint
from ductopus_ros.core.sim.closed_loop import ClosedLoop
from ductopus_ros.core.sim.sim import InitialParams, SimConfig, Simulator
from ductopus_ros.core.util.params import VehicleParams
from ductopus_ros.core.util.stamps import stamp_to_s

V = VehicleParams()
HOVER = SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True))


def bench_plant(seconds: float, repeats: int = 3) -> tuple[list[float], list[float]]:
    """Wall-time and CPU-time real-time factors (CPU time is what the code costs; wall time
    also shows what the other processes on a shared machine take away)."""
    wall, cpu = [], []
    for _ in range(repeats):
        sim = Simulator(V, HOVER)
        n = int(seconds / sim.dt_s)
        t0, c0 = time.perf_counter(), time.process_time()
        sim.advance(n)
        wall.append(seconds / (time.perf_counter() - t0))
        cpu.append(seconds / max(time.process_time() - c0, 1e-9))
    return wall, cpu


class _Timed:
    """Wraps an object's method to add its wall time to a counter."""

    def __init__(self, obj, method: str) -> None:
        self.obj, self.total, self.calls = obj, 0.0, 0
        self._f = getattr(obj, method)
        setattr(obj, method, self)

    def __call__(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return self._f(*a, **k)
        finally:
            self.total += time.perf_counter() - t0
            self.calls += 1


def bench_closed_loop(seconds: float, repeats: int = 3
                      ) -> tuple[list[float], list[float], dict[str, tuple]]:
    rtfs, cpus = [], []
    shares: dict[str, float] = {}
    for i in range(repeats):
        sim = Simulator(V, HOVER)
        ctl, alloc = AttitudeController(V), Allocator(V)
        loop = ClosedLoop(sim, ctl, alloc)
        timers = {}
        if i == repeats - 1:            # the breakdown on the last run only (wrappers cost a bit)
            timers = {"physics (Simulator.advance)": _Timed(sim, "advance"),
                      "controller (AttitudeController.step)": _Timed(ctl, "step"),
                      "allocator (Allocator.allocate)": _Timed(alloc, "allocate"),
                      "mocap pipeline (MocapPipeline.process)": _Timed(loop.pipeline, "process")}
        sp = Setpoint(thrust_n=V.hover_thrust_n)
        t0, c0 = time.perf_counter(), time.process_time()
        loop.run(seconds, sp, log=False)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        if timers:
            for name, t in timers.items():
                shares[name] = (t.total / wall, t.total / t.calls * 1e6, t.calls)
            rest = wall - sum(t.total for t in timers.values())
            shares["loop glue (ClosedLoop)"] = (rest / wall, float("nan"), 0)
        else:
            rtfs.append(seconds / wall)
            cpus.append(seconds / max(cpu, 1e-9))
    return rtfs, cpus, shares


def bench_rate_tradeoff(seconds: float, rate_hz: float) -> tuple[float, float]:
    """Closed-loop RTF at another physics rate and the largest roll difference (deg) against
    the 1 kHz default over a 45 g load handed to slot 3 (the paper's kind of manoeuvre)."""
    import dataclasses

    import numpy as np

    def run(rate: float):
        cfg = dataclasses.replace(HOVER, physics=dataclasses.replace(HOVER.physics, rate_hz=rate))
        sim = Simulator(V, cfg)
        loop = ClosedLoop(sim, AttitudeController(V), Allocator(V))
        t0 = time.perf_counter()
        loop.run(1.0, Setpoint(thrust_n=V.hover_thrust_n))
        sim.set_magnets([0, 0, 1, 0, 0, 0, 0, 0])
        sim.attach_load([3], 0.045)
        log = loop.run(seconds - 1.0, Setpoint(thrust_n=V.hover_thrust_n + 0.045 * 9.81))
        return seconds / (time.perf_counter() - t0), log

    _, ref = run(HOVER.physics.rate_hz)
    rtf, other = run(rate_hz)
    roll_other = np.interp(ref.time_s, other.time_s, other.roll)
    return rtf, float(np.degrees(np.max(np.abs(roll_other - ref.roll))))


def _cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_ros(seconds: float) -> float | None:
    """Start the three nodes, arm, hover; return the lockstep real-time factor (or None)."""
    import rclpy
    from ductopus_interfaces.msg import AttitudeSetpoint
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import SetBool

    from ductopus_ros import names

    lib = Path(os.environ.get("DUCTOPUS_LIB", ROOT / "install/ductopus_ros/lib/ductopus_ros"))
    vehicle = str(ROOT / "config" / "ductopus.yaml")
    logs = Path(tempfile.mkdtemp(prefix="bench-sim-"))
    cmds = {
        "sim": ["-p", "lockstep:=true", "-p", "publish_state:=true", "-p", "clock.publish:=true",
                "-p", "initial.altitude_m:=1.0", "-p", "initial.hovering:=true"],
        "attitude_controller": ["-p", "use_sim_time:=true"],
        "actuator_allocator": ["-p", "use_sim_time:=true"],
    }
    procs = []
    for exe, extra in cmds.items():
        log = open(logs / f"{exe}.log", "wb")
        procs.append(subprocess.Popen([str(lib / exe), "--ros-args", "--params-file", vehicle, *extra],
                                      stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
    rclpy.init()
    node = rclpy.create_node("bench_sim")
    clock = []
    node.create_subscription(Clock, names.CLOCK, lambda m: clock.append(
        (time.monotonic(), stamp_to_s(m.clock))), 10)
    sp_pub = node.create_publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    arm = node.create_client(SetBool, names.ARM)
    try:
        deadline = time.monotonic() + 60
        armed = False
        while time.monotonic() < deadline and not armed:
            rclpy.spin_once(node, timeout_sec=0.05)
            if sp_pub.get_subscription_count() and arm.service_is_ready():
                sp = AttitudeSetpoint()
                sp.thrust = V.hover_thrust_n
                sp_pub.publish(sp)
                fut = arm.call_async(SetBool.Request(data=True))
                t_end = time.monotonic() + 2.0
                while not fut.done() and time.monotonic() < t_end:
                    rclpy.spin_once(node, timeout_sec=0.05)
                armed = fut.done() and fut.result().success
        if not armed:
            print(f"  ROS graph: could not arm the controller (logs in {logs})")
            return None
        clock.clear()
        cpu0s = [_cpu_s(p.pid) for p in procs]
        t_end = time.monotonic() + max(60.0, 30.0 * seconds)   # give up on a stalled graph
        while time.monotonic() < t_end and (not clock or clock[-1][1] - clock[0][1] < seconds):
            rclpy.spin_once(node, timeout_sec=0.05)
        if len(clock) < 2:
            return None
        cpus = [_cpu_s(p.pid) - c for p, c in zip(procs, cpu0s, strict=True)]
        cpu = sum(cpus)
        (w0, s0), (w1, s1) = clock[0], clock[-1]
        steps = len(clock)
        print(f"  ROS graph lockstep: {s1 - s0:.2f} s simulated in {w1 - w0:.2f} s wall, "
              f"{steps} /clock steps, {(w1 - w0) / steps * 1e3:.2f} ms wall per 5 ms step; "
              f"the three nodes used {cpu:.2f} s CPU ({cpu / steps * 1e3:.2f} ms per step, "
              f"CPU-bound real-time factor {(s1 - s0) / max(cpu, 1e-9):.2f}x)")
        steps_ms = ", ".join(f"{exe} {c / steps * 1e3:.2f}" for exe, c in zip(cmds, cpus, strict=True))
        print(f"    CPU per lockstep step (ms): {steps_ms}")
        return (s1 - s0) / (w1 - w0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            p.send_signal(2)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per core run")
    ap.add_argument("--ros-seconds", type=float, default=10.0, help="simulated seconds, ROS graph")
    ap.add_argument("--no-ros", action="store_true", help="skip the ROS-graph measurement")
    a = ap.parse_args()
    print(f"core simulator, physics {HOVER.physics.rate_hz:.0f} Hz RK4, mocap "
          f"{HOVER.mocap.rate_hz:.0f} Hz, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores")
    plant, plant_cpu = bench_plant(a.seconds)
    print(f"  plant only (open loop):         real-time factor median {statistics.median(plant):7.1f}x "
          f"(runs {', '.join(f'{x:.1f}' for x in plant)}), CPU-time {max(plant_cpu):.1f}x = "
          f"{1e6 / (max(plant_cpu) * HOVER.physics.rate_hz):.1f} us CPU per physics step")
    rtfs, cpus, shares = bench_closed_loop(a.seconds)
    med = statistics.median(rtfs)
    print(f"  closed loop (core controller):  real-time factor median {med:7.1f}x "
          f"(runs {', '.join(f'{x:.1f}' for x in rtfs)}), CPU-time {max(cpus):.1f}x; "
          f"target >= 200x: {'met' if med >= 200 else 'NOT met'}")
    for name, (share, per_call_us, calls) in shares.items():
        extra = f", {per_call_us:6.1f} us per call ({calls} calls)" if calls else ""
        print(f"    {name:38s} {share * 100:5.1f} % of wall time{extra}")
    rtf250, err = bench_rate_tradeoff(5.0, 250.0)
    print(f"  for Monte-Carlo runs: physics.rate_hz 250 gives {rtf250:.1f}x closed loop (mocap "
          f"path); roll differs from 1 kHz by at most {err:.4f} deg over a 45 g load step")
    if not a.no_ros:
        rtf = bench_ros(a.ros_seconds)
        if rtf is not None:
            print(f"  ROS graph lockstep:             real-time factor {rtf:7.2f}x; target >= 1x: "
                  f"{'met' if rtf >= 1 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
