"""composed: several ductopus nodes in ONE process under one executor (a component container).

    python -m ductopus_ros.tools.composed mocap_ingest attitude_controller actuator_allocator \\
        mavlink_bridge -- --ros-args --params-file ...

The same node classes as the separate executables (``ductopus_ros.nodes.*``), constructed in one
process and spun by one single-threaded executor, as ``rclcpp_components`` containers do for C++
nodes: messages between them still go through the middleware, but no process boundary, no extra
Python interpreters, one GIL. Used by ``ductopus_ros.bench.pipeline`` to compare with the
separate-process graph. ``--ros-args`` apply to every node (use node-specific parameter files).
"""
from __future__ import annotations

import importlib
import sys
from typing import Sequence

NODE_CLASSES = {
    "mocap_ingest": ("ductopus_ros.nodes.mocap_ingest", "MocapIngest"),
    "attitude_controller": ("ductopus_ros.nodes.attitude_controller", "AttitudeControllerNode"),
    "actuator_allocator": ("ductopus_ros.nodes.actuator_allocator", "ActuatorAllocatorNode"),
    "mavlink_bridge": ("ductopus_ros.nodes.mavlink_bridge", "MavlinkBridge"),
    "slot_manager": ("ductopus_ros.nodes.slot_manager", "SlotManagerNode"),
}


def main(argv: Sequence[str] | None = None) -> int:
    from ..node_util import run_nodes

    args = list(sys.argv if argv is None else argv)
    split = args.index("--") if "--" in args else len(args)
    wanted = args[1:split]
    unknown = [w for w in wanted if w not in NODE_CLASSES]
    if not wanted or unknown:
        print(f"[composed] give node names from {', '.join(NODE_CLASSES)}; unknown: {unknown}",
              file=sys.stderr)
        return 2
    factories = [getattr(importlib.import_module(NODE_CLASSES[n][0]), NODE_CLASSES[n][1])
                 for n in wanted]
    # node_util.run_nodes: one single-threaded (robust) executor for all of them; the controller
    # keeps its own control thread and mocap_ingest its socket thread; more executor threads only
    # fight over the one GIL (a multi-threaded executor measured p99 110-340 ms here).
    return run_nodes(factories, [args[0], *args[split + 1:]])


if __name__ == "__main__":
    sys.exit(main())
