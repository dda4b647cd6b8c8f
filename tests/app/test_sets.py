"""Sets in the run log: ``station calibrate`` and ``station compare`` on stored runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import ROBOT, store_set

from station.app.calibrate import calibrate_set
from station.app.sets import SetKind, factor_table, load_set
from station.cli import main
from station.errors import StationError
from station.io.runlog import RunLog

BEFORE = [(9.0, 44.0), (10.5, 46.0), (10.0, 43.5), (9.5, 45.5), (11.0, 44.8)]
AFTER = [(1.0, -2.0), (-0.5, 1.5), (0.8, 2.2), (-1.2, -0.4), (0.3, 0.9)]


def test_calibrate_then_compare_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    assert main(["calibrate", "before", "--db", str(db), "--toml", str(tmp_path / "applied.toml")]) == 0
    text = (tmp_path / "applied.toml").read_text()
    assert "[applied_calibration]" in text and 'from_set = "before"' in text
    capsys.readouterr()
    from station.io.config import load_applied_calibration

    applied = load_applied_calibration(tmp_path / "applied.toml")
    store_set(db, "after", AFTER, applied={
        "from_set": "before", "date": applied.date, "c_left": applied.c_left, "c_right": applied.c_right,
        "f_lat": applied.f_lat, "f_lon": applied.f_lon})
    assert main(["compare", "before", "after", "--db", str(db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rb, ra = np.hypot(*np.array(BEFORE).T), np.hypot(*np.array(AFTER).T)
    assert out["improvement_pct"] == pytest.approx((rb.mean() - ra.mean()) / rb.mean() * 100)
    assert out["significant"] and out["warnings"] == []
    assert out["after"]["applied_calibration"]["c_left"] == pytest.approx(applied.c_left)
    with RunLog(db) as log:
        assert log.results("comparisons", before_set="before")[0]["result"] == out
        assert [r["method"] for r in log.results("calibrations")] == ["seed"]
    assert main(["compare", "before", "after", "--db", str(db)]) == 0
    text = capsys.readouterr().out
    assert "mean error improvement index" in text and "the improvement is real" in text


def test_an_after_set_without_its_calibration_is_a_warning(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    store_set(db, "after", AFTER)
    assert main(["compare", "before", "after", "--db", str(db)]) == 0
    assert "WARNING: set 'after' records no calibration" in capsys.readouterr().out


@pytest.mark.parametrize(("sets", "message"), [
    ([("before", BEFORE[:1], "straight")], "a calibration needs at least 2 runs; this set has 1"),
    ([("sq", BEFORE, "square_cw")], "UMBmark needs runs in both directions; got 5 CW and 0 CCW"),
])  # fmt: skip
def test_sets_a_calibration_refuses(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    sets: list[tuple[str, list[tuple[float, float]], str]],
                                    message: str) -> None:
    db = tmp_path / "log.db"
    for i, (name, errors, kind) in enumerate(sets):
        store_set(db, name, errors, kind=kind, source=str(i))
    assert main(["calibrate", sets[0][0], "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ERROR:") and str(db) in err and message in err


def test_a_set_of_mixed_kinds_is_calibrated_from_the_kind_its_protocol_expects(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE, source="a")
    store_set(db, "before", AFTER[:2], kind="square_cw", source="b")   # recorded with a square config
    store_set(db, "before", BEFORE[:1], source="c")
    assert main(["calibrate", "before", "--db", str(db), "--json"]) == 0
    out = capsys.readouterr().out
    result = json.loads(out)
    assert result["method"] == "seed" and result["n"] == 6   # the straight runs are the more numerous
    assert any("holds 2 squares beside its 6 straight runs" in w and "before/b.mp4 run 0" in w
               for w in result["warnings"])


def test_a_trajectory_calibration_needs_the_wheel_log(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    assert main(["calibrate", "before", "--db", str(db), "--method", "trajectory",
                 "--toml", str(tmp_path / "a.toml")]) == 2
    assert "has no whole-trajectory fit: it needs the robot's encoder log" in capsys.readouterr().err
    assert not (tmp_path / "a.toml").exists()


@pytest.mark.parametrize("method", ["umbmark", "trajectory", "wheels"])
def test_a_method_the_runs_cannot_give_is_refused_before_any_figure(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], method: str) -> None:
    # Straight runs without encoder logs give the seed's factors only: asked for another method,
    # printing the seed's would hand a lab the wrong multipliers, with or without --toml.
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    for extra in ([], ["--json"]):
        assert main(["calibrate", "before", "--db", str(db), "--method", method, *extra]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1 and err.startswith("ERROR: ")
    assert main(["calibrate", "before", "--db", str(db), "--method", "seed"]) == 0
    assert "F_lat" in capsys.readouterr().out


def test_different_protocols_are_not_compared(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    store_set(db, "after", AFTER, length_mm=1000.0)
    assert main(["compare", "before", "after", "--db", str(db)]) == 2
    assert "ran different protocols" in capsys.readouterr().err


def test_umbmark_from_cw_and_ccw_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # docs/conventions.md, "UMBmark": the worked example, spread over five runs a direction.
    db = tmp_path / "log.db"
    rng = np.random.default_rng(0)
    def spread(x_cg: float, y_cg: float) -> list[tuple[float, float]]:
        d = rng.normal(0, 1, (5, 2))
        d -= d.mean(axis=0)   # centres of gravity exactly the example's
        return [(x_cg + a, y_cg + b) for a, b in d]

    cw, ccw = spread(-15.660, -28.324), spread(-56.212, 74.701)
    robot = dict(ROBOT, wheel_separation_mm=200.0)
    for name, errors, kind in (("cw", cw, "square_cw"), ("ccw", ccw, "square_ccw")):
        store_set(db, name, errors, kind=kind, length_mm=1700.0, robot=robot)
    assert main(["calibrate", "cw", "ccw", "--db", str(db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "umbmark" and out["set"] == "cw+ccw" and out["n"] == 10
    assert out["umbmark"]["e_d"] == pytest.approx(0.999299, abs=1e-6)
    assert out["umbmark"]["e_b"] == pytest.approx(1.006774, abs=1e-6)
    assert any("not every run has an odometry end pose" in w for w in out["warnings"])


def test_a_set_keeps_its_config_snapshots_and_refuses_mixed_robots(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    sr = load_set(db, ("before",))
    assert len(sr.runs) == 5 and sr.kind is SetKind.STRAIGHT and sr.length_mm == 1500.0
    assert sr.configs["before"][0]["robot"] == ROBOT
    store_set(db, "before", AFTER, robot=dict(ROBOT, wheel_separation_mm=310.0), source="other")
    with pytest.raises(StationError, match="measured with different robots or lengths"):
        load_set(db, ("before",))


def test_the_factor_table_names_every_figure_once(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    cal = calibrate_set(db, "before", store=False)
    table = factor_table(cal)
    assert [f.key for f in table] == ["lambda_heading_deg", "lambda_chord_deg", "F_lat", "F_lon", "c_L",
                                      "c_R"]
    assert cal.straight is not None and table[2].estimate == cal.straight.f_lat
    assert table[0].estimate.value == pytest.approx(np.degrees(cal.straight.lambda_heading.value))
    with RunLog(db) as log:
        assert log.count("calibrations") == 0   # store=False keeps the log as it was
