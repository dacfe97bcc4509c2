"""The whole ductopus graph as separate processes, as ``scripts/demo`` runs it (no launch needed).

    python -m ductopus_ros.tools.demo_graph --scenario paper_flight --out output/demo-X

Starts, each as its own process exactly as ``ros2 run ductopus_ros <exe>`` would (the installed
executables in ``lib/ductopus_ros``, ``--ros-args`` with the vehicle file, the node's own parameter
file ``config/<node>.yaml`` and a few overrides):

* ``sim`` — vehicle, payloads, OptiTrack emulation served as **NatNet** on loopback (free ports),
  flight-board stand-in speaking **MAVLink** on a free UDP port (``board.mode: mavlink``); its
  ROS ``mocap/pose`` is remapped to ``sim/mocap/pose`` so the only ``mocap/pose`` is mocap_ingest's;
* ``mocap_ingest`` (NatNet client of the sim's Motive), ``attitude_controller``,
  ``actuator_allocator``, ``slot_manager``, ``mavlink_bridge`` (to the board stand-in);
* ``bag_record -a`` into ``<out>/bag``;

then runs ``scenario_runner`` on the scenario, stops everything with SIGINT (recorder first, so the
bag ends with the flight), checks every process exited cleanly, draws the plots with ``plot_bag``
and checks the bag opens in the ``rosbags`` reader. Everything lands in one output folder. Exit
status: the scenario runner's (0 pass, 1 criteria failed, 2 graph/scenario error), or 3 when a
process did not start or stop cleanly or the bag does not open.

Each process is a :class:`ductopus_ros.tools.launcher.NodeProcess`. The same :class:`Graph`
serves ``test/test_demo_process.py`` and ``ductopus_ros.bench.pipeline``.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from .. import names as N
from ..core.util.params import default_config_dir
from .launcher import NodeProcess, lib_dir, ros_arguments, write_overrides

#: nodes that model the vehicle and take config/ductopus.yaml (as the launch files give it)
VEHICLE_NODES = ("sim", "attitude_controller", "actuator_allocator", "slot_manager")
OVERRIDES_HEADER = "# overrides written by demo_graph for this run\n"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A currently free loopback port (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: the flight chain and the sim: the processes whose wake-ups the stale-state failsafe times
CHAIN = frozenset({"sim", "mocap_ingest", "attitude_controller", "actuator_allocator",
                   "mavlink_bridge"})


@dataclass
class GraphOptions:
    out_dir: Path
    namespace: str = ""
    record: bool = True
    control_rate_hz: float | None = None      # attitude_controller scheduling.rate_hz
    mocap_rate_hz: float | None = None        # sim mocap.rate_hz
    controller_type: str | None = None        # ladrc | pid
    extra_params: dict[str, dict[str, Any]] = field(default_factory=dict)  # exe -> {key: value}
    nodes: Sequence[str] = ("sim", "mocap_ingest", "attitude_controller", "actuator_allocator",
                            "slot_manager", "mavlink_bridge")
    #: Every process runs at normal scheduling (SCHED_OTHER) by default, with CFS weights that
    #: favour the flight chain: the chain (mocap -> controller -> allocator -> bridge) and the sim
    #: (vehicle, Motive and board: separate hardware in reality) at nice ``chain_nice``, the rest
    #: (slot manager, recorder, scenario runner) at nice ``other_nice``. Nice shares the CPU by
    #: weight, it starves nothing: with two CPU-bound processes beside the graph at nice 0 the
    #: chain's wake-ups still come in time for the 3-frame (25 ms) stale limit, which at equal
    #: weights they did not (see docs/real-vehicle.md, "Scheduling"). A negative nice needs
    #: root, CAP_SYS_NICE or an RLIMIT_NICE; without them the chain stays at 0 and
    #: ``Graph.scheduling()`` (in run.json) says so.
    #: ``chain_rt_priority`` > 0 runs the chain (and the sim, 10 above) at SCHED_RR instead, when
    #: permitted: an option for a vehicle computer, never needed by the demo or the tests
    #: (``scripts/demo --realtime``).
    chain_rt_priority: int = 0
    #: nice value of the flight chain and the sim (negative: a larger CPU weight; needs privileges)
    chain_nice: int = -5
    #: nice value of the other processes (slot manager, recorder, scenario runner)
    other_nice: int = 5


def process_scheduling(pid: int) -> dict[str, Any]:
    """Scheduling policy, nice and (with CFS autogroups) the group's nice of a process."""
    info: dict[str, Any] = {}
    try:
        policy = os.sched_getscheduler(pid)
        info["policy"] = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_RR: "SCHED_RR",
                          os.SCHED_FIFO: "SCHED_FIFO"}.get(policy, str(policy))
        if policy in (os.SCHED_RR, os.SCHED_FIFO):
            info["rt_priority"] = os.sched_getparam(pid).sched_priority
        info["nice"] = os.getpriority(os.PRIO_PROCESS, pid)
        group = Path(f"/proc/{pid}/autogroup").read_text().split()
        info["autogroup_nice"] = int(group[-1])
    except (OSError, ValueError, IndexError):
        pass   # gone, or no autogroups: report what was read
    return info


class Graph:
    """Start / stop the node graph of the demo."""

    def __init__(self, opts: GraphOptions, env: dict[str, str] | None = None) -> None:
        self.opts = opts
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        cfg = default_config_dir()
        if cfg is None:
            raise FileNotFoundError("config/ductopus.yaml not found: run scripts/setup")
        self.config = cfg
        self.ports = dict(natnet_command=free_port(), natnet_data=free_port(),
                          mavlink=free_port())
        self.procs: list[NodeProcess] = []
        self.logs = opts.out_dir / "logs"

    # --- commands ----------------------------------------------------------------------------
    def params_files(self, exe: str) -> list[Path]:
        """The vehicle file (vehicle nodes only), then the node's own ``config/<exe>.yaml``."""
        files = [self.config / f"{exe}.yaml"]
        if exe in VEHICLE_NODES:
            files.insert(0, self.config / "ductopus.yaml")
        return [f for f in files if f.is_file()]

    def overrides(self, exe: str, params: dict[str, Any]) -> dict[str, Any]:
        merged = dict(params)
        merged.update(self.opts.extra_params.get(exe, {}))
        return merged

    def overrides_path(self, exe: str) -> Path:
        return self.opts.out_dir / "params" / f"{exe}.yaml"

    def ros_args(self, exe: str, params: dict[str, Any], remaps: dict[str, str] | None = None
                 ) -> list[str]:
        """--ros-args: vehicle file, the node's file, then our overrides as a file of their own
        (keyed ``/**/<node>``, given last: see :func:`launcher.write_overrides`), as
        :meth:`node` gives them; for a command line of its own (the composed benchmark)."""
        files: list[Path] = self.params_files(exe)
        merged = self.overrides(exe, params)
        if merged:
            files.append(write_overrides(self.overrides_path(exe), exe, merged, OVERRIDES_HEADER))
        return ["--ros-args", *ros_arguments(namespace=self.opts.namespace, params_files=files,
                                            remaps=remaps)[1:]]

    def safety_limits(self) -> dict[str, Any]:
        """The failsafe and watchdog limits this graph runs with (config files + overrides), for
        the run record: the demo flies at the design's limits, never relaxed ones."""
        import yaml

        def value(exe: str, key: str) -> Any:
            over = self.opts.extra_params.get(exe, {})
            if key in over:
                return over[key]
            for f in (self.config / f"{exe}.yaml", self.config / "ductopus.yaml"):
                if not f.is_file():
                    continue
                for entry in (yaml.safe_load(f.read_text()) or {}).values():
                    node: Any = (entry or {}).get("ros__parameters", {})
                    for part in key.split("."):
                        node = node.get(part) if isinstance(node, dict) else None
                    if node is not None:
                        return node
            return None

        return {"controller failsafe.stale_frames": value("attitude_controller",
                                                          "failsafe.stale_frames"),
                "mocap_ingest health.stale_frames": value("mocap_ingest", "health.stale_frames"),
                "allocator wrench_timeout_s": value("actuator_allocator", "wrench_timeout_s"),
                "board watchdog_timeout_s": value("sim", "board.watchdog_timeout_s")}

    def node_params(self) -> dict[str, tuple[dict[str, Any], dict[str, str]]]:
        p = self.ports
        o = self.opts
        sim: dict[str, Any] = {"board.mode": "mavlink",
                               "board.connection": f"udpin:127.0.0.1:{p['mavlink']}",
                               "natnet.enabled": True, "natnet.bind_address": "127.0.0.1",
                               "natnet.command_port": p["natnet_command"],
                               "natnet.data_port": p["natnet_data"], "publish_state": False}
        if o.mocap_rate_hz:
            sim["mocap.rate_hz"] = float(o.mocap_rate_hz)
        ctl: dict[str, Any] = {}
        if o.control_rate_hz:
            ctl["scheduling.rate_hz"] = float(o.control_rate_hz)
        if o.mocap_rate_hz:
            ctl["failsafe.mocap_period_s"] = 1.0 / float(o.mocap_rate_hz)
        if o.controller_type:
            ctl["controller_type"] = o.controller_type
        ingest: dict[str, Any] = {"source": "natnet", "natnet.server_address": "127.0.0.1",
                                  "natnet.command_port": p["natnet_command"],
                                  "natnet.transport": "unicast",
                                  "natnet.local_interface": "127.0.0.1"}
        if o.mocap_rate_hz:
            ingest["health.nominal_rate_hz"] = float(o.mocap_rate_hz)
        bridge = {"link.connection": f"udpout:127.0.0.1:{p['mavlink']}"}
        return {
            # the sim's own ROS pose stream must not collide with mocap_ingest's mocap/pose
            "sim": (sim, {N.MOCAP_POSE: f"sim/{N.MOCAP_POSE}"}),
            "mocap_ingest": (ingest, {}),
            "attitude_controller": (ctl, {}),
            "actuator_allocator": ({}, {}),
            "slot_manager": ({"state_file": "none"}, {}),
            "mavlink_bridge": (bridge, {}),
        }

    def process(self, exe: str, cmd: Sequence[str] | None = None, **kwargs: Any) -> NodeProcess:
        """A launcher for ``exe`` in this graph: its env, ``logs/<exe>.log``, 15 s to stop."""
        kwargs.setdefault("nice", self.opts.other_nice)
        return NodeProcess(exe, cmd=cmd, base_env=self.env, log_path=self.logs / f"{exe}.log",
                           stop_timeout=15.0, **kwargs)

    def node(self, exe: str, nice: int = 0, rt_priority: int = 0) -> NodeProcess:
        """One of the graph's nodes with its parameter files, overrides and remaps."""
        params, remaps = self.node_params()[exe]
        return self.process(exe, params_files=self.params_files(exe),
                            params=self.overrides(exe, params), remaps=remaps,
                            namespace=self.opts.namespace, overrides_path=self.overrides_path(exe),
                            overrides_header=OVERRIDES_HEADER, nice=nice, rt_priority=rt_priority)

    def command(self, exe: str) -> list[str]:
        return self.node(exe).cmd

    def recorder(self) -> NodeProcess:
        return self.process("bag_record", args=["-a", "-o", str(self.opts.out_dir / "bag")],
                            namespace=self.opts.namespace)

    def runner(self, scenario: str, extra: Sequence[str] = ()) -> NodeProcess:
        out = self.opts.out_dir
        return self.process("scenario_runner", namespace=self.opts.namespace, args=[
            scenario, "-o", str(out / "metrics.json"), "--table", str(out / "results.txt"),
            "--stages", str(out / "stages.json"), "--series", str(out / "series.npz"), *extra])

    # --- life cycle --------------------------------------------------------------------------
    def start(self, settle_s: float = 1.0) -> None:
        chain = CHAIN
        for exe in self.opts.nodes:
            nice = self.opts.chain_nice if exe in chain else self.opts.other_nice
            # slot manager: below the flight chain, above everything else on the machine
            # the simulated world (vehicle, Motive, board: separate hardware in reality, never
            # held up by our software) one level above the flight software
            rt = 0 if exe not in chain or not self.opts.chain_rt_priority else (
                self.opts.chain_rt_priority + 10 if exe == "sim" else self.opts.chain_rt_priority)
            self.procs.append(self.node(exe, nice=nice, rt_priority=rt).start())
        if self.opts.record:
            self.procs.append(self.recorder().start())
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            self.check_alive()
            time.sleep(0.05)

    def scheduling(self) -> dict[str, dict[str, Any]]:
        """What each running process got: policy and nice, read back from /proc."""
        out: dict[str, dict[str, Any]] = {}
        for p in self.procs:
            if p.running():
                out[p.name] = process_scheduling(p.pid)
        return out

    def check_alive(self) -> None:
        for p in self.procs:
            if not p.running():
                raise RuntimeError(f"{p.name} exited with {p.returncode} "
                                   f"right after start:\n{p.log()[-3000:]}")

    def run_scenario(self, scenario: str, extra: Sequence[str] = (), echo: bool = True,
                     timeout_s: float | None = None) -> int:
        """Run scenario_runner to its end (output echoed and kept in logs/scenario_runner.log)."""
        runner = self.runner(scenario, extra).start()
        pos = 0
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            done = not runner.running()
            if echo:
                text = runner.log()
                if len(text) > pos:
                    print(text[pos:], end="", flush=True)
                    pos = len(text)
            if done:
                break
            if deadline is not None and time.monotonic() > deadline:
                runner.stop()
                return 124
            time.sleep(0.1)
        runner.stop()
        return int(runner.exit_code if runner.exit_code is not None else 2)

    def stop(self) -> list[NodeProcess]:
        """Recorder first, then the nodes in reverse start order; returns the unclean ones."""
        order = [p for p in self.procs if p.name == "bag_record"] + \
            [p for p in reversed(self.procs) if p.name != "bag_record"]
        for p in order:
            p.stop()
        return [p for p in order if not p.clean()]

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc: Any) -> None:
        for p in self.procs:
            if p.running():
                p.stop()


def check_bag(bag: Path) -> tuple[int, dict[str, int]]:
    """Open the bag directory with the rosbags reader; returns (messages, per-topic counts)."""
    from rosbags.rosbag2 import Reader

    counts: dict[str, int] = {}
    with Reader(bag) as reader:
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
        total = reader.message_count
    return total, counts


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="demo_graph", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_flight")
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--namespace", default="")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--realtime", action="store_true",
                    help="run the flight chain and the sim at SCHED_RR (needs root or "
                         "CAP_SYS_NICE); off by default: normal scheduling")
    ap.add_argument("--chain-nice", type=int, default=GraphOptions.chain_nice,
                    help="nice of the flight chain and the sim (default %(default)s; negative "
                         "needs root, CAP_SYS_NICE or RLIMIT_NICE)")
    ap.add_argument("--other-nice", type=int, default=GraphOptions.other_nice,
                    help="nice of the slot manager, recorder and runner (default %(default)s)")
    opts = ap.parse_args(argv)
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)

    def say(s: str) -> None:
        print(f"[demo] {s}", flush=True)

    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    graph = Graph(GraphOptions(out_dir=out, namespace=opts.namespace,
                               chain_rt_priority=20 if opts.realtime else 0,
                               chain_nice=opts.chain_nice, other_nice=opts.other_nice))
    limits = graph.safety_limits()
    scheduling = ("SCHED_RR (flight chain and sim)" if opts.realtime else
                  f"normal (SCHED_OTHER; flight chain and sim nice {opts.chain_nice}, "
                  f"the rest nice {opts.other_nice})")
    run = {"load_per_core_at_start": load, "scheduling": scheduling, "safety_limits": limits,
           "overrides": graph.opts.extra_params}
    (out / "run.json").write_text(json.dumps(run, indent=2))
    say(f"scheduling: {scheduling}; safety limits as configured: " +
        ", ".join(f"{k} {v}" for k, v in limits.items()))
    say(f"output folder {out}")
    say(f"ROS_DOMAIN_ID={graph.env.get('ROS_DOMAIN_ID', '0')} "
        f"ROS_AUTOMATIC_DISCOVERY_RANGE={graph.env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}")
    say(f"NatNet on 127.0.0.1:{graph.ports['natnet_command']}/{graph.ports['natnet_data']}, "
        f"MAVLink board stand-in on udp 127.0.0.1:{graph.ports['mavlink']}")
    code = 3
    with graph:
        try:
            graph.start()
        except (RuntimeError, FileNotFoundError) as exc:
            say(f"the graph did not start: {exc}")
            graph.stop()
            return 3
        say("started: " + ", ".join(f"{p.name} (pid {p.pid})" for p in graph.procs))
        run["processes"] = graph.scheduling()
        (out / "run.json").write_text(json.dumps(run, indent=2))
        denied = [n for n, i in run["processes"].items() if n in CHAIN and not opts.realtime
                  and i.get("nice") != opts.chain_nice]
        if denied:
            say(f"nice {opts.chain_nice} not permitted (needs root, CAP_SYS_NICE or RLIMIT_NICE): "
                f"{', '.join(denied)} at nice 0; the flight chain competes with every other "
                "process on equal terms")
        code = graph.run_scenario(opts.scenario)
        say(f"scenario_runner exited with {code}; stopping the graph with SIGINT")
        unclean = graph.stop()
    for p in graph.procs:
        say(f"  {p.name:20s} exit {p.exit_code}{'' if p.clean() else '  NOT CLEAN, see ' + str(p.log_path)}")
    if unclean:
        code = code or 3
    bag = out / "bag"
    if graph.opts.record:
        try:
            total, counts = check_bag(bag)
            say(f"bag {bag}: {total} messages on {len(counts)} topics (opened with the rosbags reader)")
            (out / "bag_topics.json").write_text(json.dumps(counts, indent=2))
        except Exception as exc:  # any reader error means the bag is not usable
            say(f"the bag does not open in the rosbags reader: {exc}")
            code = code or 3
        if not opts.no_plots:
            stages = out / "stages.json"
            cmd = [str(lib_dir() / "plot_bag"), str(bag), "-o", str(out / "plots"), "--quiet"]
            if stages.is_file():
                cmd += ["--stages", str(stages)]
            if opts.namespace:
                cmd += ["--namespace", opts.namespace]
            plot = subprocess.run(cmd, env=graph.env, capture_output=True, text=True)
            (out / "logs" / "plot_bag.log").write_text(plot.stdout + plot.stderr)
            if plot.returncode == 0:
                say(f"plots in {out / 'plots'}")
            else:
                say(f"plot_bag failed ({plot.returncode}): {(plot.stdout + plot.stderr)[-1500:]}")
                code = code or 3
    results = out / "results.txt"
    if results.is_file():
        print("\n" + results.read_text(), flush=True)
    say(f"done: {'PASS' if code == 0 else 'FAIL'} (exit {code}); everything is in {out}")
    return code


if __name__ == "__main__":
    sys.exit(main())
