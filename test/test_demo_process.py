"""The demo's graph end to end, short: every node a separate process, the scenario runner as a client.

The graph is the one scripts/demo starts (ductopus_ros.tools.demo_graph): sim with NatNet on
loopback and its MAVLink board stand-in, mocap_ingest, attitude_controller, actuator_allocator,
slot_manager, mavlink_bridge and bag_record. Two flights against it:

1. a short variant of config/scenarios/paper_flight.yaml (take-off, a roll doublet, a 25 g load on
   the suggested slot, the 80 g over-capacity request, a pitch doublet, landing, release on the
   ground): the load must be held, estimated and the attach recovered (bounds twice the paper's,
   see short_paper_flight: the suite loads the machine; scripts/demo holds the paper's 3 deg / 1 s);
2. config/scenarios/unbalanced.yaml: the slot manager must refuse the placement that would exceed
   the vane authority, and the runner must not hand that load over.

Then the processes stop on SIGINT without a traceback and the bag opens in the rosbags reader with
the flight's topics in it. The full demo (scripts/demo) is not part of the suite.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from ductopus_ros import names
from ductopus_ros.core.offline import scenario as S
from ductopus_ros.tools.demo_graph import Graph, GraphOptions, check_bag
from harness import ROOT

SCENARIOS = ROOT / "config" / "scenarios"


PEAK_DEG, RECOVERY_S = 6.0, 2.0


def short_paper_flight(path: Path) -> Path:
    """The paper flight cut to stage I's first doublet and stage II, plus landing and release."""
    doc = yaml.safe_load((SCENARIOS / "paper_flight.yaml").read_text())
    steps = doc["scenario"]["steps"]
    kinds = [next(iter(s)) if isinstance(s, dict) else s for s in steps]
    i_doublet = kinds.index("doublet")
    i_stage2 = next(i for i, s in enumerate(steps) if isinstance(s, dict) and
                    s.get("stage", {}).get("name") == "II")
    stage2 = steps[i_stage2:i_stage2 + 5]       # stage, slot_set, attach, refusal, doublet
    assert [next(iter(s)) for s in stage2] == ["stage", "slot_set", "attach", "expect_refusal",
                                               "doublet"]
    # settle 2 s after the doublet before the load arrives, as the full scenario's hovers do
    short = steps[:i_doublet + 1] + [{"hover": {"duration_s": 2.0}}] + stage2 + [
        {"hover": {"duration_s": 1.0}}, {"land": {"duration_s": 2.0}}, {"disarm": {}},
        {"release": {"slot": "all"}}]
    for s in short[:i_doublet + 1]:   # shorter holds before the doublet, same manoeuvres
        body = next(iter(s.values())) if isinstance(s, dict) else None
        if isinstance(body, dict) and "duration_s" in body and next(iter(s)) in ("hover", "wait"):
            body["duration_s"] = min(body["duration_s"], 1.0)
    stage2[2]["attach"]["settle_s"] = 2.5
    doc["scenario"]["name"] = "paper_flight_short"
    # The suite shares 2 cores with itself: 7 real-time processes plus the test. Here the attach
    # bounds are the graph's (twice the paper's); the paper's 3 deg / 1 s are held by scripts/demo
    # on a quiet machine and, deterministically, by the core closed-loop tests.
    doc["scenario"]["criteria"]["attach_peak_deviation_deg"] = PEAK_DEG
    doc["scenario"]["criteria"]["attach_recovery_s"] = RECOVERY_S
    doc["scenario"]["steps"] = short
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    sc = S.load(path)   # still a valid scenario
    assert sc.duration_s < 22.0 and len(sc.attaches()) == 1
    return path


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    # The design's limits (3-frame stale failsafe, 200 ms watchdogs) at normal scheduling, as the
    # demo flies: a flight that ends in FAILSAFE here is a CPU or timing defect to fix.
    g = Graph(GraphOptions(out_dir=out))
    assert g.safety_limits()["controller failsafe.stale_frames"] == 3
    g.start(settle_s=1.0)
    yield g
    for p in g.procs:
        if p.running():
            p.stop()


def test_short_paper_flight_passes_the_attach_criteria(graph, tmp_path):
    scenario = short_paper_flight(tmp_path / "short.yaml")
    code = graph.run_scenario(str(scenario), echo=False, timeout_s=75.0)
    log = (graph.logs / "scenario_runner.log").read_text()
    assert code == 0, f"scenario_runner exited with {code}:\n{log[-4000:]}"
    m = json.loads((graph.opts.out_dir / "metrics.json").read_text())
    assert m["passed"] is True and m["failures"] == []
    (attach,) = m["attaches"]
    assert attach["held"] is True
    assert attach["mass_declared_kg"] == pytest.approx(0.025)
    assert attach["mass_true_kg"] == pytest.approx(0.025)          # what the sim holds
    assert 0.0 < attach["peak_deviation_deg"] <= PEAK_DEG
    assert attach["recovery_s"] is not None and float(attach["recovery_s"]) <= RECOVERY_S
    assert 0.0 < attach["vane_authority_predicted"] < 0.5           # 25 g: ~25 % of 0.12 N m
    (refusal,) = m["refusals"]
    assert refusal["mass_kg"] == pytest.approx(0.080) and "60" in refusal["reason"]
    stages = {a["stage"] for a in m["tracking"]}
    assert stages == {"I", "II"}
    roll_I = next(a for a in m["tracking"] if a["stage"] == "I" and a["axis"] == "roll")
    assert roll_I["samples"] > 200 and 0.0 < roll_I["rms_deg"] < 10.0
    assert m["info"]["measured"] == "sim/true_state"


def test_unbalanced_placement_is_refused_and_not_flown(graph):
    code = graph.run_scenario(str(SCENARIOS / "unbalanced.yaml"), echo=False, timeout_s=75.0)
    log = (graph.logs / "scenario_runner.log").read_text()
    assert code == 0, f"scenario_runner exited with {code}:\n{log[-4000:]}"
    m = json.loads((graph.opts.out_dir / "metrics.json").read_text())
    refused = [r for r in m["refusals"] if r["expected"]]
    assert len(refused) == 1
    r = refused[0]
    # 25 g on 1 and 35 g on 2 fit; 45 g on slot 3 would need ~100 % of the vane torque
    assert (r["slot"], round(r["mass_kg"] * 1e3)) == (3, 45)
    assert "vane" in r["reason"].lower() or "torque" in r["reason"].lower()
    held = [a for a in m["attaches"]]
    assert [(a["slots"], round(a["mass_declared_kg"] * 1e3)) for a in held] == [([1], 25), ([2], 35)]
    assert all(a["held"] for a in held)
    # the refused load was never handed over: the sim holds exactly the two accepted loads
    assert m["info"]["total_load_kg"] == pytest.approx(0.060)


def test_graph_stops_cleanly_and_the_bag_opens_in_rosbags(graph):
    unclean = graph.stop()
    assert not unclean, "; ".join(f"{p.name} exit {p.exit_code}:\n{p.log()[-2000:]}" for p in unclean)
    total, counts = check_bag(graph.opts.out_dir / "bag")
    for topic in (names.STATE, names.ACTUATORS, names.SETPOINT, names.SLOT_STATE,
                  names.SIM_TRUE_STATE, names.SCENARIO_EVENT, names.ESO):
        assert counts.get("/" + topic, 0) > 0, f"no /{topic} in the bag: {counts}"
    assert counts["/" + names.STATE] > 1000          # > 10 s of 120 Hz mocap
    assert total == sum(counts.values())
    # deserialise the flight's own types with rosbags (custom definitions from the bag)
    from rosbags.highlevel import AnyReader
    with AnyReader([graph.opts.out_dir / "bag"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/" + names.SCENARIO_EVENT]
        events = [json.loads(reader.deserialize(raw, c.msgtype).data)
                  for c, _, raw in reader.messages(connections=conns)]
    kinds = [e["type"] for e in events]
    assert kinds.count("attach") == 3 and kinds.count("refusal") == 2
    assert math.isfinite(events[0]["t"])
