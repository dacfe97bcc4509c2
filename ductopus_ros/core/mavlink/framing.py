"""MAVLink 2 frames as they come off the wire: classifying what pymavlink's robust parser yields
(good frame, bad frame, signature reject), draining a connection without blocking (TCP peer
close reported), per-sender sequence gaps, and ROS stamps as MAVLink ``time_usec``. Shared by
the bridge (``mavlink_bridge``) and the board stand-in (``core/sim/board_standin.py``).
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink: MAVLink 2 framing (before importing it)

from typing import Any

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

#: pymavlink's reason text for a frame whose signature check failed.
_INVALID_SIGNATURE = "Invalid signature"

FRAME_OK = "ok"
FRAME_BAD = "bad"              # CRC error, garbage, MAVLink 1, unknown message id
FRAME_SIGNATURE = "signature"  # rejected by the signature check (unsigned or wrongly signed)


def classify_frame(m: Any) -> str:
    """What a message from pymavlink's robust parser is: a good MAVLink 2 frame or a reject."""
    mtype = m.get_type()
    if mtype == "BAD_DATA":
        return FRAME_SIGNATURE if getattr(m, "reason", "") == _INVALID_SIGNATURE else FRAME_BAD
    buf = getattr(m, "_msgbuf", None)
    if mtype.startswith("UNKNOWN_") or not buf or buf[0] != mav.PROTOCOL_MARKER_V2:
        return FRAME_BAD  # unknown ids cannot be CRC-checked; MAVLink 1 is not spoken here
    return FRAME_OK


def drain(conn: Any, max_reads: int = 1000):
    """Yield every frame pymavlink can parse from what is waiting on ``conn`` (non-blocking).

    Transport errors propagate (the caller reopens); a parser exception drops the buffer and
    yields None so the caller can count a bad frame.
    """
    tcp = isinstance(conn, mavutil.mavtcp)
    for _ in range(max_reads):
        data = _recv_tcp(conn) if tcp else conn.recv(4096)
        if not data:
            return
        try:
            msgs = conn.mav.parse_buffer(data) or []
        except Exception:  # a corner robust parsing does not cover: drop the buffer
            conn.mav.buf = bytearray()
            conn.mav.buf_index = 0
            yield None
            continue
        yield from msgs


def _recv_tcp(conn: Any) -> bytes:
    """TCP read that reports the peer closing (pymavlink's mavtcp only prints it)."""
    if conn.port is None:
        raise ConnectionError("TCP socket closed")
    try:
        data = conn.port.recv(4096)
    except BlockingIOError:
        return b""
    if not data:
        raise ConnectionError("TCP peer closed the connection")
    return data


def sequence_gap(last_seq: int, seq: int) -> int:
    """Frames missing between two consecutive MAVLink sequence numbers (mod 256)."""
    return (seq - last_seq - 1) & 0xFF


def stamp_to_usec(sec: int, nanosec: int) -> int:
    """builtin_interfaces/Time -> microseconds (MAVLink time_usec)."""
    return int(sec) * 1_000_000 + int(nanosec) // 1000
