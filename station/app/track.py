"""``station track``: the robot's trajectory through any motion, each pose with its sigma.

For a lab that wants ground truth for a planner, a controller or a SLAM system rather than an
odometry calibration: no protocol, no runs, no run log. Every frame of every video is tracked
and mapped as ``station analyze`` maps it (the floor survey, the session's lens refined with the
rests); a hand-moved marker, a single run or a session without ``[protocol]`` or ``[robot]`` is
normal input. What each pose is worth comes from :func:`station.app.exports.pose_sigma`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from station.app.analyze import Progress, analyze_fleet
from station.app.exports import PoseSigma, pose_sigma
from station.app.results import VideoAnalysis
from station.app.session import SessionPlan
from station.errors import StationError
from station.io.atomic import replacing
from station.io.surveyfile import SavedSurvey


@dataclass(frozen=True)
class Tracked:
    """One video tracked: its analysis (the observations mapped with the session's lens), what
    each pose is worth, and the path's length over the frames seen (mm; gaps not bridged)."""

    analysis: VideoAnalysis
    sigma: PoseSigma
    length_mm: float
    seconds: float


def track_plan(plan: SessionPlan, *, progress_for: Callable[[str], Progress | None] = lambda _: None,
               saved_survey: SavedSurvey | None = None) -> tuple[list[Tracked], list[str]]:
    """Every video of ``plan`` tracked (``saved_survey``: the camera's pose from a survey made
    earlier, for footage without floor markers); (the tracked videos, each failed video's
    problem). A single video's failure is raised."""
    out: list[Tracked] = []
    problems = [f"{video}: {why}" for video, why in plan.problems]
    for item in plan.videos:
        cfg = plan.config_of(item)
        bar = progress_for(item.video.name)
        try:
            a = analyze_fleet(item.video, cfg, plan.lens_of(item), set_name=item.set_name, progress=bar,
                              lens_source=plan.lens_source_of(item), saved_survey=saved_survey)[0]
        except StationError as err:
            if len(plan.videos) == 1:
                raise
            problems.append(f"{item.video}: {err}")
            continue
        finally:
            if bar is not None:
                bar.close()
        out.append(Tracked(a, pose_sigma(a, cfg), _length_mm(a), _seconds(a)))
    return out, problems


def _length_mm(a: VideoAnalysis) -> float:
    seen = [o for o in a.observations if o.seen]
    if len(seen) < 2:
        return 0.0
    xy = np.array([[o.x_mm, o.y_mm] for o in seen])
    frame = np.array([o.frame for o in seen])
    step = np.hypot(*np.diff(xy, axis=0).T)
    return float(step[np.diff(frame) == 1].sum())   # across a gap the path is not known


def _seconds(a: VideoAnalysis) -> float:
    t = [o.t_s for o in a.observations]
    return float(t[-1] - t[0]) if len(t) > 1 else 0.0


def tracked_json(t: Tracked) -> dict[str, object]:
    """``station track --json``: one video's figures."""
    a = t.analysis
    def finite(v: float) -> float | None:
        return v if math.isfinite(v) else None
    return {"video": str(a.path), "frames": a.frames, "frames_with_marker": a.frames_with_marker,
            "seconds": t.seconds, "length_mm": t.length_mm, "sigma_position_mm": finite(t.sigma.position_mm),
            "sigma_frame_mm": finite(t.sigma.frame_mm), "sigma_shared_mm": finite(t.sigma.shared_mm),
            "sigma_heading_deg": finite(math.degrees(t.sigma.heading_rad)), "notes": list(a.notes)}


def write_frames_csv(tracked: list[Tracked], path: Path) -> Path:
    """Every frame of every video as one CSV row: its time, pose (mm, deg) and what it is worth
    (1 sigma), empty where the marker was not seen."""
    import pandas as pd  # loaded only when a CSV is asked for

    rows = []
    for t in tracked:
        for o in t.analysis.observations:
            rows.append({"video": str(t.analysis.path), "frame": o.frame, "t_s": round(o.t_s, 6),
                         "x_mm": o.x_mm, "y_mm": o.y_mm, "heading_deg": math.degrees(o.heading_rad),
                         "sigma_mm": t.sigma.position_mm if o.seen else math.nan,
                         "sigma_heading_deg": math.degrees(t.sigma.heading_rad) if o.seen else math.nan})
    with replacing(path) as tmp:
        pd.DataFrame(rows).to_csv(tmp, index=False, float_format="%.4f")
    return path
