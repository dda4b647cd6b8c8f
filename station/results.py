"""Analysis results as rows: for JSON, CSV, the run log and the TUM trajectory format."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from station.analyze import VideoAnalysis
from station.io.runlog import RunLog, VideoRecord, file_sha256
from station.measure import RunResult


def _pose(x: float, y: float, heading_rad: float) -> dict[str, float]:
    return {"x_mm": round(x, 3), "y_mm": round(y, 3), "heading_deg": round(math.degrees(heading_rad), 4)}


def run_rows(a: VideoAnalysis) -> list[dict[str, Any]]:
    """The runs of one video, in the shape of ``station analyze --json``."""
    return [_run_row(a, i, r) for i, r in enumerate(a.runs)]


def _run_row(a: VideoAnalysis, index: int, r: RunResult) -> dict[str, Any]:
    return {
        "video": str(a.path), "set": a.set_name, "index": index, "kind": r.kind.value,
        "t_start_s": round(r.t_start_s, 3), "t_stop_s": round(r.t_stop_s, 3),
        "start": _pose(r.start.x_mm, r.start.y_mm, r.start.heading_rad),
        "stop": _pose(r.stop.x_mm, r.stop.y_mm, r.stop.heading_rad),
        "x_e_mm": round(r.x_e_mm, 3), "y_e_mm": round(r.y_e_mm, 3),
        "dtheta_deg": round(math.degrees(r.dtheta_rad), 4),
        "chord_deg": None if math.isnan(r.chord_rad) else round(math.degrees(r.chord_rad), 4),
        "radial_mm": round(r.radial_mm, 3), "sigma_mm": round(r.sigma_mm, 4),
    }


def rejected_rows(a: VideoAnalysis) -> list[dict[str, Any]]:
    return [{"video": str(a.path), "t_start_s": round(m.t_start_s, 3), "t_stop_s": round(m.t_stop_s, 3),
             "reason": m.reason} for m in a.rejected]


def flat_run(row: dict[str, Any]) -> dict[str, Any]:
    """A run row with its start and stop poses flattened, for CSV."""
    out = {k: v for k, v in row.items() if k not in ("start", "stop")}
    for end in ("start", "stop"):
        for k, v in row[end].items():
            out[f"{end}_{k}"] = v
    return out


def db_rows(a: VideoAnalysis) -> tuple[list[Mapping[str, Any]], list[tuple[float, float, str]]]:
    rejected = [(m.t_start_s, m.t_stop_s, m.reason) for m in a.rejected]
    return [db_row(i, r) for i, r in enumerate(a.runs)], rejected


def db_row(i: int, r: RunResult) -> dict[str, Any]:
    """One run as the run log stores it."""
    return {
        "idx": i, "kind": r.kind.value, "t_start_s": r.t_start_s, "t_stop_s": r.t_stop_s,
        "start_x_mm": r.start.x_mm, "start_y_mm": r.start.y_mm, "start_heading_rad": r.start.heading_rad,
        "stop_x_mm": r.stop.x_mm, "stop_y_mm": r.stop.y_mm, "stop_heading_rad": r.stop.heading_rad,
        "x_s_mm": r.x_s_mm, "y_s_mm": r.y_s_mm, "x_e_mm": r.x_e_mm, "y_e_mm": r.y_e_mm,
        "radial_mm": r.radial_mm, "dtheta_rad": r.dtheta_rad,
        "chord_rad": None if math.isnan(r.chord_rad) else r.chord_rad,
        "turned_rad": None, "sigma_mm": r.sigma_mm,
        **({} if r.odometry is None else {
            "theta_left_rad": r.odometry.theta_left_rad, "theta_right_rad": r.odometry.theta_right_rad,
            "odo_x_s_mm": _finite(r.odometry.x_s_mm), "odo_y_s_mm": _finite(r.odometry.y_s_mm),
            "odo_dtheta_rad": _finite(r.odometry.dtheta_rad)}),
    }


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def video_record(a: VideoAnalysis, sha256: str) -> VideoRecord:
    # Absolute, so that a batch re-analysis finds the video from wherever it is started.
    return VideoRecord(sha256, str(a.path.resolve()), a.set_name, a.frames, a.frames_with_marker,
                       a.decode_error, a.survey.rms_mm)


def record(log: RunLog, a: VideoAnalysis, *, session_id: int, config_id: int) -> int:
    """Store one video's analysis in the run log (replacing an earlier analysis of it)."""
    runs, rejected = db_rows(a)
    return log.store_video(video_record(a, file_sha256(a.path)), runs, rejected, session_id=session_id,
                           config_id=config_id)


def write_tum(a: VideoAnalysis, folder: Path) -> Path:
    """The axle-midpoint track as TUM lines: ``timestamp x y z qx qy qz qw`` in metres."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{a.path.stem}.tum"
    with out.open("w", encoding="utf-8") as fh:
        fh.write("# station track of " + str(a.path) + ": axle midpoint on the floor, metres\n")
        for o in a.observations:
            if not o.seen:
                continue
            half = o.heading_rad / 2.0
            fh.write(f"{o.t_s:.6f} {o.x_mm / 1000:.6f} {o.y_mm / 1000:.6f} 0.000000 "
                     f"0.000000 0.000000 {math.sin(half):.9f} {math.cos(half):.9f}\n")
    return out
