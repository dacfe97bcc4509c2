"""Recorder benchmark: bag_record under N topics x R Hz for T s, zero loss checked by sequence.

    source env.sh; ROS_DOMAIN_ID=36 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        python -m ductopus_ros.bench.record [--topics 10 --rate 500 --duration 10 --compression none]

Starts the installed ``bag_record`` executable and a publisher process (this module with
``--publisher``) that sends std_msgs/UInt64 sequence numbers 0, 1, 2, ... on each topic (reliable,
history as deep as the run) at fixed absolute times and waits until the recorder acknowledged
all; stops the recorder with SIGINT; reads the bag back with rosbags; prints throughput, lost /
duplicated / reordered messages per topic and the recorder's CPU share (user + system time from
/proc while publishing, and its total CPU from then to its exit — backlog and file close included
— over the publishing time; 100 % = one core).
Exit status 1 if any message was lost.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from itertools import pairwise
from pathlib import Path

from ductopus_ros.bench import ROOT

LIB = ROOT / "install" / "ductopus_ros" / "lib" / "ductopus_ros"
TOPIC_FMT = "bench/seq_{:02d}"


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (and its waited-for children) in seconds, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12]) + int(fields[13]) + int(fields[14])) / ticks


def run_publisher(n_topics: int, rate_hz: float, duration_s: float, wait_s: float) -> int:
    """Publish UInt64 0..K-1 on each topic at rate_hz; print a JSON line with the counts sent."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt64

    rclpy.init()
    node = rclpy.create_node("bench_record_publisher")
    total = int(round(duration_s * rate_hz))
    # history as deep as the run: a sample the recorder has not acknowledged yet is never
    # overwritten by the publisher, so every loss counted below is the recorder's
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=total + 10,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(UInt64, TOPIC_FMT.format(i), qos) for i in range(n_topics)]
    deadline = time.monotonic() + wait_s
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "recorder did not subscribe in time"}), flush=True)
            return 2
        time.sleep(0.02)
    # CDR little-endian encapsulation header + uint64: publish pre-serialized bytes (cheap)
    header = b"\x00\x01\x00\x00"
    pack = struct.Struct("<Q").pack
    period = 1.0 / rate_hz
    t0 = time.monotonic() + 0.05
    print("START", flush=True)
    for k in range(total):
        target = t0 + k * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        data = header + pack(k)
        for p in pubs:
            p.publish(data)
    wall = time.monotonic() - t0
    print("DONE", flush=True)
    # reliable delivery: every message acknowledged by the recorder before the publishers go
    from rclpy.duration import Duration
    acked = all(p.wait_for_all_acked(Duration(seconds=30.0)) for p in pubs)
    print(json.dumps({"sent_per_topic": total, "topics": n_topics, "publish_wall_s": wall,
                      "acked": acked}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def check_bag(bag: Path, n_topics: int, sent: int) -> dict:
    """Per topic: received, lost, duplicates, out-of-order, from the UInt64 values in the bag."""
    from rosbags.highlevel import AnyReader

    seen: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            seen.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype).data)
    out = {}
    for i in range(n_topics):
        topic = "/" + TOPIC_FMT.format(i)
        vals = seen.get(topic, [])
        out[topic] = {"received": len(vals), "lost": len(set(range(sent)) - set(vals)),
                      "duplicates": len(vals) - len(set(vals)),
                      "out_of_order": sum(1 for a, b in pairwise(vals) if b < a)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--topics", type=int, default=10)
    ap.add_argument("--rate", type=float, default=500.0, help="Hz per topic")
    ap.add_argument("--duration", type=float, default=10.0, help="s of publishing")
    ap.add_argument("--compression", default="none", choices=("none", "zstd_fast"))
    ap.add_argument("--out", default="", help="bag directory (default: a temporary one)")
    ap.add_argument("--publisher", action="store_true", help="(internal) run the publisher")
    ap.add_argument("--wait", type=float, default=20.0)
    a = ap.parse_args()
    if a.publisher:
        return run_publisher(a.topics, a.rate, a.duration, a.wait)

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    bag = Path(a.out or tempfile.mkdtemp(prefix="bench-record-")) / "bench"
    bag.parent.mkdir(parents=True, exist_ok=True)
    topics = ["/" + TOPIC_FMT.format(i) for i in range(a.topics)]
    rec_cmd = [str(LIB / "bag_record"), "-o", str(bag), *topics,
               "--storage-preset-profile", a.compression]
    log = open(bag.parent / "bag_record.log", "wb")
    rec = subprocess.Popen(rec_cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    pub = subprocess.Popen([sys.executable, "-m", "ductopus_ros.bench.record", "--publisher",
                            "--topics", str(a.topics), "--rate", str(a.rate),
                            "--duration", str(a.duration)],
                           stdout=subprocess.PIPE, text=True)
    # CPU share of the recorder while the publisher sends (START .. DONE)
    assert pub.stdout is not None
    t_start = t_end = time.monotonic()
    cpu_start = cpu_end = cpu_seconds(rec.pid)
    out = ""
    for line in pub.stdout:
        if line.strip() == "START":
            t_start, cpu_start = time.monotonic(), cpu_seconds(rec.pid)
        elif line.strip() == "DONE":
            t_end, cpu_end = time.monotonic(), cpu_seconds(rec.pid)
        else:
            out += line
    pub.wait(30)
    rec.send_signal(signal.SIGINT)
    # reap it ourselves for its total CPU time: a loaded recorder may still be writing after
    # the publisher's DONE, and that work belongs to the recording too
    _pid, _status, usage = os.wait4(rec.pid, 0)
    rec.returncode = os.waitstatus_to_exitcode(_status)
    cpu_total = usage.ru_utime + usage.ru_stime - cpu_start
    log.close()
    result = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"error": "no output"}
    if "error" in result or not result.get("acked"):
        print(f"publisher failed: {result.get('error', 'not all messages acknowledged')}; "
              f"recorder log:\n"
              f"{(bag.parent / 'bag_record.log').read_text()[-3000:]}")
        return 1
    sent = result["sent_per_topic"]
    per = check_bag(bag, a.topics, sent)
    received = sum(v["received"] for v in per.values())
    lost = sum(v["lost"] for v in per.values())
    wall = result["publish_wall_s"]
    cpu_share = (cpu_end - cpu_start) / (t_end - t_start)
    cpu_share_total = cpu_total / wall
    print(f"topics {a.topics} x {a.rate:.0f} Hz for {a.duration:.1f} s "
          f"(compression {a.compression})")
    print(f"sent     {sent * a.topics} messages, {sent * a.topics / wall:.0f} msg/s aggregate")
    print(f"recorded {received} messages; lost {lost} "
          f"({100.0 * lost / max(1, sent * a.topics):.3f} %), duplicates "
          f"{sum(v['duplicates'] for v in per.values())}, out of order "
          f"{sum(v['out_of_order'] for v in per.values())}")
    print(f"recorder CPU share {100 * cpu_share:.0f} % of one core while publishing "
          f"({t_end - t_start:.1f} s); all recording work incl. backlog and close: "
          f"{cpu_total:.2f} s CPU = {100 * cpu_share_total:.0f} % of the publishing time, "
          f"{1e6 * cpu_total / max(1, received):.0f} us per message")
    print(f"recorder exit status {rec.returncode}")
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    print(f"bag {bag} {size / 1e6:.1f} MB")
    return 0 if lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
