"""Benchmark the MAVLink bridge: command latency and sustained frame rate.

Runs the installed ``mavlink_bridge`` as its own process against the board stand-in in this
process over UDP loopback, publishes ``actuators/command`` (ActuatorCommand, stamped with the
wall clock at publish) and measures, in the stand-in, the time from that stamp to the moment the
SET_ACTUATOR_CONTROL_TARGET frame is applied (``time_usec`` carries the stamp).

Prints p50/p99/max latency at 200 Hz and 500 Hz, frames lost, and the highest frame rate the
bridge sustains when published to as fast as this process can (published vs applied per second).

    source env.sh
    ROS_DOMAIN_ID=35 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        python -m ductopus_ros.bench.mavlink [--seconds 5] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import select
import time
from pathlib import Path

import numpy as np

from ductopus_ros.bench import node_harness

# before anything imports rclpy or pymavlink (the board stand-in's process imports it)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("MAVLINK20", "1")
_h = node_harness()
CONFIG, NodeProcess, RosPeer, wait_until = _h.CONFIG, _h.NodeProcess, _h.RosPeer, _h.wait_until


def board_process(pipe) -> None:
    """The stand-in in its own process (own GIL), polled as soon as its socket is readable.

    Keeps (stamp, latency) of every applied actuator frame; answers ("window", t0, t1) on the pipe
    with the latencies of frames stamped in [t0, t1], and "armed" with the armed flag."""
    from ductopus_ros.core.sim.board_standin import BoardStandin

    samples: list[tuple[float, float]] = []

    def on_actuator(time_usec: int, rotor, vane) -> None:
        if time_usec > 0:
            stamp = time_usec * 1e-6
            samples.append((stamp, time.time() - stamp))

    board = BoardStandin("udpin:127.0.0.1:0", watchdog_timeout_s=1.0, on_actuator=on_actuator)
    pipe.send(board.local_port)
    sock = board.conn.port
    next_tm = 0.0
    while True:
        select.select([sock, pipe], [], [], 0.005)
        now = time.monotonic()
        inp = board.poll(now)
        if now >= next_tm:
            next_tm = now + 0.01
            board.send_telemetry(now, roll=0, pitch=0, yaw=0, rates_frd=(0, 0, 0),
                                 battery_voltage=15.0, battery_current=5.0,
                                 magnet_duty=inp.magnet_duty, armed=inp.armed)
        while pipe.poll():
            req = pipe.recv()
            if req == "stop":
                board.close()
                return
            if req == "armed":
                pipe.send(inp.armed)
            elif req[0] == "window":
                _, t0, t1 = req
                pipe.send([lat for st, lat in samples if t0 <= st <= t1])
                samples.clear()


class BoardClient:
    def __init__(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.pipe, child = ctx.Pipe()
        self.proc = ctx.Process(target=board_process, args=(child,), daemon=True)
        self.proc.start()
        self.port = self.pipe.recv()

    def armed(self) -> bool:
        self.pipe.send("armed")
        return self.pipe.recv()

    def window(self, t0: float, t1: float) -> list[float]:
        self.pipe.send(("window", t0, t1))
        return self.pipe.recv()

    def close(self) -> None:
        try:
            self.pipe.send("stop")
        except OSError:
            pass
        self.proc.join(3.0)
        if self.proc.is_alive():
            self.proc.kill()


def publish_at(peer, pub, rate_hz: float, seconds: float) -> int:
    from ductopus_interfaces.msg import ActuatorCommand

    msg = ActuatorCommand()
    msg.armed = True
    msg.rotor_speed = [900.0, 880.0]
    msg.vane_angle = [1.0, -1.0, 2.0, -2.0]
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    t_end = time.monotonic() + seconds
    next_t = time.monotonic()
    n = 0
    while time.monotonic() < t_end:
        t = time.time()
        msg.header.stamp.sec = int(t)
        msg.header.stamp.nanosec = int((t - int(t)) * 1e9)
        n += 1
        msg.sequence = n
        pub.publish(msg)
        if period:
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="duration of each rate [s]")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args()

    from ductopus_interfaces.msg import ActuatorCommand, EsoState

    from ductopus_ros import names

    board = BoardClient()  # before rclpy starts in this process
    peer = RosPeer("bench_mavlink")
    bridge = NodeProcess("mavlink_bridge", params={
        "link.connection": f"udpout:127.0.0.1:{board.port}"},
        params_files=[CONFIG / "mavlink_bridge.yaml"])
    results: dict = {}
    try:
        bridge.start()
        bridge.wait_discoverable(peer, 30.0)
        pub = peer.publisher(ActuatorCommand, names.ACTUATORS, names.TOPIC_QOS[names.ACTUATORS])
        eso_pub = peer.publisher(EsoState, names.ESO, names.TOPIC_QOS[names.ESO])
        # the bridge arms the board on a DISARMED -> ARMED transition (never on its first sample)
        wait_until(lambda: eso_pub.get_subscription_count() > 0, 10.0, what="bridge ESO subscription")
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            eso_pub.publish(EsoState(mode=EsoState.MODE_DISARMED))
            time.sleep(0.02)
        eso = EsoState(mode=EsoState.MODE_ARMED)
        try:
            wait_until(lambda: (eso_pub.publish(eso), board.armed())[1], 20.0, 0.05,
                       "board armed through the bridge")
        except TimeoutError:
            print(bridge.log()[-3000:])
            raise
        wait_until(lambda: pub.get_subscription_count() > 0, 10.0, what="bridge subscribed")
        publish_at(peer, pub, 200.0, 1.0)  # warm-up
        board.window(0.0, time.time())
        load = os.getloadavg()
        results["loadavg"] = load
        print(f"mavlink_bridge latency: actuators/command publish -> frame applied in the board "
              f"stand-in (UDP loopback, {args.seconds:g} s per rate; load average "
              f"{load[0]:.1f} on {os.cpu_count()} cores)")
        for rate in (200.0, 500.0):
            t0 = time.time()
            n = publish_at(peer, pub, rate, args.seconds)
            t1 = time.time()
            time.sleep(0.2)  # let the last frames land
            lat = np.array(board.window(t0, t1)) * 1e3
            got = len(lat)
            p50, p99, pmax = (np.percentile(lat, 50), np.percentile(lat, 99), lat.max()) if got else (
                float("nan"),) * 3
            results[f"{int(rate)}Hz"] = dict(published=n, applied=got, p50_ms=p50, p99_ms=p99,
                                             max_ms=pmax, loss=1 - got / n)
            print(f"  {rate:5.0f} Hz: published {n:6d} applied {got:6d} ({got / n:6.1%})  "
                  f"p50 {p50:6.3f} ms  p99 {p99:6.3f} ms  max {pmax:6.3f} ms")
        # sustained rate: offered 1000 / 2000 / 4000 Hz, what reaches the board per second
        best = 0.0
        for rate in (1000.0, 2000.0, 4000.0):
            t0 = time.time()
            n = publish_at(peer, pub, rate, args.seconds)
            t1 = time.time()
            dt = t1 - t0
            time.sleep(0.2)
            lat = np.array(board.window(t0, t1)) * 1e3
            got = len(lat)
            p50 = float(np.percentile(lat, 50)) if got else float("nan")
            results[f"offered_{int(rate)}Hz"] = dict(published_per_s=n / dt, applied_per_s=got / dt,
                                                     ratio=got / max(n, 1), p50_ms=p50)
            best = max(best, got / dt)
            print(f"  offered {rate:5.0f} Hz: published {n / dt:6.0f}/s, applied {got / dt:6.0f} "
                  f"frames/s ({got / max(n, 1):6.1%}; latest wins drops the rest), p50 {p50:.3f} ms")
        results["sustained_frames_per_s"] = best
        print(f"  sustained: {best:.0f} actuator frames/s reach the board")
        ok = results["200Hz"]["p99_ms"] <= 2.0 and results["500Hz"]["p99_ms"] <= 2.0
        print(f"  budget p99 <= 2 ms for the bridge hop: {'met' if ok else 'NOT met'} "
              f"(200 Hz {results['200Hz']['p99_ms']:.3f} ms, 500 Hz {results['500Hz']['p99_ms']:.3f} ms)")
        if args.json:
            args.json.write_text(json.dumps(results, indent=2))
        bridge.stop_clean()
    finally:
        if bridge.running():
            bridge.stop()
        board.close()
        peer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
