from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from station.core.marker import marker_corners_xy
from station.core.measure import RunKind, Spread, measure_run, with_shared_corner_error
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


def test_the_start_headings_uncertainty_widens_y_e_by_the_runs_length() -> None:
    start = RestPose(0.0, 0.0, 0.0, 0.1, 0.0005, 30, 0.0, 1.0)   # heading known to 0.5 mrad
    stop = _pose(1000.0, 0.0, 0.0)
    r = measure_run(RunKind.STRAIGHT, start, stop, 0.0, 1.0, length_mm=1000.0, survey_sigma_mm=0.2)
    position = math.sqrt(0.1**2 + 0.1**2 + 0.2**2)
    assert r.sigma_mm == pytest.approx(position)                        # along the path: nothing
    assert r.lateral_sigma_mm == pytest.approx(math.hypot(position, 0.5))   # 1 m x 0.5 mrad
    assert r.common_sigma_mm == 0.2


def test_the_floors_share_is_taken_along_and_across_the_run() -> None:
    # Rests on the ray from the camera's foot (at the origin) along +x: a floor 1 mm off moves
    # each by its distance times 1 / 2000, along x; the lean's 0.3 mm goes every way.
    ends = [_pose(500.0, 0.0, 0.0), _pose(1500.0, 0.0, 0.0)]
    floor = [Spread.along_vector(e.x_mm, e.y_mm, 1.0 / 2000.0) + Spread.isotropic(0.3) for e in ends]
    r = measure_run(RunKind.STRAIGHT, *ends, 0.0, 1.0, length_mm=1000.0, floor=floor[0] + floor[1])
    radial = math.hypot(0.25, 0.75)
    own = math.hypot(0.1, 0.1)
    assert r.sigma_mm == pytest.approx(math.hypot(own, radial, 0.3 * math.sqrt(2)))
    assert r.lateral_sigma_mm == pytest.approx(math.hypot(own, 0.3 * math.sqrt(2)))
    assert r.common_sigma_mm == pytest.approx(math.hypot(radial, 0.3 * math.sqrt(2)))
    assert r.lateral_common_sigma_mm == pytest.approx(0.3 * math.sqrt(2))
    # The same rests driven across the ray (heading +90 deg): the radial part is y_e's now.
    turned = [replace(e, heading_rad=math.pi / 2) for e in ends]
    r = measure_run(RunKind.STRAIGHT, *turned, 0.0, 1.0, length_mm=1000.0, floor=floor[0] + floor[1])
    assert r.lateral_common_sigma_mm == pytest.approx(math.hypot(radial, 0.3 * math.sqrt(2)))
    assert r.common_sigma_mm == pytest.approx(0.3 * math.sqrt(2))


def test_a_spread_turns_with_the_frame_it_is_read_in() -> None:
    s = Spread.along_vector(3.0, 4.0, 0.2)     # 1 mm along (0.6, 0.8)
    assert s.in_frame(math.atan2(4.0, 3.0)) == pytest.approx((1.0, 0.0), abs=1e-6)
    assert s.in_frame(math.atan2(-3.0, 4.0)) == pytest.approx((0.0, 1.0), abs=1e-6)
    assert s.largest_mm == pytest.approx(1.0)
    assert Spread.isotropic(0.5).in_frame(1.234) == pytest.approx((0.5, 0.5))


def test_a_rests_shared_corner_error_sets_its_floor() -> None:
    rest = RestPose(0.0, 0.0, 0.0, 0.0, 0.0, 40, 0.0, 2.0)   # forty frames that agree exactly
    # A 100 mm marker at 2.5 mm/px: 40 px a side, corners 28.3 px from its centre.
    one = marker_corners_xy(40.0, -15.0, 0.0, 100.0)
    got = with_shared_corner_error(rest, corner_sigma_px=0.05, corners_mm=one, mm_per_px=2.5)
    assert got.sigma_heading_rad == pytest.approx(0.05 / (2 * 20 * math.sqrt(2)))
    assert got.sigma_mm == pytest.approx(0.05 / math.sqrt(2) * 2.5)
    noisy = replace(rest, sigma_mm=1.0, sigma_heading_rad=0.01)   # scatter far above it: kept
    assert with_shared_corner_error(noisy, corner_sigma_px=0.05, corners_mm=one,
                                    mm_per_px=2.5).sigma_mm == pytest.approx(1.0, rel=0.01)
    # Two such markers 300 mm apart: eight corners, their centres 150 mm from the centroid.
    two = np.concatenate([one, marker_corners_xy(-260.0, -15.0, 0.0, 100.0)])
    both = with_shared_corner_error(rest, corner_sigma_px=0.05, corners_mm=two, mm_per_px=2.5)
    spread_px = math.sqrt(8 * (150**2 + 2 * 50**2)) / 2.5
    assert both.sigma_heading_rad == pytest.approx(0.05 / spread_px)
    assert both.sigma_heading_rad < got.sigma_heading_rad / 3
    assert both.sigma_mm == pytest.approx(0.05 / 2 * 2.5)
