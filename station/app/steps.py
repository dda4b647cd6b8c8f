"""The steps every use case composes: the floor survey from frames, the tracker, the track,
runs from motions, and the checks that go with them.

``analyze``, ``batch`` and ``live`` all measure a video the same way; each step lives here once
so that a change to it (a new check, a new source of evidence) reaches all three.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station import __version__
from station.core.bundle import CORNER_FLOOR_PX
from station.core.camera import Camera, Intrinsics
from station.core.clocksync import find_offset, log_twists, track_twists
from station.core.errors import IllPosedError, NotEnoughDataError
from station.core.floor import survey_scale_sigma
from station.core.kinematics import body_steps
from station.core.marker import marker_corners_xy
from station.core.measure import RunKind, RunResult, in_run_frame, measure_run, with_shared_corner_error
from station.core.observation import Observation
from station.core.odometry import EncoderLog, odometry_run, time_fault
from station.core.protocol import STRAIGHT_MAX_DEG, Shape
from station.core.segment import Motion, RestPose, Track, extract_motions
from station.errors import ConfigError, InputFileError, SurveyError
from station.io import detcache
from station.io.config import EncoderSource, StationConfig
from station.io.encoders import read_encoder_log
from station.io.rosbag import read_joint_log, read_odometry
from station.io.video import creation_time_s
from station.vision import refine
from station.vision.detect import MarkerDetector, window_round
from station.vision.refine import refine_marker_corners
from station.vision.survey import SurveyResult, solve_survey
from station.vision.track import TargetTracker

SURVEY_FRAMES = 30   # the first frames of a video, in which the floor markers are found


def check_frame_size(width_px: int, height_px: int, intrinsics: Intrinsics, camera_file: Path,
                     what: str) -> None:
    """Raise :class:`InputFileError` naming ``camera_file`` when ``what``'s frames are another size."""
    if (width_px, height_px) != (intrinsics.width_px, intrinsics.height_px):
        raise InputFileError(camera_file, f"the camera file is for {intrinsics.width_px}x"
                             f"{intrinsics.height_px} images but {what} is {width_px}x{height_px}")


# Floor markers do not move: a full-frame search every tenth survey frame finds any that a
# passer-by hid at first, and in between each is found again by refining its last corners (a
# full search of a 720p frame took 11 ms, a window round a marker a tenth of that, the edge
# refinement 0.04 ms), or, when that fails or moves them further than a still marker moves, by
# a search of a window round it.
FULL_SEARCH_EVERY = 10
STILL_PX = 0.5


def floor_detections(frames: Iterable[tuple[str, NDArray[np.uint8]]], cfg: StationConfig,
                     intrinsics: Intrinsics) -> Iterator[dict[int, NDArray[np.float64]]]:
    """Edge-refined corners of the floor markers in each frame.

    ``frames``: (label, grey image) pairs. Yields, per frame, marker id -> (4, 2) pixels in
    OpenCV's corner order (the detector's corners where the edges could not be fitted).
    Raises :class:`InputFileError` when a frame is not the camera file's size.
    """
    detector = MarkerDetector(cfg.floor.dictionary, cfg.detector.corner_refinement)
    wanted = {m.id for m in cfg.floor.markers}
    known: dict[int, NDArray[np.float64]] = {}   # where each marker was last found
    for i, (label, gray) in enumerate(frames):
        check_frame_size(gray.shape[1], gray.shape[0], intrinsics, cfg.camera_path, label)
        found: dict[int, NDArray[np.float64]] = {}
        if i % FULL_SEARCH_EVERY == 0:
            seen = {mid: c for mid, c in detector.detect(gray).as_dict().items() if mid in wanted}
        else:
            seen = {}
            for mid, c in known.items():
                again = refine_marker_corners(gray, c, intrinsics)
                if again is not None and float(np.max(np.linalg.norm(again - c, axis=1))) < STILL_PX:
                    found[mid] = again
                    continue
                x0, y0, x1, y1 = _around(c, gray.shape)
                hit = detector.detect(gray[y0:y1, x0:x1], (x0, y0)).get(mid)
                if hit is not None:
                    seen[mid] = hit
        for mid, c in seen.items():
            refined = refine_marker_corners(gray, c, intrinsics, passes=2)   # from a detector's corners
            found[mid] = refined if refined is not None else c
        known |= found
        yield found


def _around(corners_px: NDArray[np.float64], shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """A window round a marker's corners with half its side to spare (the detector needs the
    white margin round it), clipped to the image: x0, y0, x1, y1."""
    pad = 0.5 * float(np.max(np.ptp(corners_px, axis=0))) + 8.0
    return window_round(corners_px, pad, shape)


def solve_floor(cfg: StationConfig, intrinsics: Intrinsics,
                detections: Iterable[dict[int, NDArray[np.float64]]], source: Path, *,
                with_points: bool = False) -> SurveyResult:
    """The camera's pose from floor-marker detections (pixels) and the surveyed positions; with
    ``with_points``, the ``[floor] points`` typed in for the survey's image too (only a survey
    may use them: they hold for the view they were read from).

    Raises :class:`SurveyError` when fewer than two surveyed markers (or four points) are seen.
    """
    points = cfg.floor_points() if with_points and cfg.floor.points else None
    if not cfg.floor.markers and cfg.floor.points and points is None:
        raise SurveyError(f"{source}: [floor] has no markers, and its {len(cfg.floor.points)} points "
                          "([[floor.points]]) hold for the image their pixels were read from only: solve the "
                          "camera's pose from that image once, `station survey IMAGE --out survey.toml`, "
                          "then give it: --survey survey.toml")
    return solve_survey(intrinsics, cfg.floor_corners_mm(), detections, outlier_mm=cfg.floor.outlier_mm,
                        source=str(source), points=points)


def tracker_for(cfg: StationConfig, camera: Camera) -> TargetTracker:
    """The tracker of the robot's target for this config, mapping with ``camera``.

    Raises :class:`ConfigError` when a marker's height puts it at or above the camera (a height
    typed in the wrong unit, or from the ceiling): only the survey knows how high the camera is."""
    rm = cfg.robot_marker
    camera_mm = float(camera.pose.center_mm[2])   # in the frame the heights are in (track_of)
    for k in rm.markers:
        if k.height_mm >= camera_mm:
            raise ConfigError(cfg.path, f"[robot_marker] height_mm = {k.height_mm:g} (marker {k.id}) puts "
                                        "the marker at or above the camera, which the survey finds "
                                        f"{camera_mm:.0f} mm over the floor: height_mm is the marker's "
                                        "height above the floor, mm")
    return TargetTracker(camera, rm, MarkerDetector(rm.dictionary, cfg.detector.corner_refinement),
                         max_speed_mm_s=cfg.analysis.max_drive_speed_mm_s)


def track_of(observations: list[Observation], survey: SurveyResult, cfg: StationConfig) -> Track:
    """The pose track of ``observations``; a marker that looks larger than printed is lifted."""
    height_mm = float(survey.camera.pose.center_mm[2]) - cfg.robot_marker.height_mm
    ratio = np.array([o.size_ratio for o in observations])
    return Track(np.array([o.t_s for o in observations]), np.array([o.x_mm for o in observations]),
                 np.array([o.y_mm for o in observations]), np.array([o.heading_rad for o in observations]),
                 height_mm * (1.0 - 1.0 / ratio))


def motions_of(observations: list[Observation], survey: SurveyResult, cfg: StationConfig) -> list[Motion]:
    """The motions of a track, each judged a run or not and its path's shape read."""
    motions = extract_motions(track_of(observations, survey, cfg), cfg.analysis,
                              wheel_separation_mm=cfg.robot.span_mm, holonomic=cfg.robot.kinematics.holonomic)
    return [judged_by_protocol(m, cfg) for m in motions]


def judged_by_protocol(motion: Motion, cfg: StationConfig) -> Motion:
    """A run the config's straight protocol would take for one although its heading turned past
    what any straight run turns (a path turned 30-45 deg is told as nothing, and the config then
    decides): not a run, and said why. A hand that moved the marker along a bend is the usual
    cause; measured as straight, its end point would be a large, wrong x_e and y_e."""
    shape = motion.shape
    if not motion.is_run or shape is None or shape.shape is not Shape.UNKNOWN:
        return motion
    straight = cfg.protocol.kind is RunKind.STRAIGHT and not cfg.robot.kinematics.holonomic
    if straight and abs(shape.turned_deg) >= STRAIGHT_MAX_DEG:
        why = (f"not a straight run: it turned {shape.turned_deg:+.0f} deg (a straight run turns under "
               f"{STRAIGHT_MAX_DEG:g}; moved by hand, or steered?)")
        return replace(motion, reason=why)
    return motion


SHAPE_KINDS = {Shape.STRAIGHT: RunKind.STRAIGHT, Shape.SQUARE_CW: RunKind.SQUARE_CW,
               Shape.SQUARE_CCW: RunKind.SQUARE_CCW}
HOLONOMIC_KINDS = {**SHAPE_KINDS, Shape.STRAIGHT: RunKind.TRANSLATION, Shape.ROTATION: RunKind.ROTATION}
TRANSLATED_SQUARES = {Shape.SQUARE_CW: RunKind.TRANSLATION_SQUARE_CW,
                      Shape.SQUARE_CCW: RunKind.TRANSLATION_SQUARE_CCW}
DIRECTION_TOLERANCE_DEG = 10.0   # a translation this far from every listed direction is named


@dataclass(frozen=True)
class RunPlan:
    """What a run was told to do, as the station reads it: its kind, and for an omni or mecanum
    robot the direction it translated in or the turn it made (deg)."""

    kind: RunKind
    direction_deg: float = 0.0
    turn_deg: float = 0.0


def run_kind(motion: Motion, cfg: StationConfig) -> tuple[RunPlan, str | None]:
    """What a run was: its path's shape when that is clear, else the config's ``[protocol] kind``;
    and a note for the user when the two disagree (a lab's video of squares both ways)."""
    expected = cfg.protocol.kind
    shape = motion.shape.shape if motion.shape is not None else Shape.UNKNOWN
    if cfg.robot.kinematics.holonomic:
        found = HOLONOMIC_KINDS.get(shape)
        if motion.shape is not None and motion.shape.translated:
            found = TRANSLATED_SQUARES[shape]
        return _holonomic_plan(motion, cfg, found)
    found = SHAPE_KINDS.get(shape)
    if found is None or found is expected:
        return RunPlan(expected), None
    return RunPlan(found), _disagrees(motion, expected, found)


def _disagrees(motion: Motion, expected: RunKind, found: RunKind) -> str:
    """The note for a run whose path is not what the config's ``[protocol] kind`` expects."""
    assert motion.shape is not None
    return (f"the run at {motion.t_start_s:.1f}-{motion.t_stop_s:.1f} s is {motion.shape.describe()}, where "
            f"[protocol] kind is {expected.value}: measured as {found.value}")


def _holonomic_plan(motion: Motion, cfg: StationConfig, found: RunKind | None) -> tuple[RunPlan, str | None]:
    """An omni or mecanum robot's run: a translation in the listed direction nearest to the way it
    went, a rotation of ``[protocol] turn_deg`` the way it turned, or a square."""
    p = cfg.protocol
    kind = found or (RunKind.TRANSLATION if p.kind is RunKind.STRAIGHT else p.kind)
    where = f"the run at {motion.t_start_s:.1f}-{motion.t_stop_s:.1f} s"
    note = None
    # An omni protocol mixes translations and rotations (the config names one kind); only a square
    # where the config expects those, or the other way round, is worth a word.
    if found is not None and found is not p.kind and (found.square or p.kind.square):
        note = _disagrees(motion, p.kind, found)
    if kind is RunKind.TRANSLATION and motion.start is not None and motion.stop is not None:
        x_s, y_s = in_run_frame(motion.start, motion.stop)
        went = math.degrees(math.atan2(y_s, x_s))
        off = [abs(math.remainder(went - d, 360.0)) for d in p.directions_deg]
        direction = p.directions_deg[int(np.argmin(off))]
        if min(off) > DIRECTION_TOLERANCE_DEG:
            note = (f"{where} went at {went:.0f} deg in the robot's frame, {min(off):.0f} deg from the "
                    f"nearest of [protocol] directions_deg ({direction:g}): measured as a translation at "
                    f"{direction:g}")
        return RunPlan(kind, direction_deg=direction), note
    if kind is RunKind.ROTATION:
        turned = math.degrees(motion.turned_rad) if math.isfinite(motion.turned_rad) else p.turn_deg
        return RunPlan(kind, turn_deg=math.copysign(p.turn_deg, turned)), note
    return RunPlan(kind), note


def runs_from_motions(motions: list[Motion], cfg: StationConfig, survey: SurveyResult,
                      encoders: EncoderLog | None = None, *, settled_by_s: float | None = None,
                      lens_sigma: Callable[[RestPose, RestPose], float] | None = None,
                      rest_corner_sigma_px: float = CORNER_FLOOR_PX, survey_in_lens: bool = False,
                      ) -> tuple[list[RunResult], list[str]]:
    """Measure every motion that is a run; (runs, notes for the user).

    ``settled_by_s``: only runs whose stop rest began before this time (a live session reports a
    run once its stop pose has been averaged over long enough); None takes every run.
    ``lens_sigma``: what a run from one rest to another inherits from the lens (mm, 1 sigma),
    added to the part of its uncertainty the runs share, as the floor's is (core.floor).
    ``rest_corner_sigma_px``: how far a
    rest's corners are off for the whole rest (what its frames share; measured per video by
    :func:`station.app.selfcal.rest_corner_sigma_px`, else the edge refinement's floor): it sets
    each rest's heading uncertainty, hence the runs' y_e uncertainty. ``survey_in_lens``: the
    lens's share holds the survey's already (the session's bundle weighed the taped positions);
    otherwise the survey's scale uncertainty is added (core.floor.survey_scale_sigma).
    """
    r, height_mm = cfg.robot, cfg.robot_marker.height_mm
    mm_per_px = survey.camera.mm_per_px(height_mm)
    floor = cfg.floor.model(cfg.robot_marker.height_sigma_mm)
    centre = survey.camera.pose.center_mm
    scale_sigma = floor.scale_sigma(float(centre[2]), height_mm)
    if not survey_in_lens:
        scale_sigma = math.hypot(scale_sigma, survey_scale(cfg, survey))
    target_corners = np.concatenate([marker_corners_xy(k.forward_mm, k.left_mm, math.radians(k.yaw_deg),
                                                       k.size_mm) for k in cfg.robot_marker.markers])
    runs: list[RunResult] = []
    notes: list[str] = []
    for m in motions:
        if not (m.is_run and m.start is not None and m.stop is not None):
            continue
        if settled_by_s is not None and m.stop.t_from_s > settled_by_s:
            continue
        # The seed's and UMBmark's account of a run; an omni or mecanum robot's wheels are fitted
        # over the whole trajectory instead (core.wheelfit, from the run's stored wheel angles).
        odo = None if encoders is None or r.kinematics.holonomic else odometry_run(
            encoders, m.start, m.stop, d_left_mm=r.wheel_diameter_left_mm,
            d_right_mm=r.wheel_diameter_right_mm, separation_mm=r.wheel_separation_mm)
        if encoders is not None and not encoders.covers(m.start.t_from_s, m.stop.t_to_s):
            notes.append(f"the encoder log does not cover the run at {m.t_start_s:.1f}-{m.t_stop_s:.1f} s: "
                         "it has no wheel rotations or odometry")
        start, stop = (floor.rest(with_shared_corner_error(e, corner_sigma_px=rest_corner_sigma_px,
                                                           mm_per_px=mm_per_px, corners_mm=target_corners),
                                  centre, height_mm)[0] for e in (m.start, m.stop))
        plan, note = run_kind(m, cfg)
        if note is not None:
            notes.append(note)
        runs.append(measure_run(plan.kind, start, stop, m.t_start_s, m.t_stop_s,
                                length_mm=cfg.protocol.length_mm,
                                survey_sigma_mm=0.0 if lens_sigma is None else lens_sigma(m.start, m.stop),
                                scale_sigma=scale_sigma,
                                floor=floor.between(m.start, m.stop, centre, height_mm),
                                odometry=odo, direction_deg=plan.direction_deg, turn_deg=plan.turn_deg,
                                turned_rad=m.turned_rad, pauses=m.pauses))
    return runs, notes


def survey_scale(cfg: StationConfig, survey: SurveyResult) -> float:
    """The mapping's relative scale uncertainty from the survey: its markers' (and points') stated
    position sigma, or what their residuals show when that is worse."""
    corners = cfg.floor.corners_mm()
    used = [m.id for m in survey.markers if m.used]
    centres = [corners[i][:, :2].mean(axis=0) for i in used if i in corners]
    centres += [np.array([cfg.floor.points[-i - 1].x_mm, cfg.floor.points[-i - 1].y_mm]) for i in used
                if i < 0 and -i - 1 < len(cfg.floor.points)]
    n = len(centres)
    if n < 2:
        return 0.0
    # A similarity leaves 2n - 4 degrees of freedom to the residuals of n points.
    seen_mm = survey.rms_mm * math.sqrt(2 * n / (2 * n - 4)) if n > 2 else 0.0
    return survey_scale_sigma(np.array(centres), max(cfg.floor.position_sigma_mm, seen_mm))


def encoder_log(video: Path, cfg: StationConfig) -> EncoderLog | None:
    """The robot's wheel log beside ``video``, when ``[encoders]`` asks for one.

    Raises :class:`InputFileError` when the log is missing or unreadable (named by line).
    """
    enc = cfg.encoders
    if enc is None:
        return None
    file = enc.log_for(video)
    if not file.exists():
        what = "bag" if enc.source is EncoderSource.BAG else "encoder log"
        raise InputFileError(file, f"no {what} for {video.name} ([encoders] in {cfg.path.name} asks for "
                             f"<video stem>{enc.file_suffix} beside each video)")
    # A log whose offset is to be found stays on its own clock until the track is known.
    offset_s = 0.0 if enc.finds_offset else enc.time_offset_s
    if enc.source is EncoderSource.BAG:
        if not enc.joints:
            log = odometry_as_wheels(file, cfg)
        else:
            log = read_joint_log(file, topic=enc.topic, joints=enc.joints, max_gap_s=enc.max_gap_s)
        return EncoderLog(log.t_s + offset_s, log.wheels_rad)
    return read_encoder_log(file, unit=enc.unit, ticks_per_rev=enc.ticks_per_rev,
                            time_offset_s=offset_s, max_gap_s=enc.max_gap_s,
                            wheels=cfg.robot.model().wheels)


def odometry_as_wheels(bag: Path, cfg: StationConfig) -> EncoderLog:
    """The robot's own odometry (``[ros] odometry_topic``) as the wheel rotations that give it
    through the robot's nominal geometry: exactly its wheels' log when its odometry is their dead
    reckoning with that geometry, as a ROS drive controller's is (core.kinematics.body_steps)."""
    topic = cfg.ros.odometry_topic
    track = read_odometry(bag, topic)
    if track is None:
        raise InputFileError(bag, f"no nav_msgs/Odometry topic {topic} in the bag ([encoders] joints = [] "
                                  "reads the robot's odometry; [ros] odometry_topic names it)")
    t, poses = track
    if t.size < 2 or time_fault(t) is not None:
        raise InputFileError(bag, f"topic {topic}: its times do not increase, or it has fewer than two "
                                  "messages")
    model = cfg.robot.model()
    steps = model.wheel_angles(body_steps(poses[:, 0], poses[:, 1], poses[:, 2]))
    return EncoderLog(t, np.vstack([np.zeros((1, model.wheels)), np.cumsum(steps, axis=0)]))


# How far the video's creation time may be off the robot's clock and still break a tie between
# offsets: 5 s either way (a camera and a robot whose clocks NTP keeps); less than half the rhythm
# of the runs, or the creation time cannot tell their offsets apart.
CREATION_WINDOW_S = 5.0


def synchronised(log: EncoderLog, cfg: StationConfig, observations: list[Observation], survey: SurveyResult,
                 motions: list[Motion], video: Path) -> tuple[EncoderLog, float, str]:
    """The robot's log on the video's clock, its offset found from the motion both recorded
    (core.clocksync): the track's twist against the wheels' through the nominal geometry, the
    carry-backs left out (the wheels stand still while a hand moves the robot); with the offset
    found (video time minus log time, s) and a note that says it and its sigma.

    Raises :class:`InputFileError` naming the log when the motion does not pin the offset down."""
    enc = cfg.encoders
    assert enc is not None
    model = cfg.robot.model()
    radius = model.turn_radius_mm
    track = track_of(observations, survey, cfg)
    x, y, h = track.x_mm.copy(), track.y_mm.copy(), track.heading_rad.copy()
    for m in motions:
        if not m.is_run:
            carried = (track.t_s >= m.t_start_s) & (track.t_s <= m.t_stop_s)
            x[carried] = y[carried] = h[carried] = np.nan
    seen = track_twists(track.t_s, x, y, h, radius)
    steps = model.body_motion(np.diff(log.wheels_rad, axis=0))
    body = np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    wheels = log_twists(log.t_s, body, radius)
    window = enc.offset_window_s
    guessed = ""
    try:
        try:
            found = find_offset(seen, wheels, guess_s=enc.time_offset_s if window is not None else None,
                                window_s=window)
        except IllPosedError:
            # Runs at one rhythm: the video's own creation time, where its container holds it, may
            # say which of the fitting offsets is the one (the robot's clock set by NTP, as ROS's is).
            created = creation_time_s(video) if window is None else None
            if created is None:
                raise
            found = find_offset(seen, wheels, guess_s=-created, window_s=CREATION_WINDOW_S)
            guessed = f"; first guess the video's creation time, within {CREATION_WINDOW_S:g} s"
    except (NotEnoughDataError, IllPosedError) as err:
        raise InputFileError(enc.log_for(video), f"cannot find its clock's offset to {video.name}'s: {err}") \
            from err
    note = (f"the robot's log is {found.offset_s:+.4f} s from the video's clock (sigma "
            f"{found.sigma_s * 1e3:.1f} ms), found from the motion over {found.overlap_s:.0f} s (speed and "
            f"turn rate agree to {found.rms_mm_s:.1f} mm/s RMS{guessed})")
    return EncoderLog(log.t_s + found.offset_s, log.wheels_rad), found.offset_s, note


def cache_file(cache_dir: Path, video_sha256: str, cfg: StationConfig) -> Path:
    """Where a video's detections are cached: keyed by its content and what changes a detection.

    The key holds the settings the image alone decides with (marker dictionary, ids, sizes and
    quiet zone, corner refinement and its revision, tracker speed limit, floor markers, the
    station's version);
    a new lens, survey or threshold re-uses the cache.
    """
    rm, f = cfg.robot_marker, cfg.floor
    settings: dict[str, Any] = {
        "format": detcache.FORMAT, "station": __version__, "refine": refine.REVISION, "video": video_sha256,
        "survey_frames": SURVEY_FRAMES, "marker": [rm.dictionary, rm.id, rm.size_mm, rm.quiet_zone_mm],
        **({"others": [[k.id, k.size_mm] for k in rm.markers[1:]]} if rm.others else {}),
        **({"robots": [[m.name, m.cfg.robot_marker.dictionary, *m.cfg.robot_marker.ids,
                        m.cfg.robot_marker.size_mm] for m in cfg.fleet()]} if cfg.robots else {}),
        "refinement": cfg.detector.corner_refinement.value, "max_speed": cfg.analysis.max_drive_speed_mm_s,
        "floor": [f.dictionary, sorted(m.id for m in f.markers)],
    }
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:24]
    return cache_dir / f"{key}.npz"
