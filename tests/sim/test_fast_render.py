"""The twin's fast renderer (lens per vertex, static layer cached) against OpenCV's projection, the
twin's truth and the canvas renderer it replaces."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dvstear.camera.model import CameraModel
from dvstear.registration.aruco import MarkerDetector
from dvstear.render.meshes import Mesh, box, quad
from dvstear.render.scene import SceneRenderer
from dvstear.sim import DVRKTwin
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.render import EndoscopeRenderer


def _camera(distorted: bool) -> CameraModel:
    K = np.array([[520.0, 0.0, 318.4], [0.0, 519.0, 181.7], [0.0, 0.0, 1.0]])
    D = np.array([-0.30, 0.11, 0.0004, -0.0003, 0.0]) if distorted else np.zeros(5)
    return CameraModel(640, 360, K, D)


@pytest.mark.parametrize("distorted", [False, True])
def test_points_land_where_opencv_projects_them(distorted):
    """Small bright squares at known 3D points: their intensity centroids against cv2.projectPoints."""
    cam = _camera(distorted)
    scene = SceneRenderer(0, 0, samples=0, lens=cam)
    rng = np.random.default_rng(4)
    # a grid of points over the whole image (the lens' strongest part at the edges), 0.12 to 0.2 m away
    pts = []
    for u in np.linspace(40, 600, 8):
        for v in np.linspace(30, 330, 5):
            z = rng.uniform(0.12, 0.2)
            xy = cam.undistort_pixels(np.array([[u, v]]))[0]
            pts.append([xy[0] * z, xy[1] * z, z])
    pts = np.array(pts)
    for i, p in enumerate(pts):
        T = np.eye(4)
        T[:3, 3] = p
        T[:3, :3] = cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]  # facing the camera
        scene.add(f"dot{i}", quad(0.0004, 0.0004).subdivided(0.0001), color=(1, 1, 1), world_T_obj=T)
    img = scene.render(None, np.eye(4), 0.01, 1.0, background=(0, 0, 0), ambient=1.0)
    expected = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
    grey = img[..., 0].astype(np.float64)
    for e in expected:
        x0, y0 = round(e[0]) - 4, round(e[1]) - 4
        win = grey[y0 : y0 + 9, x0 : x0 + 9]
        ys, xs = np.mgrid[y0 : y0 + 9, x0 : x0 + 9]
        c = np.array([(win * xs).sum(), (win * ys).sum()]) / win.sum()
        assert np.linalg.norm(c - e) < 0.1, (c, e)
    scene.release()


def _corner_errors(renderer_kind: str, size: tuple[int, int]) -> np.ndarray:
    """Detected marker corners against the true projection of the markers as built (markers an
    instrument touches left out: their detection says nothing about the image's geometry)."""
    errs = []
    for setup in ("A", "C"):
        twin = DVRKTwin(
            task="wire-chaser",
            setup=setup,
            endoscope=EndoscopeConfig(width=size[0], height=size[1], renderer=renderer_kind),
        )
        ren = EndoscopeRenderer(twin)
        det = MarkerDetector(twin.task.aruco_dictionary)
        truth = twin.evaluation()
        for k in range(2):
            t = twin.epoch_ns + k * 4_000_000_000
            images = ren.render(t, k)
            masks = ren.occluder_masks(t)
            for img, mask, T, cam in zip(
                images, masks, (truth.lc_T_s(t), truth.rc_T_s(t)), (ren.stereo.left, ren.stereo.right), strict=True
            ):
                for mid, corners in det.detect(img).as_dict().items():
                    c = twin.physical_task.markers[mid].corners_s
                    px = cam.project(c @ T[:3, :3].T + T[:3, 3])
                    poly = np.zeros(mask.shape, np.uint8)
                    cv2.fillConvexPoly(poly, np.round(px).astype(np.int32), 1)
                    if not (mask & poly.astype(bool)).any():
                        errs += list(np.linalg.norm(corners - px, axis=1))
        ren.release()
    return np.array(errs)


@pytest.mark.slow
def test_marker_corners_are_as_accurate_as_on_the_canvas_renderer():
    # measured (960x540, setups A B C, 4 frames each): fast 0.241 px mean, 0.397 max over 456
    # corners; canvas 0.275 mean, 0.458 max over 444. 1920x1080: fast 0.177 / 0.452, canvas 0.188 / 0.402
    fast = _corner_errors("fast", (640, 360))
    canvas = _corner_errors("canvas", (640, 360))
    assert fast.size >= 0.95 * canvas.size and fast.size > 50
    assert fast.mean() < 1.1 * canvas.mean() + 0.02, (fast.mean(), canvas.mean())
    p95 = (np.percentile(fast, 95), np.percentile(canvas, 95))
    assert p95[0] < 1.15 * p95[1] + 0.05 and fast.max() < 1.5, (p95, fast.max(), canvas.max())


def test_the_cached_static_layer_is_the_scene():
    """Cached frames equal uncached ones, after the camera moves and after a static object does."""
    cam = _camera(True)
    scene = SceneRenderer(0, 0, samples=0, lens=cam)
    board = np.eye(4)
    board[:3, 3] = [0.0, 0.0, 0.15]
    scene.add(
        "board", box([0.08, 0.06, 0.004]).subdivided(0.005), color=(0.6, 0.6, 0.6), world_T_obj=board, static=True
    )
    tool = np.eye(4)
    tool[:3, 3] = [0.01, 0.0, 0.12]
    scene.add("tool", box([0.01, 0.01, 0.03]).subdivided(0.003), color=(0.9, 0.2, 0.2), world_T_obj=tool)
    view = np.eye(4)
    for step in range(3):
        cached = scene.render(None, view, 0.01, 1.0, cache=True)
        np.testing.assert_array_equal(cached, scene.render(None, view, 0.01, 1.0))
        tool[0, 3] += 0.004  # the instrument moves: the layer stays
        scene.set_pose("tool", tool)
        np.testing.assert_array_equal(
            scene.render(None, view, 0.01, 1.0, cache=True), scene.render(None, view, 0.01, 1.0)
        )
        view = view.copy()
        view[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.03 * (step + 1), 0.0]))[0]  # the endoscope moves
    board[1, 3] += 0.003  # a static object moves: the layer is drawn again
    scene.set_pose("board", board)
    np.testing.assert_array_equal(scene.render(None, view, 0.01, 1.0, cache=True), scene.render(None, view, 0.01, 1.0))
    scene.release()


def test_subdivided_meshes_have_short_edges_no_cracks_and_the_same_surface():
    m = box([0.05, 0.02, 0.01])
    s = m.subdivided(0.004)
    tri = s.triangles.astype(int)
    p = s.positions.astype(np.float64)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    assert np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1).max() <= 0.004 + 1e-9

    def area(mesh: Mesh) -> float:
        q = mesh.positions.astype(np.float64)
        t = mesh.triangles.astype(int)
        return float(0.5 * np.linalg.norm(np.cross(q[t[:, 1]] - q[t[:, 0]], q[t[:, 2]] - q[t[:, 0]]), axis=1).sum())

    assert area(s) == pytest.approx(area(m), rel=1e-6)
    # every edge of each face's grid is shared by two triangles, or is on the face's border (no T-junctions)
    key = np.sort(edges, axis=1)
    _, counts = np.unique(key, axis=0, return_counts=True)
    assert counts.max() <= 2
    border = counts == 1
    # the borders are the faces' outlines: their total length is the box's 12 edges, each twice
    uniq = np.unique(key, axis=0)
    length = np.linalg.norm(p[uniq[border, 0]] - p[uniq[border, 1]], axis=1).sum()
    assert length == pytest.approx(2 * 4 * (0.05 + 0.02 + 0.01), rel=1e-6)
    uv = s.uvs
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    n = np.linalg.norm(s.normals, axis=1)
    np.testing.assert_allclose(n, 1.0, atol=1e-5)


def test_the_twins_frames_from_both_renderers_look_alike():
    """Same scene, same layout: the images differ by noise and antialiasing, not by geometry."""
    outs = []
    for kind in ("fast", "canvas"):
        twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=480, height=270, renderer=kind))
        ren = EndoscopeRenderer(twin)
        outs.append(ren.render(twin.epoch_ns, 0)[0].astype(np.float64))
        ren.release()
    a, b = (cv2.GaussianBlur(o, (0, 0), 2.0) for o in outs)
    assert np.abs(a - b).mean() < 4.0  # grey levels of 255, after blurring the noise away
