"""``station analyze``: videos in, measured runs out.

For each video: solve the camera's floor pose from its own first frames (a camera can be
bumped between sessions), track the robot marker in every frame while another thread decodes
ahead, extract runs and rejected motions, and measure each run. Nothing here prints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from station.calib.survey import SurveyResult
from station.config import StationConfig
from station.detect import MarkerDetector
from station.errors import InputFileError, VideoError
from station.frames import iter_source
from station.geometry.camera import Intrinsics
from station.io import detcache
from station.io.encoders import read_encoder_log
from station.io.video import VIDEO_SUFFIXES, VideoReader, read_ahead
from station.measure import RunResult, measure_run
from station.odometry import EncoderLog, odometry_run
from station.pipeline import SURVEY_FRAMES, floor_detections, solve_floor
from station.segment import Motion, Track, extract_motions
from station.track import MarkerTracker, Miss, Observation, missing, observation_from_corners

Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class VideoAnalysis:
    path: Path
    set_name: str
    survey: SurveyResult
    observations: list[Observation]
    motions: list[Motion]
    runs: list[RunResult]
    decode_error: str | None
    notes: tuple[str, ...] = ()   # what a user should know about this video's results

    @property
    def frames(self) -> int:
        return len(self.observations)

    @property
    def frames_with_marker(self) -> int:
        return sum(o.seen for o in self.observations)

    @property
    def rejected(self) -> list[Motion]:
        return [m for m in self.motions if not m.is_run]


def find_videos(path: Path) -> list[Path]:
    """A video, or every video below a folder (recursively), sorted."""
    if not path.exists():
        raise InputFileError(path, "not found")
    if path.is_file():
        if path.suffix.lower() not in VIDEO_SUFFIXES:
            raise InputFileError(path, f"not a video file (expected {', '.join(VIDEO_SUFFIXES)})")
        return [path]
    videos = sorted(p for p in path.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file()
                    and "calibration" not in p.relative_to(path).parts)
    if not videos:
        raise InputFileError(path, "holds no videos")
    return videos


def set_name_for(video: Path, root: Path, cfg: StationConfig) -> str:
    """The config's set, else the video's folder below ``root`` (e.g. before/), else the root's name."""
    if cfg.set:
        return cfg.set
    if root.is_dir() and video.parent != root:
        return video.parent.relative_to(root).parts[0]
    return (root if root.is_dir() else video.parent).resolve().name


def track_video(path: Path, cfg: StationConfig, intrinsics: Intrinsics, camera_survey: SurveyResult, *,
                progress: Progress | None = None) -> tuple[list[Observation], str | None]:
    tracker = MarkerTracker(
        camera_survey.camera, cfg.robot_marker,
        MarkerDetector(cfg.robot_marker.dictionary, cfg.detector.corner_refinement),
        max_speed_mm_s=cfg.analysis.max_drive_speed_mm_s,
    )  # fmt: skip
    obs: list[Observation] = []
    with VideoReader(path) as reader:
        if (reader.width_px, reader.height_px) != (intrinsics.width_px, intrinsics.height_px):
            size = f"{reader.width_px}x{reader.height_px}"
            raise InputFileError(cfg.camera_path, f"the camera file is for {intrinsics.width_px}x"
                                 f"{intrinsics.height_px} images but {path} is {size}")
        total = int(reader.fps * reader.duration_s) if reader.duration_s else 0
        for f in read_ahead(reader):
            obs.append(tracker.observe(f.index, f.t_s, f.gray))
            if progress is not None and f.index % 30 == 0:
                progress(f.index + 1, max(total, f.index + 1))
        return obs, reader.error


def to_track(obs: list[Observation], camera_height_above_marker_mm: float) -> Track:
    ratio = np.array([o.size_ratio for o in obs])
    return Track(np.array([o.t_s for o in obs]), np.array([o.x_mm for o in obs]),
                 np.array([o.y_mm for o in obs]), np.array([o.heading_rad for o in obs]),
                 camera_height_above_marker_mm * (1.0 - 1.0 / ratio))


def analyze_video(path: Path, cfg: StationConfig, intrinsics: Intrinsics, *, set_name: str,
                  progress: Progress | None = None, camera_survey: SurveyResult | None = None,
                  cache: Path | None = None) -> VideoAnalysis:
    """Analyse one video; ``camera_survey``: its floor survey, if the caller solved it already.

    ``cache``: a detection cache file (station.io.detcache); read when it is there, written when not.
    """
    encoders = encoder_log(path, cfg)   # a bad log fails before the video is decoded
    cached = detcache.load(cache) if cache is not None else None
    if cached is not None:
        if cached.size_px != (intrinsics.width_px, intrinsics.height_px):
            raise InputFileError(cfg.camera_path, f"the camera file is for {intrinsics.width_px}x"
                                 f"{intrinsics.height_px} images but {path} is {cached.size_px[0]}x"
                                 f"{cached.size_px[1]}")
        result = camera_survey or solve_floor(cfg, intrinsics, cached.floor, path)
        obs, error = replay(cached, result, cfg), cached.decode_error
    else:
        # The floor markers are needed to solve the camera, or to be cached.
        floor = [] if camera_survey is not None and cache is None else list(
            floor_detections(iter_source(path, max_frames=SURVEY_FRAMES), cfg, intrinsics))
        result = camera_survey or solve_floor(cfg, intrinsics, floor, path)
        obs, error = track_video(path, cfg, intrinsics, result, progress=progress)
        if cache is not None and obs:
            detcache.save(cache, obs, floor, error, (intrinsics.width_px, intrinsics.height_px))
    if not obs:
        raise VideoError(path, error or "no frames could be decoded")
    height = float(result.camera.pose.center_mm[2]) - cfg.robot_marker.height_mm
    motions = extract_motions(to_track(obs, height), cfg.analysis)
    r = cfg.robot
    runs, notes = [], []
    for m in motions:
        if not (m.is_run and m.start is not None and m.stop is not None):
            continue
        odo = None if encoders is None else odometry_run(
            encoders, m.start, m.stop, d_left_mm=r.wheel_diameter_left_mm,
            d_right_mm=r.wheel_diameter_right_mm, separation_mm=r.wheel_separation_mm)
        if encoders is not None and odo is None:
            notes.append(f"the encoder log does not cover the run at {m.t_start_s:.1f}-{m.t_stop_s:.1f} s: "
                         "it has no wheel rotations or odometry")
        runs.append(measure_run(cfg.protocol.kind, m.start, m.stop, m.t_start_s, m.t_stop_s,
                                length_mm=cfg.protocol.length_mm, survey_sigma_mm=result.rms_mm,
                                odometry=odo))
    return VideoAnalysis(path, set_name, result, obs, motions, runs, error, tuple(notes))


def replay(cached: detcache.CachedDetections, camera_survey: SurveyResult,
           cfg: StationConfig) -> list[Observation]:
    """Observations from cached corners, mapped with this survey's camera."""
    camera = camera_survey.camera
    return [observation_from_corners(camera, cfg.robot_marker, int(f), float(t), c) if miss is Miss.NONE
            else missing(int(f), float(t), miss)
            for f, t, c, miss in zip(cached.frame, cached.t_s, cached.corners_px, cached.miss, strict=True)]


def encoder_log(video: Path, cfg: StationConfig) -> EncoderLog | None:
    """The robot's wheel log beside ``video``, when ``[encoders]`` asks for one."""
    enc = cfg.encoders
    if enc is None:
        return None
    file = enc.log_for(video)
    if not file.exists():
        raise InputFileError(file, f"no encoder log for {video.name} ([encoders] in {cfg.path.name} asks for "
                             f"<video stem>{enc.suffix} beside each video)")
    return read_encoder_log(file, unit=enc.unit, ticks_per_rev=enc.ticks_per_rev,
                            time_offset_s=enc.time_offset_s, max_gap_s=enc.max_gap_s)
