"""Recovery of a bag whose recorder was killed: files without a valid summary are rebuilt from
their complete chunks (found by ``mcap_scan``), and ``metadata.yaml`` is rewritten from what
survived (the ``bag_recover`` tool, and ``bag_record`` at start-up).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mcap.writer import CompressionType, IndexType, Writer

from .mcap_scan import ScanResult, scan_mcap
from .metadata import (
    LIBRARY,
    BagError,
    FileStats,
    TopicInfo,
    bag_files,
    build_metadata,
    parse_qos_yaml,
    write_metadata,
    yaml_cpp_dump,
)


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


def _rewrite_file(path: Path, res: ScanResult, by_channel: dict[int, TopicInfo],
                  fs: FileStats) -> Path:
    """Write the records a scan found to ``<file>.mcap.recovering`` (a complete MCAP file with
    summary, indexes and the rosbag2 metadata record); returns that path."""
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
    return tmp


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
        tmp = _rewrite_file(path, res, by_channel, fs)
        if keep_backup:
            os.replace(path, path.with_suffix(".mcap.truncated"))
        os.replace(tmp, path)
        rewritten.append(path.name)
    info = build_metadata(list(topics.values()), counts, stats)
    write_metadata(bag_dir, info)
    return RecoverReport(bag_dir, tuple(f.name for f in files), sum(counts.values()), counts,
                         ok_chunks, bad_chunks, tuple(rewritten), tuple(problems))
