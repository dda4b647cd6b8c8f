"""``station survey``: the camera's floor pose from the surveyed floor markers in a video or image."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from station import __version__
from station.app.selfcal import LensSource, SessionLens, self_calibrate
from station.app.steps import SURVEY_FRAMES, floor_detections, solve_floor
from station.core.camera import Intrinsics
from station.io.camerafile import load_camera
from station.io.config import StationConfig, snapshot
from station.io.frames import iter_source
from station.io.surveyfile import write_survey_file
from station.vision.survey import SurveyResult


def survey(cfg: StationConfig, source: Path, *, intrinsics: Intrinsics | None = None,
           frames: int = SURVEY_FRAMES, out: Path | None = None) -> SurveyResult:
    """Solve the camera pose from the floor markers seen in ``source`` (its first ``frames`` frames).

    ``intrinsics``: the lens; default the config's camera file. ``out``: a survey file to write.
    Raises :class:`SurveyError` when too few surveyed markers are seen.
    """
    done = survey_and_lens(cfg, source, camera_file=None, intrinsics=intrinsics, frames=frames, out=out)
    return done.result


@dataclass(frozen=True, eq=False)
class Surveyed:
    """A survey, and what the camera file's board views and the floor markers say of the lens's
    millimetres before any run (``lens.refined`` False when the file keeps no views)."""

    result: SurveyResult
    lens: SessionLens

    def as_json(self) -> dict[str, Any]:
        """``station survey --json``: the survey's report and what it says of the lens."""
        return {**self.result.report(), "lens": self.lens.as_json()}


def survey_and_lens(cfg: StationConfig, source: Path, *, camera_file: Path | None,
                    intrinsics: Intrinsics | None = None, frames: int = SURVEY_FRAMES,
                    out: Path | None = None) -> Surveyed:
    """:func:`survey`, and the lens refined with the board views kept beside ``camera_file``
    and the floor markers: its expected mapping error on the robot marker's plane over the floor
    markers' area, which the session's rests will then narrow. The survey file keeps the pose
    the camera file's lens gives (analyze refines per video)."""
    report = None
    if intrinsics is None:
        camera_file = camera_file or cfg.camera_path
        intrinsics, report = load_camera(camera_file)
    detections = list(floor_detections(iter_source(source, max_frames=frames), cfg, intrinsics))
    result = solve_floor(cfg, intrinsics, detections, source, with_points=True)
    if out is not None:
        write_survey(out, result, cfg, source)
    lens_source = LensSource.read(camera_file, report) if camera_file is not None else LensSource()
    return Surveyed(result, self_calibrate(cfg, result, detections, [], [], lens_source))


def write_survey(path: Path, result: SurveyResult, cfg: StationConfig, source: Path) -> None:
    """The survey file: the camera pose, the lens it was solved with, its residuals, the config
    that produced it, and the first view of ``source`` to check later recordings against."""
    _, first = next(iter_source(source, max_frames=1))
    report = {"source": str(source), "station_version": __version__,
              "date": datetime.now(UTC).isoformat(timespec="seconds"), **result.report()}
    write_survey_file(path, result.camera.pose, result.camera.intrinsics, report, snapshot(cfg), first)
