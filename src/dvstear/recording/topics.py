"""The topics of a dvstear recording and their ROS 2 message types (one table, used by writer and reader).

Per PSM (``PSM1``, ``PSM3``): ``/PSMx/task_cp`` (``s_T_psm``, frame_id ``task/<name>``), the raw
``/PSMx/measured_cp`` (``ecm_T_psm`` as reported, frame_id ``ECM``), ``/PSMx/measured_js`` and
``/PSMx/jaw/measured_js``. The ECM: ``/ECM/measured_cp`` (``cart_T_ecm``, frame_id ``Cart``) and
``/ECM/measured_js``. The console: ``/console/clutch``, ``/console/camera``,
``/console/operator_present`` (``sensor_msgs/Joy``, buttons[0]). ``/collision`` (``std_msgs/Bool``).
dvstear's own: ``/dvstear/metadata`` (JSON, first message: constant transforms, task, tools, setup,
version), ``/dvstear/gaps`` (JSON: stream, start_ns, end_ns, reason, detected_ns), ``/dvstear/segments``
and, from ROS sources, ``/dvstear/timing`` (per stream: messages, missed samples, latency).
With video (``record --video``): ``/<rig>/{left,right}/image_raw/compressed`` (JPEG
``sensor_msgs/CompressedImage``, as ``image_transport`` names it) and ``/<rig>/{left,right}/camera_info``.
"""

from __future__ import annotations

POSE = "geometry_msgs/msg/PoseStamped"
JOINTS = "sensor_msgs/msg/JointState"
JOY = "sensor_msgs/msg/Joy"
BOOL = "std_msgs/msg/Bool"
STRING = "std_msgs/msg/String"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

PSMS = ("PSM1", "PSM3")
BUTTONS = ("clutch", "camera", "operator_present")


def video_topics(rig: str) -> dict[str, str]:
    """The stereo video topics of a recording with video."""
    table: dict[str, str] = {}
    for eye in ("left", "right"):
        table[f"/{rig}/{eye}/image_raw/compressed"] = COMPRESSED_IMAGE
        table[f"/{rig}/{eye}/camera_info"] = CAMERA_INFO
    return table


def topic_table(psms: tuple[str, ...] = PSMS, video_rig: str | None = None) -> dict[str, str]:
    """topic -> message type, in a stable order (with the video topics of ``video_rig`` when given)."""
    table: dict[str, str] = {"/dvstear/metadata": STRING}
    for p in psms:
        table[f"/{p}/task_cp"] = POSE
        table[f"/{p}/measured_cp"] = POSE
        table[f"/{p}/measured_js"] = JOINTS
        table[f"/{p}/jaw/measured_js"] = JOINTS
    table["/ECM/measured_cp"] = POSE
    table["/ECM/measured_js"] = JOINTS
    for b in BUTTONS:
        table[f"/console/{b}"] = JOY
    table["/collision"] = BOOL
    table["/dvstear/gaps"] = STRING
    table["/dvstear/segments"] = STRING
    table["/dvstear/timing"] = STRING  # ROS sources: messages, missed samples, latency per stream
    if video_rig:
        table.update(video_topics(video_rig))
    return table
