"""Calibration from whole trajectories: the effective wheel diameters (and the wheel
separation, where the runs pin it down) that make the robot's own dead reckoning from its
wheel angles follow the camera's track through every run, not only to its end point.

For each run, the encoder's wheel angles at the tracked frames' times are integrated from the
measured start pose with a trial geometry (D_L, D_R, b) (the midpoint rule, as the robot's
odometry does), and the predicted pose is compared with the tracked one at every frame:

    ds = (D_R/2 dtheta_R + D_L/2 dtheta_L) / 2,     dphi = (D_R/2 dtheta_R - D_L/2 dtheta_L) / b

The residuals are the position differences over the tracker's per-frame noise and the heading
difference over its heading noise; ``scipy.optimize.least_squares`` finds the geometry, and the
offset between the robot's clock and the camera's (a lag of 20 ms at 300 mm/s puts the
dead-reckoned robot 6 mm behind the tracked one all through the drive, which the diameters
must not absorb): the wheel angles are read from the log at each frame's time plus it. What the
runs can tell apart: straight runs fix the diameters' sum (the distance) and the ratio
(D_R - D_L) / b (the heading), not b itself, so b is held at its nominal value unless the runs
turn on the spot (squares, rotations): a pivot turns by (D_R theta_R - D_L theta_L) / (2 b)
with the wheels going opposite ways, which separates b from the diameters.

Intervals are the fit's covariance scaled by its residual variance, and widened by the
correlation of consecutive frames' errors (the residuals' lag-one autocorrelation, as an
effective sample size): a track's errors are not independent from frame to frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

Array = NDArray[np.float64]

PIVOT_MIN_RAD = math.radians(90.0)   # turned on the spot over the set: enough to fit b


@dataclass(frozen=True)
class RunTrack:
    """One run as the fit sees it: the tracked poses at frame times (floor frame, mm and rad;
    NaN where unseen) from within its start rest to within its stop rest, the encoder log's
    samples over the same time and a little beyond (video clock, rad), and the start pose it
    is integrated from (the start rest's)."""

    t_s: Array
    x_mm: Array
    y_mm: Array
    heading_rad: Array
    log_t_s: Array
    log_left_rad: Array
    log_right_rad: Array
    start: tuple[float, float, float]

    def wheels(self, offset_s: float = 0.0) -> tuple[Array, Array]:
        """The wheel angles at the frames' times, the log read ``offset_s`` later than them."""
        t = self.t_s + offset_s
        return np.interp(t, self.log_t_s, self.log_left_rad), np.interp(t, self.log_t_s, self.log_right_rad)


@dataclass(frozen=True)
class WheelFit:
    """The geometry the tracks give, with 1-sigma uncertainties; ``separation_fitted`` False when
    the runs could not tell b (it is then the nominal value)."""

    d_left_mm: float
    d_right_mm: float
    separation_mm: float
    sigma_d_left_mm: float
    sigma_d_right_mm: float
    sigma_separation_mm: float
    separation_fitted: bool
    clock_offset_s: float    # added to a video time to read the encoder log at it (log behind: < 0)
    rms_mm: float            # of the position residuals
    frames: int
    # With b held: how far each mm of error in the nominal b moves (D_L, D_R), mm/mm. The
    # diameters' sigmas do not include it: b's own error is the lab's to state.
    d_per_separation: tuple[float, float] = (0.0, 0.0)


def dead_reckoned(run: RunTrack, d_left_mm: float, d_right_mm: float, separation_mm: float,
                  offset_s: float = 0.0) -> tuple[Array, Array, Array]:
    """The robot's own pose at each frame of the run, from its wheel angles and this geometry."""
    left, right = run.wheels(offset_s)
    dl = np.diff(left) * d_left_mm / 2.0
    dr = np.diff(right) * d_right_mm / 2.0
    dphi = (dr - dl) / separation_mm
    x0, y0, h0 = run.start
    heading = h0 + np.concatenate([[0.0], np.cumsum(dphi)])
    mid = heading[:-1] + dphi / 2.0
    ds = (dl + dr) / 2.0
    x = x0 + np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = y0 + np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return x, y, heading


def fit_wheels(runs: Sequence[RunTrack], *, d_left_mm: float, d_right_mm: float, separation_mm: float,
               position_sigma_mm: float = 0.3, heading_sigma_rad: float = 1e-3) -> WheelFit:
    """The geometry that makes dead reckoning follow the tracks; starts from the nominal one.

    Raises ValueError when there is nothing to fit (no run with frames and wheel angles).
    """
    runs = [r for r in runs if r.t_s.size >= 3]
    if not runs:
        raise ValueError("a whole-trajectory fit needs runs with tracked frames and wheel angles")
    with_b = sum(_pivot_rad(r) for r in runs) >= PIVOT_MIN_RAD
    fit, parts, jac, residual = _fit(runs, (d_left_mm, d_right_mm), separation_mm, with_b,
                                     position_sigma_mm, heading_sigma_rad)
    n, k = residual.size, fit.size
    variance = float(residual @ residual) / max(n - k, 1)
    inflation = _correlation_factor([ex for ex, _, _ in parts])
    covariance = np.linalg.pinv(jac.T @ jac) * variance * inflation
    sd = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    d_l, d_r = float(fit[0]), float(fit[1])
    b = float(fit[2]) if with_b else separation_mm
    slope = (0.0, 0.0)
    if not with_b:   # what the held b costs: refit from this solution with b 1 mm longer
        moved, *_ = _fit(runs, (d_l, d_r), separation_mm + 1.0, False, position_sigma_mm, heading_sigma_rad,
                         offset_s=float(fit[-1]))
        slope = (float(moved[0]) - d_l, float(moved[1]) - d_r)
    positions = np.concatenate([np.concatenate([ex, ey]) for ex, ey, _ in parts])
    return WheelFit(d_l, d_r, b, float(sd[0]), float(sd[1]), float(sd[2]) if with_b else 0.0, with_b,
                    float(fit[-1]), float(np.sqrt(np.mean(np.square(positions)))),
                    int(sum(ex.size for ex, _, _ in parts)), slope)


def _fit(runs: Sequence[RunTrack], diameters_mm: tuple[float, float], separation_mm: float, with_b: bool,
         position_sigma_mm: float, heading_sigma_rad: float, offset_s: float = 0.0,
         ) -> tuple[Array, list[tuple[Array, Array, Array]], Array, Array]:
    """Least squares from (D_L, D_R[, b], clock offset) = the start given: the solution, each
    run's (x, y, heading) errors at it, the Jacobian and the weighted residuals."""
    start = np.array([*diameters_mm, *([separation_mm] if with_b else []), offset_s])

    def errors(p: Array) -> list[tuple[Array, Array, Array]]:
        out = []
        for r in runs:
            x, y, h = dead_reckoned(r, float(p[0]), float(p[1]), float(p[2]) if with_b else separation_mm,
                                    float(p[-1]))
            ok = np.isfinite(r.x_mm) & np.isfinite(r.heading_rad)
            turned = np.angle(np.exp(1j * (h[ok] - r.heading_rad[ok])))
            out.append((x[ok] - r.x_mm[ok], y[ok] - r.y_mm[ok], turned))
        return out

    def residuals(p: Array) -> Array:
        return np.concatenate([np.concatenate([ex / position_sigma_mm, ey / position_sigma_mm,
                                               eh / heading_sigma_rad]) for ex, ey, eh in errors(p)])

    scale = np.array([abs(v) * 1e-3 for v in start[:-1]] + [0.01])
    fit = scipy.optimize.least_squares(residuals, start, x_scale=scale, method="lm")
    return fit.x, errors(fit.x), fit.jac, fit.fun


def _pivot_rad(run: RunTrack) -> float:
    """How far the run turned with its wheels going opposite ways (on the spot), in wheel angle."""
    left, right = run.wheels()
    dl, dr = np.diff(left), np.diff(right)
    opposite = dl * dr < 0
    return float(np.sum(np.minimum(np.abs(dl[opposite]), np.abs(dr[opposite]))))


def _correlation_factor(errors: Sequence[Array]) -> float:
    """(1 + rho) / (1 - rho) for the residuals' lag-one autocorrelation rho: how much less one
    frame tells than an independent one would (1 when they are independent)."""
    rhos = []
    for e in errors:
        e = e - e.mean()
        if e.size > 3 and float(e @ e) > 0:
            rhos.append(float(e[1:] @ e[:-1]) / float(e @ e))
    rho = min(max(float(np.mean(rhos)) if rhos else 0.0, 0.0), 0.98)
    return (1.0 + rho) / (1.0 - rho)
