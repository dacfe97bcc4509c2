"""The one process launcher: an installed executable run as its own process, as ``ros2 run`` does.

``ros2 run ductopus_ros <exe>`` execs ``<prefix>/lib/ductopus_ros/<exe>``; :class:`NodeProcess`
does the same with ``--ros-args`` (node name, namespace, parameter files, overrides, remaps), an
environment of its own, its output in a log file, optionally a CPU priority (nice, with CFS
autogrouping the session's group nice, or SCHED_RR), and stops it with SIGINT (what Ctrl-C sends),
then SIGKILL if it hangs. The demo graph (``tools/demo_graph.py``), the benchmarks
(``bench/``) and the process tests (``test/harness.py``, a thin subclass with test-only waits)
all start their processes with it. ROS-side but without rclpy: nothing here talks DDS.
"""
from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

ROOT = Path(__file__).resolve().parents[2]

#: exit codes of a clean stop: 0, or -SIGINT / 130 which rclpy may leave after Ctrl-C
CLEAN_EXITS = (0, -signal.SIGINT, 130)


def lib_dir() -> Path:
    """Where the installed executables are (what ``ros2 run`` execs); ``DUCTOPUS_LIB`` overrides."""
    env = os.environ.get("DUCTOPUS_LIB")
    if env:
        return Path(env)
    return ROOT / "install" / "ductopus_ros" / "lib" / "ductopus_ros"


def executable(exe: str) -> Path:
    """The installed executable ``exe``; FileNotFoundError when it is not installed."""
    path = lib_dir() / exe
    if not path.is_file():
        raise FileNotFoundError(f"{path} is not installed; run scripts/setup")
    return path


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


def write_overrides(path: Path, node_name: str, params: Mapping[str, Any],
                    header: str = "") -> Path:
    """Parameter overrides (dotted keys) as a parameter file keyed ``/**/<node_name>``.

    Overrides go into a parameter file of their own, keyed by the node's name and given last: rcl
    lets a node-specific file entry (``/**/mocap_ingest``) win over ``/**`` entries and over
    ``-p`` overrides (which count as ``/**``), so file-based overrides are the reliable way.
    """
    import yaml

    tree: dict[str, Any] = {}
    for key, value in params.items():
        node = tree
        *groups, leaf = key.split(".")
        for g in groups:
            node = node.setdefault(g, {})
        node[leaf] = list(value) if isinstance(value, tuple) else value
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + yaml.safe_dump({f"/**/{node_name}": {"ros__parameters": tree}},
                                            sort_keys=False))
    return path


def ros_arguments(*, name: str | None = None, namespace: str | None = None,
                  params_files: Sequence[str | Path] = (), remaps: Mapping[str, str] | None = None
                  ) -> list[str]:
    """``--ros-args`` for a node name, a namespace, parameter files (in order) and remaps; an
    empty list when there is nothing to say."""
    args: list[str] = []
    if name:
        args += ["-r", f"__node:={name}"]
    if namespace:
        args += ["-r", f"__ns:=/{namespace.lstrip('/')}"]   # `__ns` remaps must be absolute
    for f in params_files:
        args += ["--params-file", str(f)]
    for a, b in (remaps or {}).items():
        args += ["-r", f"{a}:={b}"]
    return ["--ros-args", *args] if args else []


def _priority(nice: int, rt_priority: int) -> Callable[[], None] | None:
    """The child's pre-exec priority set-up: SCHED_RR when asked and permitted, else nice."""
    if not nice and not rt_priority:
        return None

    def prio() -> None:
        if rt_priority:
            try:
                os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(rt_priority))
            except (OSError, AttributeError):
                pass   # not permitted: fall back to nice below
        # Runs in the child after setsid(): with CFS autogrouping (Linux default) a new
        # session is a scheduling group of its own, so the group's nice is what counts.
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, nice)
                with open("/proc/self/autogroup", "w") as f:
                    f.write(str(nice))
            except OSError:
                pass   # not permitted / no autogroups: run at normal priority

    return prio


class NodeProcess:
    """One installed executable (or, with ``cmd``, any command) run as its own process."""

    def __init__(self, exe: str, *, name: str | None = None, namespace: str | None = None,
                 params: Mapping[str, Any] | None = None, params_files: Sequence[str | Path] = (),
                 remaps: Mapping[str, str] | None = None, args: Sequence[str] = (),
                 ros_args: bool = True, cmd: Sequence[str] | None = None,
                 env: Mapping[str, str] | None = None, base_env: Mapping[str, str] | None = None,
                 log_dir: str | Path | None = None, log_path: str | Path | None = None,
                 overrides_path: str | Path | None = None, overrides_header: str = "",
                 cwd: str | Path | None = None, prefix: Sequence[str] = (), nice: int = 0,
                 rt_priority: int = 0, new_session: bool = True, stop_timeout: float = 10.0
                 ) -> None:
        """``exe`` is run from :func:`lib_dir` with ``args``, then ``--ros-args`` (unless
        ``ros_args`` is false): ``name`` (a ``__node`` remap), ``namespace``, ``params_files`` in
        order, ``params`` as a last, node-specific override file (``overrides_path``, by default
        next to the log), ``remaps``. ``cmd`` replaces all of that with a command line of its
        own (``exe`` then only names the process). ``prefix`` runs it under another command, e.g.
        ``ip netns exec NS env K=V``. The environment is ``base_env`` (default: this process's)
        updated with ``env``. Output goes to ``log_path`` (default: a unique file in ``log_dir``,
        a temporary folder when none). ``nice`` / ``rt_priority`` (SCHED_RR, 1..99) are applied
        in the child when permitted, silently skipped when not; ``new_session`` (default) puts it
        in a session of its own (its own CFS autogroup; Ctrl-C in a terminal does not reach it).
        """
        self.exe = exe
        self.name = name or exe
        self.namespace = None if not namespace else "/" + namespace.lstrip("/")
        if log_path is None:
            folder = Path(log_dir or tempfile.mkdtemp(prefix="ductopus-"))
            log_path = folder / f"{self.name}-{os.getpid()}-{id(self):x}.log"
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        if cmd is None:
            cmd = [str(executable(exe)), *args]
            if ros_args:
                files = list(params_files)
                if params:
                    where = Path(overrides_path) if overrides_path else self.log_path.with_name(
                        self.log_path.stem + "-overrides.yaml")
                    files.append(write_overrides(where, self.name, params, overrides_header))
                cmd += ros_arguments(name=name, namespace=self.namespace, params_files=files,
                                     remaps=remaps)
        self.cmd = [*prefix, *cmd]
        self.env = dict(os.environ if base_env is None else base_env)
        self.env.update(env or {})
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
        self.cwd = cwd
        self.nice = nice
        self.rt_priority = rt_priority
        self.new_session = new_session
        self.stop_timeout = stop_timeout
        self.popen: subprocess.Popen | None = None
        self.exit_code: int | None = None

    # --- life cycle --------------------------------------------------------------------------
    def start(self) -> "NodeProcess":
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                      env=self.env, cwd=self.cwd,
                                      start_new_session=self.new_session,
                                      preexec_fn=_priority(self.nice, self.rt_priority))
        return self

    @property
    def pid(self) -> int:
        assert self.popen is not None
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """The exit status once it has exited (negative: killed by that signal), else None."""
        return None if self.popen is None else self.popen.poll()

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def stop(self, timeout: float | None = None) -> int:
        """SIGINT (what Ctrl-C sends), then wait ``timeout`` (default ``stop_timeout``); SIGKILL
        if it hangs (exit code then -9). Returns the exit code."""
        if self.popen is None:
            return 0
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(self.stop_timeout if timeout is None else timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        self._log.close()
        self.exit_code = self.popen.returncode
        return self.exit_code

    def clean(self) -> bool:
        """Stopped with a clean exit code and no Python traceback in the log."""
        return self.exit_code in CLEAN_EXITS and "Traceback" not in self.log()

    # --- the log -----------------------------------------------------------------------------
    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_log(self, text: str, timeout: float = 10.0) -> None:
        """Wait until ``text`` shows in the log; TimeoutError after ``timeout``."""
        wait_until(lambda: text in self.log(), timeout, 0.05, f"{text!r} in the log of {self.exe}")

    def __enter__(self) -> "NodeProcess":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        if self.running():
            self.stop()
