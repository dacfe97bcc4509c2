"""Process-test harness: run installed executables the way `ros2 run` does and talk to them over DDS.

:class:`NodeProcess` is the package's one launcher (``ductopus_ros.tools.launcher``: ``--ros-args``
with parameters, parameter files, remaps and namespace, its log, SIGINT with a clean-exit check)
with the tests' defaults (the vehicle parameter file first, a log in a temporary folder) and
test-only conveniences: wait with a deadline until the node is discoverable, assert a clean stop,
SIGKILL. :class:`RosPeer` is the test's own rclpy node spinning in a background thread, with
helpers to wait for messages and call services with deadlines (no fixed sleeps).

DDS stays on this machine: scripts/test and conftest.py set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a run-specific ROS_DOMAIN_ID before anything imports rclpy.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from ductopus_ros.tools import launcher
from ductopus_ros.tools.launcher import CLEAN_EXITS, wait_until

ROOT = Path(__file__).resolve().parents[1]
LIB = launcher.lib_dir()
CONFIG = ROOT / "config"
VEHICLE_PARAMS = CONFIG / "ductopus.yaml"

__all__ = ["CONFIG", "LIB", "ROOT", "VEHICLE_PARAMS", "Collector", "NodeProcess", "RosPeer",
           "start_nodes", "wait_until"]


class NodeProcess(launcher.NodeProcess):
    """The launcher with the tests' defaults and waits (see the module docstring)."""

    def __init__(self, exe: str, *, params_files: Sequence[str | Path] = (),
                 vehicle_params: bool = True, **kwargs: Any) -> None:
        """``vehicle_params`` puts config/ductopus.yaml before ``params_files``; every other
        argument is :class:`ductopus_ros.tools.launcher.NodeProcess`'s."""
        files = ([VEHICLE_PARAMS] if vehicle_params else []) + list(params_files)
        super().__init__(exe, params_files=files, **kwargs)

    def wait_discoverable(self, peer: "RosPeer", timeout: float = 20.0) -> "NodeProcess":
        """Wait until the node shows in the ROS graph (name and namespace)."""
        ns = self.namespace or "/"

        def seen() -> bool:
            if not self.running():
                raise RuntimeError(f"{self.exe} exited with {self.returncode}:\n{self.log()[-4000:]}")
            return (self.name, ns) in peer.node.get_node_names_and_namespaces()

        wait_until(seen, timeout, 0.05, f"node {ns.rstrip('/')}/{self.name} to be discoverable")
        return self

    def kill9(self) -> None:
        assert self.popen is not None
        self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(5)
        self._log.close()

    def stop_clean(self, timeout: float = 10.0) -> None:
        """Stop and assert a clean exit (0, or -SIGINT which rclpy may leave after Ctrl-C)."""
        code = self.stop(timeout)
        assert code in CLEAN_EXITS, (
            f"{self.exe} exited with {code} on SIGINT:\n{self.log()[-4000:]}")
        assert "Traceback" not in self.log(), f"{self.exe} logged a traceback:\n{self.log()[-4000:]}"


class StateSource:
    """A level, valid AttitudeState stream (the mocap stand-in) from a process of its own,
    ``test/state_source.py``: the test process's own threads and subscriptions can hold up a
    stream published from it for longer than the controller's 3-frame stale limit.

    It streams once ``min_subscribers`` subscriptions of ``state`` have matched its publisher
    (``start()`` returns after the first state). ``stamps`` holds ``(sec, nanosec)`` of every state
    sent, ``last_publish`` the CLOCK_MONOTONIC
    time of the newest, both read from the source's output."""

    def __init__(self, rate_hz: float = 120.0, stamp_age_s: float = 0.0, msg_age_s: float = 0.0,
                 yaw_rad: float = 0.0, setpoint_thrust: float | None = None,
                 min_subscribers: int = 1) -> None:
        self.cmd = [sys.executable, str(ROOT / "test" / "state_source.py"), "--rate", str(rate_hz),
                    "--stamp-age", str(stamp_age_s), "--msg-age", str(msg_age_s),
                    "--yaw", str(yaw_rad), "--min-subscribers", str(min_subscribers)]
        if setpoint_thrust is not None:
            self.cmd += ["--setpoint-thrust", str(setpoint_thrust)]
        self.stamps: list[tuple[int, int]] = []
        self.last_publish = 0.0
        self.popen: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None

    #: sources still running: the ``procs`` fixture stops them when a test ends (also on failure)
    live: "set[StateSource]" = set()

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def start(self) -> "StateSource":
        StateSource.live.add(self)
        self.popen = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, text=True,
                                      env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        wait_until(lambda: self.stamps, 30.0, what="the state source's first state")
        return self

    def _read(self) -> None:
        assert self.popen is not None and self.popen.stdout is not None
        for line in self.popen.stdout:
            sec, nsec, mono = line.split()
            self.stamps.append((int(sec), int(nsec)))
            self.last_publish = float(mono)

    def count(self) -> int:
        return len(self.stamps)

    def stop(self) -> None:
        if self.popen is None:
            return
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(5.0)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5.0)
        if self._reader is not None:
            self._reader.join(2.0)
        self.popen = None
        StateSource.live.discard(self)


class RosPeer:
    """The test's own node, spun by a background executor thread."""

    def __init__(self, name: str = "test_peer", namespace: str = "") -> None:
        import rclpy

        from ductopus_ros.lean_executor import LeanExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        # Single-threaded on purpose: rclpy's MultiThreadedExecutor intermittently fell to ~10 %
        # of a 120 Hz best-effort stream here (a separate subscriber process saw all of it),
        # which made waits on streams time out at random. The test's main thread never spins:
        # it polls what the callbacks collected, and service calls wait on their futures.
        # The nodes' own lean executor: the peer collects several 100-300 Hz streams and
        # publishes others next to the graph it tests, on the same two cores.
        self.executor = LeanExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shutdown races end the spin; nothing to report
            pass

    def collect(self, msg_type: Any, topic: str, qos: Any, raw: bool = False) -> "Collector":
        return Collector(self, msg_type, topic, qos, raw)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        """Call a service with a deadline; raises TimeoutError if unavailable or unanswered."""
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name} not available after {timeout} s")
            future = client.call_async(request)
            wait_until(future.done, timeout, 0.005, f"a reply from {name}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)
        self._thread.join(timeout=5)


class Collector:
    """Keeps every message of a topic with its receive time (time.monotonic())."""

    def __init__(self, peer: RosPeer, msg_type: Any, topic: str, qos: Any, raw: bool) -> None:
        self.messages: list[Any] = []
        self.times: list[float] = []
        self._lock = threading.Lock()
        self.sub = peer.node.create_subscription(msg_type, topic, self._on, qos, raw=raw)

    def _on(self, msg: Any) -> None:
        with self._lock:
            self.messages.append(msg)
            self.times.append(time.monotonic())

    def __len__(self) -> int:
        return len(self.messages)

    def last(self) -> Any:
        with self._lock:
            return self.messages[-1] if self.messages else None

    def clear(self) -> None:
        with self._lock:
            self.messages.clear()
            self.times.clear()

    def wait_count(self, n: int, timeout: float = 10.0) -> list[Any]:
        wait_until(lambda: len(self.messages) >= n, timeout, 0.005,
                   f"{n} messages on {self.sub.topic_name} (have {len(self.messages)})")
        with self._lock:
            return list(self.messages)

    def wait_for(self, predicate: Callable[[Any], bool], timeout: float = 10.0,
                 what: str = "a matching message") -> Any:
        """The first message (oldest first) that satisfies ``predicate``, waiting up to
        ``timeout``. Each poll looks only at the messages that came since the previous one: a
        rescan of every message every 5 ms starved the peer's own executor on long streams."""
        scanned = 0

        def find() -> Any:
            nonlocal scanned
            with self._lock:
                new = self.messages[scanned:]
            for m in new:
                if predicate(m):
                    return m
            scanned += len(new)
            return None

        return wait_until(find, timeout, 0.005, f"{what} on {self.sub.topic_name}")


def start_nodes(peer: RosPeer, nodes: Iterable[NodeProcess], timeout: float = 30.0) -> list[NodeProcess]:
    started = [n.start() for n in nodes]
    for n in started:
        n.wait_discoverable(peer, timeout)
    return started
