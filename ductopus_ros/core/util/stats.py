"""Latency statistics for diagnostics and benchmarks: a ring buffer with percentiles."""
from __future__ import annotations

import numpy as np


class LatencyStats:
    """Ring buffer of latencies (s) with percentiles."""

    def __init__(self, capacity: int = 4096) -> None:
        self._buf = np.zeros(int(capacity))
        self._n = 0
        self._i = 0

    def add(self, value_s: float) -> None:
        self._buf[self._i] = value_s
        self._i = (self._i + 1) % len(self._buf)
        if self._n < len(self._buf):
            self._n += 1

    def __len__(self) -> int:
        return self._n

    def percentiles(self, ps: tuple[float, ...] = (50.0, 90.0, 99.0)) -> tuple[float, ...]:
        if self._n == 0:
            return tuple(float("nan") for _ in ps)
        return tuple(float(x) for x in np.percentile(self._buf[:self._n], ps))

    def max(self) -> float:
        return float(self._buf[:self._n].max()) if self._n else float("nan")

    def clear(self) -> None:
        self._n = 0
        self._i = 0
