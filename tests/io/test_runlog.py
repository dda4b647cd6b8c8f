"""The run log: migration of older logs, refusal of newer ones, replace-not-duplicate, results."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from station.errors import InputFileError
from station.io.runlog import SCHEMA_VERSION, RunLog, VideoRecord

DATA = Path(__file__).parent / "data"


def _v1_log(path: Path) -> Path:
    with sqlite3.connect(path) as db:
        db.executescript((DATA / "runlog_v1.sql").read_text(encoding="utf-8"))
    db.close()
    return path


def test_a_schema_1_log_is_migrated_and_keeps_its_runs(tmp_path: Path) -> None:
    db = _v1_log(tmp_path / "old.db")
    with RunLog(db) as log:
        runs, configs = log.set_runs("before")
        assert [r["x_e_mm"] for r in runs] == [10.0]
        assert runs[0]["theta_left_rad"] is None and runs[0]["odo_x_s_mm"] is None
        assert runs[0]["common_sigma_mm"] is None   # not kept then: the calibration draws sigma per run
        assert configs[0]["robot"]["wheel_separation_mm"] == 300.0
        log.store_result("calibrations", {"set_name": "before", "method": "seed"}, {"f_lat": 1.01})
        assert log.results("calibrations", set_name="before")[0]["result"] == {"f_lat": 1.01}
    with sqlite3.connect(db) as raw:
        assert raw.execute("SELECT version FROM schema_version").fetchone()[0] == SCHEMA_VERSION
        assert raw.execute("SELECT source FROM videos").fetchone()[0] == "video"
    raw.close()


def test_a_newer_log_is_refused_by_name(tmp_path: Path) -> None:
    db = tmp_path / "new.db"
    RunLog(db).close()
    with sqlite3.connect(db) as raw:
        raw.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    raw.close()
    with pytest.raises(InputFileError, match=r"new\.db.*newer station"):
        RunLog(db)


def _run(idx: int, x_e: float) -> dict[str, float | int | str | None]:
    return {"idx": idx, "kind": "straight", "t_start_s": 0.0, "t_stop_s": 1.0, "start_x_mm": 0.0,
            "start_y_mm": 0.0, "start_heading_rad": 0.0, "stop_x_mm": 1500 - x_e, "stop_y_mm": 0.0,
            "stop_heading_rad": 0.0, "x_s_mm": 1500 - x_e, "y_s_mm": 0.0, "x_e_mm": x_e, "y_e_mm": 0.0,
            "radial_mm": abs(x_e), "dtheta_rad": 0.0, "chord_rad": 0.0, "turned_rad": None, "sigma_mm": 0.3,
            "theta_left_rad": 30.1}


def test_storing_a_source_again_replaces_its_runs(tmp_path: Path) -> None:
    with RunLog(tmp_path / "log.db") as log:
        cid = log.add_config({"robot": {}})
        sid = log.start_session("test", cid, "0")
        video = VideoRecord("aa", "a.mp4", "before", 10, 10, None, 0.2)
        log.store_video(video, [_run(0, 5.0), _run(1, 6.0)], [(1.0, 2.0, "carry")], session_id=sid,
                        config_id=cid)
        log.store_video(video, [_run(0, 7.0)], [], session_id=sid, config_id=cid)
        assert [r["x_e_mm"] for r in log.runs()] == [7.0]
        assert log.runs()[0]["theta_left_rad"] == 30.1
        assert log.count("rejected") == 0 and log.count("videos") == 1


def test_a_flagged_sources_runs_are_kept_and_left_out_of_a_set_unless_asked(tmp_path: Path) -> None:
    with RunLog(tmp_path / "log.db") as log:
        cid = log.add_config({"robot": {}})
        sid = log.start_session("test", cid, "0")
        log.store_video(VideoRecord("aa", "a.mp4", "before", 10, 10, None, 0.2), [_run(0, 5.0)], [],
                        session_id=sid, config_id=cid)
        log.store_video(VideoRecord("bb", "b.mp4", "before", 10, 10, None, 0.2, flagged="lens 1.4 mm > 1"),
                        [_run(0, 9.0), _run(1, 8.0)], [], session_id=sid, config_id=cid)
        assert [r["x_e_mm"] for r in log.set_runs("before")[0]] == [5.0]
        assert [r["x_e_mm"] for r in log.set_runs("before", flagged=True)[0]] == [5.0, 9.0, 8.0]
        assert log.flagged_sources("before") == [("b.mp4", "lens 1.4 mm > 1", 2)]
        assert len(log.runs("before")) == 3          # the log itself keeps everything
        # Measured again within the limit: no longer flagged.
        log.store_video(VideoRecord("bb", "b.mp4", "before", 10, 10, None, 0.2), [_run(0, 9.0)], [],
                        session_id=sid, config_id=cid)
        assert log.flagged_sources("before") == [] and len(log.set_runs("before")[0]) == 2


def test_a_runs_trajectory_is_read_only_when_asked_for(tmp_path: Path) -> None:
    with RunLog(tmp_path / "log.db") as log:
        cid = log.add_config({"robot": {}})
        sid = log.start_session("test", cid, "0")
        track = '{"t_s": [0.0, 0.1]}'
        log.store_video(VideoRecord("aa", "a.mp4", "before", 10, 10, None, 0.2),
                        [_run(0, 5.0) | {"path": "[[0,0]]", "trajectory": track}], [], session_id=sid,
                        config_id=cid)
        plain, _ = log.set_runs("before")
        full, _ = log.set_runs("before", trajectories=True)
        assert "trajectory" not in plain[0] and "trajectory" not in log.runs()[0]
        assert "trajectory" not in log.runs_of("aa")[0]
        assert full[0]["trajectory"] == track and plain[0]["path"] == "[[0,0]]"
        assert {k: v for k, v in full[0].items() if k != "trajectory"} == plain[0]
