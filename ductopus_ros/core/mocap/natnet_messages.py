"""OptiTrack NatNet messages: the typed records a Motive server and client exchange, the
message ids, versions, errors, flag constants and the fixed wire layouts shared by the decoder
(``natnet_decode``) and the encoder (``natnet_encode``). No I/O, no parsing logic here.

Clean-room implementation from the public protocol description (NatNet SDK documentation and its
published depacketisation sample), checked against real Motive 3.0 captures
(``test/data/natnet``). No rclpy, no sockets.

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

The decoder (``natnet_decode``) is strict: a packet that breaks this layout raises a
subclass of :class:`NatNetError`, never a silently wrong record.
"""
from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Sequence, Union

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
# wire layouts (little endian) shared by natnet_decode and natnet_encode
# ---------------------------------------------------------------------------------------------

HDR = struct.Struct("<HH")                # message id, payload bytes
I32 = struct.Struct("<i")
I16 = struct.Struct("<h")
U64 = struct.Struct("<Q")
V3 = struct.Struct("<3f")
Q4 = struct.Struct("<4f")
RB = struct.Struct("<i3f4ffh")            # 38 bytes: a rigid body in a 3.0+ frame
LM = struct.Struct("<i3ffhf")             # 26 bytes: a labelled marker (3.0+) / asset marker
TIME3 = struct.Struct("<IIdQQQ")          # timecode, sub, timestamp, 3 x ticks
PREC = struct.Struct("<II")
VER = struct.Struct("<4B")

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

