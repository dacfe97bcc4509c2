"""rosbag2 MCAP bags written by ductopus_ros.core.recording.writer, read back by independent readers
(rosbags as a bag directory, mcap + mcap-ros2-support), in Jazzy's exact form; recovery of
truncated files; clear errors for empty and corrupt ones."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from ductopus_interfaces.msg import AttitudeState, SlotArray, SlotState
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import UInt64

from ductopus_ros.core.recording import msg_definitions as md
from ductopus_ros.core.recording.mcap_scan import scan_mcap
from ductopus_ros.core.recording.metadata import BagError, TopicInfo, parse_qos_yaml, qos_yaml, read_metadata
from ductopus_ros.core.recording.qos import QosProfile, QosTime
from ductopus_ros.core.recording.reader import BagReader
from ductopus_ros.core.recording.recovery import recover_bag
from ductopus_ros.core.recording.writer import BagWriter, WriterOptions

STATE_T = "ductopus_interfaces/msg/AttitudeState"
SLOTS_T = "ductopus_interfaces/msg/SlotArray"
U64_T = "std_msgs/msg/UInt64"
T0 = 1_750_000_000_000_000_000
ROOT = Path(__file__).resolve().parents[1]

BEST_EFFORT = QosProfile(history="unknown", depth=0, reliability="best_effort",
                            durability="volatile", deadline=QosTime(), lifespan=QosTime(),
                            liveliness="automatic", liveliness_lease_duration=QosTime())
LATCHED = QosProfile(depth=1, reliability="reliable", durability="transient_local")


def topic(name: str, type_name: str, *qos: QosProfile) -> TopicInfo:
    return TopicInfo(name, type_name, md.concatenated_definition(type_name), tuple(qos),
                        md.type_description_hash(type_name))


def write_flight(path: Path, n: int = 300, **opts) -> Path:
    with BagWriter(path, WriterOptions(**opts)) as w:
        w.add_topic(topic("/state", STATE_T, BEST_EFFORT))
        w.add_topic(topic("/slots/state", SLOTS_T, LATCHED))
        for k in range(n):
            st = AttitudeState(roll=0.001 * k, yaw=-0.5, frame_number=k, tracking_valid=k % 2 == 0)
            st.header.frame_id = "ned"
            st.header.stamp.sec, st.header.stamp.nanosec = 17, k
            w.write("/state", T0 + k * 5_000_000, serialize_message(st), T0 + k * 5_000_000 - 300)
            if k % 100 == 0:
                arr = SlotArray(slots=[SlotState(slot=i + 1, declared_mass=0.01 * i)
                                       for i in range(8)], total_load=0.025 * (k // 100),
                                last_event=f"attach {k}")
                w.write("/slots/state", T0 + k * 5_000_000 + 1, serialize_message(arr))
    return path


def test_metadata_yaml_is_version_9_in_jazzy_key_order(tmp_path: Path) -> None:
    bag = write_flight(tmp_path / "flight")
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = doc["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time",
                          "message_count", "topics_with_message_count", "compression_format",
                          "compression_mode", "relative_file_paths", "files", "custom_data",
                          "ros_distro"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy" and info["custom_data"] is None
    assert info["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert info["duration"] == {"nanoseconds": 299 * 5_000_000}
    assert info["message_count"] == 303
    assert info["relative_file_paths"] == ["flight_0.mcap"]
    assert info["files"] == [{"path": "flight_0.mcap",
                              "starting_time": {"nanoseconds_since_epoch": T0},
                              "duration": {"nanoseconds": 299 * 5_000_000}, "message_count": 303}]
    state = info["topics_with_message_count"][0]
    assert list(state) == ["topic_metadata", "message_count"] and state["message_count"] == 300
    assert list(state["topic_metadata"]) == ["name", "type", "serialization_format",
                                             "offered_qos_profiles", "type_description_hash"]
    assert state["topic_metadata"]["type"] == STATE_T
    assert state["topic_metadata"]["serialization_format"] == "cdr"
    # Jazzy (v9) writes QoS policies as names and infinite durations as RMW_DURATION_INFINITE
    assert state["topic_metadata"]["offered_qos_profiles"] == [{
        "history": "unknown", "depth": 0, "reliability": "best_effort", "durability": "volatile",
        "deadline": {"sec": 9223372036, "nsec": 854775807},
        "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "automatic",
        "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
        "avoid_ros_namespace_conventions": False}]
    assert state["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert len(state["topic_metadata"]["type_description_hash"]) == 7 + 64
    # yaml-cpp layout: block style, two-space indent, '- ' items, '~' for null, "" for empty
    text = (bag / "metadata.yaml").read_text()
    assert text.startswith("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n")
    assert '  compression_format: ""\n' in text and "  custom_data: ~\n" in text
    assert "    - topic_metadata:\n        name: /state\n" in text


def test_mcap_header_schema_and_channel_records_are_rosbag2_form(tmp_path: Path) -> None:
    bag = write_flight(tmp_path / "flight")
    with open(bag / "flight_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {STATE_T, SLOTS_T}
    sch = schemas[SLOTS_T]
    assert sch.encoding == "ros2msg"
    text = sch.data.decode()
    source = (ROOT / "msg_defs" / "msg" / "SlotArray.msg").read_text()
    assert text.startswith(source.rstrip("\n") + "\n" + "=" * 80 + "\n")
    # every dependency once, introduced by 80 '=' and 'MSG: pkg/Type' spelled as in the fields
    headers = [ln for ln in text.splitlines() if ln.startswith("MSG: ")]
    assert sorted(headers) == ["MSG: builtin_interfaces/Time", "MSG: ductopus_interfaces/SlotState",
                               "MSG: geometry_msgs/Vector3", "MSG: std_msgs/Header"]
    assert text.count("=" * 80 + "\n") == 4
    chans = {c.topic: c for c in summary.channels.values()}
    assert chans["/state"].message_encoding == "cdr"
    assert set(chans["/state"].metadata) == {"offered_qos_profiles", "topic_type_hash"}
    assert yaml.safe_load(chans["/slots/state"].metadata["offered_qos_profiles"]) == [
        LATCHED.to_dict()]
    assert chans["/state"].metadata["topic_type_hash"] == md.type_description_hash(STATE_T)
    assert summary.statistics.message_count == 303
    ser = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert ser["version"] == 9 and ser["message_count"] == 303
    assert set(meta["rosbag2"]) == {"serialized_metadata"} and ser["ros_distro"] == "jazzy"


def test_rosbags_reads_bag_directory_with_custom_types_from_stored_definitions(tmp_path: Path) -> None:
    bag = write_flight(tmp_path / "flight")
    store = get_typestore(Stores.ROS2_JAZZY)
    with Rosbag2Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgcount for t, c in conns.items()} == {"/state": 300, "/slots/state": 3}
        assert reader.message_count == 303 and reader.duration == 299 * 5_000_000 + 1
        qos = conns["/slots/state"].ext.offered_qos_profiles[0]
        assert (qos.depth, qos.durability.name, qos.reliability.name) == (1, "TRANSIENT_LOCAL", "RELIABLE")
        # the custom types are not in rosbags' store: register them from the schema text only
        for c in conns.values():
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        rolls, frames, loads, events = [], [], [], []
        for conn, t, raw in reader.messages():
            m = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/state":
                rolls.append(m.roll)
                frames.append(m.frame_number)
                assert m.header.frame_id == "ned" and m.header.stamp.nanosec == m.frame_number
                assert m.tracking_valid == (m.frame_number % 2 == 0)
                assert t == T0 + m.frame_number * 5_000_000
            else:
                loads.append(m.total_load)
                events.append(m.last_event)
                assert [s.slot for s in m.slots] == list(range(1, 9))
                assert m.slots[7].declared_mass == pytest.approx(0.07)
    assert frames == list(range(300))
    assert rolls[123] == pytest.approx(0.123)
    assert loads == pytest.approx([0.0, 0.025, 0.05]) and events == ["attach 0", "attach 100", "attach 200"]
    with AnyReader([bag]) as any_reader:  # the high-level reader does the registration itself
        assert sum(1 for _ in any_reader.messages()) == 303


def test_mcap_ros2_decoder_reads_every_message_with_values(tmp_path: Path) -> None:
    bag = write_flight(tmp_path / "flight", compression="zstd", chunk_size_bytes=8192)
    with open(bag / "flight_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert len(summary.chunk_indexes) > 3
    out = list(read_ros2_messages(str(bag / "flight_0.mcap")))
    assert len(out) == 303
    states = [m for m in out if m.channel.topic == "/state"]
    assert [m.ros_msg.frame_number for m in states] == list(range(300))
    assert states[250].ros_msg.roll == pytest.approx(0.25)
    assert states[250].ros_msg.yaw == pytest.approx(-0.5)
    assert states[250].publish_time_ns == states[250].log_time_ns - 300
    slots = [m.ros_msg for m in out if m.channel.topic == "/slots/state"]
    assert [s.total_load for s in slots] == pytest.approx([0.0, 0.025, 0.05])
    assert math.isclose(slots[2].slots[3].declared_mass, 0.03)


def test_split_by_size_and_duration_keeps_every_message_in_order(tmp_path: Path) -> None:
    bag = write_flight(tmp_path / "sized", n=3000, max_bag_size_bytes=100_000,
                       chunk_size_bytes=16_384)
    info = read_metadata(bag)
    assert len(info["relative_file_paths"]) >= 3
    assert info["relative_file_paths"] == [f"sized_{i}.mcap" for i in range(len(info["files"]))]
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"] == 3030
    with AnyReader([bag]) as r:
        frames = [r.deserialize(raw, c.msgtype).frame_number for c, t, raw in r.messages()
                  if c.topic == "/state"]
    assert frames == list(range(3000))
    # duration split with an injected clock: 1 s per message (t = 1, 2, ...), a new file 10 s
    # after the first message of the current one, as rosbag2 counts it
    clock = iter(range(1, 100)).__next__
    w = BagWriter(tmp_path / "timed", WriterOptions(max_bag_duration_s=10.0), clock=clock)
    w.add_topic(topic("/n", U64_T, LATCHED))
    for k in range(35):
        w.write("/n", T0 + k, serialize_message(UInt64(data=k)))
    info = w.close()
    assert [f["message_count"] for f in info["files"]] == [10, 10, 10, 5]
    values = [m.ros_msg.data for f in info["relative_file_paths"]
              for m in read_ros2_messages(str(tmp_path / "timed" / f))]
    assert values == list(range(35))


def _write_until_killed(path: Path, n: int, flush_every: int) -> tuple[BagWriter, list[int]]:
    """Write n messages, closing a chunk every flush_every; return the file size after each
    chunk (what is on disk for sure) — the writer is then abandoned, as by kill -9."""
    w = BagWriter(path, WriterOptions(chunk_size_bytes=1 << 24, chunk_max_age_s=3600))
    w.add_topic(topic("/n", U64_T, LATCHED))
    sizes = []
    for k in range(n):
        w.write("/n", T0 + k * 1000, serialize_message(UInt64(data=k)))
        if (k + 1) % flush_every == 0:
            w.flush()
            sizes.append(w.current_path.stat().st_size)
    return w, sizes


@pytest.mark.parametrize("cut_into_chunk", [0, 9, 500])
def test_truncated_file_recovers_every_complete_chunk(tmp_path: Path, cut_into_chunk: int) -> None:
    bag = tmp_path / "crash"
    w, sizes = _write_until_killed(bag, 1050, 100)      # 10 chunks on disk, 50 messages open
    mcap = w.current_path
    cut = sizes[6] + cut_into_chunk                      # 7 complete chunks, then a partial one
    os.truncate(mcap, cut)
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(FileNotFoundError, match="metadata"):
        Rosbag2Reader(bag).open()
    report = recover_bag(bag)
    assert report.messages_kept == 700 and report.per_topic == {"/n": 700}
    assert report.files_rewritten == ("crash_0.mcap",)
    assert (bag / "crash_0.mcap.truncated").stat().st_size == cut
    with AnyReader([bag]) as r:
        values = [r.deserialize(raw, c.msgtype).data for c, t, raw in r.messages()]
    assert values == list(range(700))
    assert [m.ros_msg.data for m in read_ros2_messages(str(mcap))] == list(range(700))
    assert read_metadata(bag)["message_count"] == 700


def test_chunk_is_on_disk_within_max_age_without_close(tmp_path: Path) -> None:
    now = [0.0]
    w = BagWriter(tmp_path / "age", WriterOptions(chunk_max_age_s=0.5), clock=lambda: now[0])
    w.add_topic(topic("/n", U64_T, LATCHED))
    start = w.current_path.stat().st_size
    for k in range(40):                          # 40 messages over 0.39 s: chunk still open
        now[0] = k * 0.01
        w.write("/n", T0 + k, serialize_message(UInt64(data=k)))
    assert w.current_path.stat().st_size == start
    now[0] = 0.6                                 # idle timer tick past the age: chunk written
    w.poll()
    res = scan_mcap(w.current_path)
    assert len(res.messages) == 40 and res.chunks_ok == 1 and not res.complete


def test_empty_and_corrupt_files_give_clear_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "empty_0.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        recover_bag(empty)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"this is not a bag" * 10)
    with pytest.raises(BagError, match="not an MCAP file"):
        recover_bag(junk)
    with pytest.raises(BagError, match="no .mcap file"):
        recover_bag(tmp_path)
    # a chunk with a flipped byte fails its CRC: the scan keeps what came before and says why
    bag = tmp_path / "flip"
    w, sizes = _write_until_killed(bag, 300, 100)
    data = bytearray(w.current_path.read_bytes())
    data[sizes[1] + 200] ^= 0xFF
    w.current_path.write_bytes(bytes(data))
    report = recover_bag(bag, keep_backup=False)
    assert report.messages_kept == 200 and report.chunks_dropped == 1
    assert any("CRC" in p or "damaged" in p for p in report.problems)
    # the CLI: exit 2 and the reason on stderr, no traceback
    cli = [sys.executable, "-m", "ductopus_ros.tools.bag_recover", "--quiet"]
    out = subprocess.run([*cli, str(empty)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "empty" in out.stderr and "Traceback" not in out.stderr
    ok = subprocess.run([*cli, str(bag)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "kept 200 messages" in ok.stdout


def test_reader_refuses_truncated_file_with_hint_and_reads_bare_mcap(tmp_path: Path) -> None:
    bag = tmp_path / "t"
    w, sizes = _write_until_killed(bag, 200, 100)
    with pytest.raises(BagError, match="bag_recover"):
        BagReader(bag)
    recover_bag(bag)
    reader = BagReader(bag / "t_0.mcap")
    assert reader.message_counts() == {"/n": 200}
    assert [m.log_time_ns for m in reader.messages()][:2] == [T0, T0 + 1000]


def test_qos_profiles_of_older_metadata_versions_parse_to_names() -> None:
    # version <= 8 stored the rmw enum integers, and Foxy-era Fast DDS "infinite" durations
    old = QosProfile.from_dict({"history": 3, "depth": 0, "reliability": 2, "durability": 1,
                                   "deadline": {"sec": 2147483647, "nsec": 4294967295},
                                   "lifespan": {"sec": 0, "nsec": 0}, "liveliness": 1,
                                   "liveliness_lease_duration": {"sec": 2147483647, "nsec": 4294967295},
                                   "avoid_ros_namespace_conventions": False})
    assert (old.history, old.reliability, old.durability, old.liveliness) == (
        "unknown", "best_effort", "transient_local", "automatic")
    assert old.deadline == QosTime() and old.lifespan == QosTime(0, 0)
    assert parse_qos_yaml(qos_yaml([old])) == [old]
    with pytest.raises(ValueError, match="reliability"):
        QosProfile(reliability="sometimes")


def test_definitions_resolve_same_package_and_nested_types() -> None:
    text = md.concatenated_definition("ductopus_interfaces/msg/ActuatorCommand")
    parts = dict(md.split_concatenated(text))
    assert set(parts) == {"", "std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Vector3"}
    assert "uint16 SAT_ROLL=1" in parts[""] and "float64[4] vane_angle" in parts[""]
    assert md.TypeName.parse("ductopus_interfaces/SlotState").full == "ductopus_interfaces/msg/SlotState"
    with pytest.raises(md.DefinitionNotFound, match="no_such_pkg"):
        md.concatenated_definition("no_such_pkg/msg/Nothing")
    srv = md.read_definition("ductopus_interfaces/srv/SetSlot")
    assert "---" in srv and "uint8 MAGNETISE=1" in srv
