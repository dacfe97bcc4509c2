"""rosbag2 bag directories with MCAP storage, written without ROS (rosbag2 is absent): the
writer.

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
  ``kill -9`` loses at most the open chunk. :func:`~ductopus_ros.core.recording.recovery.recover_bag`
  rebuilds a valid file (summary, indexes) and ``metadata.yaml`` from what survived.

The writer sits on the ``mcap`` library; the metadata it writes comes from ``metadata``, the
QoS records from ``qos``; ``recovery`` and ``mcap_scan`` rebuild what a kill leaves.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from mcap.writer import CompressionType, IndexType, Writer

from ..util.params import spec
from .metadata import (
    LIBRARY,
    BagError,
    FileStats,
    TopicInfo,
    build_metadata,
    qos_yaml,
    write_metadata,
    yaml_cpp_dump,
)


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
