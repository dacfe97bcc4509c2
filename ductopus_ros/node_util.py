"""Small helpers every node shares: parameters from frozen dataclasses, diagnostics, main().

Nodes stay thin: they declare their parameters from a frozen dataclass of ``core`` (with units and
bounds in its field metadata), validate them with :func:`ductopus_ros.core.util.params.from_flat`, and
reject bad run-time changes with the same message.
"""
from __future__ import annotations

import array
import os
import signal
import sys
import threading
from typing import Any, Callable, Mapping, TypeVar

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .core.util import params as P
from .lean_executor import LeanExecutor

T = TypeVar("T")

#: diagnostic_msgs/DiagnosticStatus levels (the message's own constants are bytes)
OK, WARN, ERROR, STALE = 0, 1, 2, 3


def declare_dataclass(node: Node, cls: type[T], prefix: str = "") -> T:
    """Declare one ROS parameter per (nested) field of ``cls`` and return the validated values.

    Defaults come from the dataclass; descriptions carry the unit. Raises ParameterError with the
    key, value and expectation when a value given on the command line or in a parameter file is bad.
    """
    defaults = P.to_flat(cls(), prefix)
    docs = P.describe(cls, prefix)
    for key, default in defaults.items():
        unit, doc = docs[key]
        desc = ParameterDescriptor(description=f"{doc} [{unit}]" if unit else doc)
        if not node.has_parameter(key):
            node.declare_parameter(key, default, desc)
    return read_dataclass(node, cls, prefix)


def read_dataclass(node: Node, cls: type[T], prefix: str = "",
                   overrides: Mapping[str, Any] | None = None) -> T:
    """The current parameter values (plus ``overrides``) as a validated dataclass."""
    flat = {}
    for k in P.to_flat(cls(), prefix):
        value = node.get_parameter(k).value
        flat[k] = list(value) if isinstance(value, array.array) else value
    flat.update(overrides or {})
    stripped = {k[len(prefix):]: v for k, v in flat.items()}
    return P.from_flat(cls, stripped)


def declare_vehicle(node: Node) -> P.VehicleParams:
    """Declare the vehicle parameters (``body.*``, ``rotor.*`` ... of config/ductopus.yaml)."""
    return declare_dataclass(node, P.VehicleParams)


def on_dataclass_change(node: Node, cls: type[T], prefix: str,
                        apply: Callable[[T], None]) -> None:
    """Validate run-time changes of ``cls``'s parameters; apply good ones, reject bad with a reason."""
    keys = set(P.to_flat(cls(), prefix))

    def callback(changes: list) -> SetParametersResult:
        # rclpy hands array parameters over as array.array; the validators take lists
        mine = {p.name: list(p.value) if isinstance(p.value, array.array) else p.value
                for p in changes if p.name in keys}
        if not mine:
            return SetParametersResult(successful=True)
        try:
            value = read_dataclass(node, cls, prefix, overrides=mine)
        except P.ParameterError as exc:
            node.get_logger().warning(f"rejected parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        apply(value)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)


class RobustExecutor(SingleThreadedExecutor):
    """A single-threaded executor whose spin survives a failed message take and stops on a flag.

    rclpy turns a message it cannot convert (or a signal landing inside the conversion) into a
    RuntimeError raised out of spin_once, which would kill the node. Here: during shutdown the spin
    ends cleanly; otherwise the message is dropped, counted and logged and the node keeps running.
    ``stop`` (set by :func:`run_nodes`' signal handler) ends the spin between callbacks.
    """

    def __init__(self, stop: threading.Event | None = None) -> None:
        super().__init__()
        self.take_failures = 0
        self.stop = stop or threading.Event()

    def spin(self) -> None:
        _spin_until_stopped(self, self.spin_once, self.context)


def _spin_until_stopped(ex, spin_once: Callable[..., Any], context: Any) -> None:
    """Spin ``ex`` (a Robust*Executor) until ``ex.stop`` is set or the context shuts down; a
    take rclpy fails on is dropped, counted in ``ex.take_failures`` and logged."""
    while context.ok() and not ex.stop.is_set():
        try:
            spin_once(timeout_sec=0.05)
        except RuntimeError as exc:
            if not context.ok() or ex.stop.is_set():
                break
            ex.take_failures += 1
            for node in ex.get_nodes():
                node.get_logger().error(f"dropped an input rclpy could not take: {exc}",
                                        throttle_duration_sec=2.0)


class RobustEventsExecutor:
    """rclpy's C++ events executor (``rclpy.experimental.EventsExecutor``) behind the
    :class:`RobustExecutor` interface: spin until ``stop`` is set, a failed take is dropped and
    counted. It dispatches from ready events instead of rebuilding a wait set of every
    subscription, timer, service and QoS event handler on each iteration, which is most of a
    Python node's time at a few hundred callbacks per second."""

    def __init__(self, stop: threading.Event, context=None) -> None:
        from rclpy.experimental import EventsExecutor
        self._ex = EventsExecutor(context=context)
        self.stop = stop
        self.take_failures = 0

    def add_node(self, node: Node) -> None:
        self._ex.add_node(node)

    def remove_node(self, node: Node) -> None:
        self._ex.remove_node(node)

    def get_nodes(self) -> list:
        return list(self._ex.get_nodes())

    def shutdown(self, timeout_sec: float | None = None) -> None:
        self._ex.shutdown(timeout_sec)

    def spin(self) -> None:
        _spin_until_stopped(self, self._ex.spin_once, self._ex.context)


def _make_robust_executor(stop: threading.Event):
    """The executor of the robust (control) nodes: :class:`~ductopus_ros.lean_executor.LeanExecutor`
    (a reused wait set; default), or with ``DUCTOPUS_EXECUTOR=single`` rclpy's
    SingleThreadedExecutor (:class:`RobustExecutor`), or ``events`` rclpy's C++ EventsExecutor
    (:class:`RobustEventsExecutor`) when this rclpy has it - for comparisons."""
    choice = os.environ.get("DUCTOPUS_EXECUTOR", "lean")
    if choice == "events":
        try:
            return RobustEventsExecutor(stop)
        except (ImportError, AttributeError) as exc:
            print(f"[WARN] DUCTOPUS_EXECUTOR=events: not available in this rclpy ({exc}); "
                  "using the lean executor", file=sys.stderr)
    elif choice == "single":
        return RobustExecutor(stop)
    elif choice != "lean":
        print(f"[WARN] DUCTOPUS_EXECUTOR={choice!r} unknown (lean | single | events); using lean",
              file=sys.stderr)
    return LeanExecutor(stop)


def freeze_startup_objects() -> None:
    """Move everything allocated so far (modules, rclpy, numpy, the node) out of the garbage
    collector's reach.

    A full (generation 2) collection walks every tracked object: ~37 000 in a node process,
    18-26 ms here, holding the GIL - long enough for a 120 Hz mocap stream to miss the 25 ms
    stale-state limit when it lands in the sim, mocap_ingest or the controller (seen as a 29 ms
    gap in a demo flight). Frozen objects are never collected (they live as long as the process
    anyway), so later collections only walk what was allocated since.
    """
    import gc

    gc.collect()
    gc.freeze()


class _StartupFailed(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def run(node_factory: Callable[[], Node], args: list[str] | None = None,
        robust: bool = False, startup_errors: tuple[type[Exception], ...] = ()) -> int:
    """The main() of every node: init, build the node, spin, clean shutdown on Ctrl-C / SIGTERM.

    A bad parameter at start-up (ParameterError), or one of ``startup_errors`` raised while the
    node is built (e.g. an unreadable bag), prints the message and exits with status 2.
    """
    return run_nodes([node_factory], args, robust, startup_errors)


def run_nodes(node_factories: list[Callable[[], Node]], args: list[str] | None = None,
              robust: bool = False, startup_errors: tuple[type[Exception], ...] = ()) -> int:
    """Several nodes in one process under one executor (as a component container hosts them).

    ``robust`` (the control nodes, which publish from callbacks at 200-500 Hz): rclpy's own signal
    handling is off, because its handler shuts the context down from another thread while the
    main thread may be inside a publish or take (seen as SIGSEGV or "Unable to convert call
    argument" exits on SIGINT under load); SIGINT/SIGTERM only set a flag and the
    :class:`RobustExecutor` returns between callbacks. Otherwise rclpy's standard handling is
    used (SIGINT raises KeyboardInterrupt out of spin; SIGTERM shuts the context down).
    """
    stop = threading.Event()
    if robust:
        rclpy.init(args=args if args is not None else sys.argv,
                   signal_handler_options=SignalHandlerOptions.NO)
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    else:
        rclpy.init(args=args if args is not None else sys.argv)
        signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    nodes: list[Node] = []
    code = 0
    executor = _make_robust_executor(stop) if robust else None
    try:
        for factory in node_factories:
            try:
                nodes.append(factory())
            except startup_errors as exc:
                print(f"[ERROR] {exc}", file=sys.stderr)
                raise _StartupFailed(2) from exc
        if executor is None:
            # rclpy's signal handling (KeyboardInterrupt out of the spin) with the lean executor
            executor = LeanExecutor(stop) if os.environ.get("DUCTOPUS_EXECUTOR", "lean") == "lean" \
                else SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        freeze_startup_objects()
        if not isinstance(executor, LeanExecutor) and robust and nodes:
            kind = ("rclpy EventsExecutor" if isinstance(executor, RobustEventsExecutor)
                    else "rclpy SingleThreadedExecutor")
            nodes[0].get_logger().info(f"executor: {kind} (DUCTOPUS_EXECUTOR)")
        executor.spin()
    except P.ParameterError as exc:
        print(f"[ERROR] bad parameter: {exc}", file=sys.stderr)
        code = 2
    except _StartupFailed as exc:
        code = exc.code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
    return code


def diagnostic_status(node: Node, level: int | bytes, message: str, values: Mapping[str, Any],
                      name: str | None = None) -> Any:
    """A diagnostic_msgs/DiagnosticStatus named ``<node fqn>`` (or ``name``) with key/values.

    level: 0..3 (OK, WARN, ERROR, STALE) or the message's own constants, which are bytes
    (``DiagnosticStatus.WARN == b'\\x01'``).
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    return DiagnosticStatus(
        level=level if isinstance(level, bytes) else bytes([level]),
        name=name or node.get_fully_qualified_name(), message=message,
        hardware_id="ductopus",
        values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


def publish_diagnostics(node: Node, publisher: Any, statuses: list) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = statuses
    publisher.publish(msg)
