"""What the ROS 1 and ROS 2 backends share: everything but the client library calls.

A backend is a :class:`RosClient` (:class:`~dvstear.sources.ros1.Ros1Client`,
:class:`~dvstear.sources.ros2.Ros2Client`): subscribe, advertise, stamp a header. The sources
(:class:`RosRobotSource`, :class:`RosVideoSource`), the AR image output (:class:`RosImagePublisher`)
and the twin's ROS node (:mod:`dvstear.sim.ros_node`) are written once on top of it, from the one
topic table (:func:`~dvstear.sources.contract.contract`): joining ``measured_cp`` with the latest
``measured_js`` and jaw sample, stamp conversion (once, on arrival), pairing left and right images
by stamp, and the timing statistics (latency from stamp to arrival, missed samples at the nominal
rate, dropped frames) that the recorder and the UI show.
"""

from __future__ import annotations

import abc
import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.sources.base import (
    ArmState,
    ButtonEvent,
    Clock,
    RobotMessage,
    RobotSource,
    SourceError,
    StereoFrame,
    StreamTiming,
    VideoSource,
)
from dvstear.sources.contract import (
    Topic,
    camera_from_info,
    contract,
    fill_image,
    image_to_rgb,
    pose_from_msg,
    stamp_ns,
)

log = logging.getLogger(__name__)

__all__ = [
    "RobotAssembler",
    "RosClient",
    "RosImagePublisher",
    "RosRobotSource",
    "RosVideoSource",
    "StereoAssembler",
    "WallClock",
]


class RosClient(abc.ABC):
    """The few calls in which ROS 1 (rospy) and ROS 2 (rclpy) differ.

    ``depth`` is the queue a subscription or publication keeps; QoS (reliability, durability)
    comes from the topic's contract entry.
    """

    #: "ROS 1" or "ROS 2", for messages.
    label: str = "ROS"

    @abc.abstractmethod
    def message_class(self, topic: Topic) -> Any:
        """The message class of ``topic`` in this ROS version."""

    @abc.abstractmethod
    def subscribe(self, topic: Topic, callback: Callable[[Any], None], depth: int) -> Any:
        """Subscribe ``callback`` to ``topic``; returns a handle for :meth:`unsubscribe`."""

    @abc.abstractmethod
    def unsubscribe(self, handle: Any) -> None: ...

    @abc.abstractmethod
    def advertise(self, topic: Topic, depth: int) -> Any:
        """A publisher of ``topic`` (latched / transient-local where the contract says so)."""

    @abc.abstractmethod
    def unadvertise(self, handle: Any) -> None: ...

    @abc.abstractmethod
    def publish(self, handle: Any, msg: Any) -> None: ...

    @abc.abstractmethod
    def set_stamp(self, header: Any, stamp_ns: int) -> None:
        """Write ``stamp_ns`` (integer ns) into ``header.stamp``."""

    @abc.abstractmethod
    def subscriber_counts(self, handle: Any, topic: Topic) -> tuple[int, int]:
        """(subscribers connected to this publisher, subscribers of ``topic`` known on the graph)."""

    def ok(self) -> bool:
        """False once the client library is shutting down."""
        return True

    def topic_info(self) -> dict[str, list[dict[str, Any]]]:
        """topic name -> publishers seen on the graph (``type``, and ``reliability``/``durability`` on ROS 2)."""
        return {}


class WallClock(Clock):
    live = True

    """ROS time on a live system (wall clock, integer ns): the clock of the ROS backends' stamps."""

    def now_ns(self) -> int:
        return time.time_ns()

    def sleep_until(self, stamp_ns: int) -> None:
        delay = (stamp_ns - time.time_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)


class RobotAssembler:
    """Callbacks in, :class:`RobotMessage` lists out (thread-safe).

    A sample of an arm is its ``measured_cp``, ``measured_js`` and (PSMs) ``jaw/measured_js`` of the
    same stamp: the console publishes the three from one control-loop tick, in no guaranteed order
    of arrival. They are joined by stamp; a sample whose partners do not come within two periods
    (a console that stamps its topics apart) is joined with the latest joint state instead.

    Each arm's samples come out in stamp order: a complete sample first sends the older ones still
    waiting for a partner (joined with the latest joint state), and a pose that comes after a newer
    sample went out (its topic's callback ran late) is counted missed in its stream's timing, never
    sent out of order (a recorder would have to drop it, and nobody would know).
    """

    def __init__(self, clock: Clock, rate_hz: float = 100.0, jaw_arms: tuple[str, ...] = ()) -> None:
        """``jaw_arms``: the arms whose samples include a jaw angle (the PSMs)."""
        self.clock = clock
        self.period_ns = int(1e9 / rate_hz)
        self._cv = threading.Condition()
        self._queue: list[RobotMessage] = []
        self._js: dict[str, tuple[tuple[str, ...], np.ndarray]] = {}
        self._jaw: dict[str, float] = {}
        self._has_jaw: set[str] = set(jaw_arms)
        self._pending: dict[str, dict[int, dict[str, Any]]] = {}
        self.timing = StreamTiming()
        self.waiting_for_joints = 0
        self.joined_late = 0  # samples joined with the latest joint state, not their own
        self.too_late = 0  # poses that came after a newer sample of their arm went out (counted missed)
        self._sent: dict[str, int] = {}  # per arm, the stamp of the newest sample sent

    def _push(self, msg: RobotMessage) -> None:
        with self._cv:
            self._queue.append(msg)
            self._cv.notify_all()

    def _part(self, arm: str, stamp: int, key: str, value: Any) -> None:
        """Add one part of the sample of ``arm`` at ``stamp``; emit what is complete or too old."""
        with self._cv:
            pending = self._pending.setdefault(arm, {})
            entry = pending.setdefault(stamp, {})
            entry[key] = value
            if "cp" in entry and "js" in entry and ("jaw" in entry or arm not in self._has_jaw):
                # the older samples still waiting go first: after this one they would be out of order
                self._flush(arm, pending, stamp)
                del pending[stamp]
                self._emit(arm, stamp, entry)
            self._flush(arm, pending, stamp - 2 * self.period_ns)

    def _flush(self, arm: str, pending: dict[int, dict[str, Any]], before: int) -> None:
        """Send the pending samples of ``arm`` older than ``before``, in stamp order (those with a pose,
        joined with the latest joint state); a joint state alone is dropped (its pose came or will
        come too late, and is counted then)."""
        for old in sorted(t for t in pending if t < before):
            e = pending.pop(old)
            if "cp" in e:
                self.joined_late += 1
                self._emit(arm, old, e)

    def _emit(self, arm: str, stamp: int, entry: dict[str, Any]) -> None:
        if stamp <= self._sent.get(arm, 0):
            # a newer sample of this arm went out already: this one is missed, and said so
            self.too_late += 1
            self.timing.count_missed(f"/{arm}/measured_cp")
            return
        js = entry.get("js") or self._js.get(arm)
        if js is None:
            self.waiting_for_joints += 1  # a pose before the arm's first joint state: not usable yet
            return
        jaw = entry.get("jaw", self._jaw.get(arm))
        self._sent[arm] = stamp
        self._queue.append(ArmState(arm, stamp, entry["cp"], js[0], js[1], jaw))
        self._cv.notify_all()

    def on_measured_cp(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"/{arm}/measured_cp", stamp, self.clock.now_ns(), self.period_ns)
        pose = pose_from_msg(msg) if stamp else None
        if pose is None:  # the dVRK's "no data" (stamp 0), or a pose that is not one: a sample without a pose
            with self._cv:
                js = self._js.get(arm)
                if js is None:
                    self.waiting_for_joints += 1
                    return
                self._queue.append(ArmState(arm, 0, None, js[0], js[1], self._jaw.get(arm)))
                self._cv.notify_all()
            return
        self._part(arm, stamp, "cp", pose)

    def on_measured_js(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"/{arm}/measured_js", stamp, self.clock.now_ns(), self.period_ns)
        if stamp:
            js = (tuple(msg.name), np.asarray(msg.position, dtype=np.float64))
            self._js[arm] = js
            self._part(arm, stamp, "js", js)

    def on_jaw(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        if stamp and len(msg.position):
            self._has_jaw.add(arm)
            self._jaw[arm] = float(msg.position[0])
            self._part(arm, stamp, "jaw", float(msg.position[0]))

    def on_button(self, name: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header) or self.clock.now_ns()
        state = int(msg.buttons[0]) if len(msg.buttons) else 0
        self._push(ButtonEvent(name, stamp, state))

    def drain(self, timeout_s: float) -> list[RobotMessage]:
        with self._cv:
            if not self._queue and timeout_s > 0:
                self._cv.wait(timeout_s)
            out, self._queue = self._queue, []
        out.sort(key=lambda m: m.stamp_ns)
        return out

    def stale(self, stream: str, max_age_ns: int) -> bool:
        last = self.timing.last_arrival_ns.get(stream)
        return last is None or self.clock.now_ns() - last > max_age_ns


class StereoAssembler:
    """Left and right images (and camera infos) paired by stamp into :class:`StereoFrame` objects.

    One camera at a time: another camera, or a twin still winding down, may publish on the same
    topics, and its frames among this one's are a registration that cannot agree with itself. A
    camera is the node that sends (ROS 1 says it: the message's ``callerid``; ROS 2 does not) and its
    image size. The first pair chooses it; pairs of another camera are dropped and counted
    (``foreign``, with one warning naming both) while it is still sending, and become the camera once
    it has been silent for :attr:`SWITCH_AFTER_NS` (a driver restarted under a new node name). The
    two eyes of a pair are always one camera's; ``cameras`` are the chosen camera's infos.
    """

    #: a camera silent this long gives way to another one on the topics
    SWITCH_AFTER_NS = 1_000_000_000

    def __init__(self, clock: Clock, tolerance_ns: int = 5_000_000, keep: int = 2) -> None:
        self.clock = clock
        self.tolerance_ns = tolerance_ns
        self._cv = threading.Condition()
        #: per eye, images waiting for their other eye: (stamp, message, the sending node or None)
        self._pending: dict[str, deque[tuple[int, Any, str | None]]] = {
            "left": deque(maxlen=8),
            "right": deque(maxlen=8),
        }
        self._frames: deque[StereoFrame] = deque()
        self._keep = keep
        self.cameras: dict[str, CameraModel] = {}
        self._infos: dict[str | None, dict[str, CameraModel]] = {}  # per sending node
        #: the camera followed: (sending node or None, (width, height)), and when it last sent (clock ns)
        self.camera_id: tuple[str | None, tuple[int, int]] | None = None
        self._camera_seen_ns = 0
        self.dropped = 0
        self.foreign = 0  # pairs of another camera than the one followed, dropped
        self.index = 0
        self.timing = StreamTiming()

    @staticmethod
    def _sender(msg: Any) -> str | None:
        header = getattr(msg, "_connection_header", None)
        return header.get("callerid") if isinstance(header, dict) else None

    def on_info(self, eye: str, msg: Any) -> None:
        sender = self._sender(msg)
        infos = self._infos.setdefault(sender, {})
        if eye not in infos:
            try:
                infos[eye] = camera_from_info(msg, eye)
            except Exception:  # a malformed CameraInfo: keep waiting for a good one
                return
        followed = self.camera_id[0] if self.camera_id is not None else next(iter(self._infos))
        if sender == followed:
            self.cameras = dict(infos)

    def on_image(self, eye: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"image/{eye}", stamp, self.clock.now_ns(), None)
        if not stamp:
            return
        other = "right" if eye == "left" else "left"
        sender = self._sender(msg)  # the two eyes of a pair come from one node
        with self._cv:
            match = None
            for item in self._pending[other]:
                if abs(item[0] - stamp) <= self.tolerance_ns and item[2] == sender:
                    match = item
                    break
            if match is None:
                self._pending[eye].append((stamp, msg, sender))
                return
            self._pending[other].remove(match)
            # anything older than this pair will never be paired
            for side in ("left", "right"):
                while self._pending[side] and self._pending[side][0][0] < stamp - self.tolerance_ns:
                    self._pending[side].popleft()
                    self.dropped += 1
            pair = {eye: msg, other: match[1]}
            try:
                frame = self._frame(stamp, pair["left"], pair["right"], sender)
            except SourceError:  # an undecodable image: count it, keep going
                frame = None
            if frame is None:
                self.dropped += 1
                return
            self._frames.append(frame)
            while len(self._frames) > self._keep:
                self._frames.popleft()  # the consumer is behind: keep the newest
                self.dropped += 1
            self._cv.notify_all()

    def _follows(self, camera: tuple[str | None, tuple[int, int]]) -> bool:
        """Whether a pair of ``camera`` is the followed camera's (choosing or switching as the class says)."""
        now = self.clock.now_ns()
        if self.camera_id is None or camera == self.camera_id:
            self.camera_id, self._camera_seen_ns = camera, now
        elif now - self._camera_seen_ns > self.SWITCH_AFTER_NS:
            log.warning("the video now comes from %s (%s silent for more than 1 s)", camera, self.camera_id)
            self.camera_id, self._camera_seen_ns = camera, now
        else:
            self.foreign += 1
            if self.foreign == 1:
                log.warning(
                    "a second camera on the video topics: %s beside %s (its frames are dropped); "
                    "is another camera or twin still publishing?",
                    camera,
                    self.camera_id,
                )
            return False
        self.cameras = dict(self._infos.get(camera[0], self.cameras))
        return True

    def _frame(self, stamp: int, left: Any, right: Any, sender: str | None = None) -> StereoFrame | None:
        l_img, r_img = image_to_rgb(left), image_to_rgb(right)
        if l_img.shape != r_img.shape:
            # two eyes of one endoscope are the same size: two cameras' images that met by stamp
            self.foreign += 1
            return None
        if not self._follows((sender, (l_img.shape[1], l_img.shape[0]))):
            return None
        if "left" not in self.cameras or "right" not in self.cameras:
            return None  # images before their camera_info: not usable yet
        self.index += 1
        return StereoFrame(stamp, l_img, r_img, self.cameras["left"], self.cameras["right"], self.index)

    def wait_cameras(self, timeout_s: float, rig: str) -> tuple[CameraModel, CameraModel]:
        """(left, right) from the camera_info topics, waiting up to ``timeout_s`` for both."""
        deadline = time.monotonic() + timeout_s
        while len(self.cameras) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        if len(self.cameras) < 2:
            raise SourceError(f"no camera_info on /{rig}/left and /{rig}/right within {timeout_s} s")
        return self.cameras["left"], self.cameras["right"]

    def read(self, timeout_s: float) -> StereoFrame | None:
        with self._cv:
            if not self._frames and timeout_s > 0:
                self._cv.wait(timeout_s)
            return self._frames.popleft() if self._frames else None


# --- the sources and the AR output, written once for both ROS versions --------------------------------


class _Subscriptions:
    """The subscriptions a ROS source holds, by contract topic (what ``subscribed`` reports)."""

    def __init__(self, client: RosClient) -> None:
        self.client = client
        self._held: list[tuple[Topic, Any]] = []

    def add(self, topic: Topic, callback: Any, depth: int) -> None:
        self._held.append((topic, self.client.subscribe(topic, callback, depth)))

    def clear(self) -> None:
        for _, h in self._held:
            self.client.unsubscribe(h)
        self._held.clear()

    def __bool__(self) -> bool:
        return bool(self._held)

    @property
    def topics(self) -> dict[str, Topic]:
        return {t.name: t for t, _ in self._held}


class RosRobotSource(RobotSource):
    """``/PSMx/measured_cp``, ``/PSMx/measured_js``, ``/PSMx/jaw/measured_js``, ``/ECM/...`` and the pedals."""

    def __init__(
        self,
        client: RosClient,
        psms: tuple[str, ...] = ("PSM1", "PSM3"),
        ecm: str = "ECM",
        rate_hz: float = 100.0,
    ) -> None:
        super().__init__()
        self.client = client
        self.psms, self.ecm = tuple(psms), ecm
        self.arms = (ecm, *self.psms)
        self._clock = WallClock()
        self.assembler = RobotAssembler(self._clock, rate_hz, jaw_arms=self.psms)
        self._subs = _Subscriptions(client)

    @property
    def clock(self) -> WallClock:
        return self._clock

    def start(self) -> None:
        if self._subs:
            return
        a = self.assembler
        callbacks = {"measured_cp": a.on_measured_cp, "measured_js": a.on_measured_js, "jaw": a.on_jaw}
        for t in contract(self.psms, self.ecm):
            if t.role == "robot":
                f = callbacks[t.field]
                # a queue of 1 would drop samples between our reads: the assembler queues them instead
                self._subs.add(t, functools.partial(f, str(t.arm)), depth=200)
            elif t.role == "button":
                self._subs.add(t, functools.partial(a.on_button, t.field), depth=20)

    def stop(self) -> None:
        self._subs.clear()

    @property
    def subscribed(self) -> dict[str, Topic]:
        """topic name -> contract entry, for every subscription this source holds."""
        return self._subs.topics

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._subs:
            raise SourceError(f"the {self.client.label} robot source is not started (use start() or a with block)")
        return self.assembler.drain(timeout_s)

    def timing(self) -> dict[str, dict[str, float]]:
        return self.assembler.timing.summary()


class RosVideoSource(VideoSource):
    """Stereo frames from ``/<rig>/{left,right}/image_raw`` (or ``.../compressed``) and ``camera_info``."""

    def __init__(
        self, client: RosClient, rig: str = "jhu_daVinci", compressed: bool = False, wait_info_s: float = 10.0
    ) -> None:
        self.client = client
        self.rig, self.compressed, self.wait_info_s = rig, compressed, wait_info_s
        self._clock = WallClock()
        self.assembler = StereoAssembler(self._clock)
        self._subs = _Subscriptions(client)

    @property
    def clock(self) -> WallClock:
        return self._clock

    def start(self) -> None:
        if self._subs:
            return
        a = self.assembler
        for t in contract((), rig=self.rig, compressed=self.compressed):
            if t.role == "video":
                self._subs.add(t, functools.partial(a.on_image, t.field), depth=2)
            elif t.role == "camera_info":
                self._subs.add(t, functools.partial(a.on_info, t.field), depth=2)

    @property
    def subscribed(self) -> dict[str, Topic]:
        return self._subs.topics

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return self.assembler.wait_cameras(self.wait_info_s, self.rig)

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        if not self._subs:
            raise SourceError(f"the {self.client.label} video source is not started (use start() or a with block)")
        return self.assembler.read(timeout_s)

    def stop(self) -> None:
        self._subs.clear()


class RosImagePublisher:
    """AR frames out on ``/<rig>/left/image_ar`` and ``/<rig>/right/image_ar`` (rgb8), stamped as their input."""

    #: How long the first frame waits for the subscribers already on the graph to connect.
    CONNECT_TIMEOUT_S = 3.0

    def __init__(self, client: RosClient, rig: str = "jhu_daVinci") -> None:
        self.client, self.rig = client, rig
        self._pubs = {t.field: (client.advertise(t, depth=10), t) for t in contract((), rig=rig) if t.role == "output"}
        self.published = 0

    def _await_subscribers(self) -> None:
        """Before the first frame: let the subscribers that already exist (a console viewer started
        before playback) finish connecting, so they get every frame. ROS connects a new publisher to
        its subscribers asynchronously (a master callback and a TCP handshake on ROS 1, discovery on
        ROS 2); a frame published before that is lost to them. Bounded: a subscriber that never
        connects costs :attr:`CONNECT_TIMEOUT_S` once, not a frame each."""
        deadline = time.monotonic() + self.CONNECT_TIMEOUT_S
        while time.monotonic() < deadline and self.client.ok():
            counts = [self.client.subscriber_counts(pub, t) for pub, t in self._pubs.values()]
            if all(connected >= known for connected, known in counts):
                return
            time.sleep(0.02)

    def write(self, stamp_ns: int, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> None:
        if self.published == 0:
            self._await_subscribers()
        for eye, img in (("left", left), ("right", right)):
            pub, t = self._pubs[eye]
            m = self.client.message_class(t)()
            self.client.set_stamp(m.header, stamp_ns)
            m.header.frame_id = f"{self.rig}_{eye}"
            fill_image(m, img)
            self.client.publish(pub, m)
        self.published += 1

    def close(self) -> None:
        for pub, _ in self._pubs.values():
            self.client.unadvertise(pub)
        self._pubs.clear()
