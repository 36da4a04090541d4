"""The twin as a ROS 1 or ROS 2 node: it publishes what a real dVRK console and its stereo cameras publish.

Topics, types, ``frame_id`` and QoS from :mod:`dvstear.sources.contract` (``ECM`` for PSM poses,
``Cart`` for the ECM pose), state topics at 100 Hz stamped with ROS time, stamp 0 when a sample is
invalid, pedals latched (ROS 1) or transient-local (ROS 2) ``sensor_msgs/Joy``, and the stereo images
with their camera infos on ``/<rig>/{left,right}/image_raw`` and ``camera_info``. The ROS version is
the :class:`~dvstear.sources.ros_common.RosClient` it is given. The twin's clock starts when the node does.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from dvstear.sim.twin import DVRKTwin
from dvstear.sources.contract import camera_info_fields, contract, fill_image, fill_pose
from dvstear.sources.ros_common import RosClient

__all__ = ["TwinRosNode"]

MAX_BACKLOG_S = 0.25


class TwinRosNode:
    def __init__(
        self,
        twin: DVRKTwin,
        client: RosClient,
        rig: str = "jhu_daVinci",
        rate_hz: float = 100.0,
        video_fps: float = 10.0,
        video: bool = True,
        roles: tuple[str, ...] = ("robot", "button", "video", "camera_info"),
    ) -> None:
        """``roles``: which of the contract's topics this node publishes (a video-only process: video, camera_info)."""
        self.client = client
        self.twin, self.rig, self.rate_hz, self.video_fps, self.video = twin, rig, rate_hz, video_fps, video
        self.topics = contract(twin.psm_names, "ECM", rig)
        self.pubs: dict[str, tuple[Any, Any]] = {}
        for t in self.topics:
            if t.role in roles:
                # deep enough that a subscriber a few samples behind loses none (QoS policy: the contract's)
                depth = 2 if t.role == "video" else 100
                self.pubs[t.name] = (client.advertise(t, depth), client.message_class(t))
        self.frame_ids = {t.name: t.frame_id for t in self.topics}
        self.published = 0
        self.frames = 0
        self._stop = threading.Event()

    def _publish(self, topic: str, msg: Any) -> None:
        self.client.publish(self.pubs[topic][0], msg)

    def _publish_arm(self, arm: str, stamp: int, k: int) -> None:
        st = self.twin.reported_arm(arm, stamp, k)
        valid = st.valid
        s = st.stamp_ns if valid else 0
        topic = f"/{arm}/measured_cp"
        m = self.pubs[topic][1]()
        self.client.set_stamp(m.header, s)
        m.header.frame_id = self.frame_ids[topic] or ""
        fill_pose(m, st.measured_cp if st.measured_cp is not None else np.eye(4))
        self._publish(topic, m)
        j = self.pubs[f"/{arm}/measured_js"][1]()
        self.client.set_stamp(j.header, s)
        j.name = list(st.joint_names)
        j.position = [float(v) for v in st.joint_positions]
        self._publish(f"/{arm}/measured_js", j)
        if st.jaw is not None and f"/{arm}/jaw/measured_js" in self.pubs:
            jaw = self.pubs[f"/{arm}/jaw/measured_js"][1]()
            self.client.set_stamp(jaw.header, s)
            jaw.name, jaw.position = ["jaw"], [float(st.jaw)]
            self._publish(f"/{arm}/jaw/measured_js", jaw)
        self.published += 1

    def _video_loop(self, end_ns: int | None) -> None:
        from dvstear.sim.render import EndoscopeRenderer

        renderer = EndoscopeRenderer(self.twin)  # its GL context belongs to this thread
        cams = self.twin.endoscope.stereo()
        infos = {}
        for eye, cam in (("left", cams.left), ("right", cams.right)):
            info = self.pubs[f"/{self.rig}/{eye}/camera_info"][1]()
            for k, v in camera_info_fields(cam).items():
                setattr(info, k if hasattr(info, k) else k.lower(), v)  # ROS 2 names the matrices k, d, r, p
            info.header.frame_id = f"{self.rig}_{eye}"
            infos[eye] = info
        period = 1.0 / self.video_fps
        nxt = time.monotonic()
        try:
            while not self._stop.is_set():
                stamp = time.time_ns()
                if end_ns is not None and stamp > end_ns:
                    break
                images = renderer.render(self.twin.capture_ns(stamp), self.frames)
                for eye, img in zip(("left", "right"), images, strict=True):
                    self.client.set_stamp(infos[eye].header, stamp)
                    self._publish(f"/{self.rig}/{eye}/camera_info", infos[eye])
                    topic = f"/{self.rig}/{eye}/image_raw"
                    m = self.pubs[topic][1]()
                    self.client.set_stamp(m.header, stamp)
                    m.header.frame_id = f"{self.rig}_{eye}"
                    fill_image(m, img)
                    self._publish(topic, m)
                self.frames += 1
                nxt += period
                delay = nxt - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    nxt = time.monotonic()  # rendering is slower than the rate: as fast as it can
        finally:
            renderer.release()

    def run(self, duration_s: float | None = None, epoch_ns: int | None = None, kinematics: bool = True) -> None:
        """Publish until ``duration_s`` (or the twin's script) ends, or :meth:`stop`.

        ``epoch_ns`` (ROS time) starts the twin's script; a second process rendering the images
        (``kinematics=False``) gets the same epoch, so both publish one consistent twin.
        """
        twin = self.twin
        for arm in ("ECM", *twin.psm_names):  # plan the script now, not at the first 10 ms tick
            twin.reported_arm(arm, twin.epoch_ns, 0)
        t0 = time.time_ns()
        twin.epoch_ns = epoch_ns if epoch_ns is not None else t0 + 200_000_000  # a moment to connect
        end = twin.end_ns if duration_s is None else t0 + int(duration_s * 1e9)
        if not kinematics:
            self._video_loop(end)
            return
        events = sorted(twin.button_events(), key=lambda e: e.stamp_ns)
        for b in ("clutch", "camera", "operator_present"):  # latched initial states
            self._publish_button(b, t0, 1 if b == "operator_present" else 0)
        video = None
        if self.video:
            video = threading.Thread(target=self._video_loop, args=(end,), daemon=True)
            video.start()
        period = int(1e9 / self.rate_hz)
        k = 0
        while not self._stop.is_set() and self.client.ok():
            stamp = twin.epoch_ns + k * period
            if stamp > end:
                break
            delay = (stamp - time.time_ns()) * 1e-9
            if delay > 0:
                time.sleep(delay)
            elif delay < -MAX_BACKLOG_S:
                # far behind (a long stall): a console publishes now, never a backlog of old samples;
                # a short stall (a busy CPU) is caught up, samples late but none missing
                k = -(-(time.time_ns() - twin.epoch_ns) // period)
                continue
            while events and events[0].stamp_ns <= stamp:
                e = events.pop(0)
                self._publish_button(e.button, e.stamp_ns, e.state)
            for arm in ("ECM", *twin.psm_names):
                self._publish_arm(arm, stamp, k)
            k += 1
        self._stop.set()
        if video is not None:
            video.join(timeout=5.0)

    def _publish_button(self, button: str, stamp: int, state: int) -> None:
        m = self.pubs[f"/console/{button}"][1]()
        self.client.set_stamp(m.header, stamp)
        m.buttons = [int(state)]
        self._publish(f"/console/{button}", m)

    def stop(self) -> None:
        self._stop.set()
