"""ArUco marker detection (OpenCV >= 4.7 ``ArucoDetector``), dictionaries by name or file."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.errors import DvstearError

__all__ = ["Detection", "MarkerDetector", "RegistrationError", "load_dictionary"]


class RegistrationError(DvstearError):
    """Markers cannot be detected, or the evidence is too thin for a reliable pose."""


def load_dictionary(spec: str | os.PathLike[str]) -> cv2.aruco.Dictionary:
    """An OpenCV predefined dictionary (``DICT_4X4_50``...) or a custom one from a YAML file."""
    text = os.fspath(spec)
    if text.startswith("DICT_"):
        if not hasattr(cv2.aruco, text):
            raise RegistrationError(f"unknown ArUco dictionary {text}")
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, text))
    path = Path(text)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise RegistrationError(f"{path}: cannot read an ArUco dictionary")
        dictionary = cv2.aruco.Dictionary()
        if not dictionary.readDictionary(fs.root()):
            raise RegistrationError(f"{path}: not an ArUco dictionary file (nmarkers, markersize, marker_N)")
        return dictionary
    finally:
        fs.release()


@dataclass(frozen=True)
class Detection:
    """Markers found in one image: ids (N,) and corners (N, 4, 2) in OpenCV order (TL, TR, BR, BL), px."""

    ids: NDArray[np.int64]
    corners: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.ids.size)

    def as_dict(self) -> dict[int, NDArray[np.float64]]:
        return {int(i): c for i, c in zip(self.ids, self.corners, strict=True)}


class MarkerDetector:
    """Detects markers of one dictionary; ``refine`` adds sub-pixel corner refinement."""

    def __init__(
        self,
        dictionary: cv2.aruco.Dictionary | str,
        refine: bool = True,
        parameters: cv2.aruco.DetectorParameters | None = None,
    ) -> None:
        self.dictionary = load_dictionary(dictionary) if isinstance(dictionary, str) else dictionary
        params = parameters or cv2.aruco.DetectorParameters()
        if refine and parameters is None:
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self.dictionary, params)

    def detect(self, image: NDArray[np.uint8]) -> Detection:
        """Detect in an RGB or grey image."""
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return Detection(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 2)))
        return Detection(ids.ravel().astype(np.int64), np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2))
