"""Accuracy of our hand-eye and scene registration against OpenCV's, on synthetic data with known truth.

Noise levels and outlier fractions of 0, 10, 20 and 30 %; median errors over trials.
Run: .venv/bin/python benchmarks/bench_calibration.py [--trials N]. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import warnings

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dvstear.calibration.handeye import hand_eye
from dvstear.camera import CameraModel
from dvstear.geometry import invert, transform_error
from dvstear.registration.aruco import Detection, RegistrationError
from dvstear.registration.scene import register_scene
from dvstear.tasks import load_task

OUTLIERS = (0.0, 0.1, 0.2, 0.3)
METHODS = {
    "Tsai": cv2.CALIB_HAND_EYE_TSAI,
    "Park": cv2.CALIB_HAND_EYE_PARK,
    "Horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "Andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "Daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def rt(rng, rs, ts):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, rs, 3)).as_matrix()
    T[:3, 3] = rng.normal(0, ts, 3)
    return T


def perturb(rng, T, mm, deg):
    N = np.eye(4)
    N[:3, :3] = Rotation.from_rotvec(np.radians(rng.normal(0, deg, 3))).as_matrix()
    N[:3, 3] = rng.normal(0, mm * 1e-3, 3)
    return T @ N


def bench_hand_eye(trials: int) -> None:
    print("\n### Hand-eye (31 poses; median rotation error deg / translation error mm over", trials, "trials)\n")
    noises = ((0.2, 0.05), (0.5, 0.2), (1.0, 0.5))
    print("| noise (mm, deg) | outliers | ours | " + " | ".join(f"OpenCV {m}" for m in METHODS) + " |")
    print("|---|---|---|" + "---|" * len(METHODS))
    for mm, deg in noises:
        for frac in OUTLIERS:
            errs = {k: [] for k in ("ours", *METHODS)}
            for trial in range(trials):
                rng = np.random.default_rng([trial, int(frac * 100), int(mm * 10)])
                X, Y = rt(rng, 0.2, 0.01), rt(rng, 1.0, 0.3)
                hand = np.stack([rt(rng, 0.4, 0.1) for _ in range(31)])
                cam = np.stack([perturb(rng, invert(X) @ invert(h) @ Y, mm, deg) for h in hand])
                for k in rng.choice(31, round(frac * 31), replace=False):
                    cam[k] = perturb(rng, cam[k], 40.0, 8.0)
                est = {"ours": hand_eye(hand, cam).hand_T_cam}
                for name, m in METHODS.items():
                    R, t = cv2.calibrateHandEye(
                        [h[:3, :3] for h in hand],
                        [h[:3, 3] for h in hand],
                        [c[:3, :3] for c in cam],
                        [c[:3, 3] for c in cam],
                        method=m,
                    )
                    E = np.eye(4)
                    E[:3, :3], E[:3, 3] = R, t.ravel()
                    est[name] = E
                for k, E in est.items():
                    d, a = transform_error(E, X)
                    errs[k].append((np.degrees(a), d * 1e3))
            cells = [f"{np.median([e[0] for e in v]):.3f} / {np.median([e[1] for e in v]):.2f}" for v in errs.values()]
            print(f"| {mm}, {deg} | {int(frac * 100)} % | " + " | ".join(cells) + " |")


def bench_registration(trials: int) -> None:
    print(
        "\n### Scene registration (wire-chaser markers, 10 frames pooled, 960x540; "
        "median rotation deg / translation mm)\n"
    )
    task = load_task("wire-chaser")
    cam = CameraModel(960, 540, [[726, 0, 481], [0, 725, 268], [0, 0, 1]], [-0.3, 0.11, 0.0004, -0.0003, 0])
    obj = task.marker_corners_s()
    ids = task.marker_ids
    print("| corner noise (px) | outliers | ours (MAGSAC + LM + checks) | OpenCV iterative | OpenCV SQPnP |")
    print("|---|---|---|---|---|")
    for noise in (0.2, 0.5, 1.0):
        for frac in OUTLIERS:
            errs = {"ours": [], "iterative": [], "sqpnp": []}
            for trial in range(trials):
                rng = np.random.default_rng([trial, int(frac * 100), int(noise * 10), 5])
                c_T_s = np.eye(4)
                c_T_s[:3, :3] = Rotation.from_euler(
                    "xyz", [180 + 50 + rng.normal(0, 5), rng.normal(0, 8), rng.normal(0, 10)], degrees=True
                ).as_matrix()
                c_T_s[:3, 3] = [rng.normal(0, 0.005), rng.normal(0, 0.005), 0.13]
                uv = cam.project_from(c_T_s, obj)
                dets, all_obj, all_img = [], [], []
                for _ in range(10):
                    img = uv + rng.normal(0, noise, uv.shape)
                    bad = rng.random(len(img)) < frac
                    img[bad] += rng.uniform(15, 40, (bad.sum(), 2)) * rng.choice([-1, 1], (bad.sum(), 2))
                    dets.append(Detection(np.array(ids), img.reshape(-1, 4, 2)))
                    all_obj.append(obj)
                    all_img.append(img)
                pts_s, pts_px = np.concatenate(all_obj), np.concatenate(all_img)
                try:
                    ours = register_scene(dets, task, cam, max_frame_rms_px=60.0).c_T_s
                except RegistrationError:
                    ours = None
                est = {"ours": ours}
                for name, flag in (("iterative", cv2.SOLVEPNP_ITERATIVE), ("sqpnp", cv2.SOLVEPNP_SQPNP)):
                    _ok, r, t = cv2.solvePnP(pts_s, pts_px, cam.K, cam.D, flags=flag)
                    E = np.eye(4)
                    E[:3, :3], E[:3, 3] = cv2.Rodrigues(r)[0], t.ravel()
                    est[name] = E
                for k, E in est.items():
                    if E is None:
                        errs[k].append((np.inf, np.inf))
                    else:
                        d, a = transform_error(E, c_T_s)
                        errs[k].append((np.degrees(a), d * 1e3))
            cells = [f"{np.median([e[0] for e in v]):.3f} / {np.median([e[1] for e in v]):.3f}" for v in errs.values()]
            print(f"| {noise} | {int(frac * 100)} % | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=5)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    bench_hand_eye(args.trials)
    bench_registration(args.trials)


if __name__ == "__main__":
    main()
