"""The calibrator against UMBmark's worked example (docs/conventions.md) and kinematic closed loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import differential, drive_program

from station.core.calibrator import LambdaSource, calibrate_straight, multipliers, umbmark
from station.core.compare import improvement_index
from station.core.errors import NotEnoughDataError
from station.core.kinematics import Step, Translate, WheelModel, square

NOMINAL = differential(100.0, 100.0, 300.0)


def test_umbmark_worked_example() -> None:
    # docs/conventions.md, "The worked example": published square-path data, L = 1.7 m, b = 0.2 m.
    u = umbmark(np.array([[-15.660, -28.324]]), np.array([[-56.212, 74.701]]), side_mm=1700.0,
                separation_mm=200.0)
    assert math.degrees(u.alpha_rad) == pytest.approx(0.6056, abs=1e-4)
    assert math.degrees(u.beta_rad) == pytest.approx(-0.3417, abs=1e-4)
    assert u.radius_mm / 1000 == pytest.approx(-285.07, abs=0.01)
    assert u.e_d == pytest.approx(0.999299, abs=1e-6)
    assert u.e_b == pytest.approx(1.006774, abs=1e-6)
    assert u.c_left == pytest.approx(1.000351, abs=1e-6)
    assert u.c_right == pytest.approx(0.999649, abs=1e-6)
    assert u.e_max_syst_mm == pytest.approx(93.5, abs=0.05)


def _run(program: list[Step], actual: WheelModel, planned: WheelModel = NOMINAL,
         c_left: float = 1.0, c_right: float = 1.0) -> tuple[float, float, float, float, float]:
    t = drive_program(program, actual, planned, commands=(c_left, c_right))
    return (float(t.x_mm[-1]), float(t.y_mm[-1]), float(t.heading_rad[-1]),
            float(t.wheels_rad[-1, 0]), float(t.wheels_rad[-1, 1]))


def _straight_set(actual: WheelModel, c_left: float = 1.0, c_right: float = 1.0,
                  length: float = 1500.0) -> tuple[np.ndarray, ...]:
    x, y, th, wl, _ = _run([Translate(length)], actual, c_left=c_left, c_right=c_right)
    # Five identical runs of a noise-free model, with a little measurement scatter.
    rng = np.random.default_rng(1)
    xs, ys = x + rng.normal(0, 0.1, 5), y + rng.normal(0, 0.1, 5)
    return length - xs, ys, th + rng.normal(0, 1e-3, 5), 2 * np.arctan2(ys, xs), np.full(5, wl)


@pytest.mark.parametrize("actual", [differential(99.3, 100.5, 300.0), differential(100.8, 99.5, 300.0),
                                    differential(98.6, 99.9, 300.0)])
def test_seed_factors_close_the_loop(actual: WheelModel) -> None:
    x_e, y_e, dth, chord, _ = _straight_set(actual)
    cal = calibrate_straight(x_e, y_e, dth, chord, length_mm=1500.0, d_left_mm=100.0, d_right_mm=100.0,
                             separation_mm=300.0)
    assert cal.lambda_used is LambdaSource.CHORD  # far more precise here
    assert cal.f_lat.value == pytest.approx(actual.diameters_mm[1] / actual.diameters_mm[0], rel=2e-3)
    x_a, y_a, *_ = _straight_set(actual, cal.c_left.value, cal.c_right.value)
    improvement = improvement_index(np.hypot(x_e, y_e), np.hypot(x_a, y_a))
    assert improvement > 90.0
    lo, hi = cal.f_lat.ci95
    assert lo <= cal.f_lat.value <= hi
    assert cal.wheel_diameter_left_mm == pytest.approx(100.0 / cal.c_left.value)


def test_full_wheelbase_for_l_is_the_papers_trap() -> None:
    actual = differential(99.3, 100.5, 300.0)
    x_e, y_e, dth, chord, _ = _straight_set(actual)
    wrong = calibrate_straight(x_e, y_e, dth, chord, length_mm=1500.0, d_left_mm=100.0, d_right_mm=100.0,
                               separation_mm=600.0)  # b passed where l = b / 2 belongs... twice over
    x_a, y_a, *_ = _straight_set(actual, wrong.c_left.value, wrong.c_right.value)
    assert improvement_index(np.hypot(x_e, y_e), np.hypot(x_a, y_a)) < 10.0


def test_multipliers_preserve_the_mean_speed() -> None:
    c_l, c_r = multipliers(1.01, 1.0)
    assert (c_l + c_r) / 2 == pytest.approx(1.0)
    assert c_l / c_r == pytest.approx(1.01)


def test_too_few_runs_is_an_error() -> None:
    one = np.array([1.0])
    with pytest.raises(NotEnoughDataError, match="at least 2 runs; this set has 1"):
        calibrate_straight(one, one, one, one, length_mm=1500, d_left_mm=100, d_right_mm=100,
                           separation_mm=300)


def test_umbmark_recovers_wheel_ratio_and_wheelbase_from_squares() -> None:
    actual = differential(99.6, 100.4, 303.0)
    side = 1000.0

    def eps(clockwise: bool, planned: WheelModel = NOMINAL) -> np.ndarray:
        x, y, *_ = _run(square(side, clockwise), actual, planned)
        return np.array([[x, y]] * 5)  # first leg along +x from the origin: the frame is the floor's

    u = umbmark(eps(True), eps(False), side_mm=side, separation_mm=300.0)
    assert u.e_d == pytest.approx(100.4 / 99.6, abs=1e-3)
    assert u.e_b == pytest.approx(303.0 / 300.0, abs=1e-3)
    # B&F correct the geometry the robot plans with: diameters c_L D, c_R D and wheelbase E_b b.
    assert 100.0 * u.c_left == pytest.approx(99.6, abs=0.05)
    corrected = differential(100.0 * u.c_left, 100.0 * u.c_right, u.wheel_separation_mm)
    after = umbmark(eps(True, corrected), eps(False, corrected), side_mm=side,
                    separation_mm=corrected.size_mm)
    assert after.e_max_syst_mm < u.e_max_syst_mm / 10  # the paper claims at least tenfold


def test_the_intervals_carry_each_runs_own_uncertainty() -> None:
    # Five runs that agree to the micrometre, measured with 2 mm of uncertainty each: the
    # run-to-run scatter alone would claim an absurdly tight F_lon.
    x_e, y_e, dth, chord, _ = _straight_set(differential(99.3, 100.5, 300.0))
    x_e, y_e = np.full(5, x_e.mean()), np.full(5, y_e.mean())
    kwargs = {"length_mm": 1500.0, "d_left_mm": 100.0, "d_right_mm": 100.0, "separation_mm": 300.0}
    tight = calibrate_straight(x_e, y_e, dth, chord, **kwargs)
    honest = calibrate_straight(x_e, y_e, dth, chord, sigma_mm=np.full(5, 2.0), **kwargs)
    assert tight.f_lon.std_error < 1e-9
    # 2 mm on each of 5 runs: about 2 / sqrt(5) mm on the mean x_e, i.e. 6e-4 of F_lon over 1.5 m.
    assert honest.f_lon.std_error == pytest.approx(2.0 / math.sqrt(5) / 1500.0, rel=0.2)
    assert honest.f_lon.value == tight.f_lon.value


def test_an_uncertainty_the_runs_share_does_not_average_away() -> None:
    # The lens's and the survey's error moves every run of a video alike: five runs know the
    # mean x_e no better than one does.
    x_e, y_e, dth, chord, _ = _straight_set(differential(99.3, 100.5, 300.0))
    x_e, y_e = np.full(5, x_e.mean()), np.full(5, y_e.mean())
    kwargs = {"length_mm": 1500.0, "d_left_mm": 100.0, "d_right_mm": 100.0, "separation_mm": 300.0}
    sigma = np.full(5, 2.0)
    shared = calibrate_straight(x_e, y_e, dth, chord, sigma_mm=sigma, common_sigma_mm=sigma, **kwargs)
    assert shared.f_lon.std_error == pytest.approx(2.0 / 1500.0, rel=0.15)
    half = calibrate_straight(x_e, y_e, dth, chord, sigma_mm=sigma, common_sigma_mm=sigma / math.sqrt(2),
                              **kwargs)
    assert half.f_lon.std_error == pytest.approx(math.sqrt(0.5 + 0.5 / 5) * 2.0 / 1500.0, rel=0.15)


def test_what_the_runs_share_across_them_is_drawn_apart_from_what_they_share_along() -> None:
    # A floor error along the runs (x_e) is not one across them (y_e): F_lat, from y_e and the
    # chord, is as uncertain as y_e's shared part says, whatever x_e's is; F_lon the other way.
    x_e, y_e, dth, chord, _ = _straight_set(differential(99.3, 100.5, 300.0))
    x_e, y_e = np.full(5, x_e.mean()), np.full(5, y_e.mean())
    kwargs = {"length_mm": 1500.0, "d_left_mm": 100.0, "d_right_mm": 100.0, "separation_mm": 300.0,
              "lambda_source": LambdaSource.CHORD}
    sigma = np.full(5, 2.0)
    both = calibrate_straight(x_e, y_e, dth, chord, sigma_mm=sigma, common_sigma_mm=sigma, **kwargs)
    along = calibrate_straight(x_e, y_e, dth, chord, sigma_mm=sigma, common_sigma_mm=sigma,
                               lateral_common_sigma_mm=np.zeros(5), **kwargs)
    assert along.f_lon.std_error == pytest.approx(both.f_lon.std_error, rel=0.1)
    assert along.f_lat.std_error < 0.7 * both.f_lat.std_error


@pytest.mark.parametrize("runs", [3, 5])
def test_the_factors_intervals_hold_the_truth_as_often_as_they_say(runs: int) -> None:
    # A robot whose runs scatter (slip, where the operator put it back) by 3 mm along and across,
    # measured with 0.5 mm of noise of which 0.3 mm the runs share: 95 % intervals must hold the
    # robot's true factors in about 95 % of sets, not two in three as a percentile bootstrap's.
    rng = np.random.default_rng(11)
    kwargs = {"length_mm": 1500.0, "d_left_mm": 100.0, "d_right_mm": 100.0, "separation_mm": 300.0}
    true_x, true_y, lam = 2.0, 40.0, math.radians(3.0)
    held = []
    for _ in range(120):
        shared = rng.normal(0.0, 0.3, 2)
        x_e = true_x + rng.normal(0.0, 3.0, runs) + rng.normal(0.0, 0.4, runs) + shared[0]
        y_e = true_y + rng.normal(0.0, 3.0, runs) + rng.normal(0.0, 0.4, runs) + shared[1]
        dth = lam + rng.normal(0.0, 2e-3, runs)
        cal = calibrate_straight(x_e, y_e, dth, 2 * np.arctan2(y_e, 1500.0 - x_e),
                                 sigma_mm=np.full(runs, 0.5), common_sigma_mm=np.full(runs, 0.3),
                                 lambda_source=LambdaSource.HEADING,
                                 bootstrap=120, **kwargs)
        f_lon = 1500.0 / math.hypot(1500.0 - true_x, true_y)
        held.append(cal.f_lon.ci95[0] <= f_lon <= cal.f_lon.ci95[1])
    print(f"{runs} runs: {np.mean(held):.0%} of 120 intervals hold the truth")
    assert 0.90 <= np.mean(held) <= 0.99, np.mean(held)
