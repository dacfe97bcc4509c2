"""bag_play: replay a rosbag2 MCAP bag with its original timing (``ros2 bag play``).

Usage::

    bag_play BAG [-r RATE] [-l] [--start-offset S] [--topics T ...] [--remap FROM:=TO ...]
             [--clock [HZ]] [-p] [-d DELAY_S] [--qos-profile-overrides-path FILE]
             [--ros-args ...]

``BAG`` is a bag directory (metadata.yaml + .mcap files, splits played in order) or a bare
``.mcap`` file. Each topic is published with the serialized bytes as recorded, under the QoS its
publishers offered when it was recorded (rosbag2's rule: if all recorded offers agree on the
compatibility policies use them with a default history, else the default profile), unless a QoS
override file says otherwise. Message times are replayed relative to the first played message,
divided by ``--rate``. ``--clock`` publishes ``/clock`` (rosgraph_msgs/Clock) with the bag time
at the given rate (40 Hz if no value), so nodes started with ``use_sim_time:=true`` run on the
bag's time. Services (std_srvs/Trigger) ``bag_play/pause``, ``bag_play/resume`` and
``bag_play/toggle_paused`` control playback; ``-p`` starts paused. Without ``--loop`` the
process exits when the bag has been played and every reliable subscriber has acknowledged.
"""
from __future__ import annotations

import argparse
import queue
import sys
import threading
import time
from typing import Any, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile

from ductopus_ros import names
from ductopus_ros.core.recording.metadata import BagError
from ductopus_ros.core.recording.qos import QosProfile
from ductopus_ros.core.recording.reader import BagReader
from ductopus_ros.nodes.bag_record import load_qos_overrides, message_class, profile_of


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bag_play", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="playback rate factor (> 0)")
    p.add_argument("-l", "--loop", action="store_true", help="play again from the start at the end")
    p.add_argument("--start-offset", type=float, default=0.0, help="s into the bag to start at")
    p.add_argument("--topics", nargs="+", default=[], help="play only these topics")
    p.add_argument("-m", "--remap", nargs="+", default=[], metavar="FROM:=TO",
                   help="rename topics on replay")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=0.0, metavar="HZ",
                   help="publish /clock at HZ (default 40 when given without a value)")
    p.add_argument("-p", "--start-paused", action="store_true")
    p.add_argument("-d", "--delay", type=float, default=0.0, help="s to wait before playing")
    p.add_argument("--qos-profile-overrides-path", default="")
    p.add_argument("-s", "--storage", default="mcap")
    p.add_argument("--read-ahead-queue-size", type=int, default=1000,
                   help="messages read ahead of playback")
    a = p.parse_args(list(argv))
    if not a.rate > 0:
        p.error(f"--rate {a.rate} must be > 0")
    if a.read_ahead_queue_size < 1:
        p.error("--read-ahead-queue-size must be >= 1")
    if a.start_offset < 0 or a.delay < 0 or a.clock < 0:
        p.error("--start-offset, --delay and --clock must not be negative")
    if a.storage != "mcap":
        p.error(f"storage {a.storage!r} is not available: this player reads MCAP")
    for r in a.remap:
        if ":=" not in r:
            p.error(f"--remap {r!r}: expected FROM:=TO")
    return a


def offer_for_replay(offers: Sequence[QosProfile]) -> QoSProfile:
    """rosbag2's adapt_offer_to_recorded_offers: one agreed offer, or the default profile."""
    if not offers:
        return QoSProfile(depth=10)
    first = offers[0]

    def compat(q: QosProfile) -> tuple:
        return (q.reliability, q.durability, q.deadline, q.liveliness, q.liveliness_lease_duration)

    if all(compat(q) == compat(first) for q in offers):
        return profile_of(first)
    return QoSProfile(depth=10)


class BagPlayer(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("rosbag2_player")
        from std_srvs.srv import Trigger

        self.args = args
        self.reader = BagReader(args.bag)
        remap = {}
        for r in args.remap:
            src, dst = r.split(":=", 1)
            remap[self.resolve_topic_name(src)] = self.resolve_topic_name(dst)
        wanted = {self.resolve_topic_name(t) for t in args.topics}
        overrides = load_qos_overrides(args.qos_profile_overrides_path)
        self.publishers_by_topic: dict[str, Any] = {}
        for topic, info in sorted(self.reader.topics.items()):
            if wanted and topic not in wanted:
                continue
            try:
                cls = message_class(info.type)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f"not playing {topic}: type {info.type} is not installed "
                                        f"({exc})")
                continue
            qos = profile_of(overrides[topic]) if topic in overrides else \
                offer_for_replay(info.offered_qos_profiles)
            out = remap.get(topic, topic)
            self.publishers_by_topic[topic] = self.create_publisher(cls, out, qos)
            self.get_logger().info(f"Publishing {topic}" + (f" as {out}" if out != topic else "")
                                   + f" ({info.type})")
        if wanted - set(self.publishers_by_topic):
            self.get_logger().warning(
                f"topics not in the bag: {sorted(wanted - set(self.publishers_by_topic))}")
        self.bag_start_ns, self.bag_end_ns = self.reader.time_range_ns()
        self.play_from_ns = self.bag_start_ns + int(args.start_offset * 1e9)
        self._cv = threading.Condition()
        self._paused = bool(args.start_paused)
        self._anchor_wall = 0.0          # monotonic time at which bag time _anchor_bag plays
        self._anchor_bag = self.play_from_ns
        self._stop = False
        self.published = 0
        for name, fn in ((names.BAG_PAUSE, self._srv_pause), (names.BAG_RESUME, self._srv_resume),
                         (names.BAG_TOGGLE_PAUSED, self._srv_toggle)):
            self.create_service(Trigger, name, fn)
        self.clock_pub = None
        if args.clock > 0:
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self.clock_pub = self.create_publisher(Clock, names.CLOCK, 10)
            self.create_timer(1.0 / args.clock, self._publish_clock)
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()

    # -- time mapping (under the condition's lock)
    def _bag_now_ns(self) -> int:
        if self._paused or self._anchor_wall == 0.0:
            return self._anchor_bag
        return self._anchor_bag + int((time.monotonic() - self._anchor_wall) * 1e9 * self.args.rate)

    def _publish_clock(self) -> None:
        with self._cv:
            t = self._bag_now_ns()
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(t, 1_000_000_000)
        self.clock_pub.publish(msg)

    def _set_paused(self, paused: bool) -> str:
        with self._cv:
            if paused == self._paused:
                return "already paused" if paused else "already playing"
            self._anchor_bag = self._bag_now_ns()
            self._paused = paused
            self._anchor_wall = time.monotonic()
            self._cv.notify_all()
        self.get_logger().info("paused" if paused else "resumed")
        return "paused" if paused else "resumed"

    def _srv_pause(self, req: Any, res: Any) -> Any:
        res.message, res.success = self._set_paused(True), True
        return res

    def _srv_resume(self, req: Any, res: Any) -> Any:
        res.message, res.success = self._set_paused(False), True
        return res

    def _srv_toggle(self, req: Any, res: Any) -> Any:
        with self._cv:
            target = not self._paused
        res.message, res.success = self._set_paused(target), True
        return res

    # -- playback thread
    def _play(self) -> None:
        try:
            if self.args.delay:
                time.sleep(self.args.delay)
            with self._cv:
                self._anchor_wall = time.monotonic()
                self._anchor_bag = self.play_from_ns
            while not self._stop:
                self._play_once()
                if not self.args.loop or self._stop:
                    break
                with self._cv:
                    self._anchor_wall = time.monotonic()
                    self._anchor_bag = self.play_from_ns
            unacked = [t for t, pub in self.publishers_by_topic.items()
                       if not pub.wait_for_all_acked(Duration(seconds=5.0))]
            if unacked:
                self.get_logger().warning(f"not acknowledged by every subscriber: {unacked}")
            self.get_logger().info(f"played {self.published} messages")
        except Exception as exc:  # a broken bag ends playback with a message, not a traceback
            self.get_logger().error(f"playback stopped: {exc}")
        finally:
            if not self._stop:
                rclpy.try_shutdown(context=self.context)

    def _read_ahead(self, out: "queue.Queue[Any]", topics: list[str]) -> None:
        """Reader thread: decode-free MCAP iteration into a bounded queue (``--read-ahead-queue-size``)
        so that reading and decompressing never delay a publish."""
        try:
            for m in self.reader.messages(topics=topics, start_ns=self.play_from_ns):
                while not self._stop:
                    try:
                        out.put(m, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop:
                    return
            end: Any = None
        except Exception as exc:  # surfaces in the playback thread
            end = exc
        while not self._stop:
            try:
                out.put(end, timeout=0.1)
                return
            except queue.Full:
                continue

    def _play_once(self) -> None:
        topics = list(self.publishers_by_topic)
        if not topics:
            return
        pending: queue.Queue[Any] = queue.Queue(maxsize=self.args.read_ahead_queue_size)
        reader = threading.Thread(target=self._read_ahead, args=(pending, topics), daemon=True)
        reader.start()
        while True:
            try:
                m = pending.get(timeout=0.1)
            except queue.Empty:
                if self._stop:
                    return
                continue
            if m is None:
                break
            if isinstance(m, Exception):
                raise m
            with self._cv:
                while True:
                    if self._stop:
                        return
                    if self._paused:
                        self._cv.wait(0.1)
                        continue
                    wait_s = (m.log_time_ns - self._bag_now_ns()) / 1e9 / self.args.rate
                    if wait_s <= 0:
                        break
                    self._cv.wait(min(wait_s, 0.1))
            self.publishers_by_topic[m.topic].publish(m.data)
            self.published += 1
        reader.join(timeout=1.0)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=2.0)


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(this program's arguments, argv for rclpy.init).

    ``rclpy.utilities.remove_ros_args`` would also drop ``FROM:=TO`` tokens (rcl's deprecated
    remap syntax), which are ``--remap`` values here as in ``ros2 bag play``; so only the
    ``--ros-args ... [--]`` sections go to rclpy and everything else to argparse.
    """
    user: list[str] = []
    ros: list[str] = [argv[0]] if argv else []
    inside = False
    for tok in argv[1:]:
        if tok == "--ros-args":
            inside = True
            ros.append(tok)
        elif inside and tok == "--":
            inside = False
            ros.append(tok)
        elif inside:
            ros.append(tok)
        else:
            user.append(tok)
    return user, ros


def main(argv: Sequence[str] | None = None) -> int:
    user, ros = split_ros_args(list(sys.argv if argv is None else argv))
    args = parse_args(user)
    argv = ros
    from ductopus_ros import node_util

    return node_util.run(lambda: BagPlayer(args), args=argv, startup_errors=(BagError,))


if __name__ == "__main__":
    sys.exit(main())
