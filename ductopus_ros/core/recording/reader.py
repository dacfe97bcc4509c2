"""Reading a bag directory (or one bare .mcap file) in log-time order with the ``mcap`` library:
topics with their types, definitions and offered QoS, messages, time range and counts.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

from .metadata import MCAP_MAGIC, BagError, TopicInfo, bag_files, parse_qos_yaml, read_metadata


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
