"""bag_record / bag_play / bag_recover as installed executables over DDS: recording from live
publishers read back by rosbags and mcap, zero loss at 5000 msg/s, kill -9 + recover, replay
rates, pause/resume, remap, and /clock driving a node on simulated time."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ductopus_interfaces.msg import AttitudeSetpoint, AttitudeState, EsoState, SlotArray, SlotState
from mcap_ros2.reader import read_ros2_messages
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from ductopus_ros import names
from ductopus_ros.core.recording import msg_definitions as md
from ductopus_ros.core.recording.mcap_scan import scan_mcap
from ductopus_ros.core.recording.metadata import TopicInfo, read_metadata
from ductopus_ros.core.recording.qos import QosProfile
from ductopus_ros.core.recording.writer import BagWriter
from harness import LIB, NodeProcess, wait_until

ROOT = Path(__file__).resolve().parents[1]
BENCH = "ductopus_ros.bench.record"   # its --publisher, run as python -m from ROOT
RECORDER = "rosbag2_recorder"
PLAYER = "rosbag2_player"


def recorder(tmp: Path, *args: str, name: str = "bag") -> tuple[NodeProcess, Path]:
    out = tmp / name
    return NodeProcess("bag_record", name=RECORDER, args=["-o", str(out), *args],
                       vehicle_params=False, log_dir=tmp), out


def wait_subscribed(proc: NodeProcess, topics: list[str], timeout: float = 20.0) -> None:
    for t in topics:
        proc.wait_log(f"Subscribed to topic '{t}'", timeout)


def test_cli_errors_are_clear_and_exit_2(tmp_path: Path) -> None:
    cases = [(["bag_record"], "nothing to record"),
             (["bag_record", "-a", "-s", "sqlite3"], "'sqlite3' is not available"),
             (["bag_record", "-e", "(", "-o", str(tmp_path / "x")], "not a valid regex"),
             (["bag_play", str(tmp_path / "missing")], "neither a bag directory"),
             (["bag_play", str(tmp_path), "-r", "0"], "must be > 0")]
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("x")
    cases.append((["bag_record", "-a", "-o", str(tmp_path / "full")], "not empty"))
    for argv, text in cases:
        out = subprocess.run([str(LIB / argv[0]), *argv[1:]], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 2, (argv, out.stdout, out.stderr)
        assert text in out.stderr, (argv, out.stderr)
        assert "Traceback" not in out.stderr


def test_recording_live_publishers_reads_back_in_both_readers(peer, procs, tmp_path: Path) -> None:
    state_pub = peer.publisher(AttitudeState, names.STATE, names.QOS_STREAM)
    sp_pub = peer.publisher(AttitudeSetpoint, names.SETPOINT, names.QOS_RELIABLE)
    eso_pub = peer.publisher(EsoState, names.ESO, QoSProfile(depth=50))
    slots_pub = peer.publisher(SlotArray, names.SLOT_STATE, names.QOS_LATCHED)
    # published before the recorder exists: the recorder must get it through transient local
    slots_pub.publish(SlotArray(slots=[SlotState(slot=i + 1) for i in range(8)], total_load=0.065,
                                last_event="attached 65 g on slot 3"))
    rec, bag = recorder(tmp_path, names.STATE, names.SETPOINT, names.ESO, names.SLOT_STATE)
    procs.append(rec.start())
    rec.wait_discoverable(peer)
    wait_subscribed(rec, ["/" + names.STATE, "/" + names.SETPOINT, "/" + names.ESO,
                          "/" + names.SLOT_STATE])
    for p in (state_pub, sp_pub, eso_pub):
        wait_until(lambda p=p: p.get_subscription_count() >= 1, 10, what="recorder to match")
    t_begin = time.time_ns()
    n = 300
    for k in range(n):
        state_pub.publish(AttitudeState(roll=0.001 * k, frame_number=k, tracking_valid=True))
        sp_pub.publish(AttitudeSetpoint(roll=-0.002 * k, thrust=15.6))
        eso_pub.publish(EsoState(z3=[float(k), 0.0, -1.0], steps=k))
        threading.Event().wait(0.002)  # pacing ~400 Hz, not a synchronisation
    for p in (sp_pub, eso_pub, slots_pub):
        assert p.wait_for_all_acked(Duration(seconds=10))
    t_end = time.time_ns()
    rec.stop_clean()
    assert "wrote" in rec.log()

    store = get_typestore(Stores.ROS2_JAZZY)
    with Rosbag2Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        for c in conns.values():
            if c.msgtype.startswith("ductopus_interfaces/"):
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        counts = {t: c.msgcount for t, c in conns.items()}
        got: dict[str, list] = {t: [] for t in conns}
        stamps = []
        for conn, t_ns, raw in reader.messages():
            got[conn.topic].append(store.deserialize_cdr(raw, conn.msgtype))
            stamps.append(t_ns)
        slots_qos = conns["/" + names.SLOT_STATE].ext.offered_qos_profiles[0]
        state_qos = conns["/" + names.STATE].ext.offered_qos_profiles[0]
        state_hash = conns["/" + names.STATE].digest
    assert counts["/" + names.SETPOINT] == n and counts["/" + names.ESO] == n
    assert counts["/" + names.SLOT_STATE] == 1
    assert n * 0.97 <= counts["/" + names.STATE] <= n      # best effort: loopback may drop a few
    assert [m.steps for m in got["/" + names.ESO]] == list(range(n))
    assert got["/" + names.ESO][123].z3[0] == 123.0
    assert got["/" + names.SETPOINT][200].roll == pytest.approx(-0.4)
    assert got["/" + names.SETPOINT][200].thrust == pytest.approx(15.6)
    frames = [m.frame_number for m in got["/" + names.STATE]]
    assert frames == sorted(set(frames))
    assert all(m.roll == pytest.approx(0.001 * m.frame_number) for m in got["/" + names.STATE])
    slots = got["/" + names.SLOT_STATE][0]
    assert slots.total_load == pytest.approx(0.065) and slots.last_event == "attached 65 g on slot 3"
    # the publishers' QoS as offered, and the hash DDS advertised (= rosidl's .json hash)
    assert (slots_qos.reliability.name, slots_qos.durability.name) == ("RELIABLE", "TRANSIENT_LOCAL")
    assert state_qos.reliability.name == "BEST_EFFORT"
    assert state_hash == md.type_description_hash("ductopus_interfaces/msg/AttitudeState")
    assert state_hash == str(peer.node.get_publishers_info_by_topic("/" + names.STATE)[0].topic_type_hash)
    # log time = receive time on this machine's clock; the latched sample came before t_begin
    assert all(t_begin - 30e9 < s < t_end + 1e9 for s in stamps)

    decoded = list(read_ros2_messages(str(bag / "bag_0.mcap")))
    by_topic: dict[str, list] = {}
    for d in decoded:
        by_topic.setdefault(d.channel.topic, []).append(d)
    assert {t: len(v) for t, v in by_topic.items()} == counts
    assert [d.ros_msg.steps for d in by_topic["/" + names.ESO]] == list(range(n))
    # MCAP sequence = the publisher's sequence number: consecutive for a lossless topic
    seq = [d.sequence_count for d in by_topic["/" + names.ESO]]
    assert seq == list(range(seq[0], seq[0] + n)) and seq[0] > 0
    assert all(d.publish_time_ns <= d.log_time_ns for d in decoded)
    meta = read_metadata(bag)
    assert meta["version"] == 9 and meta["message_count"] == sum(counts.values())


def _bench_publisher(topics: int, rate: float, duration: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", BENCH, "--publisher", "--topics", str(topics),
                             "--rate", str(rate), "--duration", str(duration)],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)


def _sequences(bag: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    with AnyReader([bag]) as r:
        for conn, _t, raw in r.messages():
            out.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype).data)
    return out


def test_records_5000_msgs_per_s_over_10_topics_without_loss(peer, procs, tmp_path: Path) -> None:
    topics = [f"/bench/seq_{i:02d}" for i in range(10)]
    # -a with -x: every topic but the graph's own (/rosout, /parameter_events of all nodes)
    # and split every second: the sequences must run on across the files without a gap
    rec, bag = recorder(tmp_path, "-a", "-x", "^/(rosout|parameter_events)$",
                        "--storage-preset-profile", "zstd_fast", "--max-bag-duration", "1")
    procs.append(rec.start())
    rec.wait_discoverable(peer)
    pub = _bench_publisher(10, 500.0, 2.5)
    out, _ = pub.communicate(timeout=60)
    result = json.loads(out.strip().splitlines()[-1])
    assert "error" not in result and result["acked"], rec.log()
    rec.stop_clean(timeout=60)     # a loaded machine may leave a backlog to write on Ctrl-C
    sent = result["sent_per_topic"]
    assert sent == 1250   # the rate reached is the benchmark's business (ductopus_ros/bench/record.py)
    seqs = _sequences(bag)
    assert sorted(seqs) == topics
    for t in topics:
        assert seqs[t] == list(range(sent)), f"{t}: lost {sent - len(set(seqs[t]))}"
    meta = read_metadata(bag)
    assert len(meta["relative_file_paths"]) >= 3
    assert meta["relative_file_paths"] == [f"bag_{i}.mcap" for i in range(len(meta["files"]))]
    assert sum(f["message_count"] for f in meta["files"]) == 10 * sent
    assert all(f["message_count"] > 0 for f in meta["files"])   # idle start is not a file


def test_kill9_then_recover_keeps_everything_up_to_last_chunk(peer, procs, tmp_path: Path) -> None:
    topics = ["/bench/seq_00", "/bench/seq_01"]
    rec, bag = recorder(tmp_path, "-e", "^/bench/seq_", "--chunk-max-age", "0.2")
    procs.append(rec.start())
    rec.wait_discoverable(peer)
    pub = _bench_publisher(2, 500.0, 6.0)
    assert pub.stdout is not None
    for line in pub.stdout:      # DDS may print warnings of its own before the protocol lines
        if line.strip() == "START":
            break
    else:
        raise AssertionError("the publisher ended without starting")
    t_start = time.monotonic()
    mcap = bag / "bag_0.mcap"
    # kill once at least 3 chunks are on disk (each ~0.2 s of data)
    wait_until(lambda: mcap.exists() and len(scan_mcap(mcap).messages) >= 600, 20,
               what="three chunks on disk")
    pub_running_at_kill = pub.poll() is None
    rec.kill9()
    t_kill = time.monotonic()
    pub.kill()
    pub.wait(10)
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(FileNotFoundError, match="metadata"):
        Rosbag2Reader(bag).open()
    on_disk = len(scan_mcap(mcap).messages)
    out = subprocess.run([str(LIB / "bag_recover"), str(bag), "--quiet"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert f"kept {on_disk} messages" in out.stdout
    seqs = _sequences(bag)                      # rosbags through the rebuilt metadata.yaml
    decoded = [m.ros_msg.data for m in read_ros2_messages(str(mcap))]
    assert sum(len(v) for v in seqs.values()) == len(decoded) == on_disk
    for t in topics:
        # everything up to the last complete chunk: no gap from the first message on
        assert seqs[t] == list(range(len(seqs[t])))
    # the kill came while the publisher was still sending (what is lost is only the tail; the
    # bound of that tail, one chunk age, is checked deterministically in test_rosbag2_format)
    assert t_kill - t_start < 6.0 and pub_running_at_kill


def _write_replay_bag(path: Path, duration_s: float) -> tuple[Path, int]:
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        for name, ty, qos in (
                (names.STATE, "ductopus_interfaces/msg/AttitudeState", names.QOS_STREAM),
                (names.SETPOINT, "ductopus_interfaces/msg/AttitudeSetpoint", names.QOS_RELIABLE),
                (names.SLOT_STATE, "ductopus_interfaces/msg/SlotArray", names.QOS_LATCHED)):
            rel = "best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
            dur = "transient_local" if qos.durability.name == "TRANSIENT_LOCAL" else "volatile"
            w.add_topic(TopicInfo("/" + name, ty, md.concatenated_definition(ty),
                                     (QosProfile(depth=qos.depth, reliability=rel, durability=dur),),
                                     md.type_description_hash(ty)))
        for k in range(int(duration_s * 200)):
            t = t0 + k * 5_000_000
            w.write("/" + names.STATE, t, serialize_message(AttitudeState(frame_number=k)))
            if k % 4 == 0:
                w.write("/" + names.SETPOINT, t + 1, serialize_message(AttitudeSetpoint(roll=0.01 * k)))
            if k % 40 == 0:
                w.write("/" + names.SLOT_STATE, t + 2, serialize_message(SlotArray(total_load=0.001 * k)))
    return path, t0


def _rate(times: list[float]) -> float:
    """Send rate from the median gap: a player that was held up for a moment catches up in a burst
    (as rosbag2's does), which skews a mean over a short window but not the median gap."""
    import numpy as np

    return 1.0 / float(np.median(np.diff(times)))


class Stamped:
    """Subscription keeping each message's DDS source timestamp (s): when the player sent it,
    independent of how late this busy test process gets to run its callback."""

    def __init__(self, peer, msg_type, topic: str, qos) -> None:
        self.messages: list = []
        self.times: list[float] = []
        self.sub = peer.node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg, info) -> None:
        self.messages.append(msg)
        self.times.append(info["source_timestamp"] / 1e9)

    def __len__(self) -> int:
        return len(self.messages)

    def wait_count(self, n: int, timeout: float) -> None:
        wait_until(lambda: len(self.messages) >= n, timeout, what=f"{n} on {self.sub.topic_name}")


def test_replay_reproduces_rates_and_clock_drives_node_on_sim_time(peer, procs, tmp_path: Path) -> None:
    bag, t0 = _write_replay_bag(tmp_path / "flight", 4.0)
    reliable = QoSProfile(depth=1000)
    state = Stamped(peer, AttitudeState, "/replay/state",
                    QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    setpoint = Stamped(peer, AttitudeSetpoint, "/" + names.SETPOINT, reliable)
    slots = peer.collect(SlotArray, "/" + names.SLOT_STATE, names.QOS_LATCHED)
    clock = peer.collect(Clock, names.CLOCK, QoSProfile(depth=100))
    # a node on simulated time: the recorder with --use-sim-time stamps what it logs with /clock
    rec, sim_bag = recorder(tmp_path, "/replay/state", "--use-sim-time", name="sim")
    procs.append(rec.start())
    rec.wait_discoverable(peer)
    player = NodeProcess("bag_play", name=PLAYER, vehicle_params=False, log_dir=tmp_path,
                         args=[str(bag), "-p", "--clock", "100", "--remap", "/state:=/replay/state",
                               "--topics", "/state", "/control/setpoint"])
    procs.append(player.start())
    player.wait_discoverable(peer)
    wait_subscribed(rec, ["/replay/state"])
    wait_until(lambda: peer.node.count_publishers("/replay/state") >= 1 and
               peer.node.count_publishers("/" + names.SETPOINT) >= 1, 10, what="player publishers")
    # start paused: /clock holds the bag's first time
    clock.wait_count(10, 10)
    assert {c.clock.sec * 10**9 + c.clock.nanosec for c in clock.messages[:10]} == {t0}
    assert len(state) == 0
    res = peer.call(Trigger, names.BAG_RESUME, Trigger.Request())
    assert res.success and res.message == "resumed"
    wait_until(lambda: not player.running(), 20, what="player to finish the bag")
    assert player.popen.returncode == 0, player.log()
    setpoint.wait_count(200, 5)
    assert len(setpoint) == 200 and len(slots) == 0         # --topics left slots/state out
    state.wait_count(784, 10)                               # best effort (as recorded): >= 98 %
    assert _rate(state.times) == pytest.approx(200.0, rel=0.02)
    assert _rate(setpoint.times) == pytest.approx(50.0, rel=0.02)
    assert [m.roll for m in setpoint.messages[:3]] == pytest.approx([0.0, 0.04, 0.08])
    rec.stop_clean()
    stamps = [m.log_time_ns for m in read_ros2_messages(str(sim_bag / "sim_0.mcap"))]
    assert len(stamps) >= 0.98 * 800
    # sim time = bag time (2023), not wall time: within one /clock period of the bag's range
    assert min(stamps) >= t0 and max(stamps) <= t0 + 4 * 10**9 + 20_000_000


def test_play_rate_offset_pause_and_toggle(peer, procs, tmp_path: Path) -> None:
    # 5.5 s of playback at x2: the pause must land while the player is still playing even when
    # this loaded machine takes a second or two to serve the first service calls
    bag, t0 = _write_replay_bag(tmp_path / "flight", 12.0)
    setpoint = Stamped(peer, AttitudeSetpoint, "/" + names.SETPOINT, QoSProfile(depth=1000))
    clock = Stamped(peer, Clock, names.CLOCK, QoSProfile(depth=1000))
    player = NodeProcess("bag_play", name=PLAYER, vehicle_params=False, log_dir=tmp_path,
                         args=[str(bag / "flight_0.mcap"), "-r", "2", "--start-offset", "1.0",
                               "--clock", "200", "--topics", "/control/setpoint", "-p"])
    procs.append(player.start())
    player.wait_discoverable(peer)
    wait_until(lambda: peer.node.count_publishers("/" + names.SETPOINT) >= 1, 10, what="publisher")
    # discover the three services while paused: playback lasts 1 s once resumed, and a client's
    # first discovery on a loaded machine can take longer than that
    services = {"/" + n for n in (names.BAG_PAUSE, names.BAG_RESUME, names.BAG_TOGGLE_PAUSED)}
    wait_until(lambda: services <= {n for n, _ in peer.node.get_service_names_and_types()}, 20,
               what="the player's services")
    assert peer.call(Trigger, names.BAG_TOGGLE_PAUSED, Trigger.Request()).message == "resumed"
    setpoint.wait_count(20, 10)
    assert peer.call(Trigger, names.BAG_PAUSE, Trigger.Request()).message == "paused"
    t_paused = time.time()
    # judged by when the player sent them (source timestamps), not when this process got them
    wait_until(lambda: sum(t > t_paused for t in clock.times) >= 40, 10,
               what="0.2 s of /clock while paused")
    frozen = {c.clock.sec * 10**9 + c.clock.nanosec
              for c, t in zip(list(clock.messages), list(clock.times), strict=False) if t > t_paused}
    assert len(frozen) == 1
    t_resume = time.time()
    assert peer.call(Trigger, names.BAG_TOGGLE_PAUSED, Trigger.Request()).message == "resumed"
    wait_until(lambda: not player.running(), 20, what="player to finish")
    assert player.popen.returncode == 0, player.log()
    # offset 1.0 s skips setpoints k = 0..196 (every 4th of 200 Hz): 550 of 600 remain
    # (acknowledged by DDS before the player left; this busy process may still be delivering)
    setpoint.wait_count(550, 10)
    assert len(setpoint) == 550
    assert setpoint.messages[0].roll == pytest.approx(2.0)
    before = [t for t in setpoint.times if t < t_paused]
    after = [t for t in setpoint.times if t > t_resume]
    assert len(before) + len(after) == 550             # nothing sent while paused
    # rate x2: 50 Hz in the bag are sent at 100 Hz, before and after the pause
    assert _rate(before) == pytest.approx(100.0, rel=0.05)
    assert _rate(after) == pytest.approx(100.0, rel=0.02)


def test_qos_rules_match_rosbag2_adaptation(tmp_path: Path) -> None:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy

    from ductopus_ros.nodes.bag_play import offer_for_replay
    from ductopus_ros.nodes.bag_record import adapt_request, load_qos_overrides, record_of

    latched, stream = names.QOS_LATCHED, names.QOS_STREAM
    # request: reliable / transient local only when every publisher offers it; keep-all history
    req = adapt_request([latched, latched], 0)
    assert (req.reliability, req.durability, req.history) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.KEEP_ALL)
    mixed = adapt_request([latched, stream], 0)
    assert (mixed.reliability, mixed.durability, mixed.history, mixed.depth) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE, HistoryPolicy.KEEP_LAST, 1000)
    # offers as stored, and the replay offer built back from them
    rec = record_of(latched)
    assert (rec.history, rec.depth, rec.reliability, rec.durability) == (
        "keep_last", 1, "reliable", "transient_local")
    replay = offer_for_replay([rec, rec])
    assert (replay.reliability, replay.durability, replay.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 10)
    disagree = offer_for_replay([rec, record_of(stream)])
    assert (disagree.reliability, disagree.durability) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)       # the default profile
    path = tmp_path / "qos.yaml"
    path.write_text("/state:\n  reliability: best_effort\n  depth: 5\n")
    assert load_qos_overrides(str(path))["/state"].reliability == "best_effort"
    path.write_text("/state:\n  reliability: sometimes\n")
    with pytest.raises(SystemExit, match="sometimes"):
        load_qos_overrides(str(path))
