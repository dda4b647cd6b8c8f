"""The survey file (``survey.toml``) and its reference image: a survey made once and reused.

A lab often surveys once: floor markers laid, filmed, taken away or covered by the arena. The
survey file keeps the camera's pose, the lens it was solved with (a pose belongs to its lens),
the residuals and the config; beside it, ``<stem>.reference.png`` keeps the view the survey
saw, so a later recording can be checked for a camera that moved even with no floor marker in
sight.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.camera import Intrinsics, Pose
from station.errors import InputFileError, OutputError
from station.io.atomic import replacing
from station.io.camerafile import intrinsics_to_dict, pose_to_dict, read_intrinsics, read_pose
from station.io.frames import read_image
from station.io.tomlio import Table, dump_toml, load_toml


@dataclass(frozen=True, eq=False)
class SavedSurvey:
    """A survey read back: the pose, the lens it was solved with, its residuals, and the view."""

    path: Path
    pose: Pose
    intrinsics: Intrinsics
    rms_mm: float
    rms_px: float
    frames: int
    source: str
    reference: NDArray[np.uint8] | None      # the grey view the survey saw, when it was kept


def reference_path(survey_path: Path) -> Path:
    """Where the survey's view is kept: ``survey.reference.png`` beside ``survey.toml``."""
    return survey_path.with_suffix(".reference.png")


def write_survey_file(path: Path, pose: Pose, intrinsics: Intrinsics, survey: Mapping[str, Any],
                      config: Mapping[str, Any], reference: NDArray[np.uint8] | None) -> None:
    """The survey file and, when given, its reference image, each written whole or not at all."""
    data: dict[str, Any] = {"pose": pose_to_dict(pose), "lens": intrinsics_to_dict(intrinsics),
                            "survey": dict(survey), "config": dict(config)}
    dump_toml(_toml_safe(data), path, header="Camera pose in the floor frame, written by station survey.")
    if reference is not None:
        target = reference_path(path)
        with replacing(target) as tmp:
            if not cv2.imwrite(str(tmp), reference):
                raise OutputError(target, "the reference image could not be written")


def read_survey_file(path: Path) -> SavedSurvey:
    """A survey file written by ``station survey --out``; :class:`InputFileError` naming the file
    when it is not one, or was written before surveys kept their lens."""
    root = Table(load_toml(path), path)
    if "pose" not in root or "survey" not in root:
        raise InputFileError(path, "not a survey file (no [pose] and [survey]): write one with "
                                   "station survey VIDEO_OR_IMAGE --out survey.toml")
    if "lens" not in root:
        raise InputFileError(path, "the survey does not say which lens it was solved with (written by an "
                                   "older station): run station survey again")
    pose = read_pose(root.table("pose"))
    intrinsics = read_intrinsics(root.table("lens"))
    s = root.raw("survey", {})
    ref = reference_path(path)
    return SavedSurvey(path, pose, intrinsics, _number(s, "rms_mm"), _number(s, "rms_px"),
                       int(_number(s, "frames")), str(s.get("source", "")),
                       read_image(ref) if ref.exists() else None)


def _number(table: Mapping[str, Any], key: str) -> float:
    try:
        return float(table.get(key, math.nan))
    except (TypeError, ValueError):
        return math.nan


def _toml_safe(v: Any) -> Any:
    """TOML has no NaN literal every reader accepts: non-finite numbers are written as text."""
    if isinstance(v, Mapping):
        return {k: _toml_safe(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_toml_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v
