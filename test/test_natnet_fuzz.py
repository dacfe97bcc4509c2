"""Fuzzing the NatNet input: >= 100 000 mutated and random packets at the codec, and a share at
the live mocap_ingest node's socket. Nothing crashes, every bad packet is counted, the node still
tracks afterwards."""
from __future__ import annotations

import math
import random
import struct
import time
from pathlib import Path
from typing import Iterator

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ductopus_interfaces.msg import AttitudeState
from test_mocap_process import (
    ANGLE_TOL_RAD,
    RATE_HZ,
    Streamer,
    diag_values,
    euler_err,
    start_node,
    wait_diag,
    wobble,
)

from ductopus_ros import names
from ductopus_ros.core.mocap import natnet_decode as ND
from ductopus_ros.core.mocap import natnet_encode as NE
from ductopus_ros.core.mocap import natnet_messages as N
from ductopus_ros.core.mocap.mocap_ingest import ned_to_motive
from ductopus_ros.core.util import frames as F

TESTDATA = Path(__file__).resolve().parent / "data" / "natnet"   # see its README.md
CODEC_PACKETS = 100_000
LIVE_PACKETS = 12_000
LIVE_RATE_PPS = 4_000          # paced so the kernel socket buffer does not overflow
LIVE_CHUNK = 1_000


def seed_packets(body_id: int = 1) -> list[tuple[bytes, N.Version]]:
    """Valid packets of every kind and version, to mutate."""
    seeds: list[tuple[bytes, N.Version]] = []
    captures = sorted(TESTDATA.glob("*.bin"))
    assert len(captures) == 4, f"expected the 4 real Motive captures in {TESTDATA}, found {captures}"
    for name in captures:
        seeds.append((name.read_bytes(), N.NATNET_3_0))
    for v in N.SUPPORTED_VERSIONS:
        for fn in (1, 77, 10_000):
            roll, pitch, yaw, pos = wobble(fn, RATE_HZ)
            p, q = ned_to_motive(pos, F.quat_from_euler_zyx(roll, pitch, yaw), "y_up")
            f = N.FrameOfData(
                fn, rigid_bodies=(N.RigidBody(body_id, p, q, 1e-4, 1),
                                  N.RigidBody(body_id + 1, (0, 0, 0), (0, 0, 0, 1.0), 0, 0)),
                marker_sets=(N.MarkerSet("ductopus", ((0.1, 0.2, 0.3),) * 4),),
                labeled_markers=tuple(N.LabeledMarker((body_id << 16) | i, (0.1, 0.2, 0.3),
                                                      0.014, 10, 1e-4) for i in range(4)),
                skeletons=(N.Skeleton(3, (N.RigidBody(5, (0, 1, 0), (0, 0, 0, 1.0)),)),),
                assets=(N.Asset(4, (), (N.AssetMarker(1, (0, 0, 0), 0.01),)),) if v.assets else (),
                force_plates=(N.AnalogData(1, ((1.0, 2.0, 3.0),)),),
                timestamp_s=fn / RATE_HZ, mid_exposure_ticks=10 ** 9 + fn * 83_333,
                data_received_ticks=10 ** 9 + fn * 83_333 + 20_000,
                transmit_ticks=10 ** 9 + fn * 83_333 + 30_000)
            seeds.append((NE.encode(f, v), v))
        md = N.ModelDefinitions((
            N.RigidBodyDescription("ductopus", body_id, -1, (0, 0, 0), ((0.1, 0, 0),) * 3,
                                   (1, 2, 3), ("a", "b", "c") if v.rigid_body_marker_names else ()),
            N.MarkerSetDescription("ductopus", ("a", "b", "c")),
            N.CameraDescription("cam1", (1, 2, 3), (0, 0, 0, 1.0))))
        seeds.append((NE.encode(md, v), v))
        seeds.append((NE.encode(N.ServerInfo("Motive", N.Version(3, 1), v, 10_000_000, 1511,
                                            True, "239.255.42.99"), v), v))
    for msg in (N.EchoResponse(5, 6), N.Response.of_text("Bitstream,4.1"), N.MessageString("x"),
                N.Empty(N.MessageId.KEEP_ALIVE), N.ConnectRequest()):
        seeds.append((NE.encode(msg), N.NATNET_4_1))
    return seeds


def mutate(rng: random.Random, seeds: list[tuple[bytes, N.Version]]) -> Iterator[
        tuple[bytes, N.Version]]:
    """Endless mutated / random packets with the version a receiver would decode them with."""
    versions = N.SUPPORTED_VERSIONS
    ids = [int(m) for m in N.MessageId]
    wild = [-1, 0, 1, 2, 255, 65535, 2 ** 31 - 1, -2 ** 31]
    specials = [math.nan, math.inf, -math.inf, 1e30]
    ri = rng.randrange
    while True:
        raw, v = seeds[ri(len(seeds))]
        b = bytearray(raw)
        kind = ri(11)
        if kind == 0:                                    # flip bits
            for _ in range(ri(1, 9)):
                b[ri(len(b))] ^= 1 << ri(8)
        elif kind == 1:                                  # overwrite bytes
            for _ in range(ri(1, 5)):
                b[ri(len(b))] = ri(256)
        elif kind == 2:                                  # truncate (header kept honest or not)
            b = b[:ri(len(b))]
            if rng.random() < 0.5 and len(b) >= 4:
                b[2:4] = struct.pack("<H", len(b) - 4)
        elif kind == 3:                                  # extend
            b += rng.randbytes(ri(1, 64))
            if rng.random() < 0.5:
                b[2:4] = struct.pack("<H", len(b) - 4)
        elif kind == 4:                                  # a count or size field made wild
            if len(b) > 12:
                i = 4 + 4 * ri((len(b) - 8) // 4)
                b[i:i + 4] = struct.pack("<i", rng.choice(wild) if rng.random() < 0.7
                                         else ri(-999, 999))
        elif kind == 5:                                  # insert / delete a byte, fix header
            i = ri(4, max(5, len(b)))
            if rng.random() < 0.5:
                b[i:i] = bytes([ri(256)])
            else:
                del b[i:i + 1]
            if len(b) >= 4:
                b[2:4] = struct.pack("<H", len(b) - 4)
        elif kind == 6:                                  # splice two packets
            other = seeds[ri(len(seeds))][0]
            b = b[:ri(len(b))] + other[ri(len(other)):]
            if rng.random() < 0.7 and len(b) >= 4:
                b[2:4] = struct.pack("<H", len(b) - 4)
        elif kind == 7:                                  # wrong version for the reader
            v = versions[ri(len(versions))]
        elif kind == 8:                                  # random bytes
            b = bytearray(rng.randbytes(ri(0, 600)))
        elif kind == 9:                                  # random payload behind a valid header
            payload = rng.randbytes(ri(0, 400))
            b = bytearray(struct.pack("<HH", rng.choice(ids), len(payload)) + payload)
        else:                                            # float field set to NaN / inf
            if len(b) > 8:
                i = 4 + ri(len(b) - 8)
                b[i:i + 4] = struct.pack("<f", rng.choice(specials))
        yield bytes(b), v


def classify(data: bytes, v: N.Version) -> N.Message:
    """What a receiver does: frames are decoded lean (as the client does), the rest fully."""
    msg_id, _ = ND.split_header(data)
    return ND.decode(data, v, full=msg_id != N.MessageId.FRAME_OF_DATA)


def test_codec_survives_100k_mutated_and_random_packets():
    rng = random.Random(20261212)
    seeds = seed_packets()
    ok = bad = 0
    by_type: dict[str, int] = {}
    gen = mutate(rng, seeds)
    for _ in range(CODEC_PACKETS):
        data, v = next(gen)
        try:
            msg = classify(data, v)
        except N.NatNetError as exc:
            bad += 1
            by_type[type(exc).__name__] = by_type.get(type(exc).__name__, 0) + 1
            continue
        except Exception as exc:  # anything else is a codec bug: show the packet
            pytest.fail(f"{type(exc).__name__}: {exc} for v{v} packet {data.hex()}")
        ok += 1
        if isinstance(msg, N.FrameOfData):
            for rb in msg.rigid_bodies:       # never a tracked body with an impossible pose
                if rb.tracking_valid:
                    assert all(map(math.isfinite, rb.position + rb.orientation))
                    assert abs(math.sqrt(sum(c * c for c in rb.orientation)) - 1.0) < 2e-3
    assert ok + bad == CODEC_PACKETS
    assert bad > CODEC_PACKETS // 2                  # the mutations really do break packets
    assert {"TruncatedPacket", "InconsistentPacket", "UnknownMessage"} <= set(by_type)
    print(f"codec fuzz: {CODEC_PACKETS} packets, {ok} decoded, {bad} rejected {by_type}")


def test_live_node_counts_every_bad_packet_and_keeps_tracking(peer, procs):
    version = N.NATNET_4_1
    st = Streamer.start(natnet_version=version.as_tuple(), rigid_body_name="ductopus",
                        rigid_body_id=1)
    try:
        states = peer.collect(AttitudeState, names.STATE, names.QOS_STREAM)
        diag = peer.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
        start_node(procs, peer, **{"natnet.command_port": st.command_port,
                                    "diagnostics_period_s": 0.1})
        states.wait_for(lambda m: m.tracking_valid and not m.stale, 20, "a fresh state")
        rng = random.Random(5)
        gen = mutate(rng, [s for s in seed_packets(body_id=1) if s[1] == version])
        packets = [next(gen)[0] for _ in range(LIVE_PACKETS)]
        expected_bad = 0
        for p in packets:
            try:
                classify(p, version)
            except N.NatNetError:
                expected_bad += 1
        assert expected_bad > LIVE_PACKETS // 2
        before = wait_diag(diag, lambda d: d["connected"] == "True")
        errors0, packets0 = int(before["decode_errors"]), int(before["packets"])
        t0 = time.monotonic()
        # in chunks, each sent once the node has caught up with the last: on a loaded machine a
        # starved node must not lose datagrams to a full socket buffer (that is counted too, as
        # socket_drops, but would make the exact count below impossible)
        for i in range(0, LIVE_PACKETS, LIVE_CHUNK):
            chunk = packets[i:i + LIVE_CHUNK]
            assert st.ask("raw", chunk, LIVE_RATE_PPS, timeout=60.0) == ("raw", len(chunk))
            try:
                want = packets0 + i + len(chunk)
                after = wait_diag(diag, lambda d, want=want: int(d["packets"]) >= want,
                                  30, "the node to read the chunk")
            except TimeoutError as exc:
                d = diag_values(diag)
                raise AssertionError(f"{exc}: node read {int(d['packets']) - packets0} of "
                                     f"{i + len(chunk)} packets, kernel drops "
                                     f"{d.get('socket_drops')}") from None
        send_s = time.monotonic() - t0
        after = wait_diag(diag, lambda d: int(d["decode_errors"]) >= errors0 + expected_bad, 30,
                          f"{expected_bad} more decode errors")
        assert int(after["decode_errors"]) - errors0 == expected_bad
        assert after["socket_drops"] == "0"
        assert procs[-1].running()
        # the node still tracks the real stream, on the true attitude
        _, fn_now, *_ = st.ask("status")
        m = states.wait_for(lambda m: fn_now < m.frame_number < fn_now + 1000 and
                            m.tracking_valid and not m.stale, 10, "a fresh state after the fuzz")
        assert euler_err(m, m.frame_number) < ANGLE_TOL_RAD and 0.0 <= m.age < 0.5
        # forged frames (valid-looking copies from another clock) were dropped, not published
        assert not any(m.frame_number >= 10_000 for m in states.messages)
        print(f"live fuzz: {LIVE_PACKETS} packets in {send_s:.1f} s, {expected_bad} bad, all "
              f"counted; errors by type: "
              + ", ".join(f"{k[len('decode_errors.'):]}={v}" for k, v in after.items()
                          if k.startswith("decode_errors.")))
        procs[-1].stop_clean()
    finally:
        st.close()
