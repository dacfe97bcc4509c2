"""NatNet client on plain sockets (no ROS): connect to Motive, learn its version and models, and
hand over frames of the configured rigid body.

Sequence (NatNet protocol description):

1. A command socket (ephemeral port on ``local_interface``) sends CONNECT to
   ``server_address:command_port`` until SERVER_INFO answers; that gives the application, the
   **NatNet version of the stream** (every later frame is decoded with it), the server's clock
   frequency, the data port and, for multicast, the group.
2. REQUEST_MODEL_DEF until MODEL_DEF answers; the rigid body *name* is mapped to its streaming
   id. A frame whose params say "tracked models changed" triggers a new request (rate limited).
3. Frames arrive
   * **unicast**: on the command socket, from the server (Motive sends each client's copy to the
     address it connected from); a KEEP_ALIVE every ``keepalive_period_s`` keeps the
     subscription alive;
   * **multicast**: on a data socket bound to ``group:data_port`` that joined the group on
     ``local_interface``.
4. ECHO_REQUEST every ``echo_period_s`` (unicast and multicast) feeds the clock mapping
   (:class:`ductopus_ros.core.mocap.mocap_ingest.ClockMapper`).

:meth:`NatNetClient.poll` waits on both sockets, decodes, counts, and returns the frames; a bad
datagram is counted by error type and dropped, it never raises.
"""
from __future__ import annotations

import select
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

from . import natnet_decode as ND
from . import natnet_encode as NE
from . import natnet_messages as N

#: Linux: ask the kernel for the count of datagrams it dropped on a full receive buffer, and
#: for each datagram's arrival time (CLOCK_REALTIME, the clock of time.time()).
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_CMSG_SPACE = (socket.CMSG_SPACE(4) + socket.CMSG_SPACE(16)) if hasattr(socket, "CMSG_SPACE") else 0


@dataclass(frozen=True)
class NatNetClientConfig:
    server_address: str = "127.0.0.1"
    command_port: int = 1510
    multicast: bool = False
    #: Group to join; "" = the one the server announces.
    multicast_address: str = ""
    #: Data port for multicast; 0 = the one the server announces.
    data_port: int = 0
    #: Address of our interface towards Motive (bind / IP_ADD_MEMBERSHIP).
    local_interface: str = "127.0.0.1"
    rigid_body_name: str = "ductopus"
    #: Use this streaming id instead of looking the name up (-1 = look it up).
    rigid_body_id: int = -1
    keepalive_period_s: float = 1.0
    connect_retry_s: float = 0.5
    model_request_retry_s: float = 1.0
    echo_period_s: float = 1.0
    socket_buffer_bytes: int = 1 << 21


@dataclass
class ClientStats:
    packets: int = 0
    frames: int = 0
    decode_errors: int = 0
    errors_by_type: dict[str, int] = field(default_factory=dict)
    foreign_packets: int = 0          # not from the server we talk to
    frames_before_server_info: int = 0
    frames_without_body: int = 0      # the configured body is not (yet) known / not in frame
    model_requests: int = 0
    models_changed_events: int = 0
    connects_sent: int = 0
    keepalives_sent: int = 0
    echoes_sent: int = 0
    echoes_received: int = 0
    other_messages: int = 0
    unsolicited: int = 0              # server info / model definitions nobody asked for
    socket_errors: int = 0
    kernel_drops: int = 0             # datagrams the kernel dropped (receive buffer full)
    backlog_batches: int = 0          # polls that found more than one frame queued

    def count_error(self, exc: Exception) -> None:
        self.decode_errors += 1
        name = type(exc).__name__
        self.errors_by_type[name] = self.errors_by_type.get(name, 0) + 1


@dataclass(frozen=True)
class ReceivedFrame:
    frame: N.FrameOfData
    body: N.RigidBody
    recv_time_s: float          # local clock at reception (the clock given to the client)


@dataclass(frozen=True)
class EchoSample:
    send_time_s: float
    recv_time_s: float
    server_ticks: int


class NatNetClient:
    """See the module docstring. Not thread-safe: one thread calls :meth:`poll`."""

    def __init__(self, config: NatNetClientConfig,
                 clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self._clock = clock
        self.stats = ClientStats()
        self.server_info: N.ServerInfo | None = None
        self.version: N.Version | None = None
        self.models: N.ModelDefinitions | None = None
        self.body_id: int | None = config.rigid_body_id if config.rigid_body_id >= 0 else None
        self.echoes: list[EchoSample] = []
        self.last_error = ""
        self._server_ip = socket.gethostbyname(config.server_address)
        self._cmd_addr = (self._server_ip, config.command_port)
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data: socket.socket | None = None
        self._echo_sent: dict[int, float] = {}
        self._next_connect = 0.0
        self._next_models = 0.0
        self._next_keepalive = 0.0
        self._next_echo = 0.0
        self._want_models = True
        self._drops: dict[int, int] = {}
        # kernel arrival stamps are on CLOCK_REALTIME: only usable with the time.time() clock
        self._kernel_stamps = clock is time.time
        try:
            self._cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, config.socket_buffer_bytes)
            self._watch_drops(self._cmd)
            self._cmd.bind((config.local_interface, 0))
            self._cmd.setblocking(False)
        except OSError:
            self._cmd.close()
            raise
        self._sockets: list[socket.socket] = [self._cmd]

    def _watch_drops(self, s: socket.socket) -> None:
        """Kernel drop counts and arrival stamps as ancillary data (Linux; skipped elsewhere)."""
        try:
            s.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            if self._kernel_stamps:
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except (OSError, AttributeError):
            return
        self._drops[s.fileno()] = 0

    def _recv(self, s: socket.socket) -> tuple[bytes, tuple[str, int], float]:
        """One datagram, its sender and its arrival time: the kernel's stamp when available
        (so time spent queued before this thread ran counts as latency), else now."""
        fd = s.fileno()
        if fd not in self._drops:
            data, addr = s.recvfrom(65535)
            return data, addr, self._clock()
        data, anc, _flags, addr = s.recvmsg(65535, _CMSG_SPACE)
        t = None
        for level, typ, payload in anc:
            if level != socket.SOL_SOCKET:
                continue
            if typ == SO_RXQ_OVFL and len(payload) >= 4:
                total = int.from_bytes(payload[:4], "little")
                self.stats.kernel_drops += (total - self._drops[fd]) & 0xFFFFFFFF
                self._drops[fd] = total
            elif typ == SO_TIMESTAMPNS and len(payload) >= 16:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                t = sec + nsec * 1e-9
        return data, addr, (t if t is not None else self._clock())

    # --- state --------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self.server_info is not None

    @property
    def local_address(self) -> tuple[str, int]:
        return self._cmd.getsockname()

    @property
    def data_address(self) -> tuple[str, int] | None:
        return self._data.getsockname() if self._data is not None else None

    def clock_frequency_hz(self) -> int:
        return self.server_info.clock_frequency_hz if self.server_info else 0

    # --- sending ------------------------------------------------------------------------
    def _send(self, packet: bytes) -> None:
        try:
            self._cmd.sendto(packet, self._cmd_addr)
        except OSError:
            self.stats.socket_errors += 1

    def send_keepalive(self) -> None:
        self._send(NE.empty(N.MessageId.KEEP_ALIVE))
        self.stats.keepalives_sent += 1

    def request_models(self) -> None:
        self._want_models = True
        self._next_models = 0.0

    def service(self, now: float | None = None) -> float:
        """Send what is due (connect, model request, keep-alive, echo); returns the time until
        the next thing is due (s), for the poll timeout."""
        now = self._clock() if now is None else now
        cfg = self.config
        if self.server_info is None:
            if now >= self._next_connect:
                self._send(NE.encode(N.ConnectRequest("NatNetLib", N.Version(4, 1),
                                                     N.Version(4, 1)), N.NATNET_3_0))
                self.stats.connects_sent += 1
                self._next_connect = now + cfg.connect_retry_s
            return max(0.0, self._next_connect - now)
        due = [now + 3600.0]
        if self._want_models:
            if now >= self._next_models:
                self._send(NE.empty(N.MessageId.REQUEST_MODEL_DEF))
                self.stats.model_requests += 1
                self._next_models = now + cfg.model_request_retry_s
            due.append(self._next_models)
        if not cfg.multicast and cfg.keepalive_period_s > 0:
            if now >= self._next_keepalive:
                self.send_keepalive()
                self._next_keepalive = now + cfg.keepalive_period_s
            due.append(self._next_keepalive)
        if cfg.echo_period_s > 0:
            if now >= self._next_echo:
                stamp = int(now * 1e9) & 0xFFFFFFFFFFFFFFFF
                self._echo_sent[stamp] = now
                if len(self._echo_sent) > 16:
                    self._echo_sent.pop(next(iter(self._echo_sent)))
                self._send(NE.encode(N.EchoRequest(stamp)))
                self.stats.echoes_sent += 1
                self._next_echo = now + cfg.echo_period_s
            due.append(self._next_echo)
        return max(0.0, min(due) - now)

    # --- receiving ----------------------------------------------------------------------
    def poll(self, timeout_s: float,
             on_frame: Callable[[ReceivedFrame, bool], None] | None = None) -> list[ReceivedFrame]:
        """Wait up to ``timeout_s`` for datagrams and handle all that are queued.

        Frames carrying the configured rigid body go, in arrival order, to
        ``on_frame(frame, newest)`` where ``newest`` is true for the last one of what was
        queued — a receiver that fell behind (a starved process) can then run every frame
        through its checks but publish only the newest ("latest wins"). Without a callback the
        frames are returned."""
        try:
            readable, _, _ = select.select(self._sockets, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            self.stats.socket_errors += 1
            return []
        out: list[ReceivedFrame] = []
        for s in readable:
            while True:
                try:
                    data, addr, t_rx = self._recv(s)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.stats.socket_errors += 1
                    break
                got = self.handle_datagram(data, addr, t_rx)
                if got is not None:
                    out.append(got)
        if on_frame is not None:
            last = len(out) - 1
            if last > 0:
                self.stats.backlog_batches += 1
            for i, rf in enumerate(out):
                on_frame(rf, i == last)
            return []
        return out

    def handle_datagram(self, data: bytes, addr: tuple[str, int],
                        recv_time_s: float) -> ReceivedFrame | None:
        """Process one datagram; returns the frame if it carries our rigid body."""
        st = self.stats
        st.packets += 1
        if addr[0] != self._server_ip:
            st.foreign_packets += 1
            return None
        try:
            msg_id, _ = ND.split_header(data)
            if msg_id == N.MessageId.FRAME_OF_DATA:
                if self.version is None:
                    st.frames_before_server_info += 1
                    return None
                frame = ND.decode(data, self.version, full=False)
            else:
                msg = ND.decode(data, self.version or N.NATNET_3_0)
        except N.NatNetError as exc:
            st.count_error(exc)
            return None
        if msg_id == N.MessageId.FRAME_OF_DATA:
            st.frames += 1
            if frame.models_changed:
                st.models_changed_events += 1
                if not self._want_models or self._next_models - recv_time_s > 0.25:
                    self._want_models = True
                    self._next_models = min(self._next_models, recv_time_s)
            if self.body_id is None:
                st.frames_without_body += 1
                return None
            body = frame.rigid_body(self.body_id)
            if body is None:
                st.frames_without_body += 1
                return None
            return ReceivedFrame(frame, body, recv_time_s)
        self._handle_message(msg, recv_time_s)
        return None

    def _handle_message(self, msg: N.Message, recv_time_s: float) -> None:
        st = self.stats
        if isinstance(msg, N.ServerInfo):
            if self.server_info is not None:
                # Motive answers each CONNECT once; a later one is a stray or corrupt datagram
                # and must not change how frames are decoded.
                st.unsolicited += 1
                return
            try:
                version = N.check_version(msg.natnet_version)
            except N.UnsupportedVersion as exc:
                st.count_error(exc)
                return
            if self.config.multicast and self._data is None:
                try:
                    self._open_multicast(msg)
                except OSError as exc:   # keep connecting; the caller reports last_error
                    st.socket_errors += 1
                    group = self.config.multicast_address or msg.multicast_address
                    port = self.config.data_port or msg.data_port
                    self.last_error = (f"cannot join multicast {group}:{port} on "
                                       f"{self.config.local_interface}: {exc}")
                    return
            self.server_info = msg
            self.version = version
            self._want_models = True
            self._next_models = 0.0
            return
        if isinstance(msg, N.ModelDefinitions):
            if not self._want_models:
                st.unsolicited += 1
                return
            self.models = msg
            self._want_models = False
            if self.config.rigid_body_id < 0:
                self.body_id = msg.rigid_body_ids().get(self.config.rigid_body_name)
            return
        if isinstance(msg, N.EchoResponse):
            sent = self._echo_sent.pop(msg.client_stamp, None)
            if sent is not None:
                st.echoes_received += 1
                self.echoes.append(EchoSample(sent, recv_time_s, msg.server_ticks))
                del self.echoes[:-32]
            return
        st.other_messages += 1

    def _open_multicast(self, info: N.ServerInfo) -> None:
        cfg = self.config
        group = cfg.multicast_address or info.multicast_address
        port = cfg.data_port or info.data_port
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.socket_buffer_bytes)
            self._watch_drops(s)
            s.bind((group, port))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(group) + socket.inet_aton(cfg.local_interface))
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self._data = s
        self._sockets.append(s)

    def close(self) -> None:
        if self.server_info is not None:
            self._send(NE.empty(N.MessageId.DISCONNECT))
        for s in self._sockets:
            try:
                s.close()
            except OSError:
                pass
        self._sockets = []
