"""Writing a recording: a ROS 2 bag (MCAP storage) through ``rosbags``, flushed at least every second.

rosbags closes an MCAP chunk only when it reaches 1 MiB (about 10 s of dVRK data), so a crash
could lose that much. The writer closes the chunk and flushes the file every ``flush_interval_ns``
of message time; after a SIGKILL the file holds every complete chunk, and
:mod:`dvstear.recording.reader` reads it up to there (the bag's metadata.yaml, written at close, is
not needed).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import pq_xyzw_from_transform
from dvstear.recording.topics import BOOL, CAMERA_INFO, COMPRESSED_IMAGE, JOY, STRING, topic_table

__all__ = ["RecordingError", "RecordingWriter", "typestore"]


class RecordingError(DvstearError):
    """A recording cannot be written or read."""


def typestore():  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _checksum_chunks(storage: Any) -> None:
    """Make rosbags' MCAP storage write each chunk's CRC (it writes 0, "not computed").

    The reader checks the CRC of every chunk, so a damaged one is reported, never read as data.
    rosbags has no option for it: its ``close_chunk`` is wrapped to patch the 4-byte
    ``uncompressed_crc`` field (MCAP spec: opcode, record length, two stamps and the size before
    it) once the chunk is written.
    """
    if storage is None or not hasattr(storage, "close_chunk") or not hasattr(storage, "bio"):
        return
    original = storage.close_chunk

    def close_chunk() -> None:
        import zlib

        content = storage.chunk.bio.getvalue()
        start = storage.bio.tell()
        original()
        if not content:
            return
        end = storage.bio.tell()
        storage.bio.seek(start + 9 + 24)
        storage.bio.write(struct.pack("<I", zlib.crc32(content) & 0xFFFFFFFF))
        storage.bio.seek(end)

    storage.close_chunk = close_chunk


_CDR_LE = b"\x00\x01\x00\x00"  # the encapsulation: plain CDR, little endian


def _cdr_string(out: bytearray, text: str) -> None:
    """A CDR string at the end of ``out`` (a payload after the 4-byte encapsulation): aligned to 4,
    its length with the terminating NUL, the bytes, the NUL."""
    data = text.encode("utf-8")
    out += b"\x00" * (-(len(out) - 4) % 4)
    out += struct.pack("<I", len(data) + 1) + data + b"\x00"


def _cdr_prefix(frame_id: str, names: tuple[str, ...] | None = None) -> tuple[bytes, bytes]:
    """What a ``PoseStamped`` (``names`` None) or a ``JointState`` message holds between its stamp
    and its doubles: the frame_id (and the joint names), then (a ``JointState``) the positions'
    count, then padding so that the doubles start 8-aligned. Returns the bytes before the count and
    those after it (the count is each message's; a ``PoseStamped`` has none: all in the first)."""
    out = bytearray(_CDR_LE + bytes(8))  # the stamp's place
    _cdr_string(out, frame_id)
    count_at = len(out)
    if names is not None:
        out += b"\x00" * (-(len(out) - 4) % 4)
        out += struct.pack("<I", len(names))
        for name in names:
            _cdr_string(out, name)
        out += b"\x00" * (-(len(out) - 4) % 4)
        count_at = len(out)
        out += bytes(4)  # the positions' count, written per message
    out += b"\x00" * (-(len(out) - 4) % 8)
    if names is None:
        return bytes(out[12:]), b""
    return bytes(out[12:count_at]), bytes(out[count_at + 4 :])


class RecordingWriter:
    """Writes the topics of :func:`topic_table` to ``path`` (a bag folder holding ``<name>.mcap``).

    Poses and joint states, hundreds a second, are serialised by :meth:`_pose_cdr` and
    :meth:`_joints_cdr` (struct.pack of their fixed CDR layout: rosbags' generic serialiser took
    most of the recorder's time per sample); tests/recording compare their bytes with rosbags' own.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        psms: tuple[str, ...],
        metadata: dict[str, Any],
        flush_interval_ns: int = 500_000_000,
        video_rig: str | None = None,
        jpeg_quality: int = 90,
        extra_topics: dict[str, str] | None = None,
    ) -> None:
        """``extra_topics``: topic -> message type beyond :func:`topic_table` (a consensus's spread)."""
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise RecordingError(f"{self.path}: exists already; choose a new recording name (nothing was overwritten)")
        self.ts = typestore()
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._w.open()
        _checksum_chunks(self._w.storage)
        self._conns = {
            topic: self._w.add_connection(topic, msgtype, typestore=self.ts)
            for topic, msgtype in {**topic_table(psms, video_rig), **(extra_topics or {})}.items()
        }
        self.video_rig, self.jpeg_quality = video_rig, int(jpeg_quality)
        self._types = self.ts.types
        self._prefixes: dict[tuple[str, Any], tuple[bytes, bytes]] = {}
        self.flush_interval_ns = flush_interval_ns
        self._last_flush_ns: int | None = None
        self._max_ns = 0
        #: the latest stamp written before the last flush: everything up to it is on disk
        self.flushed_ns = 0
        self.counts: dict[str, int] = dict.fromkeys(self._conns, 0)
        #: called before each chunk is closed, to write what belongs with the messages in it (the
        #: recorder's task poses, computed a few samples at a time)
        self.before_flush: list[Callable[[], None]] = []
        self._flushing = False
        self._w.set_custom_data("dvstear", json.dumps({"version": metadata.get("software_version", "")}))
        self._metadata = metadata
        self.write_json("/dvstear/metadata", int(metadata.get("start_ns", 0)), metadata)
        self.flush()

    def _header(self, stamp_ns: int, frame_id: str):  # type: ignore[no-untyped-def]
        T = self._types
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
            frame_id=frame_id,
        )

    def _write(self, topic: str, stamp_ns: int, msg: Any, msgtype: str) -> None:
        self._w.write(self._conns[topic], int(stamp_ns), self.ts.serialize_cdr(msg, msgtype))
        self._count(topic, stamp_ns)

    def _count(self, topic: str, stamp_ns: int) -> None:
        self.counts[topic] += 1
        self._max_ns = max(self._max_ns, int(stamp_ns))
        if self._last_flush_ns is None:
            self._last_flush_ns = stamp_ns
        elif stamp_ns - self._last_flush_ns >= self.flush_interval_ns and not self._flushing:
            self.flush()
            self._last_flush_ns = stamp_ns

    def write_raw(self, topic: str, stamp_ns: int, cdr: bytes) -> None:
        """A message already serialised (CDR) on one of this recording's topics (``dvstear repair``)."""
        if topic not in self._conns:
            raise RecordingError(f"{self.path}: no topic {topic} in this recording")
        self._w.write(self._conns[topic], int(stamp_ns), bytes(cdr))
        self.counts[topic] += 1
        self._max_ns = max(self._max_ns, int(stamp_ns))

    def _cdr_write(self, topic: str, stamp_ns: int, cdr: bytes) -> None:
        self._w.write(self._conns[topic], int(stamp_ns), cdr)
        self._count(topic, stamp_ns)

    def _pose_cdr(self, stamp_ns: int, a_T_b: ArrayLike, frame_id: str) -> bytes:
        """A ``geometry_msgs/PoseStamped`` in CDR: the stamp, the frame_id, position and orientation."""
        key = ("pose", frame_id)
        if key not in self._prefixes:
            self._prefixes[key] = _cdr_prefix(frame_id)
        head, _ = self._prefixes[key]
        t, q = pq_xyzw_from_transform(np.asarray(a_T_b, dtype=np.float64))
        stamp = struct.pack("<iI", stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        return _CDR_LE + stamp + head + struct.pack("<7d", *t.tolist(), *q.tolist())

    def _joints_cdr(self, stamp_ns: int, names: tuple[str, ...], positions: ArrayLike) -> bytes:
        """A ``sensor_msgs/JointState`` in CDR: the stamp, no frame_id, the names, the positions, no
        velocities or efforts (their two counts, 0; the positions end 8-aligned, so no padding)."""
        key = ("joints", names)
        if key not in self._prefixes:
            self._prefixes[key] = _cdr_prefix("", names)
        head, tail = self._prefixes[key]
        pos = np.asarray(positions, dtype=np.float64).ravel()
        stamp = struct.pack("<iI", stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        return _CDR_LE + stamp + head + struct.pack("<I", pos.size) + tail + pos.astype("<f8").tobytes() + bytes(8)

    def write_pose(self, topic: str, stamp_ns: int, a_T_b: ArrayLike, frame_id: str) -> None:
        self._cdr_write(topic, stamp_ns, self._pose_cdr(int(stamp_ns), a_T_b, frame_id))

    def write_joints(self, topic: str, stamp_ns: int, names: tuple[str, ...], positions: ArrayLike) -> None:
        self._cdr_write(topic, stamp_ns, self._joints_cdr(int(stamp_ns), tuple(names), positions))

    def write_joy(self, topic: str, stamp_ns: int, state: int) -> None:
        T = self._types
        msg = T[JOY](
            header=self._header(stamp_ns, ""),
            axes=np.zeros(0, dtype=np.float32),
            buttons=np.array([state], dtype=np.int32),
        )
        self._write(topic, stamp_ns, msg, JOY)

    def write_bool(self, topic: str, stamp_ns: int, value: bool) -> None:
        self._write(topic, stamp_ns, self._types[BOOL](data=bool(value)), BOOL)

    def write_json(self, topic: str, stamp_ns: int, obj: Any) -> None:
        self._write(topic, stamp_ns, self._types[STRING](data=json.dumps(obj)), STRING)

    def write_stereo(self, stamp_ns: int, left: Any, right: Any, cameras: tuple[Any, Any]) -> None:
        """A stereo pair (RGB uint8) as JPEG ``CompressedImage`` messages with their ``CameraInfo``."""
        import cv2

        from dvstear.sources.contract import camera_info_fields

        if self.video_rig is None:
            raise RecordingError("this recording was opened without video (video_rig=None)")
        T = self._types
        for eye, img, cam in (("left", left, cameras[0]), ("right", right, cameras[1])):
            ok, jpg = cv2.imencode(
                ".jpg", cv2.cvtColor(np.asarray(img), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
            if not ok:
                raise RecordingError(f"cannot encode the {eye} image of {stamp_ns} as JPEG")
            frame = f"{self.video_rig}_{eye}"
            f = camera_info_fields(cam)
            info = T[CAMERA_INFO](
                header=self._header(stamp_ns, frame),
                height=int(f["height"]),
                width=int(f["width"]),
                distortion_model=f["distortion_model"],
                d=np.asarray(f["D"], dtype=np.float64),
                k=np.asarray(f["K"], dtype=np.float64),
                r=np.asarray(f["R"], dtype=np.float64),
                p=np.asarray(f["P"], dtype=np.float64),
                binning_x=0,
                binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            self._write(f"/{self.video_rig}/{eye}/camera_info", stamp_ns, info, CAMERA_INFO)
            msg = T[COMPRESSED_IMAGE](header=self._header(stamp_ns, frame), format="jpeg", data=jpg.ravel())
            self._write(f"/{self.video_rig}/{eye}/image_raw/compressed", stamp_ns, msg, COMPRESSED_IMAGE)

    def flush(self) -> None:
        """Close the pending MCAP chunk and push it to disk (relies on rosbags' McapWriter storage)."""
        self._flushing = True
        try:
            for hook in self.before_flush:
                hook()
        finally:
            self._flushing = False
        storage = self._w.storage
        if storage is not None and hasattr(storage, "close_chunk") and storage.chunk.bio.tell():
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None:
            bio.flush()
            os.fsync(bio.fileno())
        self.flushed_ns = self._max_ns

    def update_metadata(self, **entries: Any) -> None:
        """Entries known only at the end (a trial's follow score): in the metadata written at close."""
        self._metadata.update(entries)

    def close(self) -> None:
        """Close the file. The metadata is written once more in the last chunk: a recording whose first
        chunk is damaged still says what it is."""
        if self._w.storage is not None:
            for hook in self.before_flush:
                hook()
            self.write_json(
                "/dvstear/metadata", max(self._max_ns, int(self._metadata.get("start_ns", 0))), self._metadata
            )
        self._w.close()
