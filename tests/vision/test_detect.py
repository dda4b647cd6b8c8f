"""ArUco detection: ids and corners on a drawn marker, in a window, and nothing where nothing is."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from station.core.targets import CornerRefinement
from station.vision.detect import MarkerDetector
from station.vision.targets import get_dictionary

SIDE_PX, X0, Y0 = 120, 200, 150


def _image(marker_id: int = 7) -> np.ndarray:
    """A white 640x480 image with one DICT_4X4_50 marker, its corners at known pixels."""
    img = np.full((480, 640), 255, np.uint8)
    marker = get_dictionary("DICT_4X4_50").generateImageMarker(marker_id, SIDE_PX)
    img[Y0:Y0 + SIDE_PX, X0:X0 + SIDE_PX] = marker
    return cv2.GaussianBlur(img, (3, 3), 0.6)


# The pixel-edge convention: a marker filling pixels X0..X0+SIDE-1 has its outline at X0-0.5.
CORNERS = np.array([[X0, Y0], [X0 + SIDE_PX, Y0], [X0 + SIDE_PX, Y0 + SIDE_PX], [X0, Y0 + SIDE_PX]]) - 0.5


@pytest.mark.parametrize("refinement", list(CornerRefinement))
def test_a_drawn_marker_is_found_with_its_corners_in_opencv_order(refinement: CornerRefinement) -> None:
    found = MarkerDetector("DICT_4X4_50", refinement).detect(_image())
    assert found.ids.tolist() == [7]
    corners = found.get(7)
    assert corners is not None and corners.shape == (4, 2)
    assert np.abs(corners - CORNERS).max() < 1.0, corners


def test_a_window_reports_corners_in_full_image_pixels() -> None:
    img = _image()
    x0, y0 = X0 - 40, Y0 - 30
    window = img[y0:y0 + SIDE_PX + 70, x0:x0 + SIDE_PX + 90]
    whole = MarkerDetector("DICT_4X4_50").detect(img).get(7)
    part = MarkerDetector("DICT_4X4_50").tuned_for(SIDE_PX).detect(window, (x0, y0)).get(7)
    assert whole is not None and part is not None
    assert np.abs(part - whole).max() < 0.05


def test_nothing_and_other_dictionaries_find_nothing() -> None:
    blank = np.full((240, 320), 200, np.uint8)
    assert MarkerDetector("DICT_4X4_50").detect(blank).ids.size == 0
    assert MarkerDetector("DICT_4X4_50").detect(blank).get(7) is None
    assert 7 not in MarkerDetector("DICT_6X6_250").detect(_image()).as_dict()


def test_a_dim_image_is_stretched_and_a_well_lit_one_left_alone() -> None:
    from station.vision.detect import stretched

    bright = _image()
    assert stretched(bright) is bright
    dim = (bright // 28 + 40).astype(np.uint8)            # white 49, black 40: ArUco alone sees nothing
    assert cv2.aruco.ArucoDetector(get_dictionary("DICT_4X4_50")).detectMarkers(dim)[1] is None
    s = stretched(dim)
    assert s.min() == 0 and s.max() == 255
    corners = MarkerDetector("DICT_4X4_50").detect(dim).get(7)
    assert corners is not None and np.abs(corners - CORNERS).max() < 1.0
    flat = np.full((64, 64), 90, np.uint8)                # nothing to stretch: left as it is
    assert stretched(flat) is flat
