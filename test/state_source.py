"""A mocap stand-in for the process tests, in a process of its own.

    python test/state_source.py [--rate 120] [--stamp-age S] [--msg-age S] [--yaw RAD]
                                [--setpoint-thrust N]

Once ``--min-subscribers`` subscriptions of ``state`` are matched, publishes a level, valid
AttitudeState on it at ``--rate`` Hz to absolute deadlines (and,
with ``--setpoint-thrust``, a THRUST_DIRECT hover setpoint every 10th state), and prints one line
per state, ``<stamp sec> <stamp nanosec> <CLOCK_MONOTONIC s>``, flushed, so the test knows what
was sent and when. Stops on SIGINT / SIGTERM.

Why a process: a stream published from the test process itself competes for that process's
interpreter with the test's own subscriptions (the controller's 240 Hz streams, diagnostics) and
was now and then held up for more than the controller's 3-frame (25 ms) stale limit - a FAILSAFE
caused by the test, not by the node under test.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

import rclpy
from ductopus_interfaces.msg import AttitudeSetpoint, AttitudeState

from ductopus_ros import names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=120.0)
    ap.add_argument("--stamp-age", type=float, default=0.0,
                    help="header stamps this far in the past (negative: ahead; another clock)")
    ap.add_argument("--msg-age", type=float, default=0.0, help="the message's own age field")
    ap.add_argument("--setpoint-thrust", type=float, default=None)
    ap.add_argument("--yaw", type=float, default=0.0, help="heading (rad), level attitude")
    ap.add_argument("--min-subscribers", type=int, default=1,
                    help="stream only once this many subscriptions of `state` are matched (the "
                         "node under test), waiting up to 30 s; 0: at once")
    opts = ap.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rclpy.init()
    node = rclpy.create_node("state_source")
    pub = node.create_publisher(AttitudeState, names.STATE, names.QOS_STREAM)
    sp_pub = None
    if opts.setpoint_thrust is not None:
        sp_pub = node.create_publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
        sp = AttitudeSetpoint(thrust=opts.setpoint_thrust,
                              thrust_mode=AttitudeSetpoint.THRUST_DIRECT)
    m = AttitudeState()
    m.header.frame_id = "ned"
    m.orientation.w = math.cos(opts.yaw / 2)
    m.orientation.z = math.sin(opts.yaw / 2)
    m.yaw = opts.yaw
    m.position.z = -1.0
    m.tracking_valid = True
    m.age = opts.msg_age
    # A new participant is discovered within 0.2-3 s here; states sent before the node under test
    # has matched this publisher are lost, and a test arming on the first ones it gets would see a
    # stream that starts in bursts. Wait for the match, and a moment for the other side.
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < opts.min_subscribers and time.monotonic() < deadline \
            and not stop.is_set():
        stop.wait(0.02)
    stop.wait(0.3)
    period = 1.0 / opts.rate
    offset_ns = int(opts.stamp_age * 1e9)
    deadline = time.monotonic()
    count = 0
    out = sys.stdout
    while not stop.is_set():
        sec, nsec = divmod(time.time_ns() - offset_ns, 1_000_000_000)
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.frame_number = count
        # printed before it is sent: the node under test can answer it before this line is read
        out.write(f"{sec} {nsec} {time.monotonic():.6f}\n")
        out.flush()
        pub.publish(m)
        if sp_pub is not None and count % 10 == 0:
            sp_pub.publish(sp)
        count += 1
        deadline += period
        stop.wait(max(deadline - time.monotonic(), 0.0))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
