"""Ghost renderer: pixel accuracy against the camera model, tiles, depth, bad poses, CAD meshes."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.camera.model import CameraModel
from dvstear.errors import ConfigError, DvstearError
from dvstear.render.ghost import GhostPart, GhostRenderer, GhostStyle
from dvstear.render.layer import composite_layer
from dvstear.render.lens import project_capped
from dvstear.render.meshes import box, quad

CAM_D = CameraModel(
    1280,
    720,
    np.array([[1000.0, 0.0, 642.3], [0.0, 1002.0, 357.9], [0.0, 0.0, 1.0]]),
    np.array([-0.3, 0.11, 4e-4, -3e-4, 0.0]),
)
CAM_0 = CameraModel(1280, 720, CAM_D.K, np.zeros(5))

N_SQ = 12


def _squares(side_m: float = 0.0004) -> list[GhostPart]:
    return [GhostPart("PSM1", f"sq{i}", quad(side_m, side_m)) for i in range(N_SQ)]


def _targets(cam: CameraModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Poses of small squares facing the camera, spread over the image, corners included."""
    uv = np.column_stack([rng.uniform(25, cam.width - 25, N_SQ), rng.uniform(25, cam.height - 25, N_SQ)])
    uv[:4] = [[30, 30], [cam.width - 30, 30], [30, cam.height - 30], [cam.width - 30, cam.height - 30]]
    z = rng.uniform(0.06, 0.15, N_SQ)
    xy = cam.undistort_pixels(uv)
    T = np.tile(np.eye(4), (N_SQ, 1, 1))
    T[:, :3, 3] = np.column_stack([xy * z[:, None], z])
    return T, T[:, :3, 3]


CAM_HD = CameraModel(
    1920,
    1080,
    np.array([[1500.0, 0.0, 960.7], [0.0, 1500.0, 539.2], [0.0, 0.0, 1.0]]),
    np.array([-0.3, 0.11, 4e-4, -3e-4, 0.0]),
)


@pytest.mark.parametrize(
    ("cam", "scale", "samples"),
    [(CAM_0, 1, 4), (CAM_D, 1, 4), (CAM_HD, 2, 4), (CAM_D, 1, 0), (CAM_HD, 2, 0)],
    ids=["pinhole", "distorted", "distorted-half-res-layer", "distorted-no-msaa", "distorted-half-res-no-msaa"],
)
def test_ghost_lands_where_the_camera_model_projects_it(cam, scale, samples, rng):
    """Centroid of each rendered square vs OpenCV's projection of its centre: within half a pixel."""
    style = GhostStyle(opacity={f"sq{i}": 1.0 for i in range(N_SQ)}, rim=0.0, specular=0.0)
    side = 0.0004 if scale == 1 else 0.0008
    parts = [GhostPart("PSM1", f"sq{i}", quad(side, side)) for i in range(N_SQ)]
    r = GhostRenderer((cam,), parts, style=style, samples=samples, cull_back_faces=False, layer_scale=scale)
    try:
        T, centres = _targets(cam, rng)
        layer = r.render(0, T)
        alpha = layer.opacity(cam.width, cam.height)
        expected = cam.project(centres)
        yy, xx = np.mgrid[0 : cam.height, 0 : cam.width]
        errs = []
        for uv in expected:
            win = (np.abs(xx - uv[0]) < 16) & (np.abs(yy - uv[1]) < 16)
            a = alpha * win
            assert a.sum() > 1.0, f"square at {uv} not drawn"
            c = np.array([(a * xx).sum(), (a * yy).sum()]) / a.sum()
            errs.append(np.linalg.norm(c - uv))
        print(f"centroid error mean {np.mean(errs):.3f} px, max {max(errs):.3f} px")
        if scale == 2 and not samples:
            # half resolution without multisampling: edges snap to 2-px layer pixels (aliasing,
            # unbiased), so single 12-px squares move by up to a pixel; the geometry is exact
            # (the same layer with multisampling is within 0.2 px)
            assert max(errs) < 1.0 and np.mean(errs) < 0.5, errs
        else:
            assert max(errs) < 0.5, errs
    finally:
        r.release()


def test_cpu_and_shader_projection_agree_with_opencv_inside_the_image(rng):
    uv = np.column_stack([rng.uniform(0, CAM_D.width, 500), rng.uniform(0, CAM_D.height, 500)])
    xy = CAM_D.undistort_pixels(uv)
    p = np.column_stack([xy * 0.1, np.full(len(xy), 0.1)])
    from dvstear.render.lens import distortion_r2_max

    np.testing.assert_allclose(project_capped(CAM_D, p, distortion_r2_max(CAM_D)), CAM_D.project(p), atol=1e-6)


def _two_boxes() -> tuple[list[GhostPart], np.ndarray]:
    parts = [GhostPart("PSM1", "near", box([0.01, 0.01, 0.002])), GhostPart("PSM3", "far", box([0.02, 0.02, 0.002]))]
    T = np.tile(np.eye(4), (2, 1, 1))
    T[0, :3, 3] = [0.0, 0.0, 0.08]
    T[1, :3, 3] = [0.0, 0.0, 0.10]
    return parts, T


def test_depth_between_parts_and_colour_per_psm():
    parts, T = _two_boxes()
    style = GhostStyle(opacity={"near": 1.0, "far": 1.0}, rim=0.0, ambient=1.0, specular=0.0)
    r = GhostRenderer((CAM_0,), parts, style=style)
    try:
        frame = np.zeros((720, 1280, 3), np.uint8)
        composite_layer(frame, r.render(0, T))
        u, v = CAM_0.project(np.array([[0.0, 0.0, 0.08]]))[0].round().astype(int)
        near_rgb = np.array(style.color("PSM1")) * 255
        np.testing.assert_allclose(frame[v, u], near_rgb, atol=3)  # the near part hides the far one
        u2, v2 = CAM_0.project(np.array([[0.009, 0.009, 0.10]]))[0].round().astype(int)
        np.testing.assert_allclose(frame[v2, u2], np.array(style.color("PSM3")) * 255, atol=3)
        # drawn in the other order (swap the parts' order in the buffer): same picture
        r2 = GhostRenderer((CAM_0,), parts[::-1], style=style)
        frame2 = np.zeros_like(frame)
        composite_layer(frame2, r2.render(0, T[::-1]))
        assert np.abs(frame2.astype(int) - frame).max() <= 2
        r2.release()
    finally:
        r.release()


def test_opacity_blends_and_tiles_cover_only_the_ghosts():
    parts, T = _two_boxes()
    style = GhostStyle(
        opacity={"near": 0.5, "far": 0.5},
        rim=0.0,
        ambient=1.0,
        specular=0.0,
        colors={"PSM1": (1, 1, 1), "PSM3": (1, 1, 1)},
    )
    r = GhostRenderer((CAM_0,), parts, style=style)
    try:
        frame = np.full((720, 1280, 3), 100, np.uint8)
        layer = r.render(0, T)
        assert 0 < layer.area_px < 0.25 * 1280 * 720
        composite_layer(frame, layer)
        u, v = CAM_0.project(np.array([[0.0, 0.0, 0.08]]))[0].round().astype(int)
        np.testing.assert_allclose(frame[v, u], 0.5 * 100 + 0.5 * 255, atol=2)
        assert (frame[5, 5] == 100).all()  # far from the ghosts: untouched
    finally:
        r.release()


def test_hidden_parts_nan_poses_and_empty_views():
    parts, T = _two_boxes()
    r = GhostRenderer((CAM_0,), parts, style=GhostStyle(hidden={"PSM3"}))
    try:
        full = r.render(0, T).opacity(1280, 720)
        T_nan = T.copy()
        T_nan[0, 0, 0] = np.nan
        only_far_hidden = r.render(0, T_nan)
        assert only_far_hidden.empty  # PSM1's pose is NaN, PSM3 is hidden: nothing drawn
        assert full.max() > 0
        behind = T.copy()
        behind[:, 2, 3] = -0.1
        assert r.render(0, behind).empty
        with pytest.raises(DvstearError, match="part poses"):
            r.render(0, T[:1])
    finally:
        r.release()


def test_cad_parts_load_with_their_frames(tmp_path):
    import trimesh

    from dvstear.render.instrument import load_cad_parts
    from dvstear.sim import DVRKTwin

    trimesh.creation.box(extents=(2.0, 3.0, 40.0)).export(tmp_path / "jaw.stl")
    trimesh.creation.cylinder(radius=4.0, height=10.0).export(tmp_path / "clevis.obj")
    (tmp_path / "lnd.yaml").write_text(
        "units: mm\nparts:\n  jaw_left: {file: jaw.stl, part_T_mesh: {xyz: [0, 0, 20], rpy_deg: [0, 0, 0]}}\n"
        "  body: {file: clevis.obj}\n"
    )
    geo = DVRKTwin(task="wire-chaser", setup="A").geometry["PSM1"]
    parts = load_cad_parts(tmp_path / "lnd.yaml", geo)
    assert set(parts) == {"shaft", "body", "jaw_left", "jaw_right"}
    lo, hi = parts["jaw_left"].bounds
    np.testing.assert_allclose(lo, [-0.001, -0.0015, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [0.001, 0.0015, 0.040], atol=1e-9)
    (tmp_path / "bad.yaml").write_text("units: furlong\nparts: {}\n")
    with pytest.raises(ConfigError, match="units"):
        load_cad_parts(tmp_path / "bad.yaml", geo)
    (tmp_path / "missing.yaml").write_text("parts:\n  body: {file: nowhere.stl}\n")
    with pytest.raises(ConfigError, match="not found"):
        load_cad_parts(tmp_path / "missing.yaml", geo)
    (tmp_path / "junk.stl").write_bytes(b"solid junk\nthis is not an stl\n")
    (tmp_path / "junk.yaml").write_text("parts:\n  body: {file: junk.stl}\n")
    with pytest.raises(ConfigError):
        load_cad_parts(tmp_path / "junk.yaml", geo)


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1, 2])
def test_reused_target_gives_the_same_layer_as_a_cleared_one(scale, rng):
    """Without multisampling the target is never cleared whole per frame (tiles reset, depth in
    per-frame ranges): frame after frame, past the depth ranges' wrap, each layer equals one drawn
    on a freshly cleared target."""
    from dvstear.render.ghost import DEPTH_EPOCHS

    cam = CAM_D if scale == 1 else CAM_HD
    parts, T0 = _two_boxes()
    r = GhostRenderer((cam,), parts, layer_scale=scale)
    ref = GhostRenderer((cam,), parts, layer_scale=scale, ctx=r.ctx)
    try:
        for k in range(DEPTH_EPOCHS + 6):
            T = T0.copy()
            T[:, :2, 3] += rng.uniform(-0.03, 0.03, (2, 2))  # both boxes wander over the image
            T[:, 2, 3] += rng.uniform(-0.02, 0.03)
            if k % 7 == 3:
                T[0, 2, 3] = T[1, 2, 3] + 0.01  # sometimes the other box in front
            got = r.render(0, T)
            want = ref.render(0, T, full_frame=True)  # whole target cleared before drawing
            a, b = got.opacity(cam.width, cam.height), want.opacity(cam.width, cam.height)
            assert np.abs(a - b).max() <= 1.5 / 255, f"frame {k}"
            fa = np.full((cam.height, cam.width, 3), 90, np.uint8)
            fb = fa.copy()
            composite_layer(fa, got)
            composite_layer(fb, want)
            assert np.abs(fa.astype(int) - fb).max() <= 1, f"frame {k}"
    finally:
        r.release()
        ref.release()


def test_half_resolution_layer_has_no_seams_between_bands():
    """Tiles are bands of 64 rows; a ghost crossing from one band into the next is upsampled with
    its neighbours across the band edge (the tiles' apron), so band edges look like any other row."""
    parts = [GhostPart("PSM1", "bar", box([0.06, 0.004, 0.004], max_edge=0.004))]
    T = np.eye(4)[None].copy()
    ang = np.deg2rad(35.0)
    T[0, :3, :3] = [[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]]
    T[0, :3, 3] = [0.0, 0.0, 0.09]
    style = GhostStyle(opacity={"bar": 0.8}, rim=0.0, specular=0.0)
    half = GhostRenderer((CAM_HD,), parts, style=style, layer_scale=2)
    full = GhostRenderer((CAM_HD,), parts, style=style, layer_scale=1, samples=8, ctx=half.ctx)
    try:
        d = np.abs(half.render(0, T).opacity(1920, 1080) - full.render(0, T).opacity(1920, 1080)).max(axis=1)
        edges = np.r_[63:1080:64, 64:1080:64]
        seam, other = d[edges].max(), np.delete(d, edges).max()
        print(f"band-edge rows {seam:.3f}, other rows {other:.3f}")
        assert other > 0.05  # the bar does cross rows of both kinds
        assert seam <= other + 0.05
    finally:
        half.release()
        full.release()


def test_prepare_submit_collect():
    parts, T = _two_boxes()
    r = GhostRenderer((CAM_0, CAM_D), parts)
    try:
        with pytest.raises(DvstearError, match="no poses prepared"):
            r.submit(1)
        with pytest.raises(DvstearError, match="2 pose sets for 1 eyes"):
            r.prepare([T, T], [0])
        r.prepare([T, T])
        r.submit(0)
        r.submit(1)  # both eyes in flight at once
        right, left = r.collect(1), r.collect(0)
        assert left.area_px > 0 and right.area_px > 0
        with pytest.raises(DvstearError, match="nothing submitted"):
            r.collect(0)
        np.testing.assert_allclose(left.opacity(1280, 720), r.render(0, T).opacity(1280, 720))
    finally:
        r.release()
