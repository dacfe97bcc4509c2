"""rosbag2 bag directories with MCAP storage, written and recovered without ROS (rosbag2 is absent).

A bag is a directory ``<name>/`` holding ``<name>_0.mcap`` (``_1``, ... after splits) and
``metadata.yaml``, in the form ROS 2 Jazzy's rosbag2 writes (metadata version 9,
``rosbag2_storage_mcap``):

* MCAP header profile ``ros2``; one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``,
  data = the concatenated .msg definition (:mod:`ductopus_ros.core.recording.msg_definitions`);
* one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (the
  publishers' QoS as a YAML sequence with policy names, Jazzy's form) and ``topic_type_hash``;
* messages with log time = receive time (ns since the epoch) and publish time when known;
* a ``rosbag2`` metadata record (``serialized_metadata``: the bag metadata mapping, which
  rosbag2's MCAP reader decodes to learn the metadata version, hence how to parse the QoS) at
  the end of each file;
* chunked data (optional zstd or lz4 chunk compression), each finished chunk written straight to
  the file, and a chunk closed at the latest ``chunk_max_age_s`` after its first message, so a
  ``kill -9`` loses at most the open chunk. :func:`recover_bag` rebuilds a valid file (summary,
  indexes) and ``metadata.yaml`` from what survived.

The writer sits on the ``mcap`` library; the recovery scanner parses MCAP records itself because
the library's readers stop at a truncated record.
"""
from __future__ import annotations

import os
import re
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import yaml
from mcap.writer import CompressionType, IndexType, Writer

from ..util.params import spec

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
LIBRARY = "ductopus_ros rosbag2 writer (mcap python)"
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: rmw's "infinite" duration as rosbag2 prints it (RMW_DURATION_INFINITE).
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807

HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
              "best_available")

# MCAP record opcodes
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x08, 0x09, 0x0C, 0x0F


class BagError(RuntimeError):
    """A bag that cannot be written, read or recovered; the message says what and what to do."""


# ------------------------------------------------------------------------------------ QoS
@dataclass(frozen=True)
class QosTime:
    sec: int = INFINITE_SEC
    nsec: int = INFINITE_NSEC

    @classmethod
    def from_ns(cls, ns: int) -> "QosTime":
        if ns >= 2**63 - 1 or ns < 0:
            return cls()
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile as rosbag2 stores it (policy names as in ``rmw_qos_*_to_str``)."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: QosTime = QosTime(0, 0)
    lifespan: QosTime = QosTime(0, 0)
    liveliness: str = "automatic"
    liveliness_lease_duration: QosTime = QosTime(0, 0)
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (("history", HISTORY), ("reliability", RELIABILITY),
                              ("durability", DURABILITY), ("liveliness", LIVELINESS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"QoS {name} {getattr(self, name)!r} is not one of {allowed}")

    def to_dict(self) -> dict[str, Any]:
        def t(x: QosTime) -> dict[str, int]:
            return {"sec": int(x.sec), "nsec": int(x.nsec)}
        return {
            "history": self.history, "depth": int(self.depth), "reliability": self.reliability,
            "durability": self.durability, "deadline": t(self.deadline), "lifespan": t(self.lifespan),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": t(self.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "QosProfile":
        """Parse a profile of metadata version 9 (names) or <= 8 (rmw enum integers)."""
        def pol(value: Any, names: tuple[str, ...]) -> str:
            # the tuples are in rmw's enum order, so an integer indexes them directly
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else "unknown"
            return str(value).lower()

        def t(x: Any) -> QosTime:
            x = x or {}
            sec, nsec = int(x.get("sec", 0)), int(x.get("nsec", 0))
            # Foxy-era "infinite" spellings (Fast DDS, Cyclone, Connext) mean RMW_DURATION_INFINITE
            if (sec, nsec) in ((0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)) or \
                    sec * 1_000_000_000 + nsec >= 0x7FFFFFFFFFFFFFFF:
                return QosTime()
            return QosTime(sec, nsec)

        return cls(
            history=pol(d.get("history", "keep_last"), HISTORY),
            depth=int(d.get("depth", 0)),
            reliability=pol(d.get("reliability", "reliable"), RELIABILITY),
            durability=pol(d.get("durability", "volatile"), DURABILITY),
            deadline=t(d.get("deadline")), lifespan=t(d.get("lifespan")),
            liveliness=pol(d.get("liveliness", "automatic"), LIVELINESS),
            liveliness_lease_duration=t(d.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
        )


# ---------------------------------------------------------------- YAML in yaml-cpp's layout
def _scalar(v: Any) -> str:
    if v is None:
        return "~"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    s = str(v)
    if s == "":
        return '""'
    dumped = yaml.safe_dump(s, default_style=None, width=10**9).strip()
    if dumped.endswith("\n..."):
        dumped = dumped[:-4].strip()
    if dumped.endswith("..."):
        dumped = dumped[:-3].strip()
    return dumped


def _emit(value: Any, indent: int, out: list[str], key: str | None = None) -> None:
    """Block-style YAML as yaml-cpp's emitter lays it out (2 spaces, '- ' items, '~' for null)."""
    pad = " " * indent
    head = f"{pad}{key}:" if key is not None else None
    if isinstance(value, Mapping):
        if not value:
            out.append(f"{head} {{}}" if head else pad + "{}")
            return
        if head:
            out.append(head)
            indent += 2
        for k, v in value.items():
            _emit(v, indent, out, str(k))
        return
    if isinstance(value, (list, tuple)):
        if not value:
            out.append(f"{head} []" if head else pad + "[]")
            return
        if head:
            out.append(head)
            indent += 2
        for item in value:
            sub: list[str] = []
            _emit(item, indent + 2, sub)
            first = sub[0]
            sub[0] = " " * indent + "- " + first[indent + 2:]
            out.extend(sub)
        return
    if head:
        out.append(f"{head} {_scalar(value)}")
    else:
        out.append(pad + _scalar(value))


def yaml_cpp_dump(value: Any) -> str:
    out: list[str] = []
    _emit(value, 0, out)
    return "\n".join(out)


def qos_yaml(profiles: Sequence[QosProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata string (Jazzy: names, not enum integers)."""
    if not profiles:
        return ""
    return yaml_cpp_dump([p.to_dict() for p in profiles])


def parse_qos_yaml(text: str | list | None) -> list[QosProfile]:
    if not text:
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if not isinstance(items, list):
        raise BagError(f"offered_qos_profiles is not a YAML sequence: {text!r:.200}")
    return [QosProfile.from_dict(i) for i in items]


# --------------------------------------------------------------------------- metadata
@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic: what a channel and metadata.yaml say about it."""

    name: str
    type: str                                  # pkg/msg/Type
    definition: str = ""                       # concatenated ros2msg text ('' if unknown)
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    definition_encoding: str = "ros2msg"


@dataclass
class FileStats:
    path: str
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None

    def add(self, t_ns: int) -> None:
        self.message_count += 1
        self.start_ns = t_ns if self.start_ns is None else min(self.start_ns, t_ns)
        self.end_ns = t_ns if self.end_ns is None else max(self.end_ns, t_ns)


def build_metadata(topics: Sequence[TopicInfo], counts: Mapping[str, int],
                   files: Sequence[FileStats], *, compression_format: str = "",
                   compression_mode: str = "", custom_data: Mapping[str, str] | None = None,
                   ros_distro: str = ROS_DISTRO) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping, keys in the order Jazzy writes them."""
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if ends else 0

    def fi(f: FileStats) -> dict[str, Any]:
        s = f.start_ns or 0
        return {"path": f.path, "starting_time": {"nanoseconds_since_epoch": s},
                "duration": {"nanoseconds": (f.end_ns - s) if f.end_ns is not None else 0},
                "message_count": f.message_count}

    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [
            {"topic_metadata": {
                "name": t.name, "type": t.type, "serialization_format": t.serialization_format,
                "offered_qos_profiles": [q.to_dict() for q in t.offered_qos_profiles],
                "type_description_hash": t.type_description_hash},
             "message_count": int(counts.get(t.name, 0))}
            for t in topics],
        "compression_format": compression_format,
        "compression_mode": compression_mode,
        "relative_file_paths": [f.path for f in files],
        "files": [fi(f) for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def metadata_yaml(info: Mapping[str, Any]) -> str:
    return yaml_cpp_dump({"rosbag2_bagfile_information": info}) + "\n"


def write_metadata(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (tmp + rename), so a crash never leaves half a file."""
    path = Path(bag_dir) / "metadata.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(metadata_yaml(info), encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: Path) -> dict[str, Any]:
    path = Path(bag_dir) / "metadata.yaml"
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {path}: {exc}") from exc
    if not isinstance(data, dict) or "rosbag2_bagfile_information" not in data:
        raise BagError(f"{path} has no rosbag2_bagfile_information mapping")
    return data["rosbag2_bagfile_information"]


# ----------------------------------------------------------------------------- writer
@dataclass(frozen=True)
class WriterOptions:
    """How a bag is written (``ros2 bag record`` options, sizes in bytes, times in seconds)."""

    chunk_size_bytes: int = spec(1024 * 1024, "B", "MCAP chunk size: a chunk is closed when larger",
                                 lo=1024, hi=1 << 30)
    chunk_max_age_s: float = spec(0.5, "s", "a chunk is closed at the latest this long after its "
                                  "first message: the most a kill -9 loses", lo=0.01, hi=3600.0)
    compression: str = spec("none", "", "chunk compression: none, zstd or lz4",
                            choices=("none", "zstd", "lz4"))
    max_bag_size_bytes: int = spec(0, "B", "split to a new file past this size (0: never)",
                                   lo=0, hi=1 << 50)
    max_bag_duration_s: float = spec(0.0, "s", "split to a new file after this long (0: never)",
                                     lo=0.0, hi=1e9)
    custom_data: tuple[tuple[str, str], ...] = ()


def _check_options(o: WriterOptions) -> None:
    if o.compression not in ("none", "zstd", "lz4"):
        raise BagError(f"compression {o.compression!r} unknown: use none, zstd or lz4")
    if o.max_bag_size_bytes and o.max_bag_size_bytes < 1024:
        raise BagError(f"max bag size {o.max_bag_size_bytes} B is below rosbag2's minimum "
                       "split size for MCAP (1024 B); use 0 to disable splitting")
    if o.chunk_size_bytes <= 0 or o.chunk_max_age_s <= 0:
        raise BagError("chunk size and chunk age must be positive")


class _CountingFile:
    """Unbuffered file that counts bytes written (for size splits): each write reaches the OS.

    The mcap writer hands over whole records (a finished chunk and its indexes at once), so
    writing them straight through costs nothing and leaves nothing in a user-space buffer that
    a kill -9 could lose.
    """

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)
        self.written = 0

    def write(self, b: Any) -> int:
        view = memoryview(b)
        total = len(view)
        done = 0
        while done < total:  # a raw write may be partial
            done += self._f.write(view[done:])
        self.written += total
        return total

    def tell(self) -> int:
        return self.written

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()

    def close(self) -> None:
        self._f.close()


class BagWriter:
    """Write a rosbag2 bag directory with MCAP files. Not thread-safe: call from one thread.

    ``add_topic`` then ``write`` any number of times, then ``close`` (also on Ctrl-C).
    """

    def __init__(self, bag_dir: str | Path, options: WriterOptions = WriterOptions(), *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        _check_options(options)
        self.dir = Path(bag_dir)
        if self.dir.exists() and any(self.dir.iterdir()):
            raise BagError(f"output folder {self.dir} already exists and is not empty; "
                           "choose another name with -o")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = self.dir.name
        self.options = options
        self._clock = clock
        self.topics: dict[str, TopicInfo] = {}
        self.counts: dict[str, int] = {}
        self.files: list[FileStats] = []
        self._channel_of: dict[str, int] = {}
        self._writer: Writer | None = None
        self._stream: _CountingFile | None = None
        self._file_first_message_at = 0.0
        self._chunk_open_since: float | None = None
        self._closed = False
        self._open_file()

    # -- files
    @property
    def current_path(self) -> Path:
        return self.dir / self.files[-1].path

    def _open_file(self) -> None:
        rel = f"{self.name}_{len(self.files)}.mcap"
        self._stream = _CountingFile(self.dir / rel)
        comp = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                "lz4": CompressionType.LZ4}[self.options.compression]
        self._writer = Writer(self._stream, chunk_size=self.options.chunk_size_bytes,
                              compression=comp, index_types=IndexType.ALL, repeat_channels=True,
                              repeat_schemas=True, use_chunking=True, use_statistics=True,
                              use_summary_offsets=True, enable_crcs=True, enable_data_crcs=False)
        self._writer.start(profile="ros2", library=LIBRARY)
        self.files.append(FileStats(rel))
        self._schema_of: dict[str, int] = {}
        self._channel_of = {}
        for t in self.topics.values():
            self._register(t)
        self._file_first_message_at = 0.0  # clock time of the file's first message
        self._chunk_open_since = None

    def _register(self, t: TopicInfo) -> int:
        assert self._writer is not None
        sid = self._schema_of.get(t.type)
        if sid is None:
            sid = self._writer.register_schema(
                name=t.type, encoding=t.definition_encoding if t.definition else "",
                data=t.definition.encode("utf-8"))
            self._schema_of[t.type] = sid
        cid = self._writer.register_channel(
            topic=t.name, message_encoding=t.serialization_format, schema_id=sid,
            metadata={"offered_qos_profiles": qos_yaml(t.offered_qos_profiles),
                      "topic_type_hash": t.type_description_hash})
        self._channel_of[t.name] = cid
        return cid

    def _finish_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        info = self.metadata()
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml_cpp_dump(info)})
        self._writer.finish()
        self._stream.close()
        self._writer = None
        self._stream = None

    def split(self) -> None:
        """Close the current file and continue in ``<name>_<n+1>.mcap`` (``--max-bag-*``)."""
        self._finish_file()
        write_metadata(self.dir, self.metadata())
        self._open_file()

    # -- topics and messages
    def add_topic(self, topic: TopicInfo) -> None:
        if self._closed:
            raise BagError("bag is closed")
        if topic.name in self.topics:
            if self.topics[topic.name].type != topic.type:
                raise BagError(f"topic {topic.name} already recorded as {self.topics[topic.name].type}, "
                               f"not {topic.type}")
            return
        self.topics[topic.name] = topic
        self.counts[topic.name] = 0
        self._register(topic)

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        if self._closed:
            raise BagError("bag is closed")
        cid = self._channel_of.get(topic)
        if cid is None:
            raise BagError(f"topic {topic!r} was not added with add_topic")
        now = self._clock()
        o = self.options
        # as rosbag2: a file's duration counts from its first message; never split an empty file
        if self.files[-1].message_count and (
                (o.max_bag_duration_s and now - self._file_first_message_at >= o.max_bag_duration_s) or
                (o.max_bag_size_bytes and self._stream is not None and
                 self._stream.written >= o.max_bag_size_bytes)):
            self.split()
            cid = self._channel_of[topic]
        assert self._writer is not None
        self._writer.add_message(channel_id=cid, log_time=int(log_time_ns), data=data,
                                 publish_time=int(publish_time_ns if publish_time_ns is not None
                                                  else log_time_ns), sequence=sequence)
        if not self.files[-1].message_count:
            self._file_first_message_at = now
        self.counts[topic] += 1
        self.files[-1].add(int(log_time_ns))
        if self._chunk_open_since is None:
            self._chunk_open_since = now
        elif now - self._chunk_open_since >= o.chunk_max_age_s:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (what a kill -9 may lose is only newer)."""
        if self._writer is not None and self._chunk_open_since is not None:
            self._writer.flush()
            self._chunk_open_since = None

    def poll(self) -> None:
        """Call periodically when idle: closes a chunk that got older than ``chunk_max_age_s``."""
        if self._chunk_open_since is not None and \
                self._clock() - self._chunk_open_since >= self.options.chunk_max_age_s:
            self.flush()

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def metadata(self) -> dict[str, Any]:
        return build_metadata(list(self.topics.values()), self.counts, self.files,
                              custom_data=dict(self.options.custom_data))

    def close(self) -> dict[str, Any]:
        """Finish the MCAP file (summary, indexes, rosbag2 record) and write metadata.yaml."""
        if self._closed:
            return self.metadata()
        self._finish_file()
        self._closed = True
        info = self.metadata()
        write_metadata(self.dir, info)
        return info

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ------------------------------------------------------------- reading and recovering
@dataclass
class ScannedMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class ScanResult:
    """What a linear scan of a (possibly truncated) MCAP file found."""

    profile: str = ""
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    messages: list[ScannedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks_ok: int = 0
    chunks_bad: int = 0
    complete: bool = False       # a footer was reached
    stopped_at: int = 0          # byte offset where the scan stopped
    size: int = 0
    problem: str = ""


def _str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _bytes32(buf: memoryview, pos: int) -> tuple[bytes, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]), pos + n


def _map(buf: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    out: dict[str, str] = {}
    while pos < end:
        k, pos = _str(buf, pos)
        v, pos = _str(buf, pos)
        out[k] = v
    return out, end


def _parse_records(buf: memoryview, res: ScanResult, sink: list[ScannedMessage],
                   in_chunk: bool) -> None:
    pos = 0
    n = len(buf)
    while pos + 9 <= n:
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body = buf[pos + 9:pos + 9 + length]
        if len(body) < length:
            raise BagError("record inside a chunk runs past the chunk's end")
        _handle(op, body, res, sink, in_chunk)
        pos += 9 + length


def _handle(op: int, body: memoryview, res: ScanResult, sink: list[ScannedMessage],
            in_chunk: bool) -> None:
    if op == OP_SCHEMA:
        (sid,) = struct.unpack_from("<H", body, 0)
        name, p = _str(body, 2)
        enc, p = _str(body, p)
        data, p = _bytes32(body, p)
        if sid:
            res.schemas[sid] = (name, enc, data)
    elif op == OP_CHANNEL:
        (cid, sid) = struct.unpack_from("<HH", body, 0)
        topic, p = _str(body, 4)
        enc, p = _str(body, p)
        meta, p = _map(body, p)
        res.channels[cid] = (topic, sid, enc, meta)
    elif op == OP_MESSAGE:
        cid, seq, lt, pt = struct.unpack_from("<HIQQ", body, 0)
        sink.append(ScannedMessage(cid, seq, lt, pt, bytes(body[22:])))
    elif op == OP_METADATA and not in_chunk:
        name, p = _str(body, 0)
        meta, p = _map(body, p)
        res.metadata[name] = meta


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise BagError(f"chunk compression {compression!r} is not supported (zstd, lz4 or none)")


def scan_mcap(path: str | Path, progress: Callable[[int], None] | None = None) -> ScanResult:
    """Read every complete record of an MCAP file front to back, stopping at a truncation.

    A chunk whose bytes are incomplete, whose CRC does not match or that does not decompress is
    counted in ``chunks_bad`` and ends the scan (what follows a damaged chunk is not trusted).
    Raises BagError for an empty file or one that is not MCAP at all.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror}") from exc
    res = ScanResult(size=len(raw))
    if not raw:
        raise BagError(f"{path} is empty (0 bytes): the recorder died before writing anything; "
                       "there is nothing to recover")
    if raw[:8] != MCAP_MAGIC:
        raise BagError(f"{path} is not an MCAP file (magic {raw[:8]!r}, expected {MCAP_MAGIC!r})")
    buf = memoryview(raw)
    pos = 8
    last_report = 0
    while True:
        if progress and pos - last_report >= 1 << 20:
            progress(pos - last_report)
            last_report = pos
        if pos + 9 > len(buf):
            res.problem = "file ends inside a record header (truncated)" if pos < len(buf) else \
                "file ends without a footer (truncated)"
            break
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        if op == 0 or pos + 9 + length > len(buf):
            res.problem = (f"record at byte {pos} (opcode 0x{op:02x}, {length} bytes) runs past "
                           f"the end of the file ({len(buf)} bytes): truncated")
            break
        body = buf[pos + 9:pos + 9 + length]
        try:
            if op == OP_HEADER:
                res.profile, _ = _str(body, 0)
            elif op == OP_FOOTER:
                res.complete = True
                pos += 9 + length
                break
            elif op == OP_CHUNK:
                st, et, usize, ucrc = struct.unpack_from("<QQQI", body, 0)
                comp, p = _str(body, 28)
                (rlen,) = struct.unpack_from("<Q", body, p)
                records = bytes(body[p + 8:p + 8 + rlen])
                if len(records) < rlen:
                    raise BagError("chunk records truncated")
                data = _decompress(comp, records, usize)
                if len(data) != usize or (ucrc and zlib.crc32(data) != ucrc):
                    raise BagError(f"chunk at byte {pos} fails its size/CRC check")
                sink: list[ScannedMessage] = []
                _parse_records(memoryview(data), res, sink, in_chunk=True)
                res.messages.extend(sink)
                res.chunks_ok += 1
            elif op == OP_DATA_END:
                pass
            else:
                _handle(op, body, res, res.messages, in_chunk=False)
        except Exception as exc:  # any damage (bad lengths, CRC, codec, UTF-8) ends the scan
            if op == OP_CHUNK:
                res.chunks_bad += 1
            res.problem = f"damaged record at byte {pos} (opcode 0x{op:02x}): {exc}"
            break
        pos += 9 + length
    if progress and pos > last_report:
        progress(pos - last_report)
    res.stopped_at = pos
    return res


def _topics_from_scan(res: ScanResult) -> dict[int, TopicInfo]:
    out: dict[int, TopicInfo] = {}
    for cid, (topic, sid, enc, meta) in res.channels.items():
        name, senc, data = res.schemas.get(sid, ("", "", b""))
        out[cid] = TopicInfo(
            name=topic, type=name, definition=data.decode("utf-8", "replace"),
            offered_qos_profiles=tuple(parse_qos_yaml(meta.get("offered_qos_profiles", ""))),
            type_description_hash=meta.get("topic_type_hash", ""), serialization_format=enc,
            definition_encoding=senc or "ros2msg")
    return out


@dataclass(frozen=True)
class RecoverReport:
    bag_dir: Path
    files: tuple[str, ...]
    messages_kept: int
    per_topic: dict[str, int]
    chunks_kept: int
    chunks_dropped: int
    files_rewritten: tuple[str, ...]
    problems: tuple[str, ...]

    def summary(self) -> str:
        lines = [f"recovered {self.bag_dir}: kept {self.messages_kept} messages in "
                 f"{self.chunks_kept} chunks, dropped {self.chunks_dropped} damaged chunk(s) "
                 "and any incomplete tail"]
        lines += [f"  {t}: {n}" for t, n in sorted(self.per_topic.items())]
        lines += [f"  rewritten: {f}" for f in self.files_rewritten]
        lines += [f"  note: {p}" for p in self.problems]
        return "\n".join(lines)


def bag_files(bag_dir: Path) -> list[Path]:
    """The .mcap files of a bag directory in split order (``<name>_<n>.mcap`` by n)."""
    def key(p: Path) -> tuple[int, str]:
        m = re.search(r"_(\d+)\.mcap$", p.name)
        return (int(m.group(1)) if m else 1 << 30, p.name)
    return sorted((p for p in Path(bag_dir).glob("*.mcap")), key=key)


def recover_bag(bag_dir: str | Path, *, keep_backup: bool = True,
                progress: Callable[[int], None] | None = None) -> RecoverReport:
    """Rebuild every file of a bag that lacks a valid summary, then write metadata.yaml.

    Files that end with a footer are kept as they are; a truncated file is rewritten from its
    complete chunks (the original is kept as ``<file>.truncated`` unless ``keep_backup`` is
    false). Raises BagError if the directory has no .mcap file or a file is empty / not MCAP.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir} is not a bag directory")
    files = bag_files(bag_dir)
    if not files:
        raise BagError(f"{bag_dir} holds no .mcap file: nothing to recover")
    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    stats: list[FileStats] = []
    rewritten: list[str] = []
    problems: list[str] = []
    ok_chunks = bad_chunks = 0
    for path in files:
        res = scan_mcap(path, progress)
        ok_chunks += res.chunks_ok
        bad_chunks += res.chunks_bad
        if res.profile != "ros2":
            problems.append(f"{path.name}: MCAP profile {res.profile!r}, expected 'ros2'")
        by_channel = _topics_from_scan(res)
        fs = FileStats(path.name)
        for m in res.messages:
            t = by_channel.get(m.channel_id)
            if t is None:
                continue
            fs.add(m.log_time)
            counts[t.name] = counts.get(t.name, 0) + 1
        for t in by_channel.values():
            topics.setdefault(t.name, t)
            counts.setdefault(t.name, 0)
        stats.append(fs)
        if res.complete:
            continue
        problems.append(f"{path.name}: {res.problem}")
        tmp = path.with_suffix(".mcap.recovering")
        with open(tmp, "wb") as f:
            w = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.NONE,
                       index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                       use_chunking=True, use_statistics=True, enable_crcs=True)
            w.start(profile="ros2", library=LIBRARY + " (recovered)")
            sids: dict[int, int] = {}
            cids: dict[int, int] = {}
            for cid, (topic, sid, enc, meta) in sorted(res.channels.items()):
                if sid and sid in res.schemas and sid not in sids:
                    name, senc, data = res.schemas[sid]
                    sids[sid] = w.register_schema(name=name, encoding=senc, data=data)
                cids[cid] = w.register_channel(topic=topic, message_encoding=enc,
                                               schema_id=sids.get(sid, 0), metadata=meta)
            for m in res.messages:
                if m.channel_id in cids:
                    w.add_message(channel_id=cids[m.channel_id], log_time=m.log_time, data=m.data,
                                  publish_time=m.publish_time, sequence=m.sequence)
            part = build_metadata(list(by_channel.values()),
                                  {t.name: sum(1 for m in res.messages if m.channel_id == c)
                                   for c, t in by_channel.items()}, [fs])
            w.add_metadata("rosbag2", {"serialized_metadata": yaml_cpp_dump(part)})
            w.finish()
        if keep_backup:
            os.replace(path, path.with_suffix(".mcap.truncated"))
        os.replace(tmp, path)
        rewritten.append(path.name)
    info = build_metadata(list(topics.values()), counts, stats)
    write_metadata(bag_dir, info)
    return RecoverReport(bag_dir, tuple(f.name for f in files), sum(counts.values()), counts,
                         ok_chunks, bad_chunks, tuple(rewritten), tuple(problems))


# ------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class BagMessage:
    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class BagReader:
    """Read a bag directory (or one bare .mcap file) in log-time order with the mcap library."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if path.is_dir():
            self.files = bag_files(path)
            if not self.files:
                raise BagError(f"{path} holds no .mcap file")
            self.metadata: dict[str, Any] | None = None
            if (path / "metadata.yaml").is_file():
                self.metadata = read_metadata(path)
        elif path.is_file():
            self.files = [path]
            self.metadata = None
        else:
            raise BagError(f"{path} is neither a bag directory nor an .mcap file")
        self.path = path
        self.topics: dict[str, TopicInfo] = {}
        from mcap.reader import make_reader
        for f in self.files:
            with open(f, "rb") as fh:
                if fh.read(8) != MCAP_MAGIC:
                    raise BagError(f"{f} is not an MCAP file")
                fh.seek(0)
                try:
                    summary = make_reader(fh).get_summary()
                except Exception as exc:
                    raise BagError(f"{f} cannot be read ({exc}); if the recorder was killed, "
                                   f"run bag_recover {path} first") from exc
                if summary is None:
                    raise BagError(f"{f} has no summary (truncated?): run bag_recover {path}")
                for ch in summary.channels.values():
                    sc = summary.schemas.get(ch.schema_id)
                    self.topics.setdefault(ch.topic, TopicInfo(
                        name=ch.topic, type=sc.name if sc else "",
                        definition=sc.data.decode("utf-8", "replace") if sc else "",
                        offered_qos_profiles=tuple(parse_qos_yaml(
                            ch.metadata.get("offered_qos_profiles", ""))),
                        type_description_hash=ch.metadata.get("topic_type_hash", ""),
                        serialization_format=ch.message_encoding,
                        definition_encoding=sc.encoding if sc else ""))

    def messages(self, topics: Sequence[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        from mcap.reader import make_reader
        wanted = set(topics) if topics else None
        for f in self.files:
            with open(f, "rb") as fh:
                reader = make_reader(fh)
                for schema, channel, msg in reader.iter_messages(
                        topics=list(wanted) if wanted else None, start_time=start_ns,
                        end_time=end_ns, log_time_order=True):
                    yield BagMessage(channel.topic, schema.name if schema else "", msg.log_time,
                                     msg.publish_time, msg.data)

    def time_range_ns(self) -> tuple[int, int]:
        from mcap.reader import make_reader
        lo, hi = None, None
        for f in self.files:
            with open(f, "rb") as fh:
                st = make_reader(fh).get_summary().statistics
            if st and st.message_count:
                lo = st.message_start_time if lo is None else min(lo, st.message_start_time)
                hi = st.message_end_time if hi is None else max(hi, st.message_end_time)
        return (lo or 0, hi or 0)

    def message_counts(self) -> dict[str, int]:
        from mcap.reader import make_reader
        out: dict[str, int] = {}
        for f in self.files:
            with open(f, "rb") as fh:
                s = make_reader(fh).get_summary()
            for cid, n in (s.statistics.channel_message_counts if s.statistics else {}).items():
                out[s.channels[cid].topic] = out.get(s.channels[cid].topic, 0) + n
        return out
