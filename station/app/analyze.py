"""``station analyze``: videos in, measured runs out.

For each video: solve the camera's floor pose from its own first frames (a camera can be
bumped between sessions), track the robot marker in every frame while another thread decodes
ahead, extract runs and rejected motions, and measure each run. Nothing here prints.

How a frame becomes a run: decoded grey frame -> :class:`~station.vision.track.TargetTracker`
(window search, edge refinement) -> corners, mapped onto the marker's plane for the whole video
at once -> Observations ->
the pose Track -> rest/motion segmentation (:mod:`station.core.segment`) -> Motions, judged
run or not -> :func:`~station.core.measure.measure_run` for each run.
"""

from __future__ import annotations

import importlib
import threading
from array import array
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from station.app.checks import lens_notes, over_lens_limit, silent_problems, surveyed_before
from station.app.errors import WeakLensError
from station.app.results import SessionAnalysis, VideoAnalysis
from station.app.selfcal import (
    LensSource,
    SessionLens,
    lens_warning,
    measure_with_session_lens,
    rests_seen,
    self_calibrate,
)
from station.app.session import SessionPlan, VideoPlan
from station.app.steps import (
    SURVEY_FRAMES,
    check_frame_size,
    encoder_log,
    floor_detections,
    motions_of,
    solve_floor,
    synchronised,
    tracker_for,
)
from station.app.store import SessionWriter
from station.app.view import View
from station.core.camera import Intrinsics
from station.core.observation import Miss, Observation, missing
from station.core.odometry import EncoderLog
from station.core.segment import Motion
from station.errors import (
    OutputError,
    StationError,
    SurveyError,
    VideoError,
)
from station.io import detcache
from station.io.config import FleetMember, LensRefinement, StationConfig
from station.io.frames import iter_source
from station.io.surveyfile import SavedSurvey
from station.io.video import VideoReader, probe, read_ahead
from station.vision.snapshots import RestSnapshots
from station.vision.steadiness import ImageSteps, image_steps, look
from station.vision.survey import SurveyResult
from station.vision.track import Rows, observations_of

MAX_UNSTEADY_SHARE = 0.25
# What an analysis needs only once a video is decoded (the lens refinement's sparse solver takes
# 0.4 s to load): loaded on a thread while the decoder works, not at start-up or after it.
AFTER_DECODING = ("scipy.sparse", "scipy.sparse.linalg")


def load_in_background(*modules: str) -> None:
    """Import ``modules`` on a daemon thread (an import the main thread reaches first, or at the
    same time, simply waits for it: Python's import lock)."""
    def load() -> None:
        for name in modules:
            importlib.import_module(name)

    threading.Thread(target=load, name="imports", daemon=True).start()


class Progress(Protocol):
    """A progress display: told frames done out of a total, closed at the end."""

    def __call__(self, done: int, total: int) -> None: ...

    def close(self) -> None: ...


def track_video(path: Path, cfg: StationConfig, intrinsics: Intrinsics, camera_survey: SurveyResult, *,
                progress: Progress | None = None, view: View | None = None,
                snapshots: RestSnapshots | None = None,
                ) -> tuple[list[Observation], str | None, ImageSteps]:
    """Every frame's observation of the robot of ``cfg``: see :func:`track_fleet`."""
    (obs,), error, steps = track_fleet(path, [cfg], intrinsics, camera_survey, progress=progress, view=view,
                                       snapshots=None if snapshots is None else [snapshots])
    return obs, error, steps


def track_fleet(path: Path, cfgs: Sequence[StationConfig], intrinsics: Intrinsics,
                camera_survey: SurveyResult, *, progress: Progress | None = None,
                view: View | None = None,
                snapshots: Sequence[RestSnapshots] | None = None,
                ) -> tuple[list[list[Observation]], str | None, ImageSteps]:
    """Every frame's observation of each robot (one config each, decoded once), what the decoder
    had to say (it stopped early, skipped damaged packets, or had to put the container's
    timestamps in presentation order), and each frame's brightness and sharpness. ``view``: shown
    the first robot in every frame as it is tracked; ``snapshots``: one per robot, offered every
    frame, to keep pictures of the rests."""
    camera = camera_survey.camera
    trackers = [tracker_for(c, camera) for c in cfgs]
    load_in_background(*AFTER_DECODING)
    # Each frame's corners per robot (NaN rows for a marker not seen) and why a frame had none,
    # mapped to poses for the whole video at once after decoding (unless a view shows them live).
    corners = [Rows((4 * len(c.robot_marker.markers), 2)) for c in cfgs]
    misses: list[list[Miss]] = [[] for _ in cfgs]
    frames, times = array("q"), array("d")
    looks: list[tuple[float, float]] = []   # each frame's brightness and sharpness
    with VideoReader(path) as reader:
        check_frame_size(reader.width_px, reader.height_px, intrinsics, cfgs[0].camera_path, str(path))
        total = int(reader.fps * reader.duration_s) if reader.duration_s else 0
        for f, seen_look in read_ahead(reader, look):
            frames.append(f.index)
            times.append(f.t_s)
            for r, tracker in enumerate(trackers):
                found = tracker.locate(f.gray, f.t_s)
                px = None if isinstance(found, Miss) else found[0]
                corners[r].append(px)
                misses[r].append(found if isinstance(found, Miss) else Miss.NONE)
                if snapshots is not None:
                    snapshots[r].offer(f.index, f.t_s, f.gray, px)
            if view is not None:
                shown = observations_of(camera, cfgs[0].robot_marker, [f.index], [f.t_s],
                                        corners[0].last(), misses[0][-1:])
                view.show(f.t_s, f.gray, shown[0])
            looks.append(seen_look)
            if progress is not None and f.index % 30 == 0:
                progress(f.index + 1, max(total, f.index + 1))
    if progress is not None and frames:   # the whole, as read: a display ends full
        progress(frames[-1] + 1, frames[-1] + 1)
    obs = [observations_of(camera, c.robot_marker, frames, times, k.array(), m)
           for c, k, m in zip(cfgs, corners, misses, strict=True)]
    seen = np.array(looks, dtype=np.float64).reshape(-1, 2)
    steps = image_steps(np.array(times), seen[:, 0], seen[:, 1])
    return [without_unsteady(o, steps) for o in obs], reader.error, steps


def without_unsteady(obs: list[Observation], steps: ImageSteps) -> list[Observation]:
    """The frames in which the camera was settling its exposure or focus, as frames without the
    marker (its edges move while the camera settles: no rest is averaged through them). When a
    quarter of the frames stand out it is the light, not a camera settling: nothing is left out."""
    if not steps.unsteady.any() or steps.share > MAX_UNSTEADY_SHARE:
        return obs
    return [missing(o.frame, o.t_s, Miss.UNSTEADY) if bad and o.seen else o
            for o, bad in zip(obs, steps.unsteady, strict=True)]


def analyze_video(path: Path, cfg: StationConfig, intrinsics: Intrinsics, *, set_name: str,
                  progress: Progress | None = None, camera_survey: SurveyResult | None = None,
                  cache: Path | None = None, lens_source: LensSource | None = None,
                  saved_survey: SavedSurvey | None = None, view: View | None = None) -> VideoAnalysis:
    """Analyse one video of one robot; ``camera_survey``: its floor survey, if the caller solved it
    already; ``saved_survey``: a survey file made from another recording, checked against this
    video (:func:`surveyed_before`); ``view``: a live view shown the tracking and then the runs.

    ``cache``: a detection cache file (:mod:`station.io.detcache`); read when it is there,
    written when not. ``lens_source``: what the camera file offers the session's
    self-calibration (its board views, or its stated uncertainty; :mod:`station.app.selfcal`).
    Raises :class:`InputFileError` for a bad encoder log or a lens for another image size,
    :class:`SurveyError` when the floor markers do not give the camera's pose,
    :class:`WeakLensError` when the lens error a run's end point inherits is above
    ``[lens] max_sigma_mm``, and :class:`VideoError` when no frame decodes. A marker never seen
    is not an error: the analysis has no runs, and ``frames_with_marker`` says why. A config of
    several robots ([[robots]]) is :func:`analyze_fleet`'s.
    """
    if cfg.robots:
        raise StationError(f"{cfg.path} names {len(cfg.robots) + 1} robots ([[robots]]): this measures one "
                           "robot; station analyze and station batch measure an arena of several")
    (analysis,) = analyze_fleet(path, cfg, intrinsics, set_name=set_name, progress=progress,
                                camera_survey=camera_survey, cache=cache, lens_source=lens_source,
                                saved_survey=saved_survey, view=view)
    if analysis.refused is not None:
        raise WeakLensError(analysis, analysis.refused)
    return analysis


def analyze_fleet(path: Path, cfg: StationConfig, intrinsics: Intrinsics, *, set_name: str,
                  progress: Progress | None = None, camera_survey: SurveyResult | None = None,
                  cache: Path | None = None, lens_source: LensSource | None = None,
                  saved_survey: SavedSurvey | None = None,
                  view: View | None = None) -> list[VideoAnalysis]:
    """Analyse one video of every robot in the arena (``cfg.fleet()``), decoded once: one
    analysis per robot, each in its own set, each ``refused`` when the lens error its runs'
    end points inherit is above ``[lens] max_sigma_mm``. The arguments and errors are
    :func:`analyze_video`'s; ``cache`` holds the first robot's detections, the others' go beside
    it (``<stem>-<robot>.npz``)."""
    members = cfg.fleet()
    encoders = [encoder_log(path, m.cfg) for m in members]   # a bad log fails before the video is decoded
    lens_note = lens_warning(intrinsics)
    survey_notes: list[str] = []
    floor: list[dict[int, NDArray[np.float64]]] | None = None
    if saved_survey is not None:   # its check reads the floor markers the lens refinement uses too
        frames = list(iter_source(path, max_frames=SURVEY_FRAMES))
        floor = list(floor_detections(frames, cfg, intrinsics))
        first = frames[0][1] if frames else None
        camera_survey, survey_notes = surveyed_before(saved_survey, cfg, intrinsics, path, floor, first)
    caches = [None if cache is None else cache if i == 0 else cache.with_name(f"{cache.stem}-{m.name}.npz")
              for i, m in enumerate(members)]
    cached = [detcache.load(c) if c is not None else None for c in caches]
    snapshots: list[RestSnapshots] | list[None]
    if all(c is not None for c in cached):
        loaded = [c for c in cached if c is not None]
        check_frame_size(*loaded[0].size_px, intrinsics, cfg.camera_path, str(path))
        floor = loaded[0].floor
        result = camera_survey or _solve_floor(cfg, intrinsics, floor, path, lens_note)
        obs = [replay(c, result, m.cfg) for c, m in zip(loaded, members, strict=True)]
        error, steps, snapshots = loaded[0].decode_error, None, [None] * len(members)
    else:
        # The floor markers are needed to solve the camera, to refine the lens, or to be cached.
        refining = (cfg.lens.refine is LensRefinement.SESSION and lens_source is not None
                    and lens_source.usable)
        needed = camera_survey is None or cache is not None or refining
        if floor is None:
            floor = list(floor_detections(iter_source(path, max_frames=SURVEY_FRAMES), cfg, intrinsics)) \
                if needed else []
        result = camera_survey or _solve_floor(cfg, intrinsics, floor, path, lens_note)
        if view is not None:
            view.set_survey(result, None)
        snapshots = [RestSnapshots() for _ in members]
        obs, error, steps = track_fleet(path, [m.cfg for m in members], intrinsics, result, progress=progress,
                                        view=view, snapshots=snapshots)
        for c, robot_obs in zip(caches, obs, strict=True):
            if c is not None and robot_obs:
                detcache.save(c, robot_obs, floor, error, (intrinsics.width_px, intrinsics.height_px))
    if not obs[0]:
        raise VideoError(path, error or "no frames could be decoded")
    video_notes = survey_notes + ([lens_note] if lens_note else [])
    motions = [motions_of(robot_obs, result, m.cfg) for m, robot_obs in zip(members, obs, strict=True)]
    lens = None if len(members) == 1 else _arena_lens(members, result, floor, obs, motions, lens_source)
    out = [_measured(path, member, set_name, result, floor, robot_obs, robot_motions, enc, lens_source, steps,
                     pictures, error, video_notes, lens)
           for member, robot_obs, robot_motions, enc, pictures
           in zip(members, obs, motions, encoders, snapshots, strict=True)]
    if view is not None:   # the floor and the working area as the session's lens sees them
        view.set_survey(out[0].survey, out[0].lens)
        for i, run in enumerate(out[0].runs):
            view.run_ended(i, run)
        for a in out:
            for note in a.notes:
                view.note(f"{path.name}: {note}")
    return out


def _arena_lens(members: list[FleetMember], result: SurveyResult, floor: list[dict[int, NDArray[np.float64]]],
                obs: list[list[Observation]], motions: list[list[Motion]],
                lens_source: LensSource | None) -> SessionLens:
    """One lens for the whole video, refined with every robot's rests: each robot drives through
    its own part of the image, and one camera filmed them all."""
    others = [r for m, robot_obs, robot_motions in zip(members[1:], obs[1:], motions[1:], strict=True)
              for r in rests_seen(robot_obs, robot_motions, m.cfg.robot_marker)]
    return self_calibrate(members[0].cfg, result, floor, obs[0], motions[0], lens_source or LensSource(),
                          other_rests=others)


def _measured(path: Path, member: FleetMember, session_set: str, result: SurveyResult,
              floor: list[dict[int, NDArray[np.float64]]], obs: list[Observation], motions: list[Motion],
              encoders: EncoderLog | None, lens_source: LensSource | None, steps: ImageSteps | None,
              snapshots: RestSnapshots | None, error: str | None, video_notes: list[str],
              lens: SessionLens | None = None) -> VideoAnalysis:
    """One robot's runs in one video, measured with the lens the session refines (``lens``:
    refined already, from every robot's rests)."""
    cfg = member.cfg
    offset_s, clock = None, ""
    if encoders is not None and cfg.encoders is not None and cfg.encoders.finds_offset:
        encoders, offset_s, clock = synchronised(encoders, cfg, obs, result, motions, path)
    m = measure_with_session_lens(cfg, result, floor, obs, motions, lens_source or LensSource(), encoders,
                                  lens=lens)
    notes = m.notes + video_notes + lens_notes(m) + silent_problems(cfg, m, obs)
    over = over_lens_limit(cfg, m)
    refused = None if over is None else f"{path}: {over}"
    return VideoAnalysis(path, member.set_in(session_set), m.survey, m.observations, m.motions, m.runs, error,
                         tuple(notes), m.lens, steps, snapshots, encoders, member.name, refused,
                         tuple(m.camera_file_runs), offset_s, clock)


def _solve_floor(cfg: StationConfig, intrinsics: Intrinsics, floor: list[dict[int, NDArray[np.float64]]],
                 path: Path, lens_note: str | None) -> SurveyResult:
    """The survey; when it fails with a lens that is suspect already, the error says both."""
    try:
        return solve_floor(cfg, intrinsics, floor, path)
    except SurveyError as err:
        if lens_note is None:
            raise
        raise SurveyError(f"{err} (or rather: {lens_note})") from err


def replay(cached: detcache.CachedDetections, camera_survey: SurveyResult,
           cfg: StationConfig) -> list[Observation]:
    """Observations from cached corners, mapped with this survey's camera."""
    return observations_of(camera_survey.camera, cfg.robot_marker, cached.frame.tolist(), cached.t_s.tolist(),
                           cached.corners_px, cached.miss)


class _Stretch:
    """One video's share of a progress display over several: its frames follow those of the
    videos before it, and those after it still count toward the total."""

    def __init__(self, display: Progress, before: int, after: int) -> None:
        self.display, self.before, self.after = display, before, after

    def __call__(self, done: int, total: int) -> None:
        self.display(self.before + done, self.before + total + self.after)

    def close(self) -> None:
        """The display outlives its videos: closed once, after the last (by analyze_plan)."""


def _expected_frames(path: Path) -> int:
    """The frames a video's container declares (0 when it cannot be read: its analysis says why)."""
    try:
        return probe(path).expected_frames
    except VideoError:
        return 0


def _keep(result: VideoAnalysis, item: VideoPlan, cfg: StationConfig, writer: SessionWriter,
          out: SessionAnalysis, view: View | None, *, several: bool) -> None:
    """Store one robot's analysis of a video (refused on its uncertainty: stored flagged, and
    said), and collect what the session says of it. With several robots in the arena each is
    stored under the video's hash and its name, so that analysing the video again replaces each
    robot's runs."""
    if result.refused is not None:   # measured, but not to the limit: kept flagged, and said
        out.flagged.append(result.refused)
        if view is not None:
            view.note(result.refused)
    try:
        writer.store(result, config=item.config, key=item.sha256, robot=result.robot if several else None)
    except OutputError as err:   # measured but not stored: shown all the same, and said
        out.unstored.append(str(err))
    out.analyses.append(result)
    who = f"{item.video} ({result.robot})" if several else str(item.video)
    out.problems.extend(f"{who}: {note}" for note in result.notes)
    if result.decode_error:
        out.problems.append(f"{who}: {result.decode_error}")
    if result.frames_with_marker == 0:
        rm = next(m.cfg.robot_marker for m in cfg.fleet() if m.name == result.robot)
        out.problems.append(f"{who}: robot marker {rm.id} ({rm.dictionary}) not seen in any of "
                            f"{result.frames} frames")


def analyze_plan(plan: SessionPlan, db: Path, *, command: str,
                 progress_for: Callable[[str], Progress | None] = lambda _: None,
                 saved_survey: SavedSurvey | None = None, view: View | None = None) -> SessionAnalysis:
    """Analyse every video of ``plan`` into the run log ``db`` as one session; ``saved_survey``:
    one survey file for all of them (:func:`surveyed_before`) instead of each video's floor markers;
    ``view``: a live view shown each video's tracking and runs as they are measured.

    A video that fails is a problem of the session when there are others (they still count);
    a single video's failure is raised. Raises :class:`StationError` when the robot marker was
    seen in none of the frames (after storing what was analysed).
    """
    writer = SessionWriter(db, plan.snapshots(), command)
    out = SessionAnalysis(problems=[f"{video}: {why}" for video, why in plan.problems])
    # One display over the whole folder, so that its time left is the session's, not one video's.
    names = plan.videos[0].video.name if len(plan.videos) == 1 else f"{len(plan.videos)} videos"
    display = progress_for(names) if plan.videos else None
    expected = [_expected_frames(item.video) for item in plan.videos]
    try:
        for i, item in enumerate(plan.videos):
            cfg = plan.config_of(item)
            bar = None if display is None else _Stretch(display, sum(expected[:i]), sum(expected[i + 1:]))
            if view is not None:
                view.begin(item.video.name, cfg)
            try:
                results = analyze_fleet(item.video, cfg, plan.lens_of(item), set_name=item.set_name,
                                        progress=bar, lens_source=plan.lens_source_of(item),
                                        saved_survey=saved_survey, view=view)
            except StationError as err:
                if len(plan.videos) == 1:
                    raise
                # In a folder, say which video first (a lens for another image size names the camera file).
                text = str(err)
                out.problems.append(text if text.startswith(str(item.video)) else f"{item.video}: {text}")
                continue
            for result in results:
                _keep(result, item, cfg, writer, out, view, several=len(results) > 1)
    finally:
        if display is not None:
            display.close()
    if out.frames and out.frames_with_marker == 0:
        rm = next(iter(plan.configs.values())).robot_marker
        raise StationError(f"robot marker {rm.id} ({rm.dictionary}, {rm.size_mm:g} mm) not seen in any of "
                           f"{out.frames} frames of {len(plan.videos)} video(s): check [robot_marker] in "
                           f"{', '.join(map(str, plan.configs))}")
    return out
