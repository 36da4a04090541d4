"""Collecting calibration data from live sources (the twin, or a robot through ROS).

- :func:`collect_board_views`: checkerboard or ChArUco views for the intrinsics, from the video;
- :func:`collect_hand_eye_samples`: the operator moves the ECM through poses (camera pedal);
  whenever it has been still for a moment, the scene is registered in both cameras (Algorithm 1)
  and the reported ``cart_T_ecm`` is kept with it.
- :func:`collect_fiducial_touches`: the operator is shown the next fiducial, touches it with the
  closed jaws and accepts with the camera pedal (or :meth:`TouchCollector.accept` from a key).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.calibration import plausibility
from dvstear.calibration.handeye import check_motion_axes, motion_axis_scatter
from dvstear.calibration.intrinsics import Board, BoardView, CalibrationError, detect_board
from dvstear.camera.model import CameraModel, for_video
from dvstear.registration.aruco import Detection, MarkerDetector, RegistrationError
from dvstear.registration.scene import N_DETECT, N_FRAME, RegistrationResult, register_scene, register_stereo
from dvstear.registration.survey import SurveyResult, SurveyView, survey_markers
from dvstear.sources.base import ArmState, ButtonEvent, RobotMessage, RobotSource, StereoFrame, VideoSource
from dvstear.tasks.definition import TaskDefinition

if TYPE_CHECKING:
    from dvstear.calibration.kinematic_correction import Touches

log = logging.getLogger(__name__)

#: how many sets of frames :func:`register_now` tries when a set's frames disagree with each other
REGISTRATION_ATTEMPTS = 3

Array = NDArray[np.float64]

__all__ = [
    "BoardViewCollector",
    "HandEyeCollector",
    "HandEyeSample",
    "TouchCollector",
    "TouchSample",
    "capture_view",
    "collect_board_views",
    "collect_fiducial_touches",
    "collect_hand_eye_samples",
    "collect_touches",
    "register_now",
    "register_view",
    "rotation_advice",
    "survey_hand_eye_samples",
    "touches_from_samples",
]


@dataclass(frozen=True)
class HandEyeSample:
    stamp_ns: int
    cart_T_ecm: Array  # as reported by /ECM/measured_cp
    left: RegistrationResult
    right: RegistrationResult
    #: the frames' detections (both eyes) and the cameras: what a marker survey needs
    view: SurveyView | None = None


def register_now(
    video: VideoSource,
    task: TaskDefinition,
    cameras: tuple[CameraModel, CameraModel],
    frames: int = N_FRAME,
    n_detect: int = N_DETECT,
    wait_s: float = 15.0,
    lc_T_rc: Array | None = None,
) -> tuple[RegistrationResult, RegistrationResult, int]:
    """Register the scene in both cameras from the next ``frames`` frames; returns (left, right, last stamp).

    With the stereo calibration ``lc_T_rc``, one pose from both eyes' corners
    (:func:`~dvstear.registration.scene.register_stereo`); without it, each eye on its own (Algorithm 1).
    """
    # frames that disagree (something moved while they were taken, or a frame came late on a busy
    # machine) are no registration: the next frames are, up to REGISTRATION_ATTEMPTS times
    tried: list[str] = []
    for attempt in range(1, REGISTRATION_ATTEMPTS + 1):
        view, stamp = capture_view(video, task, cameras, frames, wait_s)
        try:
            left, right = register_view(view, task, n_detect, lc_T_rc)
            return left, right, stamp
        except RegistrationError as exc:
            if "frames disagree" not in str(exc):
                raise
            tried.append(f"attempt {attempt} (the last frame stamped {stamp}): {exc}")
            if attempt == REGISTRATION_ATTEMPTS:
                # every set said in the error (a ROS 1 node's logging may not reach the terminal)
                raise RegistrationError("; ".join(tried)) from exc
            log.warning("registration, attempt %d of %d: %s; trying new frames", attempt, REGISTRATION_ATTEMPTS, exc)
    raise AssertionError("unreachable")


def register_view(
    view: SurveyView, task: TaskDefinition, n_detect: int = N_DETECT, lc_T_rc: Array | None = None
) -> tuple[RegistrationResult, RegistrationResult]:
    """:func:`register_now` on detections already made; a pose no endoscope could see the task at is
    refused (:func:`~dvstear.calibration.plausibility.refuse_registration`)."""
    if lc_T_rc is not None:
        results = register_stereo(view.left, view.right, task, view.cameras, lc_T_rc, n_detect=n_detect)
    else:
        results = (
            register_scene(view.left, task, view.cameras[0], n_detect=n_detect),
            register_scene(view.right, task, view.cameras[1], n_detect=n_detect),
        )
    for result in results:
        plausibility.refuse_registration(result, task)
    return results


def capture_view(
    video: VideoSource,
    task: TaskDefinition,
    cameras: tuple[CameraModel, CameraModel],
    frames: int = N_FRAME,
    wait_s: float = 15.0,
) -> tuple[SurveyView, int]:
    """The task's markers detected in both eyes of the next ``frames`` frames; (view, last stamp)."""
    detector = MarkerDetector(task.aruco_dictionary)
    dl: list[Detection] = []
    dr: list[Detection] = []
    stamp = 0
    import time

    waited_since = time.monotonic()
    while len(dl) < frames:
        frame = video.read(timeout_s=1.0)
        if frame is None:
            # a live source may not have sent anything yet; a file or the twin that ends has stopped
            if time.monotonic() - waited_since > wait_s:
                raise RegistrationError(f"no video frame for {wait_s:.0f} s during registration (is the camera on?)")
            continue
        waited_since = time.monotonic()
        cameras = for_video(cameras, (frame.left.shape[1], frame.left.shape[0]))
        dl.append(detector.detect(frame.left))
        dr.append(detector.detect(frame.right))
        stamp = frame.stamp_ns
    return SurveyView(dl, dr, cameras), stamp


def collect_hand_eye_samples(
    robot: RobotSource,
    video: VideoSource,
    task: TaskDefinition,
    cameras: tuple[CameraModel, CameraModel],
    poses: int,
    frames_per_pose: int = N_FRAME,
    settle_s: float = 0.3,
    still_rad: float = 2e-3,
    until_ns: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    lc_T_rc: Array | None = None,
) -> list[HandEyeSample]:
    """One sample per still ECM pose, ``poses`` of them (fewer if the sources end or ``until_ns`` passes).

    A blocking loop over :class:`HandEyeCollector` (what the operator
    app feeds from its own loop): the ECM still for ``settle_s`` with the camera pedal up, the next
    ``frames_per_pose`` frames registered (both eyes with the stereo calibration ``lc_T_rc``).
    """

    c = HandEyeCollector(task, cameras, poses, frames_per_pose, settle_s, still_rad, lc_T_rc)
    while not c.done:
        c.feed_robot(robot.read(timeout_s=0.05))
        now = robot.clock.now_ns()
        if until_ns is not None and now > until_ns:
            break
        if not (c.ready or c.state == "capturing"):
            continue
        if c.state == "moving":
            video.drop_until(now)  # the frames from now on: the ECM has been still long enough
        frame = video.read(timeout_s=1.0)
        if frame is None:
            if video.exhausted:
                break
            continue
        n = len(c.samples)
        c.feed_frame(frame)
        if len(c.samples) > n and progress:
            progress(len(c.samples), poses)
    return c.samples


def survey_hand_eye_samples(
    samples: Sequence[HandEyeSample], task: TaskDefinition, lc_T_rc: Array, n_fit: int | None = None
) -> tuple[SurveyResult, TaskDefinition, list[HandEyeSample]]:
    """Survey the task's markers from the hand-eye views (:func:`~dvstear.registration.survey.survey_markers`),
    then register every view again against the surveyed map.

    Only the first ``n_fit`` samples (default all) take part in the survey, so held-out samples stay
    held out. A sample that no longer registers is dropped (with a warning).
    """
    fit = list(samples if n_fit is None else samples[:n_fit])
    views = [s.view for s in fit if s.view is not None]
    if len(views) < len(fit):
        raise CalibrationError("the hand-eye samples carry no detections to survey the markers with")
    survey = survey_markers(views, task, lc_T_rc)
    built = survey.apply(task)
    out = []
    for s in samples:
        assert s.view is not None
        try:
            left, right = register_view(s.view, built, n_detect=2, lc_T_rc=lc_T_rc)
        except RegistrationError as exc:
            log.warning("a hand-eye view does not register against the surveyed markers (%s); left out", exc)
            continue
        out.append(HandEyeSample(s.stamp_ns, s.cart_T_ecm, left, right, s.view))
    return survey, built, out


@dataclass(frozen=True)
class TouchSample:
    fiducial: str
    stamp_ns: int
    ecm_T_psm: Array  # as reported by /PSMx/measured_cp when the touch was accepted
    joints: Array | None = None  # /PSMx/measured_js of the same sample
    cart_T_ecm: Array | None = None  # /ECM/measured_cp at the touch
    stream_index: int | None = None  # where in the collector's joint stream this touch is


@dataclass
class TouchCollector:
    """Walks the operator through the fiducials; feed it robot messages, it records accepted touches."""

    arm: str
    fiducials: Sequence[str]
    prompt: Callable[[str, int, int], None] | None = None
    accept_buttons: tuple[str, ...] = ("camera",)
    samples: list[TouchSample] = field(default_factory=list)
    _latest: ArmState | None = None
    _ecm: ArmState | None = None
    #: every reported joint vector of the arm since the start, in order (the backlash's history)
    joint_stream: list[Array] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._announce()

    @property
    def done(self) -> bool:
        return len(self.samples) >= len(self.fiducials)

    @property
    def current(self) -> str | None:
        return None if self.done else self.fiducials[len(self.samples)]

    def _announce(self) -> None:
        if self.prompt and not self.done:
            self.prompt(self.fiducials[len(self.samples)], len(self.samples) + 1, len(self.fiducials))

    def feed(self, messages: Sequence[object]) -> None:
        for m in messages:
            if isinstance(m, ArmState) and m.arm == self.arm and m.valid:
                self._latest = m
                if m.joint_positions is not None and len(m.joint_positions) >= 6:
                    self.joint_stream.append(np.array(m.joint_positions, dtype=np.float64))
            elif isinstance(m, ArmState) and m.arm == "ECM" and m.valid:
                self._ecm = m
            elif isinstance(m, ButtonEvent) and m.button in self.accept_buttons and m.state == 1:
                self.accept()

    def accept(self) -> None:
        """Accept the current touch (pedal or key)."""
        if self.done:
            return
        if self._latest is None or self._latest.measured_cp is None:
            log.warning("touch not accepted: no valid /%s/measured_cp yet", self.arm)
            return
        m, ecm = self._latest, self._ecm
        cp = self._latest.measured_cp
        self.samples.append(
            TouchSample(
                self.fiducials[len(self.samples)],
                m.stamp_ns,
                cp.copy(),
                None if m.joint_positions is None else np.array(m.joint_positions, dtype=np.float64),
                None if ecm is None or ecm.measured_cp is None else ecm.measured_cp.copy(),
                len(self.joint_stream) - 1 if self.joint_stream else None,
            )
        )
        self._announce()


def collect_fiducial_touches(
    robot: RobotSource,
    arm: str,
    fiducials: Sequence[str],
    prompt: Callable[[str, int, int], None] | None = None,
    until_ns: int | None = None,
) -> list[TouchSample]:
    """Run a :class:`TouchCollector` on ``robot`` until every fiducial is touched (or ``until_ns``)."""
    collector = collect_touches(robot, arm, fiducials, prompt, until_ns)
    return collector.samples


def collect_touches(
    robot: RobotSource,
    arm: str,
    fiducials: Sequence[str],
    prompt: Callable[[str, int, int], None] | None = None,
    until_ns: int | None = None,
) -> TouchCollector:
    """:func:`collect_fiducial_touches`, returning the collector (its touches and joint history)."""
    collector = TouchCollector(arm, fiducials, prompt)
    while not collector.done:
        collector.feed(robot.read(timeout_s=0.1))
        if until_ns is not None and robot.clock.now_ns() > until_ns:
            break
    return collector


def touches_from_samples(
    samples: Sequence[TouchSample], task: TaskDefinition, joint_stream: Sequence[Array] | None = None
) -> Touches:
    """The accepted touches as the corrections' input (fiducials from the task definition).

    ``joint_stream``: the collector's :attr:`TouchCollector.joint_stream` (the joints' history, for
    the backlash); without it the correction has no backlash term.
    """
    from dvstear.calibration.kinematic_correction import Touches

    stream = None if not joint_stream else np.stack([np.asarray(q, dtype=np.float64) for q in joint_stream])
    if stream is not None and any(t.stream_index is None for t in samples):
        stream = None
    missing = [t.fiducial for t in samples if t.joints is None or t.cart_T_ecm is None]
    if missing:
        raise CalibrationError(
            f"touches of {', '.join(missing)} came without measured_js or /ECM/measured_cp; "
            "the corrections need both (is the console publishing them?)"
        )
    return Touches(
        np.array([task.fiducials[t.fiducial] for t in samples], dtype=np.float64).reshape(-1, 3),
        np.stack([t.ecm_T_psm for t in samples]),
        np.stack([np.asarray(t.joints, dtype=np.float64) for t in samples]),
        np.stack([np.asarray(t.cart_T_ecm, dtype=np.float64) for t in samples]),
        stream,
        None if stream is None else np.array([t.stream_index for t in samples], dtype=np.int64),
    )


def collect_board_views(
    video: VideoSource,
    board: Board,
    views: int,
    min_motion_px: float = 30.0,
    max_frames: int = 10_000,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[BoardView], list[BoardView]]:
    """Board views from a live stereo source: a blocking loop over
    :class:`BoardViewCollector` (a frame is kept when both eyes see the
    whole board and it moved by ``min_motion_px`` since the last kept view).

    Returns (left views, right views), paired by name, for :func:`calibrate_stereo`.
    """

    c = BoardViewCollector(board, views, min_motion_px)
    for _ in range(max_frames):
        if c.done:
            break
        frame = video.read(timeout_s=1.0)
        if frame is None:
            break
        if c.feed(frame) is not None and progress:
            progress(len(c.left), views)
    return c.left, c.right


# --- live collection, one message and one frame at a time (the wizard's and collect's) ---


class BoardViewCollector:
    """Board views from live stereo frames: a frame is kept when both eyes see the whole board and it
    moved by ``min_motion_px`` (mean corner displacement) since the last kept view.

    :attr:`coverage` is the image area the kept views' corners covered (a ``grid`` of cells per eye):
    what the wizard shows, and what :func:`intrinsics_from_views` judges.
    """

    def __init__(self, board: Board, views: int, min_motion_px: float = 30.0, grid: tuple[int, int] = (8, 6)) -> None:
        self.board, self.wanted, self.min_motion_px, self.grid = board, int(views), float(min_motion_px), grid
        self.left: list[BoardView] = []
        self.right: list[BoardView] = []
        self.size: tuple[int, int] | None = None
        self.cells = np.zeros((2, grid[1], grid[0]), dtype=np.int32)  # eye, row, column: corners seen
        self.frames = 0
        self._last: Array | None = None

    @property
    def done(self) -> bool:
        return len(self.left) >= self.wanted

    @property
    def coverage(self) -> float:
        """The fraction of the image's cells where a kept view had a corner (the worse eye)."""
        return float(min((self.cells[e] > 0).mean() for e in range(2)))

    def feed(self, frame: StereoFrame) -> BoardView | None:
        """Look at one frame; the left view if it was kept."""
        if self.done:
            return None
        self.frames += 1
        h, w = frame.left.shape[:2]
        self.size = (w, h)
        name = f"{len(self.left):03d}"
        lv = detect_board(cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY), self.board, name)
        if lv is None:
            return None
        last = self._last
        if (
            last is not None
            and lv.image_points.shape == last.shape
            and float(np.mean(np.linalg.norm(lv.image_points - last, axis=1))) < self.min_motion_px
        ):
            return None
        rv = detect_board(cv2.cvtColor(frame.right, cv2.COLOR_RGB2GRAY), self.board, name)
        if rv is None or len(rv.image_points) != len(lv.image_points):
            return None
        self.left.append(lv)
        self.right.append(rv)
        self._last = lv.image_points
        for e, v in enumerate((lv, rv)):
            gx = np.clip((v.image_points[:, 0] / w * self.grid[0]).astype(int), 0, self.grid[0] - 1)
            gy = np.clip((v.image_points[:, 1] / h * self.grid[1]).astype(int), 0, self.grid[1] - 1)
            np.add.at(self.cells[e], (gy, gx), 1)
        return lv


class HandEyeCollector:
    """:func:`~dvstear.calibration.collect.collect_hand_eye_samples` one message and one frame at a time.

    Feed it the robot's messages (:meth:`feed_robot`) and the video's frames (:meth:`feed_frame`):
    whenever the ECM has been still for ``settle_s`` with the camera pedal up, the next
    ``frames_per_pose`` frames are registered (both eyes, stereo with ``lc_T_rc``) and kept with
    the reported ``cart_T_ecm``. :attr:`spread` is the motion set's conditioning so far (the rotation
    axes' spread of :func:`~dvstear.calibration.handeye.check_motion_axes`; 0 to 1, 0.02 the least).
    """

    def __init__(
        self,
        task: TaskDefinition,
        cameras: tuple[CameraModel, CameraModel],
        poses: int,
        frames_per_pose: int = N_FRAME,
        settle_s: float = 0.3,
        still_rad: float = 2e-3,
        lc_T_rc: Array | None = None,
    ) -> None:
        self.task, self.cameras, self.wanted = task, cameras, int(poses)
        self.frames_per_pose, self.settle_ns, self.still_rad = frames_per_pose, int(settle_s * 1e9), still_rad
        self.lc_T_rc = lc_T_rc
        self.samples: list[HandEyeSample] = []
        self.detector = MarkerDetector(task.aruco_dictionary)
        self.failed = 0
        self.spread = 0.0
        #: what the next pose should add (the least rotated direction so far), for the person at the console
        self.advice = "move the endoscope to a still pose with the markers in view"
        self.state = "moving"  # moving | capturing
        self._pedal = False
        self._still_since: int | None = None
        self._last_q: Array | None = None
        self._taken_here = False
        self._now = 0
        self._ecm: ArmState | None = None
        self._dl: list[Detection] = []
        self._dr: list[Detection] = []

    @property
    def done(self) -> bool:
        return len(self.samples) >= self.wanted

    def feed_robot(self, messages: Sequence[RobotMessage]) -> None:
        for m in messages:
            self._now = max(self._now, m.stamp_ns)
            if isinstance(m, ButtonEvent) and m.button == "camera":
                self._pedal = m.pressed
                if self._pedal:
                    self._still_since, self._taken_here = None, False
                    self._abort_capture()
            elif isinstance(m, ArmState) and m.arm == "ECM" and m.valid:
                self._ecm = m
                q = m.joint_positions
                if self._last_q is None or np.max(np.abs(q - self._last_q)) > self.still_rad:
                    self._still_since, self._taken_here = (None if self._pedal else m.stamp_ns), False
                    self._last_q = q
                    self._abort_capture()
                elif self._still_since is None and not self._pedal:
                    self._still_since = m.stamp_ns

    def _abort_capture(self) -> None:
        if self.state == "capturing":
            self.state, self._dl, self._dr = "moving", [], []

    @property
    def ready(self) -> bool:
        """Still long enough at a pose not yet taken: the next frames are registered."""
        return (
            not self.done
            and not self._pedal
            and not self._taken_here
            and self._still_since is not None
            and self._now - self._still_since >= self.settle_ns
        )

    def feed_frame(self, frame: StereoFrame) -> HandEyeSample | None:
        """A frame; the new sample when this frame completed a pose's registration."""
        if self.state == "moving":
            if not self.ready or frame.stamp_ns < (self._still_since or 0) + self.settle_ns:
                return None
            self.state, self._dl, self._dr = "capturing", [], []
        self._dl.append(self.detector.detect(frame.left))
        self._dr.append(self.detector.detect(frame.right))
        if len(self._dl) < self.frames_per_pose:
            return None
        self.state = "moving"
        self._taken_here = True
        w, h = frame.left.shape[1], frame.left.shape[0]
        cams = self.cameras
        cams = for_video(cams, (w, h))
        view = SurveyView(self._dl, self._dr, cams)
        self._dl, self._dr = [], []
        try:
            left, right = register_view(view, self.task, min(N_DETECT, 2 * self.frames_per_pose), self.lc_T_rc)
        except RegistrationError as exc:
            self.failed += 1
            log.warning("no registration at this ECM pose (%s); move the endoscope on", exc)
            return None
        if self._ecm is None or self._ecm.measured_cp is None:
            raise CalibrationError("no valid /ECM/measured_cp received")
        sample = HandEyeSample(frame.stamp_ns, self._ecm.measured_cp.copy(), left, right, view)
        self.samples.append(sample)
        if len(self.samples) >= 2:
            poses = np.stack([s.cart_T_ecm for s in self.samples])
            n = len(poses)
            pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
            try:
                self.spread = check_motion_axes(poses, pairs)
            except CalibrationError:
                self.spread = 0.0
            self.advice = rotation_advice(*motion_axis_scatter(poses, pairs))
        return sample


#: the ECM tip's axes (dVRK camera convention: x left, y up, z along the view) as the moves that rotate about them
_ECM_MOVES = ("tilt the view up or down (ECM pitch)", "pan it left or right (ECM yaw)", "roll the endoscope")


def rotation_advice(eigenvalues: Array, eigenvectors: Array) -> str:
    """The next pose that conditions the hand-eye best: a rotation about the direction rotated least so
    far (the scatter's smallest eigenvalue), named as the ECM move that makes it."""
    if eigenvalues[-1] <= 0.0:
        return "rotate the endoscope: no pose so far differs in orientation"
    axis = np.abs(eigenvectors[:, 0])
    k = int(np.argmax(axis))
    share = float(eigenvalues[0] / eigenvalues[-1])
    if share > 0.3:
        return "the rotations are well spread: vary any of pitch, yaw and roll"
    return f"next: {_ECM_MOVES[k]} (least rotated so far: {100 * share:.0f} % of the most)"
