"""What each camera-side error source alone does to one eye's scene registration (issue 28, item 3).

The paper's Table V (registration against a tracker, motion relative to a base pose) is 6.56 / 9.94
mm and 2.84 / 7.40 deg, most of it its tracker's mount (``bench_paper_raw_data.py``: 2.5 / 6.7 mm and
2.7 / 7.3 deg left once that is fitted); the twin's registration alone, every source on, about
0.7 mm and 0.5 deg. This measures which camera-side source could make the difference: the twin
renders the wire chaser alone (the arms hidden) from a base view and from views of the task turned
in place (tilt up to ``--tilt`` deg about an
axis in the board's plane, a turn about its normal), one frame each, and registers each frame
with Algorithm 1 (one eye, the task file) given one source alone:

- ``floor``: the rendered image, the true intrinsics, the task as in its file;
- ``optics``: the image blurred (1 px at 960x540), with 1 px of lateral colour at the corners and
  the sharpening of a camera controller (none of them in the twin: a test of whether image
  quality could matter);
- ``focus 0.5 % / 2 %``: the focal lengths the registration uses off by that much (the twin's
  per-session draw is 0.5 %);
- ``principal 1 px / 5 px`` (at 1920x1080);
- ``build x1 / x2 / x3``: the task as built with the twin's tolerances (0.3 mm, 0.5 deg per
  marker, 0.3 % print scale) and two and three times them.

Per source: the absolute error of the task's origin and rotation against the truth, and the
relative error as the paper's Table V measures it (each view's motion from the base view against
the true motion). Mean over ``--robots`` robots (each its own build) and ``--views`` views.

Run: .venv/bin/python benchmarks/bench_registration_sources.py [--robots 4 --views 6 --tilt 30]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dvstear.camera.model import CameraModel
from dvstear.geometry.transforms import invert
from dvstear.registration.aruco import MarkerDetector, RegistrationError
from dvstear.registration.scene import register_scene
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel, built_task
from dvstear.sim.render import EndoscopeRenderer
from dvstear.sim.twin import DVRKTwin

PERFECT_BUILD = {"marker_placement_m": 0.0, "marker_rotation_rad": 0.0, "marker_scale_std": 0.0}


def optics(img: np.ndarray, K: np.ndarray, blur_px: float = 1.0, colour_px: float = 1.0, sharpen: float = 0.6):
    """Blur, lateral colour (red and blue scaled about the principal point) and unsharp masking."""
    h, w = img.shape[:2]
    cx, cy = K[0, 2], K[1, 2]
    eps = colour_px / np.hypot(max(cx, w - cx), max(cy, h - cy))
    chans = list(cv2.split(img))
    for i, s in ((0, 1 + eps), (2, 1 - eps)):
        M = np.array([[s, 0, (1 - s) * cx], [0, s, (1 - s) * cy]])
        chans[i] = cv2.warpAffine(chans[i], M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = cv2.GaussianBlur(cv2.merge(chans), (0, 0), blur_px)
    soft = cv2.GaussianBlur(out, (0, 0), 2.0 * blur_px)
    return cv2.addWeighted(out, 1 + sharpen, soft, -sharpen, 0)


def camera_off(cam: CameraModel, focus: float = 0.0, principal_px: float = 0.0) -> CameraModel:
    K = cam.K.copy()
    K[:2, :2] *= 1.0 + focus
    K[0, 2] += principal_px * cam.width / 1920.0
    return CameraModel(cam.width, cam.height, K, cam.D.copy(), name=cam.name)


def views(rng: np.random.Generator, n: int, tilt_deg: float) -> list[np.ndarray]:
    """The base view's identity, then ``n`` turns of the task about its origin (s0_T_sk)."""
    out = [np.eye(4)]
    for _ in range(n):
        axis = rng.normal(size=2)
        axis = np.r_[axis / np.linalg.norm(axis), 0.0]
        turn = Rotation.from_rotvec(np.radians(rng.uniform(0.3, 1.0) * tilt_deg) * axis) * Rotation.from_euler(
            "z", rng.uniform(-30, 30), degrees=True
        )
        T = np.eye(4)
        T[:3, :3] = turn.as_matrix()
        T[:3, 3] = rng.uniform(-0.01, 0.01, 3)
        out.append(T)
    return out


def angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--tilt", type=float, default=30.0, help="largest tilt of the task (deg)")
    ap.add_argument("--resolution", default="960x540")
    args = ap.parse_args()
    w, h = (int(v) for v in args.resolution.split("x"))
    full = ErrorModel.profile("realistic")
    sources: dict[str, dict] = {
        "floor": {"build": PERFECT_BUILD},
        "optics (not in the twin)": {"build": PERFECT_BUILD, "optics": True},
        "focus 0.5 %": {"build": PERFECT_BUILD, "focus": 0.005},
        "focus 2 %": {"build": PERFECT_BUILD, "focus": 0.02},
        "principal 1 px": {"build": PERFECT_BUILD, "principal": 1.0},
        "principal 5 px": {"build": PERFECT_BUILD, "principal": 5.0},
        "build x1 (the twin's)": {"build": {}},
        "build x2": {"build": {"marker_placement_m": 2 * full.marker_placement_m,
                               "marker_rotation_rad": 2 * full.marker_rotation_rad,
                               "marker_scale_std": 2 * full.marker_scale_std}},
        "build x3": {"build": {"marker_placement_m": 3 * full.marker_placement_m,
                               "marker_rotation_rad": 3 * full.marker_rotation_rad,
                               "marker_scale_std": 3 * full.marker_scale_std}},
    }  # fmt: skip
    results = {name: {"abs_mm": [], "abs_deg": [], "rel_mm": [], "rel_deg": [], "lost": 0} for name in sources}
    start = time.perf_counter()
    for robot in range(args.robots):
        # the arms' errors do not matter here: only the endoscope and the task are in the images
        poses = views(np.random.default_rng([robot, 5]), args.views, args.tilt)
        for name, src in sources.items():
            twin = DVRKTwin(setup="A", seed=robot, error_model=ErrorModel.profile("none"),
                            endoscope=EndoscopeConfig(width=w, height=h))  # fmt: skip
            # the task as built with this source's tolerances (one build per robot), drawn by the renderer
            twin.__dict__["physical_task"] = built_task(
                twin.task, full.with_(**src["build"]), np.random.default_rng([robot, 99])
            )
            renderer = EndoscopeRenderer(twin)
            for eye in renderer.eyes:
                for oname, obj in eye.scene._objects.items():
                    if oname.startswith("PSM"):
                        obj.visible = False
            lc_T_s0 = twin.evaluation().lc_T_s(twin.epoch_ns)
            cam = renderer.stereo.left
            detector = MarkerDetector(twin.task.aruco_dictionary)
            reg_cam = camera_off(cam, src.get("focus", 0.0), src.get("principal", 0.0))
            seen = []
            for k, s0_T_sk in enumerate(poses):
                lc_T_s = lc_T_s0 @ s0_T_sk
                img = renderer._view(renderer.eyes[0], lc_T_s @ invert(renderer.cart_T_s), (0.02, 0.02, 0.02))
                img = renderer.eyes[0].finish(img, k)
                if src.get("optics"):
                    img = optics(img, cam.K)
                try:
                    est = register_scene([detector.detect(img)], twin.task, reg_cam, n_detect=4).c_T_s
                except RegistrationError:
                    seen.append(None)
                    results[name]["lost"] += 1
                    continue
                d = invert(lc_T_s) @ est
                results[name]["abs_mm"].append(np.linalg.norm(d[:3, 3]) * 1e3)
                results[name]["abs_deg"].append(angle_deg(d[:3, :3]))
                seen.append(est)
            if seen[0] is None:
                continue
            for k in range(1, len(poses)):
                if seen[k] is None:
                    continue
                a = invert(seen[0]) @ seen[k]
                results[name]["rel_mm"].append(np.linalg.norm(a[:3, 3] - poses[k][:3, 3]) * 1e3)
                results[name]["rel_deg"].append(angle_deg(a[:3, :3].T @ poses[k][:3, :3]))
            renderer.release()
    print(
        f"one-eye registration, one frame per view, {args.resolution}, {args.robots} robots x "
        f"{args.views + 1} views, tilt up to {args.tilt:.0f} deg ({time.perf_counter() - start:.0f} s)\n"
    )
    print(f"{'source alone':26s} {'absolute mm':>12s} {'deg':>6s}   {'Table V mm':>10s} {'deg':>6s}  lost")
    for name, r in results.items():
        m = {k: float(np.mean(v)) if len(v) else float("nan") for k, v in r.items() if k != "lost"}
        print(
            f"{name:26s} {m['abs_mm']:12.2f} {m['abs_deg']:6.2f}   {m['rel_mm']:10.2f} {m['rel_deg']:6.2f}  {r['lost']}"
        )
    print(f"{'paper, Table V (L / R)':26s} {'':>12s} {'':>6s}   {'6.56/9.94':>10s} {'2.8/7.4':>6s}")


if __name__ == "__main__":
    main()
