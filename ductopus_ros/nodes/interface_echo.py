"""interface_echo: receive each ductopus_interfaces message type and publish it back unchanged.

A contract check between processes: for every message type in ``types`` (default: all of
ductopus_interfaces) it subscribes ``echo/in/<Type>`` and republishes the deserialised message on
``echo/out/<Type>`` (reliable QoS, so a test sees every message). Useful on a real install too:
it proves two hosts agree on the interface definitions.
"""
from __future__ import annotations

import importlib

from rclpy.node import Node

from .. import names
from ..node_util import run

ALL_TYPES = ["AttitudeState", "AttitudeSetpoint", "EsoState", "ActuatorCommand", "SlotState",
             "SlotArray", "MagnetCommand", "BoardStatus"]


class InterfaceEcho(Node):
    def __init__(self) -> None:
        super().__init__("interface_echo")
        types = self.declare_parameter("types", ALL_TYPES).value
        module = importlib.import_module("ductopus_interfaces.msg")
        self.count = 0
        self._pubs = {}
        for t in types:
            cls = getattr(module, t, None)
            if cls is None:
                raise ValueError(f"types: {t!r} is not a ductopus_interfaces message")
            pub = self.create_publisher(cls, f"{names.ECHO_OUT}/{t}", names.QOS_RELIABLE)
            self._pubs[t] = pub
            self.create_subscription(cls, f"{names.ECHO_IN}/{t}",
                                     lambda msg, p=pub: self._echo(p, msg), names.QOS_RELIABLE)
        self.get_logger().info(f"echoing {len(types)} types: {', '.join(types)}")

    def _echo(self, pub, msg) -> None:
        self.count += 1
        pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run(InterfaceEcho, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
