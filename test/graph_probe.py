"""A command-driven ROS client process for tests that cannot host the peer themselves.

Multi-host tests run nodes inside network namespaces; the test process (in the root namespace)
cannot join their DDS graph, so it starts this probe inside a namespace and drives it line by line
over stdin/stdout. Each command prints one JSON line:

  wait_state TIMEOUT            -> {"ok": true, "t": s}  a fresh (not stale, valid) state arrived
  arm TIMEOUT                   -> {"ok": bool, "message": str}  control/arm (SetBool true)
  wait_mode MODE TIMEOUT        -> {"ok": bool, "t": s, "mode": m}  control/eso reports MODE
  count TOPIC_KIND              -> {"ok": true, "count": n}  messages seen so far (state | eso)
  watch SECONDS                 -> {"ok": true, "state_hz": f, "eso_hz": f}  rates over a window
  quit

Run as ``python graph_probe.py [namespace]``; DDS settings come from the environment.
"""
from __future__ import annotations

import json
import sys
import threading
import time

import rclpy
from ductopus_interfaces.msg import AttitudeState, EsoState
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import SetBool

from ductopus_ros import names


def main() -> int:
    ns = sys.argv[1] if len(sys.argv) > 1 else ""
    rclpy.init()
    node = rclpy.create_node("graph_probe", namespace=ns)
    lock = threading.Lock()
    seen = {"state": 0, "eso": 0, "fresh_state_t": 0.0, "mode": -1, "mode_t": 0.0}

    def on_state(msg: AttitudeState) -> None:
        with lock:
            seen["state"] += 1
            if msg.tracking_valid and not msg.stale:
                seen["fresh_state_t"] = time.monotonic()

    def on_eso(msg: EsoState) -> None:
        with lock:
            seen["eso"] += 1
            seen["mode"] = msg.mode
            seen["mode_t"] = time.monotonic()

    node.create_subscription(AttitudeState, names.STATE, on_state, names.QOS_STREAM)
    node.create_subscription(EsoState, names.ESO, on_eso, names.QOS_STREAM)
    arm = node.create_client(SetBool, names.ARM)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()

    def reply(**kw) -> None:
        print(json.dumps(kw), flush=True)

    for line in sys.stdin:
        parts = line.split()
        if not parts:
            continue
        cmd, args = parts[0], parts[1:]
        t0 = time.monotonic()
        if cmd == "quit":
            break
        if cmd == "wait_state":
            deadline = t0 + float(args[0])
            while time.monotonic() < deadline:
                with lock:
                    if seen["fresh_state_t"] > t0:
                        break
                time.sleep(0.005)
            with lock:
                ok = seen["fresh_state_t"] > t0
            reply(ok=ok, t=time.monotonic() - t0)
        elif cmd == "arm":
            timeout = float(args[0])
            if not arm.wait_for_service(timeout_sec=timeout):
                reply(ok=False, message="control/arm not available")
                continue
            fut = arm.call_async(SetBool.Request(data=True))
            while not fut.done() and time.monotonic() < t0 + timeout:
                time.sleep(0.005)
            res = fut.result() if fut.done() else None
            reply(ok=bool(res and res.success), message=res.message if res else "no reply")
        elif cmd == "wait_mode":
            mode, deadline = int(args[0]), t0 + float(args[1])
            while time.monotonic() < deadline:
                with lock:
                    if seen["mode"] == mode and seen["mode_t"] > t0:
                        break
                time.sleep(0.002)
            with lock:
                reply(ok=seen["mode"] == mode, t=time.monotonic() - t0, mode=seen["mode"])
        elif cmd == "watch":
            with lock:
                n0 = (seen["state"], seen["eso"])
            time.sleep(float(args[0]))
            with lock:
                dt = time.monotonic() - t0
                reply(ok=True, state_hz=(seen["state"] - n0[0]) / dt, eso_hz=(seen["eso"] - n0[1]) / dt)
        elif cmd == "count":
            with lock:
                reply(ok=True, count=seen[args[0]])
        else:
            reply(ok=False, message=f"unknown command {cmd}")
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
