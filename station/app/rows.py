"""Runs and rejected motions as the rows ``station analyze --json`` and ``--csv`` give.

Floor-frame poses in mm and degrees (rounded to what the measurement resolves: 1 um, 1e-4 deg),
run-frame errors in mm.
"""

from __future__ import annotations

import math
from typing import TypedDict

from station.app.results import VideoAnalysis
from station.core.measure import RunKind, RunResult


class PoseRow(TypedDict):
    """A floor-frame pose: mm and degrees."""

    x_mm: float
    y_mm: float
    heading_deg: float


class RunJson(TypedDict):
    """One run of ``station analyze --json``."""

    video: str
    set: str
    index: int
    kind: str
    t_start_s: float
    t_stop_s: float
    start: PoseRow
    stop: PoseRow
    x_e_mm: float
    y_e_mm: float
    dtheta_deg: float
    chord_deg: float | None
    radial_mm: float
    sigma_mm: float               # of x_e
    lateral_sigma_mm: float       # of y_e
    direction_deg: float | None   # a translation's commanded direction (omni, mecanum)
    turn_deg: float | None        # a rotation's commanded turn


class RejectedJson(TypedDict):
    """One motion that was not a run, with the reason."""

    video: str
    t_start_s: float
    t_stop_s: float
    reason: str


def _pose(x: float, y: float, heading_rad: float) -> PoseRow:
    return {"x_mm": round(x, 3), "y_mm": round(y, 3), "heading_deg": round(math.degrees(heading_rad), 4)}


def run_rows(a: VideoAnalysis) -> list[RunJson]:
    """The runs of one video."""
    return [_run_row(a, i, r) for i, r in enumerate(a.runs)]


def _run_row(a: VideoAnalysis, index: int, r: RunResult) -> RunJson:
    return {
        "video": str(a.path), "set": a.set_name, "index": index, "kind": r.kind.value,
        "t_start_s": round(r.t_start_s, 3), "t_stop_s": round(r.t_stop_s, 3),
        "start": _pose(r.start.x_mm, r.start.y_mm, r.start.heading_rad),
        "stop": _pose(r.stop.x_mm, r.stop.y_mm, r.stop.heading_rad),
        "x_e_mm": round(r.x_e_mm, 3), "y_e_mm": round(r.y_e_mm, 3),
        "dtheta_deg": round(math.degrees(r.dtheta_rad), 4),
        "chord_deg": None if math.isnan(r.chord_rad) else round(math.degrees(r.chord_rad), 4),
        "radial_mm": round(r.radial_mm, 3), "sigma_mm": round(r.sigma_mm, 4),
        "lateral_sigma_mm": round(r.lateral_sigma_mm, 4),
        "direction_deg": r.direction_deg if r.kind is RunKind.TRANSLATION else None,
        "turn_deg": r.turn_deg if r.kind is RunKind.ROTATION else None,
    }


def rejected_rows(a: VideoAnalysis) -> list[RejectedJson]:
    """The motions of one video that were not runs, each with its reason."""
    return [{"video": str(a.path), "t_start_s": round(m.t_start_s, 3), "t_stop_s": round(m.t_stop_s, 3),
             "reason": m.reason} for m in a.rejected]


def flat_run(row: RunJson) -> dict[str, object]:
    """A run row with its start and stop poses flattened (``start_x_mm``, ...), for CSV."""
    out: dict[str, object] = {k: v for k, v in row.items() if k not in ("start", "stop")}
    for end in ("start", "stop"):
        pose: PoseRow = row["start"] if end == "start" else row["stop"]
        for k, v in pose.items():
            out[f"{end}_{k}"] = v
    return out
