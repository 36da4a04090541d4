"""The dVRK console's topic contract, defined once for every ROS backend (and the twin's ROS node).

Names, message types, ``header.frame_id`` and QoS come from the dVRK (``shared/reference/dvrk.md``;
sawIntuitiveResearchKit 2.4): a ROS 1 and a ROS 2 backend build their subscriptions and
publications from :func:`contract` and convert messages with the functions below, so the two
cannot drift apart. The README's table is :func:`markdown_table`'s output.

Conversions work on message objects of either ROS version (the same field names; stamps are
``secs/nsecs`` in ROS 1 and ``sec/nanosec`` in ROS 2). A stamp of 0 means "no valid data"
(dVRK 2.4) and yields an :class:`ArmState` without a pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.geometry.transforms import transform_from_pq_xyzw

Array = NDArray[np.float64]

__all__ = [
    "Topic",
    "camera_from_info",
    "contract",
    "image_to_rgb",
    "markdown_table",
    "pose_from_msg",
    "stamp_ns",
]

# QoS of the dVRK's own ROS 2 nodes and displays: state streams reliable, keep last 1; the
# console's pedals transient-local so a late subscriber still learns their current state; camera
# images best effort (sensor data). A publisher keeps a deeper history than 1 where a subscriber
# must not lose samples between its reads (the depth is not part of QoS matching).
QOS_STATE = "reliable, keep_last(1)"
QOS_LATCHED = "reliable, keep_last(1), transient_local"
QOS_SENSOR = "best_effort, keep_last(1)"


@dataclass(frozen=True)
class Topic:
    name: str
    ros1_type: str  # package/Type
    ros2_type: str  # package/msg/Type
    frame_id: str | None  # header.frame_id the console publishes (None: no header / not fixed)
    role: str  # "robot", "button", "video", "camera_info", "output"
    arm: str | None = None
    field: str = ""  # what the message carries: measured_cp, measured_js, jaw, clutch, left, right...
    qos: str = QOS_STATE

    @property
    def ros2_module(self) -> tuple[str, str]:
        pkg, _, name = self.ros2_type.split("/")
        return f"{pkg}.msg", name

    @property
    def ros1_module(self) -> tuple[str, str]:
        pkg, name = self.ros1_type.split("/")
        return f"{pkg}.msg", name


def _t(
    name: str, typ: str, frame: str | None, role: str, arm: str | None = None, field: str = "", qos: str = QOS_STATE
) -> Topic:
    pkg, msg = typ.split("/")
    return Topic(name, typ, f"{pkg}/msg/{msg}", frame, role, arm, field, qos)


def contract(
    psms: tuple[str, ...] = ("PSM1", "PSM3"),
    ecm: str = "ECM",
    rig: str = "jhu_daVinci",
    compressed: bool = False,
) -> list[Topic]:
    """Every topic dvstear reads or writes on a dVRK, for these arm names and stereo rig name."""
    out: list[Topic] = []
    for p in psms:
        out.append(_t(f"/{p}/measured_cp", "geometry_msgs/PoseStamped", ecm, "robot", p, "measured_cp"))
        out.append(_t(f"/{p}/measured_js", "sensor_msgs/JointState", None, "robot", p, "measured_js"))
        out.append(_t(f"/{p}/jaw/measured_js", "sensor_msgs/JointState", None, "robot", p, "jaw"))
    out.append(_t(f"/{ecm}/measured_cp", "geometry_msgs/PoseStamped", "Cart", "robot", ecm, "measured_cp"))
    out.append(_t(f"/{ecm}/measured_js", "sensor_msgs/JointState", None, "robot", ecm, "measured_js"))
    for b in ("clutch", "camera", "operator_present"):
        out.append(_t(f"/console/{b}", "sensor_msgs/Joy", None, "button", None, b, QOS_LATCHED))
    for eye in ("left", "right"):
        if compressed:
            out.append(
                _t(
                    f"/{rig}/{eye}/image_raw/compressed",
                    "sensor_msgs/CompressedImage",
                    None,
                    "video",
                    None,
                    eye,
                    QOS_SENSOR,
                )
            )
        else:
            out.append(_t(f"/{rig}/{eye}/image_raw", "sensor_msgs/Image", None, "video", None, eye, QOS_SENSOR))
        out.append(_t(f"/{rig}/{eye}/camera_info", "sensor_msgs/CameraInfo", None, "camera_info", None, eye))
    for eye in ("left", "right"):
        # dvstear's own output: reliable, so a subscriber that asks for every frame gets every frame (a
        # best-effort display still matches a reliable publisher)
        out.append(_t(f"/{rig}/{eye}/image_ar", "sensor_msgs/Image", None, "output", None, eye, QOS_STATE))
    return out


def markdown_table(topics: list[Topic] | None = None) -> str:
    rows = ["| topic | ROS 1 type | ROS 2 type | frame_id | QoS (ROS 2) |", "|---|---|---|---|---|"]
    for t in topics or contract():
        rows.append(f"| `{t.name}` | `{t.ros1_type}` | `{t.ros2_type}` | {t.frame_id or '-'} | {t.qos} |")
    return "\n".join(rows)


# --- conversions (either ROS version) ---------------------------------------------------------------


def stamp_ns(header: Any) -> int:
    """``header.stamp`` in integer nanoseconds (ROS 1 secs/nsecs or ROS 2 sec/nanosec)."""
    s = header.stamp
    if hasattr(s, "nanosec"):
        return int(s.sec) * 1_000_000_000 + int(s.nanosec)
    return int(s.secs) * 1_000_000_000 + int(s.nsecs)


def pose_from_msg(msg: Any) -> Array | None:
    """``a_T_b`` from a PoseStamped; None if it is not finite or its quaternion is not unit."""
    p, q = msg.pose.position, msg.pose.orientation
    pos = np.array([p.x, p.y, p.z], dtype=np.float64)
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not (np.isfinite(pos).all() and np.isfinite(quat).all()) or abs(np.linalg.norm(quat) - 1.0) > 1e-3:
        return None
    return transform_from_pq_xyzw(pos, quat / np.linalg.norm(quat))


def fill_pose(msg: Any, a_T_b: Array) -> None:
    """Write ``a_T_b`` into a PoseStamped's pose."""
    from dvstear.geometry.transforms import pq_xyzw_from_transform

    pos, quat = pq_xyzw_from_transform(a_T_b)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quat)


def fill_image(msg: Any, img: NDArray[np.uint8]) -> None:
    """Write an RGB uint8 image into a ``sensor_msgs/Image`` (rgb8; the header is the caller's)."""
    img = np.ascontiguousarray(img)
    msg.height, msg.width = img.shape[:2]
    msg.encoding, msg.is_bigendian, msg.step = "rgb8", 0, img.shape[1] * 3
    msg.data = img.tobytes()


def camera_from_info(msg: Any, name: str) -> CameraModel:
    """A camera model from a ``sensor_msgs/CameraInfo`` (plumb_bob or rational_polynomial)."""
    K = np.asarray(getattr(msg, "K", None) if hasattr(msg, "K") else msg.k, dtype=np.float64).reshape(3, 3)
    D = np.asarray(getattr(msg, "D", None) if hasattr(msg, "D") else msg.d, dtype=np.float64)
    R = np.asarray(getattr(msg, "R", None) if hasattr(msg, "R") else msg.r, dtype=np.float64).reshape(3, 3)
    P = np.asarray(getattr(msg, "P", None) if hasattr(msg, "P") else msg.p, dtype=np.float64).reshape(3, 4)
    if D.size == 0:
        D = np.zeros(5)
    return CameraModel(int(msg.width), int(msg.height), K, D, R, P, name=name)


def image_to_rgb(msg: Any) -> NDArray[np.uint8]:
    """RGB uint8 (H, W, 3) from a ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``CompressedImage``."""
    import cv2

    from dvstear.sources.base import SourceError

    if hasattr(msg, "format") and not hasattr(msg, "encoding"):  # CompressedImage
        buf = np.frombuffer(bytearray(msg.data), np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError(f"cannot decode a compressed image ({msg.format})")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    enc = msg.encoding.lower()
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if ch is None:
        raise SourceError(f"unsupported image encoding {msg.encoding!r} (rgb8, bgr8, rgba8, bgra8, mono8)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    # a bytearray, not bytes: the image comes back writable (ghosts and cues are drawn on it;
    # OpenCV 5 refuses to draw on a read-only array), with the one copy bytes() made anyway
    data = np.frombuffer(bytearray(msg.data), np.uint8)
    if data.size < h * step or step < w * ch:
        raise SourceError(f"truncated image: {data.size} bytes for {w}x{h} {enc} with step {step}")
    img = data[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if enc == "rgb8":
        return np.ascontiguousarray(img)
    if enc == "bgr8":
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
    if enc == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img[..., 0], cv2.COLOR_GRAY2RGB)


def camera_info_fields(cam: CameraModel) -> dict[str, Any]:
    """CameraInfo fields for ``cam`` (upper-case names as in ROS 1; ROS 2 uses lower case)."""
    return {
        "width": cam.width,
        "height": cam.height,
        "distortion_model": "plumb_bob" if cam.D.size <= 5 else "rational_polynomial",
        "D": [float(v) for v in cam.D],
        "K": [float(v) for v in cam.K.ravel()],
        "R": [float(v) for v in cam.R.ravel()],
        "P": [float(v) for v in np.asarray(cam.P).ravel()],
    }
