"""The run-log writer and the JSON/CSV rows: what one analysis becomes in the log and on stdout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from station.app.results import VideoAnalysis
from station.app.rows import flat_run, rejected_rows, run_rows
from station.app.store import SessionWriter, db_row
from station.core.camera import Camera, Intrinsics, Pose
from station.core.measure import RunKind, measure_run
from station.core.odometry import OdometryRun
from station.core.segment import Motion, RestPose
from station.io.runlog import RunLog
from station.vision.survey import SurveyResult


def _rest(x: float, y: float, heading_rad: float, t: float) -> RestPose:
    return RestPose(x, y, heading_rad, 0.1, 0.001, 30, t, t + 1.0)


def _analysis(path: Path) -> VideoAnalysis:
    start, stop = _rest(0.0, 0.0, 0.0, 0.0), _rest(1490.0, 12.0, 0.01, 10.0)
    run = measure_run(RunKind.STRAIGHT, start, stop, 1.0, 10.0, length_mm=1500.0,
                      odometry=OdometryRun(1.0, 1.1, 1500.0, math.nan, 0.0))
    motions = [Motion(1.0, 10.0, start, stop, 0.01), Motion(12.0, 15.0, None, None, 0.0, "carried: lifted")]
    camera = Camera(Intrinsics(1280, 720, 900.0, 900.0, 640.0, 360.0, (0.0,) * 5),
                    Pose.look_at(np.array([0.0, 0.0, 2600.0]), np.array([0.0, 0.0, 0.0])))
    survey = SurveyResult(camera, (), (), 0.25, 0.1, 30)
    return VideoAnalysis(path, "before", survey, [], motions, [run], None)


def test_a_run_row_keeps_what_was_measured_and_drops_what_was_not() -> None:
    row = db_row(0, _analysis(Path("v.mp4")).runs[0])
    assert row["x_e_mm"] == 10.0 and row["y_e_mm"] == 12.0 and row["kind"] == "straight"
    assert row.get("theta_right_rad") == 1.1 and row.get("odo_y_s_mm") is None   # NaN is not stored


def test_json_and_csv_rows(tmp_path: Path) -> None:
    a = _analysis(tmp_path / "v.mp4")
    (row,) = run_rows(a)
    assert row["set"] == "before" and row["stop"] == {"x_mm": 1490.0, "y_mm": 12.0, "heading_deg": 0.573}
    assert row["chord_deg"] is not None and row["radial_mm"] == round(math.hypot(10, 12), 3)
    assert rejected_rows(a) == [{"video": str(a.path), "t_start_s": 12.0, "t_stop_s": 15.0,
                                 "reason": "carried: lifted"}]
    flat = flat_run(row)
    assert flat["stop_x_mm"] == 1490.0 and "stop" not in flat


def test_a_session_stores_replaces_and_forgets(tmp_path: Path) -> None:
    db, cfg = tmp_path / "log.db", tmp_path / "station.toml"
    writer = SessionWriter(db, {cfg: {"robot": {"wheel_separation_mm": 300.0}}}, "analyze v.mp4")
    a = _analysis(tmp_path / "v.mp4")
    writer.store(a, config=cfg, key="provisional")
    writer.store(a, config=cfg, key="provisional")          # the same source again replaces it
    with RunLog(db) as log:
        assert log.count("runs") == 1 and log.count("rejected") == 1 and log.count("sessions") == 1
    writer.store(a, config=cfg, key="final", replaces="provisional")
    with RunLog(db) as log:
        (run,) = log.runs("before")
        assert run["video"] == str(a.path.resolve()) and log.count("videos") == 1
        assert log.count("configs") == 1
