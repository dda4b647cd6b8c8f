"""The floor survey: the camera's pose in the floor frame from floor markers of known position.

All corners of all visible markers enter one PnP solve (SQPnP, then Levenberg-Marquardt) in
ideal normalised coordinates, undistorted exactly by our own lens model. Corners are the
median over the frames given, so a person walking past does not matter. A marker whose
surveyed position disagrees with the fit of the others by more than ``outlier_mm`` (a typo, a
marker bumped after the tape measure) is named and left out, never silently fitted.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera, Intrinsics, Pose
from station.errors import SurveyError
from station.vision.errors import ImageMismatchError

log = logging.getLogger(__name__)
Array = NDArray[np.float64]


@dataclass(frozen=True)
class MarkerResidual:
    """One floor marker's fit: frames seen, residual (mm on the floor, px), used or left out."""

    id: int
    used: bool                  # False: named as an outlier and left out of the fit
    residual_mm: float          # mean corner distance on the floor, detected vs surveyed
    residual_px: float          # mean corner distance in the image, projected vs detected
    frames: int                 # frames in which it was seen


@dataclass(frozen=True, eq=False)
class SurveyResult:
    """The camera's pose in the floor frame from the floor survey, with its residuals."""

    camera: Camera
    markers: tuple[MarkerResidual, ...]
    missing: tuple[int, ...]     # surveyed but never seen
    rms_mm: float                # over the corners of the markers used
    rms_px: float
    frames: int

    @property
    def outliers(self) -> tuple[int, ...]:
        return tuple(m.id for m in self.markers if not m.used)

    def report(self) -> dict[str, object]:
        """The survey's figures for the survey file and ``--json``."""
        return {
            "frames": self.frames, "rms_mm": round(self.rms_mm, 3), "rms_px": round(self.rms_px, 3),
            "camera_height_mm": round(float(self.camera.pose.center_mm[2]), 1),
            "mm_per_px_floor": round(self.camera.mm_per_px(0.0), 4),
            "outliers": list(self.outliers), "missing": list(self.missing),
            "markers": [{"id": m.id, "used": m.used, "residual_mm": round(m.residual_mm, 3),
                         "residual_px": round(m.residual_px, 3), "frames": m.frames}
                        for m in self.markers],
        }


def median_corners(detections: Iterable[Mapping[int, Array]], wanted: Iterable[int]) -> tuple[
        dict[int, Array], dict[int, int], int]:
    """Per marker id: the median (4, 2) corners over the frames that saw it, and the count."""
    wanted = set(wanted)
    stacks: dict[int, list[Array]] = {}
    n = 0
    for frame in detections:
        n += 1
        for mid, c in frame.items():
            if mid in wanted:
                stacks.setdefault(mid, []).append(np.asarray(c, dtype=np.float64).reshape(4, 2))
    med = {mid: np.median(np.stack(v), axis=0) for mid, v in stacks.items()}
    return med, {mid: len(v) for mid, v in stacks.items()}, n


def _solve(intrinsics: Intrinsics, world: Array, pixels: Array) -> Pose:
    ideal = intrinsics.undistort(pixels)
    eye, zero = np.eye(3), np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(world, ideal, eye, zero, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise SurveyError("the camera pose could not be solved from the floor markers")
    rvec, tvec = cv2.solvePnPRefineLM(world, ideal, eye, zero, rvec, tvec)
    pose = Pose.from_rvec_tvec(np.asarray(rvec, dtype=np.float64), np.asarray(tvec, dtype=np.float64))
    if pose.center_mm[2] <= 0:
        raise SurveyError("the solved camera sits below the floor: are the floor markers' positions "
                          "mirrored (x and y swapped) in the config? (a tape survey: is [floor] left a "
                          "marker on the +y side, counter-clockwise of x_toward seen from above?)")
    return pose


def _distances(camera: Camera, world: Array, pixels: Array) -> tuple[Array, Array]:
    """Each of a marker's corners, detected against surveyed: on the floor (mm, on the plane of
    its corners' own mean height: the floor's z, or where measured heights put the marker) and
    in the image (px)."""
    on_floor = camera.pixels_to_plane(pixels, float(np.mean(world[:, 2])))
    return (np.linalg.norm(on_floor - world[:, :2], axis=1),
            np.linalg.norm(camera.project(world) - pixels, axis=1))


def solve_survey(intrinsics: Intrinsics, surveyed: Mapping[int, Array],
                 detections: Iterable[Mapping[int, Array]], *, outlier_mm: float, source: str = "",
                 points: tuple[Array, Array] | None = None) -> SurveyResult:
    """Solve the camera pose; ``surveyed`` maps marker id -> (4, 3) corners in the floor frame.

    ``points``: surveyed floor points (N, 3) mm and their pixels (N, 2) in these frames, typed in
    (a tape cross where no marker could lie); each enters like a marker of one corner, with the
    id -1, -2, ... in the result.
    """
    where = f"{source}: " if source else ""
    corners, counts, n_frames = median_corners(detections, surveyed)
    seen = sorted(corners)
    missing = tuple(sorted(set(surveyed) - set(seen)))
    surveyed = dict(surveyed)
    world_pts, pixel_pts = points if points is not None else (np.zeros((0, 3)), np.zeros((0, 2)))
    for i, (w, px) in enumerate(zip(world_pts, pixel_pts, strict=True)):
        surveyed[-(i + 1)], corners[-(i + 1)], counts[-(i + 1)] = w.reshape(1, 3), px.reshape(1, 2), 1
    if len(seen) < 2 and len(world_pts) < 4:
        raise SurveyError(
            f"{where}{len(seen)} floor marker(s) visible {seen} of the {len(surveyed) - len(world_pts)} "
            f"surveyed {sorted(k for k in surveyed if k >= 0)}"
            + (f" and {len(world_pts)} surveyed point(s)" if len(world_pts) else "")
            + "; at least 2 markers (or 4 points) are needed to solve the camera pose")
    seen = sorted(corners)
    used = list(seen)
    excluded: list[int] = []
    while True:
        world = np.concatenate([surveyed[m] for m in used])
        pixels = np.concatenate([corners[m] for m in used])
        pose = _solve(intrinsics, world, pixels)
        if len(used) < 3:
            break
        # Leave-one-out: how far is each marker from where the others put the floor?
        loo = {}
        for m in used:
            rest = [k for k in used if k != m]
            if sum(len(surveyed[k]) for k in rest) < 6:   # too few left to judge this one by
                continue
            cam = Camera(intrinsics, _solve(intrinsics, np.concatenate([surveyed[k] for k in rest]),
                                            np.concatenate([corners[k] for k in rest])))
            loo[m] = float(np.mean(_distances(cam, surveyed[m], corners[m])[0]))
        worst = max(loo, key=lambda k: loo[k]) if loo else used[0]
        if not loo or loo[worst] <= outlier_mm:
            break
        log.warning("%s%s is %.1f mm from where the others put it; left out",
                    where, f"floor marker {worst}" if worst >= 0 else f"surveyed point {-worst}", loo[worst])
        excluded.append(worst)
        used.remove(worst)
    camera = Camera(intrinsics, pose)
    results = []
    sq_mm, sq_px = [], []
    for m in seen:
        d_mm, d_px = _distances(camera, surveyed[m], corners[m])
        if m in used:
            sq_mm += list(d_mm**2)
            sq_px += list(d_px**2)
        results.append(MarkerResidual(m, m in used, float(d_mm.mean()), float(d_px.mean()), counts[m]))
    return SurveyResult(camera, tuple(results), missing, float(np.sqrt(np.mean(sq_mm))),
                        float(np.sqrt(np.mean(sq_px))), n_frames)


def reprojection_px(camera: Camera, surveyed: Mapping[int, Array],
                    detections: Iterable[Mapping[int, Array]]) -> tuple[float, int]:
    """How far the surveyed markers seen in ``detections`` lie from where ``camera`` puts them:
    the RMS over their corners (px) of the per-marker median, and how many markers were seen
    (0, and NaN, when none was)."""
    med, _, _ = median_corners(detections, surveyed)
    if not med:
        return math.nan, 0
    errs = [camera.project(np.asarray(surveyed[mid], dtype=np.float64)) - c for mid, c in med.items()]
    return float(np.sqrt(np.mean(np.concatenate(errs) ** 2) * 2)), len(med)


def view_shift_px(reference: NDArray[np.uint8], gray: NDArray[np.uint8]) -> float:
    """How far ``gray`` is shifted against ``reference`` (px), over the whole image: the static
    background (floor, walls, fixtures) dominates it, so a robot or an arena that moved does not.

    Phase correlation finds the shift (any size, but biased by up to a third of a pixel between
    whole pixels); the enhanced correlation coefficient (ECC), started there, refines it to about
    a tenth of a pixel and ignores a change of brightness or contrast since the survey.
    """
    if reference.shape != gray.shape:
        raise ImageMismatchError(f"a {gray.shape[1]}x{gray.shape[0]} image against a "
                                 f"{reference.shape[1]}x{reference.shape[0]} reference")
    ref, img = reference.astype(np.float32), gray.astype(np.float32)
    window = cv2.createHanningWindow((img.shape[1], img.shape[0]), cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(ref, img, window)
    warp: NDArray[np.floating] = np.array([[1, 0, dx], [0, 1, dy]], dtype=np.float32)
    # No convergence (a view with little texture) leaves the correlation's figure.
    with contextlib.suppress(cv2.error):
        _, found = cv2.findTransformECC(ref, img, warp, cv2.MOTION_TRANSLATION,
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-5), None)
        warp = np.asarray(found, dtype=np.float32)
    return float(math.hypot(float(warp[0, 2]), float(warp[1, 2])))
