"""The whole-trajectory fit: known wheels recovered from noisy tracks and an offset clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from station.core.errors import NotEnoughDataError
from station.core.kinematics import Drive, WheelModel
from station.core.wheelfit import RunTrack, dead_reckoned, fit_wheels

TRUE = (99.5, 100.5, 304.0)      # D_L, D_R, b
NOMINAL = (100.0, 100.0, 300.0)
TRUE_MODEL = WheelModel(Drive.DIFFERENTIAL, TRUE[:2], TRUE[2])
NOMINAL_MODEL = WheelModel(Drive.DIFFERENTIAL, NOMINAL[:2], NOMINAL[2])


def _smooth(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return s * s * (3 - 2 * s)


def _wheel_program(legs: list[tuple[float, float]], d_mm: float = 100.0, b_mm: float = 300.0,
                   rate_hz: float = 200.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wheel angles (rad) for legs of (forward mm, then pivot rad) as commanded with the nominal
    geometry, with a second's rest before and after; times at ``rate_hz``."""
    left, right = [np.zeros(int(rate_hz))], [np.zeros(int(rate_hz))]
    for forward, pivot in legs:
        for dl, dr, seconds in ((forward, forward, max(forward / 300.0, 0.1)),
                                (-pivot * b_mm / 2, pivot * b_mm / 2, abs(pivot) / 1.5 + 0.1)):
            n = max(2, int(seconds * rate_hz))
            left.append(left[-1][-1] + _smooth(n) * dl / (d_mm / 2))
            right.append(right[-1][-1] + _smooth(n) * dr / (d_mm / 2))
    left.append(np.full(int(rate_hz), left[-1][-1]))
    right.append(np.full(int(rate_hz), right[-1][-1]))
    lw, rw = np.concatenate(left), np.concatenate(right)
    return np.arange(lw.size) / rate_hz, lw, rw


def _run(legs: list[tuple[float, float]], rng: np.random.Generator, *, offset_s: float = 0.03,
         fps: float = 30.0) -> RunTrack:
    t_log, left, right = _wheel_program(legs)
    start = (200.0 * rng.standard_normal(), 100.0 * rng.standard_normal(), rng.uniform(-math.pi, math.pi))
    frames = np.arange(0.0, t_log[-1] - 0.1, 1.0 / fps)
    # The truth: the true geometry driven by the wheels at the frames' true times; the log's clock
    # runs offset_s behind the video's.
    wheels = np.column_stack([left, right])
    truth = RunTrack(frames, frames, frames, frames, t_log, wheels, start)
    x, y, h = dead_reckoned(truth, TRUE_MODEL)
    x, y = x + 0.2 * rng.standard_normal(x.size), y + 0.2 * rng.standard_normal(y.size)
    h = h + 5e-4 * rng.standard_normal(h.size)
    x[rng.random(x.size) < 0.05] = np.nan   # frames without the marker
    return RunTrack(frames, x, y, np.angle(np.exp(1j * h)), t_log - offset_s, wheels, start)


def test_squares_give_the_diameters_and_the_separation() -> None:
    rng = np.random.default_rng(4)
    square = [(800.0, math.pi / 2)] * 4
    runs = [_run(square, rng) for _ in range(3)] + [_run([(800.0, -math.pi / 2)] * 4, rng) for _ in range(3)]
    fit = fit_wheels(runs, NOMINAL_MODEL)
    assert fit.separation_fitted
    assert fit.d_left_mm == pytest.approx(TRUE[0], rel=1e-3)
    assert fit.d_right_mm == pytest.approx(TRUE[1], rel=1e-3)
    assert fit.separation_mm == pytest.approx(TRUE[2], abs=0.5)
    assert fit.clock_offset_s == pytest.approx(-0.03, abs=0.005)   # the log's clock is 30 ms behind
    assert fit.rms_mm == pytest.approx(0.2, rel=0.2)   # what is left is the tracker's noise
    # The intervals say about what the errors are (within a few sigma).
    for got, want, sd in ((fit.d_left_mm, TRUE[0], fit.sigma_d_left_mm),
                          (fit.d_right_mm, TRUE[1], fit.sigma_d_right_mm),
                          (fit.separation_mm, TRUE[2], fit.sigma_separation_mm)):
        assert sd > 0 and abs(got - want) < 5 * sd + 1e-3 * want


def test_straight_runs_hold_the_separation_and_fit_the_diameters() -> None:
    rng = np.random.default_rng(5)
    runs = [_run([(1500.0, 0.0)], rng) for _ in range(5)]
    fit = fit_wheels(runs, NOMINAL_MODEL)
    # b cannot be told from straight runs: held at its nominal value, and the diameters then carry
    # the heading as (D_R - D_L) / b does.
    assert not fit.separation_fitted and fit.separation_mm == NOMINAL[2]
    assert (fit.d_left_mm + fit.d_right_mm) == pytest.approx(TRUE[0] + TRUE[1], rel=1e-3)
    ratio = (TRUE[1] - TRUE[0]) / TRUE[2]
    assert (fit.d_right_mm - fit.d_left_mm) / fit.separation_mm == pytest.approx(ratio, rel=0.02)
    # What the held b costs is stated: with the true b's 4 mm added along it, the diameters are true.
    dl, dr = fit.d_per_separation
    assert dl == pytest.approx(-ratio / 2, rel=0.05) and dr == pytest.approx(ratio / 2, rel=0.05)
    miss = TRUE[2] - NOMINAL[2]
    assert fit.d_left_mm + miss * dl == pytest.approx(TRUE[0], abs=2e-3)
    assert fit.d_right_mm + miss * dr == pytest.approx(TRUE[1], abs=2e-3)


def test_nothing_to_fit() -> None:
    with pytest.raises(NotEnoughDataError, match="needs runs"):
        fit_wheels([], NOMINAL_MODEL)
