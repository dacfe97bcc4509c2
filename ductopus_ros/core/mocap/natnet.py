"""OptiTrack NatNet codec: decode and encode every packet a Motive server and client exchange.

Clean-room implementation from the public protocol description (NatNet SDK documentation and its
published depacketisation sample), checked against real Motive 3.0 captures
(``test/data/natnet``). No rclpy, no sockets: bytes in, typed records out, and back.

Wire format (all little endian). Every UDP datagram is one packet::

    u16 message_id, u16 payload_bytes, payload[payload_bytes]

Versions handled: NatNet 3.0, 3.1, 4.0 and 4.1+ (4.1 and every later 4.x).

* 3.x: frame of data = frame number, marker sets, "other" (legacy unlabelled) markers, rigid
  bodies (id, position, quaternion qx qy qz qw, mean marker error, params with bit 0 = tracking
  valid), skeletons, labelled markers, force plates, devices, then the suffix: timecode,
  sub-timecode, timestamp (f64 s), camera mid-exposure / data-received / transmit ticks of the
  server's high-resolution clock (u64), frame params (i16: bit 0 recording, bit 1 tracked models
  changed) and a 4-byte end-of-data tag.
* 4.0: the rigid-body *description* adds marker names; the frame is as in 3.x (a 4.0 frame
  that carries the 4.1 precision timestamp is accepted too: the length tells them apart).
* 4.1+: every frame section (marker sets ... devices) carries an i32 byte count after its element
  count, an "assets" section follows the skeletons, the suffix adds a precision timestamp
  (u32 seconds, u32 fraction), and every model description carries an i32 byte count after its
  type (so unknown description types can be skipped).

A packet that is short, whose counts or byte counts disagree with its length, whose values are
impossible (non-unit quaternion of a tracked body, non-finite numbers, clock ticks out of order,
trailing bytes), or that claims an unsupported version raises a subclass of :class:`NatNetError`
— never IndexError/struct.error, and never a silently wrong pose. This strictness is also what
rejects a 3.0 packet read with 4.1 rules and vice versa.
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Iterable, Sequence, Union

# ---------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------


class NatNetError(ValueError):
    """Base class: the bytes are not a valid NatNet packet of the expected version."""


class TruncatedPacket(NatNetError):
    """The packet ends before a field it announces (short datagram or wrong length header)."""


class InconsistentPacket(NatNetError):
    """Counts, byte counts or values contradict each other or the packet length."""


class UnsupportedVersion(NatNetError):
    """The NatNet version is not one this codec speaks (3.0 ... 4.x)."""


class UnknownMessage(NatNetError):
    """The message id is not a NatNet message."""


# ---------------------------------------------------------------------------------------------
# message ids and versions
# ---------------------------------------------------------------------------------------------


class MessageId(enum.IntEnum):
    CONNECT = 0
    SERVER_INFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODEL_DEF = 4
    MODEL_DEF = 5
    REQUEST_FRAME_OF_DATA = 6
    FRAME_OF_DATA = 7
    MESSAGE_STRING = 8
    DISCONNECT = 9
    KEEP_ALIVE = 10
    DISCONNECT_BY_TIMEOUT = 11
    ECHO_REQUEST = 12
    ECHO_RESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


_MESSAGE_IDS = frozenset(int(m) for m in MessageId)


@dataclass(frozen=True, order=True)
class Version:
    """A NatNet (or application) version ``major.minor.build.revision``."""

    major: int
    minor: int
    build: int = 0
    revision: int = 0

    @classmethod
    def of(cls, v: "Version | Sequence[int]") -> "Version":
        if isinstance(v, Version):
            return v
        parts = list(v) + [0] * (4 - len(v))
        return cls(*(int(p) for p in parts[:4]))

    def as_tuple(self) -> tuple[int, int, int, int]:
        return (self.major, self.minor, self.build, self.revision)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"

    # Layout features -----------------------------------------------------------------------
    @property
    def section_sizes(self) -> bool:
        """4.1+: byte counts after each frame section count and each model description type."""
        return (self.major, self.minor) >= (4, 1)

    @property
    def assets(self) -> bool:
        return (self.major, self.minor) >= (4, 1)

    @property
    def precision_timestamp(self) -> bool:
        return (self.major, self.minor) >= (4, 1)

    @property
    def rigid_body_marker_names(self) -> bool:
        """4.0+: rigid-body descriptions list their marker names."""
        return self.major >= 4


def check_version(v: "Version | Sequence[int]") -> Version:
    """The version as :class:`Version`; UnsupportedVersion unless it is 3.x or 4.x."""
    v = Version.of(v)
    if v.major not in (3, 4):
        raise UnsupportedVersion(
            f"NatNet version {v} is not supported: this codec speaks 3.0, 3.1, 4.0 and 4.1+ "
            "(set Motive's streaming 'Bitstream' version to one of these)")
    return v


NATNET_3_0 = Version(3, 0)
NATNET_3_1 = Version(3, 1)
NATNET_4_0 = Version(4, 0)
NATNET_4_1 = Version(4, 1)
SUPPORTED_VERSIONS = (NATNET_3_0, NATNET_3_1, NATNET_4_0, NATNET_4_1)

#: Rigid-body params bit: the body is tracked in this frame.
RB_TRACKING_VALID = 0x01
#: Frame params bits.
FRAME_RECORDING = 0x01
FRAME_MODELS_CHANGED = 0x02

MAX_NAME_BYTES = 256          # sSender.szName and similar fixed name buffers
MAX_PAYLOAD_BYTES = 0xFFFF
#: Quaternion norm tolerance for a tracked rigid body (float32 on the wire, Motive normalises).
QUAT_NORM_TOLERANCE = 1e-3

# ---------------------------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]   # (qx, qy, qz, qw) as on the wire


@dataclass(frozen=True)
class ConnectRequest:
    """Client -> server on the command port. NatNetLib sends its name and versions; newer
    clients append connection options with the bitstream version they want."""

    client_name: str = "NatNetLib"
    client_version: Version = Version(4, 1)
    natnet_version: Version = Version(4, 1)
    subscribed_only: bool = False
    requested_version: Version | None = None


@dataclass(frozen=True)
class ServerInfo:
    """Server -> client answer to CONNECT (and DISCOVERY): who it is and how it streams."""

    app_name: str
    app_version: Version
    natnet_version: Version
    clock_frequency_hz: int
    data_port: int
    multicast: bool
    multicast_address: str


@dataclass(frozen=True)
class Request:
    """A text command (``"Bitstream,3.1"``, ``"FrameRate"``, ``"TimelinePlay"`` ...)."""

    command: str


@dataclass(frozen=True)
class Response:
    """Answer to a :class:`Request`: a 4-byte integer result code or a text."""

    payload: bytes

    @property
    def code(self) -> int | None:
        return struct.unpack("<i", self.payload)[0] if len(self.payload) == 4 else None

    @property
    def text(self) -> str:
        return self.payload.split(b"\0", 1)[0].decode("utf-8", "replace")

    @classmethod
    def of_code(cls, code: int) -> "Response":
        return cls(struct.pack("<i", code))

    @classmethod
    def of_text(cls, text: str) -> "Response":
        return cls(text.encode("utf-8") + b"\0")


@dataclass(frozen=True)
class MessageString:
    text: str


@dataclass(frozen=True)
class EchoRequest:
    """Client stamp (any u64, NatNetLib uses its own clock in ns)."""

    client_stamp: int


@dataclass(frozen=True)
class EchoResponse:
    """Echoes the client stamp and adds the server's clock ticks at reception."""

    client_stamp: int
    server_ticks: int


@dataclass(frozen=True)
class Empty:
    """A message without payload: keep-alive, model-definition request, disconnect, ..."""

    message_id: MessageId


@dataclass(frozen=True)
class RigidBody:
    id: int
    position: Vec3
    orientation: Quat          # qx, qy, qz, qw
    mean_error_m: float = 0.0
    params: int = RB_TRACKING_VALID

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & RB_TRACKING_VALID)


@dataclass(frozen=True)
class LabeledMarker:
    id: int                    # (model id << 16) | marker id
    position: Vec3
    size: float
    params: int = 0
    residual: float = 0.0

    @property
    def model_id(self) -> int:
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF


@dataclass(frozen=True)
class MarkerSet:
    name: str
    markers: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class Skeleton:
    id: int
    rigid_bodies: tuple[RigidBody, ...] = ()


@dataclass(frozen=True)
class AssetMarker:
    id: int
    position: Vec3
    size: float
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True)
class Asset:
    id: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    markers: tuple[AssetMarker, ...] = ()


@dataclass(frozen=True)
class AnalogData:
    """A force plate or device: per channel, the samples of this mocap frame."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class FrameOfData:
    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = 0.0
    mid_exposure_ticks: int = 0
    data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0
    #: Counts of sections the decoder skipped instead of building records (``full=False``).
    skipped_other_markers: int = 0
    skipped_labeled_markers: int = 0

    @property
    def recording(self) -> bool:
        return bool(self.params & FRAME_RECORDING)

    @property
    def models_changed(self) -> bool:
        return bool(self.params & FRAME_MODELS_CHANGED)

    def rigid_body(self, body_id: int) -> RigidBody | None:
        for rb in self.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()
    TYPE = 0


@dataclass(frozen=True)
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    marker_positions: tuple[Vec3, ...] = ()
    marker_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()    # 4.0+ only
    TYPE = 1


@dataclass(frozen=True)
class SkeletonDescription:
    name: str
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    TYPE = 2


@dataclass(frozen=True)
class ForcePlateDescription:
    id: int
    serial: str
    width_m: float
    length_m: float
    origin: Vec3
    calibration: tuple[float, ...]     # 12 x 12, row major
    corners: tuple[float, ...]         # 4 x 3
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()
    TYPE = 3


@dataclass(frozen=True)
class DeviceDescription:
    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()
    TYPE = 4


@dataclass(frozen=True)
class CameraDescription:
    name: str
    position: Vec3
    orientation: Quat
    TYPE = 5


@dataclass(frozen=True)
class MarkerDescription:
    name: str
    id: int
    position: Vec3
    size: float
    params: int = 0


@dataclass(frozen=True)
class AssetDescription:
    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    markers: tuple[MarkerDescription, ...] = ()
    TYPE = 6


@dataclass(frozen=True)
class UnknownDescription:
    """A 4.1+ description of a type this codec does not know, skipped by its byte count."""

    type: int
    raw: bytes


Description = Union[MarkerSetDescription, RigidBodyDescription, SkeletonDescription,
                    ForcePlateDescription, DeviceDescription, CameraDescription, AssetDescription,
                    UnknownDescription]


@dataclass(frozen=True)
class ModelDefinitions:
    models: tuple[Description, ...] = ()

    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        return tuple(m for m in self.models if isinstance(m, RigidBodyDescription))

    def rigid_body_ids(self) -> dict[str, int]:
        """Rigid-body name -> streaming id (the first body of each name wins)."""
        out: dict[str, int] = {}
        for m in self.rigid_bodies():
            out.setdefault(m.name, m.id)
        return out


Message = Union[ConnectRequest, ServerInfo, Request, Response, MessageString, EchoRequest,
                EchoResponse, Empty, FrameOfData, ModelDefinitions]

# ---------------------------------------------------------------------------------------------
# decoding
# ---------------------------------------------------------------------------------------------

_HDR = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_I16 = struct.Struct("<h")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_V3 = struct.Struct("<3f")
_Q4 = struct.Struct("<4f")
_RB = struct.Struct("<i3f4ffh")           # 38 bytes: a rigid body in a 3.0+ frame
_LM = struct.Struct("<i3ffhf")            # 26 bytes: a labelled marker (3.0+) / asset marker
_TIME3 = struct.Struct("<IIdQQQ")         # timecode, sub, timestamp, 3 x ticks
_PREC = struct.Struct("<II")
_VER = struct.Struct("<4B")
_SERVER_INFO_TAIL = struct.Struct("<4B4BQH?4B")   # versions, clock, port, multicast, address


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
            raise TruncatedPacket(
                f"{what}: needs {n} bytes at payload offset {self.pos - 4}, "
                f"only {self.end - self.pos} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        if self.pos + st.size > self.end:
            self.need(st.size, what)
        v = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return v

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str, min_record_bytes: int) -> int:
        n = self.i32(what)
        if n < 0:
            raise InconsistentPacket(f"{what} is negative ({n})")
        if n * min_record_bytes > self.end - self.pos:
            raise InconsistentPacket(
                f"{what} = {n} needs at least {n * min_record_bytes} bytes, packet has "
                f"{self.end - self.pos} left")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.pos += n

    def cstring(self, what: str) -> str:
        i = self.buf.find(b"\0", self.pos, self.end)
        if i < 0:
            raise TruncatedPacket(f"{what}: string without terminating NUL at payload offset "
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
    if not (params & RB_TRACKING_VALID):
        return
    if not _finite(pos) or not _finite(quat) or not math.isfinite(err):
        raise InconsistentPacket(f"{where} rigid body {rb_id}: non-finite pose while tracked")
    n2 = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]
    if abs(n2 - 1.0) > 2 * QUAT_NORM_TOLERANCE:
        raise InconsistentPacket(
            f"{where} rigid body {rb_id}: quaternion norm {math.sqrt(n2):.6f}, expected 1 "
            "(packet corrupt or read with the wrong NatNet version)")


def _section(r: _Reader, v: Version, what: str, min_record: int) -> tuple[int, int | None]:
    """Read a frame section's element count and, in 4.1+, its byte count. Returns
    (count, end offset the section must finish at or None)."""
    n = r.count(f"{what} count", min_record)
    if not v.section_sizes:
        return n, None
    size = r.i32(f"{what} byte count")
    if size < 0 or size > r.remaining():
        raise InconsistentPacket(
            f"{what} byte count {size} does not fit the {r.remaining()} bytes left")
    if size < n * min_record:
        raise InconsistentPacket(f"{what}: byte count {size} too small for {n} elements")
    return n, r.pos + size


def _end_section(r: _Reader, end: int | None, what: str) -> None:
    if end is not None and r.pos != end:
        raise InconsistentPacket(
            f"{what}: byte count says the section ends at payload offset {end - 4}, its "
            f"elements end at {r.pos - 4}")


def _read_rigid_bodies(r: _Reader, n: int, where: str) -> tuple[RigidBody, ...]:
    out = []
    for _ in range(n):
        rid, px, py, pz, qx, qy, qz, qw, err, params = r.unpack(_RB, f"{where} rigid body")
        _check_rigid_body(rid, (px, py, pz), (qx, qy, qz, qw), err, params, where)
        out.append(RigidBody(rid, (px, py, pz), (qx, qy, qz, qw), err, params))
    return tuple(out)


def _read_analog(r: _Reader, v: Version, what: str, full: bool) -> tuple[AnalogData, ...]:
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
        out.append(AnalogData(dev_id, tuple(channels)))
    _end_section(r, end, what)
    return tuple(out)


def decode_frame(payload_reader: _Reader, v: Version, full: bool) -> FrameOfData:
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
            marker_sets.append(MarkerSet(name, tuple(
                (flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(nm))))
        else:
            marker_sets.append(MarkerSet(name))
    _end_section(r, end, "marker set")

    # legacy "other" (unlabelled) markers
    n_other, end = _section(r, v, "other marker", 12)
    other: tuple[Vec3, ...] = ()
    if full and n_other:
        flat = r.unpack(struct.Struct(f"<{3 * n_other}f"), "other markers")
        other = tuple((flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(n_other))
    else:
        r.skip(12 * n_other, "other markers")
    _end_section(r, end, "other marker")

    # rigid bodies
    n, end = _section(r, v, "rigid body", _RB.size)
    rigid_bodies = _read_rigid_bodies(r, n, "frame")
    _end_section(r, end, "rigid body")

    # skeletons
    n, end = _section(r, v, "skeleton", 8)
    skeletons = []
    for _ in range(n):
        sk_id = r.i32("skeleton id")
        nb = r.count(f"skeleton {sk_id} rigid body count", _RB.size)
        skeletons.append(Skeleton(sk_id, _read_rigid_bodies(r, nb, f"skeleton {sk_id}")))
    _end_section(r, end, "skeleton")

    # assets (4.1+)
    assets = []
    if v.assets:
        n, end = _section(r, v, "asset", 12)
        for _ in range(n):
            a_id = r.i32("asset id")
            nb = r.count(f"asset {a_id} rigid body count", _RB.size)
            bodies = _read_rigid_bodies(r, nb, f"asset {a_id}")
            nmk = r.count(f"asset {a_id} marker count", _LM.size)
            markers = []
            for _m in range(nmk):
                mid, x, y, z, size, params, res = r.unpack(_LM, "asset marker")
                markers.append(AssetMarker(mid, (x, y, z), size, params, res))
            assets.append(Asset(a_id, bodies, tuple(markers)))
        _end_section(r, end, "asset")

    # labelled markers
    n_lm, end = _section(r, v, "labeled marker", _LM.size)
    labeled: list[LabeledMarker] = []
    if full:
        for _ in range(n_lm):
            mid, x, y, z, size, params, res = r.unpack(_LM, "labeled marker")
            labeled.append(LabeledMarker(mid, (x, y, z), size, params, res))
    else:
        r.skip(_LM.size * n_lm, "labeled markers")
    _end_section(r, end, "labeled marker")

    force_plates = _read_analog(r, v, "force plate", full)
    devices = _read_analog(r, v, "device", full)

    timecode, timecode_sub, timestamp, t_mid, t_rx, t_tx = r.unpack(_TIME3, "frame suffix")
    prec_s = prec_frac = 0
    # 4.1+ carries the precision timestamp. For 4.0 the descriptions differ (NatNet's own
    # depacketisation sample reads it for every 4.x): accept both, told apart by the bytes
    # left, which is unambiguous at this point (params 2 [+ end tag 4] vs 8 + 2 [+ 4]).
    if v.precision_timestamp or (v.major == 4 and r.remaining() in (10, 14)):
        prec_s, prec_frac = r.unpack(_PREC, "precision timestamp")
    (params,) = r.unpack(_I16, "frame params")
    left = r.remaining()
    if left == 4:
        (eod,) = r.unpack(_I32, "end-of-data tag")
        if eod != 0:
            raise InconsistentPacket(f"end-of-data tag is {eod}, expected 0")
    elif left != 0:
        raise InconsistentPacket(
            f"{left} bytes after the frame suffix (expected the 4-byte end-of-data tag): the "
            f"frame does not follow the NatNet {v.major}.{v.minor} layout")
    if not math.isfinite(timestamp) or timestamp < 0.0:
        raise InconsistentPacket(f"frame timestamp {timestamp!r} s is not a finite time >= 0")
    if t_mid and t_rx and t_tx and not (t_mid <= t_rx <= t_tx):
        raise InconsistentPacket(
            f"clock ticks out of order: mid-exposure {t_mid}, data received {t_rx}, transmit {t_tx}")
    if params & ~0x3 & 0xFFFF:
        raise InconsistentPacket(f"frame params 0x{params & 0xFFFF:04x} has undefined bits set")
    return FrameOfData(
        frame_number=frame_number, rigid_bodies=rigid_bodies, marker_sets=tuple(marker_sets),
        other_markers=other, skeletons=tuple(skeletons), assets=tuple(assets),
        labeled_markers=tuple(labeled), force_plates=force_plates, devices=devices,
        timecode=timecode, timecode_sub=timecode_sub, timestamp_s=timestamp,
        mid_exposure_ticks=t_mid, data_received_ticks=t_rx, transmit_ticks=t_tx,
        precision_timestamp_s=prec_s, precision_timestamp_frac=prec_frac, params=params,
        skipped_other_markers=0 if full else n_other,
        skipped_labeled_markers=0 if full else n_lm)


def _read_rb_description(r: _Reader, v: Version) -> RigidBodyDescription:
    name = r.cstring("rigid body name")
    rb_id, parent = r.unpack(struct.Struct("<ii"), "rigid body id")
    offset = r.unpack(_V3, "rigid body offset")
    nm = r.count(f"rigid body {name!r} marker count", 16)
    flat = r.unpack(struct.Struct(f"<{3 * nm}f"), "rigid body marker positions") if nm else ()
    labels = r.unpack(struct.Struct(f"<{nm}i"), "rigid body marker labels") if nm else ()
    names: tuple[str, ...] = ()
    if v.rigid_body_marker_names:
        names = tuple(r.cstring("rigid body marker name") for _ in range(nm))
    return RigidBodyDescription(
        name, rb_id, parent, tuple(offset),
        tuple((flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(nm)),
        tuple(labels), names)


def _read_description(r: _Reader, v: Version, dtype: int) -> Description:
    if dtype == 0:
        name = r.cstring("marker set name")
        nm = r.count("marker set description marker count", 1)
        return MarkerSetDescription(name, tuple(r.cstring("marker name") for _ in range(nm)))
    if dtype == 1:
        return _read_rb_description(r, v)
    if dtype == 2:
        name = r.cstring("skeleton name")
        sk_id = r.i32("skeleton id")
        nb = r.count("skeleton bone count", 33)
        return SkeletonDescription(name, sk_id, tuple(_read_rb_description(r, v) for _ in range(nb)))
    if dtype == 3:
        fp_id = r.i32("force plate id")
        serial = r.cstring("force plate serial")
        width, length = r.unpack(struct.Struct("<2f"), "force plate size")
        origin = r.unpack(_V3, "force plate origin")
        cal = r.unpack(struct.Struct("<144f"), "force plate calibration matrix")
        corners = r.unpack(struct.Struct("<12f"), "force plate corners")
        ptype, ctype = r.unpack(struct.Struct("<ii"), "force plate types")
        nc = r.count("force plate channel count", 1)
        chans = tuple(r.cstring("force plate channel name") for _ in range(nc))
        return ForcePlateDescription(fp_id, serial, width, length, tuple(origin), cal, corners,
                                     ptype, ctype, chans)
    if dtype == 4:
        dev_id = r.i32("device id")
        name = r.cstring("device name")
        serial = r.cstring("device serial")
        dtype_, ctype = r.unpack(struct.Struct("<ii"), "device types")
        nc = r.count("device channel count", 1)
        chans = tuple(r.cstring("device channel name") for _ in range(nc))
        return DeviceDescription(dev_id, name, serial, dtype_, ctype, chans)
    if dtype == 5:
        name = r.cstring("camera name")
        pos = r.unpack(_V3, "camera position")
        quat = r.unpack(_Q4, "camera orientation")
        return CameraDescription(name, tuple(pos), tuple(quat))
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
            markers.append(MarkerDescription(mname, mid, (x, y, z), size, params))
        return AssetDescription(name, atype, a_id, bodies, tuple(markers))
    raise InconsistentPacket(
        f"model description type {dtype} is unknown and NatNet {v.major}.{v.minor} gives no byte "
        "count to skip it")


def decode_model_definitions(r: _Reader, v: Version) -> ModelDefinitions:
    n = r.count("model definition count", 4)
    models: list[Description] = []
    for _ in range(n):
        dtype = r.i32("model description type")
        if v.section_sizes:
            size = r.i32("model description byte count")
            if size < 0 or size > r.remaining():
                raise InconsistentPacket(
                    f"model description byte count {size} does not fit the {r.remaining()} "
                    "bytes left")
            end = r.pos + size
            if dtype in (0, 1, 2, 3, 4, 5, 6):
                sub = _Reader(r.buf, r.pos, end)
                models.append(_read_description(sub, v, dtype))
                if sub.pos != end:
                    raise InconsistentPacket(
                        f"model description type {dtype}: byte count {size} but its fields take "
                        f"{sub.pos - r.pos}")
            else:
                models.append(UnknownDescription(dtype, bytes(r.buf[r.pos:end])))
            r.pos = end
        else:
            models.append(_read_description(r, v, dtype))
    if r.remaining():
        raise InconsistentPacket(f"{r.remaining()} bytes after the last model description")
    return ModelDefinitions(tuple(models))


def _decode_sender(r: _Reader) -> tuple[str, Version, Version]:
    name = r.fixed_string(MAX_NAME_BYTES, "sender name")
    a = r.unpack(_VER, "application version")
    b = r.unpack(_VER, "NatNet version")
    return name, Version(*a), Version(*b)


def split_header(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """(message id, payload length) of a packet; checks the length header against the datagram."""
    if len(data) < 4:
        raise TruncatedPacket(f"packet of {len(data)} bytes is shorter than the 4-byte header")
    msg_id, size = _HDR.unpack_from(data, 0)
    if msg_id not in _MESSAGE_IDS:
        raise UnknownMessage(f"message id {msg_id} is not a NatNet message")
    if 4 + size > len(data):
        raise TruncatedPacket(
            f"{MessageId(msg_id).name}: header announces {size} payload bytes, datagram has "
            f"{len(data) - 4}")
    if 4 + size < len(data):
        raise InconsistentPacket(
            f"{MessageId(msg_id).name}: header announces {size} payload bytes, datagram carries "
            f"{len(data) - 4}")
    return msg_id, size


def decode(data: bytes | bytearray | memoryview, version: "Version | Sequence[int]" = NATNET_3_0,
           *, full: bool = True) -> Message:
    """Decode one packet. ``version`` is the stream's NatNet version (learned from the server
    info); it matters for frames and model definitions. ``full=False`` skips building the marker
    records of frames (counts and byte counts are still checked) — the lean path for pose input.

    Raises a :class:`NatNetError` subclass for anything that is not a valid packet.
    """
    v = check_version(version)
    if not isinstance(data, bytes):
        data = bytes(data)
    msg_id, size = split_header(data)
    r = _Reader(data, 4, 4 + size)
    mid = MessageId(msg_id)
    try:
        if mid == MessageId.FRAME_OF_DATA:
            return decode_frame(r, v, full)
        if mid == MessageId.MODEL_DEF:
            return decode_model_definitions(r, v)
        if mid == MessageId.SERVER_INFO:
            name, app_v, nn_v = _decode_sender(r)
            clock, port, multicast = r.unpack(struct.Struct("<QH?"), "connection info")
            addr = r.unpack(_VER, "multicast address")
            return ServerInfo(name, app_v, nn_v, clock, port, multicast,
                              ".".join(str(b) for b in addr))
        if mid in (MessageId.CONNECT, MessageId.DISCOVERY):
            if size == 0:
                return ConnectRequest(client_name="", requested_version=None)
            name, app_v, nn_v = _decode_sender(r)
            subscribed, requested = False, None
            if r.remaining() >= 5:
                (sub_b,) = r.unpack(struct.Struct("<B"), "connection options")
                subscribed = bool(sub_b)
                req = Version(*r.unpack(_VER, "requested bitstream version"))
                requested = req if req.major else None
            return ConnectRequest(name, app_v, nn_v, subscribed, requested)
        if mid == MessageId.REQUEST:
            return Request(bytes(data[4:4 + size]).split(b"\0", 1)[0].decode("utf-8", "replace"))
        if mid == MessageId.RESPONSE:
            return Response(bytes(data[4:4 + size]))
        if mid == MessageId.MESSAGE_STRING:
            return MessageString(bytes(data[4:4 + size]).split(b"\0", 1)[0].decode("utf-8",
                                                                                  "replace"))
        if mid == MessageId.ECHO_REQUEST:
            (stamp,) = r.unpack(_U64, "echo request stamp")
            return EchoRequest(stamp)
        if mid == MessageId.ECHO_RESPONSE:
            a, b = r.unpack(struct.Struct("<QQ"), "echo response stamps")
            return EchoResponse(a, b)
        return Empty(mid)
    except (struct.error, IndexError, OverflowError, MemoryError) as exc:  # defence in depth
        raise InconsistentPacket(f"{mid.name}: malformed payload ({exc})") from exc


# ---------------------------------------------------------------------------------------------
# encoding
# ---------------------------------------------------------------------------------------------


def _packet(mid: MessageId, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"{mid.name} payload of {len(payload)} bytes exceeds the NatNet limit "
                         f"of {MAX_PAYLOAD_BYTES}")
    return _HDR.pack(int(mid), len(payload)) + payload


def _cstr(s: str) -> bytes:
    b = s.encode("utf-8")
    if b"\0" in b:
        raise ValueError(f"string {s!r} contains a NUL byte")
    return b + b"\0"


def _fixed_name(s: str) -> bytes:
    b = s.encode("utf-8")[:MAX_NAME_BYTES - 1]
    return b + b"\0" * (MAX_NAME_BYTES - len(b))


def _section_bytes(v: Version, count: int, body: bytes) -> bytes:
    if v.section_sizes:
        return _I32.pack(count) + _I32.pack(len(body)) + body
    return _I32.pack(count) + body


def _rb_bytes(rb: RigidBody) -> bytes:
    return _RB.pack(rb.id, *rb.position, *rb.orientation, rb.mean_error_m, rb.params)


def encode_frame_payload(f: FrameOfData, v: Version) -> bytes:
    out = [_I32.pack(f.frame_number)]
    ms = b"".join(_cstr(m.name) + _I32.pack(len(m.markers)) +
                  b"".join(_V3.pack(*p) for p in m.markers) for m in f.marker_sets)
    out.append(_section_bytes(v, len(f.marker_sets), ms))
    out.append(_section_bytes(v, len(f.other_markers),
                              b"".join(_V3.pack(*p) for p in f.other_markers)))
    out.append(_section_bytes(v, len(f.rigid_bodies), b"".join(_rb_bytes(b) for b in f.rigid_bodies)))
    sk = b"".join(_I32.pack(s.id) + _I32.pack(len(s.rigid_bodies)) +
                  b"".join(_rb_bytes(b) for b in s.rigid_bodies) for s in f.skeletons)
    out.append(_section_bytes(v, len(f.skeletons), sk))
    if v.assets:
        body = b"".join(
            _I32.pack(a.id) + _I32.pack(len(a.rigid_bodies)) +
            b"".join(_rb_bytes(b) for b in a.rigid_bodies) + _I32.pack(len(a.markers)) +
            b"".join(_LM.pack(m.id, *m.position, m.size, m.params, m.residual) for m in a.markers)
            for a in f.assets)
        out.append(_section_bytes(v, len(f.assets), body))
    elif f.assets:
        raise ValueError(f"NatNet {v.major}.{v.minor} frames cannot carry assets (4.1+ only)")
    out.append(_section_bytes(v, len(f.labeled_markers), b"".join(
        _LM.pack(m.id, *m.position, m.size, m.params, m.residual) for m in f.labeled_markers)))
    for group in (f.force_plates, f.devices):
        body = b"".join(
            _I32.pack(d.id) + _I32.pack(len(d.channels)) +
            b"".join(_I32.pack(len(c)) + struct.pack(f"<{len(c)}f", *c) for c in d.channels)
            for d in group)
        out.append(_section_bytes(v, len(group), body))
    out.append(_TIME3.pack(f.timecode, f.timecode_sub, f.timestamp_s, f.mid_exposure_ticks,
                           f.data_received_ticks, f.transmit_ticks))
    if v.precision_timestamp:
        out.append(_PREC.pack(f.precision_timestamp_s, f.precision_timestamp_frac))
    out.append(_I16.pack(f.params))
    out.append(_I32.pack(0))      # end-of-data tag
    return b"".join(out)


def _rb_desc_bytes(d: RigidBodyDescription, v: Version) -> bytes:
    n = len(d.marker_positions)
    if len(d.marker_labels) not in (0, n) or (d.marker_names and len(d.marker_names) != n):
        raise ValueError(f"rigid body {d.name!r}: marker positions, labels and names differ in count")
    labels = d.marker_labels or (0,) * n
    out = [_cstr(d.name), struct.pack("<ii", d.id, d.parent_id), _V3.pack(*d.offset),
           _I32.pack(n), b"".join(_V3.pack(*p) for p in d.marker_positions),
           struct.pack(f"<{n}i", *labels)]
    if v.rigid_body_marker_names:
        names = d.marker_names or tuple(f"Marker{i + 1}" for i in range(n))
        out.append(b"".join(_cstr(s) for s in names))
    return b"".join(out)


def _desc_bytes(d: Description, v: Version) -> tuple[int, bytes]:
    if isinstance(d, MarkerSetDescription):
        return 0, _cstr(d.name) + _I32.pack(len(d.marker_names)) + b"".join(
            _cstr(s) for s in d.marker_names)
    if isinstance(d, RigidBodyDescription):
        return 1, _rb_desc_bytes(d, v)
    if isinstance(d, SkeletonDescription):
        return 2, _cstr(d.name) + _I32.pack(d.id) + _I32.pack(len(d.rigid_bodies)) + b"".join(
            _rb_desc_bytes(b, v) for b in d.rigid_bodies)
    if isinstance(d, ForcePlateDescription):
        return 3, (_I32.pack(d.id) + _cstr(d.serial) + struct.pack("<2f", d.width_m, d.length_m)
                   + _V3.pack(*d.origin) + struct.pack("<144f", *d.calibration)
                   + struct.pack("<12f", *d.corners)
                   + struct.pack("<ii", d.plate_type, d.channel_data_type)
                   + _I32.pack(len(d.channel_names)) + b"".join(_cstr(s) for s in d.channel_names))
    if isinstance(d, DeviceDescription):
        return 4, (_I32.pack(d.id) + _cstr(d.name) + _cstr(d.serial)
                   + struct.pack("<ii", d.device_type, d.channel_data_type)
                   + _I32.pack(len(d.channel_names)) + b"".join(_cstr(s) for s in d.channel_names))
    if isinstance(d, CameraDescription):
        return 5, _cstr(d.name) + _V3.pack(*d.position) + _Q4.pack(*d.orientation)
    if isinstance(d, AssetDescription):
        if not v.assets:
            raise ValueError(f"NatNet {v.major}.{v.minor} has no asset descriptions (4.1+ only)")
        return 6, (_cstr(d.name) + struct.pack("<ii", d.asset_type, d.id)
                   + _I32.pack(len(d.rigid_bodies))
                   + b"".join(_rb_desc_bytes(b, v) for b in d.rigid_bodies)
                   + _I32.pack(len(d.markers))
                   + b"".join(_cstr(m.name) + struct.pack("<i3ffh", m.id, *m.position, m.size,
                                                           m.params) for m in d.markers))
    if isinstance(d, UnknownDescription):
        if not v.section_sizes:
            raise ValueError(f"NatNet {v.major}.{v.minor} cannot carry unknown description types")
        return d.type, d.raw
    raise TypeError(f"not a model description: {d!r}")


def encode_model_definitions_payload(m: ModelDefinitions, v: Version) -> bytes:
    out = [_I32.pack(len(m.models))]
    for d in m.models:
        dtype, body = _desc_bytes(d, v)
        out.append(_I32.pack(dtype))
        if v.section_sizes:
            out.append(_I32.pack(len(body)))
        out.append(body)
    return b"".join(out)


def _addr_bytes(addr: str) -> bytes:
    parts = addr.split(".")
    if len(parts) != 4 or not all(p.isdigit() and 0 <= int(p) <= 255 for p in parts):
        raise ValueError(f"multicast address {addr!r} is not a dotted IPv4 address")
    return bytes(int(p) for p in parts)


def encode(msg: Message, version: "Version | Sequence[int]" = NATNET_3_0) -> bytes:
    """One packet (header + payload) for ``msg``; frames and model definitions follow
    ``version``'s layout."""
    v = check_version(version)
    if isinstance(msg, FrameOfData):
        return _packet(MessageId.FRAME_OF_DATA, encode_frame_payload(msg, v))
    if isinstance(msg, ModelDefinitions):
        return _packet(MessageId.MODEL_DEF, encode_model_definitions_payload(msg, v))
    if isinstance(msg, ServerInfo):
        payload = (_fixed_name(msg.app_name) + _VER.pack(*msg.app_version.as_tuple())
                   + _VER.pack(*msg.natnet_version.as_tuple())
                   + struct.pack("<QH?", msg.clock_frequency_hz, msg.data_port, msg.multicast)
                   + _addr_bytes(msg.multicast_address))
        return _packet(MessageId.SERVER_INFO, payload)
    if isinstance(msg, ConnectRequest):
        payload = (_fixed_name(msg.client_name) + _VER.pack(*msg.client_version.as_tuple())
                   + _VER.pack(*msg.natnet_version.as_tuple()))
        if msg.requested_version is not None or msg.subscribed_only:
            req = msg.requested_version or Version(0, 0)
            payload += struct.pack("<B", int(msg.subscribed_only)) + _VER.pack(*req.as_tuple())
        return _packet(MessageId.CONNECT, payload)
    if isinstance(msg, Request):
        return _packet(MessageId.REQUEST, _cstr(msg.command))
    if isinstance(msg, Response):
        return _packet(MessageId.RESPONSE, msg.payload)
    if isinstance(msg, MessageString):
        return _packet(MessageId.MESSAGE_STRING, _cstr(msg.text))
    if isinstance(msg, EchoRequest):
        return _packet(MessageId.ECHO_REQUEST, _U64.pack(msg.client_stamp))
    if isinstance(msg, EchoResponse):
        return _packet(MessageId.ECHO_RESPONSE, struct.pack("<QQ", msg.client_stamp,
                                                            msg.server_ticks))
    if isinstance(msg, Empty):
        return _packet(msg.message_id, b"")
    raise TypeError(f"cannot encode {type(msg).__name__}")


def empty(mid: MessageId) -> bytes:
    """A payload-less packet (keep-alive, model-definition request, disconnect ...)."""
    return _packet(mid, b"")


