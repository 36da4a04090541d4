"""ArUco detection on OpenCV's tutorial photos: ids exact and corners within 1 px of the gold values."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dvstear.registration.aruco import MarkerDetector, RegistrationError, load_dictionary
from tests.conftest import shared_data


def _gold():
    root = shared_data("real", "opencv_contrib_aruco")
    return root, json.loads((root / "gold_marker_corners.json").read_text())


@pytest.mark.parametrize(
    "image", ["singlemarkersoriginal.jpg", "choriginal.jpg", "chocclusion_original.jpg", "gboriginal.jpg"]
)
def test_gold_marker_corners(image):
    root, gold = _gold()
    g = gold[image]
    dictionary = load_dictionary(g["dict"] if g["dict"].startswith("DICT_") else root / g["dict"])
    # the gold values were made with OpenCV's default parameters (no corner refinement)
    found = MarkerDetector(dictionary, refine=False).detect(cv2.imread(str(root / image))).as_dict()
    assert sorted(found) == sorted(g["ids"])
    for mid, corners in zip(g["ids"], g["c"], strict=True):
        assert np.abs(found[mid] - np.array(corners, dtype=float).reshape(4, 2)).max() <= 1.0


def test_dictionary_errors(tmp_path):
    with pytest.raises(RegistrationError, match="unknown ArUco dictionary"):
        load_dictionary("DICT_9X9_1")
    bad = tmp_path / "d.yml"
    bad.write_text("%YAML:1.0\nfoo: 1\n")
    with pytest.raises(RegistrationError, match="not an ArUco dictionary"):
        load_dictionary(bad)
