"""The bag's description: format constants, the error type, and metadata in YAML - the
``metadata.yaml`` of a bag directory (built, written atomically, read) and the channel metadata
string ``offered_qos_profiles`` - laid out as yaml-cpp emits them, as rosbag2 does.

Also the bag directory's file order (:func:`bag_files`), shared by the reader and the recovery.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .qos import QosProfile

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
LIBRARY = "ductopus_ros rosbag2 writer (mcap python)"
MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagError(RuntimeError):
    """A bag that cannot be written, read or recovered; the message says what and what to do."""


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


def bag_files(bag_dir: Path) -> list[Path]:
    """The .mcap files of a bag directory in split order (``<name>_<n>.mcap`` by n)."""
    def key(p: Path) -> tuple[int, str]:
        m = re.search(r"_(\d+)\.mcap$", p.name)
        return (int(m.group(1)) if m else 1 << 30, p.name)
    return sorted((p for p in Path(bag_dir).glob("*.mcap")), key=key)
