"""Compositions of the pure parts with files: what each command does, minus the printing."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station import __version__
from station.calib.lens import LensCalibration, calibrate_from_frames
from station.calib.survey import SurveyResult, solve_survey
from station.config import StationConfig, snapshot
from station.detect import MarkerDetector
from station.errors import InputFileError
from station.frames import is_video, iter_source
from station.geometry.camera import Intrinsics
from station.io.camerafile import load_camera, pose_to_dict, save_camera
from station.io.tomlio import dump_toml
from station.refine import refine_marker_corners
from station.targets import CharucoSpec

log = logging.getLogger(__name__)


def calibrate_camera(source: Path, board: CharucoSpec, out: Path | None, *, max_views: int = 150,
                     min_views: int = 4, min_coverage: float = 0.3) -> LensCalibration:
    """Calibrate the lens from a video or a folder of images; write ``out`` if given."""
    video = source.is_file() and is_video(source)
    # A long video holds thousands of near-identical frames: look at about 600 of them.
    stride = 1
    if video:
        from station.io.video import probe

        info = probe(source)
        stride = max(1, (info.frames or 0) // 600)
    frames = iter_source(source, stride=stride)
    cal = calibrate_from_frames(frames, board, consecutive=video and stride <= 2, max_views=max_views,
                                min_views=min_views, min_coverage=min_coverage, source=str(source))
    if out is not None:
        report = {"source": str(source), "board": board.name, "station_version": __version__,
                  "date": datetime.now(UTC).isoformat(timespec="seconds"), **cal.report()}
        save_camera(out, cal.intrinsics, report)
    return cal


def floor_detections(frames: Iterator[tuple[str, NDArray[np.uint8]]], cfg: StationConfig,
                     intrinsics: Intrinsics) -> Iterator[dict[int, NDArray[np.float64]]]:
    """Edge-refined corners of the floor markers in each frame."""
    detector = MarkerDetector(cfg.floor.dictionary, cfg.detector.corner_refinement)
    wanted = {m.id for m in cfg.floor.markers}
    for label, gray in frames:
        if (gray.shape[1], gray.shape[0]) != (intrinsics.width_px, intrinsics.height_px):
            size = f"{gray.shape[1]}x{gray.shape[0]}"
            raise InputFileError(cfg.camera_path, f"the camera file is for {intrinsics.width_px}x"
                                 f"{intrinsics.height_px} images but {label} is {size}")
        found: dict[int, NDArray[np.float64]] = {}
        for mid, c in detector.detect(gray).as_dict().items():
            if mid not in wanted:
                continue
            refined = refine_marker_corners(gray, c, intrinsics)
            found[mid] = refined if refined is not None else c
        yield found


SURVEY_FRAMES = 30   # the first frames of a video, in which the floor markers are found


def survey(cfg: StationConfig, source: Path, *, intrinsics: Intrinsics | None = None,
           frames: int = SURVEY_FRAMES, out: Path | None = None) -> SurveyResult:
    """Solve the camera pose from the floor markers seen in ``source`` (first ``frames`` frames)."""
    if intrinsics is None:
        intrinsics, _ = load_camera(cfg.camera_path)
    detections = floor_detections(iter_source(source, max_frames=frames), cfg, intrinsics)
    result = solve_floor(cfg, intrinsics, detections, source)
    if out is not None:
        write_survey(out, result, cfg, source)
    return result


def solve_floor(cfg: StationConfig, intrinsics: Intrinsics,
                detections: Iterable[dict[int, NDArray[np.float64]]], source: Path) -> SurveyResult:
    """The camera's pose from floor-marker detections (pixels) and the surveyed positions."""
    return solve_survey(intrinsics, cfg.floor_corners_mm(), detections, outlier_mm=cfg.floor.outlier_mm,
                        z_mm=cfg.floor.z_mm, source=str(source))


def write_survey(path: Path, result: SurveyResult, cfg: StationConfig, source: Path) -> None:
    data: dict[str, Any] = {
        "pose": pose_to_dict(result.camera.pose),
        "survey": {"source": str(source), "station_version": __version__,
                   "date": datetime.now(UTC).isoformat(timespec="seconds"), **result.report()},
        "config": snapshot(cfg),
    }
    dump_toml(_finite(data), path, header="Camera pose in the floor frame, written by station survey.")


def _finite(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    return v
