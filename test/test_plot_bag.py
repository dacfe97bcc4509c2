"""plot_bag on a synthesized flight bag: stages from load-attach events, per-stage RMS/peak
errors against analytic values, PNG + PDF figures, stages JSON, clear errors."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ductopus_interfaces.msg import (
    ActuatorCommand,
    AttitudeSetpoint,
    AttitudeState,
    EsoState,
    SlotArray,
    SlotState,
)
from rclpy.serialization import serialize_message

from ductopus_ros import names
from ductopus_ros.core.recording import msg_definitions as md
from ductopus_ros.core.recording.metadata import BagError, TopicInfo
from ductopus_ros.core.recording.qos import QosProfile
from ductopus_ros.core.recording.writer import BagWriter
from ductopus_ros.tools import plot_bag

RATE_HZ = 100.0
DURATION_S = 20.0
#: (time s, total load kg after the attach) — the paper's 25/35/45/65 g loads, cumulative
ATTACH = [(4.0, 0.025), (8.0, 0.060), (12.0, 0.105), (16.0, 0.170)]
#: sinusoidal roll error amplitude (rad) per stage: RMS = A / sqrt(2), peak = A
ROLL_ERR = [0.01, 0.02, 0.03, 0.04, 0.05]
ERR_HZ = 2.0   # whole periods fit each 4 s stage


def _stage_of(t: float) -> int:
    return sum(1 for ta, _ in ATTACH if t >= ta)


def make_flight_bag(path: Path, namespace: str = "") -> Path:
    def topic(n: str) -> str:
        return (namespace.rstrip("/") + "/" + n) if namespace else "/" + n

    types = {names.STATE: "ductopus_interfaces/msg/AttitudeState",
             names.SETPOINT: "ductopus_interfaces/msg/AttitudeSetpoint",
             names.ESO: "ductopus_interfaces/msg/EsoState",
             names.ACTUATORS: "ductopus_interfaces/msg/ActuatorCommand",
             names.SLOT_STATE: "ductopus_interfaces/msg/SlotArray",
             names.SIM_LOADS: "ductopus_interfaces/msg/SlotArray"}
    w = BagWriter(path)
    for n, ty in types.items():
        w.add_topic(TopicInfo(topic(n), ty, md.concatenated_definition(ty),
                                 (QosProfile(),), md.type_description_hash(ty)))
    t0 = 1_700_000_000_000_000_000
    n = int(DURATION_S * RATE_HZ)
    last_load = None
    for k in range(n):
        t = k / RATE_HZ
        ns = t0 + int(round(t * 1e9))
        s = _stage_of(t)
        sp = AttitudeSetpoint(roll=0.1 * math.sin(0.5 * t), pitch=0.05, yaw=3.1)
        st = AttitudeState(roll=sp.roll - ROLL_ERR[s] * math.sin(2 * math.pi * ERR_HZ * t),
                           pitch=0.05, yaw=-3.1, frame_number=k)  # yaw error wraps to 2pi-6.2
        eso = EsoState(z3=[-2.0 * s, 0.5 * s, 0.0], estimated_mass=float("nan"),
                       disturbance_torque=[0.04 * s, 0.0, 0.0])
        act = ActuatorCommand(rotor_speed=[900.0 + s, 905.0 + s], vane_angle=[-s, 0.0, s, 0.0],
                              armed=True, sequence=k)
        w.write(topic(names.SETPOINT), ns, serialize_message(sp))
        w.write(topic(names.STATE), ns + 1000, serialize_message(st))
        w.write(topic(names.ESO), ns + 2000, serialize_message(eso))
        w.write(topic(names.ACTUATORS), ns + 3000, serialize_message(act))
        load = ATTACH[s - 1][1] if s else 0.0
        if k % 10 == 0 or load != last_load:
            arr = SlotArray(slots=[SlotState(slot=i + 1) for i in range(8)], total_load=load,
                            estimated_disturbance_mass=load * 0.9)
            w.write(topic(names.SIM_LOADS), ns + 4000, serialize_message(arr))
            w.write(topic(names.SLOT_STATE), ns + 5000, serialize_message(arr))
            last_load = load
    w.close()
    return path


@pytest.fixture(scope="module")
def flight_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_flight_bag(tmp_path_factory.mktemp("plot") / "flight")


def test_stages_follow_load_attach_events_within_one_sample(flight_bag: Path) -> None:
    data = plot_bag.load_flight(flight_bag, progress=False)
    events = plot_bag.attach_events(data.loads)
    assert data.loads_source == "/" + names.SIM_LOADS
    assert [e.text for e in events] == ["+25 g", "+35 g", "+45 g", "+65 g"]
    for e, (ta, total) in zip(events, ATTACH, strict=True):
        assert abs(e.t - ta) <= 1.0 / RATE_HZ + 1e-6
        assert e.total_kg == pytest.approx(total)
    stages = plot_bag.stages_from_events(events, DURATION_S)
    assert [s.name for s in stages] == ["S0: no load", "S1: 25 g", "S2: 60 g", "S3: 105 g",
                                        "S4: 170 g"]


@pytest.fixture(scope="module")
def plotted(flight_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("plots")
    return plot_bag.run(flight_bag, out, progress=False), out


def test_rms_and_peak_error_per_stage_match_analytic_values(plotted: tuple[dict, Path]) -> None:
    doc, out = plotted
    assert len(doc["stages"]) == 5
    for s, amp in zip(doc["stages"], ROLL_ERR, strict=True):
        assert s["samples"] == pytest.approx(400, abs=2)
        # sinusoid sampled at 50 points per period: RMS A/sqrt(2) within 1 %, peak A within 1 %
        assert s["rms_deg"]["roll"] == pytest.approx(math.degrees(amp) / math.sqrt(2), rel=0.01)
        assert s["peak_deg"]["roll"] == pytest.approx(math.degrees(amp), rel=0.01)
        assert s["rms_deg"]["pitch"] == pytest.approx(0.0, abs=1e-9)
        # desired 3.1 rad, actual -3.1 rad: the error wraps to 2 pi - 6.2 rad, not 6.2 rad
        assert s["rms_deg"]["yaw"] == pytest.approx(math.degrees(2 * math.pi - 6.2), rel=1e-6)
    for name in ("attitude", "actuators", "eso"):
        png = out / f"{name}.png"
        pdf = out / f"{name}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
        assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5_000
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["stages"][4]["rms_deg"]["roll"] == pytest.approx(doc["stages"][4]["rms_deg"]["roll"])


def test_stages_json_from_scenario_runner_overrides_events(flight_bag: Path, tmp_path: Path) -> None:
    data = plot_bag.load_flight(flight_bag, progress=False)
    spec = {"stages": [{"name": "hover", "start": 0.0, "end": 8.0},
                       {"name": "loaded", "start_s": 8.0, "end_s": 20.0}]}
    (tmp_path / "stages.json").write_text(json.dumps(spec))
    stages = plot_bag.stages_from_json(tmp_path / "stages.json", data.start_ns)
    metrics = plot_bag.stage_metrics(data, stages)
    assert [m.stage for m in metrics] == ["hover", "loaded"]
    hover_rms = math.degrees(math.sqrt((ROLL_ERR[0] ** 2 + ROLL_ERR[1] ** 2) / 4))
    assert metrics[0].rms_deg["roll"] == pytest.approx(hover_rms, rel=0.01)
    assert metrics[1].peak_deg["roll"] == pytest.approx(math.degrees(ROLL_ERR[4]), rel=0.01)
    # absolute (epoch) times, as a scenario runner logging wall time would write them
    epoch = {"time_base": "epoch", "stages": [{"name": "late", "start": data.start_ns / 1e9 + 16,
                                               "end": data.start_ns / 1e9 + 20}]}
    (tmp_path / "epoch.json").write_text(json.dumps(epoch))
    late = plot_bag.stage_metrics(data, plot_bag.stages_from_json(tmp_path / "epoch.json",
                                                                  data.start_ns))
    assert late[0].rms_deg["roll"] == pytest.approx(math.degrees(ROLL_ERR[4]) / math.sqrt(2), rel=0.01)
    (tmp_path / "bad.json").write_text(json.dumps([{"name": "x", "start": 5, "end": 1}]))
    with pytest.raises(BagError, match="ends"):
        plot_bag.stages_from_json(tmp_path / "bad.json", data.start_ns)
    (tmp_path / "worse.json").write_text("{not json")
    with pytest.raises(BagError, match="cannot read stages"):
        plot_bag.stages_from_json(tmp_path / "worse.json", data.start_ns)


def test_cli_prints_metrics_and_reports_missing_topics(flight_bag: Path, tmp_path: Path) -> None:
    exe = [sys.executable, "-m", "ductopus_ros.tools.plot_bag"]
    out = subprocess.run([*exe, str(flight_bag), "-o", str(tmp_path / "cli"), "--quiet",
                          "--metrics-only"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "S4: 170 g" in out.stdout and "event at 16.00 s: +65 g" in out.stdout
    row = next(line for line in out.stdout.splitlines() if line.startswith("S2: 60 g"))
    assert f"{math.degrees(ROLL_ERR[2]) / math.sqrt(2):7.2f}/{math.degrees(ROLL_ERR[2]):7.2f}" in row
    saved = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    assert saved["files"] == [] and len(saved["stages"]) == 5   # --metrics-only: no figures
    # a bag without the state topic: exit 2 and a message naming the topic and the bag's topics
    w = BagWriter(tmp_path / "empty")
    w.close()
    bad = subprocess.run([*exe, str(tmp_path / "empty"), "--quiet"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "/state" in bad.stderr and "namespace" in bad.stderr


def test_namespaced_flight_is_read_with_namespace_option(tmp_path: Path) -> None:
    bag = make_flight_bag(tmp_path / "ns", namespace="/ductopus1")
    with pytest.raises(BagError, match="no /state"):
        plot_bag.load_flight(bag, progress=False)
    data = plot_bag.load_flight(bag, namespace="/ductopus1", progress=False)
    assert len(data.state) == int(DURATION_S * RATE_HZ)
    assert np.all(np.diff(data.state.time) > 0)
