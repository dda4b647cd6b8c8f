"""ArUco marker detection (the one place besides the renderer and calibration that uses cv2).

Returns plain arrays: corners in OpenCV's order (0 top-left, 1 top-right, 2 bottom-right,
3 bottom-left of the printed marker), pixels, float64.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.targets import CornerRefinement
from station.vision.targets import get_dictionary

_REFINE = {
    CornerRefinement.CONTOUR: cv2.aruco.CORNER_REFINE_CONTOUR,
    CornerRefinement.SUBPIX: cv2.aruco.CORNER_REFINE_SUBPIX,
    CornerRefinement.APRILTAG: cv2.aruco.CORNER_REFINE_APRILTAG,
    CornerRefinement.NONE: cv2.aruco.CORNER_REFINE_NONE,
}


@dataclass(frozen=True, eq=False)
class Detections:
    """The markers found in one image: ``ids`` (N,), ``corners_px`` (N, 4, 2) in OpenCV's order."""

    ids: NDArray[np.int64]                # (N,)
    corners_px: NDArray[np.float64]       # (N, 4, 2)

    def get(self, marker_id: int) -> NDArray[np.float64] | None:
        """Corners (4, 2) px of ``marker_id``, or None when it was not found."""
        hit = np.flatnonzero(self.ids == marker_id)
        return self.corners_px[hit[0]] if hit.size else None

    def as_dict(self) -> dict[int, NDArray[np.float64]]:
        """Marker id -> corners (4, 2) px."""
        return {int(i): c for i, c in zip(self.ids, self.corners_px, strict=True)}


# ArUco's thresholds are grey levels made for images that use most of the 8-bit range (a local
# threshold 7 levels below the mean, cells whose levels spread by at least 5): an image whose
# levels span less than half of it is stretched before detection.
LOW_CONTRAST_LEVELS = 128


def window_round(points_px: NDArray[np.float64], margin_px: float,
                 shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """The box round ``points_px`` (N, 2) with ``margin_px`` to spare on every side, clipped to an
    image of ``shape``: x0, y0, x1, y1, for a detection in ``gray[y0:y1, x0:x1]``."""
    lo, hi = points_px.min(axis=0) - margin_px, points_px.max(axis=0) + margin_px
    h, w = shape[:2]
    return max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]) + 1, w), min(int(hi[1]) + 1, h)


def stretched(gray: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``gray`` itself, or, when its levels (0.5 to 99.5 %) span less than
    ``LOW_CONTRAST_LEVELS``, mapped linearly onto 0-255. A linear map moves no edge: corners found
    in the stretched image are where they are in the original."""
    sample = gray[::4, ::4] if gray.size > 40_000 else gray
    # From the histogram (to the grey level): a tenth of a percentile's time, on every search.
    cdf = np.cumsum(cv2.calcHist([np.ascontiguousarray(sample)], [0], None, [256], [0, 256]).ravel())
    lo, hi = np.searchsorted(cdf, (0.005 * cdf[-1], 0.995 * cdf[-1]))
    if hi - lo >= LOW_CONTRAST_LEVELS or hi - lo < 1:
        return gray
    scale = 255.0 / float(hi - lo)
    return np.asarray(cv2.convertScaleAbs(gray, alpha=scale, beta=-scale * float(lo)), dtype=np.uint8)


class MarkerDetector:
    """Detects the markers of one dictionary in grey images."""

    def __init__(self, dictionary: str, refinement: CornerRefinement = CornerRefinement.CONTOUR,
                 *, threshold_window_px: int | None = None) -> None:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = _REFINE[refinement]
        if threshold_window_px is not None:
            # One adaptive-threshold pass at a window that suits the marker's cells, instead of
            # OpenCV's three (3, 13, 23 px): for a marker whose size in pixels is known.
            w = max(3, threshold_window_px | 1)
            params.adaptiveThreshWinSizeMin = w
            params.adaptiveThreshWinSizeMax = w
        self.dictionary = dictionary
        self.refinement = refinement
        self._detector = cv2.aruco.ArucoDetector(get_dictionary(dictionary), params)

    def tuned_for(self, marker_px: float) -> MarkerDetector:
        """A detector for windows round a marker of about ``marker_px`` pixels a side."""
        cells = get_dictionary(self.dictionary).markerSize + 2
        return MarkerDetector(self.dictionary, self.refinement,
                              threshold_window_px=round(2.5 * marker_px / cells))

    def detect(self, gray: NDArray[np.uint8], offset_px: tuple[int, int] = (0, 0)) -> Detections:
        """Detect in ``gray``; ``offset_px`` (x, y) is added to corners found in a crop. A dark or
        washed-out image is stretched to the full grey range first (:func:`stretched`)."""
        corners, ids, _ = self._detector.detectMarkers(stretched(gray))
        if ids is None or len(ids) == 0:
            return Detections(np.zeros(0, np.int64), np.zeros((0, 4, 2)))
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
        c += np.asarray(offset_px, dtype=np.float64)
        return Detections(np.asarray(ids, dtype=np.int64).ravel(), c)


# One dictionary of each family OpenCV knows: the 50, 100 and 250 of a family are the first
# markers of its 1000, so looking in the largest finds them all.
FAMILIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
            "DICT_APRILTAG_16H5", "DICT_APRILTAG_25H9", "DICT_APRILTAG_36H10", "DICT_APRILTAG_36H11",
            "DICT_ARUCO_MIP_36H12")


def family_of(dictionary: str) -> str:
    """The dictionary of :data:`FAMILIES` that holds ``dictionary``'s markers (itself if none)."""
    head, _, size = dictionary.rpartition("_")
    return f"{head}_1000" if size in ("50", "100", "250") else dictionary


def markers_in_view(frames: Sequence[NDArray[np.uint8]], *, dictionaries: Sequence[str] = FAMILIES,
                    min_frames: int = 2) -> dict[str, dict[int, int]]:
    """Every marker of every dictionary family in ``frames``: family -> {id: frames it was in}, the
    ids found in at least ``min_frames`` of them (a chance pattern of the floor or the robot's
    body reads as a small dictionary's marker in one frame, rarely in two)."""
    found: dict[str, dict[int, int]] = {}
    detectors = [MarkerDetector(name) for name in dictionaries]
    for gray in frames:
        for det in detectors:
            for marker_id in set(det.detect(gray).ids.tolist()):
                counts = found.setdefault(det.dictionary, {})
                counts[marker_id] = counts.get(marker_id, 0) + 1
    return {name: {k: n for k, n in sorted(ids.items()) if n >= min_frames}
            for name, ids in found.items() if any(n >= min_frames for n in ids.values())}
