"""Message definitions of installed ROS 2 interface types, in rosbag2's concatenated form.

rosbag2 (``rosbag2_storage_mcap``, schema encoding ``ros2msg``) stores with every topic the text
of its ``.msg`` file followed by the text of every type it depends on, each dependency introduced
by a line of 80 ``=`` and a ``MSG: pkg/Type`` header, with the type spelled as in the field that
uses it (``std_msgs/Header``; a same-package field type ``SlotState`` becomes
``ductopus_interfaces/SlotState``). Readers such as Foxglove, ``mcap-ros2-support`` and
``rosbags`` decode the messages from this text alone, so custom ``ductopus_interfaces`` types
open anywhere.

The lookup walks ``AMENT_PREFIX_PATH`` (``<prefix>/share/<pkg>/msg/<Type>.msg``, ``srv/``,
``action/``) like ``ament_index`` does; no rclpy import.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

SEPARATOR = "=" * 80

#: Field types that are not messages (ROS 2 IDL primitives, plus the ROS 1 aliases rosidl keeps).
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
})

_FIELD_TYPE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*(?:/[A-Za-z_][A-Za-z0-9_]*){0,2})")


class DefinitionNotFound(LookupError):
    """No ``.msg`` / ``.srv`` file for a type on AMENT_PREFIX_PATH."""


@dataclass(frozen=True)
class TypeName:
    """A ROS interface type name: ``package``, ``kind`` (msg/srv/action) and ``name``."""

    package: str
    kind: str
    name: str

    @classmethod
    def parse(cls, text: str, default_package: str | None = None) -> "TypeName":
        """Accept ``pkg/msg/Type``, ``pkg/Type`` or (with ``default_package``) ``Type``."""
        parts = text.strip().split("/")
        if len(parts) == 3 and all(parts):
            return cls(parts[0], parts[1], parts[2])
        if len(parts) == 2 and all(parts):
            return cls(parts[0], "msg", parts[1])
        if len(parts) == 1 and parts[0] and default_package:
            return cls(default_package, "msg", parts[0])
        raise ValueError(f"type name {text!r} is not of the form pkg/msg/Type, pkg/Type or Type")

    @property
    def full(self) -> str:
        """``pkg/msg/Type`` (the form rosbag2 stores as the topic type and schema name)."""
        return f"{self.package}/{self.kind}/{self.name}"

    @property
    def short(self) -> str:
        """``pkg/Type`` (the form used in .msg fields and ``MSG:`` headers)."""
        return f"{self.package}/{self.name}"


def prefixes(env: dict[str, str] | None = None) -> list[Path]:
    """The install prefixes of AMENT_PREFIX_PATH, in search order."""
    value = (env if env is not None else os.environ).get("AMENT_PREFIX_PATH", "")
    return [Path(p) for p in value.split(os.pathsep) if p]


def find_interface_file(type_name: TypeName, search: Sequence[Path] | None = None) -> Path:
    """Path of ``share/<pkg>/<kind>/<Type>.<kind>`` in the first prefix that has it."""
    search = prefixes() if search is None else search
    for prefix in search:
        path = prefix / "share" / type_name.package / type_name.kind / f"{type_name.name}.{type_name.kind}"
        if path.is_file():
            return path
    where = ", ".join(str(p) for p in search) or "(AMENT_PREFIX_PATH is empty)"
    raise DefinitionNotFound(
        f"no definition of {type_name.full}: looked for share/{type_name.package}/{type_name.kind}/"
        f"{type_name.name}.{type_name.kind} under {where}; source the workspace (env.sh or "
        "install/setup.bash) that provides the package")


def read_definition(type_name: TypeName | str, search: Sequence[Path] | None = None) -> str:
    """The raw text of one .msg/.srv file."""
    tn = TypeName.parse(type_name) if isinstance(type_name, str) else type_name
    return find_interface_file(tn, search).read_text(encoding="utf-8")


def field_types(text: str, package: str) -> list[tuple[str, TypeName]]:
    """The non-primitive field types of a .msg text, as (spelling in the field, resolved name).

    Constants (``uint8 FOO=1``) and comments are skipped; ``Header`` alone resolves to
    ``std_msgs/Header`` as rosidl does; array suffixes and bounds are dropped.
    """
    found: list[tuple[str, TypeName]] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or line.startswith("---"):
            continue
        m = _FIELD_TYPE.match(line)
        if not m:
            continue
        base = m.group(1)
        if base in PRIMITIVES or len(line.split()) < 2:
            continue
        if base == "Header":
            found.append(("std_msgs/Header", TypeName("std_msgs", "msg", "Header")))
            continue
        tn = TypeName.parse(base, default_package=package)
        spelled = base if "/" in base else tn.short
        found.append((spelled, tn))
    return found


def concatenated_definition(type_name: TypeName | str,
                            search: Sequence[Path] | None = None) -> str:
    """The full ``ros2msg`` schema text of a message type, as rosbag2 writes it.

    The root .msg text, then for every dependency (depth first, each once) a newline, 80 ``=``,
    ``MSG: pkg/Type`` and that type's .msg text.
    """
    tn = TypeName.parse(type_name) if isinstance(type_name, str) else type_name
    if tn.kind != "msg":
        raise ValueError(f"{tn.full} is a {tn.kind}; topics carry messages (pkg/msg/Type)")
    search = prefixes() if search is None else search
    root = read_definition(tn, search)
    parts = [root.rstrip("\n")]
    seen = {tn.short}

    def visit(text: str, package: str) -> None:
        for spelled, dep in field_types(text, package):
            if dep.short in seen:
                continue
            seen.add(dep.short)
            body = read_definition(dep, search)
            parts.append(f"{SEPARATOR}\nMSG: {spelled}\n{body.rstrip(chr(10))}")
            visit(body, dep.package)

    visit(root, tn.package)
    return "\n".join(parts) + "\n"


def type_description_hash(type_name: TypeName | str, search: Sequence[Path] | None = None) -> str:
    """The RIHS01 type hash of a type from the ``<Type>.json`` rosidl installs next to the .msg.

    This is the hash DDS discovery advertises and rosbag2 stores as ``type_description_hash``;
    an empty string when the file is missing (older distributions).
    """
    tn = TypeName.parse(type_name) if isinstance(type_name, str) else type_name
    search = prefixes() if search is None else search
    for prefix in search:
        path = prefix / "share" / tn.package / tn.kind / f"{tn.name}.json"
        if path.is_file():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                return ""
            for entry in data.get("type_hashes", []):
                if entry.get("type_name") == tn.full:
                    return str(entry.get("hash_string", ""))
            return ""
    return ""


def split_concatenated(text: str) -> list[tuple[str, str]]:
    """Split a concatenated definition into (type name, .msg text); the root's name is ``''``."""
    out: list[tuple[str, str]] = []
    name = ""
    lines: list[str] = []
    it: Iterable[str] = text.splitlines()
    pending_header = False
    for line in it:
        if line.strip() == SEPARATOR:
            out.append((name, "\n".join(lines).strip("\n") + "\n"))
            lines = []
            pending_header = True
            continue
        if pending_header and line.startswith("MSG: "):
            name = line[5:].strip()
            pending_header = False
            continue
        lines.append(line)
    out.append((name, "\n".join(lines).strip("\n") + "\n"))
    return out
