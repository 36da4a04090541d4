"""The rig folder: round trips, metadata, and clear errors for what is missing."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.calibration.rig import Rig, RigError
from dvstear.camera import CameraModel
from tests.conftest import random_transform


def test_round_trip(tmp_path, rng):
    rig = Rig(tmp_path / "rig")
    cam = CameraModel(1920, 1080, [[1450, 0, 960], [0, 1450, 540], [0, 0, 1]], [-0.3, 0.1, 0, 0, 0])
    rig.save_camera("left", cam, "20 views", {"rms_px": 0.05})
    X = random_transform(rng, 0.01)
    rig.save_hand_eye("left", X, "31 poses", {"heldout_mm": 0.4})
    T = small_correction(rng)
    rig.save_api_correction("PSM1", "left", T, "16 touches", {"heldout_mm": 0.3})
    again = Rig(tmp_path / "rig")
    np.testing.assert_allclose(again.camera("left").K, cam.K)
    np.testing.assert_allclose(again.ecm_T_c("left"), X, atol=1e-12)
    np.testing.assert_allclose(again.c_T_ck("PSM1", "left"), T, atol=1e-12)
    meta = again.metadata()["calibrations"]
    assert meta["hand_eye_left"]["source"] == "31 poses" and meta["intrinsics_left"]["errors"]["rms_px"] == 0.05
    assert (tmp_path / "rig" / "left.yaml").read_text().startswith("image_width")


def small_correction(rng):
    """A correction a dVRK's setup joints could need (centimetres, degrees)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.05, 3)).as_matrix()
    T[:3, 3] = rng.uniform(-0.02, 0.02, 3)
    return T


def test_what_no_dvrk_gives_is_refused_by_the_rig_and_nothing_written(tmp_path, rng):
    """Every save judges its estimate (calibration.plausibility): refused with the cause, nothing
    written; accepted on request and marked so."""
    from dvstear.calibration.plausibility import ImplausibleError

    rig = Rig(tmp_path / "rig")
    far = random_transform(rng, 0.01)
    far[:3, 3] = [0.0, 0.2, 0.0]
    with pytest.raises(ImplausibleError, match="from the ECM's tip frame"):
        rig.save_hand_eye("left", far, "31 poses", {"fit_rms_mm": 1.0})
    assert not (tmp_path / "rig" / "hand_eye.yaml").exists()
    wide = np.eye(4)
    wide[0, 3] = 0.0417  # the 41.7 mm baseline of a board read with the wrong square size
    with pytest.raises(ImplausibleError, match="stereo baseline"):
        rig.save_stereo(wide, "views", {"rms_px": 0.1})
    swapped = np.eye(4)
    swapped[0, 3] = -0.005
    with pytest.raises(ImplausibleError, match="swapped"):
        rig.save_stereo(swapped, "views", {"rms_px": 0.1})
    other = CameraModel(640, 480, [[1450, 0, 960], [0, 1450, 540], [0, 0, 1]], [0, 0, 0, 0, 0])  # a 1080p K
    with pytest.raises(ImplausibleError, match="principal point"):
        rig.save_camera("left", other, "views", {"rms_px": 0.1})
    rig.save_hand_eye("left", far, "31 poses", {"fit_rms_mm": 1.0}, accept_implausible=True)
    entry = rig.metadata()["calibrations"]["hand_eye_left"]["errors"]
    assert entry["accepted_implausible"] is True and entry["implausible"]


def test_missing_calibrations_say_what_to_run(tmp_path):
    rig = Rig(tmp_path / "empty")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RigError, match="dvstear calibrate camera"):
        rig.camera("left")
    with pytest.raises(RigError, match="no hand-eye"):
        rig.ecm_T_c("right")
    with pytest.raises(RigError, match="no API correction"):
        rig.c_T_ck("PSM3", "left")


def test_a_recording_made_with_an_accepted_implausible_rig_says_so(tmp_path, rng):
    from dvstear.chain import TaskCalibration
    from dvstear.recording.recorder import recording_metadata

    rig = Rig(tmp_path / "rig")
    far = np.eye(4)
    far[1, 3] = 0.2
    rig.save_hand_eye("left", far, "31 poses", {"fit_rms_mm": 1.0}, accept_implausible=True)
    assert rig.accepted_implausible() == ("hand_eye_left",)
    eye = np.eye(4)
    cal = TaskCalibration(eye, eye, far, far, eye, {}, accepted_implausible=rig.accepted_implausible())
    assert recording_metadata(cal, {}, {}, "A", 1)["accepted_implausible"] == ["hand_eye_left"]
    plain = TaskCalibration(eye, eye, eye, eye, eye, {})
    assert "accepted_implausible" not in recording_metadata(plain, {}, {}, "A", 1)


def test_a_rig_is_of_one_robot(tmp_path, caplog):
    """The rig records the robot it is calibrated on (serials, instruments); a rig of another robot or
    with other instruments is refused unless told (--other-robot); unknown serials pass, said in the log."""
    from dvstear.calibration.rig import RigError

    rig = Rig(tmp_path / "rig")
    rig.bind_robot({"ECM": "31245", "PSM1": "28007"}, {"PSM1": "LARGE_NEEDLE_DRIVER:420006[1]"})
    assert rig.robot()["serials"] == {"ECM": "31245", "PSM1": "28007"}
    rig.check_robot({"ECM": "31245", "PSM1": "28007", "PSM3": "27374"})  # the same robot, one arm more
    with pytest.raises(RigError, match=r"PSM1: serial 28007 in the rig, 29999 now.*--other-robot"):
        rig.check_robot({"ECM": "31245", "PSM1": "29999"})
    with pytest.raises(RigError, match=r"made with LARGE_NEEDLE_DRIVER:420006.*holds MARYLAND_BIPOLAR"):
        rig.check_robot({}, {"PSM1": "MARYLAND_BIPOLAR_FORCEPS:420172[1]"})
    with caplog.at_level("WARNING"):
        rig.check_robot({"PSM1": "29999"}, other=True)
    assert "used anyway" in caplog.text
    with pytest.raises(RigError):  # nothing recorded of the refused robot
        rig.bind_robot({"ECM": "11111"})
    assert rig.robot()["serials"]["ECM"] == "31245"
    with caplog.at_level("INFO"):
        rig.check_robot({})
    assert "serial numbers are unknown" in caplog.text


def test_the_twins_robot_is_its_robot_seed_and_a_session_checks_it(tmp_path):
    """A rig bound to the twin with robot seed 0, used with the twin of robot seed 5: refused before the
    registration (nothing is recorded with another robot's calibration)."""
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.calibration.rig import RigError
    from dvstear.calibration.session import session_calibration

    rig = Rig(tmp_path / "rig")
    with open_sources("sim", SourceConfig(seed=0, video=False)) as src:
        assert set(src.robot.serials.values()) == {"twin-0"}
        rig.bind_robot(src.robot.serials)
    with (
        open_sources("sim", SourceConfig(seed=5, video=False)) as src,
        pytest.raises(RigError, match="ECM: serial twin-0 in the rig, twin-5 now"),
    ):
        session_calibration(rig, src.robot, None, src.task, src.psms, src.tools)  # type: ignore[arg-type]
    from dvstear.study.runner import RobotTee

    with open_sources("sim", SourceConfig(seed=5, video=False)) as src:
        # the study's and the app's branches of the robot stream are the same robot
        assert RobotTee(src.robot).branch().serials == src.robot.serials


def test_a_session_without_a_rig_is_the_twins_oracle_or_refused(tmp_path):
    """``calibrate_session``: no rig on the twin gives its oracle (marked); no rig on a source that is
    not the twin is refused, saying what to give."""
    import dataclasses

    from dvstear.backends import SourceConfig, open_sources
    from dvstear.calibration.session import calibrate_session
    from dvstear.errors import DvstearError

    with open_sources("sim", SourceConfig(resolution=(640, 360))) as src:
        session = calibrate_session(src, None)
        assert session.oracle and session.registration is None and session.c_T_ck_right is None
        assert session.cameras == tuple(src.require_video().cameras)
        not_the_twin = dataclasses.replace(src, kind="ros2", oracle=None)
        with pytest.raises(DvstearError, match="--source ros2 needs a rig"):
            calibrate_session(not_the_twin, None)


@pytest.mark.parametrize(
    "text",
    [
        '// dVRK 2.x\n{"arms": [{"name": "PSM1", "type": "PSM", "serial": "28007"},\n'
        ' {"name": "ECM", "type": "ECM", "serial": 31245}]}',
        '{"arms": [{"name": "PSM1", "io": "sawRobotIO1394-PSM1-28007.xml", "kinematic": "psm-lnd.json"},'
        ' {"name": "ECM", "arm": "ECM-31245.json"}]}',
    ],
    ids=["2.x", "1.x"],
)
def test_console_serials(tmp_path, text):
    from dvstear.kinematics.config import console_serials

    f = tmp_path / "console-PSM1-ECM.json"
    f.write_text(text)
    assert console_serials(f) == {"PSM1": "28007", "ECM": "31245"}
