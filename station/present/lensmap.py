"""Where the lens is known and where it is not: the expected error over the image, as a map a
person reads at a glance, and the advice that follows (which part of the image wants more
board views).

The error is the session lens's (:mod:`station.app.selfcal`), 1 sigma, mm on the robot
marker's plane, from the bundle adjustment's covariance or the bootstrap's spread where that is
larger, of the *displacement* from a reference point (the middle of the robot's rests) to each
pixel: what a run between the two inherits. The absolute error of a pose has a further part
that is the same everywhere (the floor frame's tape, the camera's tilt against its lateral
position, which parallax between the floor and the marker's plane turns into a shift): it moves
every pose alike, cancels in a run's x_e and y_e, and board views cannot reduce it; it is
stated beside the map, not drawn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from station.app.selfcal import SessionLens
from station.core.bundle import spread_of_displacement_mm
from station.core.segment import RestPose
from station.io.atomic import output_folder, replacing
from station.io.config import StationConfig
from station.vision.lens import REGIONS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LensMap:
    """σ(u, v) on a grid of pixels (nan where the lens has no ray), and the ninths of the image
    the robot's working area (the hull of its rests and the floor markers) reaches, worst first,
    with the largest σ of the working area in each."""

    u_px: Array                  # (nu,)
    v_px: Array                  # (nv,)
    sigma_mm: Array              # (nv, nu): of the displacement from reference_px
    reference_px: Array          # (2,)
    height_mm: float
    working_sigma_mm: float      # absolute, the worst over the robot's rests
    worst: tuple[tuple[str, float], ...]
    width_px: int
    height_px: int
    working_area: NDArray[np.bool_]   # (nv, nu): the grid points inside the working area

    def advice(self, limit_mm: float) -> str:
        """One sentence: where board views would help, or that none are needed."""
        weak = [(name, s) for name, s in self.worst if s > limit_mm / 2]
        if not weak:
            return (f"the lens is known to {max((s for _, s in self.worst), default=0.0):.2f} mm or better "
                    f"over the robot's working area (at {self.height_mm:g} mm): no more board views needed")
        where = ", ".join(f"{name} ({s:.2f} mm)" for name, s in weak[:4])
        return (f"board views would help most at the image's {where}: hold the board there, tilted, "
                "and calibrate-camera again")


def lens_map(lens: SessionLens, height_mm: float, area_px: Array, reference_px: Array, *,
             cells: int = 48) -> LensMap | None:
    """The map over the whole image, of displacements from ``reference_px``; ``area_px`` (N, 2):
    pixels of the robot's working area (its rests, the floor markers), which decide the ninths
    named. None when the lens was not refined (nothing is known of its uncertainty)."""
    if lens.bundle is None:
        return None
    k = lens.camera.intrinsics
    step = max(k.width_px, k.height_px) / cells
    u = np.arange(step / 2, k.width_px, step)
    v = np.arange(step / 2, k.height_px, step)
    uu, vv = np.meshgrid(u, v)
    px = np.column_stack([uu.ravel(), vv.ravel()])
    ref = np.broadcast_to(np.asarray(reference_px, dtype=np.float64).reshape(1, 2), px.shape)
    with np.errstate(all="ignore"):
        sigma = lens.bundle.displacement_sigma_mm(ref, px, height_mm)
        if lens.replicas:
            sigma = np.fmax(sigma, spread_of_displacement_mm(lens.replicas, lens.camera, ref, px, height_mm))
        # A pixel whose ray leaves the image again (beyond a fold) or maps absurdly far has no
        # meaningful mapping: shown blank rather than as a huge error.
        plane = lens.camera.pixels_to_plane(px, height_mm)
    sane = np.all(np.isfinite(plane), axis=1) & (np.linalg.norm(lens.camera.project(
        np.column_stack([plane, np.full(len(plane), height_mm)])) - px, axis=1) < 1.0)
    sigma = np.where(sane, sigma, np.nan).reshape(uu.shape)
    inside = _within_hull(np.asarray(area_px, dtype=np.float64).reshape(-1, 2), px).reshape(uu.shape)
    worst = []
    for j in range(3):
        for i in range(3):
            cell = inside & (vv >= j * k.height_px / 3) & (vv < (j + 1) * k.height_px / 3) & (
                uu >= i * k.width_px / 3) & (uu < (i + 1) * k.width_px / 3)
            values = sigma[cell]
            if np.isfinite(values).any():
                worst.append((REGIONS[j][i], float(np.nanmax(values))))
    worst.sort(key=lambda w: -w[1])
    return LensMap(u, v, sigma, np.asarray(reference_px, dtype=np.float64).reshape(2), height_mm,
                   lens.working_sigma_mm, tuple(worst), k.width_px, k.height_px, inside)


def _within_hull(area: Array, px: Array) -> NDArray[np.bool_]:
    """Which pixels lie in the convex hull of ``area`` (the working area: where the robot and
    the floor markers are); all of them when the area is too small or too thin to have a hull."""
    if area.shape[0] < 3:
        return np.ones(px.shape[0], dtype=bool)
    hull = cv2.convexHull(np.asarray(area, dtype=np.float32)).reshape(-1, 2).astype(np.float64)
    edges = np.roll(hull, -1, axis=0) - hull
    twice_area = float(np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1]))
    if len(hull) < 3 or abs(twice_area) < 1.0:   # collinear: a line of rests and no floor markers
        return np.ones(px.shape[0], dtype=bool)
    rel = px[:, None, :] - hull[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]   # (N, edges)
    # Inside: on the inner side of every edge, whichever way the hull turns (and on the edge).
    return np.asarray(np.all(cross * math.copysign(1.0, twice_area) >= -1e-9, axis=1))


def lens_map_figure(m: LensMap, rests_px: Array, floor_px: Array, *, title: str, limit_mm: float) -> Figure:
    """The map as a heat image with contours in mm, the rests and floor markers on it, the
    ninths of the image drawn, and the advice written under it."""
    from matplotlib.figure import Figure  # only for a map drawn: it takes a third of a second to load

    fig = Figure(figsize=(8.0, 6.4 * m.height_px / m.width_px + 2.0), dpi=110)
    ax = fig.subplots()
    finite = m.sigma_mm[np.isfinite(m.sigma_mm)]
    # The colours resolve the working area (the image's far corners, where nobody measures, can
    # be tens of mm and would wash the rest out): beyond the scale they saturate.
    work = m.sigma_mm[m.working_area & np.isfinite(m.sigma_mm)]
    top = max(float(np.max(work)) if work.size else 1.0, limit_mm, 0.1) * 1.5
    image = ax.imshow(m.sigma_mm, extent=(0, m.width_px, m.height_px, 0), cmap="magma_r", vmin=0.0, vmax=top,
                      interpolation="bilinear")
    levels = [x for x in (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0) if x < top]
    if levels and finite.size:
        cs = ax.contour(m.u_px, m.v_px, m.sigma_mm, levels=levels, colors="white", linewidths=0.7, alpha=0.8)
        ax.clabel(cs, fmt="%.2g mm", fontsize=7)
    for x in (m.width_px / 3, 2 * m.width_px / 3):
        ax.axvline(x, color="0.6", lw=0.6, ls=":")
    for y in (m.height_px / 3, 2 * m.height_px / 3):
        ax.axhline(y, color="0.6", lw=0.6, ls=":")
    floor = np.asarray(floor_px).reshape(-1, 2)
    rests = np.asarray(rests_px).reshape(-1, 2)
    if floor.size:
        ax.plot(floor[:, 0], floor[:, 1], "s", ms=6, mfc="none", mec="#1f5fa8", mew=1.5,
                label="floor markers")
    if rests.size:
        ax.plot(rests[:, 0], rests[:, 1], "o", ms=5, mfc="#2ecc71", mec="k", mew=0.6,
                label="the robot's rests")
    ax.set_xlim(0, m.width_px)
    ax.set_ylim(m.height_px, 0)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.plot(*m.reference_px, marker="+", ms=14, mew=2, color="#2ecc71", ls="none")
    ax.set_title(f"{title}: the lens's expected error (1 sigma) of a displacement from + to each pixel\n"
                 f"on the marker's plane ({m.height_mm:g} mm up); dashed: the working area\n"
                 f"(every pose also shares up to {m.working_sigma_mm:.2f} mm, which cancels in x_e and y_e)",
                 fontsize=9)
    if floor.size or rests.size:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, fontsize=8, frameon=False)
    ax.contour(m.u_px, m.v_px, m.working_area.astype(float), levels=[0.5], colors="#2ecc71", linewidths=1.2,
               linestyles="--")
    fig.colorbar(image, ax=ax, shrink=0.8, extend="max", label="mm (1 sigma)")
    fig.text(0.02, 0.015, m.advice(limit_mm), fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig


def write_lens_map(path: Path, m: LensMap, rests_px: Array, floor_px: Array, *, title: str,
                   limit_mm: float) -> Path:
    output_folder(path.parent)
    fig = lens_map_figure(m, rests_px, floor_px, title=title, limit_mm=limit_mm)
    with replacing(path) as tmp:
        fig.savefig(tmp)
    return path


def video_lens_map(lens: SessionLens | None, cfg: StationConfig,
                   rests: Sequence[RestPose]) -> VideoLensMap | None:
    """A measured video's map: the robot's rests and the floor markers as the refined camera
    sees them; None when the lens was not refined."""
    if lens is None or lens.bundle is None:
        return None
    h = cfg.robot_marker.height_mm
    cam = lens.camera
    rests_px = (cam.project(np.array([[r.x_mm, r.y_mm, h] for r in rests])) if rests else np.zeros((0, 2)))
    corners = cfg.floor_corners_mm()
    centres = [c.mean(axis=0) for c in corners.values()]
    floor_px = cam.project(np.array(centres)) if centres else np.zeros((0, 2))
    area = np.concatenate([rests_px, floor_px])
    reference = np.median(rests_px, axis=0) if len(rests_px) else np.median(area, axis=0)
    m = lens_map(lens, h, area, reference)
    return None if m is None else VideoLensMap(m, rests_px, floor_px, cfg.lens.max_sigma_mm)


@dataclass(frozen=True, eq=False)
class VideoLensMap:
    """A video's lens map with what is drawn on it, and the limit its advice is measured against."""

    map: LensMap
    rests_px: Array
    floor_px: Array
    limit_mm: float

    @property
    def advice(self) -> str:
        return self.map.advice(self.limit_mm)

    def write(self, path: Path, title: str) -> Path:
        return write_lens_map(path, self.map, self.rests_px, self.floor_px, title=title,
                              limit_mm=self.limit_mm)
