"""A ChArUco board's corners located again from the edges of its black squares, with the lens.

OpenCV finds a board's inner corners as saddle points in a window of a few pixels
(``cornerSubPix``), which reads image noise and H.264's artefacts straight into the corner: on
rendered clips its corners sat 0.08 to 0.18 px (RMS) from the truth, and a lazy clip's handful
of holds carries that into the focal length and from there into every run's length. Each black
square's four sides are straight edges a square long, with white paper outside (the white
squares' margins round their markers); :func:`station.vision.refine.refine_marker_corners`
locates a side over most of its length and intersects the sides in the undistorted image. An
inner corner is the corner of two black squares (diagonally opposite), so it is the mean of
two such intersections, and whatever makes every black square look larger or smaller than it is
(ink spreading on the print, a camera's blooming whites: the real tutorial photos' squares
looked 0.15 px smaller on each side) moves the two the same distance in opposite directions and
cancels in the mean. The same rendered clips' corners then sat 0.03 to 0.06 px from the truth
(``tests/vision/test_boardcorners.py``).

The sides are straight only in the undistorted image, so this needs a lens and each view's
pose: the calibration from OpenCV's corners provides both, and is then run again on these
(:func:`station.vision.lens.calibrate_from_frames`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.camera import Intrinsics
from station.core.targets import CharucoSpec
from station.vision.refine import refine_marker_corners
from station.vision.targets import charuco_board

Array = NDArray[np.float64]

# Two squares' estimates of one corner farther apart than this, beyond what every corner of the
# view shows (squares printed larger or smaller), are not the same corner's (a finger over one
# square, a glare): the corner is left out rather than averaged.
MAX_DISAGREEMENT_PX = 0.5
# Below this many pixels a side the edge search cannot keep clear of the neighbouring markers.
MIN_SIDE_PX = 12.0


@dataclass(frozen=True)
class SquareLayout:
    """The board's black squares: their corners in the board's frame (K, 4, 3) mm, in order
    round the square, and each corner's ChArUco id (K, 4), -1 for a corner on the board's edge."""

    corners_mm: Array
    corner_ids: NDArray[np.int64]
    square_mm: float
    margin_mm: float   # white paper beyond a black square's side before the next marker
    n_corners: int     # inner corners, ids 0 .. n_corners - 1


@functools.lru_cache(maxsize=8)
def square_layout(spec: CharucoSpec) -> SquareLayout:
    """Which squares are black, read off OpenCV's own drawing of the board (its pattern differs
    between the legacy and the current layout, and with the number of rows)."""
    px = 100
    image = charuco_board(spec).generateImage((spec.squares_x * px, spec.squares_y * px), marginSize=0)
    inner = {(round(p[0] / spec.square_mm), round(p[1] / spec.square_mm)): k
             for k, p in enumerate(spec.corner_points_mm())}
    corners, ids = [], []
    for j in range(spec.squares_y):
        for i in range(spec.squares_x):
            if image[j * px + 1, i * px + 1] >= 128:   # a white square (it holds a marker)
                continue
            grid = ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1))
            corners.append([(a * spec.square_mm, b * spec.square_mm, 0.0) for a, b in grid])
            ids.append([inner.get(g, -1) for g in grid])
    return SquareLayout(np.array(corners, dtype=np.float64), np.array(ids, dtype=np.int64), spec.square_mm,
                        (spec.square_mm - spec.marker_mm) / 2.0, spec.n_corners)


def refine_board_corners(gray: NDArray[np.uint8], ids: NDArray[np.int64], intrinsics: Intrinsics,
                         rvec: Array, tvec: Array, layout: SquareLayout) -> tuple[NDArray[np.int64], Array]:
    """The corners ``ids`` of one view located from the black squares' edges: (ids (M,),
    corners (M, 2) px), M <= N, in the order of ``ids``, for the corners both their black
    squares located and agreed on. ``rvec``, ``tvec``: the board's pose in this view, with
    ``intrinsics`` (a first calibration's), to start each square's edge search from;
    ``layout``: the board's black squares (:func:`square_layout`)."""
    wanted = np.zeros(layout.n_corners, dtype=bool)
    wanted[ids] = True
    # Only squares with a corner the detector found: the others may be off the image or hidden.
    use = np.any(wanted[np.maximum(layout.corner_ids, 0)] & (layout.corner_ids >= 0), axis=1)
    if not np.any(use):
        return ids[:0], np.zeros((0, 2))
    squares = layout.corners_mm[use]
    projected, _ = cv2.projectPoints(squares.reshape(-1, 3), np.asarray(rvec, dtype=np.float64),
                                     np.asarray(tvec, dtype=np.float64), intrinsics.matrix,
                                     intrinsics.dist_array)
    starts = np.asarray(projected, dtype=np.float64).reshape(-1, 4, 2)
    h, w = gray.shape
    # Each corner's estimate from each square, and the direction from that square's centre.
    estimates: list[list[tuple[Array, Array]]] = [[] for _ in range(layout.n_corners)]
    for start, corner_ids in zip(starts, layout.corner_ids[use], strict=True):
        if np.any(start < 2) or np.any(start[:, 0] > w - 3) or np.any(start[:, 1] > h - 3):
            continue
        side_px = float(np.mean(np.linalg.norm(start - np.roll(start, -1, axis=0), axis=1)))
        if side_px < MIN_SIDE_PX:
            continue
        # A sample every two pixels of the 76 % of each side searched (the kernel's limit is 64).
        samples = int(np.clip(round(0.38 * side_px), 12, 64))
        # Paired: a corner is the mean of its two squares', whose shrink cancels in it, so the
        # profiles reach a cell's length inwards and outwards only within the margin round the
        # next marker (refine.PAIRED_CLEARANCE_PX).
        refined = refine_marker_corners(gray, start, intrinsics, samples_per_side=samples, passes=2,
                                        quiet_zone_sides=layout.margin_mm / layout.square_mm, paired=True)
        if refined is None:
            continue
        centre = refined.mean(axis=0)
        for k, c in zip(corner_ids, refined, strict=True):
            if k >= 0 and wanted[k]:
                out = c - centre
                estimates[k].append((c, out / np.linalg.norm(out)))
    # Only corners both squares located: one square's alone carries the print's growth or shrink.
    pairs = [(int(k), estimates[k]) for k in ids if len(estimates[k]) == 2]
    if not pairs:
        return ids[:0], np.zeros((0, 2))
    apart = np.array([a[0] - b[0] for _, (a, b) in pairs])            # first square's minus second's
    outward = np.array([a[1] for _, (a, b) in pairs])
    grown = float(np.median(np.einsum("ij,ij->i", apart, outward)))   # the view's common part
    agree = np.linalg.norm(apart - grown * outward, axis=1) <= MAX_DISAGREEMENT_PX
    means = np.array([(a[0] + b[0]) / 2.0 for _, (a, b) in pairs])
    return np.array([k for k, _ in pairs], dtype=np.int64)[agree], means[agree]
