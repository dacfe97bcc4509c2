"""plot_bag: the paper's flight figures and per-stage tracking metrics from a recorded bag.

Usage::

    plot_bag BAG [-o OUT_DIR] [--stages STAGES.json] [--namespace /ductopus1] [--quiet]
             [--metrics-only]

Reads ``state`` (AttitudeState), ``control/setpoint`` (AttitudeSetpoint), ``control/eso``
(EsoState), ``actuators/command`` (ActuatorCommand), ``slots/state`` and ``sim/loads``
(SlotArray) from a bag directory or .mcap file, decoding them from the definitions stored in
the bag (mcap-ros2-support: any type that was recorded with its definition), and writes to OUT_DIR (default
``<bag>/plots``), each as PNG and PDF:

* ``attitude``: desired (blue) vs actual (red) roll, pitch, yaw over time, load-attach events as
  vertical lines with the mass, stages shaded and labelled (paper Sec. VI, flight test figure);
* ``actuators``: rotor speeds W1, W2 (rad/s) and vane angles delta_1..4;
* ``eso``: ESO total disturbance z3 per axis, the external torque estimate, and the estimated
  load mass against the known (declared / attached) load;
* ``metrics.json`` + a printed table: RMS and peak attitude error per stage and axis (deg).

Stages come from load-attach events (a change of the total load on ``sim/loads`` when the bag
is from the simulator, else on ``slots/state``), or from ``--stages`` (the scenario runner's JSON:
a list, or ``{"stages": [...]}``, of ``{"name", "start", "end"}`` in s from the bag start; keys
``start_s``/``end_s`` are accepted too, and ``"time_base": "epoch"`` for absolute seconds).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ductopus_ros import names
from ductopus_ros.core.recording.metadata import BagError
from ductopus_ros.core.recording.reader import BagReader
from ductopus_ros.core.util.frames import wrap_angles

STATE, SETPOINT, ESO = names.STATE, names.SETPOINT, names.ESO
ACTUATORS, SLOT_STATE, SIM_LOADS = names.ACTUATORS, names.SLOT_STATE, names.SIM_LOADS
AXES = ("roll", "pitch", "yaw")


@dataclass
class Series:
    """Time series of one topic: t (s from bag start) and named columns."""

    t: list[float] = field(default_factory=list)
    cols: dict[str, list[float]] = field(default_factory=dict)

    def add(self, t: float, **values: float) -> None:
        self.t.append(t)
        for k, v in values.items():
            self.cols.setdefault(k, []).append(float(v))

    def arr(self, key: str) -> np.ndarray:
        return np.asarray(self.cols.get(key, []), dtype=float)

    @property
    def time(self) -> np.ndarray:
        return np.asarray(self.t, dtype=float)

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class FlightData:
    start_ns: int
    state: Series = field(default_factory=Series)
    setpoint: Series = field(default_factory=Series)
    eso: Series = field(default_factory=Series)
    actuators: Series = field(default_factory=Series)
    loads: Series = field(default_factory=Series)      # total load over time (kg)
    loads_source: str = ""


@dataclass(frozen=True)
class Event:
    t: float
    delta_kg: float
    total_kg: float
    text: str


@dataclass(frozen=True)
class Stage:
    name: str
    start: float
    end: float


@dataclass(frozen=True)
class StageMetrics:
    stage: str
    start_s: float
    end_s: float
    samples: int
    rms_deg: dict[str, float]
    peak_deg: dict[str, float]


def _topic(ns: str, name: str) -> str:
    if name.startswith("/"):
        return name
    return (ns.rstrip("/") + "/" + name) if ns else "/" + name


def load_flight(bag: str | Path, namespace: str = "", progress: bool = True) -> FlightData:
    """Decode the flight topics of a bag into time series (seconds from the first message)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    reader = BagReader(bag)
    topics = {k: _topic(namespace, v) for k, v in dict(
        state=STATE, setpoint=SETPOINT, eso=ESO, actuators=ACTUATORS, slots=SLOT_STATE,
        sim_loads=SIM_LOADS).items()}
    present = {k: v for k, v in topics.items() if v in reader.topics}
    if topics["state"] not in reader.topics:
        raise BagError(f"{bag} has no {topics['state']} topic (AttitudeState); topics in the bag: "
                          f"{sorted(reader.topics)}; use --namespace if the flight was namespaced")
    start_ns, _ = reader.time_range_ns()
    data = FlightData(start_ns=start_ns)
    counts = reader.message_counts()
    total = sum(counts.get(v, 0) for v in present.values())
    bar = None
    if progress and total > 20000:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="msg", desc="decoding", file=sys.stderr)
    by_topic = {v: k for k, v in present.items()}
    slot_loads = Series()
    sim_loads = Series()
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    for f in reader.files:
        with open(f, "rb") as fh:
            for schema, channel, msg in make_reader(fh).iter_messages(
                    topics=list(present.values()), log_time_order=True):
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                m = decoders[channel.id](msg.data)
                t = (msg.log_time - start_ns) / 1e9
                kind = by_topic[channel.topic]
                if kind == "state":
                    data.state.add(t, roll=m.roll, pitch=m.pitch, yaw=m.yaw,
                                   p=m.angular_velocity.x, q=m.angular_velocity.y,
                                   r=m.angular_velocity.z, valid=float(m.tracking_valid))
                elif kind == "setpoint":
                    data.setpoint.add(t, roll=m.roll, pitch=m.pitch, yaw=m.yaw, thrust=m.thrust)
                elif kind == "eso":
                    cols = {f"{c}_{a}": getattr(m, c)[i] for c in ("reference", "z3", "u",
                                                                   "disturbance_torque")
                            for i, a in enumerate(AXES)}
                    data.eso.add(t, mode=m.mode, estimated_mass=m.estimated_mass, **cols)
                elif kind == "actuators":
                    cols = {f"vane{i + 1}": m.vane_angle[i] for i in range(4)}
                    data.actuators.add(t, w1=m.rotor_speed[0], w2=m.rotor_speed[1],
                                       armed=float(m.armed), saturation=m.saturation, **cols)
                elif kind in ("slots", "sim_loads"):
                    target = sim_loads if kind == "sim_loads" else slot_loads
                    target.add(t, total=m.total_load,
                               estimated=m.estimated_disturbance_mass)
                if bar:
                    bar.update(1)
    if bar:
        bar.close()
    if len(sim_loads):
        data.loads, data.loads_source = sim_loads, topics["sim_loads"]
    elif len(slot_loads):
        data.loads, data.loads_source = slot_loads, topics["slots"]
    data._slot_loads = slot_loads  # type: ignore[attr-defined]
    return data


def attach_events(loads: Series, min_change_kg: float = 1e-3) -> list[Event]:
    """Load-attach (and drop/release) events: every change of the total load by > min_change."""
    events: list[Event] = []
    total = loads.arr("total")
    t = loads.time
    prev = None
    for ti, m in zip(t, total, strict=True):
        if not math.isfinite(m):
            continue
        if prev is not None and abs(m - prev) > min_change_kg:
            d = m - prev
            text = f"{'+' if d > 0 else '-'}{abs(d) * 1000:.0f} g"
            events.append(Event(float(ti), float(d), float(m), text))
        prev = m
    return events


def stages_from_events(events: Sequence[Event], t_end: float) -> list[Stage]:
    bounds = [0.0] + [e.t for e in events] + [t_end]
    out = []
    for i in range(len(bounds) - 1):
        total = events[i - 1].total_kg if i > 0 else 0.0
        name = "no load" if i == 0 else f"{total * 1000:.0f} g"
        out.append(Stage(f"S{i}: {name}", bounds[i], bounds[i + 1]))
    return out


def stages_from_json(path: str | Path, start_ns: int) -> list[Stage]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BagError(f"cannot read stages file {path}: {exc}") from exc
    items = doc.get("stages", []) if isinstance(doc, dict) else doc
    epoch = isinstance(doc, dict) and doc.get("time_base") == "epoch"
    if not isinstance(items, list) or not items:
        raise BagError(f"{path}: expected a list of stages (or {{'stages': [...]}})")
    out = []
    for i, s in enumerate(items):
        try:
            start = float(s.get("start", s.get("start_s")))
            end = float(s.get("end", s.get("end_s")))
        except (TypeError, AttributeError, ValueError):
            raise BagError(f"{path}: stage {i} needs numeric start and end (s): {s!r}") from None
        if epoch:
            start, end = start - start_ns / 1e9, end - start_ns / 1e9
        if not end > start:
            raise BagError(f"{path}: stage {i} ends ({end}) before it starts ({start})")
        out.append(Stage(str(s.get("name", f"S{i}")), start, end))
    return out


def desired_at(data: FlightData, t: np.ndarray) -> dict[str, np.ndarray]:
    """The attitude reference at times t (zero-order hold): setpoint topic, else ESO reference."""
    out = {}
    for a in AXES:
        if len(data.setpoint):
            src_t, src = data.setpoint.time, data.setpoint.arr(a)
        elif len(data.eso):
            src_t, src = data.eso.time, data.eso.arr(f"reference_{a}")
        else:
            out[a] = np.full_like(t, np.nan)
            continue
        idx = np.searchsorted(src_t, t, side="right") - 1
        vals = np.where(idx >= 0, src[np.clip(idx, 0, len(src) - 1)], np.nan)
        out[a] = vals
    return out


def stage_metrics(data: FlightData, stages: Sequence[Stage]) -> list[StageMetrics]:
    t = data.state.time
    des = desired_at(data, t)
    out = []
    for s in stages:
        sel = (t >= s.start) & (t < s.end)
        rms, peak = {}, {}
        for a in AXES:
            err = wrap_angles(des[a][sel] - data.state.arr(a)[sel])
            err = err[np.isfinite(err)]
            rms[a] = float(np.degrees(np.sqrt(np.mean(err ** 2)))) if err.size else float("nan")
            peak[a] = float(np.degrees(np.max(np.abs(err)))) if err.size else float("nan")
        out.append(StageMetrics(s.name, s.start, s.end, int(sel.sum()), rms, peak))
    return out


def _mark(ax: Any, events: Sequence[Event], stages: Sequence[Stage], label: bool) -> None:
    for i, s in enumerate(stages):
        if i % 2:
            ax.axvspan(s.start, s.end, color="0.92", zorder=0)
        if label:
            ax.text((s.start + s.end) / 2, 1.02, s.name, transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7)
    for i, e in enumerate(events):
        ax.axvline(e.t, color="k", ls="--", lw=0.8)
        if label:  # staggered so that close events do not overwrite each other's label
            ax.text(e.t, 0.97 - 0.1 * (i % 2), " " + e.text, transform=ax.get_xaxis_transform(),
                    fontsize=7, va="top", ha="left")


def _save(fig: Any, out_dir: Path, name: str) -> list[Path]:
    paths = [out_dir / f"{name}.png", out_dir / f"{name}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=150 if p.suffix == ".png" else None, bbox_inches="tight")
    return paths


def plot(data: FlightData, stages: Sequence[Stage], events: Sequence[Event],
         out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    t = data.state.time
    des = desired_at(data, t)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    for i, (ax, a) in enumerate(zip(axes, AXES, strict=True)):
        ax.plot(t, np.degrees(des[a]), color="tab:blue", lw=1.2, label="desired")
        actual = data.state.arr(a)
        if a == "yaw":  # draw yaw next to its reference, not 360 deg away across the +-180 cut
            actual = np.where(np.isfinite(des[a]), des[a] - wrap_angles(des[a] - actual), actual)
        ax.plot(t, np.degrees(actual), color="tab:red", lw=0.9, label="actual")
        ax.set_ylabel(f"{a} (deg)")
        ax.grid(alpha=0.3)
        _mark(ax, events, stages, label=(i == 0))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Attitude tracking: desired (blue) vs actual (red)", y=1.0)
    written += _save(fig, out_dir, "attitude")
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    at = data.actuators.time
    for k, lab in (("w1", "W1 upper"), ("w2", "W2 lower")):
        axes[0].plot(at, data.actuators.arr(k), lw=0.9, label=lab)
    axes[0].set_ylabel("rotor speed (rad/s)")
    for i in range(4):
        axes[1].plot(at, data.actuators.arr(f"vane{i + 1}"), lw=0.9, label=f"delta_{i + 1}")
    axes[1].set_ylabel("vane angle (vane units)")
    axes[1].set_xlabel("time (s)")
    for i, ax in enumerate(axes):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
        _mark(ax, events, stages, label=(i == 0))
    fig.suptitle("Actuator commands", y=1.0)
    written += _save(fig, out_dir, "actuators")
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    et = data.eso.time
    for a in AXES:
        axes[0].plot(et, data.eso.arr(f"z3_{a}"), lw=0.9, label=f"z3 {a}")
        axes[1].plot(et, data.eso.arr(f"disturbance_torque_{a}"), lw=0.9, label=a)
    axes[0].set_ylabel("ESO z3 (rad/s^2)")
    axes[1].set_ylabel("ext. torque est. (N m)")
    lt = data.loads.time
    if len(data.loads):
        axes[2].step(lt, 1000 * data.loads.arr("total"), where="post", color="k",
                     label=f"known load ({data.loads_source})")
    slots = getattr(data, "_slot_loads", Series())
    if len(slots):
        axes[2].plot(slots.time, 1000 * slots.arr("estimated"), color="tab:green",
                     label="estimated from ESO (slots/state)")
    if len(data.loads):
        # the estimate's start-up transient must not squash the loads into a flat line
        top = 1000 * float(np.nanmax(data.loads.arr("total")))
        axes[2].set_ylim(-0.2 * top - 20, 1.4 * top + 20)
    if len(data.eso) and np.isfinite(data.eso.arr("estimated_mass")).any():
        twin = axes[2].twinx()   # the vehicle's total mass (kg) is on another scale than loads
        twin.plot(et, data.eso.arr("estimated_mass"), color="tab:purple", lw=0.8,
                  label="altitude-ESO total mass (right, kg)")
        twin.set_ylabel("total mass (kg)", color="tab:purple")
        handles, labels = axes[2].get_legend_handles_labels()
        h2, l2 = twin.get_legend_handles_labels()
        axes[2].legend(handles + h2, labels + l2, loc="upper left", fontsize=8)
    axes[2].set_ylabel("load mass (g)")
    axes[2].set_xlabel("time (s)")
    for i, ax in enumerate(axes):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0] and ax.get_legend() is None:
            ax.legend(loc="upper left", fontsize=8)
        _mark(ax, events, stages, label=(i == 0))
    fig.suptitle("ESO disturbance and estimated load", y=1.0)
    written += _save(fig, out_dir, "eso")
    plt.close(fig)
    return written


def metrics_table(metrics: Iterable[StageMetrics]) -> str:
    """Per stage and axis: RMS / peak attitude error in degrees."""
    rows = [f"{'stage':<20} {'t (s)':>13} {'n':>6}  " +
            "  ".join(f"{a + ' rms/peak':>15}" for a in AXES) + "   (deg)"]
    for m in metrics:
        rows.append(f"{m.stage:<20} {m.start_s:6.1f}-{m.end_s:6.1f} {m.samples:>6}  " + "  ".join(
            f"{m.rms_deg[a]:7.2f}/{m.peak_deg[a]:7.2f}" for a in AXES))
    return "\n".join(rows)


def run(bag: str | Path, out_dir: str | Path | None = None, stages_json: str | None = None,
        namespace: str = "", progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """Load, compute stages and metrics, plot; returns the metrics document (also written)."""
    bag = Path(bag)
    out = Path(out_dir) if out_dir else (bag if bag.is_dir() else bag.parent) / "plots"
    data = load_flight(bag, namespace, progress)
    t_end = float(data.state.time[-1]) + 1e-6 if len(data.state) else 0.0
    events = attach_events(data.loads) if len(data.loads) else []
    stages = stages_from_json(stages_json, data.start_ns) if stages_json else \
        stages_from_events(events, t_end)
    metrics = stage_metrics(data, stages)
    out.mkdir(parents=True, exist_ok=True)
    files = plot(data, stages, events, out) if figures else []
    doc = {"bag": str(bag), "loads_source": data.loads_source,
           "events": [asdict(e) for e in events], "stages": [asdict(m) for m in metrics],
           "files": [str(f) for f in files]}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    doc["files"].append(str(out / "metrics.json"))
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="plot_bag", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="bag directory or .mcap file")
    ap.add_argument("-o", "--out", default="", help="output directory (default <bag>/plots)")
    ap.add_argument("--stages", default="", help="stages JSON from the scenario runner")
    ap.add_argument("--namespace", default="", help="vehicle namespace of the topics")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--metrics-only", action="store_true",
                    help="only metrics.json and the table, no figures (fast)")
    args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        doc = run(args.bag, args.out or None, args.stages or None, args.namespace,
                  not args.quiet, not args.metrics_only)
    except BagError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr)
        return 2
    print(metrics_table(StageMetrics(**s) for s in doc["stages"]))
    for e in doc["events"]:
        print(f"event at {e['t']:.2f} s: {e['text']} (total {1000 * e['total_kg']:.0f} g)")
    print("wrote " + ", ".join(doc["files"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
