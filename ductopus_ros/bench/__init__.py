"""The project's benchmarks: one module each, run as ``python -m ductopus_ros.bench.<name>``.

``scripts/bench`` (``python -m ductopus_ros.bench``, :mod:`.__main__`) runs every module here (or
the named ones) one after the other and writes the figures to ``output/bench/results.md`` (each
one's full output to ``output/bench/<name>.log``); ``--publish`` also writes the results page
``docs/benchmark-results.md``. Benchmarks are not tests: they print figures measured on this
machine (percentiles, ratios, CPU shares); the documentation links the results page rather than
copying figures.

* ``control``  LADRC vs the PID baseline on the roll-axis model; ``--graph``: controller latency
* ``first_setup``  ``scripts/setup`` on a fresh clone of HEAD, timed (goal <= 90 s)
* ``graph``    the demo graph on a 2-core budget: CPU per process and per message, latency
* ``mavlink``  the MAVLink bridge: command latency and sustained frame rate
* ``mocap``    mocap_ingest: ingest latency and CPU share at high mocap rates
* ``paper``    the paper's flight in the ROS-free core closed loop, LADRC vs PID
* ``pipeline`` mocap frame -> MAVLink actuator frame through all the processes
* ``record``   bag_record under many topics at a high rate, zero loss checked by sequence
* ``sim``      real-time factors of the core simulator and of the ROS graph in lockstep
* ``slots``    the slot manager's attached-load estimation, ROS-free

They run from a source tree (a checkout, or the symlink install scripts/setup makes): they read
``config/``, start the executables in ``install/`` and drive node processes with the process
tests' harness (``test/harness.py``, see :func:`node_harness`).
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]
"""The source tree these modules belong to (the symlink install resolves to it)."""


def node_harness() -> ModuleType:
    """``test/harness.py`` (NodeProcess, RosPeer, wait_until, CONFIG), imported as ``harness``.

    The harness lives with the tests, which are not installed, so it is loaded from its file in
    the source tree; a harness that is already imported (under pytest) is the one returned.
    """
    if "harness" in sys.modules:
        return sys.modules["harness"]
    path = ROOT / "test" / "harness.py"
    spec = importlib.util.spec_from_file_location("harness", path)
    if spec is None or spec.loader is None or not path.is_file():
        raise ImportError(f"the benchmarks' node harness {path} is missing: run from a source tree")
    module = importlib.util.module_from_spec(spec)
    sys.modules["harness"] = module
    spec.loader.exec_module(module)
    return module
