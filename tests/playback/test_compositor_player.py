"""Compositor and player on the twin: ghosts where the truth is, stamps, bad input, MP4 outputs."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.geometry.interpolation import PoseSeries
from dvstear.playback.clock import PlaybackClock
from dvstear.playback.compositor import Compositor
from dvstear.playback.outputs import CallbackOutput, StereoMp4Output
from dvstear.playback.player import EcmTrack, Player
from dvstear.playback.trajectory import GhostTrajectory, PsmTrack
from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sources.base import ArmState, ManualClock


@pytest.fixture(scope="module")
def scene():
    """The twin's expert replayed over its own video with the true calibration: ghost == truth."""
    twin = DVRKTwin(task="wire-chaser", setup="A", seed=0, endoscope=EndoscopeConfig(width=640, height=360))
    truth = twin.evaluation()
    stamps = twin.epoch_ns + np.arange(0, 3_000_000_000, 10_000_000, dtype=np.int64)
    tracks = {}
    for psm in twin.psm_names:
        poses = truth.s_T_psm_many(psm, stamps)
        q = np.stack([truth.psm_joints(psm, int(t))[0] for t in stamps])
        jaw = np.array([truth.psm_joints(psm, int(t))[1] for t in stamps])
        tracks[psm] = PsmTrack(psm, PoseSeries(stamps, poses), stamps, q[:, 4:6], stamps, jaw, twin.geometry[psm], [])
    traj = GhostTrajectory(tracks, [("start", int(stamps[0]))])
    t0 = twin.epoch_ns
    cal = TaskCalibration(truth.lc_T_s(t0), truth.rc_T_s(t0), truth.ecm_T_lc, truth.ecm_T_rc, truth.cart_T_ecm(t0), {})
    return twin, truth, traj, cal


def test_ghost_covers_the_true_instrument(scene):
    from dvstear.sim.render import EndoscopeRenderer

    twin, truth, traj, cal = scene
    cams = (truth.stereo.left, truth.stereo.right)
    comp = Compositor(traj, cal, cams)
    renderer = EndoscopeRenderer(twin)
    try:
        t = twin.epoch_ns + 1_500_000_000
        masks = renderer.occluder_masks(t, dilate_px=0)
        comp.composite(np.zeros((360, 640, 3), np.uint8), np.zeros((360, 640, 3), np.uint8), truth.cart_T_ecm(t), t)
        for eye, layer in enumerate(comp.last_layers):
            ghost = layer.opacity(640, 360) > 0.05
            inst = masks[eye]
            iou = (ghost & inst).sum() / (ghost | inst).sum()
            assert iou > 0.8, f"eye {eye}: ghost vs true instrument IoU {iou:.2f}"
    finally:
        renderer.release()
        comp.release()


def test_compositor_rejects_bad_input_and_keeps_frames(scene):
    _twin, truth, traj, cal = scene
    cams = (truth.stereo.left, truth.stereo.right)
    comp = Compositor(traj, cal, cams)
    try:
        left = np.full((360, 640, 3), 7, np.uint8)
        right = left.copy()
        with pytest.raises(DvstearError, match="ECM pose"):
            comp.composite(left, right, np.full((4, 4), np.nan), traj.start_ns)
        with pytest.raises(DvstearError, match="calibration is 640x360"):
            comp.composite(np.zeros((10, 10, 3), np.uint8), right, truth.cart_T_ecm(traj.start_ns), traj.start_ns)
        out = comp.composite(left, right, truth.cart_T_ecm(traj.start_ns), traj.start_ns)
        assert (left == 7).all() and (out[0] != 7).any()  # inputs untouched by default
        empty = comp.composite(left, right, truth.cart_T_ecm(traj.start_ns), traj.end_ns + 10**9)
        assert (empty[0] == 7).all()  # past the recording: no ghost, frame unchanged
        with pytest.raises(DvstearError, match="PSM2"):
            Compositor(traj, cal, cams, psms=("PSM2",))
    finally:
        comp.release()


def test_ecm_track_interpolates_and_goes_stale():
    track = EcmTrack(max_age_ns=50_000_000)
    for k in range(3):
        T = np.eye(4)
        T[0, 3] = 0.01 * k
        track.add(ArmState("ECM", 1_000_000_000 + k * 10_000_000, T, (), np.zeros(4)))
    track.add(ArmState("ECM", 0, None, (), np.zeros(4)))  # invalid: ignored
    assert abs(track.at(1_005_000_000)[0, 3] - 0.005) < 1e-12
    assert track.at(1_030_000_000)[0, 3] == 0.02
    assert track.at(1_200_000_000) is None


def test_player_follows_frame_stamps_and_writes_mp4(scene, tmp_path):
    import av

    twin, _truth, traj, cal = scene
    clock = ManualClock(twin.epoch_ns)
    got = []
    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock, rate_hz=10) as video:
        comp = Compositor(traj, cal, video.cameras)
        pclock = PlaybackClock(traj.start_ns, traj.end_ns, speed=0.5)
        mp4 = StereoMp4Output(tmp_path, 640, 360, 10)
        player = Player(video, robot, comp, pclock, [mp4, CallbackOutput(lambda s, a, b: got.append(s))])
        stats = player.run(max_frames=6)
        player.close()
        comp.release()
    assert stats.composited == 6 and stats.without_ecm == 0
    assert np.all(np.diff(got) == 100_000_000)  # every frame, in order
    assert pclock.position(got[-1]) == traj.start_ns + (got[-1] - got[0]) // 2  # half speed
    for eye in ("left", "right", "side_by_side"):
        with av.open(str(tmp_path / f"{eye}.mp4")) as c:
            frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
        assert len(frames) == 6 and frames[0].shape == (360, 1280 if eye == "side_by_side" else 640, 3)


def test_window_output_says_why_it_cannot_open(monkeypatch):
    from dvstear.playback.outputs import WindowOutput

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DvstearError, match="no display"):
        WindowOutput()


def test_player_stops_when_the_video_stops(scene):
    traj = scene[2]

    class Silent:
        clock = ManualClock(0)
        exhausted = False  # a live camera that went quiet, not the end of a file

        def read(self, timeout_s=0.5):
            return None

    class NoRobot:
        def read(self, timeout_s=0.1):
            return []

    player = Player(Silent(), NoRobot(), None, PlaybackClock(traj.start_ns, traj.end_ns), [])
    stats = player.run(max_frames=10, idle_timeout_s=0.2)
    assert stats.video_stopped and stats.frames == 0


def test_a_ghost_out_of_reach_is_drawn_in_the_warning_colour(scene):
    """A trajectory that flags PSM1 (the rcm ghost where the novice's arm cannot hold the pose):
    PSM1's ghost turns orange while flagged and back when not; the chosen style is kept."""
    from dvstear.playback.rcm import WARNING_COLOR

    twin, truth, traj, cal = scene

    class Flagged(GhostTrajectory):
        flag = True

        def warning(self, psm, t_ns):
            return psm == "PSM1" and self.flag

    flagged = Flagged(traj.tracks, traj.segments)
    comp = Compositor(flagged, cal, (truth.stereo.left, truth.stereo.right), psms=("PSM1",))
    t = twin.epoch_ns + 1_500_000_000
    try:

        def redness():
            left, _ = comp.composite(
                np.zeros((360, 640, 3), np.uint8), np.zeros((360, 640, 3), np.uint8), truth.cart_T_ecm(t), t
            )
            px = left[left.sum(axis=2) > 30].astype(float)
            return float(px[:, 0].mean() - px[:, 1].mean())

        warned = redness()
        assert comp.warned == {"PSM1"} and comp.style.color("PSM1") != WARNING_COLOR
        flagged.flag = False
        calm = redness()
        assert comp.warned == frozenset()
        assert warned > calm + 40.0, (warned, calm)
    finally:
        comp.release()


def test_a_frame_shown_without_ghosts_is_drawn_on_as_a_copy_when_the_source_keeps_it(scene):
    """Before the first ECM pose a frame is shown as it came: the frame hook may draw on what is
    shown (the follow cues), but a source that keeps its images (or lent them read-only, as a ROS
    message's buffer) keeps them untouched."""
    import cv2

    from dvstear.sources.base import StereoFrame

    twin, _truth, traj, cal = scene
    clock = ManualClock(twin.epoch_ns)
    drawn = []

    def hook(frame, rec_ns, shown):
        for img in shown:
            cv2.rectangle(img, (0, 0), (9, 9), (255, 0, 0), -1)
        drawn.append(shown)

    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock, rate_hz=10) as video:
        comp = Compositor(traj, cal, video.cameras)
        player = Player(video, robot, comp, PlaybackClock(traj.start_ns, traj.end_ns), [], on_frame=hook)
        left = np.full((360, 640, 3), 7, np.uint8)
        right = left.copy()
        left.flags.writeable = right.flags.writeable = False
        frame = StereoFrame(twin.epoch_ns - 10**9, left, right, *video.cameras)  # before any ECM pose
        out = player.process(frame)
        player.close()
        comp.release()
    assert player.stats.without_ecm == 1 and drawn
    assert (out[0][:10, :10] == (255, 0, 0)).all() and (left == 7).all() and (right == 7).all()
