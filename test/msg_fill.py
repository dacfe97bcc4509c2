"""Fill any rosidl-generated message with random field values, and compare two messages field by field.

Works from the type information rosidl puts on every message class (``SLOT_TYPES``), so it covers
nested messages, fixed arrays, bounded and unbounded sequences and strings without knowing the
types in advance. Used by the interface round-trip tests and the bag-format tests.
"""
from __future__ import annotations

import importlib
import math
import random
from typing import Any

import numpy as np
from rosidl_parser import definition as d

_INT_RANGES = {
    "int8": (-128, 127), "uint8": (0, 255), "int16": (-2 ** 15, 2 ** 15 - 1), "uint16": (0, 2 ** 16 - 1),
    "int32": (-2 ** 31, 2 ** 31 - 1), "uint32": (0, 2 ** 32 - 1), "int64": (-2 ** 63, 2 ** 63 - 1),
    "uint64": (0, 2 ** 64 - 1),
}


def _msg_class(t: d.NamespacedType) -> type:
    module = importlib.import_module(".".join(t.namespaces))
    return getattr(module, t.name)


def _value(t: Any, rng: random.Random) -> Any:
    if isinstance(t, d.BasicType):
        name = t.typename
        if name in ("float", "double"):
            v = rng.uniform(-1e3, 1e3)
            return float(np.float32(v)) if name == "float" else v
        if name == "boolean":
            return rng.random() < 0.5
        if name in ("octet", "byte"):
            return bytes([rng.randrange(256)])
        if name == "char":
            return rng.randrange(128)
        if name in _INT_RANGES:
            lo, hi = _INT_RANGES[name]
            return rng.randint(lo, hi)
        raise TypeError(f"unhandled basic type {name}")
    if isinstance(t, (d.UnboundedString, d.BoundedString)):
        n = rng.randint(0, 12) if isinstance(t, d.UnboundedString) else rng.randint(0, t.maximum_size)
        return "".join(rng.choice("abcXYZ019 _-") for _ in range(n))
    if isinstance(t, d.NamespacedType):
        return fill(_msg_class(t)(), rng)
    if isinstance(t, d.Array):
        return [_value(t.value_type, rng) for _ in range(t.size)]
    if isinstance(t, d.BoundedSequence):
        return [_value(t.value_type, rng) for _ in range(rng.randint(0, t.maximum_size))]
    if isinstance(t, d.UnboundedSequence):
        return [_value(t.value_type, rng) for _ in range(rng.randint(1, 8))]
    raise TypeError(f"unhandled type {t}")


def fill(msg: Any, rng: random.Random | None = None) -> Any:
    """Set every field of ``msg`` to a random value; returns ``msg``."""
    rng = rng or random.Random(0)
    for name, t in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES, strict=True):
        setattr(msg, name, _value(t, rng))
    return msg


def as_plain(value: Any) -> Any:
    """Message -> nested dict/list of plain Python values (arrays to lists) for comparison."""
    if hasattr(value, "get_fields_and_field_types"):
        return {k: as_plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if isinstance(value, (list, tuple, np.ndarray)) or type(value).__name__ == "array":
        return [as_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Paths at which two plain structures differ (NaN equals NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in a.keys() | b.keys():
            out += differences(a.get(k), b.get(k), f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += differences(x, y, f"{path}[{i}]")
        return out
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]
