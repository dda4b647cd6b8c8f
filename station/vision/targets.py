"""The printed targets as OpenCV sees them: its dictionaries, a marker's cells, a ChArUco board.

The targets themselves are values in :mod:`station.core.targets`. Bit patterns come from
OpenCV's predefined dictionaries, so what the renderer draws is exactly what the detector
decodes.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.targets import CharucoSpec

DICTIONARIES: dict[str, int] = {
    name: getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_") and name.upper() == name
}


@cache
def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined ArUco dictionary ``name`` (a ``DICT_*`` name); KeyError when unknown."""
    if name not in DICTIONARIES:
        raise KeyError(name)
    return cv2.aruco.getPredefinedDictionary(DICTIONARIES[name])


@cache
def marker_cells(dictionary: str, marker_id: int) -> NDArray[np.bool_]:
    """The marker's cells including its one-cell black border; True is white.

    Row 0 is the marker's top edge (OpenCV corners 0 -> 1), column 0 its left edge.
    """
    d = get_dictionary(dictionary)
    n = int(d.markerSize) + 2
    img = d.generateImageMarker(marker_id, n, borderBits=1)
    cells = np.asarray(img) > 127
    cells.setflags(write=False)
    return cells


def charuco_board(spec: CharucoSpec) -> cv2.aruco.CharucoBoard:
    """OpenCV's board of ``spec``, in millimetres."""
    b = cv2.aruco.CharucoBoard(
        (spec.squares_x, spec.squares_y), spec.square_mm, spec.marker_mm,
        get_dictionary(spec.dictionary),
    )  # fmt: skip
    b.setLegacyPattern(spec.legacy_pattern)
    return b
