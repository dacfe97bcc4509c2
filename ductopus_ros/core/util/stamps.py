"""Time stamps shaped like builtin_interfaces/Time (``.sec``, ``.nanosec``), without importing ROS."""
from __future__ import annotations

from typing import Any


def stamp_to_s(stamp: Any) -> float:
    """Seconds of a stamp: anything with integer ``.sec`` and ``.nanosec`` (a ROS Time message)."""
    return stamp.sec + stamp.nanosec * 1e-9
