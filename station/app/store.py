"""The one writer of results into the run log: configs, the session, each source's runs.

``analyze``, ``batch``, ``live``, ``import`` and the demo all store through
:class:`SessionWriter`, so every run in the log has its session (the command that measured it,
the station's version) and the config snapshot that produced it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station import __version__
from station.app.results import VideoAnalysis
from station.core.measure import RunKind, RunResult
from station.core.observation import Observation
from station.core.odometry import EncoderLog
from station.io.config import member_key
from station.io.runlog import (
    PROVISIONAL,
    Picture,
    RunLog,
    RunRow,
    VideoRecord,
    file_sha256,
    record_key,
    robot_of_key,
)
from station.vision.snapshots import Snapshot, in_rest


class SessionWriter:
    """Opens a session in the run log ``db`` and stores sources into it, one transaction each.

    ``snapshots``: the config snapshots this session measures with, keyed by config file; the
    first is the session's own. The log is opened for each write and closed again, so a batch's
    workers or a live capture never hold it.
    """

    def __init__(self, db: Path, snapshots: Mapping[Path, Mapping[str, Any]], command: str) -> None:
        if not snapshots:
            raise ValueError("a session needs the config it measures with")
        self.db = db
        with RunLog(db) as log:
            self.config_ids = {p: log.add_config(s) for p, s in snapshots.items()}
            self.session_id = log.start_session(command, next(iter(self.config_ids.values())), __version__)

    def store(self, analysis: VideoAnalysis, *, config: Path, key: str | None = None,
              replaces: str | None = None, robot: str | None = None) -> int:
        """Store one video's analysis under ``key`` (default: the file's content hash); one
        ``refused`` on its uncertainty is stored flagged with the reason (app.sets leaves its runs
        out unless asked).

        An earlier analysis under the same key is replaced; ``replaces``: another key to forget
        in the same breath (a live session's provisional record, once it has its recording).
        ``robot``: one robot of an arena of several, stored under the key and its name
        (:func:`record_key`) with its own config snapshot (:func:`member_key`).
        """
        rejected = [(m.t_start_s, m.t_stop_s, m.reason) for m in analysis.rejected]
        key = record_key(key or file_sha256(analysis.path), robot)
        if robot is not None:
            config = member_key(config, robot)
            replaces = None if replaces is None else record_key(replaces, robot)
        record = video_record(analysis, key)
        if analysis.snapshots is not None:
            taken: Sequence[Snapshot | Picture] = analysis.snapshots.pictures
        else:   # measured again from cached corners: the pictures stored before still show the rests
            with RunLog(self.db) as log:
                taken = log.pictures_of(key)
        pictures = run_pictures(taken, analysis.runs)
        frames = Timeline(analysis.observations)
        paths = [run_path(frames.between(r.t_start_s, r.t_stop_s)) for r in analysis.runs]
        enc = analysis.encoders
        tracks = [None if enc is None else
                  run_trajectory(frames.between(r.start.t_from_s, r.stop.t_to_s), enc, r)
                  for r in analysis.runs]
        return self.store_runs(record, analysis.runs, rejected, config=config, replaces=replaces,
                               paths=paths, pictures=pictures, trajectories=tracks)

    def store_runs(self, record: VideoRecord, runs: Sequence[RunResult],
                   rejected: Sequence[tuple[float, float, str]], *, config: Path,
                   replaces: str | None = None, paths: Sequence[str | None] = (),
                   pictures: Sequence[Picture] = (), trajectories: Sequence[str | None] = ()) -> int:
        """Store any source's runs (a video, an imported CSV); returns its id in the log.
        ``paths``, ``trajectories``: each run's, as :func:`run_path` and :func:`run_trajectory`
        give them, when the source has them."""
        rows = [db_row(i, r) for i, r in enumerate(runs)]
        for row, path in zip(rows, paths, strict=False):
            row["path"] = path
        for row, track in zip(rows, trajectories, strict=False):
            row["trajectory"] = track
        with RunLog(self.db) as log:
            stale = [] if replaces is None else [replaces]
            if not record.sha256.startswith(PROVISIONAL):
                # A live session that died before its end left its runs under a provisional key
                # and this file's path: this analysis of the recording takes their place.
                stale += log.provisional_keys(record.path, robot_of_key(record.sha256))
            for key in stale:
                log.delete_video(key)
            return log.store_video(record, rows, list(rejected), session_id=self.session_id,
                                   config_id=self.config_ids[config], pictures=pictures)


class Timeline:
    """A video's observations, taken by time span: by bisection when they are in time order (a
    long session's hundred runs would each scan its 50 000 frames), by a scan when they are not."""

    def __init__(self, observations: Sequence[Observation]) -> None:
        self.observations = observations
        self.t_s = np.array([o.t_s for o in observations], dtype=np.float64)
        self.ordered = bool(np.all(np.diff(self.t_s) >= 0))

    def between(self, t0_s: float, t1_s: float) -> Sequence[Observation]:
        """The observations from ``t0_s`` to ``t1_s``, both included."""
        if not self.ordered:
            return [o for o in self.observations if t0_s <= o.t_s <= t1_s]
        lo = int(np.searchsorted(self.t_s, t0_s, side="left"))
        hi = int(np.searchsorted(self.t_s, t1_s, side="right"))
        return self.observations[lo:hi]


def run_pictures(taken: Sequence[Snapshot | Picture], runs: Sequence[RunResult]) -> list[Picture]:
    """Each run's picture of its start (the last taken in the rest it left) and of its stop (the
    first taken in the rest it reached), from pictures taken while tracking or stored before."""
    out = []
    for i, r in enumerate(runs):
        for at, rest in (("start", r.start), ("stop", r.stop)):
            p = in_rest(taken, rest.t_from_s, rest.t_to_s, last=at == "start")
            if p is not None:
                out.append(Picture(i, at, p.t_s, p.jpeg))
    return out


PATH_STEP_MM = 2.0   # a run's path keeps a point every 2 mm: smooth on a floor map, ~1000 for 2 m


def run_path(frames: Sequence[Observation]) -> str:
    """The axle midpoint through a run's frames (:meth:`Timeline.between` its start and stop), as
    JSON [[x_mm, y_mm], ...] (0.1 mm)."""
    points: list[list[float]] = []
    last = (math.inf, math.inf)
    for o in frames:
        if not o.seen:
            continue
        if math.hypot(o.x_mm - last[0], o.y_mm - last[1]) >= PATH_STEP_MM:
            points.append([round(o.x_mm, 1), round(o.y_mm, 1)])
            last = (o.x_mm, o.y_mm)
    return json.dumps(points, separators=(",", ":"))


LOG_MARGIN_S = 1.0   # encoder samples kept beyond the run's rests: room for a clock offset


def run_trajectory(frames: Sequence[Observation], encoders: EncoderLog, run: RunResult) -> str | None:
    """What the whole-trajectory fit (core.wheelfit) needs of a run, as JSON: every frame's pose
    from its start rest to its stop rest (``frames``: :meth:`Timeline.between` the two), the
    encoder samples over that time, and the start pose; None when the log does not cover the run."""
    t0, t1 = run.start.t_from_s, run.stop.t_to_s
    if not encoders.covers(t0, t1):
        return None
    inside = (encoders.t_s >= t0 - LOG_MARGIN_S) & (encoders.t_s <= t1 + LOG_MARGIN_S)

    def rounded(values: Sequence[float] | NDArray[np.float64], digits: int) -> list[float | None]:
        return [None if not math.isfinite(v) else round(float(v), digits) for v in values]

    return json.dumps({
        "t_s": rounded([o.t_s for o in frames], 4), "x_mm": rounded([o.x_mm for o in frames], 2),
        "y_mm": rounded([o.y_mm for o in frames], 2),
        "heading_rad": rounded([o.heading_rad for o in frames], 6),
        "log_t_s": rounded(encoders.t_s[inside], 4),
        "log_wheels_rad": [rounded(w[inside], 6) for w in encoders.wheels_rad.T],
        "start": [run.start.x_mm, run.start.y_mm, run.start.heading_rad],
    }, separators=(",", ":"))


def db_row(i: int, r: RunResult) -> RunRow:
    """Run ``i`` of a source as the run log stores it."""
    row: RunRow = {
        "idx": i, "kind": r.kind.value, "t_start_s": r.t_start_s, "t_stop_s": r.t_stop_s,
        "start_x_mm": r.start.x_mm, "start_y_mm": r.start.y_mm, "start_heading_rad": r.start.heading_rad,
        "stop_x_mm": r.stop.x_mm, "stop_y_mm": r.stop.y_mm, "stop_heading_rad": r.stop.heading_rad,
        "x_s_mm": r.x_s_mm, "y_s_mm": r.y_s_mm, "x_e_mm": r.x_e_mm, "y_e_mm": r.y_e_mm,
        "radial_mm": r.radial_mm, "dtheta_rad": r.dtheta_rad,
        "chord_rad": None if math.isnan(r.chord_rad) else r.chord_rad,
        "turned_rad": r.turned_rad if math.isfinite(r.turned_rad) else None, "sigma_mm": r.sigma_mm,
        "common_sigma_mm": r.common_sigma_mm, "lateral_sigma_mm": r.lateral_sigma_mm,
        "lateral_common_sigma_mm": r.lateral_common_sigma_mm,
        "heading_sigma_rad": r.heading_sigma_rad,
    }
    if r.waypoints:
        row["waypoints"] = json.dumps([[round(v, 4) for v in w] for w in r.waypoints])
    if r.kind is RunKind.TRANSLATION:
        row["direction_deg"] = r.direction_deg
    if r.kind is RunKind.ROTATION:
        row["turn_deg"] = r.turn_deg
    if r.odometry is not None:
        o = r.odometry
        row |= {"theta_left_rad": o.theta_left_rad, "theta_right_rad": o.theta_right_rad,
                "odo_x_s_mm": _finite(o.x_s_mm), "odo_y_s_mm": _finite(o.y_s_mm),
                "odo_dtheta_rad": _finite(o.dtheta_rad)}
    return row


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def video_record(a: VideoAnalysis, sha256: str) -> VideoRecord:
    # Absolute, so that a batch re-analysis finds the video from wherever it is started.
    """What the run log keeps of a video besides its runs, under the key ``sha256``."""
    lens = None if a.lens is None else json.dumps(a.lens.as_json(), sort_keys=True)
    return VideoRecord(sha256, str(a.path.resolve()), a.set_name, a.frames, a.frames_with_marker,
                       a.decode_error, a.survey.rms_mm, lens=lens, flagged=a.refused)
