"""Pipeline latency: mocap frame -> MAVLink actuator frame, through all the processes.

    python -m ductopus_ros.bench.pipeline [--seconds 8] [--json out.json] [--no-composed]

This process plays the two pieces of hardware at the ends of the chain, on loopback:

* **Motive**: :class:`core.sim.motive_server.MotiveServer` streams NatNet 4.1 frames at 120 or 240 Hz,
  each stamped mid-exposure = the moment it is sent;
* **the flight board**: :class:`core.sim.board_standin.BoardStandin` receives the bridge's
  SET_ACTUATOR_CONTROL_TARGET frames (a thread blocks on its socket and stamps each arrival).

In between run the real executables as separate processes, exactly as in the demo:
``mocap_ingest`` (NatNet client) -> ``attitude_controller`` (at 200 or 500 Hz) ->
``actuator_allocator`` -> ``mavlink_bridge``, plus ``bag_record`` on ``state`` and
``actuators/command`` to see inside. A frame's path is followed by its stamps: the bridge sends
the ActuatorCommand header stamp as ``time_usec``; that command's ``source_stamp`` is the state's
capture stamp, i.e. the NatNet frame. Latency = board arrival - NatNet send of that frame, taken
for the first actuator frame of each mocap frame (the controller steps on every state at once).
Where the time goes: send -> state published (mocap_ingest), state -> command stamped (controller
+ allocator), command -> board arrival (bridge and the UDP hop). The gap between consecutive
actuator frames at the board is compared with the control period.

With ``--composed`` (default on) the same four node classes also run in one process under one
executor (``ductopus_ros.tools.composed``), as a component container would. Every process runs
at normal scheduling, and the controller is armed (disarmed it answers at 10 Hz only).

Goals: p99 <= 2 ms; gap p99 <= period + 0.5 ms. The last line of stdout is a JSON
summary that scripts/bench collects.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ductopus_ros import names as N
from ductopus_ros.bench import ROOT
from ductopus_ros.core.sim.board_standin import BoardStandin
from ductopus_ros.core.sim.motive_server import MotiveServer
from ductopus_ros.core.util import frames as F
from ductopus_ros.core.util.stamps import stamp_to_s
from ductopus_ros.tools.demo_graph import Graph, GraphOptions

CHAIN = ("mocap_ingest", "attitude_controller", "actuator_allocator", "mavlink_bridge")


def percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x)), "n": int(x.size)}


class Ends:
    """Motive at one end, the board at the other, both in this process."""

    def __init__(self, mocap_rate_hz: float, natnet_port: int, mavlink_port: int) -> None:
        self.rate = mocap_rate_hz
        self.server = MotiveServer(bind_address="127.0.0.1", command_port=natnet_port,
                                   data_port=0, frame_rate_hz=mocap_rate_hz,
                                   clock=time.monotonic)
        self.arrivals: list[tuple[float, int]] = []      # (time.time(), time_usec)
        self.board = BoardStandin(f"udpin:127.0.0.1:{mavlink_port}", watchdog_timeout_s=0.5,
                                  require_arm=False, on_actuator=self._on_actuator)
        self.sent: list[tuple[float, int]] = []          # (time.time() at send, frame number)
        self._stop = threading.Event()
        self._board_thread = threading.Thread(target=self._board_loop, daemon=True)
        self._mocap_thread = threading.Thread(target=self._mocap_loop, daemon=True)

    def _on_actuator(self, time_usec: int, rotor: np.ndarray, vane: np.ndarray) -> None:
        self.arrivals.append((self._now, time_usec))

    def _board_loop(self) -> None:
        import select

        fd = self.board.conn.port.fileno()
        last_tel = 0.0
        while not self._stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.05)
            self._now = time.time()
            self.board.poll(time.monotonic())
            mono = time.monotonic()
            if mono - last_tel > 0.1:
                last_tel = mono
                self.board.send_telemetry(mono, roll=0.0, pitch=0.0, yaw=0.0,
                                          rates_frd=(0.0, 0.0, 0.0), battery_voltage=16.0,
                                          battery_current=1.0, magnet_duty=[0.0] * 8,
                                          armed=False)

    def _mocap_loop(self) -> None:
        period = 1.0 / self.rate
        pos, q_yup = F.ned_to_motive_yup(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0, 0.0]))
        # Motive rigid-body pose of a level vehicle 1 m up; Motive sends (x, y, z, w)
        q_xyzw = (float(q_yup[1]), float(q_yup[2]), float(q_yup[3]), float(q_yup[0]))
        p_m = tuple(float(v) for v in pos)
        n = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            self.server.poll()
            now = time.monotonic()
            if now < t_next:
                time.sleep(min(t_next - now, 0.002))
                continue
            n += 1
            t_wall = time.time()
            self.server.send_frame(n, n * period, p_m, q_xyzw, True,
                                   mid_exposure_ticks=self.server.ticks_now())
            self.sent.append((t_wall, n))
            t_next += period
            if now - t_next > 0.1:        # far behind: skip, never burst
                t_next = now + period

    def start(self) -> "Ends":
        self._now = time.time()
        self._board_thread.start()
        self._mocap_thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._board_thread.join(2)
        self._mocap_thread.join(2)
        self.server.close()
        self.board.close()


def read_bag(bag: Path) -> tuple[dict[int, float], list[tuple[float, float]]]:
    """command header stamp (usec) -> source stamp (s); states: (header stamp s, publish time s)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    cmd: dict[int, float] = {}
    states: list[tuple[float, float]] = []
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, ch, _, m in reader.iter_decoded_messages(
                    topics=["/" + N.ACTUATORS, "/" + N.STATE]):
                if ch.topic == "/" + N.ACTUATORS:
                    usec = m.header.stamp.sec * 1_000_000 + m.header.stamp.nanosec // 1000
                    cmd[usec] = stamp_to_s(m.source_stamp)
                else:
                    st = stamp_to_s(m.header.stamp)
                    states.append((st, st + m.age))
    return cmd, states


def analyse(ends: Ends, cmd: dict[int, float], states: list[tuple[float, float]],
            control_rate_hz: float, t_from: float) -> dict:
    sent = np.array([s[0] for s in ends.sent if s[0] >= t_from])
    arr = [(t, u) for t, u in ends.arrivals if t >= t_from]
    period = 1.0 / ends.rate
    lat, hop_bridge, first_of = [], [], set()
    for t_recv, usec in arr:
        src = cmd.get(usec)
        if src is None or not math.isfinite(src) or sent.size == 0:
            continue
        i = int(np.argmin(np.abs(sent - src)))
        if abs(sent[i] - src) > 0.5 * period or i in first_of:
            continue
        first_of.add(i)
        lat.append(t_recv - sent[i])
        hop_bridge.append(t_recv - usec * 1e-6)
    st = np.array(states) if states else np.zeros((0, 2))
    ingest = []
    ctl = []
    if st.size and sent.size:
        for stamp, pub in st:
            i = int(np.argmin(np.abs(sent - stamp)))
            if abs(sent[i] - stamp) <= 0.5 * period:
                ingest.append(pub - sent[i])
        pubs = {round(s, 6): p for s, p in st}
        for usec, src in cmd.items():
            p = pubs.get(round(src, 6))
            if p is not None and usec * 1e-6 >= t_from:
                ctl.append(usec * 1e-6 - p)
    t_arr = np.array([t for t, _ in arr])
    gaps = np.diff(t_arr) if t_arr.size > 1 else np.zeros(0)

    def ms(x) -> dict:
        return {k: (v * 1e3 if k != "n" else v) for k, v in percentiles(np.array(x)).items()}

    return {"latency_ms": ms(lat), "ingest_ms": ms(ingest), "control_alloc_ms": ms(ctl),
            "bridge_udp_ms": ms(hop_bridge), "gap_ms": ms(gaps),
            "period_ms": 1e3 / control_rate_hz, "frames_sent": int(sent.size),
            "actuator_frames": int(t_arr.size), "matched": len(lat)}


def arm_controller(namespace: str = "", timeout_s: float = 30.0) -> None:
    """Arm attitude_controller (control/arm) once it has a fresh state; raise if it never does."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import SetBool

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_pipeline_arm", namespace=namespace or None, context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    cli = node.create_client(SetBool, N.ARM)
    deadline = time.monotonic() + timeout_s
    reason = "control/arm not available"
    try:
        while time.monotonic() < deadline:
            if not cli.wait_for_service(timeout_sec=1.0):
                continue
            fut = cli.call_async(SetBool.Request(data=True))
            end = time.monotonic() + 5.0
            while not fut.done() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            if fut.done() and fut.result().success:
                return
            reason = fut.result().message if fut.done() else "no answer within 5 s"
            time.sleep(0.5)
        raise RuntimeError(f"could not arm attitude_controller: {reason}")
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def run_case(out: Path, control_rate_hz: float, mocap_rate_hz: float, seconds: float,
             composed: bool) -> dict:
    import shutil

    shutil.rmtree(out, ignore_errors=True)     # the recorder refuses an existing bag folder
    out.mkdir(parents=True, exist_ok=True)
    opts = GraphOptions(out_dir=out, record=False, nodes=() if composed else CHAIN,
                        control_rate_hz=control_rate_hz, mocap_rate_hz=mocap_rate_hz)
    graph = Graph(opts)
    ends = Ends(mocap_rate_hz, graph.ports["natnet_command"], graph.ports["mavlink"]).start()
    procs = []
    try:
        if composed:
            cmd = [sys.executable, "-m", "ductopus_ros.tools.composed", *CHAIN, "--"]
            args = []
            for exe in CHAIN:
                params, remaps = graph.node_params()[exe]
                args += graph.ros_args(exe, params, remaps)[1:]
            procs.append(graph.process("composed", cmd + ["--ros-args", *args],
                                       nice=opts.chain_nice,
                                       rt_priority=opts.chain_rt_priority).start())
        else:
            graph.start(settle_s=0.5)
        rec = graph.process("bag_record", args=["-o", str(out / "bag"), N.STATE, N.ACTUATORS],
                            ros_args=False).start()
        procs.append(rec)
        # armed, the controller answers every state (disarmed it sends 10 Hz only); then wait
        # for the chain to deliver actuator frames, and measure
        arm_controller(graph.opts.namespace)
        deadline = time.monotonic() + 40.0
        while len(ends.arrivals) < 50 and time.monotonic() < deadline:
            time.sleep(0.1)
        if len(ends.arrivals) < 50:
            raise RuntimeError(f"no actuator frames reached the board within 40 s; logs in {graph.logs}")
        time.sleep(1.0)
        t_from = time.time()
        time.sleep(seconds)
        t_to = time.time()
    finally:
        for p in procs:
            p.stop()
        graph.stop()
        ends.stop()
    cmd_map, states = read_bag(out / "bag")
    if not cmd_map:
        raise RuntimeError(f"the bag in {out / 'bag'} has no {N.ACTUATORS}; see {graph.logs}")
    ends.arrivals = [a for a in ends.arrivals if a[0] <= t_to]
    ends.sent = [s for s in ends.sent if s[0] <= t_to]
    res = analyse(ends, cmd_map, states, control_rate_hz, t_from)
    res.update(control_rate_hz=control_rate_hz, mocap_rate_hz=mocap_rate_hz,
               variant="composed" if composed else "processes")
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measurement time per case")
    ap.add_argument("--json", help="write all results here")
    ap.add_argument("--no-composed", action="store_true", help="skip the one-process variant")
    ap.add_argument("--out", default=str(ROOT / "output" / "bench_pipeline"))
    ap.add_argument("--cases", nargs="+", default=["200x120", "200x240", "500x120", "500x240"],
                    help="CONTROL_HZxMOCAP_HZ pairs")
    ap.add_argument("--only-composed", action="store_true", help="skip the separate processes")
    opts = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # normal scheduling for everything, this process (Motive and the board) included
    cases = [tuple(float(v) for v in c.split("x")) for c in opts.cases]
    variants = ([] if opts.only_composed else [False]) + ([] if opts.no_composed else [True])
    results = []
    load0 = os.getloadavg()[0]
    for composed in variants:
        for ctl, moc in cases:
            name = f"{'composed' if composed else 'processes'}-{int(ctl)}hz-mocap{int(moc)}"
            try:
                r = run_case(Path(opts.out) / name, ctl, moc, opts.seconds, composed)
            except RuntimeError as exc:
                print(f"{name}: FAILED: {exc}")
                continue
            results.append(r)
            L, G = r["latency_ms"], r["gap_ms"]
            print(f"{name:32s} latency p50 {L['p50']:.2f} p99 {L['p99']:.2f} max {L['max']:.2f} ms "
                  f"(n {L['n']}) | gap p50 {G['p50']:.2f} p99 {G['p99']:.2f} max {G['max']:.2f} ms "
                  f"(period {r['period_ms']:.1f}) | ingest p50 {r['ingest_ms']['p50']:.2f} "
                  f"ctl+alloc p50 {r['control_alloc_ms']['p50']:.2f} "
                  f"bridge p50 {r['bridge_udp_ms']['p50']:.2f} ms", flush=True)
    load1 = os.getloadavg()[0]
    print(f"machine load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores")
    if opts.json:
        Path(opts.json).write_text(json.dumps(results, indent=2))
    rows = []
    for r in results:
        L, G = r["latency_ms"], r["gap_ms"]
        ok_l = L["p99"] <= 2.0
        ok_g = G["p99"] <= r["period_ms"] + 0.5
        rows.append([r["variant"], f"{int(r['control_rate_hz'])} / {int(r['mocap_rate_hz'])}",
                     f"{L['p50']:.2f} / {L['p99']:.2f} / {L['max']:.2f}",
                     f"{G['p50']:.2f} / {G['p99']:.2f} / {G['max']:.2f} (period {r['period_ms']:.1f})",
                     f"{r['ingest_ms']['p50']:.2f} / {r['control_alloc_ms']['p50']:.2f} / "
                     f"{r['bridge_udp_ms']['p50']:.2f}",
                     ("PASS" if ok_l else "FAIL") + " / " + ("PASS" if ok_g else "FAIL")])
    print(json.dumps({"bench": "pipeline", "header": [
        "variant", "control / mocap Hz", "latency p50 / p99 / max (ms)",
        "actuator frame gap p50 / p99 / max (ms)", "hops p50: ingest / ctl+alloc / bridge (ms)",
        "goal latency p99 <= 2 ms / gap p99 <= period + 0.5 ms"],
                      "rows": rows, "load": [load0, load1]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
