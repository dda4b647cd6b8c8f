from __future__ import annotations

import math

import pytest

from station.core.measure import RunKind, measure_run
from station.core.segment import RestPose


def _pose(x: float, y: float, heading_deg: float, sigma: float = 0.1) -> RestPose:
    return RestPose(x, y, math.radians(heading_deg), sigma, 0.0, 30, 0.0, 1.0)


def test_signs_follow_the_seed_paper() -> None:
    # Start at (100, 200) heading +90 deg (along floor +y); stop 1490 mm ahead, 12 mm to the left.
    start = _pose(100.0, 200.0, 90.0)
    stop = _pose(100.0 - 12.0, 200.0 + 1490.0, 92.0)
    r = measure_run(RunKind.STRAIGHT, start, stop, 0.0, 1.0, length_mm=1500.0, survey_sigma_mm=0.2)
    assert r.x_s_mm == pytest.approx(1490.0) and r.y_s_mm == pytest.approx(12.0)
    assert r.x_e_mm == pytest.approx(10.0)     # fell short: positive
    assert r.y_e_mm == pytest.approx(12.0)     # ended left of the path: positive
    assert r.radial_mm == pytest.approx(math.hypot(10.0, 12.0))
    assert math.degrees(r.dtheta_rad) == pytest.approx(2.0)
    assert r.chord_rad == pytest.approx(2 * math.atan2(12.0, 1490.0))
    assert r.sigma_mm == pytest.approx(math.sqrt(0.1**2 + 0.1**2 + 0.2**2))


def test_heading_change_wraps() -> None:
    r = measure_run(RunKind.STRAIGHT, _pose(0, 0, 179.0), _pose(1500, 0, -179.0), 0, 1, length_mm=1500)
    assert math.degrees(r.dtheta_rad) == pytest.approx(2.0)


def test_square_return_error_is_in_the_first_legs_frame() -> None:
    r = measure_run(RunKind.SQUARE_CW, _pose(0, 0, 90.0), _pose(-3.0, 5.0, 91.0), 0, 1, length_mm=1000)
    assert (r.x_e_mm, r.y_e_mm) == pytest.approx((5.0, 3.0))
    assert math.isnan(r.chord_rad)
