"""Collection flows on live sources: board views from a video, fiducial touches by pedal or key."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.calibration.collect import TouchCollector, collect_board_views
from dvstear.calibration.intrinsics import Board, calibrate_stereo
from dvstear.sim import DVRKTwin
from dvstear.sim.calibration_views import BoardSpec, calibration_views
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.render import EndoscopeRenderer
from dvstear.sources import ArmState, ButtonEvent, ManualClock, StereoFrame, VideoSource


class BoardVideo(VideoSource):
    """A video source that shows a calibration board moving (a person waving it in front of the scope)."""

    def __init__(self, twin: DVRKTwin, n: int) -> None:
        self._clock = ManualClock()
        renderer = EndoscopeRenderer(twin)
        stereo = renderer.stereo
        self._cams = (stereo.left, stereo.right)
        self._frames = []
        for v in calibration_views(renderer, BoardSpec(9, 6, 0.003), n, seed=3):
            self._frames += [(v.left, v.right)] * 2  # each pose held for two frames
        renderer.release()

    @property
    def clock(self):
        return self._clock

    @property
    def cameras(self):
        return self._cams

    def read(self, timeout_s: float = 0.5):
        if not self._frames:
            return None
        left, right = self._frames.pop(0)
        return StereoFrame(self._clock.advance(33_333_333), left, right, *self._cams)


def test_board_views_from_a_live_video_calibrate():
    twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=960, height=540))
    video = BoardVideo(twin, 12)
    left, right = collect_board_views(video, Board("checkerboard", 9, 6, 0.003), views=12)
    assert len(left) == len(right) == 12  # repeated frames were skipped: the board had not moved
    result = calibrate_stereo(left, right, (960, 540))
    truth = twin.endoscope.stereo()
    assert abs(result.left.camera.fx - truth.left.fx) / truth.left.fx < 0.005
    assert abs(result.baseline_m - truth.baseline_m) < 2e-4


def test_touch_collector_accepts_by_pedal_and_key():
    prompts = []
    c = TouchCollector("PSM1", ["m0_c0", "m0_c1", "m1_c0"], prompt=lambda name, i, n: prompts.append((name, i, n)))
    assert prompts == [("m0_c0", 1, 3)]
    pose = np.eye(4)
    c.feed([ButtonEvent("camera", 5, 1)])  # no pose yet: not accepted
    assert not c.samples
    c.feed(
        [
            ArmState("PSM1", 10, pose, ("yaw",), np.zeros(1), 0.0),
            ButtonEvent("camera", 11, 1),
            ButtonEvent("camera", 12, 0),
        ]
    )
    assert [s.fiducial for s in c.samples] == ["m0_c0"] and prompts[-1] == ("m0_c1", 2, 3)
    c.feed([ArmState("PSM3", 13, pose, ("yaw",), np.zeros(1), 0.0)])  # the other arm is ignored
    c.accept()  # a key in the UI
    c.feed([ButtonEvent("clutch", 14, 1)])  # not an accept button
    assert len(c.samples) == 2 and c.current == "m1_c0"
    c.accept()
    assert c.done and c.current is None


def test_hand_eye_guidance_names_the_rotation_the_poses_lack():
    """The wizard's advice for the next ECM pose: the direction rotated least so far, as an ECM move."""
    from scipy.spatial.transform import Rotation

    from dvstear.calibration.collect import rotation_advice
    from dvstear.calibration.handeye import motion_axis_scatter

    def pose(rv):
        t = np.eye(4)
        t[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
        return t

    def advice(rvs):
        poses = np.stack([pose(r) for r in rvs])
        pairs = [(i, j) for i in range(len(poses)) for j in range(i + 1, len(poses))]
        return rotation_advice(*motion_axis_scatter(poses, pairs))

    assert "roll" in advice([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0]])  # pitched and yawed, never rolled
    assert "pitch" in advice([[0, 0, 0], [0, 0.3, 0], [0, 0, 0.3]])  # about x: the view tilts
    assert "well spread" in advice([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3]])


def test_registration_tries_new_frames_when_the_first_ones_disagree(monkeypatch):
    """The endoscope moves while the first frames are taken: they disagree, the next ones (still) register."""
    import dvstear.calibration.collect as collect
    from dvstear.registration.aruco import RegistrationError
    from dvstear.sim import DVRKTwin, SimVideoSource
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.twin import EcmMove

    def twin():
        move = EcmMove(0.05, 0.25, (0.12, -0.08, 0.0, 0.1))  # during the first 10 frames at 30 Hz
        return DVRKTwin(
            task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=640, height=360), ecm_moves=(move,)
        )

    tw = twin()
    cams = (tw.endoscope.stereo().left, tw.endoscope.stereo().right)
    with SimVideoSource(tw) as video:
        left, _right, stamp = collect.register_now(video, tw.task, cams)
    assert stamp > tw.epoch_ns + 0.3e9 and left.rms_px < 1.0  # from frames after the move
    monkeypatch.setattr(collect, "REGISTRATION_ATTEMPTS", 1)
    tw = twin()
    with SimVideoSource(tw) as video, pytest.raises(RegistrationError, match="frames disagree"):
        collect.register_now(video, tw.task, cams)
