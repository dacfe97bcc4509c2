"""Test-wide set-up: DDS on localhost with a domain of this run, and the ROS peer fixture."""
from __future__ import annotations

import os
import random

# Before anything imports rclpy: keep DDS on this machine and away from other runs.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(1, 100))
os.environ.pop("ROS_STATIC_PEERS", None)

import pytest  # noqa: E402

from harness import NodeProcess, RosPeer  # noqa: E402


@pytest.fixture
def peer():
    p = RosPeer(f"test_peer_{os.getpid()}")
    yield p
    p.close()


@pytest.fixture
def procs():
    """Node processes started by a test; any still running at the end are stopped."""
    started: list[NodeProcess] = []
    yield started
    for n in started:
        if n.running():
            n.stop()
