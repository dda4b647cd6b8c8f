"""``station live``: the analyze pipeline on a camera, a network stream, or a file played in real time.

Frames come from :class:`station.io.stream.Capture`, which never waits for the analysis (a
busy analysis drops frames, counted, never falls behind in time). The analysis side tracks
every frame it gets, re-segments the track twice a second and reports each run once its stop
rest is long enough to average; the run log always holds the runs so far, and at the end the
whole track is segmented once more, exactly as ``station analyze`` would.

The lens is refined on a thread of its own, so that no frame waits for it: once the survey
frames are in, with the camera file's board views and the floor markers (the tracking begins
meanwhile with the camera file's lens); again after each run, with the rests so far (the runs
reported after a refinement are measured with its lens and carry its uncertainty; the table of
runs so far is measured again with it); and at the end with every rest, as analyze does.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import math
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from station.app.checks import over_lens_limit
from station.app.exports import PoseSigma, pose_sigma
from station.app.results import VideoAnalysis
from station.app.selfcal import (
    LensSource,
    SessionLens,
    measure_with_session_lens,
    refined_survey,
    remap,
    self_calibrate,
)
from station.app.steps import (
    SURVEY_FRAMES,
    check_frame_size,
    floor_detections,
    motions_of,
    runs_from_motions,
    solve_floor,
    tracker_for,
)
from station.app.store import SessionWriter
from station.app.view import View, ViewStatus
from station.core.camera import Intrinsics
from station.core.measure import RunResult
from station.core.observation import Observation
from station.core.segment import Motion
from station.errors import StationError
from station.io.config import LensRefinement, StationConfig, config_snapshots
from station.io.posestream import PoseFeed, pose_message
from station.io.runlog import PROVISIONAL, file_sha256
from station.io.stream import Capture, CaptureStats, Frame, Source
from station.vision.snapshots import RestSnapshots
from station.vision.survey import SurveyResult
from station.vision.track import TargetTracker

log = logging.getLogger(__name__)


@dataclass
class LiveState:
    """What the live view shows: the time, whether the marker is seen, moving or at rest, the runs."""

    t_s: float = 0.0
    seen: bool = False
    moving: bool = False
    runs: list[RunResult] = field(default_factory=list)


class LiveAnalysis:
    """Frames in, runs out as they end. ``on_run`` is called once per run, when it is reported."""

    def __init__(self, cfg: StationConfig, intrinsics: Intrinsics, *, announce_rest_s: float = 1.5,
                 on_run: Callable[[int, RunResult], None] = lambda i, r: None,
                 lens_source: LensSource | None = None) -> None:
        if cfg.robots:   # a programming error: run_live gives each robot an analysis of its own
            raise StationError(f"{cfg.path} names {len(cfg.robots) + 1} robots ([[robots]]): one live "
                               "analysis per robot (StationConfig.fleet)")
        self.cfg, self.intrinsics = cfg, intrinsics
        self.lens_source = lens_source or LensSource()
        self._floor: list[dict[int, NDArray[np.float64]]] = []
        self.announce_rest_s = max(announce_rest_s, cfg.analysis.min_rest_s + cfg.analysis.settle_s)
        self.on_run = on_run
        self.survey: SurveyResult | None = None        # with the lens the runs are measured with
        self._file_survey: SurveyResult | None = None   # with the camera file's lens
        self._start_lens: SessionLens | None = None
        self._lens: SessionLens | None = None           # the start's, then each run's refinement
        self._refiner: ThreadPoolExecutor | None = None
        self._refining: Future[_Refinement] | None = None
        self._refined_runs = 0                          # runs whose rests the current lens has seen
        self.tracker: TargetTracker | None = None
        self.observations: list[Observation] = []
        self.state = LiveState()
        self._pending: list[Frame] = []
        self._last_segment_t = -1e9
        self._announced = 0
        self._motions: list[Motion] = []
        self._frozen: list[Motion] = []                 # complete motions, not segmented again
        self._kept = 0                                  # of the last window's, how many were kept
        self._anchor = 0                                # the frame the next segmentation starts at
        self._sigma_evidence = (-1, -1)
        self.pose_sigma = PoseSigma(math.nan, math.nan, math.nan)   # what one pose is worth, so far
        self.snapshots = RestSnapshots()

    def add(self, frame: Frame) -> None:
        """Analyse one frame; the first ``SURVEY_FRAMES`` are kept to solve the camera's pose first.

        Raises :class:`InputFileError` naming the camera file when the stream's frames are another
        size, and :class:`SurveyError` when the floor markers do not give the pose.
        """
        check_frame_size(frame.gray.shape[1], frame.gray.shape[0], self.intrinsics, self.cfg.camera_path,
                         "the stream")
        if self.tracker is None:
            self._pending.append(frame)
            if len(self._pending) < SURVEY_FRAMES:
                return
            self._start()
            return
        self._observe(frame)

    def _start(self) -> None:
        """The floor surveyed with the camera file's lens, and tracking begun with it; the start's
        lens (the board views and the floor markers, no rest yet) is refined on the refiner's
        thread meanwhile and taken in as every later refinement is, so that no frame waits for
        it (a bundle adjustment of a lens clip's views takes seconds on a small machine)."""
        frames = [(f"live frame at {f.t_s:.2f} s", f.gray) for f in self._pending]
        self._floor = list(floor_detections(iter(frames), self.cfg, self.intrinsics))
        self._file_survey = solve_floor(self.cfg, self.intrinsics, self._floor, Path("live"))
        self.survey = self._file_survey
        self.tracker = tracker_for(self.cfg, self._file_survey.camera)
        self._refining = self._worker().submit(_refined, self.cfg, self._file_survey, self._floor, [], [],
                                               self.lens_source)
        pending, self._pending = self._pending, []
        for f in pending:
            self._observe(f)

    def _worker(self) -> ThreadPoolExecutor:
        if self._refiner is None:
            self._refiner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="live lens")
        return self._refiner

    def _observe(self, frame: Frame) -> None:
        assert self.tracker is not None
        if self._refining is not None and self._refining.done():
            self._adopt(self._refining)
        o = self.tracker.observe(len(self.observations), frame.t_s, frame.gray)
        self.observations.append(o)
        self.snapshots.offer(o.frame, frame.t_s, frame.gray, o.corners_px if o.seen else None)
        self.state.t_s, self.state.seen = frame.t_s, o.seen
        if frame.t_s - self._last_segment_t >= 0.5:
            self._last_segment_t = frame.t_s
            self._segment(final=False)

    def _segment(self, *, final: bool) -> list[RunResult]:
        if self.survey is None or len(self.observations) < 3:
            return []
        motions = motions_of(self.observations, self.survey, self.cfg) if final else self._motions_so_far()
        # A run is reported once its stop pose has been averaged over long enough.
        settled = None if final else self.observations[-1].t_s - self.announce_rest_s
        lens, h = self._lens, self.cfg.robot_marker.height_mm
        sigma = None if lens is None else lambda a, b: lens.run_sigma_mm(a, b, h)
        runs, _ = runs_from_motions(motions, self.cfg, self.survey, settled_by_s=settled, lens_sigma=sigma,
                                    survey_in_lens=lens is not None and lens.refined)
        self.state.moving = bool(motions) and motions[-1].stop is None
        self.state.runs = runs
        while self._announced < len(runs):
            self.on_run(self._announced, runs[self._announced])
            self._announced += 1
        self._motions = motions
        # A new rest to measure a frame's scatter by, or a new run to measure the inputs' share by.
        evidence = (sum((m.start is not None) + (m.stop is not None) for m in motions), len(runs))
        if evidence != self._sigma_evidence:
            self._sigma_evidence = evidence
            partial = self.so_far(Path("live"), "live")
            if partial is not None:
                self.pose_sigma = pose_sigma(replace(partial, lens=lens), self.cfg)
        if not final and self._announced > self._refined_runs:
            self._refine_in_background()
        return runs

    def _motions_so_far(self) -> list[Motion]:
        """The motions of the track: the complete ones kept from before, the rest segmented anew
        from a little before the rest they started from. Segmenting the whole track twice a
        second would grow with the session (0.13 s a time after 5 minutes of 1080p, on this
        2-core machine) until it cost frames; the end segments the whole track once, as analyze."""
        assert self.survey is not None
        window = self.observations[self._anchor:]
        fresh = motions_of(window, self.survey, self.cfg) if len(window) >= 3 else []
        if self._frozen:   # the window reaches back into the last kept motion: not twice
            fresh = [m for m in fresh if m.t_start_s > self._frozen[-1].t_stop_s]
        self._freeze(fresh, until_s=self.observations[-1].t_s)
        return self._frozen + fresh[self._kept:]

    def _freeze(self, motions: list[Motion], *, until_s: float, again: bool = False) -> None:
        """Keep every motion of ``motions`` (segmented from frames up to ``until_s``) whose stop
        rest has ended: another motion began after it longer ago than a gap or a flicker could
        still join the two rests into one. The window of the next segmentation starts a rest
        detection window before that rest. With ``again``, what was kept is replaced (a new lens
        has mapped the track anew)."""
        if again:
            self._frozen, self._anchor = [], 0
        self._kept = 0
        a = self.cfg.analysis
        horizon = until_s - (a.max_gap_s + a.window_s + a.settle_s)
        done = [i for i in range(len(motions) - 1)
                if motions[i].stop is not None and motions[i + 1].t_start_s < horizon]
        if not done:
            return
        j = done[-1]
        self._frozen = self._frozen + motions[:j + 1]
        self._kept = j + 1
        stop = motions[j].stop
        assert stop is not None
        since = stop.t_from_s - a.window_s - a.settle_s
        self._anchor = bisect.bisect_left(self.observations, since, key=lambda o: o.t_s)

    def _refine_in_background(self) -> None:
        """Refine the lens with the rests so far on the refiner's thread, one refinement at a time
        (a run that ends meanwhile is taken in by the next)."""
        if self._refining is not None or self._file_survey is None or not self.lens_source.usable \
                or self.cfg.lens.refine is not LensRefinement.SESSION:
            return
        self._refined_runs = self._announced
        self._refining = self._worker().submit(_refined, self.cfg, self._file_survey, self._floor,
                                               list(self.observations), list(self._motions), self.lens_source)

    def _adopt(self, done: Future[_Refinement]) -> None:
        """The lens a background refinement gave (the start's first): the frames so far mapped
        again with it, the frames to come mapped with it (their corners are still refined with
        the lens the tracking started with, as analyze refines with the camera file's and maps
        with the session's)."""
        self._refining = None
        starting = self._start_lens is None
        try:
            refinement = done.result()
        except Exception as err:   # a refinement that fails must not end a live session: the lens stays
            log.warning("live: the lens refinement %s failed (%s); the runs go on with the lens before it",
                        "at the start" if starting else f"after run {self._refined_runs - 1}", err)
            return
        lens = refinement.lens
        if starting:
            self._start_lens = self._lens = lens
        if not lens.refined or self._file_survey is None or self.tracker is None:
            return
        self._lens = lens
        self.survey = refined_survey(self._file_survey, lens)
        self.tracker.camera = lens.camera
        # The refiner mapped the frames it was given and segmented them; the frames since are few.
        n = len(refinement.observations)
        self.observations = refinement.observations + remap(self.observations[n:], lens.camera, self.cfg)
        until = refinement.observations[-1].t_s if refinement.observations else -math.inf
        self._freeze(refinement.motions, until_s=until, again=True)

    def settle(self) -> None:
        """Wait for a lens refinement under way (the start's too) and take its lens (the next
        frame would)."""
        if self._refining is not None:
            self._adopt(self._refining)

    @property
    def start_lens(self) -> SessionLens | None:
        """The lens refined from the start's evidence (the board views and the floor markers);
        None until that refinement is in."""
        return self._start_lens

    @property
    def starting(self) -> bool:
        """Whether the start's lens is still being refined (the floor is surveyed already)."""
        return self._start_lens is None and self._refining is not None

    @property
    def lens(self) -> SessionLens | None:
        """The lens the runs reported now are measured with: the start's, refined after each run."""
        return self._lens

    @property
    def last(self) -> Observation | None:
        """The latest frame's observation; None while the floor is being surveyed."""
        return self.observations[-1] if self.tracker is not None and self.observations else None

    def so_far(self, path: Path, set_name: str) -> VideoAnalysis | None:
        """The runs reported so far, without segmenting again."""
        if self.survey is None:
            return None
        return VideoAnalysis(path, set_name, self.survey, self.observations, self._motions, self.state.runs,
                             None, snapshots=self.snapshots)

    def finish(self, path: Path, set_name: str, error: str | None) -> VideoAnalysis | None:
        """The whole track segmented once more, as station analyze does, and measured with the lens
        the session refined (the runs reported live used the camera file's); None if nothing was
        seen."""
        if self.tracker is None and self._pending:
            self._start()
        if self._start_lens is None:   # the start's lens, for what the session reports of it
            self.settle()
        if self._refiner is not None:   # the final refinement below takes in every rest
            self._refiner.shutdown(wait=True, cancel_futures=True)
            self._refiner, self._refining = None, None
        if self.survey is None or self._file_survey is None:
            return None
        self._segment(final=True)   # the live state's last word
        cfg = self.cfg
        m = measure_with_session_lens(cfg, self._file_survey, self._floor, self.observations, self._motions,
                                      self.lens_source)
        notes = list(m.notes)
        over = over_lens_limit(cfg, m)
        if over is not None:   # the runs were reported already: kept, flagged, and said
            notes.append(over)
        return VideoAnalysis(path, set_name, m.survey, m.observations, m.motions, m.runs, error, tuple(notes),
                             m.lens, snapshots=self.snapshots, camera_file_runs=tuple(m.camera_file_runs),
                             refused=None if over is None else f"{path}: {over}")


@dataclass(frozen=True)
class _Refinement:
    """A refinement's lens, and the frames it was given mapped with it and segmented (on the
    refiner's thread: at the end of a long session the track is long)."""

    lens: SessionLens
    observations: list[Observation]
    motions: list[Motion]


def _refined(cfg: StationConfig, survey: SurveyResult, floor: list[dict[int, NDArray[np.float64]]],
             observations: list[Observation], motions: list[Motion], source: LensSource) -> _Refinement:
    lens = self_calibrate(cfg, survey, floor, observations, motions, source)
    if not lens.refined or not observations:
        return _Refinement(lens, [], [])
    mapped = remap(observations, lens.camera, cfg)
    return _Refinement(lens, mapped, motions_of(mapped, refined_survey(survey, lens), cfg))


@dataclass(frozen=True)
class LiveOutcome:
    """How a live session ended: its final analysis (None when no frame was analysed), the
    capture's statistics, and whether Ctrl-C ended it; ``analyses``: with several robots in the
    arena, each robot's (the first is ``analysis``).
    """

    analysis: VideoAnalysis | None     # None when no frame was analysed
    stats: CaptureStats
    interrupted: bool
    analyses: tuple[VideoAnalysis, ...] = ()


def run_live(source: Source, cfg: StationConfig, intrinsics: Intrinsics, *, db: Path, set_name: str,
             record_dir: Path | None, realtime: bool, reconnects: int, command: str,
             on_run: Callable[[str, int, RunResult], None], on_message: Callable[[str], None],
             on_status: Callable[[LiveState, CaptureStats], None] | None = None,
             lens_source: LensSource | None = None, view: View | None = None,
             poses: PoseFeed | None = None) -> LiveOutcome:
    """One live session into the run log ``db``: every run is stored the moment it is reported,
    under a provisional key, and at the end the whole session under the recording's hash.

    Every robot of the arena (``cfg.fleet()``) has an analysis of its own, fed every frame: its
    runs go to its set and are stored under the key and its name; ``on_run`` is told the
    robot's name ("" for a robot alone). ``view``: a live view (:mod:`station.present.liveview`)
    handed every frame, and the first robot's runs and status. ``poses``: the feed each frame's
    pose of the first robot is published to as soon as it is tracked, and the session's end.
    """
    session = f"{PROVISIONAL}{uuid.uuid4()}"
    writer = SessionWriter(db, config_snapshots(cfg.path, cfg), command)
    members = cfg.fleet()
    several = len(members) > 1

    def store(result: VideoAnalysis, key: str, replaces: str | None = None) -> None:
        writer.store(result, config=cfg.path, key=key, replaces=replaces,
                     robot=result.robot if several else None)

    def reporter(index: int) -> Callable[[int, RunResult], None]:
        member = members[index]

        def reported(i: int, run: RunResult) -> None:
            on_run(member.name, i, run)
            if view is not None and index == 0:
                view.run_ended(i, run)
            # Filed under the recording from the first run on: a session killed before its end
            # leaves runs that a later analysis of that recording replaces, not doubles.
            where = capture.stats.segments[0] if capture.stats.segments else Path(source.url)
            partial = analyses[index].so_far(where, member.set_in(set_name))
            if partial is not None:
                store(replace(partial, robot=member.name), session)
        return reported

    capture = Capture(source, record_dir, realtime=realtime, reconnects=reconnects, on_message=on_message)
    # One analysis per robot of the arena, each fed every frame; the view shows the first.
    analyses = [LiveAnalysis(m.cfg, intrinsics, on_run=reporter(i), lens_source=lens_source)
                for i, m in enumerate(members)]
    analysis = analyses[0]
    capture.start()
    last_status, interrupted = -1.0, False
    try:
        while (frame := capture.frames.get()) is not None:
            for a in analyses:
                a.add(frame)
            if poses is not None:
                _send_pose(poses, analysis, frame)
            if view is not None:
                _show(view, analysis, frame)
            if frame.t_s - last_status >= 0.5:
                last_status = frame.t_s
                if on_status is not None:
                    on_status(analysis.state, capture.stats)
                if view is not None:
                    view.set_status(_view_status(capture.stats, source))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        capture.stop()
        capture.join(timeout=10.0)
        if poses is not None:
            poses.end(len(analysis.state.runs))
    recording = capture.stats.segments[0] if capture.stats.segments else None
    finals = []
    for member, a in zip(members, analyses, strict=True):
        final = a.finish(recording or Path(source.url), member.set_in(set_name), capture.stats.error)
        if final is not None:
            final = replace(final, robot=member.name)
            base = file_sha256(recording) if recording is not None else session
            store(final, base, replaces=session)
            finals.append(final)
    first = finals[0] if finals and finals[0].robot == members[0].name else None
    if view is not None:
        view.set_status(_view_status(capture.stats, source))
        if first is not None:
            view.replace_runs(first.runs)
        for final in finals:
            for note in final.notes:
                view.note(note)
        view.finished = True
    return LiveOutcome(first, capture.stats, interrupted, tuple(finals))


def _send_pose(poses: PoseFeed, analysis: LiveAnalysis, frame: Frame) -> None:
    """The frame's pose to the stream as soon as it is tracked. The frames the survey is solved
    from (the first second or two) are tracked all at once after it: of those only the last is
    sent, since a controller wants the pose now, not a backlog."""
    o = analysis.last
    if o is None or o.t_s != frame.t_s:
        return
    state = "lost" if not o.seen else "moving" if _moving(analysis) else "rest"
    sigma = analysis.pose_sigma
    poses.publish(pose_message(o.frame, o.t_s, frame.captured_unix_s, seen=o.seen, x_mm=o.x_mm, y_mm=o.y_mm,
                               heading_rad=o.heading_rad, sigma_mm=sigma.position_mm,
                               sigma_heading_rad=sigma.heading_rad, state=state,
                               runs=len(analysis.state.runs)))


def _moving(analysis: LiveAnalysis) -> bool:
    """Whether the marker moved faster than a rest allows ([analysis] rest_speed_mm_s) over the
    last [analysis] window_s of frames: the stream's word, at once; the runs are the
    segmentation's."""
    a = analysis.cfg.analysis
    last = analysis.observations[-1]
    back = last
    for o in reversed(analysis.observations):
        if last.t_s - o.t_s > a.window_s:
            break
        if o.seen:
            back = o
    dt = last.t_s - back.t_s
    return dt > 0 and math.hypot(last.x_mm - back.x_mm, last.y_mm - back.y_mm) / dt > a.rest_speed_mm_s


def _show(view: View, analysis: LiveAnalysis, frame: Frame) -> None:
    """Hand the view the frame; the survey once, when the analysis has solved it."""
    if analysis.survey is not None and not analysis.starting and not view.has_survey:
        view.set_survey(analysis.survey, analysis.start_lens)   # None when its refinement failed
    view.show(frame.t_s, frame.gray, analysis.last)


def _view_status(stats: CaptureStats, source: Source) -> ViewStatus:
    size = 0
    for p in stats.segments:
        with contextlib.suppress(OSError):
            size += p.stat().st_size
    return ViewStatus(stats.dropped, size, stats.reconnects, source.url)
