"""bag_record: record topics into a rosbag2 bag directory with MCAP storage (``ros2 bag record``).

Usage (the options of ``ros2 bag record`` that apply to MCAP)::

    bag_record [-o NAME] [-a | TOPIC ... | -e REGEX] [-x REGEX] [--max-bag-size BYTES]
               [--max-bag-duration S] [--storage-preset-profile zstd_fast]
               [--compression-mode file --compression-format zstd] [-s mcap]
               [--qos-profile-overrides-path FILE] [--polling-interval MS] [--use-sim-time]
               [--ros-args ...]

Topics and their types are discovered from the ROS graph; each is subscribed *raw* (the
serialized CDR bytes go to the file untouched) with a QoS adapted to its publishers, as rosbag2
does: reliable only if every publisher is reliable, transient local only if every publisher is.
Log time is the receive time, publish time the DDS source timestamp. Ctrl-C (SIGINT) or SIGTERM
finish the file (summary, indexes) and ``metadata.yaml``; after a ``kill -9``, ``bag_recover``
rebuilds the bag from the chunks already on disk. The core is :mod:`ductopus_ros.core.recording.writer`
(QoS records in ``core.recording.qos``).
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import rclpy
import yaml
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from ductopus_ros.core.recording import msg_definitions as md
from ductopus_ros.core.recording.metadata import BagError, TopicInfo
from ductopus_ros.core.recording.qos import INFINITE_NSEC, INFINITE_SEC, QosProfile, QosTime
from ductopus_ros.core.recording.writer import BagWriter, WriterOptions
from ductopus_ros.lean_executor import mark_polled

PRESETS = {"none": "none", "fastwrite": "none", "zstd_fast": "zstd", "zstd_small": "zstd",
           "zstd": "zstd"}


# ------------------------------------------------------------- QoS <-> rosbag2 records
_HIST = {HistoryPolicy.SYSTEM_DEFAULT: "system_default", HistoryPolicy.KEEP_LAST: "keep_last",
         HistoryPolicy.KEEP_ALL: "keep_all", HistoryPolicy.UNKNOWN: "unknown"}
_REL = {ReliabilityPolicy.SYSTEM_DEFAULT: "system_default", ReliabilityPolicy.RELIABLE: "reliable",
        ReliabilityPolicy.BEST_EFFORT: "best_effort", ReliabilityPolicy.UNKNOWN: "unknown"}
_DUR = {DurabilityPolicy.SYSTEM_DEFAULT: "system_default",
        DurabilityPolicy.TRANSIENT_LOCAL: "transient_local", DurabilityPolicy.VOLATILE: "volatile",
        DurabilityPolicy.UNKNOWN: "unknown"}
_LIV = {LivelinessPolicy.SYSTEM_DEFAULT: "system_default", LivelinessPolicy.AUTOMATIC: "automatic",
        LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic", LivelinessPolicy.UNKNOWN: "unknown"}
for _enum, _table in ((ReliabilityPolicy, _REL), (DurabilityPolicy, _DUR), (LivelinessPolicy, _LIV)):
    if hasattr(_enum, "BEST_AVAILABLE"):
        _table[_enum.BEST_AVAILABLE] = "best_available"


def _ns(d: Any) -> int:
    try:
        return int(d.nanoseconds)
    except AttributeError:
        return 0


def record_of(q: QoSProfile) -> QosProfile:
    """An rclpy QoS profile (e.g. a publisher's, from graph discovery) as rosbag2 stores it."""
    return QosProfile(
        history=_HIST.get(q.history, "unknown"), depth=int(q.depth),
        reliability=_REL.get(q.reliability, "unknown"), durability=_DUR.get(q.durability, "unknown"),
        deadline=QosTime.from_ns(_ns(q.deadline)), lifespan=QosTime.from_ns(_ns(q.lifespan)),
        liveliness=_LIV.get(q.liveliness, "unknown"),
        liveliness_lease_duration=QosTime.from_ns(_ns(q.liveliness_lease_duration)),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def _dur(t: QosTime) -> Duration:
    if (t.sec, t.nsec) == (INFINITE_SEC, INFINITE_NSEC):
        return Duration(nanoseconds=0)  # unspecified: compatible with any offer/request
    return Duration(nanoseconds=t.to_ns())


def profile_of(r: QosProfile, depth_floor: int = 10) -> QoSProfile:
    """A publisher QoS for replay from a recorded offer (rosbag2's adapt_offer_to_recorded_offers:
    keep the compatibility policies, default the history)."""
    rel = {v: k for k, v in _REL.items()}.get(r.reliability, ReliabilityPolicy.RELIABLE)
    dur = {v: k for k, v in _DUR.items()}.get(r.durability, DurabilityPolicy.VOLATILE)
    if rel in (ReliabilityPolicy.UNKNOWN,):
        rel = ReliabilityPolicy.RELIABLE
    if dur in (DurabilityPolicy.UNKNOWN,):
        dur = DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth_floor, int(r.depth)),
                      reliability=rel, durability=dur, deadline=_dur(r.deadline),
                      lifespan=_dur(r.lifespan))


def adapt_request(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """A subscription QoS that matches every publisher (rosbag2's adapt_request_to_offers).

    Reliable only if every publisher is, transient local only if every publisher is. The
    history is keep-all for reliable topics (depth 0 asks for that): DDS then holds samples
    the recorder has not taken yet instead of overwriting them, so a recorder that falls
    behind in a burst slows the publisher down rather than losing messages.
    """
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    keep_all = reliable and depth == 0
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth if depth > 0 else 1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def load_qos_overrides(path: str | None) -> dict[str, QosProfile]:
    """``--qos-profile-overrides-path``: ``{topic: {history, depth, reliability, durability, ...}}``."""
    if not path:
        return {}
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SystemExit(f"[ERROR] cannot read QoS overrides {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise SystemExit(f"[ERROR] QoS overrides {path}: expected a mapping topic -> profile")
    out: dict[str, QosProfile] = {}
    for topic, prof in data.items():
        if not isinstance(prof, dict):
            raise SystemExit(f"[ERROR] QoS overrides {path}: {topic} is not a mapping")
        try:
            out[str(topic)] = QosProfile.from_dict(
                {"history": "keep_last", "depth": 10, **prof})
        except (ValueError, TypeError) as exc:
            raise SystemExit(f"[ERROR] QoS overrides {path}: {topic}: {exc}") from exc
    return out


def message_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type`` (needed for the type support even when raw)."""
    tn = md.TypeName.parse(type_name)
    module = importlib.import_module(f"{tn.package}.{tn.kind}")
    return getattr(module, tn.name)


# ------------------------------------------------------------------------------ CLI
def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bag_record", description=__doc__.split("\n\n")[0])
    p.add_argument("topics", nargs="*", help="topics to record (relative names are resolved)")
    p.add_argument("-a", "--all", action="store_true", help="record all topics")
    p.add_argument("-e", "--regex", default="", help="record topics matching this regex")
    p.add_argument("-x", "--exclude", default="", help="exclude topics matching this regex")
    p.add_argument("-o", "--output", default="", help="bag directory (default rosbag2_<date>)")
    p.add_argument("-s", "--storage", default="mcap", help="storage plugin (only mcap here)")
    p.add_argument("-b", "--max-bag-size", type=int, default=0,
                   help="split after this many bytes (0: never)")
    p.add_argument("-d", "--max-bag-duration", type=float, default=0.0,
                   help="split after this many seconds (0: never)")
    p.add_argument("--storage-preset-profile", default="none", choices=sorted(PRESETS),
                   help="MCAP preset: zstd_fast / zstd_small compress chunks with zstd")
    p.add_argument("--storage-config-file", default="",
                   help="MCAP writer options YAML (chunkSize, compression: Zstd/Lz4/None)")
    p.add_argument("--compression-mode", default="none", choices=("none", "file", "message"))
    p.add_argument("--compression-format", default="", choices=("", "zstd"))
    p.add_argument("--qos-profile-overrides-path", default="")
    p.add_argument("-p", "--polling-interval", type=int, default=100,
                   help="ms between topic discovery passes")
    p.add_argument("--include-hidden-topics", action="store_true")
    p.add_argument("--use-sim-time", action="store_true", help="log time from /clock")
    p.add_argument("--subscription-depth", type=int, default=0,
                   help="history depth of the recorder's subscriptions; 0 (default): keep all "
                        "for reliable topics, 1000 for best effort")
    p.add_argument("--chunk-max-age", type=float, default=0.5,
                   help="s: a chunk is closed and written at the latest this long after it opened "
                        "(bounds what a kill -9 loses)")
    a = p.parse_args(list(argv))
    if a.storage != "mcap":
        p.error(f"storage {a.storage!r} is not available: this recorder writes MCAP (-s mcap)")
    if not (a.all or a.topics or a.regex):
        p.error("nothing to record: give topics, -a/--all or -e/--regex")
    for name in ("regex", "exclude"):
        if getattr(a, name):
            try:
                re.compile(getattr(a, name))
            except re.error as exc:
                p.error(f"--{name} {getattr(a, name)!r} is not a valid regex: {exc}")
    if a.compression_mode != "none" and a.compression_format != "zstd":
        p.error("--compression-mode needs --compression-format zstd")
    return a


def writer_options(a: argparse.Namespace) -> WriterOptions:
    compression = PRESETS[a.storage_preset_profile]
    chunk = 4 * 1024 * 1024 if a.storage_preset_profile == "zstd_small" else 1024 * 1024
    if a.compression_mode != "none":
        # MCAP compresses inside the file, per chunk; the file stays seekable and crash-safe.
        compression = "zstd"
    if a.storage_config_file:
        try:
            cfg = yaml.safe_load(Path(a.storage_config_file).read_text(encoding="utf-8")) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise SystemExit(f"[ERROR] cannot read storage config {a.storage_config_file}: {exc}") from exc
        chunk = int(cfg.get("chunkSize", chunk))
        comp = str(cfg.get("compression", "")).lower()
        if comp:
            if comp not in ("none", "zstd", "lz4"):
                raise SystemExit(f"[ERROR] storage config compression {comp!r}: use None, Zstd or Lz4")
            compression = comp
    return WriterOptions(chunk_size_bytes=chunk, chunk_max_age_s=a.chunk_max_age,
                            compression=compression, max_bag_size_bytes=a.max_bag_size,
                            max_bag_duration_s=a.max_bag_duration)


#: batched recording (not on sim time): every topic is drained this often
DRAIN_PERIOD_S = 0.02


class _Sink:
    """Per-topic raw callback: receive time now, publish time from the DDS source timestamp.

    After the message the executor delivered, it takes up to ``batch`` more that are already
    waiting on the same subscription directly from its handle: the executor's per-callback
    overhead (wait set, task) is paid once per batch instead of once per message, which is
    what lets a Python recorder keep up with thousands of messages per second.
    """

    __slots__ = ("topic", "write", "now", "sub", "batch")

    def __init__(self, topic: str, write: Any, now: Any, batch: int = 256) -> None:
        self.topic, self.write, self.now = topic, write, now
        self.sub: Any = None
        self.batch = batch

    def __call__(self, data: bytes, info: Any) -> None:
        self.write(self.topic, self.now(), data, info.get("source_timestamp") or None,
                   info.get("publication_sequence_number", 0))
        sub = self.sub
        if sub is None:
            return
        handle, msg_type = sub.handle, sub.msg_type
        for _ in range(self.batch):
            got = handle.take_message(msg_type, True)
            if got is None:
                return
            info = got[1]
            self.write(self.topic, self.now(), got[0], info.get("source_timestamp") or None,
                       info.get("publication_sequence_number", 0))


class BagRecorder(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("rosbag2_recorder")
        self.args = args
        out = args.output or datetime.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        self.writer = BagWriter(out, writer_options(args))
        self.overrides = load_qos_overrides(args.qos_profile_overrides_path)
        self.wanted = {self.resolve_topic_name(t) for t in args.topics}
        self.regex = re.compile(args.regex) if args.regex else None
        self.exclude = re.compile(args.exclude) if args.exclude else None
        self.subs: dict[str, Any] = {}
        self.skipped: set[str] = set()
        self.errors = 0
        if args.use_sim_time:
            from rclpy.parameter import Parameter
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
            clock = self.get_clock()
            self._now = lambda: clock.now().nanoseconds
        else:
            self._now = time.time_ns
        self._closed = False
        # Ctrl-C / SIGTERM: do not let rclpy shut the context down from the signal handler
        # (a message the executor already took for a callback that never runs would be lost);
        # set a flag, and let a timer - between callbacks - drain the queues and shut down.
        # A guard condition wakes the executor at once; the timers run on the steady clock so
        # that they keep running under --use-sim-time when /clock stops.
        self._stop_requested = 0
        self.drained = 0
        self._held: list[tuple[str, bytes, int | None, int]] = []
        self._stop_gc = self.create_guard_condition(self._check_stop)
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(max(args.polling_interval, 10) / 1000.0, self._discover, clock=steady)
        self.create_timer(0.1, self.writer.poll, clock=steady)
        # Not on sim time: every topic is drained in one pass every DRAIN_PERIOD_S instead of a
        # wake-up per message (~1200 a second in the demo: most of the recorder's CPU); each
        # message keeps its DDS reception time. The queues (>= subscription depth) hold far
        # more than a period's worth. On sim time each message wakes the recorder as before.
        self._batched = not args.use_sim_time
        if self._batched:
            self.create_timer(DRAIN_PERIOD_S, self._drain_all, clock=steady)
        self._discover()
        self.get_logger().info(f"Recording to {self.writer.dir} ...")

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._stop_requested += 1
        if self._stop_requested > 1:  # a second Ctrl-C: stop now
            rclpy.try_shutdown(context=self.context)
        else:
            self._stop_gc.trigger()

    def _check_stop(self) -> None:
        if self._stop_requested:
            self._drain_into_bag()
            rclpy.try_shutdown(context=self.context)

    def _selected(self, name: str) -> bool:
        if self.exclude and self.exclude.search(name):
            return False
        if name in self.wanted:
            return True
        if self.regex and self.regex.search(name):
            return True
        if self.args.all:
            hidden = any(part.startswith("_") for part in name.split("/"))
            return self.args.include_hidden_topics or not hidden
        return False

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or name in self.skipped or not self._selected(name):
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"topic {name} has several types {types}; recording {type_name}")
            try:
                cls = message_class(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f"cannot record {name}: type {type_name} not importable ({exc})")
                self.skipped.add(name)
                continue
            try:
                definition = md.concatenated_definition(type_name)
            except (md.DefinitionNotFound, ValueError) as exc:
                self.get_logger().warning(f"{name}: {exc}; recording without a definition")
                definition = ""
            offers = [p.qos_profile for p in pubs]
            if name in self.overrides:
                qos = profile_of(self.overrides[name], 1)
                qos.depth = self.overrides[name].depth or self.args.subscription_depth
            else:
                qos = adapt_request(offers, self.args.subscription_depth)
            advertised = {str(p.topic_type_hash) for p in pubs} - {"INVALID"}
            type_hash = sorted(advertised)[0] if advertised else md.type_description_hash(type_name)
            self.writer.add_topic(TopicInfo(
                name=name, type=type_name, definition=definition,
                offered_qos_profiles=tuple(record_of(q) for q in offers),
                type_description_hash=type_hash))
            sink = _Sink(name, self._write, self._now)
            self.subs[name] = sink.sub = self.create_subscription(cls, name, sink, qos, raw=True)
            if self._batched:
                mark_polled(sink.sub)
            self.get_logger().info(f"Subscribed to topic '{name}' ({type_name})")

    def _write(self, topic: str, t_ns: int, data: bytes, pub_ns: int | None, seq: int = 0) -> None:
        if self._closed:
            return
        if t_ns <= 0 and self.args.use_sim_time:
            # sim time and no /clock yet: hold the message, stamp it with the first clock time
            if len(self._held) < 100_000:
                self._held.append((topic, data, pub_ns, seq))
                if len(self._held) == 1:
                    self.get_logger().info("no /clock yet: holding messages until it starts")
            else:
                self.errors += 1
            return
        if self._held:
            held, self._held = self._held, []
            for h_topic, h_data, h_pub, h_seq in held:
                self._write(h_topic, t_ns, h_data, h_pub, h_seq)
        try:
            # MCAP sequence: the publisher's sequence number (32 bits), as rosbag2 stores it
            self.writer.write(topic, t_ns, data, pub_ns, int(seq or 0) & 0xFFFFFFFF)
        except (BagError, OSError) as exc:
            self.errors += 1
            if self.errors < 5:
                self.get_logger().error(f"write failed on {topic}: {exc}")

    def _drain_all(self) -> None:
        """The periodic pass over every topic (batched mode): take and write what came."""
        for topic, sub in self.subs.items():
            handle, msg_type = sub.handle, sub.msg_type
            try:
                with handle:
                    while True:
                        got = handle.take_message(msg_type, True)
                        if got is None:
                            break
                        data, info = got
                        self._write(topic, info.get("received_timestamp") or self._now(), data,
                                    info.get("source_timestamp") or None,
                                    info.get("publication_sequence_number", 0))
            except RuntimeError as exc:       # a sample rclpy cannot take: count, go on
                self.errors += 1
                self.get_logger().error(f"{topic}: take failed: {exc}", throttle_duration_sec=2.0)

    def _drain_into_bag(self) -> int:
        """Take what DDS already received but the executor had not delivered (Ctrl-C)."""
        taken = 0
        for topic, sub in self.subs.items():
            try:
                with sub.handle:
                    while True:
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        data, info = got
                        self._write(topic, self._now(), data,
                                    info.get("source_timestamp") or None,
                                    info.get("publication_sequence_number", 0))
                        taken += 1
            except Exception as exc:  # an invalid handle at shutdown ends the drain of this topic
                self.get_logger().debug(f"drain of {topic} stopped: {exc}")
        self.drained += taken
        return taken

    def close(self) -> None:
        if self._closed:
            return
        self._drain_into_bag()
        if self._held:  # /clock never came: keep the messages, at time 0
            held, self._held = self._held, []
            for h_topic, h_data, h_pub, h_seq in held:
                self.writer.write(h_topic, 0, h_data, h_pub, int(h_seq or 0) & 0xFFFFFFFF)
        self._closed = True
        if self.drained:
            print(f"[bag_record] took {self.drained} queued messages before closing", flush=True)
        info = self.writer.close()
        counts = ", ".join(f"{t['topic_metadata']['name']}: {t['message_count']}"
                           for t in info["topics_with_message_count"])
        print(f"[bag_record] wrote {info['message_count']} messages to {self.writer.dir} "
              f"({len(info['relative_file_paths'])} file(s)) {counts}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    args = parse_args(remove_ros_args(argv)[1:])
    from ductopus_ros import node_util

    return node_util.run(lambda: BagRecorder(args), args=argv, startup_errors=(BagError,))


if __name__ == "__main__":
    sys.exit(main())
