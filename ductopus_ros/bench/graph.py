"""Demo graph on a 2-core budget: CPU per process, CPU per message, pose -> MAVLink latency.

    python -m ductopus_ros.bench.graph [--seconds 20] [--json out.json] [--out output/bench_graph]

Everything runs at NORMAL scheduling (SCHED_OTHER) with the demo's nice weights (flight chain
and sim -5 where permitted, the rest +5; checked and printed from /proc/<pid>/stat), the demo
graph at 200 Hz control / 120 Hz mocap. Two parts, each with an
**idle** phase (graph up, vehicle disarmed on the ground, mocap streaming) and a **flying**
phase (armed, altitude hold at 1 m):

1. **CPU** - the demo graph exactly as ``scripts/demo`` starts it (:class:`demo_graph.Graph`:
   ``sim`` with NatNet Motive emulation and the MAVLink board stand-in, ``mocap_ingest``,
   ``attitude_controller``, ``actuator_allocator``, ``slot_manager``, ``mavlink_bridge``,
   ``bag_record -a``). This process is the **runner**: it publishes an AttitudeSetpoint
   (``THRUST_ALTITUDE``, 1 m) at 50 Hz from a plain sleep loop (no executor, no subscription
   during the windows) and calls ``control/arm`` between the phases. CPU % of one core per
   process = delta(utime + stime) from /proc/<pid>/stat over the window (runner: its own
   /proc/self/stat, all threads). Sums: onboard chain = ingest + controller + allocator +
   slot_manager + bridge (goals flying <= 40 %, idle <= 20 %), sim (<= 25 %), whole graph incl.
   recorder and runner (<= 100 %).

2. **Latency** - the chain processes (the same five, no sim) with this process playing Motive
   and the flight board (``bench_pipeline.Ends``: NatNet frames of a static pose 1 m up, and a
   board that stamps each SET_ACTUATOR_CONTROL_TARGET arrival), ``bag_record`` on ``state`` and
   ``actuators/command`` only (to follow each frame's stamps), analysed with
   ``bench_pipeline.analyse``: latency = board arrival - NatNet send of the frame, first
   actuator frame per mocap frame; gap = time between consecutive actuator frames at the board.
   Goals (flying): p99 <= 2 ms, gap p99 <= period + 0.5 ms = 5.5 ms. Disarmed the controller
   sends only 10 Hz, so the idle gap is ~100 ms by design and the gap goal is for flying only.

**Counting messages (CPU us per message)**, over the same CPU windows, with no extra subscriber
in the graph: afterwards the demo's own bag (``bag_record -a``) is read and every topic's
messages whose publish time (DDS source timestamp) falls in the window are counted; frames that
are not ROS messages come from the nodes' own cumulative counters in their /diagnostics (also in
the bag, 1 Hz, linearly interpolated at the window edges). Every sample published on a topic a
process subscribes to counts as taken in, polled subscriptions included (DDS receives and stores
each of them even when the node only takes the newest when it steps); 1 Hz /diagnostics and
latched topics that do not change are ignored. Per process (in + out):

* mocap_ingest: NatNet frames in (diag ``samples``) + ``state`` + ``mocap/pose`` out;
* attitude_controller: ``state`` + ``actuators/command`` (polled) + ``control/setpoint`` (the
  runner's 50 Hz) in, ``control/wrench`` + ``control/eso`` out;
* actuator_allocator: ``control/wrench`` + ``control/eso`` (polled) in, ``actuators/command`` out;
* mavlink_bridge: ``actuators/command`` + ``control/eso`` (polled) + ``mocap/pose`` (polled, all
  120 Hz counted though it forwards 30 Hz) + ``slots/magnets`` in, MAVLink actuator frames out
  (diag ``actuator_frames_sent``; the number of actuator commands if that counter is missing)
  + ``board/status`` + ``rc/joy`` out; the board's MAVLink telemetry in (diag ``received``);
* slot_manager: ``control/eso`` + ``board/status`` in, ``slots/state`` + ``slots/magnets`` out.

Approximations: a best-effort sample the recorder missed is not counted (the recorder's own
drops; the bag is cross-checked against the ingest's ``accepted`` counter and printed); window
edges are +-1 message. On a shared machine the CPU figures include the cost of being preempted
(cache) and the latency figures include waiting for a CPU: run it on a quiet machine for numbers
to quote. The last line of stdout is a JSON summary that scripts/bench collects.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
import types
from pathlib import Path

import numpy as np

from ductopus_ros import names as N
from ductopus_ros.bench import ROOT
from ductopus_ros.bench import pipeline as BP
from ductopus_ros.bench.graph_parts import CHAIN, CONTROL_HZ, MOCAP_HZ, SETPOINT_HZ
from ductopus_ros.bench.graph_parts.counts import (
    WIRING,
    armed_now,
    armed_share,
    counter_delta,
    messages,
    mode_changes,
    read_counts,
    topic_counts,
)
from ductopus_ros.bench.graph_parts.report import print_details, print_table, report
from ductopus_ros.tools.demo_graph import Graph, GraphOptions

TICK = os.sysconf("SC_CLK_TCK")
SCHED_NAMES = {0: "OTHER", 1: "FIFO", 2: "RR", 3: "BATCH", 5: "IDLE", 6: "DEADLINE"}

def log(s: str) -> None:
    print(s, flush=True)


# ----------------------------------------------------------------------------- /proc
def proc_stat(pid: int | str) -> list[str]:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()   # fields from 3 (state) on


def cpu_s(pid: int | str) -> float:
    st = proc_stat(pid)
    return (int(st[11]) + int(st[12])) / TICK         # utime (14), stime (15)


def sched_of(pid: int | str) -> str:
    st = proc_stat(pid)
    return f"{SCHED_NAMES.get(int(st[38]), st[38])}/nice {st[16]}"   # policy (41), nice (19)


def pids(graph: Graph) -> dict[str, int | str]:
    out: dict[str, int | str] = {p.name: p.pid for p in graph.procs}
    out["runner"] = "self"
    return out


# ----------------------------------------------------------------------------- runner
class Runner:
    """The runner role: one publisher, one service client, no subscription in the windows."""

    def __init__(self) -> None:
        import rclpy
        from ductopus_interfaces.msg import AttitudeSetpoint
        from std_srvs.srv import SetBool

        self.rclpy = rclpy
        self.SetBool = SetBool
        rclpy.init()
        self.node = rclpy.create_node("bench_graph_runner")
        self.pub = self.node.create_publisher(AttitudeSetpoint, N.SETPOINT, N.QOS_RELIABLE)
        self.arm_client = self.node.create_client(SetBool, N.ARM)
        self.sp = AttitudeSetpoint()
        self.sp.thrust_mode = AttitudeSetpoint.THRUST_ALTITUDE
        self.sp.altitude = 1.0
        self.published = 0

    def wait_for_state(self, n: int = 20, timeout_s: float = 40.0) -> int:
        """A temporary raw subscription to ``state``, removed before any window."""
        got = [0]
        sub = self.node.create_subscription(
            self._state_type(), N.STATE, lambda _m: got.__setitem__(0, got[0] + 1),
            N.QOS_STREAM, raw=True)
        deadline = time.monotonic() + timeout_s
        while got[0] < n and time.monotonic() < deadline:
            self.rclpy.spin_once(self.node, timeout_sec=0.1)
        self.node.destroy_subscription(sub)
        return got[0]

    @staticmethod
    def _state_type() -> type:
        from ductopus_interfaces.msg import AttitudeState
        return AttitudeState

    def other_nodes(self) -> list[str]:
        return sorted(ns.rstrip("/") + "/" + n for n, ns in self.node.get_node_names_and_namespaces()
                      if n != "bench_graph_runner" and not n.startswith("_"))

    def setpoints_for(self, seconds: float) -> None:
        """Publish the setpoint at 50 Hz for ``seconds`` (a sleep loop, never bursts)."""
        period = 1.0 / SETPOINT_HZ
        end = time.monotonic() + seconds
        t_next = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= end:
                return
            if now >= t_next:
                self.pub.publish(self.sp)
                self.published += 1
                t_next += period
                if t_next < now:
                    t_next = now + period
            time.sleep(max(0.0, min(t_next, end) - time.monotonic()))

    def arm(self, tries: int = 8) -> str:
        if not self.arm_client.wait_for_service(timeout_sec=10.0):
            return "control/arm not available within 10 s"
        msg = "no answer"
        for _ in range(tries):
            fut = self.arm_client.call_async(self.SetBool.Request(data=True))
            self.rclpy.spin_until_future_complete(self.node, fut, timeout_sec=5.0)
            if fut.done() and fut.result() is not None:
                msg = fut.result().message
                if fut.result().success:
                    return ""
            else:
                msg = "no answer within 5 s"
            self.setpoints_for(1.0)
        return f"arming refused: {msg}"

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def take_off(runner: "Runner", log_path: Path, settle_s: float, tries: int = 3) -> list[str]:
    """Arm, publish setpoints for settle_s; re-arm (up to `tries` in all) when the controller left
    ARMED meanwhile (a failsafe). Returns what happened, for the report."""
    notes = []
    for i in range(tries):
        err = runner.arm()
        if err:
            notes.append(f"arm {i + 1}: {err}")
            continue
        runner.setpoints_for(settle_s)
        if armed_now(log_path):
            return notes
        notes.append(f"arm {i + 1}: controller left ARMED during the {settle_s:.0f} s settle "
                     f"(last change: {mode_changes(log_path)[-1:]})")
    return notes


# ----------------------------------------------------------------------------- part 1
def cpu_part(out: Path, seconds: float) -> dict:
    shutil.rmtree(out, ignore_errors=True)   # the recorder refuses an existing bag folder
    out.mkdir(parents=True, exist_ok=True)
    # the demo's scheduling: normal (SCHED_OTHER), its default nice weights
    graph = Graph(GraphOptions(out_dir=out, record=True, control_rate_hz=CONTROL_HZ,
                               mocap_rate_hz=MOCAP_HZ, chain_rt_priority=0))
    res: dict = {"phases": {}, "errors": []}
    runner = None
    windows: dict[str, tuple[float, float]] = {}
    ctl_log = graph.logs / "attitude_controller.log"
    with graph:
        try:
            graph.start(settle_s=1.0)
            runner = Runner()
            n = runner.wait_for_state()
            if n < 20:
                raise RuntimeError(f"only {n} state messages within 40 s; logs in {graph.logs}")
            others = [x for x in runner.other_nodes() if x not in
                      {"/" + n for n in CHAIN + ("sim", "rosbag2_recorder")}]
            res["other_nodes_in_domain"] = others
            if others:
                log(f"WARNING: other nodes in domain {os.environ['ROS_DOMAIN_ID']}: {others}")
            res["scheduling"] = {k: sched_of(v) for k, v in pids(graph).items()}
            runner.setpoints_for(4.0)      # recorder discovers every topic; setpoint in place
            for phase in ("idle", "flying"):
                if phase == "flying":   # take off and settle at 1 m
                    res["take_off"] = take_off(runner, ctl_log, 8.0)
                graph.check_alive()
                p = pids(graph)
                c0 = {k: cpu_s(v) for k, v in p.items()}
                n0 = runner.published
                t0w, t0 = time.time(), time.monotonic()
                runner.setpoints_for(seconds)
                c1 = {k: cpu_s(v) for k, v in p.items()}
                dt = time.monotonic() - t0
                windows[phase] = (t0w, t0w + dt)
                pct = {k: 100.0 * (c1[k] - c0[k]) / dt for k in p}
                res["phases"][phase] = {"window_s": dt, "cpu_pct": pct, "setpoints": runner.published - n0,
                                        "cpu_s": {k: c1[k] - c0[k] for k in p}}
                log(f"[cpu] {phase}: " + " ".join(f"{k} {v:.1f}" for k, v in pct.items()) + " %")
        except RuntimeError as exc:
            res["errors"].append(str(exc))
            log(f"[cpu] FAILED: {exc}")
        finally:
            if runner is not None:
                res["setpoints_published"] = runner.published
                runner.close()
            unclean = graph.stop()
            res["exits"] = {p.name: p.exit_code for p in graph.procs}
            res["unclean"] = [p.name for p in unclean]
    res["logs"] = str(graph.logs)
    if len(windows) < 2:
        return res
    try:
        counts, diags, height = read_counts(out / "bag", windows, windows["flying"])
    except Exception as exc:  # noqa: BLE001 - a bag that does not open is a result to report
        res["errors"].append(f"bag {out / 'bag'} unreadable: {exc}")
        return res
    changes = mode_changes(ctl_log)
    for phase, (a, b) in windows.items():
        ph = res["phases"][phase]
        tc, src = topic_counts(counts[phase], diags, a, b, ph["setpoints"])
        ph["bag_counts"] = counts[phase]
        ph["topic_counts"], ph["count_source"] = tc, src
        ph["armed_share"], ph["mode_changes"] = armed_share(changes, a, b)
        ph["msgs"] = {}
        for proc in WIRING:
            n_in, n_out, notes = messages(proc, tc, diags, a, b)
            cpu = ph["cpu_s"][proc]
            ph["msgs"][proc] = {"in": n_in, "out": n_out, "notes": notes,
                                "us_per_msg": 1e6 * cpu / (n_in + n_out) if n_in + n_out else math.nan}
        acc = counter_delta(diags, "mocap_ingest", "accepted", a, b)
        ph["bag_check_state"] = {"bag": counts[phase].get(N.STATE, 0), "ingest_accepted": acc}
        ph["ingest_counters"] = {k: counter_delta(diags, "mocap_ingest", k, a, b) for k in
                                 ("gaps", "missed_frames", "stale_events")}
    h = np.array([z for _, z in height])
    res["phases"]["flying"]["height_m"] = (
        {"mean": float(h.mean()), "min": float(h.min()), "max": float(h.max()), "n": int(h.size)}
        if h.size else None)
    res["controller_mode_changes"] = [(round(t - windows["idle"][0], 2), f"{a}->{b}")
                                      for t, a, b in changes]
    return res


# ----------------------------------------------------------------------------- part 2
def weigh_like_the_chain() -> str:
    """This process's Motive and board ends stand in for hardware, as the sim does in the demo
    graph: give it the chain's CPU weight (nice, and its autogroup's) when permitted. At nice 0
    beside a chain at -5 its NatNet thread was held up past the 3-frame stale limit."""
    nice = GraphOptions.chain_nice
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(nice))
    except OSError as exc:
        return f"nice {nice} not permitted ({exc.strerror}): the ends run at nice 0"
    return f"the ends at nice {nice}"


def latency_part(out: Path, seconds: float) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    log(f"[latency] {weigh_like_the_chain()}")
    graph = Graph(GraphOptions(out_dir=out, record=False, nodes=CHAIN, control_rate_hz=CONTROL_HZ,
                               mocap_rate_hz=MOCAP_HZ, chain_rt_priority=0))
    res: dict = {"phases": {}, "errors": []}
    ends = BP.Ends(MOCAP_HZ, graph.ports["natnet_command"], graph.ports["mavlink"]).start()
    runner = None
    windows: dict[str, tuple[float, float]] = {}
    with graph:
        try:
            graph.start(settle_s=0.5)
            graph.procs.append(graph.process(
                "bag_record", args=["-o", str(out / "bag"), N.STATE, N.ACTUATORS],
                ros_args=False, nice=GraphOptions.other_nice).start())
            runner = Runner()
            if runner.wait_for_state() < 20:
                raise RuntimeError(f"no state within 40 s; logs in {graph.logs}")
            deadline = time.monotonic() + 30.0
            while len(ends.arrivals) < 20 and time.monotonic() < deadline:
                runner.setpoints_for(0.2)
            if len(ends.arrivals) < 20:
                raise RuntimeError(f"no actuator frames at the board within 30 s; logs in {graph.logs}")
            res["scheduling"] = {k: sched_of(v) for k, v in pids(graph).items()}
            runner.setpoints_for(2.0)
            for phase in ("idle", "flying"):
                if phase == "flying":
                    res["take_off"] = take_off(runner, graph.logs / "attitude_controller.log", 3.0)
                graph.check_alive()
                a = time.time()
                runner.setpoints_for(seconds)
                windows[phase] = (a, time.time())
        except RuntimeError as exc:
            res["errors"].append(str(exc))
            log(f"[latency] FAILED: {exc}")
        finally:
            if runner is not None:
                runner.close()
            unclean = graph.stop()
            ends.stop()
            res["exits"] = {p.name: p.exit_code for p in graph.procs}
            res["unclean"] = [p.name for p in unclean]
    if not windows:
        return res
    cmd_map, states = BP.read_bag(out / "bag")
    changes = mode_changes(graph.logs / "attitude_controller.log")
    res["controller_mode_changes"] = [(round(t - windows["idle"][0], 2), f"{a}->{b}")
                                      for t, a, b in changes]
    for phase, (a, b) in windows.items():
        sub = types.SimpleNamespace(rate=ends.rate,
                                    sent=[s for s in ends.sent if a <= s[0] <= b],
                                    arrivals=[x for x in ends.arrivals if a <= x[0] <= b])
        r = BP.analyse(sub, cmd_map, states, CONTROL_HZ, a)
        r["armed_share"], r["mode_changes"] = armed_share(changes, a, b)
        res["phases"][phase] = r
        L, G = r["latency_ms"], r["gap_ms"]
        log(f"[latency] {phase}: latency p50 {L['p50']:.2f} p99 {L['p99']:.2f} max {L['max']:.2f} ms "
            f"(n {L['n']}), gap p99 {G['p99']:.2f} ms")
    return res


def quiet_domain(first: int, tries: int = 6, listen_s: float = 2.0) -> tuple[int, list[str]]:
    """The first domain from `first` on (step 7) in which no other ROS node is seen on this host."""
    import rclpy

    seen: list[str] = []
    for i in range(tries):
        d = 10 + (first - 10 + 7 * i) % 90
        rclpy.init(domain_id=d)
        try:
            node = rclpy.create_node("bench_graph_probe")
            end = time.monotonic() + listen_s
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
            seen = [n for n in node.get_node_names() if n != "bench_graph_probe"]
            node.destroy_node()
        finally:
            rclpy.try_shutdown()
        if not seen:
            return d, []
        log(f"domain {d} is in use by {sorted(set(seen))[:6]}: trying another")
    return d, seen


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="window per phase (>= 20 s)")
    ap.add_argument("--json", help="write all results here")
    ap.add_argument("--out", default=str(ROOT / "output" / "bench_graph"))
    opts = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    dom = os.environ.get("DUCTOPUS_BENCH_DOMAIN_ID") or os.environ.get("ROS_DOMAIN_ID")
    if not dom:   # run directly: one from the pid, skipping domains other engineers are using
        d, busy = quiet_domain(10 + os.getpid() % 90)
        dom = str(d)
        if busy:
            log(f"WARNING: no quiet domain found; domain {dom} has {busy[:6]}")
    os.environ["ROS_DOMAIN_ID"] = dom
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    load0 = os.getloadavg()
    log(f"bench_graph: {CONTROL_HZ:.0f} Hz control / {MOCAP_HZ:.0f} Hz mocap, window {opts.seconds:.0f} s "
        f"per phase, ROS_DOMAIN_ID={dom} (localhost), normal scheduling; load average "
        f"{load0[0]:.1f} on {os.cpu_count()} cores")
    out = Path(opts.out)
    cpu = cpu_part(out / "cpu", opts.seconds)
    lat = latency_part(out / "latency", opts.seconds)
    load1 = os.getloadavg()

    print_details(cpu, lat, out)
    log(f"machine load average {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores "
        f"(shared machine: figures are noisy)")
    log("")
    header = ["figure", "idle", "flying", "goal", "met"]
    rows = report(cpu, lat)
    print_table(header, rows)
    if opts.json:
        Path(opts.json).write_text(json.dumps({"cpu": cpu, "latency": lat, "load": [load0, load1],
                                               "rows": rows}, indent=2, default=str))
    print(json.dumps({"bench": "graph", "header": header, "rows": rows,
                      "load": [load0[0], load1[0]]}))
    failed = cpu.get("errors") or lat.get("errors") or cpu.get("unclean") or lat.get("unclean")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
