"""Reading recordings into numpy arrays, saying what could not be read.

The MCAP container is scanned record by record (:mod:`dvstear.recording.mcap_scan`, written by
hand: neither rosbags nor the mcap package read a file cut off in the middle, which is what a crash
leaves, nor go on past a damaged chunk); here its messages are decoded. A file cut off is read up
to its last complete chunk (``truncated``). A damaged part (a chunk whose CRC or structure fails,
bytes that are no record) is skipped up to the next well-formed chunk and kept in ``damaged`` with
its offset, size, time span and reason, and every stream gets a gap across it; one message that
cannot be decoded is skipped the same way. Nothing is dropped without a word. Messages are decoded
with rosbags' CDR deserializer. Any malformed input raises :class:`RecordingError`, never anything
else.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.geometry.transforms import transform_from_pq_xyzw
from dvstear.recording.mcap_scan import MAGIC, _mcap_file, _raw
from dvstear.recording.writer import RecordingError, typestore

__all__ = ["Recording", "decode_image", "read_recording"]

log = logging.getLogger(__name__)
Array = NDArray[np.float64]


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
    #: parts of the file that could not be read: offset and bytes (None for single messages),
    #: the time span they covered and why (every stream also has a ``damaged`` gap across it)
    damaged: list[dict[str, Any]] = field(default_factory=list)
    #: video, where the recording has some: topic -> [(stamp_ns, CDR bytes)] of ``sensor_msgs/Image`` or
    #: ``CompressedImage`` messages, decoded on demand (:func:`decode_image`); and the cameras' infos
    images: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    image_types: dict[str, str] = field(default_factory=dict)
    camera_infos: dict[str, Any] = field(default_factory=dict)  # topic -> the first CameraInfo message

    def loss(self) -> str | None:
        """One line saying what is missing from this recording (None: nothing), for every reader's warning."""
        parts = []
        if self.damaged:
            span = sum(max(0, d["end_ns"] - d["start_ns"]) for d in self.damaged) * 1e-9
            nbytes = sum(d["bytes"] or 0 for d in self.damaged)
            parts.append(
                f"{len(self.damaged)} damaged part(s) skipped ({nbytes} bytes, about {span:.2f} s of data; "
                "every stream has a gap there)"
            )
        if self.truncated:
            ends = [int(st[-1]) for st in self.stamps.values() if len(st)]
            start = int(self.metadata.get("start_ns", 0) or 0)
            upto = f" after {(max(ends) - start) * 1e-9:.2f} s" if ends and start else ""
            parts.append(
                f"truncated{upto}: the file ends without being closed (the recorder was stopped hard), "
                "read up to its last complete chunk"
            )
        return f"{self.path}: " + "; ".join(parts) if parts else None

    def s_T_psm(self, psm: str) -> tuple[NDArray[np.int64], Array]:
        topic = f"/{psm}/task_cp"
        if topic not in self.poses:
            raise RecordingError(f"{self.path}: no {topic} in this recording")
        return self.stamps[topic], self.poses[topic]


def read_recording(path: str | os.PathLike[str], warn: bool = True) -> Recording:
    """Read a recording (bag folder or .mcap file); with ``warn``, what is missing from it
    (:meth:`Recording.loss`) is logged as a warning, so that every command that reads one says so."""
    p = Path(path)
    f = _mcap_file(p)
    try:
        data = f.read_bytes()
    except OSError as exc:
        raise RecordingError(f"{f}: cannot read ({exc.strerror})") from exc
    if not data.startswith(MAGIC):
        raise RecordingError(f"{f}: not an MCAP file")
    try:
        rec = _parse(p, data)
    except RecordingError:
        raise
    except Exception as exc:  # corrupted content: report, never crash with a random error
        raise RecordingError(f"{f}: corrupted recording ({type(exc).__name__}: {exc})") from exc
    loss = rec.loss() if warn else None
    if loss:
        log.warning("%s", loss)
    return rec


def _parse(p: Path, data: bytes) -> Recording:
    ts = typestore()
    raw_rec = _raw(data)
    types, damaged, bad_msgs = raw_rec.types, raw_rec.damaged, raw_rec.bad_msgs
    rec = Recording(p, {}, {}, truncated=raw_rec.truncated)
    for topic, msgs in raw_rec.messages.items():
        msgtype = types[topic]
        if msgtype.endswith("/Image") or msgtype.endswith("/CompressedImage"):
            rec.images[topic], rec.image_types[topic] = msgs, msgtype  # large: decoded frame by frame
            continue
        fast = _fast_arrays(ts, msgs, msgtype)
        if fast is not None:
            _decode_arrays(rec, topic, msgtype, np.array([t for t, _ in msgs], dtype=np.int64), *fast)
            continue
        decoded = []
        for t, b in msgs:
            try:
                decoded.append((t, ts.deserialize_cdr(b, msgtype)))
            except Exception:
                bad_msgs[topic].append(t)
        if msgtype.endswith("/CameraInfo"):
            if decoded:
                rec.camera_infos[topic] = decoded[0][1]
            continue
        _decode_topic(rec, topic, msgtype, decoded, bad_msgs)
    _report_damage(rec, damaged, raw_rec.good_spans, bad_msgs, raw_rec.streams)
    if not rec.metadata:
        if damaged:
            raise RecordingError(
                f"{p}: its dvstear metadata is in a damaged part of the file ({len(damaged)} damaged region(s)); "
                "nothing can be trusted without it"
            )
        raise RecordingError(f"{p}: no dvstear metadata (not a dvstear recording, or cut off before its first second)")
    return rec


def _report_damage(
    rec: Recording,
    damaged: list[dict[str, Any]],
    good_spans: list[tuple[int, int, int]],
    bad_msgs: dict[str, list[int]],
    streams: list[str],
) -> None:
    """Every damaged region and message as ``rec.damaged`` (and a gap of every stream across it)."""
    import bisect

    offsets = [o for o, _, _ in good_spans]

    for d in sorted(damaged, key=lambda d: d["offset"]):
        k = bisect.bisect_left(offsets, d["offset"])
        before = good_spans[k - 1][2] if k > 0 else None
        after = good_spans[k][1] if k < len(good_spans) else None
        lo, hi = before, after
        own = d.pop("chunk_ns", None)
        if own is not None and (before is None or own[0] >= before) and (after is None or own[1] <= after):
            lo, hi = own  # the chunk's own header is consistent with its neighbours
        if lo is None:
            lo = hi if hi is not None else 0
        if hi is None:
            hi = lo
        # bytes between records whose neighbours follow each other closely held an index, not data
        lost = own is not None or before is None or after is None or int(hi) - int(lo) > 50_000_000
        entry = {
            "offset": int(d["offset"]),
            "bytes": int(d["bytes"]),
            "start_ns": int(lo),
            "end_ns": int(hi),
            "reason": d["reason"] + ("" if lost else " (no data lost: the samples on either side are continuous)"),
        }
        rec.damaged.append(entry)
        for topic in streams if lost else ():
            rec.gaps.append(
                {
                    "stream": topic,
                    "start_ns": int(lo),
                    "end_ns": int(hi),
                    "reason": f"damaged: {d['reason']} ({d['bytes']} bytes at offset {d['offset']})",
                }
            )
    for topic, stamps in sorted(bad_msgs.items()):
        if not stamps:
            continue
        rec.damaged.append(
            {
                "offset": None,
                "bytes": None,
                "start_ns": int(min(stamps)),
                "end_ns": int(max(stamps)),
                "reason": f"{len(stamps)} message(s) of {topic} cannot be decoded",
            }
        )
        if topic != "?" and not topic.startswith("/dvstear/"):
            rec.gaps.append(
                {
                    "stream": topic,
                    "start_ns": int(min(stamps)),
                    "end_ns": int(max(stamps)),
                    "reason": f"damaged: {len(stamps)} message(s) cannot be decoded",
                }
            )


def _cdr_string_end(buf: bytes, at: int) -> int:
    """Where the CDR string starting (its uint32 length, 4-aligned) at ``at`` ends."""
    at = _align(at, 4)
    return at + 4 + int.from_bytes(buf[at : at + 4], "little")


def _align(at: int, n: int) -> int:
    """``at`` (an offset in the message, after its 4-byte encapsulation header) aligned to ``n``."""
    return 4 + -(-(at - 4) // n) * n


def _fast_arrays(ts: Any, msgs: list[tuple[int, bytes]], msgtype: str) -> tuple[Any, ...] | None:
    """The arrays of a pose or joint-state topic read from its messages as one block, or None.

    rosbags' deserializer builds one Python object per field at about 0.1 ms a message, most of the
    time it takes to read a recording; a topic's messages share one layout (the same frame and joint
    names, so the same length), and then the values sit at the same offsets in each. This finds the
    offsets from the first message's CDR layout and checks the block: the same length, little-endian
    CDR, the same header strings, and the first and last message equal to rosbags' reading of them.
    Anything else (a damaged or odd message) returns None and the topic is read message by message.
    """
    pose = msgtype.endswith("PoseStamped")
    if not msgs or not (pose or msgtype.endswith("JointState")):
        return None
    first = msgs[0][1]
    n = len(first)
    if n < 16 or first[:2] != b"\x00\x01" or any(len(b) != n for _, b in msgs):
        return None
    at = _cdr_string_end(first, 12)  # header: stamp (8 bytes), then the frame id
    try:
        if pose:
            start, width = _align(at, 8), 7
        else:
            count = int.from_bytes(first[_align(at, 4) : _align(at, 4) + 4], "little")  # the joint names
            at = _align(at, 4) + 4
            for _ in range(count):
                at = _cdr_string_end(first, at)
            at = _align(at, 4)
            width = int.from_bytes(first[at : at + 4], "little")  # the positions
            start = _align(at + 4, 8)
        if start + 8 * width > n:
            return None
        block = np.frombuffer(b"".join(b for _, b in msgs), dtype=np.uint8).reshape(len(msgs), n)
        same = block[:, :start] == block[0, :start]
        if not (same[:, :4].all() and same[:, 12:].all()):  # the encapsulation, the strings and counts
            return None
        values = np.ascontiguousarray(block[:, start : start + 8 * width]).view("<f8").reshape(len(msgs), width)
        for k in (0, len(msgs) - 1):  # the layout as rosbags reads it
            m = ts.deserialize_cdr(msgs[k][1], msgtype)
            want = (
                [
                    m.pose.position.x,
                    m.pose.position.y,
                    m.pose.position.z,
                    *(getattr(m.pose.orientation, c) for c in "xyzw"),
                ]
                if pose
                else list(m.position)
            )
            if not np.array_equal(values[k], np.asarray(want, dtype=np.float64), equal_nan=True):
                return None
    except Exception:  # anything unexpected in the layout: the message-by-message reading decides
        return None
    if pose:
        return values[:, :3], values[:, 3:]
    return values, list(m.name)


def _decode_arrays(rec: Recording, topic: str, msgtype: str, stamps: Any, *arrays: Any) -> None:
    """:func:`_decode_topic` for a topic read as one block (:func:`_fast_arrays`)."""
    rec.stamps[topic] = stamps
    if msgtype.endswith("PoseStamped"):
        _store_poses(rec, topic, *arrays)
    else:
        rec.joints[topic], rec.joint_names[topic] = arrays


def _store_poses(rec: Recording, topic: str, xyz: Any, quat: Any) -> None:
    """A topic's poses, corrupted samples (non-finite, not a unit quaternion) made a gap."""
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


def _decode_topic(
    rec: Recording, topic: str, msgtype: str, decoded: list[tuple[int, Any]], bad_msgs: dict[str, list[int]]
) -> None:
    """The arrays of one topic from its decoded messages (samples that fail their checks become gaps)."""
    rec.stamps[topic] = np.array([t for t, _ in decoded], dtype=np.int64)
    if msgtype.endswith("PoseStamped"):
        xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in decoded]).reshape(-1, 3)
        o = [m.pose.orientation for _, m in decoded]
        quat = np.array([[q.x, q.y, q.z, q.w] for q in o]).reshape(-1, 4)
        _store_poses(rec, topic, xyz, quat)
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
        docs = []
        for t, m in decoded:
            try:
                docs.append(json.loads(m.data))
            except ValueError:
                bad_msgs[topic].append(t)
        if topic == "/dvstear/metadata" and docs:
            # the first copy (written at the start), with what the last one (at close) added
            dicts = [d for d in docs if isinstance(d, dict)]
            rec.metadata = {**dicts[-1], **dicts[0]} if dicts else {}
        elif topic == "/dvstear/gaps":
            rec.gaps = [
                g for g in docs if isinstance(g, dict) and {"stream", "start_ns", "end_ns"} <= set(g)
            ] + rec.gaps
        elif topic == "/dvstear/segments":
            rec.segments = [g for g in docs if isinstance(g, dict)]
        elif topic == "/dvstear/timing" and docs:
            rec.timing = docs[-1]


def decode_image(rec: Recording, topic: str, index: int) -> NDArray[np.uint8]:
    """Frame ``index`` of an image topic of ``rec`` as RGB uint8 (H, W, 3)."""
    from dvstear.sources.contract import image_to_rgb

    _stamp, cdr = rec.images[topic][index]
    try:
        msg = typestore().deserialize_cdr(cdr, rec.image_types[topic])
    except Exception as exc:
        raise RecordingError(f"{rec.path}: frame {index} of {topic} cannot be decoded ({exc})") from exc
    return image_to_rgb(msg)
