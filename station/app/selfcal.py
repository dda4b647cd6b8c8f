"""A session calibrates its own lens: the evidence gathered from a measured video, refined in
one bundle adjustment (:mod:`station.core.bundle`), and what it says about the millimetres.

The evidence: the board views the lens was fitted to (kept beside the camera file), the floor
markers' corners in the survey frames, and the robot marker's corners at every rest the
segmentation found. The refined camera maps the same corners again; the covariance gives the
expected mapping error over the working area (where the robot rested), which goes into every
run's uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station.app.steps import motions_of, runs_from_motions
from station.core.bundle import (
    CORNER_FLOOR_PX,
    INTRINSIC_NAMES,
    WHAT_IF,
    BoardView,
    BundleResult,
    Evidence,
    FloorMarkerSeen,
    RestSeen,
    bootstrap,
    refine,
    spread_of_displacement_mm,
    spread_of_mapping_mm,
)
from station.core.camera import Camera, Intrinsics, folds_within_image
from station.core.errors import NotEnoughDataError
from station.core.marker import RobotMarker, marker_corners_xy, marker_on_plane
from station.core.measure import RunResult
from station.core.observation import Observation
from station.core.odometry import EncoderLog
from station.core.segment import Motion, RestPose
from station.io.camerafile import load_camera, load_views
from station.io.config import LensRefinement, StationConfig
from station.vision.survey import SurveyResult
from station.vision.track import observations_from_corners

MIN_REST_FRAMES = 3
MAX_FOCAL_CHANGE = 0.10   # a session that disagrees with the lens by more is not believed
# OpenCV's standard deviations of a clip's lens are optimistic (views of one hold are not
# independent, H.264 noise is correlated: an fx error of 3.8 of its sigma was seen); as a prior
# they are widened by this.
PRIOR_WIDENING = 3.0


@dataclass(frozen=True, eq=False)
class LensSource:
    """What a camera file offers a session: the board views it was fitted to, or its stated
    standard deviations (fx, fy, cx, cy, k1, k2, p1, p2, k3), or neither."""

    views: tuple[BoardView, ...] = ()
    std: tuple[float, ...] | None = None

    @classmethod
    def read(cls, camera_file: Path, report: Mapping[str, Any] | None = None) -> LensSource:
        """The views kept beside ``camera_file``, and the std_dev of its [calibration] report
        (``report``: that report, when the caller has read the camera file already)."""
        if report is None:
            _, report = load_camera(camera_file)
        sd = report.get("std_dev")
        std = None
        if isinstance(sd, dict) and all(isinstance(sd.get(n), (int, float)) for n in INTRINSIC_NAMES):
            std = tuple(float(sd[n]) for n in INTRINSIC_NAMES)
        return cls(load_views(camera_file), std)

    @property
    def usable(self) -> bool:
        """Whether it says anything a session could refine the lens with."""
        return bool(self.views) or self.std is not None


@dataclass(frozen=True, eq=False)
class SessionLens:
    """The camera a video was measured with, and how the session's evidence bore on it.

    ``working_sigma_mm``: the expected mapping error (1 sigma, mm, on the marker's plane) at the
    robot's rests, the worst of them; ``corners``: corners used per source; ``note``: why the
    lens was not refined, when it was not.
    """

    camera: Camera
    start: Camera
    refined: bool
    working_sigma_mm: float
    corners: dict[str, int]
    sigma_px: dict[str, float]
    bundle: BundleResult | None = None
    note: str = ""
    # The floor markers' residual with the refined camera (mm on the floor, px), as the survey
    # reports its own: the survey's figure was the start lens's, lens error and all.
    floor_rms_mm: float = math.nan
    floor_rms_px: float = math.nan
    # The refit cameras of the bootstrap ([lens] bootstrap), when it was run: a check of the
    # covariance by the data's own scatter. Where they spread more, their spread is stated.
    replicas: tuple[Camera, ...] = ()
    working_sigma_analytic_mm: float = math.nan

    def run_sigma_parts_mm(self, start: RestPose, stop: RestPose, height_mm: float) -> tuple[float, float]:
        """What a run's end point (relative to its start) inherits from the lens, 1 sigma, mm: by
        the covariance, and by the bootstrap (nan without one); 0 when the lens was not refined
        (nothing is known of it)."""
        if self.bundle is None:
            return 0.0, math.nan
        ends = self.camera.project(np.array([[start.x_mm, start.y_mm, height_mm],
                                             [stop.x_mm, stop.y_mm, height_mm]]))
        analytic = float(self.bundle.displacement_sigma_mm(ends[:1], ends[1:], height_mm)[0])
        if not self.replicas:
            return analytic, math.nan
        return analytic, float(spread_of_displacement_mm(self.replicas, self.camera, ends[:1], ends[1:],
                                                         height_mm)[0])

    def budget_mm(self, ends: Sequence[tuple[RestPose, RestPose]], height_mm: float) -> dict[str, float]:
        """What a run inherits from the lens by the covariance (the median over the runs'
        ``ends``), as it is ("now") and had each of :data:`WHAT_IF` been exact: which of the
        lab's measurements would shrink it. Empty when the lens was not refined or without runs."""
        if self.bundle is None or not ends:
            return {}
        h = height_mm
        px = [self.camera.project(np.array([[a.x_mm, a.y_mm, h], [b.x_mm, b.y_mm, h]])) for a, b in ends]
        start, stop = np.array([p[0] for p in px]), np.array([p[1] for p in px])
        fits = {"now": self.bundle} | {k: self.bundle.had(k) for k in WHAT_IF if k in self.bundle.what_if}
        return {k: float(np.median(b.displacement_sigma_mm(start, stop, h))) for k, b in fits.items()}

    def run_sigma_mm(self, start: RestPose, stop: RestPose, height_mm: float) -> float:
        """The larger of :meth:`run_sigma_parts_mm`: the covariance unless the data scatter more."""
        analytic, boot = self.run_sigma_parts_mm(start, stop, height_mm)
        return analytic if math.isnan(boot) else max(analytic, boot)

    @property
    def focal_change(self) -> float:
        """The refined fx relative to the camera file's (0.01: 1 % longer)."""
        return self.camera.intrinsics.fx / self.start.intrinsics.fx - 1.0

    def as_json(self) -> dict[str, Any]:
        k, k0 = self.camera.intrinsics, self.start.intrinsics
        std = {} if self.bundle is None else {n: self.bundle.std(n) for n in ("fx", "fy", "cx", "cy")}
        return {"refined": self.refined, "note": self.note, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "dist": list(k.dist), "focal_change": self.focal_change,
                "principal_point_shift_px": [k.cx - k0.cx, k.cy - k0.cy],
                "working_sigma_mm": self.working_sigma_mm if math.isfinite(self.working_sigma_mm) else None,
                "working_sigma_analytic_mm": (self.working_sigma_analytic_mm
                                              if math.isfinite(self.working_sigma_analytic_mm) else None),
                "bootstrap_replicates": len(self.replicas),
                "corners": self.corners,
                "sigma_px": self.sigma_px,
                "std": std}


def lens_warning(k: Intrinsics) -> str | None:
    """A note when the camera file's distortion turns back inside the image (a k3 extrapolated
    where the board never went): pixels beyond the fold cannot be mapped."""
    if not folds_within_image(k):
        return None
    return (f"the camera file's distortion turns back inside the image (k1 {k.dist[0]:+.3f}, "
            f"k2 {k.dist[1]:+.3f}, k3 {k.dist[4]:+.3f}): fitted where the board never went, it cannot "
            "map the image's corners. Film the board in the corners of the image")


def rests_of(motions: Sequence[Motion]) -> list[RestPose]:
    """Every distinct rest the segmentation found (a run's stop is the next motion's start)."""
    seen: dict[float, RestPose] = {}
    for m in motions:
        for r in (m.start, m.stop):
            if r is not None:
                seen.setdefault(round(r.t_from_s, 6), r)
    return [seen[k] for k in sorted(seen)]


def evidence(cfg: StationConfig, survey: SurveyResult, floor: Sequence[dict[int, NDArray[np.float64]]],
             observations: Sequence[Observation], motions: Sequence[Motion],
             views: Sequence[BoardView]) -> Evidence:
    """What the video saw: the floor markers the survey used, the robot marker at each rest."""
    surveyed = cfg.floor_corners_mm()
    used = {m.id for m in survey.markers if m.used}
    markers = []
    for mid in sorted(used & set(surveyed)):
        seen = [d[mid] for d in floor if mid in d]
        if seen:
            markers.append(FloorMarkerSeen(mid, surveyed[mid], np.median(np.stack(seen), axis=0), len(seen)))
    rests = tuple(rests_seen(observations, motions, cfg.robot_marker))
    m = cfg.robot_marker
    return Evidence(tuple(views), tuple(markers), rests, m.size_mm, m.height_mm,
                    floor_sigma_mm=cfg.floor.position_sigma_mm, marker_size_sigma=m.size_sigma_mm / m.size_mm)


def rests_seen(observations: Sequence[Observation], motions: Sequence[Motion],
               target: RobotMarker) -> list[RestSeen]:
    """Each marker of the robot's target at each rest: its corners' median over the rest's
    frames that saw it."""
    t = np.array([o.t_s for o in observations])
    rests = []
    for r in rests_of(motions):
        sel = [observations[int(i)] for i in np.flatnonzero((t >= r.t_from_s) & (t <= r.t_to_s))]
        seen = [o.corners_px.reshape(-1, 4, 2) for o in sel if o.seen and o.corners_px is not None]
        for i, m in enumerate(target.markers):
            corners = [c[i] for c in seen if not np.isnan(c[i, 0, 0])]
            if len(corners) >= MIN_REST_FRAMES:
                rests.append(RestSeen(np.median(np.stack(corners), axis=0), len(corners), m.size_mm,
                                      m.height_mm))
    return rests


def rest_corner_sigma_px(camera: Camera, rests: Sequence[RestSeen], height_mm: float) -> float:
    """How far a rest's corners are off for the whole rest (what its frames share: refinement
    bias, H.264's correlated noise), px: the RMS distance of the rests' median corners from a
    square at each rest's own place, heading and size (8 numbers, 4 of them fitted: scaled up
    for those), never below the edge refinement's floor."""
    d = []
    for r in rests:
        z = height_mm if r.height_mm is None else r.height_mm
        m = marker_on_plane(camera, r.pixels, z)
        square = marker_corners_xy(m.center_mm[0], m.center_mm[1], m.heading_rad, m.side_mm)
        d.append(camera.project(np.column_stack([square, np.full(4, z)])) - r.pixels)
    if not d:
        return CORNER_FLOOR_PX
    rms = float(np.sqrt(np.mean(np.square(np.concatenate(d)))))
    return max(rms * math.sqrt(2.0), CORNER_FLOOR_PX)


def self_calibrate(cfg: StationConfig, survey: SurveyResult, floor: Sequence[dict[int, NDArray[np.float64]]],
                   observations: Sequence[Observation], motions: Sequence[Motion],
                   source: LensSource, *, other_rests: Sequence[RestSeen] = ()) -> SessionLens:
    """Refine the lens and the camera pose with the session's evidence; never raises for weak
    evidence (the lens is then kept as it was, and ``note`` says why). ``other_rests``: the
    rests of the arena's other robots (:func:`rests_seen` with their targets), which pin the
    lens where they drive.

    A lens of unknown quality (no board views, no stated uncertainty: a lens typed in, or a
    rendered scene's true one) is taken as it is: nothing says how far the session may move it.
    """
    start = survey.camera
    ev = evidence(cfg, survey, floor, observations, motions, source.views)
    ev = replace(ev, rests=(*ev.rests, *other_rests))
    if not ev.views and source.std is not None:
        ev = replace(ev, lens_sigma=tuple(PRIOR_WIDENING * s for s in source.std))
    corners = {"board": sum(v.points_mm.shape[0] for v in ev.views), "floor": 4 * len(ev.floor),
               "rest": 4 * len(ev.rests)}
    if cfg.lens.refine is LensRefinement.OFF:
        return SessionLens(start, start, False, math.nan, corners, {}, note="[lens] refine = \"off\"")
    if not source.usable:
        return SessionLens(start, start, False, math.nan, corners, {},
                           note="the camera file has neither its board views nor its uncertainty: "
                                "taken as it is")
    # With the board views every term is refitted (a lazy clip's k3 can be far off where the board
    # never went); without them the session alone cannot pin the tangential and k3 terms down.
    free = ("fx", "fy", "cx", "cy", "k1", "k2") + (("p1", "p2", "k3") if ev.views else ())
    # Board views and floor markers alone (a survey, before any run) refine the lens too; the
    # rests add the marker's plane and the image where the robot goes.
    if len(ev.floor) < 2 or not (ev.rests or ev.views):
        return SessionLens(start, start, False, math.nan, corners, {},
                           note="too few rests or floor markers to refine the lens with")
    try:
        result = refine(ev, start, free=free)
        if folds_within_image(result.camera.intrinsics) and "k3" in free:
            # The evidence did not hold k3 where it matters: keep it as it started.
            result = refine(ev, start, free=tuple(n for n in free if n != "k3"))
    except (NotEnoughDataError, ValueError, np.linalg.LinAlgError) as err:   # ValueError: scipy's solver
        return SessionLens(start, start, False, math.nan, corners, {}, note=f"not refined: {err}")
    change = result.camera.intrinsics.fx / start.intrinsics.fx - 1.0
    if not math.isfinite(change) or abs(change) > MAX_FOCAL_CHANGE:
        return SessionLens(start, start, False, math.nan, corners, result.sigma_px,
                           note=f"the session's evidence moves fx by {change:+.1%}: not believed; "
                                "check the camera file is this camera's")
    # The working area: where the robot rested, or before any run the floor markers' area.
    centres = np.array([r.pixels.mean(axis=0) for r in (ev.rests or ev.floor)])
    h = cfg.robot_marker.height_mm
    analytic = result.mapping_sigma_mm(centres, h)
    replicas = tuple(bootstrap(ev, result, replicates=cfg.lens.bootstrap)) if cfg.lens.bootstrap else ()
    # fmax: without replicas the spread is nan, and the covariance's figure stands alone.
    working = float(np.max(np.fmax(analytic, spread_of_mapping_mm(replicas, result.camera, centres, h))))
    cam, z = result.camera, cfg.floor.z_mm
    d_mm = np.concatenate([np.linalg.norm(cam.pixels_to_plane(f.pixels, z) - f.corners_mm[:, :2], axis=1)
                           for f in ev.floor])
    d_px = np.concatenate([np.linalg.norm(cam.project(f.corners_mm) - f.pixels, axis=1) for f in ev.floor])
    return SessionLens(cam, start, True, working, result.n, result.sigma_px, result,
                       floor_rms_mm=float(np.sqrt(np.mean(d_mm**2))),
                       floor_rms_px=float(np.sqrt(np.mean(d_px**2))), replicas=replicas,
                       working_sigma_analytic_mm=float(np.max(analytic)))


def remap(observations: Sequence[Observation], camera: Camera, cfg: StationConfig) -> list[Observation]:
    """The same corners mapped with another camera (the session's refined one), all frames at
    once: one by one, that cost as much as the lens refinement."""
    def mapped(o: Observation) -> bool:
        return o.seen and o.corners_px is not None

    hit = [o for o in observations if mapped(o)]
    seen = iter(observations_from_corners(camera, cfg.robot_marker, [o.frame for o in hit],
                                          [o.t_s for o in hit], np.array([o.corners_px for o in hit]))
                if hit else [])
    return [next(seen) if mapped(o) else o for o in observations]


def refined_survey(survey: SurveyResult, lens: SessionLens) -> SurveyResult:
    """The survey with the session's camera in it, and the floor's residual with that camera
    (the per-marker table stays the survey's own)."""
    if not lens.refined:
        return survey
    return replace(survey, camera=lens.camera, rms_mm=lens.floor_rms_mm, rms_px=lens.floor_rms_px)


@dataclass(frozen=True, eq=False)
class Measured:
    """A video's runs measured with the lens its session refined (or the camera file's)."""

    survey: SurveyResult
    observations: list[Observation]
    motions: list[Motion]
    runs: list[RunResult]
    notes: list[str]
    lens: SessionLens
    worst_run_sigma_mm: float     # the largest lens error a run's end point inherits
    # The same runs measured with the camera file's lens (the survey's camera), when the session
    # refined it: what the session contributed, run by run (:func:`session_changes_mm`).
    camera_file_runs: list[RunResult] = field(default_factory=list)


def measure_with_session_lens(cfg: StationConfig, survey: SurveyResult,
                              floor: Sequence[dict[int, NDArray[np.float64]]],
                              observations: list[Observation], motions: list[Motion], source: LensSource,
                              encoders: EncoderLog | None = None, *,
                              lens: SessionLens | None = None) -> Measured:
    """Refine the lens with the session's evidence, map the corners again, segment and measure.

    What analyze and live both do once a video's track is complete; the caller decides what a
    run's lens error above ``[lens] max_sigma_mm`` means (analyze refuses, live warns).
    ``lens``: the session's lens refined already (from every robot of an arena's rests).
    """
    lens = lens or self_calibrate(cfg, survey, floor, observations, motions, source)
    h = cfg.robot_marker.height_mm
    camera_file_runs: list[RunResult] = []
    if lens.refined:
        camera_file_runs, _ = runs_from_motions(motions, cfg, survey, encoders)
        survey = refined_survey(survey, lens)
        observations = remap(observations, lens.camera, cfg)
        motions = motions_of(observations, survey, cfg)
    sigmas: list[float] = []

    def lens_sigma(start: RestPose, stop: RestPose) -> float:
        sigmas.append(lens.run_sigma_mm(start, stop, h))   # kept: the worst decides a refusal
        return sigmas[-1]

    rest_sigma = rest_corner_sigma_px(lens.camera, rests_seen(observations, motions, cfg.robot_marker), h)
    runs, notes = runs_from_motions(motions, cfg, survey, encoders, lens_sigma=lens_sigma,
                                    rest_corner_sigma_px=rest_sigma, survey_in_lens=lens.refined)
    return Measured(survey, observations, motions, runs, notes, lens, max(sigmas, default=0.0),
                    camera_file_runs)


def session_changes_mm(runs: Sequence[RunResult], before: Sequence[RunResult]) -> list[tuple[float, float]]:
    """How far each of ``runs`` had its (x_e, y_e) moved by the session's lens (mm): the run of
    ``before`` (measured with the camera file's) that overlaps it most in time, minus it. A run
    with no counterpart (the segmentation drew it differently) is left out."""
    out = []
    for r in runs:
        overlap = [(min(r.t_stop_s, b.t_stop_s) - max(r.t_start_s, b.t_start_s), b) for b in before]
        best = max(overlap, key=lambda o: o[0], default=None)
        if best is not None and best[0] > 0.5 * (r.t_stop_s - r.t_start_s):
            b = best[1]
            out.append((b.x_e_mm - r.x_e_mm, b.y_e_mm - r.y_e_mm))
    return out
