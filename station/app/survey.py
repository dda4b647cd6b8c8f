"""``station survey``: the camera's floor pose from the surveyed floor markers in a video or image."""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from station import __version__
from station.app.steps import SURVEY_FRAMES, floor_detections, solve_floor
from station.core.camera import Intrinsics
from station.io.camerafile import load_camera, pose_to_dict
from station.io.config import StationConfig, snapshot
from station.io.frames import iter_source
from station.io.tomlio import dump_toml
from station.vision.survey import SurveyResult


def survey(cfg: StationConfig, source: Path, *, intrinsics: Intrinsics | None = None,
           frames: int = SURVEY_FRAMES, out: Path | None = None) -> SurveyResult:
    """Solve the camera pose from the floor markers seen in ``source`` (its first ``frames`` frames).

    ``intrinsics``: the lens; default the config's camera file. ``out``: a survey file to write.
    Raises :class:`SurveyError` when too few surveyed markers are seen.
    """
    if intrinsics is None:
        intrinsics, _ = load_camera(cfg.camera_path)
    detections = floor_detections(iter_source(source, max_frames=frames), cfg, intrinsics)
    result = solve_floor(cfg, intrinsics, detections, source)
    if out is not None:
        write_survey(out, result, cfg, source)
    return result


def write_survey(path: Path, result: SurveyResult, cfg: StationConfig, source: Path) -> None:
    """The survey file: the camera pose, its residuals, and the config that produced it."""
    data: dict[str, Any] = {
        "pose": pose_to_dict(result.camera.pose),
        "survey": {"source": str(source), "station_version": __version__,
                   "date": datetime.now(UTC).isoformat(timespec="seconds"), **result.report()},
        "config": snapshot(cfg),
    }
    dump_toml(_toml_safe(data), path, header="Camera pose in the floor frame, written by station survey.")


def _toml_safe(v: Any) -> Any:
    """TOML has no NaN literal every reader accepts: non-finite numbers are written as text."""
    if isinstance(v, Mapping):
        return {k: _toml_safe(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_toml_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v
