"""Calibration from whole trajectories: the effective wheel diameters (and the drive's size,
where the runs pin it down) that make the robot's own dead reckoning from its wheel angles
follow the camera's track through every run, not only to its end point. Any kinematics of
core.kinematics: a differential drive's D_L, D_R and b, an omni robot's three diameters and
wheel distance, a mecanum robot's four and L.

For each run, the encoder's wheel angles at the tracked frames' times are integrated from the
measured start pose with a trial model (the midpoint rule, as the robot's odometry does), and
the predicted pose is compared with the tracked one at every frame. For a differential drive:

    ds = (D_R/2 dtheta_R + D_L/2 dtheta_L) / 2,     dphi = (D_R/2 dtheta_R - D_L/2 dtheta_L) / b

The residuals are the position differences over the tracker's per-frame noise and the heading
difference over its heading noise; ``scipy.optimize.least_squares`` finds the geometry, and the
offset between the robot's clock and the camera's (a lag of 20 ms at 300 mm/s puts the
dead-reckoned robot 6 mm behind the tracked one all through the drive, which the diameters
must not absorb): the wheel angles are read from the log at each frame's time plus it. What the
runs can tell apart: straight runs fix the diameters' sum (the distance) and the ratio
(D_R - D_L) / b (the heading), not b itself, so b is held at its nominal value unless the runs
turn on the spot (squares, rotations): a pivot turns by (D_R theta_R - D_L theta_L) / (2 b)
with the wheels going opposite ways, which separates b from the diameters. The same holds for
every drive: its size enters only the turning, and is fitted when the robot turned on the spot
by ``TURN_MIN_DEG`` over the set.

Intervals are the fit's covariance scaled by its residual variance, and widened by the
correlation of consecutive frames' errors (the residuals' lag-one autocorrelation, as an
effective sample size): a track's errors are not independent from frame to frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.errors import NotEnoughDataError
from station.core.kinematics import WheelModel, dead_reckon, widened_by_scale

Array = NDArray[np.float64]

TURN_MIN_DEG = 90.0   # turned on the spot over the set: enough to fit the drive's size


@dataclass(frozen=True)
class RunTrack:
    """One run as the fit sees it: the tracked poses at frame times (floor frame, mm and rad;
    NaN where unseen) from within its start rest to within its stop rest, the encoder log's
    samples over the same time and a little beyond (video clock; one column of angles, rad, per
    wheel), and the start pose it is integrated from (the start rest's)."""

    t_s: Array
    x_mm: Array
    y_mm: Array
    heading_rad: Array
    log_t_s: Array
    log_wheels_rad: Array
    start: tuple[float, float, float]

    def wheels(self, offset_s: float = 0.0) -> Array:
        """The wheel angles (frames, wheels) at the frames' times, the log read ``offset_s`` later."""
        t = self.t_s + offset_s
        return np.column_stack([np.interp(t, self.log_t_s, w) for w in np.asarray(self.log_wheels_rad).T])


@dataclass(frozen=True)
class WheelFit:
    """The wheels the tracks give, with 1-sigma uncertainties (mm); ``size_fitted`` False when the
    runs could not tell the drive's size (it is then the nominal one)."""

    model: WheelModel
    sigma_diameters_mm: tuple[float, ...]
    sigma_size_mm: float
    size_fitted: bool
    clock_offset_s: float    # added to a video time to read the encoder log at it (log behind: < 0)
    rms_mm: float            # of the position residuals
    frames: int
    # With the size held: how far each mm of error in the nominal size moves each diameter,
    # mm/mm. The diameters' sigmas do not include it: the size's own error is the lab's to state.
    d_per_size: tuple[float, ...] = ()
    scale_sigma: float = 0.0   # the mapping's relative scale uncertainty, included in the sigmas

    def with_scale_sigma(self, relative: float) -> WheelFit:
        """The fit with a scale uncertainty shared by every run (the lens's and the survey's, which
        stretch every track alike and so every diameter and the size) added to its sigmas."""
        diameters, size = widened_by_scale(self.model, self.sigma_diameters_mm, self.sigma_size_mm, relative)
        return replace(self, sigma_diameters_mm=diameters, sigma_size_mm=size if self.size_fitted else 0.0,
                       scale_sigma=relative)

    # A differential drive's figures by name.
    @property
    def d_left_mm(self) -> float:
        return self.model.diameters_mm[0]

    @property
    def d_right_mm(self) -> float:
        return self.model.diameters_mm[1]

    @property
    def separation_mm(self) -> float:
        return self.model.size_mm

    @property
    def sigma_d_left_mm(self) -> float:
        return self.sigma_diameters_mm[0]

    @property
    def sigma_d_right_mm(self) -> float:
        return self.sigma_diameters_mm[1]

    @property
    def sigma_separation_mm(self) -> float:
        return self.sigma_size_mm

    @property
    def separation_fitted(self) -> bool:
        return self.size_fitted

    @property
    def d_per_separation(self) -> tuple[float, ...]:
        return self.d_per_size


def dead_reckoned(run: RunTrack, model: WheelModel, offset_s: float = 0.0,
                  start_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[Array, Array, Array]:
    """The robot's own pose at each frame of the run, from its wheel angles and this model, from
    the run's start pose moved by ``start_shift`` (dx mm, dy mm, dheading rad)."""
    start = tuple(a + b for a, b in zip(run.start, start_shift, strict=True))
    return dead_reckon(model, run.wheels(offset_s), (start[0], start[1], start[2]))


def fit_wheels(runs: Sequence[RunTrack], nominal: WheelModel, *, position_sigma_mm: float = 0.3,
               heading_sigma_rad: float = 1e-3) -> WheelFit:
    """The wheels that make dead reckoning follow the tracks; starts from the nominal ones.

    Raises NotEnoughDataError when there is nothing to fit (no run with frames and wheel angles).
    """
    runs = [r for r in runs if r.t_s.size >= 3]
    if not runs:
        raise NotEnoughDataError("a whole-trajectory fit needs runs with tracked frames and wheel angles")
    with_size = sum(_turned_on_the_spot_deg(r, nominal) for r in runs) >= TURN_MIN_DEG
    fit, parts, jac, residual = _fit(runs, nominal, with_size, position_sigma_mm, heading_sigma_rad)
    n, k = residual.size, fit.size
    variance = float(residual @ residual) / max(n - k, 1)
    inflation = _correlation_factor([ex for ex, _, _ in parts])
    covariance = np.linalg.pinv(jac.T @ jac) * variance * inflation
    sd = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    wheels = nominal.wheels
    offset_s = float(fit[wheels + (1 if with_size else 0)])
    model = _model(nominal, fit, with_size)
    slope: tuple[float, ...] = ()
    if not with_size:   # what the held size costs: refit from this solution with it 1 mm longer
        longer = model.scaled([1.0] * wheels, nominal.size_mm + 1.0)
        moved, *_ = _fit(runs, longer, False, position_sigma_mm, heading_sigma_rad, offset_s=offset_s)
        moved_by = zip(model.diameters_mm, moved[:wheels], strict=True)
        slope = tuple(float(d * (math.exp(float(m)) - 1.0)) for d, m in moved_by)
    positions = np.concatenate([np.concatenate([ex, ey]) for ex, ey, _ in parts])
    return WheelFit(model, tuple(float(d * e) for d, e in zip(model.diameters_mm, sd[:wheels], strict=True)),
                    float(model.size_mm * sd[wheels]) if with_size else 0.0, with_size, offset_s,
                    float(np.sqrt(np.mean(np.square(positions)))), int(sum(ex.size for ex, _, _ in parts)),
                    slope)


def _model(nominal: WheelModel, p: Array, with_size: bool) -> WheelModel:
    """The trial model of parameters ``p``: each wheel's log factor, [the size's,] the clock offset."""
    n = nominal.wheels
    size = nominal.size_mm * math.exp(float(p[n])) if with_size else nominal.size_mm
    return nominal.scaled(np.exp(p[:n]).tolist(), size)


def _fit(runs: Sequence[RunTrack], nominal: WheelModel, with_size: bool, position_sigma_mm: float,
         heading_sigma_rad: float, offset_s: float = 0.0,
         ) -> tuple[Array, list[tuple[Array, Array, Array]], Array, Array]:
    """Least squares from ``nominal`` and the clock offset given: the solution (log factors of the
    wheels [and size], the offset, then each run's start pose correction), each run's (x, y,
    heading) errors at it, the Jacobian and the weighted residuals.

    Each run's start pose is fitted too: the start rest measures it to a few hundredths of a
    millimetre and degree, but dead reckoning turns a start heading 0.02 deg off into 0.3 mm
    across a metre, which the diameters would otherwise absorb (measured: a 13 s square of
    translations biased an omni robot's wheels by 7e-4 with the start held, 2e-4 without it)."""
    core = nominal.wheels + (1 if with_size else 0)
    start = np.array([0.0] * core + [offset_s] + [0.0] * (3 * len(runs)))

    def errors(p: Array) -> list[tuple[Array, Array, Array]]:
        model = _model(nominal, p, with_size)
        out = []
        for i, r in enumerate(runs):
            dx, dy, dh = (float(v) for v in p[core + 1 + 3 * i: core + 4 + 3 * i])
            x, y, h = dead_reckoned(r, model, float(p[core]), (dx, dy, dh))
            ok = np.isfinite(r.x_mm) & np.isfinite(r.heading_rad)
            turned = np.angle(np.exp(1j * (h[ok] - r.heading_rad[ok])))
            out.append((x[ok] - r.x_mm[ok], y[ok] - r.y_mm[ok], turned))
        return out

    def residuals(p: Array) -> Array:
        return np.concatenate([np.concatenate([ex / position_sigma_mm, ey / position_sigma_mm,
                                               eh / heading_sigma_rad]) for ex, ey, eh in errors(p)])

    scale = np.array([1e-3] * core + [0.01] + [0.1, 0.1, 1e-4] * len(runs))
    import scipy.optimize  # a quarter of a second to load: only when a set is fitted

    fit = scipy.optimize.least_squares(residuals, start, x_scale=scale, method="lm")
    return fit.x, errors(fit.x), fit.jac, fit.fun


def _turned_on_the_spot_deg(run: RunTrack, nominal: WheelModel) -> float:
    """How far the wheels turned the robot on the spot through the run (deg): the turning of the
    steps in which the robot's edge (half its size out) moved more by the turn than the centre
    by translation, a pivot rather than a drive that drifts."""
    twist = nominal.body_motion(np.diff(run.wheels(), axis=0))
    edge = np.abs(twist[:, 2]) * nominal.size_mm / 2
    pivot = edge > np.hypot(twist[:, 0], twist[:, 1])
    return math.degrees(float(np.sum(np.abs(twist[pivot, 2]))))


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
