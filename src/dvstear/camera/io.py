"""Camera calibration files: ROS ``camera_calibration`` YAML (read and write) and OpenCV YAML (read).

The ROS format is what ``camera_calibration``/``camera_info_manager`` and the dVRK's video stack use::

    image_width: 1920
    image_height: 1080
    camera_name: left
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

OpenCV's FileStorage YAML (``%YAML:1.0``, ``!!opencv-matrix``) is read with ``cv2.FileStorage``, under
the names OpenCV's samples write (``camera_matrix``/``distortion_coefficients``, ``K``/``D``, ``M1``/``D1``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dvstear.camera.model import CameraError, CameraModel
from dvstear.yamlfile import safe_load

__all__ = ["camera_to_ros_dict", "read_camera", "read_opencv_camera", "read_ros_camera", "write_ros_camera"]

PathLike = str | os.PathLike[str]


def _matrix(node: Any, where: str) -> np.ndarray:
    if not isinstance(node, dict) or "data" not in node:
        raise CameraError(f"{where}: expected a mapping with rows, cols and data")
    try:
        data = np.asarray(node["data"], dtype=np.float64).ravel()
        rows = int(node.get("rows", 1))
        cols = int(node.get("cols", data.size // max(rows, 1)))
    except (TypeError, ValueError) as exc:
        raise CameraError(f"{where}: not numbers ({exc})") from exc
    if data.size != rows * cols:
        raise CameraError(f"{where}: {data.size} values do not fill {rows}x{cols}")
    return data.reshape(rows, cols)


def camera_to_ros_dict(camera: CameraModel) -> dict[str, Any]:
    """The ROS camera_calibration YAML document of a camera."""
    model = "plumb_bob" if camera.D.size == 5 else "rational_polynomial" if camera.D.size == 8 else "plumb_bob"

    def m(arr: np.ndarray) -> dict[str, Any]:
        a = np.atleast_2d(arr)
        return {"rows": int(a.shape[0]), "cols": int(a.shape[1]), "data": [float(v) for v in a.ravel()]}

    return {
        "image_width": int(camera.width),
        "image_height": int(camera.height),
        "camera_name": camera.name,
        "camera_matrix": m(camera.K),
        "distortion_model": model,
        "distortion_coefficients": m(camera.D.reshape(1, -1)),
        "rectification_matrix": m(camera.R),
        "projection_matrix": m(camera.P if camera.P is not None else np.hstack([camera.K, np.zeros((3, 1))])),
    }


def write_ros_camera(path: PathLike, camera: CameraModel) -> Path:
    """Write ``left.yaml``-style ROS calibration; returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump(camera_to_ros_dict(camera), sort_keys=False, default_flow_style=None))
    return p


def read_ros_camera(path: PathLike) -> CameraModel:
    p = Path(path)
    try:
        doc = safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise CameraError(f"{p}: cannot read a ROS camera calibration ({exc})") from exc
    if not isinstance(doc, dict) or "camera_matrix" not in doc:
        raise CameraError(f"{p}: not a ROS camera_calibration file (no camera_matrix)")
    try:
        K = _matrix(doc["camera_matrix"], f"{p}: camera_matrix")
        no_distortion = {"rows": 1, "cols": 5, "data": [0.0] * 5}
        D = _matrix(doc.get("distortion_coefficients", no_distortion), f"{p}: distortion_coefficients")
        R = (
            _matrix(doc["rectification_matrix"], f"{p}: rectification_matrix")
            if "rectification_matrix" in doc
            else np.eye(3)
        )
        P = _matrix(doc["projection_matrix"], f"{p}: projection_matrix") if "projection_matrix" in doc else None
        if K.shape != (3, 3) or R.shape != (3, 3) or (P is not None and P.shape != (3, 4)):
            raise CameraError(f"{p}: camera_matrix and rectification_matrix must be 3x3, projection_matrix 3x4")
        return CameraModel(
            int(doc["image_width"]), int(doc["image_height"]), K, D.ravel(), R, P, str(doc.get("camera_name", p.stem))
        )
    except KeyError as exc:
        raise CameraError(f"{p}: missing {exc}") from exc


def read_opencv_camera(path: PathLike, prefix: str = "") -> CameraModel:
    """Read OpenCV FileStorage YAML/XML; ``prefix`` picks ``M1``/``D1`` style pairs (``"1"`` or ``"2"``)."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise CameraError(f"{p}: file not found")
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CameraError(f"{p}: OpenCV cannot read this file")
        names = [
            ("camera_matrix", "distortion_coefficients"),
            ("K", "D"),
            (f"M{prefix or 1}", f"D{prefix or 1}"),
            ("cameraMatrix", "distCoeffs"),
        ]
        for k_name, d_name in names:
            k_node = fs.getNode(k_name)
            if not k_node.empty():
                K = np.asarray(k_node.mat(), dtype=np.float64)
                d_node = fs.getNode(d_name)
                D = np.asarray(d_node.mat(), dtype=np.float64).ravel() if not d_node.empty() else np.zeros(5)
                w, h = fs.getNode("image_width"), fs.getNode("image_height")
                width = int(w.real()) if not w.empty() else round(2 * K[0, 2] + 1)
                height = int(h.real()) if not h.empty() else round(2 * K[1, 2] + 1)
                return CameraModel(width, height, K, D, name=p.stem)
        raise CameraError(f"{p}: no camera matrix found (looked for {', '.join(n for n, _ in names)})")
    finally:
        fs.release()


def read_camera(path: PathLike) -> CameraModel:
    """Read a ROS or OpenCV calibration file, deciding by its content."""
    p = Path(path)
    try:
        head = p.read_text(encoding="utf-8", errors="replace")[:200]
    except OSError as exc:
        raise CameraError(f"{p}: cannot read ({exc.strerror})") from exc
    if head.lstrip().startswith("%YAML") or p.suffix.lower() == ".xml" or "opencv-matrix" in head:
        return read_opencv_camera(p)
    return read_ros_camera(p)
