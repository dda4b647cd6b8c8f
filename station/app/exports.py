"""What ``station analyze`` hands out besides the run log: its JSON, the runs' CSV, the tracks.

Each is built here, once, from the values the use case returned; the command line only says
where to and prints. The lens maps are drawn by :mod:`station.present.lensmap`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from station.app.budget import input_budget
from station.app.results import SessionAnalysis, VideoAnalysis
from station.app.rows import RejectedJson, RunJson, flat_run, rejected_rows, run_rows
from station.app.selfcal import rests_of, session_changes_mm
from station.app.store import Timeline
from station.core.kinematics import WheelModel, dead_reckon
from station.io.atomic import output_folder, replacing
from station.io.config import EncoderSource, StationConfig
from station.io.rosbag import bag_format, read_odometry, write_truth_bag
from station.io.tum import write_poses, write_tum


def marker_height_mm(cfg: StationConfig | None, robot: str) -> float | None:
    """The height of ``robot``'s marker plane (``cfg``'s own robot, or one of its arena's), what
    its runs' lens figures are taken at; None without a config."""
    if cfg is None:
        return None
    return next((float(m.cfg.robot_marker.height_mm) for m in cfg.fleet() if m.name == robot),
                float(cfg.robot_marker.height_mm))


def runs_of(result: SessionAnalysis) -> tuple[list[RunJson], list[RejectedJson]]:
    """Every video's runs and rejected motions, as rows."""
    return ([row for a in result.analyses for row in run_rows(a)],
            [row for a in result.analyses for row in rejected_rows(a)])


def _lens_json(a: VideoAnalysis, cfg: StationConfig | None) -> dict[str, Any]:
    """A video's lens: what limits a run's end point with it (which of the lab's measurements to
    improve), and what the session's lens changed in each run ((x_e, y_e) by the camera file's
    lens alone, minus as measured)."""
    assert a.lens is not None
    height = marker_height_mm(cfg, a.robot)
    budget = {} if height is None else a.lens.budget_mm([(r.start, r.stop) for r in a.runs], height)
    return {"video": str(a.path), **a.lens.as_json(), "run_budget_mm": budget,
            "camera_file_minus_session_mm": [list(d) for d in session_changes_mm(a.runs, a.camera_file_runs)]}


def analysis_json(result: SessionAnalysis, configs: Mapping[Path, StationConfig]) -> dict[str, Any]:
    """``station analyze --json``: the runs, the rejected motions, the frames and each lens."""
    runs, rejected = runs_of(result)
    return {"runs": runs, "rejected": rejected, "frames": result.frames,
            "frames_with_marker": result.frames_with_marker,
            "lenses": [_lens_json(a, configs.get(a.path)) for a in result.analyses if a.lens is not None],
            "inputs": [_inputs_json(a, cfg) for a in result.analyses
                       if (cfg := configs.get(a.path)) is not None and a.runs],
            "clocks": [{"video": str(a.path), "robot": a.robot, "offset_s": a.clock_offset_s, "said": a.clock}
                       for a in result.analyses if a.clock_offset_s is not None]}


def _inputs_json(a: VideoAnalysis, cfg: StationConfig) -> dict[str, Any]:
    """What each of the lab's inputs leaves in the video's runs (app.budget), mm."""
    b = input_budget(cfg, a)
    assert b is not None
    return {"video": str(a.path), "robot": a.robot, "shares_mm": b.shares, "total_mm": b.total_mm,
            "largest": b.largest, "without_largest_mm": b.without_mm(b.largest), "floor": b.floor_said,
            "floor_assumed": b.floor_assumed, "height_sigma_mm": b.height_sigma_mm}


def write_runs_csv(result: SessionAnalysis, path: Path) -> Path:
    """The runs as one CSV row each, start and stop poses flattened (``start_x_mm``, ...)."""
    import pandas as pd  # loaded only when a CSV is asked for

    runs, _ = runs_of(result)
    with replacing(path) as tmp:
        pd.DataFrame([flat_run(r) for r in runs]).to_csv(tmp, index=False)
    return path


def output_stems(videos: Sequence[Path]) -> dict[Path, str]:
    """A file name stem per video for outputs written side by side into one folder: the video's
    own stem, with as many of its folders before it as it takes to tell videos of the same name
    apart (``before/session.mp4`` and ``after/session.mp4``: ``before_session``, ``after_session``)."""
    def named(video: Path, depth: int) -> str:
        folders = video.parent.parts[len(video.parent.parts) - depth:] if depth else ()
        return "_".join([*(f for f in folders if f not in ("/", "..", ".")), video.stem])

    out: dict[Path, str] = {}
    for v in videos:
        depth = 0
        while depth < len(v.parent.parts) and any(named(w, depth) == named(v, depth)
                                                   for w in videos if w != v):
            depth += 1
        out[v] = named(v, depth)
    return out


@dataclass(frozen=True)
class RunTracks:
    """One run's two TUM files, the truth and the robot's own odometry from the same start, and
    how far the odometry strays from the truth over the run (what ``evo_ape tum`` computes)."""

    video: Path
    index: int
    truth: Path
    odometry: Path
    ape_rms_mm: float
    ape_max_mm: float


def _session_odometry(a: VideoAnalysis, model: WheelModel, path: Path) -> Path | None:
    """The robot's dead reckoning over the whole video with the nominal geometry, from the first
    pose the station saw, at the frames the log covers: what its odometry believed all along
    (it knows nothing of the carry-backs, where a hand moved it: compare runs, not sessions)."""
    assert a.encoders is not None
    seen = [o for o in a.observations if o.seen]
    if not seen:
        return None
    log = a.encoders
    t = np.array([o.t_s for o in a.observations])
    t = t[(t >= max(log.t_s[0], seen[0].t_s)) & (t <= log.t_s[-1])]
    if t.size < 2:
        return None
    x, y, h = dead_reckon(model, log.at(t), (seen[0].x_mm, seen[0].y_mm, seen[0].heading_rad))
    return write_poses(t, x, y, h, path, comment=f"station: the robot's dead reckoning over {a.path} with "
                                                 "the nominal geometry, from the first pose seen, metres")


def write_tracks(result: SessionAnalysis, folder: Path,
                 configs: Mapping[Path, StationConfig] | None = None) -> tuple[list[Path], list[RunTracks]]:
    """Each video's axle-midpoint track as a TUM file in ``folder``, named after the video (and
    its folder, where two videos share a name: one never overwrites another). With the robot's
    wheel log and its config, the robot's own odometry too: over the whole video
    (``<stem>.odometry.tum``) and each run's beside its truth (``<stem>.run<i>.truth.tum``,
    ``<stem>.run<i>.odometry.tum``): dead reckoning from the wheels with the nominal geometry,
    from the run's start pose, at the truth's frames."""
    stems = output_stems([a.path for a in result.analyses])
    whole = [write_tum(a.observations, folder / f"{stems[a.path]}.tum", source=str(a.path))
             for a in result.analyses]
    runs: list[RunTracks] = []
    for a in result.analyses:
        cfg = (configs or {}).get(a.path)
        if a.encoders is None or cfg is None:
            continue
        member = next((m for m in cfg.fleet() if m.name == a.robot), None)
        model = (cfg if member is None else member.cfg).robot.model()
        session = _session_odometry(a, model, folder / f"{stems[a.path]}.odometry.tum")
        whole += [session] if session is not None else []
        frames = Timeline(a.observations)
        for i, r in enumerate(a.runs):
            seen = [o for o in frames.between(r.start.t_from_s, r.stop.t_to_s) if o.seen]
            if len(seen) < 2 or not a.encoders.covers(seen[0].t_s, seen[-1].t_s):
                continue
            t = np.array([o.t_s for o in seen])
            x, y, h = (np.array([getattr(o, k) for o in seen]) for k in ("x_mm", "y_mm", "heading_rad"))
            start = (r.start.x_mm, r.start.y_mm, r.start.heading_rad)
            ox, oy, oh = dead_reckon(model, a.encoders.at(t), start)
            stem = f"{stems[a.path]}.run{i}"
            truth = write_poses(t, x, y, h, folder / f"{stem}.truth.tum",
                                comment=f"station: run {i} of {a.path}, the tracked axle midpoint, metres")
            odo = write_poses(t, ox, oy, oh, folder / f"{stem}.odometry.tum",
                              comment=f"station: run {i} of {a.path}, the robot's dead reckoning from its "
                                      "wheels with the nominal geometry, from the run's start pose, metres")
            d = np.hypot(ox - x, oy - y)
            runs.append(RunTracks(a.path, i, truth, odo, float(np.sqrt(np.mean(d**2))), float(d.max())))
    return whole, runs


@dataclass(frozen=True)
class PoseSigma:
    """What the station states of one tracked pose (1 sigma): one frame's own scatter (mm, rad),
    measured about the rests, and what every pose of the video shares (mm: the lens and the
    survey, and with runs the marker's height and the floor too, app.budget)."""

    frame_mm: float
    heading_rad: float
    shared_mm: float

    @property
    def position_mm(self) -> float:
        parts = [v for v in (self.frame_mm, self.shared_mm) if math.isfinite(v)]
        return math.hypot(*parts) if parts else math.nan


def pose_sigma(a: VideoAnalysis, cfg: StationConfig) -> PoseSigma:
    """:class:`PoseSigma` of a video: the frames' scatter pooled over every rest of every motion
    (each axis's deviation from its rest's mean); NaN where the video has no rest to tell by."""
    frames = Timeline(a.observations)
    dx: list[float] = []
    dh: list[float] = []
    for rest in rests_of(a.motions):
        seen = [o for o in frames.between(rest.t_from_s, rest.t_to_s) if o.seen]
        if len(seen) < 3:
            continue
        x, y, h = (np.array([getattr(o, k) for o in seen]) for k in ("x_mm", "y_mm", "heading_rad"))
        dx += [*(x - x.mean()), *(y - y.mean())]
        dh += list(np.angle(np.exp(1j * (h - h.mean()))))
    budget = input_budget(cfg, a)
    lens = a.lens.working_sigma_mm if a.lens is not None else math.nan
    shared = budget.total_mm if budget is not None else lens
    if not dx:
        return PoseSigma(math.nan, math.nan, shared)
    return PoseSigma(float(np.sqrt(np.mean(np.square(dx)))), float(np.sqrt(np.mean(np.square(dh)))), shared)


def write_truth_bags(analyses: Sequence[VideoAnalysis], folder: Path,
                     configs: Mapping[Path, StationConfig]) -> list[Path]:
    """Each video's ground truth as a bag in ``folder`` (``<stem>.ground_truth.bag``, or a ROS 2
    folder ``<stem>.ground_truth``, in the robot's bag's format, MCAP without one): every frame's
    pose with its stated sigma (one frame's scatter, and what the video's poses share: the
    lens and survey, the marker's height, the floor), on the robot's clock when the station found
    its offset, the robot's own odometry beside it when its bag has some ([ros] names the topics
    and the frame)."""
    stems = output_stems([a.path for a in analyses])
    written = []
    output_folder(folder)
    for a in analyses:
        cfg = configs.get(a.path)
        if cfg is None:
            continue
        enc = cfg.encoders
        robot_bag = enc.log_for(a.path) if enc is not None and enc.source is EncoderSource.BAG else None
        robot_bag = robot_bag if robot_bag is not None and robot_bag.exists() else None
        fmt = bag_format(robot_bag) if robot_bag is not None else "mcap"
        path = folder / f"{stems[a.path]}.ground_truth{'.bag' if fmt == 'ros1' else ''}"
        # The robot's clock: video time = log time + offset.
        offset = a.clock_offset_s if a.clock_offset_s is not None else (enc.time_offset_s if enc else 0.0)
        seen = [o for o in a.observations if o.seen]
        t = np.array([o.t_s for o in seen]) - offset
        poses = np.array([[o.x_mm, o.y_mm, o.heading_rad] for o in seen]).reshape(-1, 3)
        stated = pose_sigma(a, cfg)
        sigma = np.full(t.size, stated.position_mm)
        sigma_h = np.full(t.size, stated.heading_rad)
        odometry = None
        if robot_bag is not None:
            own = read_odometry(robot_bag, cfg.ros.odometry_topic)
            odometry = None if own is None else (cfg.ros.odometry_topic, own[0], own[1])
        written.append(write_truth_bag(path, fmt, t, poses, sigma, sigma_h, frame_id=cfg.ros.frame_id,
                                       topic=cfg.ros.truth_topic, odometry=odometry))
    return written
