"""Process-test harness: run installed executables the way `ros2 run` does and talk to them over DDS.

``ros2 run ductopus_ros <exe>`` execs ``<prefix>/lib/ductopus_ros/<exe>``; :class:`NodeProcess` does
the same with ``--ros-args`` (parameters, parameter files, remaps, namespace), waits with a deadline
until the node is discoverable, keeps its log, and stops it with SIGINT checking a clean exit.
:class:`RosPeer` is the test's own rclpy node spinning in a background thread, with helpers to
wait for messages and call services with deadlines (no fixed sleeps).

DDS stays on this machine: scripts/test and conftest.py set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a run-specific ROS_DOMAIN_ID before anything imports rclpy.
"""
from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

ROOT = Path(__file__).resolve().parents[1]
LIB = Path(os.environ.get("DUCTOPUS_LIB", ROOT / "install" / "ductopus_ros" / "lib" / "ductopus_ros"))
CONFIG = ROOT / "config"
VEHICLE_PARAMS = CONFIG / "ductopus.yaml"


def wait_until(predicate: Callable[[], Any], timeout: float, interval: float = 0.01,
               what: str = "condition") -> Any:
    """Poll ``predicate`` until it returns something truthy; raise TimeoutError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        threading.Event().wait(interval)


class NodeProcess:
    """One installed executable run as its own process."""

    def __init__(self, exe: str, *, name: str | None = None, namespace: str | None = None,
                 params: dict[str, Any] | None = None, params_files: Sequence[str | Path] = (),
                 remaps: dict[str, str] | None = None, args: Sequence[str] = (),
                 ros_args: bool = True, env: dict[str, str] | None = None,
                 log_dir: str | Path | None = None, vehicle_params: bool = True,
                 cwd: str | Path | None = None, prefix: Sequence[str] = ()) -> None:
        """``prefix`` runs the executable under another command, e.g. ``ip netns exec NS env K=V``."""
        self.exe = exe
        self.node_name = name or exe
        # `__ns` remaps must be absolute
        self.namespace = None if not namespace else "/" + namespace.lstrip("/")
        path = LIB / exe
        if not path.is_file():
            raise FileNotFoundError(f"{path} is not installed; run scripts/setup")
        log_dir = Path(log_dir or tempfile.mkdtemp(prefix="ductopus-test-"))
        log_dir.mkdir(parents=True, exist_ok=True)
        cmd = [*prefix, str(path), *args]
        if ros_args:
            cmd.append("--ros-args")
            if name:
                cmd += ["-r", f"__node:={name}"]
            if self.namespace:
                cmd += ["-r", f"__ns:={self.namespace}"]
            files = ([VEHICLE_PARAMS] if vehicle_params else []) + list(params_files)
            for f in files:
                cmd += ["--params-file", str(f)]
            if params:
                # Overrides go into a parameter file of their own, keyed by this node's name and
                # given last: rcl lets a node-specific file entry (`/**/mocap_ingest`) win over `-p`
                # overrides (which count as `/**`), so file-based overrides are the reliable way.
                cmd += ["--params-file", str(self._override_file(params, log_dir))]
            for k, v in (remaps or {}).items():
                cmd += ["-r", f"{k}:={v}"]
        self.cmd = cmd
        self.env = dict(os.environ)
        self.env.update(env or {})
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
        self.log_path = log_dir / f"{self.node_name}-{os.getpid()}-{id(self):x}.log"
        self.cwd = cwd
        self.proc: subprocess.Popen | None = None

    def _override_file(self, params: dict[str, Any], log_dir: Path) -> Path:
        import yaml

        tree: dict[str, Any] = {}
        for key, value in params.items():
            node = tree
            *groups, leaf = key.split(".")
            for g in groups:
                node = node.setdefault(g, {})
            node[leaf] = list(value) if isinstance(value, tuple) else value
        path = log_dir / f"{self.node_name}-{os.getpid()}-{id(self):x}-overrides.yaml"
        path.write_text(yaml.safe_dump({f"/**/{self.node_name}": {"ros__parameters": tree}}))
        return path

    def start(self) -> "NodeProcess":
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=self.env, cwd=self.cwd, start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_discoverable(self, peer: "RosPeer", timeout: float = 20.0) -> "NodeProcess":
        """Wait until the node shows in the ROS graph (name and namespace)."""
        ns = self.namespace or "/"
        if not ns.startswith("/"):
            ns = "/" + ns

        def seen() -> bool:
            if not self.running():
                raise RuntimeError(f"{self.exe} exited with {self.proc.returncode}:\n{self.log()[-4000:]}")
            return (self.node_name, ns) in peer.node.get_node_names_and_namespaces()

        wait_until(seen, timeout, 0.05, f"node {ns.rstrip('/')}/{self.node_name} to be discoverable")
        return self

    def wait_log(self, text: str, timeout: float = 10.0) -> None:
        wait_until(lambda: text in self.log(), timeout, 0.05, f"{text!r} in the log of {self.exe}")

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (what Ctrl-C sends), then wait; SIGKILL if it hangs. Returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(5)
        self._log.close()

    def stop_clean(self, timeout: float = 10.0) -> None:
        """Stop and assert a clean exit (0, or -SIGINT which rclpy may leave after Ctrl-C)."""
        code = self.stop(timeout)
        assert code in (0, -signal.SIGINT, 130), (
            f"{self.exe} exited with {code} on SIGINT:\n{self.log()[-4000:]}")
        assert "Traceback" not in self.log(), f"{self.exe} logged a traceback:\n{self.log()[-4000:]}"

    def __enter__(self) -> "NodeProcess":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        if self.running():
            self.stop()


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
