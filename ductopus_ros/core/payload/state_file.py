"""The crash-safe slot state file: where it lives, writing it atomically, reading it back.

Owns the JSON format (version :data:`STATE_FILE_VERSION`): :func:`save_state` rewrites it with
temp file + fsync + rename on every change; :func:`load_state` reads it at start-up and refuses
(:class:`StateFileError`, with the reason) a file that is unreadable, malformed, of another
version or older than the age limit; :func:`default_state_file` names it per node. The records
it holds are :class:`~.slot_state.SlotRecord`, which :mod:`.adoption` takes as one source.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

from .slot_state import SlotRecord

STATE_FILE_VERSION = 1
#: a file stamped further ahead of the wall clock than this (a clock jump, a file from another
#: machine) has no trustworthy age: it is refused like an old one
FUTURE_TOLERANCE_S = 5.0


def default_state_file(node_name: str, namespace: str = "/") -> Path:
    """``$ROS_HOME/ductopus/<ns>_<node>_slots.json`` (ROS_HOME defaults to ~/.ros)."""
    home = Path(os.environ.get("ROS_HOME") or Path.home() / ".ros")
    stem = (namespace.strip("/").replace("/", "_") + "_" if namespace.strip("/") else "") + node_name
    return home / "ductopus" / f"{stem}_slots.json"


def save_state(path: Path, records: Sequence[SlotRecord], wall_time_s: float) -> None:
    """Write the slot records atomically (temp file + fsync + rename): a crash leaves either the
    old or the new file, never a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    def num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    doc = {"version": STATE_FILE_VERSION, "written_unix_s": wall_time_s,
           "slots": [{"slot": r.slot, "on": r.on, "load": int(r.load),
                      "declared_mass_kg": num(r.declared_mass_kg),
                      "estimated_mass_kg": num(r.estimated_mass_kg),
                      "paired_slot": r.paired_slot} for r in records]}
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


class StateFileError(ValueError):
    """The state file exists but cannot be used; the message says why."""


def load_state(path: Path, wall_time_s: float, max_age_s: float, count: int) -> list[SlotRecord] | None:
    """Read a state file; None if absent. Raises StateFileError (never anything else) if it is
    unreadable, not UTF-8, malformed, old, or stamped in the future."""
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f"cannot read {path}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise StateFileError(f"{path} is not UTF-8 text (byte {exc.start}); ignored") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise StateFileError(
            f"{path} is not valid JSON ({exc.msg} at char {exc.pos}); ignored") from exc
    if not isinstance(doc, Mapping) or doc.get("version") != STATE_FILE_VERSION:
        raise StateFileError(f"{path}: expected a version {STATE_FILE_VERSION} slot state; ignored")
    written = doc.get("written_unix_s")
    if isinstance(written, bool) or not isinstance(written, (int, float)) \
            or not math.isfinite(written):
        raise StateFileError(f"{path}: no finite written_unix_s ({written!r}); ignored")
    age = wall_time_s - float(written)
    if not age <= max_age_s:
        raise StateFileError(f"{path} is {age:.0f} s old (limit {max_age_s:.0f} s); ignored")
    if age < -FUTURE_TOLERANCE_S:
        raise StateFileError(f"{path} is stamped {-age:.0f} s in the future (clock jump?); "
                             "its age is unknown; ignored")
    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    out = []
    try:
        for e in doc["slots"]:
            k = int(e["slot"])
            if not 1 <= k <= count:
                raise StateFileError(f"{path}: slot {k} out of range 1..{count}; ignored")
            out.append(SlotRecord(
                slot=k, on=bool(e["on"]), load=int(e.get("load", 0)),
                declared_mass_kg=num(e.get("declared_mass_kg")),
                estimated_mass_kg=num(e.get("estimated_mass_kg")),
                paired_slot=int(e.get("paired_slot") or 0)))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, StateFileError):
            raise
        raise StateFileError(f"{path}: malformed slot entry ({exc}); ignored") from exc
    return out


def records_from_arrays(slot: Sequence[int], on: Sequence[bool], load: Sequence[int],
                        declared: Sequence[float], estimated: Sequence[float],
                        paired: Sequence[int]) -> list[SlotRecord]:
    """SlotRecords from per-slot columns (the node converts a SlotArray with this)."""
    return [SlotRecord(int(k), bool(o), int(ld), float(dm), float(em), int(p))
            for k, o, ld, dm, em, p in zip(slot, on, load, declared, estimated, paired,
                                                   strict=False)]
