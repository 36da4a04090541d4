"""The MCAP container of a recording, scanned record by record: chunks, their CRCs, what is damaged.

Written by hand: neither rosbags nor the mcap package read a file cut off in the middle (what a
crash leaves) nor go on past a damaged chunk. :func:`_raw` returns every message whose chunk is
whole and sound (CDR bytes per topic, still encoded), the damaged spans with their offsets and
reasons, and whether the file was cut off; :mod:`dvstear.recording.reader` decodes the messages,
:mod:`dvstear.recording.repair` writes what was readable into a new file.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dvstear.recording.writer import RecordingError

__all__ = ["MAGIC", "RawRecording"]

MAGIC = b"\x89MCAP0\r\n"


def _mcap_file(path: Path) -> Path:
    if not path.exists() and path.suffix == ".mcap" and path.with_suffix("").is_dir():
        path = path.with_suffix("")  # `record --out run1.mcap` writes the bag folder run1/
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise RecordingError(f"{path}: no .mcap file in this bag folder")
        return files[0]
    return path


#: MCAP record opcodes (https://mcap.dev/spec): anything else at a record boundary is damage
_OPCODES = frozenset(range(0x01, 0x11))
_CHUNK, _MESSAGE, _SCHEMA, _CHANNEL, _FOOTER, _DATA_END = 0x06, 0x05, 0x03, 0x04, 0x02, 0x0F
_COMPRESSIONS = ("", "zstd", "lz4")
#: a ROS topic or message type name: a damaged definition is not taken for one
_NAME = re.compile(r"/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z0-9_]+)*")


def _records(data: bytes, start: int, end: int) -> tuple[list[tuple[int, bytes]], bool]:
    """(opcode, body) records in data[start:end]; the flag says whether the end was clean."""
    out: list[tuple[int, bytes]] = []
    pos = start
    while pos < end:
        if pos + 9 > end:
            return out, False
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if pos + 9 + length > end:
            return out, False
        out.append((op, data[pos + 9 : pos + 9 + length]))
        pos += 9 + length
    return out, True


@dataclass
class _Chunk:
    offset: int
    size: int  # bytes of the whole record
    start_ns: int
    end_ns: int
    crc: int
    compression: str
    payload: bytes


def _chunk_at(data: bytes, pos: int) -> _Chunk | None:
    """The chunk record at ``pos`` if its structure holds together (its sizes agree), else None."""
    n = len(data)
    if pos + 9 + 40 > n or data[pos] != _CHUNK:
        return None
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    if pos + 9 + length > n or length < 40:
        return None
    body = pos + 9
    start_ns, end_ns, size, crc, clen = struct.unpack_from("<QQQII", data, body)
    if clen > 8 or body + 32 + clen + 8 > n:
        return None
    try:
        comp = data[body + 32 : body + 32 + clen].decode("ascii")
    except UnicodeDecodeError:
        return None
    if comp not in _COMPRESSIONS:
        return None
    (psize,) = struct.unpack_from("<Q", data, body + 32 + clen)
    if 40 + clen + psize != length or end_ns < start_ns or (not comp and psize != size):
        return None
    payload = data[body + 40 + clen : body + 40 + clen + psize]
    return _Chunk(pos, 9 + length, start_ns, end_ns, crc, comp, payload)


def _next_chunk(data: bytes, pos: int) -> int | None:
    """The offset of the next well-formed chunk at or after ``pos`` (resynchronising after damage)."""
    while True:
        pos = data.find(b"\x06", pos)
        if pos < 0:
            return None
        if _chunk_at(data, pos) is not None:
            return pos
        pos += 1


def _string(body: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4 : pos + 4 + n].decode("utf-8"), pos + 4 + n


@dataclass
class _Scan:
    """What the bytes of a file hold: good chunks, damaged regions, records outside chunks."""

    chunks: list[_Chunk] = field(default_factory=list)
    #: damaged regions in file order: offset, bytes, reason, and the chunk's own stamps if it had a header
    damaged: list[dict[str, Any]] = field(default_factory=list)
    loose: list[tuple[int, bytes]] = field(default_factory=list)  # schema and channel records outside chunks
    data_end: bool = False
    truncated: bool = False


def _scan(data: bytes) -> _Scan:
    """Walk the records of an MCAP file, resynchronising on the next well-formed chunk after damage.

    A record boundary that does not hold (an unknown opcode, a length beyond the file, a chunk whose
    sizes disagree, a record that would swallow a well-formed chunk) starts a damaged region that
    ends at the next well-formed chunk; one that runs to the end of the file is a cut-off file.
    """
    out = _Scan()
    n = len(data)
    pos = len(MAGIC)
    next_chunk: int | None = -1  # cached offset of the next well-formed chunk after pos (-1: unknown)

    def following(at: int) -> int | None:
        nonlocal next_chunk
        if next_chunk is None or next_chunk == -1 or next_chunk <= at:
            next_chunk = _next_chunk(data, at + 1)
        return next_chunk

    while pos < n:
        if out.data_end:
            # the summary section: schemas and channels are worth having, the rest is an index
            if pos + 9 > n:
                break
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            if op not in _OPCODES or pos + 9 + length > n:
                break  # a damaged summary loses no data
            if op in (_SCHEMA, _CHANNEL):
                out.loose.append((op, data[pos + 9 : pos + 9 + length]))
            if op == _FOOTER:
                break
            pos += 9 + length
            continue
        if pos + 9 <= n:
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            if op == _CHUNK:
                chunk = _chunk_at(data, pos)
                if chunk is not None:
                    out.chunks.append(chunk)
                    pos += chunk.size
                    continue
            elif op in _OPCODES and pos + 9 + length <= n:
                nxt = following(pos)
                if nxt is None or nxt >= pos + 9 + length:  # it swallows no chunk: a record
                    if op in (_SCHEMA, _CHANNEL):
                        out.loose.append((op, data[pos + 9 : pos + 9 + length]))
                    elif op in (_DATA_END, _FOOTER):
                        out.data_end = True
                    pos += 9 + length
                    continue
        nxt = following(pos)
        cut = pos + 9 > n or (data[pos] in _OPCODES and pos + 9 + struct.unpack_from("<Q", data, pos + 1)[0] > n)
        if nxt is None:
            if cut:
                out.truncated = True  # the last record was being written when the file ended
            else:
                out.damaged.append({"offset": pos, "bytes": n - pos, "reason": "unreadable to the end of the file"})
                out.truncated = True
            break
        out.damaged.append({"offset": pos, "bytes": nxt - pos, "reason": "unreadable bytes between records"})
        pos = nxt
    if not out.data_end and not out.truncated:
        out.truncated = True  # ended on a record boundary, but was never closed
    return out


def _chunk_records(chunk: _Chunk) -> tuple[list[tuple[int, bytes]], str | None]:
    """The records of a chunk, or the reason it is damaged (CRC, decompression, structure)."""
    payload = chunk.payload
    if chunk.compression == "zstd":
        from backports import zstd

        try:
            payload = zstd.decompress(payload)
        except Exception:
            return [], "its compressed data cannot be decompressed"
    elif chunk.compression == "lz4":
        try:
            import lz4.frame  # type: ignore[import-not-found,import-untyped,unused-ignore]

            payload = lz4.frame.decompress(payload)
        except Exception:
            return [], "its lz4 data cannot be decompressed (is the lz4 package installed?)"
    if chunk.crc and (zlib.crc32(payload) & 0xFFFFFFFF) != chunk.crc:
        return [], "its CRC does not match"
    records, clean = _records(payload, 0, len(payload))
    return records, None if clean else "its last records are cut"


@dataclass
class RawRecording:
    """A recording's messages as stored (CDR bytes per topic, in time order) with what was lost."""

    types: dict[str, str]  # topic -> message type
    messages: dict[str, list[tuple[int, bytes]]]
    damaged: list[dict[str, Any]]
    good_spans: list[tuple[int, int, int]]  # (offset, first, last stamp) of each good chunk
    bad_msgs: dict[str, list[int]]
    truncated: bool

    @property
    def streams(self) -> list[str]:
        return sorted(t for t in self.types if not t.startswith("/dvstear/"))


def _raw(data: bytes) -> RawRecording:
    """Every readable message of an MCAP file, and every loss (see :func:`_scan`)."""
    scan = _scan(data)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    damaged = list(scan.damaged)

    def learn(op: int, body: bytes) -> None:
        try:
            if op == _SCHEMA:
                (sid,) = struct.unpack_from("<H", body, 0)
                name = _string(body, 2)[0]
                if _NAME.fullmatch(name):
                    schemas.setdefault(sid, name)
            elif op == _CHANNEL:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic = _string(body, 4)[0]
                if _NAME.fullmatch(topic) and sid in schemas:
                    channels.setdefault(cid, (topic, schemas[sid]))
        except (struct.error, UnicodeDecodeError):
            pass  # a damaged definition: the summary's copy may still hold it

    # per chunk, in file order: its messages (channel id, log time, CDR) or why it is damaged
    raw_chunks: list[tuple[_Chunk, list[tuple[int, int, bytes]]]] = []
    for chunk in scan.chunks:
        records, reason = _chunk_records(chunk)
        msgs: list[tuple[int, int, bytes]] = []
        for op, body in records:
            if op in (_SCHEMA, _CHANNEL):
                learn(op, body)
            elif op == _MESSAGE and len(body) >= 22:
                cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
                msgs.append((cid, log_time, body[22:]))
        if reason is not None:
            damaged.append(
                {
                    "offset": chunk.offset,
                    "bytes": chunk.size,
                    "reason": f"a chunk {reason}",
                    "chunk_ns": (chunk.start_ns, chunk.end_ns),
                    "kept": len(msgs) if records else 0,
                }
            )
            if chunk.crc or not records:
                continue  # a failed CRC or decompression: nothing in it can be trusted
        raw_chunks.append((chunk, msgs))
    # definitions outside chunks (the summary, no CRC) only fill in what no chunk defined
    for wanted in (_SCHEMA, _CHANNEL):
        for op, body in scan.loose:
            if op == wanted:
                learn(op, body)
    # sort by offset so the neighbours of each damaged region bound its time span
    good_spans = sorted(
        (c.offset, min((t for _, t, _ in m), default=c.start_ns), max((t for _, t, _ in m), default=c.end_ns))
        for c, m in raw_chunks
    )
    raw: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    bad_msgs: dict[str, list[int]] = defaultdict(list)
    for chunk, msgs in raw_chunks:
        lo, hi = chunk.start_ns, chunk.end_ns
        for cid, log_time, cdr in msgs:
            if cid not in channels or not (lo <= log_time <= hi):
                bad_msgs[channels[cid][0] if cid in channels else "?"].append(log_time)
                continue
            raw[channels[cid][0]].append((log_time, cdr))
    for stream in raw.values():
        stream.sort(key=lambda m: m[0])  # chunks out of order lose nothing
    types = {topic: msgtype for topic, msgtype in channels.values()}
    return RawRecording(types, dict(raw), damaged, good_spans, bad_msgs, scan.truncated)
