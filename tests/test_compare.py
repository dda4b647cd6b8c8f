"""Before/after comparison (eq. 6-7 and its tests), and sets read from the run log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import ROBOT, store_set

from station.cli import main
from station.core.compare import compare, improvement_index
from station.io.runlog import RunLog


def test_improvement_index_is_eq_7() -> None:
    assert improvement_index([40.0, 60.0], [4.0, 6.0]) == pytest.approx(90.0)
    assert improvement_index([10.0], [20.0]) == pytest.approx(-100.0)


def test_a_clear_improvement_is_real_and_noise_is_not() -> None:
    rng = np.random.default_rng(3)
    bx, by = 10 + rng.normal(0, 1, 5), 45 + rng.normal(0, 2, 5)
    ax, ay = rng.normal(0, 1.5, 5), rng.normal(0, 1.5, 5)
    c = compare(bx, by, ax, ay)
    assert c.improvement_pct == pytest.approx(improvement_index(np.hypot(bx, by), np.hypot(ax, ay)))
    assert c.improvement_ci95[0] <= c.improvement_pct <= c.improvement_ci95[1]
    assert c.improvement_ci95[0] > 80.0
    # Five against five, all after below all before: the exact one-sided U test gives 1/252.
    assert c.mann_whitney_p == pytest.approx(1 / 252) and c.significant and "real" in c.verdict
    assert c.before.n == 5 and c.before.mean_y_e_mm == pytest.approx(by.mean())
    # Two draws of the same robot: no improvement is claimed.
    same = compare(bx, by, 10 + rng.normal(0, 1, 5), 45 + rng.normal(0, 2, 5))
    assert not same.significant and "NOT established" in same.verdict


def test_a_comparison_needs_two_runs_a_side() -> None:
    with pytest.raises(ValueError, match="after set has 1 run"):
        compare([1.0, 2.0], [0.0, 0.0], [1.0], [0.0])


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
    ([("before", BEFORE, "straight"), ("before", AFTER, "square_cw")], "mixes protocols"),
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


def test_different_protocols_are_not_compared(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    store_set(db, "after", AFTER, length_mm=1000.0)
    assert main(["compare", "before", "after", "--db", str(db)]) == 2
    assert "ran different protocols" in capsys.readouterr().err


def test_umbmark_from_cw_and_ccw_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # DESIGN.md's worked example, spread over five runs a direction.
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
