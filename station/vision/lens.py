"""Lens calibration from a ChArUco board: detection, choice of views, OpenCV's calibration.

From a video the operator waves the board; most frames are either near-duplicates of a held
pose or blurred by motion. Views are chosen (not every frame): a frame qualifies when its
corners moved less than ``max_motion_px`` since the previous frame (sharp), and among those a
farthest-point selection over image position, apparent size and tilt picks up to
``max_views`` varied views. The calibration says how many distinct poses the clip held (sharp
frames grouped by where the board was: :func:`holds`) and which ninths of the image no board
corner reached, since near-duplicate frames of a few holds are not many independent views.
Views whose reprojection error stands out are dropped and the calibration repeated. Then each
chosen view's corners are located again from the black squares' edges with that first lens
(:mod:`station.vision.boardcorners`, two to four times nearer the truth than OpenCV's saddle
points) and the lens is calibrated again on them, twice.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from station.core.bundle import BoardView as FittedView
from station.core.camera import Intrinsics, folds_within_image
from station.core.targets import CharucoSpec
from station.errors import CalibrationError
from station.vision.boardcorners import refine_board_corners, square_layout
from station.vision.detect import family_of, markers_in_view
from station.vision.targets import charuco_board

log = logging.getLogger(__name__)
Array = NDArray[np.float64]
Frames = Iterable[tuple[str, NDArray[np.uint8]]]
# Frames read more than once: to find and choose the views, then in each pass that locates the
# chosen views' corners again with the lens of the pass before (a clip's frames are too many to
# keep).
FrameSource = Callable[[], Frames]
# A view whose reprojection error is this many times the views' median (or this floor) is
# dropped as an outlier (motion blur, a misdetected corner) and the lens calibrated again.
OUTLIER_FACTOR = 3.0
NOISE_FLOOR_PX = 0.05
# The squares' edges are straight in the undistorted image, so they are located with a lens: the
# first from OpenCV's corners, the second from the squares' own. On the sample scene's clip the
# second pass took the reprojection RMS from 0.071 to 0.061 px and the survey's worst mapping
# error (at the image's corners) from 1.08 to 0.93 mm; a third changed nothing.
SQUARE_PASSES = 2


@dataclass(frozen=True, eq=False)
class BoardView:
    """One image's ChArUco corners."""

    source: str               # file name, or "frame N" of a video
    ids: NDArray[np.int64]    # (N,) ChArUco corner ids
    corners_px: Array         # (N, 2)
    motion_px: float = 0.0    # median corner motion since the previous frame (videos)
    from_squares: int = 0     # of its corners, how many the black squares' edges located

    def features(self, width_px: int, height_px: int, spec: CharucoSpec) -> Array:
        """Where the board is, how big, and how tilted: the axes of view diversity."""
        c = self.corners_px
        centre = c.mean(axis=0) / np.array([width_px, height_px])
        obj = spec.corner_points_mm()[self.ids, :2]
        h, _ = cv2.findHomography(obj, c)
        if h is None:
            return np.array([*centre, 0.0, 0.0, 0.0])
        h = h / h[2, 2]
        scale = np.sqrt(abs(np.linalg.det(h[:2, :2])))
        diag = np.hypot(width_px, height_px)
        # Perspective terms, in units of the board's size, measure the tilt.
        w_mm = max(spec.size_mm)
        return np.array([*centre, np.log(scale * w_mm / diag), h[2, 0] * w_mm, h[2, 1] * w_mm])


@dataclass(frozen=True)
class ViewResult:
    """One board view used for the calibration: where it came from, its corners, its RMS (px)."""

    source: str
    corners: int
    rms_px: float


@dataclass(frozen=True)
class LensCalibration:
    """The lens, the views it was fitted to, their reprojection RMS (px) and coverage (0..1)."""

    intrinsics: Intrinsics
    rms_px: float
    views: tuple[ViewResult, ...]
    coverage: float                     # fraction of image cells holding a used corner
    candidates: int                     # frames or images that showed the board
    dropped: tuple[str, ...] = field(default=())
    # OpenCV's standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3.
    std_devs: tuple[float, ...] = field(default=())
    # The views used, with their board poses: a session's self-calibration fits them again.
    fitted_views: tuple[FittedView, ...] = field(default=(), repr=False)
    warnings: tuple[str, ...] = field(default=())
    distinct_poses: int = 0                  # holds of a clip (or images): independent views
    uncovered: tuple[str, ...] = field(default=())   # image ninths no board corner reached
    # Corners located from the black squares' edges (the others are OpenCV's), and the
    # reprojection RMS of the first calibration, on OpenCV's corners (NaN when there was no second).
    square_corners: int = 0
    detector_rms_px: float = float("nan")

    def report(self) -> dict[str, object]:
        """The calibration's figures for the camera file and ``--json``."""
        return {
            "rms_px": round(self.rms_px, 4), "views": len(self.views),
            "corners": sum(v.corners for v in self.views), "coverage": round(self.coverage, 3),
            "candidates": self.candidates,
            "per_view_rms_px": [round(v.rms_px, 4) for v in self.views],
            "view_sources": [v.source for v in self.views], "dropped_views": list(self.dropped),
            "std_dev": dict(zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
                                [round(s, 6) for s in self.std_devs], strict=False)),
            "warnings": list(self.warnings), "distinct_poses": self.distinct_poses,
            "uncovered_regions": list(self.uncovered), "corners_from_squares": self.square_corners,
            "detector_corners_rms_px": (None if np.isnan(self.detector_rms_px)
                                        else round(self.detector_rms_px, 4)),
        }


class CharucoFinder:
    """Finds ChArUco corners in grey images."""

    def __init__(self, spec: CharucoSpec, *, min_corners: int = 6) -> None:
        self.spec = spec
        self.min_corners = min_corners
        params = cv2.aruco.CharucoParameters()
        det_params = cv2.aruco.DetectorParameters()
        self._detector = cv2.aruco.CharucoDetector(charuco_board(spec), params, det_params)

    def find(self, gray: NDArray[np.uint8], source: str) -> BoardView | None:
        """The board's inner corners in a grey image (ids (N,), corners (N, 2) px), or None when
        fewer than ``min_corners`` are found."""
        corners, ids, _, _ = self._detector.detectBoard(gray)
        if ids is None or len(ids) < self.min_corners:
            return None
        # CharucoDetector already refines the saddle points; a second cornerSubPix pass with a
        # 5x5 window made the real-photo calibration worse (RMS 0.19 -> 0.22 px), measured.
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        return BoardView(source, np.asarray(ids, dtype=np.int64).ravel(), c)


def _median_motion(prev: BoardView | None, view: BoardView) -> float:
    if prev is None:
        return np.inf
    common, ia, ib = np.intersect1d(prev.ids, view.ids, return_indices=True)
    if common.size < 4:
        return np.inf
    return float(np.median(np.linalg.norm(prev.corners_px[ia] - view.corners_px[ib], axis=1)))


SEEN_SAMPLE = 12   # frames looked through for what a board that was not found was seen as


def seen_instead(spec: CharucoSpec, frames: Iterable[tuple[str, NDArray[np.uint8]]]) -> str:
    """What the frames show where the board was not found: every dictionary's markers in a few
    frames spread over them, so that a board file naming another dictionary or layout than the
    printed board's shows what it should be."""
    sample: list[NDArray[np.uint8]] = []
    stride = 1   # every stride-th frame is kept; doubled (every other one let go) as the sample fills
    for i, (_, gray) in enumerate(frames):
        if i % stride == 0:
            sample.append(gray)
            if len(sample) == 2 * SEEN_SAMPLE:
                sample, stride = sample[::2], 2 * stride
    sample = sample[::max(1, len(sample) // SEEN_SAMPLE)][:SEEN_SAMPLE]
    found = markers_in_view(sample, min_frames=min(2, len(sample)))
    if not found:
        return (f"no marker of any dictionary is in {len(sample)} frames spread over them: is the board in "
                "view, lit evenly and in focus?")
    listed = "; ".join(f"{family} ids {_ranges(sorted(ids))}" for family, ids in found.items())
    # A ChArUco board's markers are ids 0 to n - 1 of its dictionary: a family holding most of
    # those is a board (other markers in view, the floor's, are not).
    n = spec.squares_x * spec.squares_y // 2
    boards = [family for family, ids in found.items() if 2 * sum(k < n for k in ids) >= n]
    own = family_of(spec.dictionary)
    if own in boards:
        hint = (f"its dictionary's markers are there, but never as a {spec.squares_x}x{spec.squares_y} "
                "board: check squares_x, squares_y and legacy_pattern in the board file")
    elif boards:
        hint = f"a board of {boards[0]} markers is in view, where the board file names {spec.dictionary}"
    else:
        hint = "no board of this size is among them: is it the board the file describes?"
    return f"seen instead in {len(sample)} frames spread over them: {listed} ({hint})"


def _ranges(ids: list[int]) -> str:
    """``0-16, 20``: consecutive ids as ranges."""
    out: list[str] = []
    start = prev = ids[0]
    for k in [*ids[1:], None]:
        if k is not None and k == prev + 1:
            prev = k
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if k is not None:
            start = prev = k
    return ", ".join(out)


def views_from_frames(finder: CharucoFinder, frames: Iterable[tuple[str, NDArray[np.uint8]]],
                      *, consecutive: bool) -> tuple[list[BoardView], tuple[int, int] | None]:
    """Board views of every frame that shows the board; ``consecutive``: frames of one video."""
    views: list[BoardView] = []
    prev: BoardView | None = None
    shape: tuple[int, int] | None = None
    for source, gray in frames:
        if shape is None:
            shape = gray.shape[1], gray.shape[0]
        elif (gray.shape[1], gray.shape[0]) != shape:
            raise CalibrationError(f"{source}: image size {gray.shape[1]}x{gray.shape[0]} differs from "
                                   f"the first image's {shape[0]}x{shape[1]}; one camera at a time")
        view = finder.find(gray, source)
        if view is not None and consecutive:
            view = BoardView(view.source, view.ids, view.corners_px, _median_motion(prev, view))
        prev = view
        if view is not None:
            views.append(view)
    return views, shape


def _displacement_px(a: BoardView, b: BoardView) -> float:
    common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    if common.size < 4:
        return np.inf
    return float(np.median(np.linalg.norm(a.corners_px[ia] - b.corners_px[ib], axis=1)))


def holds(views: list[BoardView], max_motion_px: float) -> list[list[BoardView]]:
    """A video's sharp views (corners moving less than ``max_motion_px`` a frame) grouped by the
    pose the board was held at: a hand's tremor moves a held board a few pixels, a new pose moves
    it by a good part of its own size, so a view joins the hold it lies within 5 % of the board's
    extent (at least 5 px) of."""
    groups: list[list[BoardView]] = []
    for v in views:
        if v.motion_px > max_motion_px:
            continue
        span = float(np.max(np.ptp(v.corners_px, axis=0)))
        if groups and _displacement_px(groups[-1][0], v) <= max(5.0, 0.05 * span):
            groups[-1].append(v)
        else:
            groups.append([v])
    return groups


REGIONS = (("top left", "top", "top right"), ("left", "centre", "right"),
           ("bottom left", "bottom", "bottom right"))


def uncovered_regions(views: list[BoardView], width_px: int, height_px: int) -> tuple[str, ...]:
    """The ninths of the image that no board corner reached (where the lens is extrapolated)."""
    hit = np.zeros((3, 3), dtype=bool)
    for v in views:
        ix = np.clip((v.corners_px[:, 0] / width_px * 3).astype(int), 0, 2)
        iy = np.clip((v.corners_px[:, 1] / height_px * 3).astype(int), 0, 2)
        hit[iy, ix] = True
    return tuple(REGIONS[j][i] for j in range(3) for i in range(3) if not hit[j, i])


def select_views(views: list[BoardView], width_px: int, height_px: int, spec: CharucoSpec, *,
                 max_views: int, max_motion_px: float | None) -> list[BoardView]:
    """Sharp views first, then a farthest-point choice of varied ones.

    (One view per hold, each the median of its frames, was tried: it says more honestly how
    much the clip knows, but it moved a careful clip's principal point 1.5 to 2 px further from
    the truth on rendered clips, so the choice stays per frame; :func:`holds` counts the poses.)
    """
    pool = views
    if max_motion_px is not None:
        sharp = [v for v in views if v.motion_px <= max_motion_px]
        pool = sharp if len(sharp) >= 4 else views
    if len(pool) <= max_views:
        return pool
    feats = np.array([v.features(width_px, height_px, spec) for v in pool])
    feats = (feats - feats.mean(axis=0)) / (feats.std(axis=0) + 1e-9)
    counts = np.array([v.ids.size for v in pool], dtype=float)
    chosen = [int(np.argmax(counts))]
    dist = np.linalg.norm(feats - feats[chosen[0]], axis=1)
    while len(chosen) < max_views:
        # Prefer far-away views, with a nudge toward views that show more corners.
        score = dist * (0.5 + 0.5 * counts / counts.max())
        score[chosen] = -1
        nxt = int(np.argmax(score))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(feats - feats[nxt], axis=1))
    return [pool[i] for i in sorted(chosen)]


def coverage(views: list[BoardView], width_px: int, height_px: int, cells: int = 10) -> float:
    """Fraction of a cells x cells grid over the image that holds at least one corner."""
    grid = np.zeros((cells, cells), dtype=bool)
    for v in views:
        ix = np.clip((v.corners_px[:, 0] / width_px * cells).astype(int), 0, cells - 1)
        iy = np.clip((v.corners_px[:, 1] / height_px * cells).astype(int), 0, cells - 1)
        grid[iy, ix] = True
    return float(grid.mean())


def _intrinsics(k: ArrayLike, dist: ArrayLike, width_px: int, height_px: int) -> Intrinsics:
    k = np.asarray(k, dtype=np.float64)
    d = np.asarray(dist, dtype=np.float64).ravel()[:5]
    return Intrinsics(width_px, height_px, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                      (float(d[0]), float(d[1]), float(d[2]), float(d[3]), float(d[4])))


def calibrate(views: list[BoardView], width_px: int, height_px: int, spec: CharucoSpec, *,
              candidates: int, min_views: int = 4, min_coverage: float = 0.3,
              outlier_factor: float = OUTLIER_FACTOR, noise_floor_px: float = NOISE_FLOOR_PX,
              max_focal_sd: float = 0.05, max_pp_sd: float = 0.05, source: str = "") -> LensCalibration:
    """Calibrate the lens; refuse (CalibrationError) when the result could not be trusted.

    Poor coverage is a warning of the result, not a refusal: a session can make up for it.
    """
    where = f"{source}: " if source else ""
    if len(views) < min_views:
        raise CalibrationError(
            f"{where}the board ({spec.squares_x}x{spec.squares_y} squares, {spec.dictionary}) was found "
            f"in {len(views)} usable view(s); at least {min_views} are needed. Show the board at more "
            "positions and tilts, or check the board file.")
    cov = coverage(views, width_px, height_px)
    warnings = []
    if cov < min_coverage:
        # Not a refusal: a session's floor markers and rests may pin the lens down where the
        # board never went (station analyze refines it and says how well, in mm).
        warnings.append(f"the board's corners cover {cov:.0%} of the image (less than {min_coverage:.0%}): "
                        "the distortion away from them rests on the session's own evidence; move the "
                        "board into the corners of the image for a lens that stands on its own")
    obj_all = spec.corner_points_mm().astype(np.float32)
    dropped: list[str] = []
    current = list(views)
    flags = 0
    while True:
        obj = [obj_all[v.ids] for v in current]
        img = [v.corners_px.astype(np.float32) for v in current]
        rms, k, dist, rvecs, tvecs, sd_intr, *_ = cv2.calibrateCameraExtended(
            obj, img, (width_px, height_px), np.eye(3), np.zeros(5), flags=flags)
        if not flags and folds_within_image(_intrinsics(k, dist, width_px, height_px)):
            # Radial terms fitted where the board never went can turn the distortion back inside
            # the image (k3 = -2.2 was seen on a dark clip): no pixel beyond the fold has a ray
            # and the survey cannot start. Without the highest term the lens is wrong only far
            # out, which the session's floor markers and rests then correct (they free it again).
            flags = cv2.CALIB_FIX_K3
            d = np.ravel(dist)
            warnings.append(f"the fitted distortion (k1 {d[0]:+.3f}, k2 {d[1]:+.3f}, k3 {d[4]:+.3f}) turned "
                            f"back inside the image, where the board never went: k3 held at 0 and "
                            "left to the session's evidence")
            continue
        per_view = []
        for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True):
            proj, _ = cv2.projectPoints(o, r, t, k, dist)
            per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i) ** 2, axis=1)))))
        errs = np.array(per_view)
        worst = int(np.argmax(errs))
        limit = outlier_factor * max(float(np.median(errs)), noise_floor_px)
        if errs[worst] <= limit or len(current) <= min_views:
            break
        log.info("dropping view %s: reprojection %.3f px > %.3f px", current[worst].source,
                 errs[worst], limit)
        dropped.append(f"{current[worst].source} ({errs[worst]:.2f} px)")
        current.pop(worst)
    sd = np.asarray(sd_intr, dtype=np.float64).ravel()
    focal_sd = float(max(sd[0] / k[0, 0], sd[1] / k[1, 1]))
    pp_sd_px = float(max(sd[2], sd[3]))
    if not np.all(np.isfinite(sd[:9])) or focal_sd > max_focal_sd or pp_sd_px > max_pp_sd * np.hypot(
            width_px, height_px):
        raise CalibrationError(
            f"{where}the {len(current)} views do not pin the lens down: standard deviation of the focal "
            f"length {focal_sd:.1%} (at most {max_focal_sd:.0%}), of the principal point {pp_sd_px:.1f} px. "
            "Show the board at more positions, nearer, and tilted in every direction.")
    intr = _intrinsics(k, dist, width_px, height_px)
    results = tuple(ViewResult(v.source, int(v.ids.size), e) for v, e in zip(current, errs, strict=True))
    fitted = tuple(FittedView(o.astype(np.float64), i.astype(np.float64), np.ravel(r).astype(np.float64),
                              np.ravel(t).astype(np.float64))
                   for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True))
    return LensCalibration(intr, float(rms), results, coverage(current, width_px, height_px),
                           candidates, tuple(dropped), tuple(float(x) for x in sd[:9]), fitted,
                           tuple(warnings))


def calibrate_from_frames(
    frames: FrameSource, spec: CharucoSpec, *, consecutive: bool,
    max_views: int = 150, max_motion_px: float = 1.0, min_views: int = 4, min_coverage: float = 0.3,
    source: str = "", from_squares: bool = True,
) -> LensCalibration:
    """Calibrate the lens from (label, grey image) frames showing the ChArUco ``board``;
    ``frames()`` gives them, and is called again for each of the :data:`SQUARE_PASSES` when
    ``from_squares`` (the chosen views' corners are then located again from the black squares'
    edges, with the lens of the pass before, and the lens calibrated again).

    Near-duplicate views of one held pose are left out (``consecutive``: the frames are a
    video's, in order); at most ``max_views`` are kept, spread over the image. Raises
    :class:`CalibrationError` for fewer than ``min_views`` views, corners covering less than
    ``min_coverage`` of the image, or a focal length OpenCV cannot pin down (its standard
    deviation above 5 %).
    """
    finder = CharucoFinder(spec)
    views, shape = views_from_frames(finder, frames(), consecutive=consecutive)
    if shape is None:
        raise CalibrationError(f"{source}: no images to calibrate from")
    if not views:
        raise CalibrationError(
            f"{source}: the board ({spec.squares_x}x{spec.squares_y} squares of {spec.square_mm:g} mm, "
            f"{spec.marker_mm:g} mm markers, {spec.dictionary}) was not found in any image; "
            + seen_instead(spec, frames()))
    width_px, height_px = shape
    chosen = select_views(views, width_px, height_px, spec, max_views=max_views,
                          max_motion_px=max_motion_px if consecutive else None)

    def fit(these: list[BoardView], noise_floor_px: float = NOISE_FLOOR_PX) -> LensCalibration:
        return calibrate(these, width_px, height_px, spec, candidates=len(views), min_views=min_views,
                         min_coverage=min_coverage, noise_floor_px=noise_floor_px, source=source)

    cal = fit(chosen)
    detector = cal
    # An outlier is one by the detector's corners' standard: views whose corners the squares
    # could not reach (the board half off the image, where the distortion is learnt) keep
    # OpenCV's, and must not be dropped for being noisier than the rest.
    floor_px = max(NOISE_FLOOR_PX, float(np.median([v.rms_px for v in cal.views])))
    for _ in range(SQUARE_PASSES if from_squares else 0):
        again = views_from_squares(frames(), chosen, cal, spec)
        located = {v.source: v.from_squares for v in again}
        if not any(located.values()):
            break
        cal = fit(again, floor_px)
        cal = replace(cal, square_corners=sum(located[v.source] for v in cal.views),
                      detector_rms_px=detector.rms_px)
    distinct = len(holds(views, max_motion_px)) if consecutive else len(views)
    return replace(cal, distinct_poses=distinct, uncovered=uncovered_regions(views, width_px, height_px))


def views_from_squares(frames: Frames, views: list[BoardView], cal: LensCalibration,
                       spec: CharucoSpec) -> list[BoardView]:
    """``views`` with the corners the black squares' edges located (with the lens and board
    poses of ``cal``) in place of the detector's; the others, and the views ``cal`` dropped,
    as they were."""
    poses = {r.source: (v.rvec, v.tvec_mm) for v, r in zip(cal.fitted_views, cal.views, strict=True)}
    wanted = {v.source: v for v in views if v.source in poses}
    layout = square_layout(spec)
    located: dict[str, BoardView] = {}
    for label, gray in frames:
        view = wanted.pop(label, None)
        if view is not None:
            ids, corners = refine_board_corners(gray, view.ids, cal.intrinsics, *poses[label], layout)
            if ids.size:
                merged = view.corners_px.copy()
                merged[np.isin(view.ids, ids)] = corners   # in the order of view.ids
                located[label] = BoardView(view.source, view.ids, merged, view.motion_px, int(ids.size))
        if not wanted:
            break
    return [located.get(v.source, v) for v in views]
