"""Benchmark mocap_ingest: ingest latency and CPU share at high mocap rates.

For each rate (default 240 and 360 Hz) an emulated Motive (core/natnet_server.MotiveServer, in
its own process for a steady frame clock) streams NatNet 4.1 by unicast to the installed
``mocap_ingest`` node; a DDS subscriber in this process receives ``state``. Printed per rate:

* ingest latency measured inside the node, datagram received -> ``state`` published (the
  node's /diagnostics ring buffer: ``latency_p50_ms`` / ``latency_p99_ms`` / max),
* end-to-end latency, server ``sendto`` -> ``state`` received by a subscriber in another process
  (adds the UDP hop, DDS delivery and this process's executor), p50 / p99,
* frames published / sent, and the node's CPU share (utime + stime from /proc over the run,
  in % of one core).

Usage: ``source env.sh; ROS_DOMAIN_ID=33 python -m ductopus_ros.bench.mocap [--seconds 10]
[--rates 240 360] [--json out.json]``. Runs on loopback only; ports are picked free.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def _streamer(conn, rate_hz: float, seconds: float) -> None:
    """Child: serve NatNet and stream ``seconds`` of frames at ``rate_hz`` once a client is in."""
    from ductopus_ros.core.mocap.mocap_ingest import ned_to_motive
    from ductopus_ros.core.sim.motive_server import MotiveServer
    from ductopus_ros.core.util import frames as F

    srv = MotiveServer(natnet_version=(4, 1, 0, 0), frame_rate_hz=rate_hz)
    conn.send(srv.command_port)
    period = 1.0 / rate_hz
    sends: dict[int, float] = {}
    fn = 0
    try:
        deadline = time.monotonic() + 30.0
        while not srv.clients and time.monotonic() < deadline:
            srv.poll(0.01)
        conn.recv()                          # parent: go
        t0 = next_t = time.monotonic()
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now >= next_t:
                fn += 1
                t = fn * period
                q = F.quat_from_euler_zyx(0.2 * math.sin(t), 0.1 * math.cos(t), 0.5 * t % 6.0)
                p, qm = ned_to_motive((math.sin(t), 0.0, -1.0), q, "y_up")
                sends[fn] = time.time()
                srv.send_frame(fn, t, p, qm, True)
                next_t += period
            srv.poll(max(0.0, min(next_t - time.monotonic(), 0.002)))
        conn.send(sends)
    finally:
        srv.close()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: list[float], p: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    k = (len(v) - 1) * p / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


def run_rate(peer, rate_hz: float, seconds: float, rt_priority: int = 0) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from ductopus_interfaces.msg import AttitudeState

    from ductopus_ros import names
    from ductopus_ros.bench import node_harness

    h = node_harness()
    NodeProcess, wait_until = h.NodeProcess, h.wait_until

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_streamer, args=(child, rate_hz, seconds), daemon=True)
    proc.start()
    port = parent.recv()
    received: dict[int, float] = {}

    def on_state(msg) -> None:
        received.setdefault(msg.frame_number, time.time())

    sub = peer.node.create_subscription(AttitudeState, names.STATE, on_state, names.QOS_STREAM)
    diags: list = []
    dsub = peer.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, diags.append, 10)
    node = NodeProcess("mocap_ingest", params={
        "natnet.command_port": port, "health.nominal_rate_hz": float(rate_hz),
        "diagnostics_period_s": 0.5, "latency_window": int(rate_hz * seconds * 1.2),
        "natnet.rt_priority": rt_priority}).start()
    try:
        node.wait_discoverable(peer, 30.0)
        wait_until(lambda: sub.get_publisher_count() > 0, 10.0, what="the state publisher")
        cpu0, wall0 = _cpu_s(node.pid), time.monotonic()
        parent.send("go")
        if not parent.poll(seconds + 30.0):
            raise TimeoutError("the streamer did not finish")
        sends: dict[int, float] = parent.recv()
        cpu1, wall1 = _cpu_s(node.pid), time.monotonic()
        n_diag = len(diags)
        wait_until(lambda: len(diags) > n_diag, 5.0, what="final diagnostics")
        d = {kv.key: kv.value for kv in diags[-1].status[0].values}
    finally:
        node.stop()
        proc.join(5.0)
        peer.node.destroy_subscription(sub)
        peer.node.destroy_subscription(dsub)
    e2e = [(received[k] - t) * 1e3 for k, t in sends.items() if k in received]
    # where the slow ones are: worst e2e latency per second of the run
    per_s: dict[int, float] = {}
    t_first = min(sends.values()) if sends else 0.0
    for k, t in sends.items():
        if k in received:
            b = int(t - t_first)
            per_s[b] = max(per_s.get(b, 0.0), (received[k] - t) * 1e3)
    return {
        "rate_hz": rate_hz, "seconds": seconds, "frames_sent": len(sends),
        "states_received": sum(1 for k in sends if k in received),
        "node_accepted": int(d["accepted"]), "decode_errors": int(d["decode_errors"]),
        "socket_drops": int(d["socket_drops"]),
        "ingest_p50_ms": float(d["latency_p50_ms"]), "ingest_p99_ms": float(d["latency_p99_ms"]),
        "ingest_max_ms": float(d["latency_max_ms"]),
        "e2e_p50_ms": _pct(e2e, 50), "e2e_p99_ms": _pct(e2e, 99),
        "cpu_percent_of_core": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "e2e_max_ms_per_second": [round(per_s[b], 2) for b in sorted(per_s)],
        "node_counters": {k: d[k] for k in (
            "samples", "gaps", "missed_frames", "repeats", "out_of_order", "jumps",
            "implausible_stamps", "stale_events", "age_p50_ms", "age_p99_ms") if k in d},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="stream duration per rate")
    ap.add_argument("--rates", type=float, nargs="+", default=[240.0, 360.0])
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="natnet.rt_priority of the node (SCHED_FIFO receive thread; 0 = off)")
    args = ap.parse_args()
    if "ROS_DOMAIN_ID" not in os.environ:
        print("set ROS_DOMAIN_ID (a domain of your own) first", file=sys.stderr)
        return 2
    from ductopus_ros.bench import node_harness

    peer = node_harness().RosPeer("bench_mocap")
    results = []
    try:
        for rate in args.rates:
            results.append(run_rate(peer, rate, args.seconds, args.rt_priority))
    finally:
        peer.close()
    print(f"\nmocap_ingest benchmark (NatNet 4.1 unicast on loopback, {args.seconds:.0f} s per rate,"
          f" load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, receive thread "
          f"{'SCHED_FIFO ' + str(args.rt_priority) if args.rt_priority else 'normal scheduling'})")
    print(f"{'rate':>6} {'sent':>6} {'pub':>6} {'ingest p50':>10} {'p99':>7} {'max':>7} "
          f"{'e2e p50':>8} {'p99':>7} {'CPU':>6}")
    for r in results:
        print(f"{r['rate_hz']:>4.0f}Hz {r['frames_sent']:>6} {r['node_accepted']:>6} "
              f"{r['ingest_p50_ms']:>8.3f}ms {r['ingest_p99_ms']:>5.3f}ms "
              f"{r['ingest_max_ms']:>5.2f}ms {r['e2e_p50_ms']:>6.3f}ms {r['e2e_p99_ms']:>5.2f}ms "
              f"{r['cpu_percent_of_core']:>5.1f}%")
    print("ingest = datagram received -> state published, inside the node; e2e = Motive sendto ->"
          " state received by a subscriber in another process; CPU in % of one core")
    for r in results:
        print(f"{r['rate_hz']:.0f} Hz node counters: {r['node_counters']}")
        print(f"{r['rate_hz']:.0f} Hz worst e2e per second (ms): {r['e2e_max_ms_per_second']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
