"""NatNet codec against real Motive 3.0 bytes, hand-built 4.0/4.1 layouts, and the client/server
pair over loopback sockets (no ROS)."""
from __future__ import annotations

import struct
import time
from pathlib import Path

import pytest

from ductopus_ros.core.mocap import natnet_decode as ND
from ductopus_ros.core.mocap import natnet_encode as NE
from ductopus_ros.core.mocap import natnet_messages as N
from ductopus_ros.core.mocap.natnet_client import NatNetClient, NatNetClientConfig
from ductopus_ros.core.sim.motive_server import MotiveServer

REPO = Path(__file__).resolve().parents[1]
TESTDATA = Path(__file__).resolve().parent / "data" / "natnet"   # see its README.md
F32 = 1e-7          # relative precision of the float32 values on the wire


def packet(name: str) -> bytes:
    path = TESTDATA / name
    assert path.is_file(), f"missing real Motive capture {path} (test data of the repository)"
    return path.read_bytes()


def close(a: float, b: float, rel: float = F32) -> bool:
    return abs(a - b) <= rel * max(1.0, abs(b))


# --- the real Motive 3.0 packets --------------------------------------------------------------

def test_real_server_info_decodes_to_readme_values():
    info = ND.decode(packet("serverinfo_packet_v3.bin"), N.NATNET_3_0)
    assert isinstance(info, N.ServerInfo)
    assert info.app_name == "Motive"
    assert (info.app_version.major, info.app_version.minor) == (2, 1)
    assert (info.natnet_version.major, info.natnet_version.minor) == (3, 0)
    assert info.clock_frequency_hz == 3312787
    assert info.data_port == 1511
    assert info.multicast is True
    assert info.multicast_address == "239.255.42.99"


def test_real_connect_packet_decodes_as_natnetlib_3_0():
    msg = ND.decode(packet("connect_packet_v3.bin"))
    assert isinstance(msg, N.ConnectRequest)
    assert msg.client_name == "NatNetLib"
    assert msg.natnet_version.as_tuple() == (3, 0, 0, 0)
    assert NE.encode(msg) == packet("connect_packet_v3.bin")


def test_real_model_definitions_decode_to_readme_values():
    md = ND.decode(packet("modeldef_packet_v3.bin"), N.NATNET_3_0)
    assert isinstance(md, N.ModelDefinitions)
    assert len(md.models) == 3
    rb, ms, all_ = md.models
    assert isinstance(rb, N.RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id, rb.offset) == ("RaceQuad", 2, -1, (0.0, 0.0, 0.0))
    assert len(rb.marker_positions) == 5
    for got, want in zip(rb.marker_positions[0], (0.16115899, 0.0350516, -0.0321813), strict=True):
        assert close(got, want)
    assert isinstance(ms, N.MarkerSetDescription) and ms.name == "RaceQuad"
    assert ms.marker_names == tuple(f"Marker{i}" for i in range(1, 6))
    assert isinstance(all_, N.MarkerSetDescription) and all_.name == "all"
    assert md.rigid_body_ids() == {"RaceQuad": 2}


def test_real_frame_decodes_to_readme_values():
    f = ND.decode(packet("mocapframe_packet_v3.bin"), N.NATNET_3_0)
    assert isinstance(f, N.FrameOfData)
    assert f.frame_number == 162734
    assert f.marker_sets == () and len(f.other_markers) == 5
    assert len(f.rigid_bodies) == 1
    rb = f.rigid_bodies[0]
    assert rb.id == 2 and rb.tracking_valid
    for got, want in zip(rb.position, (0.1744466, 1.4471314, -0.7343040), strict=True):
        assert close(got, want)
    for got, want in zip(rb.orientation, (-0.05459423, 0.5099482, 0.04370357, -0.8573577), strict=True):
        assert close(got, want)
    assert rb.orientation[3] < 0.0
    assert close(rb.mean_error_m, 0.0005152203)
    assert f.skeletons == () and len(f.labeled_markers) == 6
    first, last = f.labeled_markers[0], f.labeled_markers[-1]
    assert (first.model_id, first.marker_id, first.params) == (2, 1, 10)
    for got, want in zip(first.position, (0.1272162, 1.5050275, -0.8858284), strict=True):
        assert close(got, want)
    assert close(first.size, 0.02143982) and close(first.residual, 0.0002074828)
    assert (last.model_id, last.marker_id) == (0, 50007)
    assert f.force_plates == () and f.devices == ()
    assert (f.timecode, f.timecode_sub) == (0, 0)
    assert round(f.timestamp_s, 3) == 1356.117         # README gives 3 decimals
    assert (f.mid_exposure_ticks, f.data_received_ticks, f.transmit_ticks) == (
        1416497730518, 1416497745808, 1416497748722)
    latency_s = (f.transmit_ticks - f.mid_exposure_ticks) / 3312787
    assert abs(latency_s - 0.0055) < 0.0002
    assert f.params == 0 and not f.recording and not f.models_changed


@pytest.mark.parametrize("name", ["mocapframe_packet_v3.bin", "modeldef_packet_v3.bin"])
def test_real_packets_reencode_byte_for_byte(name):
    raw = packet(name)
    assert NE.encode(ND.decode(raw, N.NATNET_3_0), N.NATNET_3_0) == raw


def test_lean_decode_skips_markers_but_keeps_pose_and_timing():
    full = ND.decode(packet("mocapframe_packet_v3.bin"), N.NATNET_3_0)
    lean = ND.decode(packet("mocapframe_packet_v3.bin"), N.NATNET_3_0, full=False)
    assert lean.rigid_bodies == full.rigid_bodies
    assert lean.transmit_ticks == full.transmit_ticks and lean.timestamp_s == full.timestamp_s
    assert lean.labeled_markers == () and lean.skipped_labeled_markers == 6
    assert lean.skipped_other_markers == 5


# --- version confusion is rejected ----------------------------------------------------------------

@pytest.mark.parametrize("wrong", [N.NATNET_4_1, N.Version(4, 2)])
def test_real_3_0_frame_read_as_4_1_is_rejected(wrong):
    with pytest.raises(N.InconsistentPacket):
        ND.decode(packet("mocapframe_packet_v3.bin"), wrong)


def test_real_3_0_model_definitions_read_as_4_x_are_rejected():
    for wrong in (N.NATNET_4_0, N.NATNET_4_1):
        with pytest.raises(N.NatNetError):
            ND.decode(packet("modeldef_packet_v3.bin"), wrong)


def rich_frame(v: N.Version, frame_number: int = 4242) -> N.FrameOfData:
    """Every section filled, with float32-exact values so decode(encode(f)) == f."""
    rb = N.RigidBody(3, (0.5, 1.25, -2.0), (0.5, 0.5, 0.5, 0.5), 2.0 ** -12, N.RB_TRACKING_VALID)
    lost = N.RigidBody(4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0.0, 0)
    bone = N.RigidBody(65537, (0.125, 0.25, 0.375), (0.5, -0.5, 0.5, 0.5), 2.0 ** -10,
                       N.RB_TRACKING_VALID)
    return N.FrameOfData(
        frame_number=frame_number, rigid_bodies=(rb, lost),
        marker_sets=(N.MarkerSet("quad", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))), N.MarkerSet("all")),
        other_markers=((0.5, 0.5, 0.5),),
        skeletons=(N.Skeleton(1, (bone,)),),
        assets=(N.Asset(9, (rb,), (N.AssetMarker(11, (1.0, 1.0, 1.0), 2.0 ** -5, 2, 2.0 ** -13),)),)
        if v.assets else (),
        labeled_markers=(N.LabeledMarker((3 << 16) | 1, (0.25, 0.5, 0.75), 2.0 ** -6, 10,
                                         2.0 ** -12),),
        force_plates=(N.AnalogData(1, ((1.0, 2.0), (3.0,))),),
        devices=(N.AnalogData(2, ((0.5,),)),),
        timecode=7, timecode_sub=1, timestamp_s=12.5, mid_exposure_ticks=1000,
        data_received_ticks=1500, transmit_ticks=1600,
        precision_timestamp_s=12 if v.precision_timestamp else 0,
        precision_timestamp_frac=2 ** 31 if v.precision_timestamp else 0,
        params=N.FRAME_MODELS_CHANGED)


@pytest.mark.parametrize("v", N.SUPPORTED_VERSIONS, ids=str)
def test_rich_frame_round_trips_in_every_version(v):
    f = rich_frame(v)
    got = ND.decode(NE.encode(f, v), v)
    assert got == f
    assert got.models_changed and got.rigid_body(3).tracking_valid
    assert not got.rigid_body(4).tracking_valid


@pytest.mark.parametrize("written,read", [
    (N.NATNET_3_0, N.NATNET_4_1), (N.NATNET_4_1, N.NATNET_3_0), (N.NATNET_4_0, N.NATNET_4_1),
    (N.NATNET_4_1, N.NATNET_4_0), (N.NATNET_3_1, N.NATNET_4_1)], ids=str)
def test_frame_read_with_the_other_layout_is_rejected_not_misread(written, read):
    for fn in range(0, 3000, 7):
        for f in (rich_frame(written, fn), N.FrameOfData(
                fn, rigid_bodies=(N.RigidBody(1, (fn * 1e-3, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)),),
                transmit_ticks=fn + 10, data_received_ticks=fn + 5, mid_exposure_ticks=fn)):
            with pytest.raises(N.NatNetError):
                ND.decode(NE.encode(f, written), read)


def test_hand_built_4_1_frame_from_the_layout_decodes():
    """Bytes written field by field from the 4.1 description, not by our encoder."""
    rb = struct.pack("<i3f4ffh", 5, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.00025, 1)
    lm = struct.pack("<i3ffhf", (5 << 16) | 2, 0.1, 0.2, 0.3, 0.015, 0, 0.0001)
    asset = struct.pack("<ii", 20, 1) + rb + struct.pack("<i", 0)
    body = b"".join([
        struct.pack("<i", 99),                                   # frame number
        struct.pack("<ii", 0, 0),                                # marker sets: count, bytes
        struct.pack("<ii", 1, 12) + struct.pack("<3f", 9, 8, 7), # other markers
        struct.pack("<ii", 1, len(rb)) + rb,                     # rigid bodies
        struct.pack("<ii", 0, 0),                                # skeletons
        struct.pack("<ii", 1, len(asset)) + asset,               # assets
        struct.pack("<ii", 1, len(lm)) + lm,                     # labelled markers
        struct.pack("<ii", 0, 0),                                # force plates
        struct.pack("<ii", 0, 0),                                # devices
        struct.pack("<IIdQQQ", 0, 0, 3.25, 100, 200, 300),       # timecode, stamps
        struct.pack("<II", 3, 1 << 30),                          # precision timestamp
        struct.pack("<h", 2),                                    # params: models changed
        struct.pack("<i", 0),                                    # end of data
    ])
    raw = struct.pack("<HH", 7, len(body)) + body
    f = ND.decode(raw, N.NATNET_4_1)
    assert f.frame_number == 99 and f.other_markers == ((9.0, 8.0, 7.0),)
    assert f.rigid_bodies[0] == N.RigidBody(5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0),
                                            pytest.approx(0.00025), 1)
    assert f.assets[0].id == 20 and f.assets[0].rigid_bodies[0].id == 5
    assert f.labeled_markers[0].model_id == 5 and f.labeled_markers[0].marker_id == 2
    assert (f.mid_exposure_ticks, f.data_received_ticks, f.transmit_ticks) == (100, 200, 300)
    assert (f.precision_timestamp_s, f.precision_timestamp_frac) == (3, 1 << 30)
    assert f.models_changed
    assert NE.encode(f, N.NATNET_4_1) == raw
    with pytest.raises(N.NatNetError):
        ND.decode(raw, N.NATNET_4_0)


def test_hand_built_4_0_model_definitions_carry_marker_names():
    rb = (b"quad\0" + struct.pack("<ii3f", 1, -1, 0, 0, 0) + struct.pack("<i", 2)
          + struct.pack("<6f", 0.1, 0, 0, 0, 0.1, 0) + struct.pack("<2i", 1, 2) + b"A\0B\0")
    body = struct.pack("<i", 1) + struct.pack("<i", 1) + rb
    raw = struct.pack("<HH", 5, len(body)) + body
    md = ND.decode(raw, N.NATNET_4_0)
    assert md.models[0].marker_names == ("A", "B") and md.models[0].marker_labels == (1, 2)
    with pytest.raises(N.NatNetError):
        ND.decode(raw, N.NATNET_3_0)
    # 4.1 adds a byte count after the type; an unknown type is skipped by it
    body41 = (struct.pack("<i", 2) + struct.pack("<ii", 1, len(rb)) + rb
              + struct.pack("<ii", 77, 3) + b"xyz")
    md41 = ND.decode(struct.pack("<HH", 5, len(body41)) + body41, N.NATNET_4_1)
    assert md41.rigid_body_ids() == {"quad": 1}
    assert md41.models[1] == N.UnknownDescription(77, b"xyz")


@pytest.mark.parametrize("v", N.SUPPORTED_VERSIONS, ids=str)
def test_all_description_types_round_trip(v):
    rbd = N.RigidBodyDescription("b", 1, -1, (0.0, 0.0, 0.0), ((0.5, 0.0, 0.0),), (1,),
                                 ("M1",) if v.rigid_body_marker_names else ())
    models = [
        N.MarkerSetDescription("b", ("M1",)), rbd, N.SkeletonDescription("sk", 2, (rbd,)),
        N.ForcePlateDescription(3, "FP-1", 0.5, 0.625, (0.0, 0.0, 0.0), tuple(float(i) for i in
                                range(144)), tuple(float(i) for i in range(12)), 1, 2, ("Fz",)),
        N.DeviceDescription(4, "daq", "SN", 1, 2, ("ch0", "ch1")),
        N.CameraDescription("cam", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))]
    if v.assets:
        models.append(N.AssetDescription("asset", 1, 5, (rbd,),
                                         (N.MarkerDescription("m", 1, (0.0, 1.0, 0.0), 0.015625, 0),)))
    md = N.ModelDefinitions(tuple(models))
    assert ND.decode(NE.encode(md, v), v) == md


# --- malformed packets raise typed errors -------------------------------------------------------------

def test_every_truncation_of_every_real_packet_raises_a_natnet_error():
    for name in ("serverinfo_packet_v3.bin", "modeldef_packet_v3.bin", "mocapframe_packet_v3.bin",
                 "connect_packet_v3.bin"):
        raw = packet(name)
        for n in range(len(raw)):
            with pytest.raises(N.NatNetError):
                ND.decode(raw[:n], N.NATNET_3_0)
            # header patched to the cut length: the payload itself is short
            cut = struct.pack("<HH", raw[0] | raw[1] << 8, max(0, n - 4)) + raw[4:n]
            # (a frame cut exactly before its 4-byte end-of-data tag is still a whole frame)
            if name == "modeldef_packet_v3.bin" or (
                    name == "mocapframe_packet_v3.bin" and n != len(raw) - 4):
                with pytest.raises(N.NatNetError):
                    ND.decode(cut, N.NATNET_3_0)


def test_typed_errors_for_unknown_id_version_and_bad_values():
    with pytest.raises(N.UnknownMessage):
        ND.decode(struct.pack("<HH", 55, 0))
    with pytest.raises(N.UnsupportedVersion):
        ND.decode(packet("mocapframe_packet_v3.bin"), (2, 9))
    with pytest.raises(N.UnsupportedVersion):
        ND.decode(packet("mocapframe_packet_v3.bin"), (5, 0))
    with pytest.raises(N.InconsistentPacket):      # datagram longer than its header says
        ND.decode(packet("mocapframe_packet_v3.bin") + b"\0", N.NATNET_3_0)
    bad_q = N.FrameOfData(1, rigid_bodies=(N.RigidBody(1, (0, 0, 0), (0.0, 0.0, 0.0, 0.9)),))
    with pytest.raises(N.InconsistentPacket, match="quaternion norm"):
        ND.decode(NE.encode(bad_q, N.NATNET_3_0), N.NATNET_3_0)
    nan_p = N.FrameOfData(1, rigid_bodies=(N.RigidBody(1, (float("nan"), 0, 0), (0, 0, 0, 1.0)),))
    with pytest.raises(N.InconsistentPacket, match="non-finite"):
        ND.decode(NE.encode(nan_p, N.NATNET_4_1), N.NATNET_4_1)
    ticks = N.FrameOfData(1, mid_exposure_ticks=30, data_received_ticks=20, transmit_ticks=10)
    with pytest.raises(N.InconsistentPacket, match="out of order"):
        ND.decode(NE.encode(ticks, N.NATNET_3_0), N.NATNET_3_0)


def test_small_messages_round_trip():
    v = N.NATNET_4_1
    for msg in (N.EchoRequest(123456789), N.EchoResponse(1, 2), N.Request("Bitstream,3.1"),
                N.Response.of_code(0), N.Response.of_text("Bitstream,4.1"),
                N.MessageString("hello"), N.Empty(N.MessageId.KEEP_ALIVE),
                N.ConnectRequest("me", N.Version(4, 1), N.Version(4, 1), False, N.Version(3, 1)),
                N.ServerInfo("Motive", N.Version(3, 1), N.Version(4, 1), 10_000_000, 1511, False,
                             "255.255.255.255")):
        assert ND.decode(NE.encode(msg, v), v) == msg
    assert N.Response.of_text("Bitstream,4.1").text == "Bitstream,4.1"
    assert N.Response.of_code(-1).code == -1


# --- client <-> emulated Motive over loopback ---------------------------------------------------------

def run_until(client: NatNetClient, server: MotiveServer, pred, timeout: float = 5.0,
              send=None) -> list:
    frames = []
    deadline = time.monotonic() + timeout
    while not pred(frames):
        if time.monotonic() > deadline:
            raise TimeoutError("client/server exchange did not reach the expected state")
        server.poll()
        if send is not None:
            send()
        client.service()
        frames += client.poll(0.002)
    return frames


@pytest.mark.parametrize("version", N.SUPPORTED_VERSIONS, ids=str)
def test_unicast_client_learns_version_and_maps_name_to_id(version):
    with MotiveServer(natnet_version=version, rigid_body_name="ductopus", rigid_body_id=17) as srv:
        cl = NatNetClient(NatNetClientConfig(command_port=srv.command_port,
                                             rigid_body_name="ductopus"))
        try:
            counter = iter(range(1, 10 ** 6))
            frames = run_until(cl, srv, lambda f: len(f) >= 3, send=lambda: srv.send_frame(
                next(counter), 1.0, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0), True))
            assert cl.version == version and cl.server_info.app_name == "Motive"
            assert cl.body_id == 17 and frames[-1].body.id == 17
            assert frames[-1].body.position == pytest.approx((0.1, 0.2, 0.3))
            assert srv.clients and cl.stats.decode_errors == 0
        finally:
            cl.close()


def test_models_changed_frame_triggers_a_new_model_request_and_new_id():
    with MotiveServer(natnet_version=(4, 1), rigid_body_id=1) as srv:
        cl = NatNetClient(NatNetClientConfig(command_port=srv.command_port))
        try:
            n = iter(range(1, 10 ** 6))

            def send():
                return srv.send_frame(next(n), 1.0, (0, 0, 0), (0, 0, 0, 1.0), True)

            run_until(cl, srv, lambda f: len(f) >= 2, send=send)
            requests = cl.stats.model_requests
            srv.set_rigid_bodies({"other": 1, "ductopus": 5})
            frames = run_until(cl, srv, lambda f: any(x.body.id == 5 for x in f), send=lambda: (
                srv.send_frame(next(n), 1.0, (0, 0, 0), (0, 0, 0, 1.0), True) and None,
                srv.send_raw(NE.encode(srv.build_frame(next(n), 1.0, (0, 0, 0), (0, 0, 0, 1.0),
                                                      True, rigid_body_id=5), srv.version))))
            assert cl.stats.models_changed_events >= 1
            assert cl.stats.model_requests > requests
            assert cl.body_id == 5 and frames[-1].body.id == 5
        finally:
            cl.close()


def test_multicast_client_joins_the_group_on_loopback():
    with MotiveServer(multicast_address="239.255.42.99", natnet_version=(3, 1)) as srv:
        cl = NatNetClient(NatNetClientConfig(command_port=srv.command_port, multicast=True))
        try:
            n = iter(range(1, 10 ** 6))
            frames = run_until(cl, srv, lambda f: len(f) >= 3, send=lambda: srv.send_frame(
                next(n), 1.0, (1, 2, 3), (0, 0, 0, 1.0), True))
            assert cl.data_address == ("239.255.42.99", srv.data_port)
            assert not srv.clients          # multicast: no unicast subscription
            assert cl.version == N.NATNET_3_1 and frames[-1].body.position == (1.0, 2.0, 3.0)
        finally:
            cl.close()


def test_server_drops_silent_unicast_client_and_keepalive_keeps_it():
    fake_now = [100.0]
    with MotiveServer(client_timeout_s=2.0, clock=lambda: fake_now[0]) as srv:
        keep = NatNetClient(NatNetClientConfig(command_port=srv.command_port,
                                               keepalive_period_s=0.5))
        silent = NatNetClient(NatNetClientConfig(command_port=srv.command_port))
        try:
            for c in (keep, silent):
                run_until(c, srv, lambda f, c=c: c.connected)
            assert len(srv.clients) == 2
            for _ in range(6):               # 3 s of server time, keep-alive every 0.5 s
                fake_now[0] += 0.5
                keep.send_keepalive()
                deadline = time.monotonic() + 2.0
                while srv.poll(0.01) == 0 and time.monotonic() < deadline:
                    pass
            assert list(srv.clients) == [keep.local_address]
            assert srv.stats.clients_timed_out == 1
        finally:
            keep.close()
            silent.close()


def test_server_answers_echo_bitstream_and_unknown_requests():
    import socket
    with MotiveServer(natnet_version=(4, 1)) as srv:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        try:
            def ask(pkt: bytes) -> N.Message:
                s.sendto(pkt, ("127.0.0.1", srv.command_port))
                deadline = time.monotonic() + 2.0
                while srv.poll(0.01) == 0 and time.monotonic() < deadline:
                    pass
                return ND.decode(s.recvfrom(65535)[0], srv.version)
            t0 = srv.ticks_now()
            echo = ask(NE.encode(N.EchoRequest(42)))
            assert echo.client_stamp == 42 and echo.server_ticks >= t0
            assert ask(NE.encode(N.Request("Bitstream"))).text == "Bitstream,4.1"
            ask(NE.encode(N.ConnectRequest()))
            assert ask(NE.encode(N.Request("Bitstream,3.0"))).code == 0 and srv.version == N.NATNET_3_0
            assert ask(NE.encode(N.Request("Bitstream,9.9"))).code == -1
            assert ask(NE.encode(N.Request("NoSuchCommand"))) == N.Empty(
                N.MessageId.UNRECOGNIZED_REQUEST)
            s.sendto(b"\x07\x00\xff\xff garbage", ("127.0.0.1", srv.command_port))
            deadline = time.monotonic() + 2.0
            while srv.stats.bad_commands == 0 and time.monotonic() < deadline:
                srv.poll(0.01)
            assert srv.stats.bad_commands == 1
        finally:
            s.close()


def test_client_counts_datagrams_the_kernel_dropped():
    import socket
    with MotiveServer() as srv:
        cl = NatNetClient(NatNetClientConfig(command_port=srv.command_port,
                                             socket_buffer_bytes=65536))
        try:
            run_until(cl, srv, lambda f: cl.connected)
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for _ in range(3000):          # far more than a 64 KiB buffer holds, unread
                tx.sendto(NE.empty(N.MessageId.KEEP_ALIVE), cl.local_address)
            before = cl.stats.packets
            n = -1
            while cl.stats.packets != n:            # drain what the buffer held
                n = cl.stats.packets
                cl.poll(0.05)
            # the kernel stamps the running drop count on datagrams queued after the drops
            tx.sendto(NE.empty(N.MessageId.KEEP_ALIVE), cl.local_address)
            tx.close()
            deadline = time.monotonic() + 2.0
            while cl.stats.kernel_drops == 0 and time.monotonic() < deadline:
                cl.poll(0.05)
            got = cl.stats.packets - before - 1
            assert got < 3000 and cl.stats.kernel_drops == 3000 - got
        finally:
            cl.close()


def test_4_0_frame_with_or_without_precision_timestamp_decodes():
    f = N.FrameOfData(5, rigid_bodies=(N.RigidBody(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),),
                      timestamp_s=1.5, mid_exposure_ticks=10, data_received_ticks=20,
                      transmit_ticks=30, precision_timestamp_s=7, precision_timestamp_frac=9)
    plain = NE.encode(f, N.NATNET_4_0)                  # as the protocol description has it
    got = ND.decode(plain, N.NATNET_4_0)
    assert got.rigid_bodies == f.rigid_bodies and got.precision_timestamp_s == 0
    # the same frame with the precision timestamp after the ticks, as some 4.0 servers send
    body = plain[4:]
    cut = len(body) - 6                                # params (2) + end tag (4)
    with_prec = body[:cut] + struct.pack("<II", 7, 9) + body[cut:]
    got = ND.decode(struct.pack("<HH", 7, len(with_prec)) + with_prec, N.NATNET_4_0)
    assert (got.precision_timestamp_s, got.precision_timestamp_frac) == (7, 9)
    assert got.rigid_bodies == f.rigid_bodies and got.transmit_ticks == 30
    with pytest.raises(N.InconsistentPacket):          # 3.x never has it
        ND.decode(struct.pack("<HH", 7, len(with_prec)) + with_prec, N.NATNET_3_1)
