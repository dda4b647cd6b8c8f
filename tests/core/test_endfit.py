"""The end-point fit of an omni or mecanum robot's wheels, on runs whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from station.core.endfit import EndRun, fit_end_points
from station.core.errors import IllPosedError
from station.core.kinematics import (
    Drive,
    Rotate,
    Step,
    Translate,
    WheelModel,
    end_pose,
    square,
    translation_square,
)  # fmt: skip

OMNI = WheelModel(Drive.OMNI3, (60.0, 60.0, 60.0), 150.0)
MECANUM = WheelModel(Drive.MECANUM, (80.0,) * 4, 300.0)
CASES = [(OMNI, WheelModel(Drive.OMNI3, (60.6, 59.4, 60.3), 151.5)),
         (MECANUM, WheelModel(Drive.MECANUM, (80.8, 79.2, 80.4, 79.6), 303.0))]
SIGMA_MM, SIGMA_RAD = 0.3, 5e-4


def _runs(programs: list[list[Step]], planned: WheelModel, actual: WheelModel, seed: int = 1, *,
          corners: bool = False, start_sd_rad: float = 0.0) -> list[EndRun]:
    """Noisy end points (and, with ``corners``, every stop between steps), in a run frame turned
    by a start heading error of ``start_sd_rad`` (1 sigma) when given."""
    rng = np.random.default_rng(seed)
    out = []
    for p in programs:
        d = rng.normal(0, start_sd_rad) if start_sd_rad else 0.0
        c, s = math.cos(d), math.sin(d)
        stops = []
        for k in range(1, len(p) + 1):
            x, y, h = end_pose(p[:k], planned, actual)
            stops.append((c * x + s * y + rng.normal(0, SIGMA_MM), -s * x + c * y + rng.normal(0, SIGMA_MM),
                          h - d + rng.normal(0, SIGMA_RAD)))
        (x, y, h), ways = stops[-1], tuple(stops[:-1]) if corners else ()
        out.append(EndRun(tuple(p), x, y, h, SIGMA_MM, SIGMA_RAD, ways, sigma_start_heading_rad=start_sd_rad))
    return out


def _omni_protocol(length_mm: float = 1000.0) -> list[list[Step]]:
    translations: list[list[Step]] = [[Translate(length_mm, d)] for d in (0.0, 90.0, 180.0, 270.0)]
    return 2 * [*translations, [Rotate(360.0)], [Rotate(-360.0)]]


@pytest.mark.parametrize(("nominal", "actual"), CASES)
def test_the_fit_recovers_every_wheel_and_the_size_and_closes_the_loop(nominal: WheelModel,
                                                                       actual: WheelModel) -> None:
    fit = fit_end_points(_runs(_omni_protocol(), nominal, actual), nominal)
    assert fit.size_fitted
    for d, true, sd in zip(fit.model.diameters_mm, actual.diameters_mm, fit.sigma_diameters_mm, strict=True):
        assert abs(d / true - 1) < 1e-3
        assert abs(d - true) < 4 * sd
    assert abs(fit.model.size_mm - actual.size_mm) < max(4 * fit.sigma_size_mm, 0.2)
    assert 0.3 < fit.chi2_per_dof < 3.0
    # Planned on the fitted wheels, the robot goes where it is told.
    for d in (0.0, 45.0, 135.0):
        target = (1000 * math.cos(math.radians(d)), 1000 * math.sin(math.radians(d)))
        before = math.dist(end_pose([Translate(1000.0, d)], nominal, actual)[:2], target)
        after = math.dist(end_pose([Translate(1000.0, d)], fit.model, actual)[:2], target)
        assert after < 0.05 * before


def test_squares_alone_calibrate_an_omni_robot() -> None:
    nominal, actual = CASES[0]
    programs = [square(600.0, cw) for cw in (True, False)] * 3 + [[Translate(600.0, 90.0)]] * 2
    fit = fit_end_points(_runs(programs, nominal, actual), nominal)
    pairs = zip(fit.model.diameters_mm, actual.diameters_mm, strict=True)
    assert all(abs(d / t - 1) < 2e-3 for d, t in pairs)


@pytest.mark.parametrize(("nominal", "actual"), CASES)
def test_squares_of_translations_alone_are_refused_but_count_beside_other_runs(nominal: WheelModel,
                                                                               actual: WheelModel) -> None:
    """A closed square returns to its start whatever the wheels' common scale: squares alone
    cannot calibrate it, and the fit says so rather than give a figure."""
    squares = [translation_square(600.0, cw) for cw in (True, False)] * 3
    with pytest.raises(IllPosedError, match="whatever the wheels' common scale"):
        fit_end_points(_runs(squares, nominal, actual), nominal)
    fit = fit_end_points(_runs(squares + _omni_protocol(), nominal, actual), nominal)
    pairs = zip(fit.model.diameters_mm, actual.diameters_mm, strict=True)
    assert all(abs(d / t - 1) < 1e-3 for d, t in pairs)


@pytest.mark.parametrize(("nominal", "actual"), CASES)
def test_the_corners_where_a_robot_paused_make_squares_of_translations_count(nominal: WheelModel,
                                                                             actual: WheelModel) -> None:
    """Measured at every corner (the robot pauses between steps), each leg of a square of
    translations is a run of its own, and the start heading's error, shared by all four, is fitted
    rather than taken four times."""
    squares = [translation_square(600.0, cw) for cw in (True, False)] * 3
    fit = fit_end_points(_runs(squares, nominal, actual, corners=True, start_sd_rad=3e-4), nominal)
    for d, true, sd in zip(fit.model.diameters_mm, actual.diameters_mm, fit.sigma_diameters_mm, strict=True):
        assert abs(d / true - 1) < 1e-3 and abs(d - true) < 4 * sd


def test_without_turns_on_the_spot_the_size_is_held() -> None:
    nominal, actual = CASES[0]
    programs = [[Translate(1000.0, d)] for d in (0.0, 90.0, 180.0, 270.0)] * 2
    fit = fit_end_points(_runs(programs, nominal, actual), nominal)
    assert not fit.size_fitted and fit.model.size_mm == nominal.size_mm


def test_runs_in_one_direction_cannot_tell_the_wheels_apart() -> None:
    nominal, actual = CASES[0]
    with pytest.raises(IllPosedError, match="at least two"):
        fit_end_points(_runs([[Translate(1000.0)]] * 4, nominal, actual), nominal)
