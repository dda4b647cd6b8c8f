"""Lens-aware refinement of a square marker's corners from its four edges.

OpenCV refines corners in the distorted image, where a wide lens bends a marker's straight
edges into arcs, and its SUBPIX/contour methods carry a bias of 0.1 to 0.5 px (docs/conventions.md,
"Corner refinement"; measured on rendered frames). Here each edge is located at sub-pixel precision where it
crosses the mid-level between the black border and the white quiet zone, the edge points are
undistorted, a straight line is fitted to each side in the ideal (pinhole) image, and the
corners are the lines' intersections, distorted back to pixels. The mid-level crossing of a
step blurred by any symmetric point-spread function sits on the true edge, so a symmetric
blur does not shrink the square.

Two implementations compute the same numbers: a C kernel (``_edges.c``, built at install where
a C compiler is found) and numpy (:func:`refine_marker_corners_numpy`, the reference the
kernel is tested against, and what runs without it). The kernel exists for speed alone: it
runs on every frame beside a decoder that keeps the cores busy, and the numpy version's
hundred small array calls cost more in Python overhead than the arithmetic. ``KERNEL`` says
which one this process uses.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from station.core.camera import Intrinsics

try:
    from station.vision import _edges
except ImportError:   # built without a C compiler: the numpy version below does the same work
    _edges = None  # type: ignore[assignment]

Array = NDArray[np.float64]
KERNEL = "C" if _edges is not None else "numpy"
# Raised whenever the same image and start give other corners: cached detections
# (:func:`station.app.steps.cache_file`) made by an earlier revision are not reused.
REVISION = 2
# How a robot marker's profiles are cut where its quiet zone is thin: both are set by the blur a
# sharp lens, the sensor and H.264 leave, about 0.65 px (a Gaussian's sigma). The outermost
# samples keep three sigmas from the dark plate beyond the zone (its blur reaches that far), and
# a profile reaches at least 2.5 sigmas either way: cut shorter, its end samples lie on the
# edge's ramp, and the edge read is pulled toward where the search started (by twice the share
# of the step the ends miss: a quarter at 1 px, which a tracker following frame to frame turns
# into lag, and a session with a 6 mm zone lost four of its five runs). A 100 mm marker on a
# 12 mm zone foreshortened to 0.7, or on a 9 mm zone, blurred by 0.6 px, read 0.04 and 0.11 px a
# corner too small with the profiles cut only outwards, 0.8 px short of the plate; now 0.015 and
# 0.007 (tests/vision/test_refine.py).
PLATE_CLEARANCE_PX = 2.0
MIN_REACH_PX = 1.6
# A board's black squares are refined in pairs whose shrink cancels (a corner is the mean of its
# two squares'): there the profiles reach a border cell's length inwards and outwards only within
# the margin round the next marker, 0.8 px short of its border, at least 1.2 px. On rendered
# boards 1.6-2.1 m away their corners sat 0.045 px from the truth (RMS, 187 corners in ten
# views); at full length both ways 0.057 (144 agreed), cut symmetrically within the margin 0.066.
PAIRED_CLEARANCE_PX = 0.8
PAIRED_MIN_REACH_PX = 1.2
_NEXT = np.array([1, 2, 3, 0])
_PREV = np.array([3, 0, 1, 2])


def _bilinear(img: NDArray[np.uint8], x: Array, y: Array) -> Array:
    # Flat takes instead of 2-D fancy indexing: half the time, the same numbers.
    h, w = img.shape
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = x.astype(np.intp), y.astype(np.intp)   # non-negative after the clip: truncation is floor
    fx, fy = x - x0, y - y0
    i = y0 * w + x0
    flat = img.ravel()
    a, b = flat.take(i).astype(np.float64), flat.take(i + 1).astype(np.float64)
    c, d = flat.take(i + w).astype(np.float64), flat.take(i + w + 1).astype(np.float64)
    top = a + (b - a) * fx
    return np.asarray(top + (c + (d - c) * fx - top) * fy, dtype=np.float64)


@functools.lru_cache(maxsize=64)
def _grid(reach_in: float, reach_out: float, samples: int) -> tuple[Array, Array, Array]:
    """Offsets across an edge (6 a pixel), positions along it, half the offsets' steps.

    The same for most frames, so they are made once."""
    offsets = np.linspace(-reach_in, reach_out, int(np.ceil((reach_in + reach_out) * 6)) + 1)
    ts = np.linspace(0.12, 0.88, samples)
    half_steps = 0.5 * np.diff(offsets)
    for a in (offsets, ts, half_steps):
        a.flags.writeable = False
    return offsets, ts, half_steps


def _quiet_reach(length: Array, quiet_zone_sides: float) -> float:
    """How far an edge's profiles may reach outwards, px, and so inwards too: within the white
    quiet zone (``quiet_zone_sides``: its width over the marker's side) where the marker is most
    foreshortened (a side's zone is measured in the direction of its neighbours, which span the
    marker across it), :data:`PLATE_CLEARANCE_PX` short of the dark plate beyond it.

    Inwards and outwards alike: the area estimator is unbiased for a blurred step cut off at the
    same distance both sides (the levels at the two ends err alike), and one cut shorter outwards
    reads the edge inside the square. Where the zone is thinner than :data:`MIN_REACH_PX` and
    the clearance together, the plate's blur is let in (a 7 mm zone on a 100 mm marker 40 px
    across: 0.09 px a corner, 0.18 cut outwards only)."""
    across = 0.5 * (length[_PREV] + length[_NEXT])
    return max(quiet_zone_sides * float(across.min()) - PLATE_CLEARANCE_PX, MIN_REACH_PX)


def _fit_lines(p: Array) -> tuple[Array, Array]:
    """Total-least-squares lines through each of K point sets (K, N, 2): points and unit directions."""
    c = p.sum(axis=1) / p.shape[1]
    d = p - c[:, None, :]
    sxx, syy = np.sum(d[..., 0] ** 2, axis=1), np.sum(d[..., 1] ** 2, axis=1)
    sxy = np.sum(d[..., 0] * d[..., 1], axis=1)
    # Principal axis of the 2x2 scatter matrix, in closed form.
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    directions = np.empty((len(angle), 2))
    directions[:, 0], directions[:, 1] = np.cos(angle), np.sin(angle)
    return c, directions


# Below a step of this many grey levels an 8-bit, H.264-compressed edge is quantisation and noise.
_NOISE_FLOOR_LEVELS = 4.0


def refine_marker_corners(
    gray: NDArray[np.uint8], corners_px: Array, intrinsics: Intrinsics, *,
    samples_per_side: int = 16, search_px: float = 2.5, quiet_zone_sides: float | None = None,
    min_contrast: float = 20.0, passes: int = 1, paired: bool = False,
) -> Array | None:
    """Refined (4, 2) corners, or None when an edge cannot be located (occlusion, blur)."""
    found = refine_marker_corners_ideal(gray, corners_px, intrinsics, samples_per_side=samples_per_side,
                                        search_px=search_px, quiet_zone_sides=quiet_zone_sides,
                                        min_contrast=min_contrast, passes=passes, paired=paired)
    return None if found is None else found[0]


def refine_marker_corners_ideal(
    gray: NDArray[np.uint8], corners_px: Array, intrinsics: Intrinsics, *,
    samples_per_side: int = 16, search_px: float = 2.5, quiet_zone_sides: float | None = None,
    min_contrast: float = 20.0, passes: int = 1, paired: bool = False,
) -> tuple[Array, Array] | None:
    """Refined corners as (pixels (4, 2), ideal normalised coordinates (4, 2)), or None.

    ``passes``: refinements in a row, each from the corners of the one before. Each edge's
    profiles are sampled about the line between the start's corners, and on a blurred, noisy
    image a start a few tenths of a pixel off (a detector's corners) leaves a trace: starts
    0.8 px apart end 0.025-0.035 px apart after one pass, 0.001-0.002 px after two
    (tests/vision/test_refine.py). On rendered H.264 sessions the trace was mostly a shrink: the
    floor markers' median corners sat 0.015-0.022 px inside the truth after one pass from the
    detector's, 0.002-0.005 px after two. Corners followed from a frame's refined ones need only
    one pass. A later pass that fails keeps the one before.
    """
    settings = (samples_per_side, search_px, quiet_zone_sides, min_contrast, paired)
    found = _refine_once(gray, corners_px, intrinsics, *settings)
    for _ in range(passes - 1):
        if found is None:
            break
        found = _refine_once(gray, found[0], intrinsics, *settings) or found
    return found


def _refine_once(gray: NDArray[np.uint8], corners_px: Array, intrinsics: Intrinsics, samples_per_side: int,
                 search_px: float, quiet_zone_sides: float | None,
                 min_contrast: float, paired: bool) -> tuple[Array, Array] | None:
    if _edges is None or gray.ndim != 2 or gray.dtype != np.uint8 or gray.strides[1] != 1:
        return refine_marker_corners_numpy(gray, corners_px, intrinsics, samples_per_side=samples_per_side,
                                           search_px=search_px, quiet_zone_sides=quiet_zone_sides,
                                           min_contrast=min_contrast, paired=paired)
    out = np.empty(16)
    found = _edges.refine(gray, np.ascontiguousarray(corners_px, dtype=np.float64), _lens(intrinsics),
                          samples_per_side, search_px, -1.0 if quiet_zone_sides is None else quiet_zone_sides,
                          paired, min_contrast, out)
    return (out[:8].reshape(4, 2), out[8:].reshape(4, 2)) if found else None


@functools.lru_cache(maxsize=16)
def _lens(k: Intrinsics) -> bytes:
    """The kernel's view of a lens: fx, fy, cx, cy and the five distortion coefficients."""
    return np.array([k.fx, k.fy, k.cx, k.cy, *k.dist], dtype=np.float64).tobytes()


def refine_marker_corners_numpy(
    gray: NDArray[np.uint8], corners_px: Array, intrinsics: Intrinsics, *,
    samples_per_side: int = 16, search_px: float = 2.5, quiet_zone_sides: float | None = None,
    min_contrast: float = 20.0, paired: bool = False,
) -> tuple[Array, Array] | None:
    """:func:`refine_marker_corners_ideal` in numpy: the reference the C kernel is tested
    against, and what runs where it was not built."""
    # Sums over fixed counts instead of .mean(): numpy's mean costs microseconds per call in
    # Python overhead, and this runs for every frame.
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    centre = c.sum(axis=0) / 4.0
    nxt = c[_NEXT]
    along = nxt - c                                           # side i runs from corner i to i + 1
    length = np.hypot(along[:, 0], along[:, 1])
    side_px = float(length.sum()) / 4.0
    if side_px < 8:
        return None
    # Scan a little more than half a border cell inwards and outwards (cells are side/6 or less).
    reach_in = reach_out = min(search_px, 0.4 * side_px / 6.0 + 1.0)
    if quiet_zone_sides is not None and paired:
        reach_out = min(reach_in, max(quiet_zone_sides * side_px - PAIRED_CLEARANCE_PX, PAIRED_MIN_REACH_PX))
    elif quiet_zone_sides is not None:
        reach_in = reach_out = min(reach_in, _quiet_reach(length, quiet_zone_sides))
    offsets, ts, half_steps = _grid(reach_in, reach_out, samples_per_side)
    normal = along[:, ::-1] * (1.0, -1.0) / length[:, None]     # (dy, -dx) / length
    outward = np.einsum("ij,ij->i", normal, (c + nxt) / 2 - centre) < 0
    normal[outward] *= -1.0
    pts = c[:, None, :] + ts[None, :, None] * along[:, None, :]             # (4, S, 2)
    xs = pts[..., 0, None] + offsets * normal[:, None, None, 0]             # (4, S, O)
    ys = pts[..., 1, None] + offsets * normal[:, None, None, 1]
    prof = _bilinear(gray, xs, ys)  # dark inside -> bright outside
    lo, hi = prof[..., :3].sum(axis=-1) / 3.0, prof[..., -3:].sum(axis=-1) / 3.0
    contrast = hi - lo
    # No step here: occluded or washed out. In a dark image the whole marker has less contrast
    # than ``min_contrast``: then an edge counts when it has half the marker's usual step.
    floor = min(min_contrast, max(0.5 * float(np.median(contrast)), _NOISE_FLOOR_LEVELS))
    ok = contrast >= floor
    if np.any(ok.sum(axis=1) < samples_per_side // 2):
        return None
    # Area estimator: the edge sits where a sharp step of the same area would. Pixel
    # integration and any blur preserve area, so this holds for box-filtered and blurred
    # edges alike; a mid-level crossing read off interpolated pixels is off by up to
    # ~0.08 px depending on the edge's sub-pixel phase.
    dark = 1.0 - (prof - lo[..., None]) / np.where(ok, contrast, 1.0)[..., None]
    area = ((dark[..., 1:] + dark[..., :-1]) * half_steps).sum(axis=-1)   # trapezoid rule
    edge = pts + (offsets[0] + area)[..., None] * normal[:, None, :]        # (4, S, 2)
    ideal = intrinsics.undistort(edge.reshape(-1, 2)).reshape(4, samples_per_side, 2)
    # A side's unusable samples are replaced by the mean of its good ones: that changes neither
    # the centroid nor the scatter matrix, so the line is fitted to the good samples alone.
    good_mean = (ideal * ok[..., None]).sum(axis=1) / ok.sum(axis=1)[:, None]
    centres, dirs = _fit_lines(np.where(ok[..., None], ideal, good_mean[:, None, :]))
    # Corner i lies on sides i - 1 and i: intersect all four pairs of lines at once.
    p, r = centres[_PREV], dirs[_PREV]
    q, s = centres, dirs
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    if np.min(np.abs(denom)) < 1e-9:
        return None
    t = ((q[:, 0] - p[:, 0]) * s[:, 1] - (q[:, 1] - p[:, 1]) * s[:, 0]) / denom
    ideal_corners = p + t[:, None] * r
    refined = intrinsics.normalized_to_pixels(ideal_corners)
    moved = refined - c
    if np.max(np.hypot(moved[:, 0], moved[:, 1])) > 0.25 * side_px:
        return None  # a wild fit is worse than the detector's own corners
    return refined, ideal_corners
