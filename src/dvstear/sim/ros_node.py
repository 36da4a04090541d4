"""The twin as a ROS 1 node: it publishes what a real dVRK console and its stereo cameras publish.

Topics, types and ``frame_id`` from :mod:`dvstear.sources.contract` (``ECM`` for PSM poses, ``Cart``
for the ECM pose), state topics at 100 Hz stamped with ROS time, stamp 0 when a sample is invalid,
pedals as latched ``sensor_msgs/Joy``, and the stereo images with their camera infos on
``/<rig>/{left,right}/image_raw`` and ``camera_info``. The twin's clock starts when the node does.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from dvstear.sim.twin import DVRKTwin
from dvstear.sources.contract import camera_info_fields, contract, fill_pose

__all__ = ["TwinRosNode"]

MAX_BACKLOG_S = 0.25


class TwinRosNode:
    def __init__(
        self,
        twin: DVRKTwin,
        rig: str = "jhu_daVinci",
        rate_hz: float = 100.0,
        video_fps: float = 10.0,
        video: bool = True,
    ) -> None:
        from dvstear.sources.ros1 import init_node, message_class

        self.rospy = init_node("dvstear_twin")
        self.twin, self.rig, self.rate_hz, self.video_fps, self.video = twin, rig, rate_hz, video_fps, video
        self.topics = contract(twin.psm_names, "ECM", rig)
        self.pubs: dict[str, tuple[Any, Any]] = {}
        for t in self.topics:
            if t.role in ("robot", "button", "video", "camera_info"):
                latch = t.role == "button"
                self.pubs[t.name] = (
                    self.rospy.Publisher(t.name, message_class(t), queue_size=50, latch=latch),
                    message_class(t),
                )
        self.frame_ids = {t.name: t.frame_id for t in self.topics}
        self.published = 0
        self.frames = 0
        self._stop = threading.Event()

    def _stamp(self, ns: int) -> Any:
        return self.rospy.Time(ns // 1_000_000_000, ns % 1_000_000_000)

    def _publish_arm(self, arm: str, stamp: int, k: int) -> None:
        st = self.twin.reported_arm(arm, stamp, k)
        valid = st.valid
        s = self._stamp(st.stamp_ns if valid else 0)
        topic = f"/{arm}/measured_cp"
        pub, cls = self.pubs[topic]
        m = cls()
        m.header.stamp, m.header.frame_id = s, self.frame_ids[topic] or ""
        fill_pose(m, st.measured_cp if valid else np.eye(4))
        pub.publish(m)
        pub, cls = self.pubs[f"/{arm}/measured_js"]
        j = cls()
        j.header.stamp = s
        j.name = list(st.joint_names)
        j.position = [float(v) for v in st.joint_positions]
        pub.publish(j)
        if st.jaw is not None and f"/{arm}/jaw/measured_js" in self.pubs:
            pub, cls = self.pubs[f"/{arm}/jaw/measured_js"]
            jaw = cls()
            jaw.header.stamp, jaw.name, jaw.position = s, ["jaw"], [float(st.jaw)]
            pub.publish(jaw)
        self.published += 1

    def _video_loop(self, end_ns: int | None) -> None:
        from dvstear.sim.render import EndoscopeRenderer

        renderer = EndoscopeRenderer(self.twin)  # its GL context belongs to this thread
        cams = self.twin.endoscope.stereo()
        infos = {}
        for eye, cam in (("left", cams.left), ("right", cams.right)):
            pub, cls = self.pubs[f"/{self.rig}/{eye}/camera_info"]
            info = cls()
            for k, v in camera_info_fields(cam).items():
                setattr(info, k, v)
            info.header.frame_id = f"{self.rig}_{eye}"
            infos[eye] = info
        period = 1.0 / self.video_fps
        nxt = time.monotonic()
        try:
            while not self._stop.is_set():
                stamp = time.time_ns()
                if end_ns is not None and stamp > end_ns:
                    break
                images = renderer.render(stamp, self.frames)
                s = self._stamp(stamp)
                for eye, img in zip(("left", "right"), images, strict=True):
                    infos[eye].header.stamp = s
                    self.pubs[f"/{self.rig}/{eye}/camera_info"][0].publish(infos[eye])
                    pub, cls = self.pubs[f"/{self.rig}/{eye}/image_raw"]
                    m = cls()
                    m.header.stamp, m.header.frame_id = s, f"{self.rig}_{eye}"
                    m.height, m.width = img.shape[:2]
                    m.encoding, m.is_bigendian, m.step = "rgb8", 0, img.shape[1] * 3
                    m.data = img.tobytes()
                    pub.publish(m)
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
        while not self._stop.is_set() and not self.rospy.is_shutdown():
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
        pub, cls = self.pubs[f"/console/{button}"]
        m = cls()
        m.header.stamp = self._stamp(stamp)
        m.buttons = [int(state)]
        pub.publish(m)

    def stop(self) -> None:
        self._stop.set()
