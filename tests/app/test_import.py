"""``station import``: runs from another instrument, into the same calibrator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
from helpers import differential, drive_program

from station.cli import main
from station.core.kinematics import square
from station.io.runlog import RunLog

CONFIG = """set = "mocap"
[robot]
wheel_diameter_left_mm = 100.0
wheel_diameter_right_mm = 100.0
wheel_separation_mm = 300.0
[protocol]
kind = "square_cw"
length_mm = 1000.0
"""


def _square(clockwise: bool, start: tuple[float, float, float]) -> tuple[float, float, float]:
    nominal, actual = differential(100.0, 100.0, 300.0), differential(99.6, 100.4, 303.0)
    t = drive_program(square(1000.0, clockwise), actual, nominal, start=start)
    return float(t.x_mm[-1]), float(t.y_mm[-1]), float(t.heading_rad[-1])


def test_umbmark_from_motion_capture_uses_truth_minus_odometry(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "station.toml").write_text(CONFIG, encoding="utf-8")
    rows = []
    for i in range(10):
        clockwise = i < 5
        start = (100.0 * i, -50.0 * i, math.radians(20.0 * i))   # wherever the lab put it down
        stop = _square(clockwise, start)
        # The robot's odometry thinks it stopped 10 mm ahead of its start (its controller's
        # tolerance): the return error is truth minus that, not truth minus start.
        c, s = math.cos(start[2]), math.sin(start[2])
        odo = (start[0] + 10.0 * c, start[1] + 10.0 * s, math.degrees(start[2]))
        stop = (stop[0] + 10.0 * c, stop[1] + 10.0 * s, stop[2])
        rows.append({"protocol": "square_cw" if clockwise else "square_ccw", "start_x_mm": start[0],
                     "start_y_mm": start[1], "start_heading_deg": math.degrees(start[2]),
                     "stop_x_mm": stop[0], "stop_y_mm": stop[1], "stop_heading_deg": math.degrees(stop[2]),
                     "odo_stop_x_mm": odo[0], "odo_stop_y_mm": odo[1], "odo_stop_heading_deg": odo[2]})
    csv = tmp_path / "mocap.csv"
    pd.DataFrame(rows).to_csv(csv, index=False)
    assert main(["import", str(csv)]) == 0
    assert "imported 10 run(s) (square_ccw, square_cw) from" in capsys.readouterr().out
    assert main(["import", str(csv)]) == 0   # again: replaces, does not add
    capsys.readouterr()
    # A value corrected in the file and the file imported again: its runs replace the first
    # version's (a set that doubled would narrow every interval), and the user is told.
    rows[0]["stop_x_mm"] += 0.5
    pd.DataFrame(rows).to_csv(csv, index=False)
    assert main(["import", str(csv)]) == 0
    assert "replaced: the 10 run(s) an earlier version of" in capsys.readouterr().out
    with RunLog(tmp_path / "station.db") as log:
        assert len(log.runs("mocap")) == 10
    assert main(["calibrate", "mocap", "--db", str(tmp_path / "station.db"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "umbmark" and out["n"] == 10 and out["warnings"] == []
    assert out["umbmark"]["e_d"] == pytest.approx(100.4 / 99.6, abs=1e-3)
    assert out["umbmark"]["e_b"] == pytest.approx(303.0 / 300.0, abs=1e-3)


@pytest.mark.parametrize(("change", "message"), [
    ({"protocol": "circle"}, "line 2: protocol 'circle' is not one of"),
    ({"stop_x_mm": "twelve"}, "line 2: stop_x_mm must be a number, got 'twelve'"),
    ({"colour": "red"}, "unknown column(s) colour"),
    ({"odo_stop_x_mm": 1.0}, "line 2: give all of odo_stop_x_mm"),
])  # fmt: skip
def test_a_bad_import_names_the_file_and_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              change: dict[str, object], message: str) -> None:
    (tmp_path / "station.toml").write_text(CONFIG, encoding="utf-8")
    row = {"protocol": "straight", "start_x_mm": 0, "start_y_mm": 0, "start_heading_deg": 0,
           "stop_x_mm": 1490, "stop_y_mm": 30, "stop_heading_deg": 2.0}
    csv = tmp_path / "runs.csv"
    pd.DataFrame([row | change, row]).to_csv(csv, index=False)
    assert main(["import", str(csv)]) == 2
    err = capsys.readouterr().err
    assert str(csv) in err and message in err
    assert not (tmp_path / "station.db").exists() or "mocap" not in err


def test_a_missing_column_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "station.toml").write_text(CONFIG, encoding="utf-8")
    csv = tmp_path / "runs.csv"
    csv.write_text("protocol,start_x_mm\nstraight,0\n", encoding="utf-8")
    assert main(["import", str(csv), "--set", "x"]) == 2
    assert "missing column(s) start_y_mm, start_heading_deg, stop_x_mm" in capsys.readouterr().err
