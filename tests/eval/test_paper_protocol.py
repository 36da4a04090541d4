"""The paper's own references on the twin: Table I's visual baseline (a marker held in the jaws,
its PnP in the rendered left image) and Table V's tracker (noise and its mount off the CAD)."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.eval import paper
from dvstear.geometry.transforms import rotation_angle_between


@pytest.mark.slow
def test_a_held_marker_is_rendered_where_the_tool_holds_it_and_its_pnp_finds_it():
    """With the true intrinsics and no grasp error, the baseline's PnP of the rendered marker
    lands near the marker's true pose: across the view within 1 mm, in depth within 3 mm, 5 deg
    (a 1 cm marker spans about 60 px at 12 cm on a 960x540 image: a pixel of its size is 2 % of
    the depth; the paper's baseline has this weakness too)."""
    from dvstear.registration.aruco import MarkerDetector
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.errors import ErrorModel
    from dvstear.sim.render import EndoscopeRenderer
    from dvstear.sim.twin import DVRKTwin

    twin = DVRKTwin(
        task="wire-chaser",
        setup="A",
        seed=3,
        endoscope=EndoscopeConfig(width=960, height=540),
        error_model=ErrorModel.profile("realistic"),
    )
    truth = twin.evaluation()
    renderer = EndoscopeRenderer(twin)
    camera = twin.endoscope.stereo().left
    detector = MarkerDetector(twin.task.aruco_dictionary_object())
    try:
        stamps = np.linspace(twin.epoch_ns + 2e9, twin.end_ns - 1e9, 12).astype(np.int64)
        for psm in twin.psm_names:
            psm_T_ar = paper.held_marker_pose(paper._facing_side(truth, psm, stamps))
            renderer.hold_marker(psm, twin.task.aruco_dictionary_object(), paper.HELD_MARKER_ID, 0.01, psm_T_ar)
        seen = 0
        for k, s in enumerate(stamps):
            left, _ = renderer.render(int(s), frame_index=k)
            found = detector.detect(left).as_dict()
            corners = found.get(paper.HELD_MARKER_ID)
            if corners is None:
                continue
            c_T_ar = paper._marker_pnp(camera, corners, 0.01)
            assert c_T_ar is not None
            # the marker is on one of the two tools: compare with the nearer
            best = min(
                (
                    truth.lc_T_s(int(s))
                    @ truth.s_T_psm(psm, int(s))
                    @ paper.held_marker_pose(paper._facing_side(truth, psm, stamps))
                    for psm in twin.psm_names
                ),
                key=lambda T: np.linalg.norm(T[:3, 3] - c_T_ar[:3, 3]),
            )
            d = c_T_ar[:3, 3] - best[:3, 3]
            along = best[:3, 3] / np.linalg.norm(best[:3, 3])
            assert abs(d @ along) < 3e-3
            assert np.linalg.norm(d - (d @ along) * along) < 1e-3
            assert np.degrees(rotation_angle_between(best[:3, :3], c_T_ar[:3, :3])) < 5.0
            seen += 1
        assert seen >= 3, "the held markers should be seen at a few of the 12 moments"
    finally:
        renderer.release()


@pytest.mark.slow
@pytest.mark.xdist_group("demo-quick")
def test_table_i_follows_the_papers_protocol_on_the_demos_recording(demo_quick):
    """Table I from the demo's rig and expert: the held marker seen at n moments per PSM, errors
    finite and of a dVRK's size (under 15 mm, 25 deg), the comparison with the truth beside them."""
    from dvstear.calibration.rig import Rig

    _, out = demo_quick
    t = paper.table_i(Rig(out / "rig"), out / "expert", n=6)
    for psm in ("PSM1", "PSM3"):
        row = t["rigid"][psm]
        assert row["n"] == 6
        assert 0.0 < row["l2"]["mean"] < 15.0
        assert 0.0 < row["angle"]["mean"] < 25.0
        assert np.isfinite(row["truth_l2"]["mean"])
        assert t["pose"][psm]["n"] == 6
    assert t["protocol"]["marker_m"] == paper.HELD_MARKER_M


def test_table_v_moves_the_target_as_the_papers_tracker_data_shows():
    """The paper's Table V protocol as measured on its own tracker data: turns of 14.6 deg on
    average (at most 38), shifts of 46.6 mm (at most 79.6) at 358 mm scaled to the twin's distance;
    the first pose is the base."""
    rng = np.random.default_rng(0)
    motions = paper.table_v_motions(rng, 3001, 0.179)  # half the paper's distance
    assert np.allclose(motions[0], np.eye(4))
    turns = np.array([np.degrees(rotation_angle_between(np.eye(3), m[:3, :3])) for m in motions[1:]])
    shifts = np.array([np.linalg.norm(m[:3, 3]) for m in motions[1:]])
    assert turns.max() <= paper.TABLE_V_TURN_MAX_DEG + 1e-9
    assert shifts.max() <= paper.TABLE_V_SHIFT_MAX_M / 2 + 1e-12
    assert abs(turns.mean() - paper.TABLE_V_TURN_MEAN_DEG) < 0.03 * paper.TABLE_V_TURN_MEAN_DEG
    assert abs(shifts.mean() - paper.TABLE_V_SHIFT_MEAN_M / 2) < 0.03 * paper.TABLE_V_SHIFT_MEAN_M / 2


def test_table_v_tracker_sees_the_motions_through_its_mount():
    """The tracker's motions from the base pose (no noise): the true motions seen through the mount
    error, ``built @ m @ inv(built)``; with the mount where the CAD says, the true motions."""
    from dvstear.geometry.transforms import invert

    rng = np.random.default_rng(4)
    motions = paper.table_v_motions(rng, 6, 0.15)
    lc_T_s0 = paper._random_pose(rng, 0.3, 0.15)
    cad = np.eye(4)
    cad[:3, 3] = paper.TRACKER_MOUNT_M
    built = paper._random_pose(rng, paper.TRACKER_MOUNT_ERROR_RAD, paper.TRACKER_MOUNT_ERROR_M)
    carried = [lc_T_s0 @ m for m in motions]
    real = paper.tracker_readings(carried, invert(cad @ built), cad)
    for m, r in zip(motions[1:], real[1:], strict=True):
        assert np.allclose(invert(real[0]) @ r, built @ m @ invert(built), atol=1e-12)
    exact = paper.tracker_readings(carried, invert(cad), cad)
    errs = paper.table_v_errors(carried, exact)
    assert errs["l2"]["mean"] < 1e-9 and errs["angle"]["mean"] < 1e-6 and errs["l2"]["n"] == 5
    assert paper.table_v_errors(carried, real)["l2"]["mean"] > 1.0  # 22.8 mm off: millimetres


@pytest.mark.slow
def test_the_task_carried_in_front_of_the_endoscope_registers_where_it_was_put():
    """Table V's images: the task rendered at a pose it was carried to is registered (Algorithm 1,
    one eye, the true intrinsics, the task as in its file) within 1 mm and 0.5 deg of that pose."""
    from dvstear.registration.aruco import MarkerDetector
    from dvstear.registration.scene import register_scene
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.errors import ErrorModel
    from dvstear.sim.render import EndoscopeRenderer
    from dvstear.sim.twin import DVRKTwin

    twin = DVRKTwin(
        task="wire-chaser", setup="A", seed=0, endoscope=EndoscopeConfig(width=960, height=540),
        error_model=ErrorModel.profile("none"),
    )  # fmt: skip
    lc_T_s0 = twin.evaluation().lc_T_s(twin.epoch_ns)
    renderer = EndoscopeRenderer(twin)
    detector = MarkerDetector(twin.task.aruco_dictionary)
    cams = twin.endoscope.stereo()
    rc_T_lc = np.linalg.inv(cams.lc_T_rc)
    try:
        for s0_T_sk in paper.table_v_motions(np.random.default_rng(1), 4, float(np.linalg.norm(lc_T_s0[:3, 3]))):
            lc_T_s = lc_T_s0 @ s0_T_sk
            left, right = renderer.render_task_at(lc_T_s)
            for img, cam, c_T_s in ((left, cams.left, lc_T_s), (right, cams.right, rc_T_lc @ lc_T_s)):
                est = register_scene([detector.detect(img)], twin.task, cam, n_detect=4).c_T_s
                assert np.linalg.norm(est[:3, 3] - c_T_s[:3, 3]) < 1e-3
                assert np.degrees(rotation_angle_between(est[:3, :3], c_T_s[:3, :3])) < 0.5
    finally:
        renderer.release()


def test_the_twins_figures_sit_beside_the_papers_with_their_ratio():
    """``beside_the_paper``: each table's twin figure, the paper's, their ratio and whether it lies
    within 0.5x-2x; Table IV both held out (the paper's text) and on the fitted touches (its code)."""

    def ms(v: float) -> dict:
        return {"mean": v, "std": 0.0, "n": 8}

    doc = {
        "table_i": {"rigid": {p: {"l2": ms(v)} for p, v in (("PSM1", 3.06), ("PSM3", 1.0))}},
        "table_iii": {e: {"l2": ms(1.0)} for e in ("left", "right")},
        "table_iv": {
            k: {"rigid": ms(1.1), "pose": ms(0.5), "rigid_in_sample": ms(0.55)} for k in ("PSM1/left", "PSM3/left")
        },
        "table_v": {e: {"l2": ms(6.56)} for e in ("left", "right")},
        "ghosts": {"B/rigid": {"tip_error_mm": {"PSM1": ms(3.0), "PSM3": ms(5.0)}}},
    }
    b = paper.beside_the_paper(doc)
    assert b["table_I"]["PSM1"] == {"twin": 3.06, "paper": 3.06, "ratio": 1.0, "within_half_to_double": True}
    assert b["table_I"]["PSM3"]["within_half_to_double"] is False
    assert b["table_IV"]["ratio"] == pytest.approx(2.0) and b["table_IV_in_sample"]["ratio"] == pytest.approx(1.0)
    assert b["table_V"]["right"]["ratio"] == pytest.approx(6.56 / 9.94)
    assert b["ghost_tip_error"]["twin"] == pytest.approx(4.0)
    for v in doc["table_iv"].values():
        del v["rigid_in_sample"]
    assert paper.beside_the_paper(doc)["table_IV_in_sample"] is None
