"""GL projection against the camera model: a rendered point lands where camera.project() says."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.camera import CameraModel
from dvstear.errors import DvstearError
from dvstear.render.meshes import box, cylinder, sphere, torus, tube
from dvstear.render.projection import gl_projection


@pytest.fixture(scope="module")
def renderer():
    from dvstear.render.scene import SceneRenderer

    r = SceneRenderer(320, 240, samples=4)
    yield r
    r.release()


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.1), (0.012, -0.008, 0.08), (-0.02, 0.01, 0.12)])
def test_rendered_centroid_matches_projection(renderer, point):
    K = np.array([[250.0, 0.0, 161.3], [0.0, 252.0, 118.6], [0.0, 0.0, 1.0]])
    cam = CameraModel(320, 240, K, np.zeros(5))
    pose = np.eye(4)
    pose[:3, 3] = point
    renderer.add("dot", sphere(0.0012, rings=24, segments=32), color=(1, 1, 1), world_T_obj=pose)
    img = renderer.render(K, np.eye(4), background=(0, 0, 0), ambient=1.0)
    renderer.remove("dot")
    w = img[..., 0].astype(float)
    ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    centroid = np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])
    expected = cam.project([point])[0]
    assert np.linalg.norm(centroid - expected) < 0.1  # a tenth of a pixel


def test_projection_matrix_validation():
    with pytest.raises(DvstearError, match="near and far"):
        gl_projection(np.eye(3), 10, 10, 1.0, 0.5)


def test_meshes_are_closed_and_sized():
    for mesh in (box([0.01, 0.02, 0.03]), cylinder(0.004, 0.05), sphere(0.003), torus(0.004, 0.001)):
        assert mesh.triangles.max() < len(mesh.positions)
        norms = np.linalg.norm(mesh.normals, axis=1)
        np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    lo, hi = box([0.01, 0.02, 0.03]).bounds
    np.testing.assert_allclose(hi - lo, [0.01, 0.02, 0.03], atol=1e-7)
    lo, hi = cylinder(0.004, 0.05).bounds
    assert abs(hi[2] - 0.05) < 1e-7 and abs(lo[2]) < 1e-7
    t = tube(np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0.01, 0]]), 0.001)
    assert len(t.positions) == 3 * 11


def test_instrument_meshes_sit_in_their_part_frames():
    from dvstear.kinematics import instrument_geometry, load_psm
    from dvstear.render.instrument import PARTS, instrument_meshes

    geo = instrument_geometry(load_psm("psm-si"))
    meshes = instrument_meshes(geo)
    assert set(meshes) == set(PARTS)
    lo, hi = meshes["shaft"].bounds
    assert hi[2] < 0 and lo[2] < -0.3  # behind the pitch axis, along -z
    assert abs((hi[0] - lo[0]) - geo.dimensions.shaft_diameter_m) < 1e-6
    lo, hi = meshes["body"].bounds
    assert hi[0] > geo.pitch_to_yaw_m and lo[0] < 0  # spans pitch to yaw axis along x
    lo, hi = meshes["jaw_left"].bounds
    assert abs(hi[2] - geo.dimensions.jaw_length_m) < 1e-7 and lo[1] >= -1e-9
    lo, hi = meshes["jaw_right"].bounds
    assert hi[1] <= 1e-9
