"""scenario_runner: fly a scenario file against a running ductopus graph, then score it.

    scenario_runner config/scenarios/paper_flight.yaml -o out/metrics.json --table out/results.txt
    scenario_runner paper_flight            # a name looks in the package's config/scenarios/

It is an ordinary client of the graph — topics and services only, names from ``names.py`` — so it
works against the sim and (with the sim-only steps left out) against the real vehicle. It acts as
the pilot with the remote and as the person handing loads (paper Sec. VI-B):

- publishes ``control/setpoint`` at the scenario's rate (attitude reference; thrust by the
  controller's altitude hold, by its own altitude loop, or fixed), and ``scenario/event`` markers
  (JSON in std_msgs/String) that the bag records and plot_bag labels;
- calls ``control/arm``, ``slots/set`` (with the slot manager's ``suggested_slot`` when the file
  says ``suggested``), ``sim/attach_load``, ``slots/release_all``;
- records ``state`` (or ``sim/true_state`` when the sim publishes the truth), ``actuators/command``,
  ``slots/state``, ``sim/loads`` and ``control/eso`` and computes the metrics of
  :mod:`ductopus_ros.core.offline.metrics` (per stage and axis tracking error, per attach deviation,
  recovery, vane authority, estimated vs true mass).

Progress is printed per step and stage; the results table at the end. Exit status: 0 when the
scenario passed its criteria, 1 when it failed, 2 for a bad scenario file or a graph that is not
there.

This module is the command line; the pieces: ``scenario_client.py`` (the ROS client: streams,
setpoint, services), ``scenario_flight.py`` (the step executor), ``scenario_results.py`` (scoring
and the output files).
"""
from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from ..core.offline import scenario as S
from ..core.util.params import ParameterError, default_config_dir, load_vehicle
from . import scenario_results as R
from .scenario_client import Runner
from .scenario_flight import Flight


def resolve_scenario(arg: str) -> Path:
    """A path, or a bare name looked up in config/scenarios/ of the source tree or install."""
    p = Path(arg)
    if p.is_file():
        return p
    cfg = default_config_dir()
    if cfg is not None:
        for cand in (cfg / "scenarios" / arg, cfg / "scenarios" / f"{arg}.yaml"):
            if cand.is_file():
                return cand
    return p


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args

    from ..lean_executor import LeanExecutor

    args_all = list(sys.argv if argv is None else argv)
    ap = argparse.ArgumentParser(prog="scenario_runner", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="scenario file, or a name in config/scenarios/")
    ap.add_argument("-o", "--metrics", help="write the metrics JSON here")
    ap.add_argument("--table", help="write the results table (text) here; a .md twin next to it")
    ap.add_argument("--stages", help="write the stage times here (plot_bag --stages, epoch seconds)")
    ap.add_argument("--series", help="write the sampled signals (t, reference, measured, vane "
                    "torque) as .npz here, for plots and checks")
    ap.add_argument("--vehicle", help="vehicle parameter file (default: the package's ductopus.yaml)")
    ap.add_argument("--measure", choices=("auto", "state", "truth"), default="auto",
                    help="score against `state` or the sim's truth (auto: truth when published)")
    ap.add_argument("--graph-timeout", type=float, default=30.0,
                    help="seconds to wait for the graph's services and state")
    ap.add_argument("--check", action="store_true", help="only validate the scenario file")
    opts = ap.parse_args(remove_ros_args(args_all)[1:])

    path = resolve_scenario(opts.scenario)
    try:
        sc = S.load(path)
        cfg = default_config_dir()
        vehicle_file = opts.vehicle or (cfg / "ductopus.yaml" if cfg else None)
        vehicle = load_vehicle(vehicle_file)
    except (S.ScenarioError, ParameterError) as exc:
        print(f"[scenario_runner] {exc}", file=sys.stderr)
        return 2
    print(f"[scenario_runner] {sc.name}: {len(sc.steps)} steps, {sc.duration_s:.1f} s nominal, "
          f"thrust by {sc.thrust_mode}, expect {sc.expect} ({path})", flush=True)
    if opts.check:
        return 0

    rclpy.init(args=args_all)
    node = rclpy.create_node("scenario_runner")

    def out(s: str) -> None:
        print(s, flush=True)

    runner = Runner(node, sc, vehicle, opts.measure, out)
    executor = LeanExecutor()
    executor.add_node(node)
    from ..node_util import freeze_startup_objects

    freeze_startup_objects()
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    code = 1
    flight = Flight(runner, out)
    try:
        res = flight.run(opts.graph_timeout)
        R.write_outputs(flight, res, opts)
        code = 0 if res.passed else 1
    except RuntimeError as exc:
        print(f"[scenario_runner] cannot run: {exc}", file=sys.stderr, flush=True)
        code = 2
    except KeyboardInterrupt:
        print("[scenario_runner] interrupted", file=sys.stderr)
        code = 130
    finally:
        # Leave a level hover reference behind (never a release, never a disarm on our own).
        runner.timer.cancel()
        executor.shutdown(timeout_sec=2.0)
        spin.join(timeout=3.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
