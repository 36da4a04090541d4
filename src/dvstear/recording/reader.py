"""Reading recordings into numpy arrays, tolerant of truncated files.

MCAP is read record by record (written by hand: neither rosbags nor the mcap package read a file
cut off in the middle, which is what a crash leaves). Reading stops at the first incomplete
record; every complete chunk before it is returned. Messages are decoded with rosbags' CDR
deserializer. Any malformed input raises :class:`RecordingError`, never anything else.
"""

from __future__ import annotations

import json
import os
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.geometry.transforms import transform_from_pq_xyzw
from dvstear.recording.writer import RecordingError, typestore

__all__ = ["Recording", "decode_image", "read_recording"]

MAGIC = b"\x89MCAP0\r\n"
Array = NDArray[np.float64]


def _mcap_file(path: Path) -> Path:
    if not path.exists() and path.suffix == ".mcap" and path.with_suffix("").is_dir():
        path = path.with_suffix("")  # `record --out run1.mcap` writes the bag folder run1/
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise RecordingError(f"{path}: no .mcap file in this bag folder")
        return files[0]
    return path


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


def _string(body: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4 : pos + 4 + n].decode("utf-8"), pos + 4 + n


@dataclass
class Recording:
    """A recording in memory: per topic, stamps (int64 ns) and decoded fields as numpy arrays."""

    path: Path
    metadata: dict[str, Any]
    stamps: dict[str, NDArray[np.int64]]
    poses: dict[str, Array] = field(default_factory=dict)  # topic -> (N, 4, 4)
    joints: dict[str, Array] = field(default_factory=dict)  # topic -> (N, K)
    joint_names: dict[str, list[str]] = field(default_factory=dict)
    values: dict[str, Array] = field(default_factory=dict)  # buttons, collision -> (N,)
    gaps: list[dict[str, Any]] = field(default_factory=list)
    segments: list[dict[str, Any]] = field(default_factory=list)
    timing: dict[str, Any] = field(default_factory=dict)  # ROS sources: per-stream messages, missed, latency
    truncated: bool = False
    #: video, where the recording has some: topic -> [(stamp_ns, CDR bytes)] of ``sensor_msgs/Image`` or
    #: ``CompressedImage`` messages, decoded on demand (:func:`decode_image`); and the cameras' infos
    images: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    image_types: dict[str, str] = field(default_factory=dict)
    camera_infos: dict[str, Any] = field(default_factory=dict)  # topic -> the first CameraInfo message

    def s_T_psm(self, psm: str) -> tuple[NDArray[np.int64], Array]:
        topic = f"/{psm}/task_cp"
        if topic not in self.poses:
            raise RecordingError(f"{self.path}: no {topic} in this recording")
        return self.stamps[topic], self.poses[topic]


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording (bag folder or .mcap file)."""
    p = Path(path)
    f = _mcap_file(p)
    try:
        data = f.read_bytes()
    except OSError as exc:
        raise RecordingError(f"{f}: cannot read ({exc.strerror})") from exc
    if not data.startswith(MAGIC):
        raise RecordingError(f"{f}: not an MCAP file")
    try:
        return _parse(p, data)
    except RecordingError:
        raise
    except Exception as exc:  # corrupted content: report, never crash with a random error
        raise RecordingError(f"{f}: corrupted recording ({type(exc).__name__}: {exc})") from exc


def _parse(p: Path, data: bytes) -> Recording:
    ts = typestore()
    top, _clean = _records(data, len(MAGIC), len(data))
    channels: dict[int, tuple[str, str]] = {}
    schemas: dict[int, str] = {}
    raw: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    footer = False
    for op, body in top:
        if op == 0x06:  # chunk
            comp, pos = _string(body, 28)
            (size,) = struct.unpack_from("<Q", body, pos)
            payload = body[pos + 8 : pos + 8 + size]
            if comp == "zstd":
                from backports import zstd

                payload = zstd.decompress(payload)
            elif comp:
                raise RecordingError(f"unsupported chunk compression {comp!r}")
            inner, _ok = _records(payload, 0, len(payload))
            for iop, ibody in inner:
                if iop == 0x03:
                    (sid,) = struct.unpack_from("<H", ibody, 0)
                    name, _ = _string(ibody, 2)
                    schemas[sid] = name
                elif iop == 0x04:
                    cid, sid = struct.unpack_from("<HH", ibody, 0)
                    topic, _ = _string(ibody, 4)
                    channels[cid] = (topic, schemas.get(sid, ""))
                elif iop == 0x05:
                    cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", ibody, 0)
                    if cid in channels:
                        raw[channels[cid][0]].append((log_time, ibody[22:]))
        elif op in (0x02, 0x0F):  # footer or data end: the file was closed cleanly
            footer = True
            break
    types = {topic: msgtype for topic, msgtype in channels.values()}
    rec = Recording(p, {}, {}, truncated=not footer)
    for topic, msgs in raw.items():
        msgtype = types[topic]
        if msgtype.endswith("/Image") or msgtype.endswith("/CompressedImage"):
            rec.images[topic], rec.image_types[topic] = msgs, msgtype  # large: decoded frame by frame
            continue
        if msgtype.endswith("/CameraInfo"):
            if msgs:
                rec.camera_infos[topic] = ts.deserialize_cdr(msgs[0][1], msgtype)
            continue
        decoded = [(t, ts.deserialize_cdr(b, msgtype)) for t, b in msgs]
        rec.stamps[topic] = np.array([t for t, _ in decoded], dtype=np.int64)
        if msgtype.endswith("PoseStamped"):
            xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in decoded]).reshape(
                -1, 3
            )
            o = [m.pose.orientation for _, m in decoded]
            quat = np.array([[q.x, q.y, q.z, q.w] for q in o]).reshape(-1, 4)
            # the writer stores unit quaternions and finite positions: anything else is damage
            with np.errstate(all="ignore"):
                ok = np.isfinite(xyz).all(axis=1) & np.isfinite(quat).all(axis=1)
                ok &= np.abs(np.linalg.norm(np.where(np.isfinite(quat), quat, 0.0), axis=1) - 1.0) < 1e-6
            if not ok.all():
                bad = rec.stamps[topic][~ok]
                rec.gaps.append(
                    {
                        "stream": topic,
                        "start_ns": int(bad.min()),
                        "end_ns": int(bad.max()),
                        "reason": f"{int((~ok).sum())} corrupted samples in the file",
                    }
                )
                rec.stamps[topic] = rec.stamps[topic][ok]
                xyz, quat = xyz[ok], quat[ok]
            rec.poses[topic] = transform_from_pq_xyzw(xyz, quat) if len(xyz) else np.zeros((0, 4, 4))
        elif msgtype.endswith("JointState"):
            sizes = [len(m.position) for _, m in decoded]
            if sizes and len(set(sizes)) > 1:
                # e.g. a sample taken before the arm's first joint state: keep the usual length only
                usual = max(set(sizes), key=sizes.count)
                keep = np.array([n == usual for n in sizes])
                bad = rec.stamps[topic][~keep]
                rec.gaps.append(
                    {
                        "stream": topic,
                        "start_ns": int(bad.min()),
                        "end_ns": int(bad.max()),
                        "reason": f"{int((~keep).sum())} joint states with {sorted(set(sizes) - {usual})} joints "
                        f"instead of {usual}",
                    }
                )
                decoded = [d for d, k in zip(decoded, keep, strict=True) if k]
                rec.stamps[topic] = rec.stamps[topic][keep]
            rec.joints[topic] = np.array([np.asarray(m.position, dtype=np.float64) for _, m in decoded]).reshape(
                len(decoded), -1
            )
            rec.joint_names[topic] = list(decoded[0][1].name) if decoded else []
        elif msgtype.endswith("Joy"):
            rec.values[topic] = np.array([float(m.buttons[0]) if len(m.buttons) else 0.0 for _, m in decoded])
        elif msgtype.endswith("Bool"):
            rec.values[topic] = np.array([float(m.data) for _, m in decoded])
        elif msgtype.endswith("String"):
            docs = [json.loads(m.data) for _, m in decoded]
            if topic == "/dvstear/metadata" and docs:
                rec.metadata = docs[0]
            elif topic == "/dvstear/gaps":
                rec.gaps = docs + rec.gaps
            elif topic == "/dvstear/segments":
                rec.segments = docs
            elif topic == "/dvstear/timing" and docs:
                rec.timing = docs[-1]
    if not rec.metadata:
        raise RecordingError(f"{p}: no dvstear metadata (not a dvstear recording, or cut off before its first second)")
    return rec


def decode_image(rec: Recording, topic: str, index: int) -> NDArray[np.uint8]:
    """Frame ``index`` of an image topic of ``rec`` as RGB uint8 (H, W, 3)."""
    from dvstear.sources.contract import image_to_rgb

    _stamp, cdr = rec.images[topic][index]
    try:
        msg = typestore().deserialize_cdr(cdr, rec.image_types[topic])
    except Exception as exc:
        raise RecordingError(f"{rec.path}: frame {index} of {topic} cannot be decoded ({exc})") from exc
    return image_to_rgb(msg)
