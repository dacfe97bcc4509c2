"""bench graph: counting messages per process and reading the controller's modes.

:data:`WIRING` says which topics and diagnostics counters each chain process takes in and sends
out; :func:`read_counts` reads the demo's bag (messages per topic by publish time per window,
the diagnostics, the sim truth), :func:`topic_counts` / :func:`messages` turn those into messages
per process; :func:`mode_changes` / :func:`armed_share` read the controller's ``mode A -> B``
log lines (a window is valid for "flying" only when the controller was ARMED throughout).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ductopus_ros import names as N

# process -> (topics in, topics out, diagnostics counters in, diagnostics counters out);
# a counter is (node, key, fallback topic or None)
WIRING = {
    "mocap_ingest": ((), (N.STATE, N.MOCAP_POSE), (("mocap_ingest", "samples", N.STATE),), ()),
    "attitude_controller": ((N.STATE, N.ACTUATORS, N.SETPOINT), (N.WRENCH, N.ESO), (), ()),
    "actuator_allocator": ((N.WRENCH, N.ESO), (N.ACTUATORS,), (), ()),
    "mavlink_bridge": ((N.ACTUATORS, N.ESO, N.MOCAP_POSE, N.MAGNETS), (N.BOARD_STATUS, N.RC_JOY),
                       (("mavlink_bridge", "received", None),),
                       (("mavlink_bridge", "actuator_frames_sent", N.ACTUATORS),)),
    "slot_manager": ((N.ESO, N.BOARD_STATUS), (N.SLOT_STATE, N.MAGNETS), (), ()),
}


# ----------------------------------------------------------------------------- bag reading
def read_counts(bag: Path, windows: dict[str, tuple[float, float]], flying: tuple[float, float]
                ) -> tuple[dict[str, dict[str, int]], dict[str, list[tuple[float, dict]]],
                           list[tuple[float, float]]]:
    """Per window: messages per topic by publish time; diagnostics per node (time, values);
    sim truth (time, altitude up) in the flying window."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts = {w: {} for w in windows}
    diags: dict[str, list[tuple[float, dict]]] = {}
    height: list[tuple[float, float]] = []
    decoder = DecoderFactory()
    decoders: dict[int, object] = {}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            for schema, ch, m in make_reader(fh).iter_messages():
                t = (m.publish_time or m.log_time) * 1e-9
                topic = ch.topic.lstrip("/")
                for w, (a, b) in windows.items():
                    if a <= t < b:
                        counts[w][topic] = counts[w].get(topic, 0) + 1
                want_diag = ch.topic == N.DIAGNOSTICS
                want_h = topic == N.SIM_TRUE_STATE and flying[0] <= t < flying[1]
                if not (want_diag or want_h):
                    continue
                dec = decoders.get(schema.id)
                if dec is None:
                    dec = decoders[schema.id] = decoder.decoder_for(ch.message_encoding, schema)
                msg = dec(m.data)
                if want_h:
                    height.append((t, -msg.position.z))
                    continue
                for st in msg.status:
                    if not st.name.startswith("/") or st.name.count("/") != 1:
                        continue      # another (namespaced) graph's node
                    node = st.name[1:]
                    diags.setdefault(node, []).append(
                        ((m.log_time) * 1e-9, {kv.key: kv.value for kv in st.values}))
    return counts, diags, height


def counter_delta(diags: dict[str, list[tuple[float, dict]]], node: str, key: str,
                  a: float, b: float) -> float | None:
    """Increase of a cumulative diagnostics counter over [a, b] (linear between the 1 Hz samples)."""
    pts = []
    for t, v in diags.get(node, []):
        try:
            pts.append((t, float(v[key])))
        except (KeyError, ValueError):
            continue
    if len(pts) < 2 or pts[0][0] > a + 1.5 or pts[-1][0] < b - 1.5:
        return None
    ts, vs = np.array(pts).T
    return float(np.interp(b, ts, vs) - np.interp(a, ts, vs))


#: topics whose count comes from the publisher's own counter (the recorder misses best-effort
#: samples under load); everything else is counted in the bag
TOPIC_COUNTERS = {N.STATE: ("mocap_ingest", "accepted"), N.MOCAP_POSE: ("mocap_ingest", "accepted"),
                  N.ACTUATORS: ("actuator_allocator", "commands")}


def topic_counts(bag_counts: dict[str, int], diags: dict, a: float, b: float,
                 setpoints: int) -> tuple[dict[str, float], dict[str, str]]:
    out: dict[str, float] = {t: float(n) for t, n in bag_counts.items()}
    src = {t: "bag" for t in out}
    for topic, (node, key) in TOPIC_COUNTERS.items():
        d = counter_delta(diags, node, key, a, b)
        if d is not None:
            out[topic], src[topic] = d, f"{node}.{key}"
    out[N.SETPOINT], src[N.SETPOINT] = float(setpoints), "runner"
    return out, src


def messages(proc: str, counts: dict[str, float], diags: dict, a: float, b: float
             ) -> tuple[float, float, list[str]]:
    tin, tout, cin, cout = WIRING[proc]
    notes = []
    n_in = float(sum(counts.get(t, 0) for t in tin))
    n_out = float(sum(counts.get(t, 0) for t in tout))
    for group, side in ((cin, "in"), (cout, "out")):
        for node, key, fallback in group:
            d = counter_delta(diags, node, key, a, b)
            if d is None:
                d = float(counts.get(fallback, 0)) if fallback else 0.0
                notes.append(f"{node}.{key} missing: used {fallback or 0}")
            if side == "in":
                n_in += d
            else:
                n_out += d
    return n_in, n_out, notes


# ----------------------------------------------------------------------------- modes
def mode_changes(log_path: Path) -> list[tuple[float, str, str]]:
    """(wall time, from, to) of every 'mode A -> B' line in the controller's log."""
    import re

    pat = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*attitude_controller\]: mode (\w+) -> (\w+)")
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return []
    return [(float(m.group(1)), m.group(2), m.group(3)) for m in pat.finditer(text)]


def armed_share(changes: list[tuple[float, str, str]], a: float, b: float) -> tuple[float, list]:
    """Fraction of [a, b] in ARMED, and the changes inside the window."""
    mode, t, armed = "DISARMED", a, 0.0
    for tc, _, to in changes:
        if tc <= a:
            mode = to
    inside = [c for c in changes if a < c[0] < b]
    for tc, _, to in inside:
        armed += (tc - t) if mode == "ARMED" else 0.0
        mode, t = to, tc
    armed += (b - t) if mode == "ARMED" else 0.0
    return armed / max(b - a, 1e-9), [(round(tc - a, 2), f"{fr}->{to}") for tc, fr, to in inside]


def armed_now(log_path: Path) -> bool:
    ch = mode_changes(log_path)
    return bool(ch) and ch[-1][2] == "ARMED"
