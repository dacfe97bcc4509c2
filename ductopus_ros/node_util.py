"""Small helpers every node shares: parameters from frozen dataclasses, diagnostics, main().

Nodes stay thin: they declare their parameters from a frozen dataclass of ``core`` (with units and
bounds in its field metadata), validate them with :func:`ductopus_ros.core.params.from_flat`, and
reject bad run-time changes with the same message.
"""
from __future__ import annotations

import array
import signal
import sys
from typing import Any, Callable, Mapping, TypeVar

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from .core import params as P

T = TypeVar("T")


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


def run(node_factory: Callable[[], Node], executor_factory: Callable[[], Any] | None = None,
        args: list[str] | None = None) -> int:
    """The boilerplate main(): init, build the node, spin, clean shutdown on Ctrl-C / SIGTERM.

    A bad parameter at start-up (ParameterError) prints the message and exits with status 2.
    """
    return run_nodes([node_factory], executor_factory, args)


def run_nodes(node_factories: list[Callable[[], Node]],
              executor_factory: Callable[[], Any] | None = None,
              args: list[str] | None = None) -> int:
    """Several nodes in one process under one executor (as a component container hosts them)."""
    rclpy.init(args=args if args is not None else sys.argv)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    nodes: list[Node] = []
    code = 0
    try:
        for factory in node_factories:
            nodes.append(factory())
        executor = executor_factory() if executor_factory else SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except P.ParameterError as exc:
        print(f"[ERROR] bad parameter: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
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
        level=level if isinstance(level, bytes) else bytes([level]), name=name or node.get_fully_qualified_name(), message=message,
        hardware_id="ductopus",
        values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


def publish_diagnostics(node: Node, publisher: Any, statuses: list) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = statuses
    publisher.publish(msg)
