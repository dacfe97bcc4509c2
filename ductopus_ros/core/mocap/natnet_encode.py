"""NatNet encoder: a typed record of ``natnet_messages`` in, the bytes of one packet out.

The inverse of ``natnet_decode`` for every message (frames and model definitions in the layout of
the requested NatNet version); used by the simulator's Motive emulator
(``core/sim/motive_server.py``), the NatNet client's requests and the tests. Public:
:func:`encode`, :func:`empty`, and the payload writers :func:`encode_frame_payload` and
:func:`encode_model_definitions_payload`.
"""
from __future__ import annotations

import struct
from typing import Sequence

from . import natnet_messages as N


def _packet(mid: N.MessageId, payload: bytes) -> bytes:
    if len(payload) > N.MAX_PAYLOAD_BYTES:
        raise ValueError(f"{mid.name} payload of {len(payload)} bytes exceeds the NatNet limit "
                         f"of {N.MAX_PAYLOAD_BYTES}")
    return N.HDR.pack(int(mid), len(payload)) + payload


def _cstr(s: str) -> bytes:
    b = s.encode("utf-8")
    if b"\0" in b:
        raise ValueError(f"string {s!r} contains a NUL byte")
    return b + b"\0"


def _fixed_name(s: str) -> bytes:
    b = s.encode("utf-8")[:N.MAX_NAME_BYTES - 1]
    return b + b"\0" * (N.MAX_NAME_BYTES - len(b))


def _section_bytes(v: N.Version, count: int, body: bytes) -> bytes:
    if v.section_sizes:
        return N.I32.pack(count) + N.I32.pack(len(body)) + body
    return N.I32.pack(count) + body


def _rb_bytes(rb: N.RigidBody) -> bytes:
    return N.RB.pack(rb.id, *rb.position, *rb.orientation, rb.mean_error_m, rb.params)


def encode_frame_payload(f: N.FrameOfData, v: N.Version) -> bytes:
    out = [N.I32.pack(f.frame_number)]
    ms = b"".join(_cstr(m.name) + N.I32.pack(len(m.markers)) +
                  b"".join(N.V3.pack(*p) for p in m.markers) for m in f.marker_sets)
    out.append(_section_bytes(v, len(f.marker_sets), ms))
    out.append(_section_bytes(v, len(f.other_markers),
                              b"".join(N.V3.pack(*p) for p in f.other_markers)))
    out.append(_section_bytes(v, len(f.rigid_bodies), b"".join(_rb_bytes(b) for b in f.rigid_bodies)))
    sk = b"".join(N.I32.pack(s.id) + N.I32.pack(len(s.rigid_bodies)) +
                  b"".join(_rb_bytes(b) for b in s.rigid_bodies) for s in f.skeletons)
    out.append(_section_bytes(v, len(f.skeletons), sk))
    if v.assets:
        body = b"".join(
            N.I32.pack(a.id) + N.I32.pack(len(a.rigid_bodies)) +
            b"".join(_rb_bytes(b) for b in a.rigid_bodies) + N.I32.pack(len(a.markers)) +
            b"".join(N.LM.pack(m.id, *m.position, m.size, m.params, m.residual) for m in a.markers)
            for a in f.assets)
        out.append(_section_bytes(v, len(f.assets), body))
    elif f.assets:
        raise ValueError(f"NatNet {v.major}.{v.minor} frames cannot carry assets (4.1+ only)")
    out.append(_section_bytes(v, len(f.labeled_markers), b"".join(
        N.LM.pack(m.id, *m.position, m.size, m.params, m.residual) for m in f.labeled_markers)))
    for group in (f.force_plates, f.devices):
        body = b"".join(
            N.I32.pack(d.id) + N.I32.pack(len(d.channels)) +
            b"".join(N.I32.pack(len(c)) + struct.pack(f"<{len(c)}f", *c) for c in d.channels)
            for d in group)
        out.append(_section_bytes(v, len(group), body))
    out.append(N.TIME3.pack(f.timecode, f.timecode_sub, f.timestamp_s, f.mid_exposure_ticks,
                           f.data_received_ticks, f.transmit_ticks))
    if v.precision_timestamp:
        out.append(N.PREC.pack(f.precision_timestamp_s, f.precision_timestamp_frac))
    out.append(N.I16.pack(f.params))
    out.append(N.I32.pack(0))      # end-of-data tag
    return b"".join(out)


def _rb_desc_bytes(d: N.RigidBodyDescription, v: N.Version) -> bytes:
    n = len(d.marker_positions)
    if len(d.marker_labels) not in (0, n) or (d.marker_names and len(d.marker_names) != n):
        raise ValueError(f"rigid body {d.name!r}: marker positions, labels and names differ in count")
    labels = d.marker_labels or (0,) * n
    out = [_cstr(d.name), struct.pack("<ii", d.id, d.parent_id), N.V3.pack(*d.offset),
           N.I32.pack(n), b"".join(N.V3.pack(*p) for p in d.marker_positions),
           struct.pack(f"<{n}i", *labels)]
    if v.rigid_body_marker_names:
        names = d.marker_names or tuple(f"Marker{i + 1}" for i in range(n))
        out.append(b"".join(_cstr(s) for s in names))
    return b"".join(out)


def _desc_bytes(d: N.Description, v: N.Version) -> tuple[int, bytes]:
    if isinstance(d, N.MarkerSetDescription):
        return 0, _cstr(d.name) + N.I32.pack(len(d.marker_names)) + b"".join(
            _cstr(s) for s in d.marker_names)
    if isinstance(d, N.RigidBodyDescription):
        return 1, _rb_desc_bytes(d, v)
    if isinstance(d, N.SkeletonDescription):
        return 2, _cstr(d.name) + N.I32.pack(d.id) + N.I32.pack(len(d.rigid_bodies)) + b"".join(
            _rb_desc_bytes(b, v) for b in d.rigid_bodies)
    if isinstance(d, N.ForcePlateDescription):
        return 3, (N.I32.pack(d.id) + _cstr(d.serial) + struct.pack("<2f", d.width_m, d.length_m)
                   + N.V3.pack(*d.origin) + struct.pack("<144f", *d.calibration)
                   + struct.pack("<12f", *d.corners)
                   + struct.pack("<ii", d.plate_type, d.channel_data_type)
                   + N.I32.pack(len(d.channel_names)) + b"".join(_cstr(s) for s in d.channel_names))
    if isinstance(d, N.DeviceDescription):
        return 4, (N.I32.pack(d.id) + _cstr(d.name) + _cstr(d.serial)
                   + struct.pack("<ii", d.device_type, d.channel_data_type)
                   + N.I32.pack(len(d.channel_names)) + b"".join(_cstr(s) for s in d.channel_names))
    if isinstance(d, N.CameraDescription):
        return 5, _cstr(d.name) + N.V3.pack(*d.position) + N.Q4.pack(*d.orientation)
    if isinstance(d, N.AssetDescription):
        if not v.assets:
            raise ValueError(f"NatNet {v.major}.{v.minor} has no asset descriptions (4.1+ only)")
        return 6, (_cstr(d.name) + struct.pack("<ii", d.asset_type, d.id)
                   + N.I32.pack(len(d.rigid_bodies))
                   + b"".join(_rb_desc_bytes(b, v) for b in d.rigid_bodies)
                   + N.I32.pack(len(d.markers))
                   + b"".join(_cstr(m.name) + struct.pack("<i3ffh", m.id, *m.position, m.size,
                                                           m.params) for m in d.markers))
    if isinstance(d, N.UnknownDescription):
        if not v.section_sizes:
            raise ValueError(f"NatNet {v.major}.{v.minor} cannot carry unknown description types")
        return d.type, d.raw
    raise TypeError(f"not a model description: {d!r}")


def encode_model_definitions_payload(m: N.ModelDefinitions, v: N.Version) -> bytes:
    out = [N.I32.pack(len(m.models))]
    for d in m.models:
        dtype, body = _desc_bytes(d, v)
        out.append(N.I32.pack(dtype))
        if v.section_sizes:
            out.append(N.I32.pack(len(body)))
        out.append(body)
    return b"".join(out)


def _addr_bytes(addr: str) -> bytes:
    parts = addr.split(".")
    if len(parts) != 4 or not all(p.isdigit() and 0 <= int(p) <= 255 for p in parts):
        raise ValueError(f"multicast address {addr!r} is not a dotted IPv4 address")
    return bytes(int(p) for p in parts)


def encode(msg: N.Message, version: "N.Version | Sequence[int]" = N.NATNET_3_0) -> bytes:
    """One packet (header + payload) for ``msg``; frames and model definitions follow
    ``version``'s layout."""
    v = N.check_version(version)
    if isinstance(msg, N.FrameOfData):
        return _packet(N.MessageId.FRAME_OF_DATA, encode_frame_payload(msg, v))
    if isinstance(msg, N.ModelDefinitions):
        return _packet(N.MessageId.MODEL_DEF, encode_model_definitions_payload(msg, v))
    if isinstance(msg, N.ServerInfo):
        payload = (_fixed_name(msg.app_name) + N.VER.pack(*msg.app_version.as_tuple())
                   + N.VER.pack(*msg.natnet_version.as_tuple())
                   + struct.pack("<QH?", msg.clock_frequency_hz, msg.data_port, msg.multicast)
                   + _addr_bytes(msg.multicast_address))
        return _packet(N.MessageId.SERVER_INFO, payload)
    if isinstance(msg, N.ConnectRequest):
        payload = (_fixed_name(msg.client_name) + N.VER.pack(*msg.client_version.as_tuple())
                   + N.VER.pack(*msg.natnet_version.as_tuple()))
        if msg.requested_version is not None or msg.subscribed_only:
            req = msg.requested_version or N.Version(0, 0)
            payload += struct.pack("<B", int(msg.subscribed_only)) + N.VER.pack(*req.as_tuple())
        return _packet(N.MessageId.CONNECT, payload)
    if isinstance(msg, N.Request):
        return _packet(N.MessageId.REQUEST, _cstr(msg.command))
    if isinstance(msg, N.Response):
        return _packet(N.MessageId.RESPONSE, msg.payload)
    if isinstance(msg, N.MessageString):
        return _packet(N.MessageId.MESSAGE_STRING, _cstr(msg.text))
    if isinstance(msg, N.EchoRequest):
        return _packet(N.MessageId.ECHO_REQUEST, N.U64.pack(msg.client_stamp))
    if isinstance(msg, N.EchoResponse):
        return _packet(N.MessageId.ECHO_RESPONSE, struct.pack("<QQ", msg.client_stamp,
                                                            msg.server_ticks))
    if isinstance(msg, N.Empty):
        return _packet(msg.message_id, b"")
    raise TypeError(f"cannot encode {type(msg).__name__}")


def empty(mid: N.MessageId) -> bytes:
    """A payload-less packet (keep-alive, model-definition request, disconnect ...)."""
    return _packet(mid, b"")


