"""A Motive emulator: the NatNet server side, on real UDP sockets, for the simulator and tests.

It does on the wire what OptiTrack Motive does (NatNet protocol description; see
core/mocap/natnet_messages.py):

* a **command socket** (Motive's port 1510) answers CONNECT and DISCOVERY with SERVER_INFO,
  REQUEST_MODEL_DEF with MODEL_DEF, ECHO_REQUEST with ECHO_RESPONSE (the client's stamp plus this
  server's clock ticks at reception), REQUEST_FRAME_OF_DATA with the latest frame, text REQUESTs
  (``Bitstream,<major>.<minor>`` switches the streamed NatNet version as Motive 3 does,
  ``Bitstream`` reports it, ``FrameRate``, ``TimelinePlay``/``TimelineStop``) with RESPONSE, and
  anything else with UNRECOGNIZED_REQUEST. KEEP_ALIVE refreshes a unicast client; DISCONNECT
  drops it; malformed packets are counted and ignored.
* a **data socket** (Motive's port 1511) streams FRAME_OF_DATA. Unicast: one copy to every
  client that connected (at the address and port it connected from) and kept alive within
  ``client_timeout_s``. Multicast: to ``multicast_address:data_port`` with ``IP_MULTICAST_IF`` =
  ``bind_address``, loop-back on and TTL 0, so the stream never leaves this host.

Port 0 means "pick a free port"; :attr:`command_port` / :attr:`data_port` give the bound ones.
The server is single-threaded and non-blocking: call :meth:`poll` often (the simulator calls it
every step) and :meth:`send_frame` once per mocap frame. Positions and quaternions are in Motive
coordinates (Y-up by default; the caller converts, e.g. with ``frames.ned_to_motive_yup``).
"""
from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from ..mocap import natnet_decode as ND
from ..mocap import natnet_encode as NE
from ..mocap import natnet_messages as N

#: Marker layout of the emulated rigid body (body frame of the rigid body in Motive, m):
#: four markers on the duct rim, asymmetric so a real Motive could solve it.
DEFAULT_MARKERS_M: tuple[tuple[float, float, float], ...] = (
    (0.12, 0.02, 0.0), (0.0, 0.03, 0.12), (-0.12, 0.02, 0.0), (0.03, 0.05, -0.10))


@dataclass
class ServerStats:
    commands_received: int = 0
    bad_commands: int = 0
    frames_sent: int = 0
    packets_sent: int = 0
    send_errors: int = 0
    clients_timed_out: int = 0


def _quat_rotate_xyzw(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    x, y, z, w = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


class MotiveServer:
    """Emulated Motive NatNet server (see the module docstring)."""

    def __init__(self, *, bind_address: str = "127.0.0.1", command_port: int = 0,
                 data_port: int = 0, multicast_address: str | None = None,
                 natnet_version: Sequence[int] | N.Version = (4, 1, 0, 0),
                 rigid_body_name: str = "ductopus", rigid_body_id: int = 1,
                 app_name: str = "Motive", app_version: Sequence[int] = (3, 1, 0, 0),
                 clock_frequency_hz: int = 10_000_000, client_timeout_s: float = 10.0,
                 marker_offsets_m: Sequence[Sequence[float]] = DEFAULT_MARKERS_M,
                 frame_rate_hz: float = 120.0, clock: Callable[[], float] = time.monotonic,
                 socket_buffer_bytes: int = 1 << 20, max_capture_lag_s: float = 0.1) -> None:
        self.version = N.check_version(natnet_version)
        if clock_frequency_hz <= 0:
            raise ValueError(f"clock_frequency_hz = {clock_frequency_hz}: expected > 0")
        self.bind_address = bind_address
        self.multicast_address = multicast_address
        self.app_name = app_name
        self.app_version = N.Version.of(app_version)
        self.clock_frequency_hz = int(clock_frequency_hz)
        self.client_timeout_s = float(client_timeout_s)
        self.frame_rate_hz = float(frame_rate_hz)
        self.marker_offsets_m = tuple(tuple(float(c) for c in m) for m in marker_offsets_m)
        self._clock = clock
        # Motive's high-resolution clock counts from its own start, unrelated to ours.
        self._clock_origin = clock() - 1000.0
        self.rigid_bodies: dict[str, int] = {rigid_body_name: int(rigid_body_id)}
        self.stats = ServerStats()
        self.clients: dict[tuple[str, int], float] = {}
        self._last_frame: bytes | None = None
        self._anchor: tuple[float, int] | None = None
        self.max_capture_lag_s = float(max_capture_lag_s)
        self._models_changed_pending = False

        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._cmd.bind((bind_address, command_port))
            self._cmd.setblocking(False)
            self._data.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, socket_buffer_bytes)
            self._data.bind((bind_address, data_port))
            self._data.setblocking(False)
            if multicast_address is not None:
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                      socket.inet_aton(bind_address))
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        except OSError:
            self.close()
            raise
        self.command_port: int = self._cmd.getsockname()[1]
        self.data_port: int = self._data.getsockname()[1]

    def fileno(self) -> int:
        """The command socket's descriptor, to wait on for requests (select)."""
        return self._cmd.fileno()

    # --- clock ---------------------------------------------------------------------------
    def ticks_now(self) -> int:
        """This server's high-resolution clock now (ticks at ``clock_frequency_hz``)."""
        return self.ticks_at(self._clock())

    def ticks_at(self, t: float) -> int:
        """Server ticks at time ``t`` of the clock given to the constructor."""
        return int(round((t - self._clock_origin) * self.clock_frequency_hz))

    def seconds_now(self) -> float:
        return self._clock() - self._clock_origin

    def _capture_ticks(self, timestamp_s: float, received_ticks: int) -> int:
        """Mid-exposure ticks following the caller's frame timestamps (a camera system exposes
        on a steady clock even when the sender jitters), anchored to this server's clock and
        re-anchored when they would lead the reception or lag it by over ``max_capture_lag_s``
        (sender much slower than real time, or its time restarted)."""
        f = self.clock_frequency_hz
        if self._anchor is not None:
            ts0, k0 = self._anchor
            mid = k0 + int(round((timestamp_s - ts0) * f))
            if mid <= received_ticks and received_ticks - mid <= self.max_capture_lag_s * f:
                return mid
        self._anchor = (timestamp_s, received_ticks)
        return received_ticks

    # --- model -----------------------------------------------------------------------------
    def set_rigid_bodies(self, bodies: dict[str, int]) -> None:
        """Replace the streamed rigid bodies (name -> id); the next frame says models changed."""
        self.rigid_bodies = {str(k): int(v) for k, v in bodies.items()}
        self._models_changed_pending = True

    def model_definitions(self) -> N.ModelDefinitions:
        models: list[N.Description] = []
        for name, rb_id in self.rigid_bodies.items():
            n = len(self.marker_offsets_m)
            models.append(N.RigidBodyDescription(
                name=name, id=rb_id, parent_id=-1, offset=(0.0, 0.0, 0.0),
                marker_positions=self.marker_offsets_m, marker_labels=tuple(range(1, n + 1)),
                marker_names=tuple(f"Marker{i + 1}" for i in range(n))))
            models.append(N.MarkerSetDescription(name, tuple(f"Marker{i + 1}" for i in range(n))))
        models.append(N.MarkerSetDescription("all", tuple(
            f"{name}_{i + 1}" for name in self.rigid_bodies for i in range(len(self.marker_offsets_m)))))
        return N.ModelDefinitions(tuple(models))

    def server_info(self) -> N.ServerInfo:
        return N.ServerInfo(
            app_name=self.app_name, app_version=self.app_version, natnet_version=self.version,
            clock_frequency_hz=self.clock_frequency_hz, data_port=self.data_port,
            multicast=self.multicast_address is not None,
            multicast_address=self.multicast_address or "255.255.255.255")

    # --- command channel --------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> int:
        """Answer every pending command (waiting up to ``timeout_s`` for the first); returns how
        many packets were handled. Also drops unicast clients silent for ``client_timeout_s``."""
        handled = 0
        if timeout_s > 0.0:
            try:
                select.select([self._cmd], [], [], timeout_s)
            except (OSError, ValueError):
                return 0
        while True:
            try:
                data, addr = self._cmd.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            handled += 1
            self._handle(data, addr)
        now = self._clock()
        for addr, seen in list(self.clients.items()):
            if now - seen > self.client_timeout_s:
                del self.clients[addr]
                self.stats.clients_timed_out += 1
        return handled

    def _reply(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self._cmd.sendto(packet, addr)
            self.stats.packets_sent += 1
        except OSError:
            self.stats.send_errors += 1

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.commands_received += 1
        rx_ticks = self.ticks_now()
        try:
            msg = ND.decode(data, self.version)
        except N.NatNetError:
            self.stats.bad_commands += 1
            return
        if isinstance(msg, N.ConnectRequest):
            if self.multicast_address is None:
                self.clients[addr] = self._clock()
            self._reply(NE.encode(self.server_info(), self.version), addr)
            return
        if isinstance(msg, N.EchoRequest):
            self._touch(addr)
            self._reply(NE.encode(N.EchoResponse(msg.client_stamp, rx_ticks), self.version), addr)
            return
        if isinstance(msg, N.Request):
            self._touch(addr)
            self._reply(self._answer(msg.command), addr)
            return
        if isinstance(msg, N.Empty):
            mid = msg.message_id
            if mid == N.MessageId.KEEP_ALIVE:
                self._touch(addr)
            elif mid == N.MessageId.REQUEST_MODEL_DEF:
                self._touch(addr)
                self._reply(NE.encode(self.model_definitions(), self.version), addr)
            elif mid == N.MessageId.REQUEST_FRAME_OF_DATA:
                self._touch(addr)
                if self._last_frame is not None:
                    self._reply(self._last_frame, addr)
            elif mid == N.MessageId.DISCONNECT:
                self.clients.pop(addr, None)
            else:
                self._reply(NE.empty(N.MessageId.UNRECOGNIZED_REQUEST), addr)
            return
        # server-to-client messages sent to a server: not a request Motive answers
        self._reply(NE.empty(N.MessageId.UNRECOGNIZED_REQUEST), addr)

    def _touch(self, addr: tuple[str, int]) -> None:
        if addr in self.clients:
            self.clients[addr] = self._clock()

    def _answer(self, command: str) -> bytes:
        parts = command.strip().split(",")
        verb = parts[0].strip()
        if verb == "Bitstream":
            if len(parts) == 1:
                return NE.encode(N.Response.of_text(
                    f"Bitstream,{self.version.major}.{self.version.minor}"), self.version)
            try:
                nums = [int(p) for p in parts[1].strip().split(".")]
                new = N.check_version(nums)
            except (ValueError, N.NatNetError):
                return NE.encode(N.Response.of_code(-1), self.version)
            if self.multicast_address is not None:
                return NE.encode(N.Response.of_code(-1), self.version)  # Motive: unicast only
            self.version = new
            return NE.encode(N.Response.of_code(0), self.version)
        if verb == "FrameRate":
            return NE.encode(N.Response(struct.pack("<f", self.frame_rate_hz)), self.version)
        if verb in ("TimelinePlay", "TimelineStop", "SetPlaybackCurrentFrame", "LiveMode"):
            return NE.encode(N.Response.of_code(0), self.version)
        return NE.empty(N.MessageId.UNRECOGNIZED_REQUEST)

    # --- data channel -----------------------------------------------------------------------
    def build_frame(self, frame_number: int, timestamp_s: float, position_m: Sequence[float],
                    quat_xyzw: Sequence[float], tracking_valid: bool, mean_error_m: float = 0.0,
                    mid_exposure_ticks: int | None = None, data_received_ticks: int | None = None,
                    transmit_ticks: int | None = None, models_changed: bool = False,
                    rigid_body_id: int | None = None,
                    exposure_delay_s: float = 0.0) -> N.FrameOfData:
        """The frame Motive would stream for one rigid body at this pose (with its labelled
        markers, as Motive's default streaming settings send them)."""
        rb_id = next(iter(self.rigid_bodies.values())) if rigid_body_id is None else rigid_body_id
        pos = tuple(float(c) for c in position_m)
        quat = tuple(float(c) for c in quat_xyzw)
        now_ticks = self.ticks_now()
        t_tx = now_ticks if transmit_ticks is None else int(transmit_ticks)
        t_rx = t_tx if data_received_ticks is None else int(data_received_ticks)
        if mid_exposure_ticks is None:
            t_mid = self._capture_ticks(float(timestamp_s), t_rx)
            t_mid = max(0, t_mid - int(round(max(0.0, exposure_delay_s) * self.clock_frequency_hz)))
        else:
            t_mid = int(mid_exposure_ticks)
        params = N.FRAME_MODELS_CHANGED if (models_changed or self._models_changed_pending) else 0
        self._models_changed_pending = False
        rb = N.RigidBody(rb_id, pos, quat, float(mean_error_m),
                         N.RB_TRACKING_VALID if tracking_valid else 0)
        markers: tuple[N.LabeledMarker, ...] = ()
        if tracking_valid and all(math.isfinite(c) for c in pos + quat):
            markers = tuple(
                N.LabeledMarker(((rb_id & 0xFFFF) << 16) | (i + 1),
                                tuple(p + d for p, d in zip(pos, _quat_rotate_xyzw(quat, m), strict=True)),
                                0.014, 0x0A, float(mean_error_m))
                for i, m in enumerate(self.marker_offsets_m))
        secs = max(0.0, float(timestamp_s))
        return N.FrameOfData(
            frame_number=int(frame_number), rigid_bodies=(rb,), labeled_markers=markers,
            timestamp_s=secs, mid_exposure_ticks=t_mid, data_received_ticks=t_rx,
            transmit_ticks=t_tx, precision_timestamp_s=int(secs),
            precision_timestamp_frac=int((secs - int(secs)) * 2 ** 32) & 0xFFFFFFFF, params=params)

    def send_frame(self, frame_number: int, timestamp_s: float, position_m: Sequence[float],
                   quat_xyzw: Sequence[float], tracking_valid: bool, mean_error_m: float = 0.0,
                   mid_exposure_ticks: int | None = None, data_received_ticks: int | None = None,
                   transmit_ticks: int | None = None, models_changed: bool = False,
                   exposure_delay_s: float = 0.0) -> int:
        """Stream one frame (Motive coordinates); returns the number of datagrams sent.

        Transmit and data-received ticks default to this server's clock now; mid-exposure ticks
        default to the clock of ``timestamp_s`` (steps between frames as the timestamps say,
        anchored to now) minus ``exposure_delay_s`` (Motive's exposure-to-transmit delay, ~5 ms
        in the real capture); or pass ``mid_exposure_ticks`` (e.g. ``ticks_at(t_capture)``).
        """
        frame = self.build_frame(frame_number, timestamp_s, position_m, quat_xyzw, tracking_valid,
                                 mean_error_m, mid_exposure_ticks, data_received_ticks,
                                 transmit_ticks, models_changed, None, exposure_delay_s)
        packet = NE.encode(frame, self.version)
        self._last_frame = packet
        self.stats.frames_sent += 1
        return self.send_raw(packet)

    def send_raw(self, packet: bytes) -> int:
        """Send arbitrary bytes on the data channel to whoever gets frames (fault injection)."""
        sent = 0
        if self.multicast_address is not None:
            targets = [(self.multicast_address, self.data_port)]
        else:
            targets = list(self.clients)
        for addr in targets:
            try:
                self._data.sendto(packet, addr)
                sent += 1
            except OSError:
                self.stats.send_errors += 1
        self.stats.packets_sent += sent
        return sent

    def close(self) -> None:
        for s in (getattr(self, "_cmd", None), getattr(self, "_data", None)):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass

    def __enter__(self) -> "MotiveServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
