from __future__ import annotations

import numpy as np
import pytest
from helpers import differential, drive_program

from station.core.kinematics import Rotate, Step, Translate, WheelModel, square
from station.synth.kinematics import trapezoid

NOMINAL = differential(100.0, 100.0, 300.0)


def _run(program: list[Step], actual: WheelModel,
         commands: tuple[float, float] = (1.0, 1.0)) -> tuple[float, float, float]:
    t = drive_program(program, actual, NOMINAL, commands=commands, pause_s=0.2)
    return float(t.x_mm[-1]), float(t.y_mm[-1]), float(t.heading_rad[-1])


def test_trapezoid_reaches_the_distance_with_bounded_speed() -> None:
    s = trapezoid(1500.0, 200.0, 300.0, 1e-3)
    assert s[-1] == 1500.0
    assert np.diff(s).max() / 1e-3 <= 200.0 + 1e-6
    assert trapezoid(-10.0, 200.0, 300.0, 1e-3)[-1] == -10.0


def test_nominal_robot_drives_exactly_straight() -> None:
    x, y, th = _run([Translate(1500.0)], NOMINAL)
    assert (x, y, th) == pytest.approx((1500.0, 0.0, 0.0), abs=1e-9)


def test_unequal_wheels_turn_by_the_closed_form_angle() -> None:
    actual = differential(99.2, 100.6, 302.0)
    x, y, th = _run([Translate(1500.0)], actual)
    theta_wheel = 1500.0 / 50.0
    expected = (100.6 - 99.2) / 2.0 * theta_wheel / 302.0
    assert th == pytest.approx(expected, rel=1e-9)
    # Constant curvature: the end point lies on the arc of that angle.
    arc = (99.2 + 100.6) / 4.0 * theta_wheel
    radius = arc / expected
    assert x == pytest.approx(radius * np.sin(expected), abs=1e-6)
    assert y == pytest.approx(radius * (1 - np.cos(expected)), abs=1e-6)


def test_command_multipliers_scale_the_wheels() -> None:
    actual = differential(99.0, 101.0, 300.0)
    _, _, th = _run([Translate(1000.0)], actual, commands=(101.0 / 99.0, 1.0))
    assert th == pytest.approx(0.0, abs=1e-12)


def test_pivot_and_square_close_for_a_nominal_robot() -> None:
    assert _run([Rotate(90.0)], NOMINAL)[2] == pytest.approx(np.pi / 2, abs=1e-12)
    x, y, th = _run(square(1000.0, clockwise=True), NOMINAL)
    assert (x, y) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert th == pytest.approx(-2 * np.pi, abs=1e-9)


def test_wrong_wheelbase_opens_the_square() -> None:
    x, y, _ = _run(square(1000.0, clockwise=False), differential(100.0, 100.0, 303.0))
    assert np.hypot(x, y) > 20.0
