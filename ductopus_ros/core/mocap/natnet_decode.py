"""NatNet decoder: bytes of one packet in, a typed record of ``natnet_messages`` out.

Strict by design (see ``natnet_messages`` for the wire format): a packet that is short, whose
counts or byte counts disagree with its length, whose values are impossible (non-unit quaternion
of a tracked body, non-finite numbers, clock ticks out of order, trailing bytes), or that claims an
unsupported version raises a subclass of :class:`~.natnet_messages.NatNetError` — never
IndexError/struct.error, and never a silently wrong pose. This strictness is also what rejects
a 3.0 packet read with 4.1 rules and vice versa. Public: :func:`decode`,
:func:`split_header`, and the payload readers :func:`decode_frame` and
:func:`decode_model_definitions`.
"""
from __future__ import annotations

import math
import struct
from typing import Iterable, Sequence

from . import natnet_messages as N

_MESSAGE_IDS = frozenset(int(m) for m in N.MessageId)


class _Reader:
    """Bounds-checked cursor over a payload; every read names what it was reading."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def remaining(self) -> int:
        return self.end - self.pos

    def need(self, n: int, what: str) -> None:
        if self.pos + n > self.end:
            raise N.TruncatedPacket(
                f"{what}: needs {n} bytes at payload offset {self.pos - 4}, "
                f"only {self.end - self.pos} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        if self.pos + st.size > self.end:
            self.need(st.size, what)
        v = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return v

    def i32(self, what: str) -> int:
        return self.unpack(N.I32, what)[0]

    def count(self, what: str, min_record_bytes: int) -> int:
        n = self.i32(what)
        if n < 0:
            raise N.InconsistentPacket(f"{what} is negative ({n})")
        if n * min_record_bytes > self.end - self.pos:
            raise N.InconsistentPacket(
                f"{what} = {n} needs at least {n * min_record_bytes} bytes, packet has "
                f"{self.end - self.pos} left")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.pos += n

    def cstring(self, what: str) -> str:
        i = self.buf.find(b"\0", self.pos, self.end)
        if i < 0:
            raise N.TruncatedPacket(f"{what}: string without terminating NUL at payload offset "
                                  f"{self.pos - 4}")
        raw = self.buf[self.pos:i]
        self.pos = i + 1
        return raw.decode("utf-8", "replace")

    def fixed_string(self, n: int, what: str) -> str:
        self.need(n, what)
        raw = self.buf[self.pos:self.pos + n]
        self.pos += n
        return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _check_rigid_body(rb_id: int, pos: Sequence[float], quat: Sequence[float], err: float,
                      params: int, where: str) -> None:
    """A tracked rigid body must have a finite position and a unit quaternion."""
    if not (params & N.RB_TRACKING_VALID):
        return
    if not _finite(pos) or not _finite(quat) or not math.isfinite(err):
        raise N.InconsistentPacket(f"{where} rigid body {rb_id}: non-finite pose while tracked")
    n2 = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]
    if abs(n2 - 1.0) > 2 * N.QUAT_NORM_TOLERANCE:
        raise N.InconsistentPacket(
            f"{where} rigid body {rb_id}: quaternion norm {math.sqrt(n2):.6f}, expected 1 "
            "(packet corrupt or read with the wrong NatNet version)")


def _section(r: _Reader, v: N.Version, what: str, min_record: int) -> tuple[int, int | None]:
    """Read a frame section's element count and, in 4.1+, its byte count. Returns
    (count, end offset the section must finish at or None)."""
    n = r.count(f"{what} count", min_record)
    if not v.section_sizes:
        return n, None
    size = r.i32(f"{what} byte count")
    if size < 0 or size > r.remaining():
        raise N.InconsistentPacket(
            f"{what} byte count {size} does not fit the {r.remaining()} bytes left")
    if size < n * min_record:
        raise N.InconsistentPacket(f"{what}: byte count {size} too small for {n} elements")
    return n, r.pos + size


def _end_section(r: _Reader, end: int | None, what: str) -> None:
    if end is not None and r.pos != end:
        raise N.InconsistentPacket(
            f"{what}: byte count says the section ends at payload offset {end - 4}, its "
            f"elements end at {r.pos - 4}")


def _read_rigid_bodies(r: _Reader, n: int, where: str) -> tuple[N.RigidBody, ...]:
    out = []
    for _ in range(n):
        rid, px, py, pz, qx, qy, qz, qw, err, params = r.unpack(N.RB, f"{where} rigid body")
        _check_rigid_body(rid, (px, py, pz), (qx, qy, qz, qw), err, params, where)
        out.append(N.RigidBody(rid, (px, py, pz), (qx, qy, qz, qw), err, params))
    return tuple(out)


def _read_analog(r: _Reader, v: N.Version, what: str, full: bool) -> tuple[N.AnalogData, ...]:
    n, end = _section(r, v, what, 8)
    out = []
    for _ in range(n):
        dev_id = r.i32(f"{what} id")
        n_ch = r.count(f"{what} {dev_id} channel count", 4)
        channels = []
        for _c in range(n_ch):
            n_frames = r.count(f"{what} {dev_id} channel frame count", 4)
            if full:
                channels.append(r.unpack(struct.Struct(f"<{n_frames}f"), f"{what} samples"))
            else:
                r.skip(4 * n_frames, f"{what} samples")
        out.append(N.AnalogData(dev_id, tuple(channels)))
    _end_section(r, end, what)
    return tuple(out)


def decode_frame(payload_reader: _Reader, v: N.Version, full: bool) -> N.FrameOfData:
    r = payload_reader
    frame_number = r.i32("frame number")

    # marker sets
    n, end = _section(r, v, "marker set", 5)
    marker_sets = []
    for _ in range(n):
        name = r.cstring("marker set name")
        nm = r.count(f"marker set {name!r} marker count", 12)
        flat = r.unpack(struct.Struct(f"<{3 * nm}f"), "marker set markers") if nm else ()
        if full:
            marker_sets.append(N.MarkerSet(name, tuple(
                (flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(nm))))
        else:
            marker_sets.append(N.MarkerSet(name))
    _end_section(r, end, "marker set")

    # legacy "other" (unlabelled) markers
    n_other, end = _section(r, v, "other marker", 12)
    other: tuple[N.Vec3, ...] = ()
    if full and n_other:
        flat = r.unpack(struct.Struct(f"<{3 * n_other}f"), "other markers")
        other = tuple((flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(n_other))
    else:
        r.skip(12 * n_other, "other markers")
    _end_section(r, end, "other marker")

    # rigid bodies
    n, end = _section(r, v, "rigid body", N.RB.size)
    rigid_bodies = _read_rigid_bodies(r, n, "frame")
    _end_section(r, end, "rigid body")

    # skeletons
    n, end = _section(r, v, "skeleton", 8)
    skeletons = []
    for _ in range(n):
        sk_id = r.i32("skeleton id")
        nb = r.count(f"skeleton {sk_id} rigid body count", N.RB.size)
        skeletons.append(N.Skeleton(sk_id, _read_rigid_bodies(r, nb, f"skeleton {sk_id}")))
    _end_section(r, end, "skeleton")

    # assets (4.1+)
    assets = []
    if v.assets:
        n, end = _section(r, v, "asset", 12)
        for _ in range(n):
            a_id = r.i32("asset id")
            nb = r.count(f"asset {a_id} rigid body count", N.RB.size)
            bodies = _read_rigid_bodies(r, nb, f"asset {a_id}")
            nmk = r.count(f"asset {a_id} marker count", N.LM.size)
            markers = []
            for _m in range(nmk):
                mid, x, y, z, size, params, res = r.unpack(N.LM, "asset marker")
                markers.append(N.AssetMarker(mid, (x, y, z), size, params, res))
            assets.append(N.Asset(a_id, bodies, tuple(markers)))
        _end_section(r, end, "asset")

    # labelled markers
    n_lm, end = _section(r, v, "labeled marker", N.LM.size)
    labeled: list[N.LabeledMarker] = []
    if full:
        for _ in range(n_lm):
            mid, x, y, z, size, params, res = r.unpack(N.LM, "labeled marker")
            labeled.append(N.LabeledMarker(mid, (x, y, z), size, params, res))
    else:
        r.skip(N.LM.size * n_lm, "labeled markers")
    _end_section(r, end, "labeled marker")

    force_plates = _read_analog(r, v, "force plate", full)
    devices = _read_analog(r, v, "device", full)

    timecode, timecode_sub, timestamp, t_mid, t_rx, t_tx = r.unpack(N.TIME3, "frame suffix")
    prec_s = prec_frac = 0
    # 4.1+ carries the precision timestamp. For 4.0 the descriptions differ (NatNet's own
    # depacketisation sample reads it for every 4.x): accept both, told apart by the bytes
    # left, which is unambiguous at this point (params 2 [+ end tag 4] vs 8 + 2 [+ 4]).
    if v.precision_timestamp or (v.major == 4 and r.remaining() in (10, 14)):
        prec_s, prec_frac = r.unpack(N.PREC, "precision timestamp")
    (params,) = r.unpack(N.I16, "frame params")
    left = r.remaining()
    if left == 4:
        (eod,) = r.unpack(N.I32, "end-of-data tag")
        if eod != 0:
            raise N.InconsistentPacket(f"end-of-data tag is {eod}, expected 0")
    elif left != 0:
        raise N.InconsistentPacket(
            f"{left} bytes after the frame suffix (expected the 4-byte end-of-data tag): the "
            f"frame does not follow the NatNet {v.major}.{v.minor} layout")
    if not math.isfinite(timestamp) or timestamp < 0.0:
        raise N.InconsistentPacket(f"frame timestamp {timestamp!r} s is not a finite time >= 0")
    if t_mid and t_rx and t_tx and not (t_mid <= t_rx <= t_tx):
        raise N.InconsistentPacket(
            f"clock ticks out of order: mid-exposure {t_mid}, data received {t_rx}, transmit {t_tx}")
    if params & ~0x3 & 0xFFFF:
        raise N.InconsistentPacket(f"frame params 0x{params & 0xFFFF:04x} has undefined bits set")
    return N.FrameOfData(
        frame_number=frame_number, rigid_bodies=rigid_bodies, marker_sets=tuple(marker_sets),
        other_markers=other, skeletons=tuple(skeletons), assets=tuple(assets),
        labeled_markers=tuple(labeled), force_plates=force_plates, devices=devices,
        timecode=timecode, timecode_sub=timecode_sub, timestamp_s=timestamp,
        mid_exposure_ticks=t_mid, data_received_ticks=t_rx, transmit_ticks=t_tx,
        precision_timestamp_s=prec_s, precision_timestamp_frac=prec_frac, params=params,
        skipped_other_markers=0 if full else n_other,
        skipped_labeled_markers=0 if full else n_lm)


def _read_rb_description(r: _Reader, v: N.Version) -> N.RigidBodyDescription:
    name = r.cstring("rigid body name")
    rb_id, parent = r.unpack(struct.Struct("<ii"), "rigid body id")
    offset = r.unpack(N.V3, "rigid body offset")
    nm = r.count(f"rigid body {name!r} marker count", 16)
    flat = r.unpack(struct.Struct(f"<{3 * nm}f"), "rigid body marker positions") if nm else ()
    labels = r.unpack(struct.Struct(f"<{nm}i"), "rigid body marker labels") if nm else ()
    names: tuple[str, ...] = ()
    if v.rigid_body_marker_names:
        names = tuple(r.cstring("rigid body marker name") for _ in range(nm))
    return N.RigidBodyDescription(
        name, rb_id, parent, tuple(offset),
        tuple((flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(nm)),
        tuple(labels), names)


def _read_description(r: _Reader, v: N.Version, dtype: int) -> N.Description:
    if dtype == 0:
        name = r.cstring("marker set name")
        nm = r.count("marker set description marker count", 1)
        return N.MarkerSetDescription(name, tuple(r.cstring("marker name") for _ in range(nm)))
    if dtype == 1:
        return _read_rb_description(r, v)
    if dtype == 2:
        name = r.cstring("skeleton name")
        sk_id = r.i32("skeleton id")
        nb = r.count("skeleton bone count", 33)
        return N.SkeletonDescription(name, sk_id, tuple(_read_rb_description(r, v) for _ in range(nb)))
    if dtype == 3:
        fp_id = r.i32("force plate id")
        serial = r.cstring("force plate serial")
        width, length = r.unpack(struct.Struct("<2f"), "force plate size")
        origin = r.unpack(N.V3, "force plate origin")
        cal = r.unpack(struct.Struct("<144f"), "force plate calibration matrix")
        corners = r.unpack(struct.Struct("<12f"), "force plate corners")
        ptype, ctype = r.unpack(struct.Struct("<ii"), "force plate types")
        nc = r.count("force plate channel count", 1)
        chans = tuple(r.cstring("force plate channel name") for _ in range(nc))
        return N.ForcePlateDescription(fp_id, serial, width, length, tuple(origin), cal, corners,
                                     ptype, ctype, chans)
    if dtype == 4:
        dev_id = r.i32("device id")
        name = r.cstring("device name")
        serial = r.cstring("device serial")
        dtype_, ctype = r.unpack(struct.Struct("<ii"), "device types")
        nc = r.count("device channel count", 1)
        chans = tuple(r.cstring("device channel name") for _ in range(nc))
        return N.DeviceDescription(dev_id, name, serial, dtype_, ctype, chans)
    if dtype == 5:
        name = r.cstring("camera name")
        pos = r.unpack(N.V3, "camera position")
        quat = r.unpack(N.Q4, "camera orientation")
        return N.CameraDescription(name, tuple(pos), tuple(quat))
    if dtype == 6:
        name = r.cstring("asset name")
        atype, a_id = r.unpack(struct.Struct("<ii"), "asset type and id")
        nb = r.count("asset rigid body count", 33)
        bodies = tuple(_read_rb_description(r, v) for _ in range(nb))
        nm = r.count("asset marker count", 23)
        markers = []
        for _ in range(nm):
            mname = r.cstring("asset marker name")
            mid, x, y, z, size, params = r.unpack(struct.Struct("<i3ffh"), "asset marker")
            markers.append(N.MarkerDescription(mname, mid, (x, y, z), size, params))
        return N.AssetDescription(name, atype, a_id, bodies, tuple(markers))
    raise N.InconsistentPacket(
        f"model description type {dtype} is unknown and NatNet {v.major}.{v.minor} gives no byte "
        "count to skip it")


def decode_model_definitions(r: _Reader, v: N.Version) -> N.ModelDefinitions:
    n = r.count("model definition count", 4)
    models: list[N.Description] = []
    for _ in range(n):
        dtype = r.i32("model description type")
        if v.section_sizes:
            size = r.i32("model description byte count")
            if size < 0 or size > r.remaining():
                raise N.InconsistentPacket(
                    f"model description byte count {size} does not fit the {r.remaining()} "
                    "bytes left")
            end = r.pos + size
            if dtype in (0, 1, 2, 3, 4, 5, 6):
                sub = _Reader(r.buf, r.pos, end)
                models.append(_read_description(sub, v, dtype))
                if sub.pos != end:
                    raise N.InconsistentPacket(
                        f"model description type {dtype}: byte count {size} but its fields take "
                        f"{sub.pos - r.pos}")
            else:
                models.append(N.UnknownDescription(dtype, bytes(r.buf[r.pos:end])))
            r.pos = end
        else:
            models.append(_read_description(r, v, dtype))
    if r.remaining():
        raise N.InconsistentPacket(f"{r.remaining()} bytes after the last model description")
    return N.ModelDefinitions(tuple(models))


def _decode_sender(r: _Reader) -> tuple[str, N.Version, N.Version]:
    name = r.fixed_string(N.MAX_NAME_BYTES, "sender name")
    a = r.unpack(N.VER, "application version")
    b = r.unpack(N.VER, "NatNet version")
    return name, N.Version(*a), N.Version(*b)


def split_header(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """(message id, payload length) of a packet; checks the length header against the datagram."""
    if len(data) < 4:
        raise N.TruncatedPacket(f"packet of {len(data)} bytes is shorter than the 4-byte header")
    msg_id, size = N.HDR.unpack_from(data, 0)
    if msg_id not in _MESSAGE_IDS:
        raise N.UnknownMessage(f"message id {msg_id} is not a NatNet message")
    if 4 + size > len(data):
        raise N.TruncatedPacket(
            f"{N.MessageId(msg_id).name}: header announces {size} payload bytes, datagram has "
            f"{len(data) - 4}")
    if 4 + size < len(data):
        raise N.InconsistentPacket(
            f"{N.MessageId(msg_id).name}: header announces {size} payload bytes, datagram carries "
            f"{len(data) - 4}")
    return msg_id, size


def decode(data: bytes | bytearray | memoryview, version: "N.Version | Sequence[int]" = N.NATNET_3_0,
           *, full: bool = True) -> N.Message:
    """Decode one packet. ``version`` is the stream's NatNet version (learned from the server
    info); it matters for frames and model definitions. ``full=False`` skips building the marker
    records of frames (counts and byte counts are still checked) — the lean path for pose input.

    Raises a :class:`NatNetError` subclass for anything that is not a valid packet.
    """
    v = N.check_version(version)
    if not isinstance(data, bytes):
        data = bytes(data)
    msg_id, size = split_header(data)
    r = _Reader(data, 4, 4 + size)
    mid = N.MessageId(msg_id)
    try:
        if mid == N.MessageId.FRAME_OF_DATA:
            return decode_frame(r, v, full)
        if mid == N.MessageId.MODEL_DEF:
            return decode_model_definitions(r, v)
        if mid == N.MessageId.SERVER_INFO:
            name, app_v, nn_v = _decode_sender(r)
            clock, port, multicast = r.unpack(struct.Struct("<QH?"), "connection info")
            addr = r.unpack(N.VER, "multicast address")
            return N.ServerInfo(name, app_v, nn_v, clock, port, multicast,
                              ".".join(str(b) for b in addr))
        if mid in (N.MessageId.CONNECT, N.MessageId.DISCOVERY):
            if size == 0:
                return N.ConnectRequest(client_name="", requested_version=None)
            name, app_v, nn_v = _decode_sender(r)
            subscribed, requested = False, None
            if r.remaining() >= 5:
                (sub_b,) = r.unpack(struct.Struct("<B"), "connection options")
                subscribed = bool(sub_b)
                req = N.Version(*r.unpack(N.VER, "requested bitstream version"))
                requested = req if req.major else None
            return N.ConnectRequest(name, app_v, nn_v, subscribed, requested)
        if mid == N.MessageId.REQUEST:
            return N.Request(bytes(data[4:4 + size]).split(b"\0", 1)[0].decode("utf-8", "replace"))
        if mid == N.MessageId.RESPONSE:
            return N.Response(bytes(data[4:4 + size]))
        if mid == N.MessageId.MESSAGE_STRING:
            return N.MessageString(bytes(data[4:4 + size]).split(b"\0", 1)[0].decode("utf-8",
                                                                                  "replace"))
        if mid == N.MessageId.ECHO_REQUEST:
            (stamp,) = r.unpack(N.U64, "echo request stamp")
            return N.EchoRequest(stamp)
        if mid == N.MessageId.ECHO_RESPONSE:
            a, b = r.unpack(struct.Struct("<QQ"), "echo response stamps")
            return N.EchoResponse(a, b)
        return N.Empty(mid)
    except (struct.error, IndexError, OverflowError, MemoryError) as exc:  # defence in depth
        raise N.InconsistentPacket(f"{mid.name}: malformed payload ({exc})") from exc
