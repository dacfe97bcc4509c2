"""bench graph: the results table (figures of both parts against their goals) and printing it."""
from __future__ import annotations

import math
from pathlib import Path

from . import CHAIN, CONTROL_HZ, PROCS


def log(s: str) -> None:
    print(s, flush=True)


def fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def report(cpu: dict, lat: dict) -> list[list[str]]:
    rows: list[list[str]] = []
    ph = cpu.get("phases", {})
    idle, fly = ph.get("idle"), ph.get("flying")

    def pct(phase: dict | None, keys) -> float | None:
        if not phase:
            return None
        return sum(phase["cpu_pct"][k] for k in keys)

    def goal(v: float | None, limit: float) -> str:
        return "? (not measured or did not fly)" if v is None else ("met" if v <= limit else "NOT met")

    def flew(phase: dict | None) -> bool:
        return bool(phase) and phase.get("armed_share", 0.0) > 0.999

    cpu_flew = flew(fly)

    for k in PROCS:
        rows.append([f"CPU % {k}", fmt(pct(idle, [k])), fmt(pct(fly, [k])), "", ""])
    sums = [("onboard chain", CHAIN, 20.0, 40.0), ("sim", ("sim",), 25.0, 25.0),
            ("whole graph", PROCS, 100.0, 100.0)]
    for label, keys, g_idle, g_fly in sums:
        vi, vf = pct(idle, keys), pct(fly, keys)
        gtxt = f"idle <= {g_idle:.0f}, flying <= {g_fly:.0f}" if g_idle != g_fly else f"<= {g_fly:.0f}"
        rows.append([f"CPU % sum {label}", fmt(vi), fmt(vf), gtxt,
                     f"idle {goal(vi, g_idle)} / flying " +
                     (goal(vf, g_fly) if cpu_flew else "not judged (did not fly)")])
    for k in CHAIN:
        cell = []
        for phase in (idle, fly):
            m = (phase or {}).get("msgs", {}).get(k)
            cell.append("-" if not m else f"{fmt(m['us_per_msg'], '.0f')} ({m['in'] + m['out']:.0f} msgs)")
        rows.append([f"CPU us/msg {k}", cell[0], cell[1], "", ""])
    def share(phase: dict | None) -> str:
        return "-" if not phase or "armed_share" not in phase else f"{100 * phase['armed_share']:.0f} %"

    fs = (fly or {}).get("armed_share")
    rows.append(["CPU part: controller ARMED share of window", share(idle), share(fly),
                 "flying 100 %", "-" if fs is None else ("flying phase valid" if fs > 0.999 else
                                                          "flying phase NOT valid (failsafe)")])
    lp = lat.get("phases", {})
    li, lf = lp.get("idle"), lp.get("flying")
    ls = (lf or {}).get("armed_share")
    rows.append(["latency part: controller ARMED share of window", share(li), share(lf),
                 "flying 100 %", "-" if ls is None else ("flying phase valid" if ls > 0.999 else
                                                          "flying phase NOT valid (failsafe)")])

    def lat_cell(r: dict | None, key: str) -> str:
        if not r:
            return "-"
        L = r[key]
        return f"{fmt(L['p50'], '.2f')} / {fmt(L['p99'], '.2f')} / {fmt(L['max'], '.2f')} (n {L['n']})"

    lf99 = lf["latency_ms"]["p99"] if flew(lf) else None
    gf99 = lf["gap_ms"]["p99"] if flew(lf) else None
    rows.append(["pose -> MAVLink latency p50 / p99 / max (ms)", lat_cell(li, "latency_ms"),
                 lat_cell(lf, "latency_ms"), "flying p99 <= 2",
                 "flying " + goal(None if lf99 is None or math.isnan(lf99) else lf99, 2.0)])
    rows.append(["actuator frame gap p50 / p99 / max (ms)", lat_cell(li, "gap_ms"),
                 lat_cell(lf, "gap_ms"), "flying p99 <= 5.5 (idle: 10 Hz by design)",
                 "flying " + goal(None if gf99 is None or math.isnan(gf99) else gf99,
                                  1e3 / CONTROL_HZ + 0.5)])
    return rows


def print_table(header: list[str], rows: list[list[str]]) -> None:
    w = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]

    def line(r: list[str]) -> str:
        return "  ".join(str(c).ljust(w[i]) for i, c in enumerate(r))

    log(line(header))
    log("  ".join("-" * x for x in w))
    for r in rows:
        log(line(r))


def print_details(cpu: dict, lat: dict, out: Path) -> None:
    """Everything measured besides the table: scheduling, exits, errors, counts per topic and
    process, the recorder check, take-off notes, mode changes, the latency hops."""
    log("")
    for part, r in (("cpu", cpu), ("latency", lat)):
        log(f"[{part}] scheduling: " + ", ".join(f"{k} {v}" for k, v in r.get("scheduling", {}).items()))
        bad = {k: v for k, v in r.get("exits", {}).items() if k in r.get("unclean", [])}
        log(f"[{part}] exits after SIGINT: " + ("all clean" if not r.get("unclean") else
                                               f"NOT CLEAN {bad} (logs in {out / part / 'logs'})"))
        for e in r.get("errors", []):
            log(f"[{part}] error: {e}")
    for phase, ph in cpu.get("phases", {}).items():
        if "msgs" not in ph:
            continue
        log(f"[cpu] {phase} {ph['window_s']:.1f} s: messages per topic (source) " + ", ".join(
            f"{t} {n:.0f} ({ph['count_source'][t]})" for t, n in sorted(ph["topic_counts"].items())
            if not t.startswith("ductopus")))
        for proc, m in ph["msgs"].items():
            log(f"[cpu] {phase} {proc}: {m['in']:.0f} in + {m['out']:.0f} out, "
                f"{ph['cpu_s'][proc] * 1e3:.0f} ms CPU -> {fmt(m['us_per_msg'], '.0f')} us/msg"
                + (f" ({'; '.join(m['notes'])})" if m["notes"] else ""))
        bc = ph["bag_check_state"]
        log(f"[cpu] {phase}: recorder check: state in bag {bc['bag']} vs ingest 'accepted' "
            f"{fmt(bc['ingest_accepted'], '.0f')}; controller ARMED {100 * ph['armed_share']:.0f} % "
            f"of the window, mode changes in it (s from start) {ph['mode_changes']}; ingest counters "
            + ", ".join(f"{k} {fmt(v, '.0f')}" for k, v in ph["ingest_counters"].items()))
    fh = cpu.get("phases", {}).get("flying", {}).get("height_m")
    if fh:
        log(f"[cpu] flying height (sim truth): mean {fh['mean']:.3f} m, min {fh['min']:.3f}, "
            f"max {fh['max']:.3f} (n {fh['n']})")
    for part, r in (("cpu", cpu), ("latency", lat)):
        if r.get("take_off"):
            log(f"[{part}] take-off: " + "; ".join(r["take_off"]))
        if r.get("controller_mode_changes"):
            log(f"[{part}] controller mode changes (s from the idle window start): "
                f"{r['controller_mode_changes']}")
    for phase, r in lat.get("phases", {}).items():
        log(f"[latency] {phase}: controller ARMED {100 * r['armed_share']:.0f} % of the window, "
            f"changes {r['mode_changes']}; {r['actuator_frames']} actuator frames, "
            f"{r['frames_sent']} NatNet frames, hops p50 ingest {r['ingest_ms']['p50']:.2f} / "
            f"ctl+alloc {r['control_alloc_ms']['p50']:.2f} / bridge+udp {r['bridge_udp_ms']['p50']:.2f} ms")

