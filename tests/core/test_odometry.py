"""Encoder logs: reading them strictly, and the robot's own account of a run from them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers import differential

from station.core.odometry import EncoderLog, dead_reckon, odometry_run
from station.core.segment import RestPose
from station.errors import InputFileError
from station.io.encoders import AngleUnit, read_encoder_log
from station.synth.kinematics import drive_wheels


def test_dead_reckoning_follows_an_arc_exactly() -> None:
    # Left wheel 2 % slower: a constant-curvature arc, integrated in 1000 steps.
    theta = np.linspace(0.0, 30.0, 1001)
    x, y, th = dead_reckon(theta * 0.98, theta, d_left_mm=100.0, d_right_mm=100.0, separation_mm=300.0)
    s_l, s_r = 30.0 * 0.98 * 50.0, 30.0 * 50.0
    dth = (s_r - s_l) / 300.0
    radius = (s_l + s_r) / 2.0 / dth
    assert th == pytest.approx(dth, rel=1e-12)
    assert x == pytest.approx(radius * math.sin(dth), abs=1e-6)
    assert y == pytest.approx(radius * (1 - math.cos(dth)), abs=1e-6)


def _rest(t0: float, t1: float) -> RestPose:
    return RestPose(0.0, 0.0, 0.0, 0.1, 0.001, 30, t0, t1)


def test_a_run_between_rests_from_a_kinematic_log() -> None:
    # The kinematic model drives with true wheels; the log holds the wheel angles it turned.
    t = np.arange(0.0, 8.0, 0.001)
    omega = np.clip(np.minimum(t - 1.0, 7.0 - t), 0.0, 1.0) * 4.0   # rest, ramp, cruise, ramp, rest
    wl = np.concatenate([[0.0], np.cumsum(omega[1:] * 0.001)])
    wr = wl * 1.01
    track = drive_wheels(np.column_stack([wl, wr]), differential(100.0, 100.0, 300.0), start=(0.0, 0.0, 0.0),
                         t0_s=0.0, dt=1e-3)
    log = EncoderLog(t[::10], np.column_stack([wl, wr])[::10])   # logged at 100 Hz
    odo = odometry_run(log, _rest(0.2, 0.9), _rest(7.1, 7.9), d_left_mm=100.0, d_right_mm=100.0,
                       separation_mm=300.0)
    assert odo is not None
    assert odo.theta_left_rad == pytest.approx(wl[-1], rel=1e-9)
    assert odo.theta_right_rad == pytest.approx(wr[-1], rel=1e-9)
    assert odo.x_s_mm == pytest.approx(track.x_mm[-1], abs=0.01)
    assert odo.y_s_mm == pytest.approx(track.y_mm[-1], abs=0.01)
    assert odo.dtheta_rad == pytest.approx(track.heading_rad[-1], abs=1e-6)
    assert odometry_run(log, _rest(0.2, 0.9), _rest(7.1, 9.0), d_left_mm=100.0, d_right_mm=100.0,
                        separation_mm=300.0) is None   # the log ends before the rest does


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(["t_s,left,right", *lines]) + "\n", encoding="utf-8")
    return path


def test_ticks_and_clock_offset(tmp_path: Path) -> None:
    log = read_encoder_log(_write(tmp_path / "e.csv", ["0.0,0,0", "0.1,1024,2048", "0.2,2048,4096"]),
                           unit=AngleUnit.TICKS, ticks_per_rev=2048, time_offset_s=1.5)
    assert log.t_s.tolist() == pytest.approx([1.5, 1.6, 1.7])
    assert log.left_rad[-1] == pytest.approx(2 * math.pi) and log.right_rad[-1] == pytest.approx(4 * math.pi)


def test_a_log_whose_header_is_latin_1_is_read(tmp_path: Path) -> None:
    # A logger on a German-language PC: "Zeit (µs)" in Latin-1, the numbers as always.
    path = tmp_path / "latin.csv"
    path.write_bytes("Zeit (\u00b5s),links,rechts\n0.0,0,0\n0.1,1.5,1.6\n".encode("latin-1"))
    log = read_encoder_log(path)
    assert log.left_rad.tolist() == [0.0, 1.5] and log.right_rad.tolist() == [0.0, 1.6]


@pytest.mark.parametrize(("lines", "kwargs", "message"), [
    (["0.0,0,0", "0.1,1,1", "0.1,2,2"], {}, "time does not increase at line 4 (0.1000 s then 0.1000 s)"),
    (["0.0,0,0", "0.1,1,1", "0.05,2,2"], {}, "time does not increase at line 4"),
    (["0.0,0,0", "0.1,1,1", "0.9,2,2"], {}, "gap of 0.800 s after 0.100 s (line 4)"),
    (["0.0,0,0", "0.1,one,1"], {}, "line 3: expected 3 numbers"),
    (["0.0,0,0", "0.1,1"], {}, "line 3: expected 3 finite numbers"),
    (["0.0,0,0"], {}, "at least two samples"),
    (["0.0,0,0", "0.1,1,1"], {"unit": AngleUnit.TICKS}, "needs a positive ticks_per_rev"),
])  # fmt: skip
def test_a_bad_log_is_refused_by_line(tmp_path: Path, lines: list[str], kwargs: dict[str, object],
                                      message: str) -> None:
    path = _write(tmp_path / "bad.csv", lines)
    with pytest.raises(InputFileError, match=r"bad\.csv") as err:
        read_encoder_log(path, **kwargs)  # type: ignore[arg-type]
    assert message in str(err.value)
