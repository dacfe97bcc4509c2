"""Test-wide set-up: DDS on localhost with a domain of this run, the ROS peer fixture, and the
two groups of tests, as pytest markers applied here to every collected test:

* ``process``: the test starts ROS node processes (seconds to minutes each, timing-sensitive on a
  loaded machine). A test is ``process`` when
    1. it is marked so itself (``@pytest.mark.process`` / ``pytestmark``), e.g. test_netns.py,
       whose nodes run in network namespaces under its own ``two_hosts`` fixture; or
    2. its module is named ``test_*_process.py``; or
    3. it uses the ``peer`` or ``procs`` fixture below (directly or through another fixture):
       the ROS peer talks to node processes, ``procs`` stops the ones the test started.
* ``unit``: every other test (ROS-free cores, codecs, message types in this process, the CLI
  tools, lint), the whole group in about a minute. A ``unit`` test that starts a process
  with the launcher (``NodeProcess.start``, the harness's and the demo graph's) fails: it
  belongs in ``process``.

    scripts/test -m unit       # the fast group
    scripts/test -m process    # the node-process tests
    scripts/test               # everything
"""
from __future__ import annotations

import os
import random

# Before anything imports rclpy: keep DDS on this machine and away from other runs.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(1, 100))
os.environ.pop("ROS_STATIC_PEERS", None)

import pytest  # noqa: E402

from ductopus_ros.tools import launcher  # noqa: E402
from harness import NodeProcess, RosPeer, StateSource  # noqa: E402


@pytest.fixture
def peer():
    p = RosPeer(f"test_peer_{os.getpid()}")
    yield p
    p.close()


@pytest.fixture
def procs():
    """Node processes started by a test; any still running at the end are stopped (and any state
    source, harness.StateSource, the test left running)."""
    started: list[NodeProcess] = []
    yield started
    for n in started:
        if n.running():
            n.stop()
    for source in list(StateSource.live):
        source.stop()


PROCESS_FIXTURES = ("peer", "procs")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "process: starts ROS node processes (see test/conftest.py)")
    config.addinivalue_line("markers", "unit: starts no node process, fast (see test/conftest.py)")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark each test ``process`` or ``unit`` by the rule in this module's docstring."""
    for item in items:
        if item.get_closest_marker("process") or item.get_closest_marker("unit"):
            continue
        module = item.path.name
        uses = getattr(item, "fixturenames", ())
        if (module.startswith("test_") and module.endswith("_process.py")) \
                or any(f in uses for f in PROCESS_FIXTURES):
            item.add_marker(pytest.mark.process)
        else:
            item.add_marker(pytest.mark.unit)


@pytest.fixture(autouse=True)
def _unit_tests_start_no_nodes(request, monkeypatch):
    """Hold ``unit`` tests to their word: starting a node process there is an error."""
    if request.node.get_closest_marker("unit") and not request.node.get_closest_marker("process"):
        def refuse(self, *args, **kwargs):
            raise RuntimeError(f"a unit test started the node process {self.exe!r}: it is a process "
                               "test (use the procs fixture, or mark it process; test/conftest.py)")
        monkeypatch.setattr(launcher.NodeProcess, "start", refuse)
    yield
