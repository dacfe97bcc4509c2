"""A linear scanner of MCAP files that survives truncation: reads every complete record front to
back (schemas, channels, messages inside chunks, metadata) and stops at the first damaged or
incomplete one. The ``mcap`` library's readers stop at a truncated record, hence this parser;
``recovery`` rebuilds bags from its result.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .metadata import MCAP_MAGIC, BagError

# MCAP record opcodes
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x08, 0x09, 0x0C, 0x0F


@dataclass
class ScannedMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class ScanResult:
    """What a linear scan of a (possibly truncated) MCAP file found."""

    profile: str = ""
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    messages: list[ScannedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks_ok: int = 0
    chunks_bad: int = 0
    complete: bool = False       # a footer was reached
    stopped_at: int = 0          # byte offset where the scan stopped
    size: int = 0
    problem: str = ""


def _str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _bytes32(buf: memoryview, pos: int) -> tuple[bytes, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]), pos + n


def _map(buf: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    out: dict[str, str] = {}
    while pos < end:
        k, pos = _str(buf, pos)
        v, pos = _str(buf, pos)
        out[k] = v
    return out, end


def _parse_records(buf: memoryview, res: ScanResult, sink: list[ScannedMessage],
                   in_chunk: bool) -> None:
    pos = 0
    n = len(buf)
    while pos + 9 <= n:
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body = buf[pos + 9:pos + 9 + length]
        if len(body) < length:
            raise BagError("record inside a chunk runs past the chunk's end")
        _handle(op, body, res, sink, in_chunk)
        pos += 9 + length


def _handle(op: int, body: memoryview, res: ScanResult, sink: list[ScannedMessage],
            in_chunk: bool) -> None:
    if op == OP_SCHEMA:
        (sid,) = struct.unpack_from("<H", body, 0)
        name, p = _str(body, 2)
        enc, p = _str(body, p)
        data, p = _bytes32(body, p)
        if sid:
            res.schemas[sid] = (name, enc, data)
    elif op == OP_CHANNEL:
        (cid, sid) = struct.unpack_from("<HH", body, 0)
        topic, p = _str(body, 4)
        enc, p = _str(body, p)
        meta, p = _map(body, p)
        res.channels[cid] = (topic, sid, enc, meta)
    elif op == OP_MESSAGE:
        cid, seq, lt, pt = struct.unpack_from("<HIQQ", body, 0)
        sink.append(ScannedMessage(cid, seq, lt, pt, bytes(body[22:])))
    elif op == OP_METADATA and not in_chunk:
        name, p = _str(body, 0)
        meta, p = _map(body, p)
        res.metadata[name] = meta


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise BagError(f"chunk compression {compression!r} is not supported (zstd, lz4 or none)")


def _read_chunk(body: memoryview, pos: int, res: ScanResult) -> None:
    """Decompress and check the chunk record at byte ``pos``, add its messages to ``res``.
    Raises on any damage (the caller counts the chunk as bad and ends the scan)."""
    st, et, usize, ucrc = struct.unpack_from("<QQQI", body, 0)
    comp, p = _str(body, 28)
    (rlen,) = struct.unpack_from("<Q", body, p)
    records = bytes(body[p + 8:p + 8 + rlen])
    if len(records) < rlen:
        raise BagError("chunk records truncated")
    data = _decompress(comp, records, usize)
    if len(data) != usize or (ucrc and zlib.crc32(data) != ucrc):
        raise BagError(f"chunk at byte {pos} fails its size/CRC check")
    sink: list[ScannedMessage] = []
    _parse_records(memoryview(data), res, sink, in_chunk=True)
    res.messages.extend(sink)
    res.chunks_ok += 1


def scan_mcap(path: str | Path, progress: Callable[[int], None] | None = None) -> ScanResult:
    """Read every complete record of an MCAP file front to back, stopping at a truncation.

    A chunk whose bytes are incomplete, whose CRC does not match or that does not decompress is
    counted in ``chunks_bad`` and ends the scan (what follows a damaged chunk is not trusted).
    Raises BagError for an empty file or one that is not MCAP at all.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror}") from exc
    res = ScanResult(size=len(raw))
    if not raw:
        raise BagError(f"{path} is empty (0 bytes): the recorder died before writing anything; "
                       "there is nothing to recover")
    if raw[:8] != MCAP_MAGIC:
        raise BagError(f"{path} is not an MCAP file (magic {raw[:8]!r}, expected {MCAP_MAGIC!r})")
    buf = memoryview(raw)
    pos = 8
    last_report = 0
    while True:
        if progress and pos - last_report >= 1 << 20:
            progress(pos - last_report)
            last_report = pos
        if pos + 9 > len(buf):
            res.problem = "file ends inside a record header (truncated)" if pos < len(buf) else \
                "file ends without a footer (truncated)"
            break
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        if op == 0 or pos + 9 + length > len(buf):
            res.problem = (f"record at byte {pos} (opcode 0x{op:02x}, {length} bytes) runs past "
                           f"the end of the file ({len(buf)} bytes): truncated")
            break
        body = buf[pos + 9:pos + 9 + length]
        try:
            if op == OP_HEADER:
                res.profile, _ = _str(body, 0)
            elif op == OP_FOOTER:
                res.complete = True
                pos += 9 + length
                break
            elif op == OP_CHUNK:
                _read_chunk(body, pos, res)
            elif op == OP_DATA_END:
                pass
            else:
                _handle(op, body, res, res.messages, in_chunk=False)
        except Exception as exc:  # any damage (bad lengths, CRC, codec, UTF-8) ends the scan
            if op == OP_CHUNK:
                res.chunks_bad += 1
            res.problem = f"damaged record at byte {pos} (opcode 0x{op:02x}): {exc}"
            break
        pos += 9 + length
    if progress and pos > last_report:
        progress(pos - last_report)
    res.stopped_at = pos
    return res
