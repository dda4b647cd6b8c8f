"""Lens-aware refinement of a square marker's corners from its four edges.

OpenCV refines corners in the distorted image, where a wide lens bends a marker's straight
edges into arcs, and its SUBPIX/contour methods carry a bias of 0.1 to 0.5 px (DESIGN §3,
measured on rendered frames). Here each edge is located at sub-pixel precision where it
crosses the mid-level between the black border and the white quiet zone, the edge points are
undistorted, a straight line is fitted to each side in the ideal (pinhole) image, and the
corners are the lines' intersections, distorted back to pixels. The mid-level crossing of a
step blurred by any symmetric point-spread function sits on the true edge, so a symmetric
blur does not shrink the square.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from station.geometry.camera import Intrinsics

Array = NDArray[np.float64]


def _bilinear(img: NDArray[np.uint8], x: Array, y: Array) -> Array:
    h, w = img.shape
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return np.asarray(a * (1 - fy) + b * fy, dtype=np.float64)


def _fit_line(p: Array) -> tuple[Array, Array]:
    """Total-least-squares line through points (N, 2): (point, unit direction)."""
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c)
    return c, vt[0]


def _intersect(l1: tuple[Array, Array], l2: tuple[Array, Array]) -> Array | None:
    (p, r), (q, s) = l1, l2
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-9:
        return None
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
    return np.asarray(p + t * r)


def refine_marker_corners(
    gray: NDArray[np.uint8], corners_px: Array, intrinsics: Intrinsics, *,
    samples_per_side: int = 24, search_px: float = 2.5, quiet_zone_px: float | None = None,
    min_contrast: float = 20.0,
) -> Array | None:
    """Refined (4, 2) corners, or None when an edge cannot be located (occlusion, blur)."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    centre = c.mean(axis=0)
    side_px = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
    if side_px < 8:
        return None
    # Scan a little more than half a border cell inwards and outwards (cells are side/6 or less).
    reach_in = min(search_px, 0.4 * side_px / 6.0 + 1.0)
    # Outwards the white quiet zone may be thin with a dark plate beyond: stay inside it.
    reach_out = reach_in if quiet_zone_px is None else min(reach_in, max(quiet_zone_px - 0.8, 1.2))
    offsets = np.linspace(-reach_in, reach_out, int(np.ceil((reach_in + reach_out) * 8)) + 1)
    ts = np.linspace(0.12, 0.88, samples_per_side)
    lines = []
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        along = b - a
        normal = np.array([along[1], -along[0]]) / np.linalg.norm(along)
        if normal @ (a + b - 2 * centre) < 0:  # make it point outwards
            normal = -normal
        pts = a[None, :] + ts[:, None] * along[None, :]
        xs = pts[:, None, 0] + offsets[None, :] * normal[0]
        ys = pts[:, None, 1] + offsets[None, :] * normal[1]
        prof = _bilinear(gray, xs, ys)  # (samples, offsets): dark inside -> bright outside
        lo, hi = prof[:, :3].mean(axis=1), prof[:, -3:].mean(axis=1)
        contrast = hi - lo
        ok = contrast >= min_contrast  # no step here: occluded or washed out
        if np.count_nonzero(ok) < samples_per_side // 2:
            return None
        # Area estimator: the edge sits where a sharp step of the same area would. Pixel
        # integration and any blur preserve area, so this holds for box-filtered and blurred
        # edges alike; a mid-level crossing read off interpolated pixels is off by up to
        # ~0.08 px depending on the edge's sub-pixel phase.
        norm = (prof[ok] - lo[ok, None]) / contrast[ok, None]
        dark = 1.0 - norm
        area = np.sum(0.5 * (dark[:, 1:] + dark[:, :-1]) * np.diff(offsets)[None, :], axis=1)
        s = offsets[0] + area
        edge = pts[ok] + s[:, None] * normal[None, :]
        if len(edge) < samples_per_side // 2:
            return None
        ideal = intrinsics.undistort(np.asarray(edge))
        lines.append(_fit_line(ideal))
    out = []
    for i in range(4):
        p = _intersect(lines[(i - 1) % 4], lines[i])
        if p is None:
            return None
        out.append(p)
    refined = intrinsics.normalized_to_pixels(np.asarray(out))
    if np.max(np.linalg.norm(refined - c, axis=1)) > 0.25 * side_px:
        return None  # a wild fit is worse than the detector's own corners
    return refined
