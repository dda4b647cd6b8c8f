"""Calibration of a robot's wheels from its runs' end points: the effective wheel diameters and the
drive's size (core.kinematics) that put the robot where the camera saw it stop. Pure.

This is the seed paper's idea carried over to any kinematics. The seed (Maddahi et al.) drives
a differential robot straight, reads the lateral and longitudinal error at the end and turns
them into two corrective factors, F_lat (the wheels' ratio) and F_lon (their common scale). Its
reference 3 (Maddahi, Maddahi and Sepehri, Robotica 31(6), 2013) does the same for
omnidirectional robots from runs in several directions. That paper's text was not available to
us: the equations here are our own, from the kinematics alone, and are checked on rendered
robots whose wheels are known.

A run is a program of steps (core.kinematics: a translation at an angle, a turn on the spot; a
UMBmark square is eight of them) that the robot planned on its nominal model. Each step turns
the wheels in fixed proportion, so on wheels of diameters D_k and size S the robot ends at
``end_pose(program, nominal, actual)``, in closed form. A robot that pauses between the steps
(a square's corners) is measured there too: each pause is the program's first k steps' end, a
further three numbers (the commanded-rotation counterpart of the whole-trajectory fit, which
needs the wheel angles through the motion). The fit finds the D_k and S whose
predicted end poses match the measured ones over all runs, by least squares on

    (x_pred - x_s) / sigma,  (y_pred - y_s) / sigma,  (theta_pred - theta_s) / sigma_theta

What the runs can tell: a translation in direction psi moves the robot by the rim speeds of
the wheels that drive it in that direction, and turns it by their imbalance (for a three-wheel
omni robot, forward runs see wheels 2 and 3, lateral runs all three; for the mecanum, forward
and lateral runs see four independent combinations), so translations in two directions fix every
diameter. The size enters only the turning: it is fitted when the runs turn on the spot (at
least ``TURN_MIN_DEG`` over the set), and held at its nominal value otherwise. A closed square
(UMBmark's, or four translations with the heading held) comes back to its start whatever the
wheels' common scale, since every leg longer alike still closes: squares alone cannot tell it
unless the robot paused at the corners. A fit that knows a wheel no better than ``WEAK_MAX`` is
refused rather than reported. Intervals are the
covariance of the weighted fit, scaled up by the residuals' variance when the runs scatter more
than their stated uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.errors import IllPosedError, InvalidValueError, NotEnoughDataError
from station.core.kinematics import (
    Rotate,
    Step,
    Translate,
    WheelModel,
    end_pose,
    square,
    translation_square,
    widened_by_scale,
)  # fmt: skip
from station.core.measure import RunKind

Array = NDArray[np.float64]

TURN_MIN_DEG = 90.0     # commanded turning on the spot over the set: enough to fit the size
# A wheel known no better than this (relative, 1 sigma) is not known: wheels are off by about 1 %.
WEAK_MAX = 0.005


def program_of(kind: RunKind, length_mm: float, *, direction_deg: float = 0.0,
               turn_deg: float = 0.0) -> list[Step]:
    """What a run of ``kind`` tells the robot to drive: a square (of pivots or of translations),
    a turn of ``turn_deg`` on the spot, or a translation of ``length_mm`` at ``direction_deg``."""
    if kind in (RunKind.SQUARE_CW, RunKind.SQUARE_CCW):
        return square(length_mm, kind is RunKind.SQUARE_CW)
    if kind in (RunKind.TRANSLATION_SQUARE_CW, RunKind.TRANSLATION_SQUARE_CCW):
        return translation_square(length_mm, kind is RunKind.TRANSLATION_SQUARE_CW)
    if kind is RunKind.ROTATION:
        return [Rotate(turn_deg)]
    return [Translate(length_mm, direction_deg)]


@dataclass(frozen=True)
class EndRun:
    """One run for the fit: what the robot was told to do, and where it ended in its start frame
    (x along the start heading, mm; the heading change unwrapped, rad), with the end point's
    standard uncertainty (mm) and the heading change's (rad)."""

    program: tuple[Step, ...]
    x_s_mm: float
    y_s_mm: float
    dtheta_rad: float
    sigma_mm: float = 0.5
    sigma_heading_rad: float = 1e-3
    # Where the robot stopped between its steps, when it paused after each: the pose after the
    # first k steps for k = 1 .. len(program) - 1, in the start frame (as the end). Empty: the end only.
    waypoints: tuple[tuple[float, float, float], ...] = ()
    # How well the start heading is known (rad, 1 sigma): the run frame turns with its error, which
    # moves every point of the run alike; fitted as a nuisance with this prior (0: not fitted).
    sigma_start_heading_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.waypoints and len(self.waypoints) != len(self.program) - 1:
            raise InvalidValueError(f"{len(self.waypoints)} waypoints for a program of "
                                    f"{len(self.program)} steps (one after each step but the last)")

    @property
    def turn_deg(self) -> float:
        return float(sum(abs(s.angle_deg) for s in self.program if isinstance(s, Rotate)))


@dataclass(frozen=True)
class EndFit:
    """The wheels the end points give, with 1-sigma uncertainties (mm); ``size_fitted`` False when
    the runs did not turn on the spot (the size is then the nominal one)."""

    model: WheelModel                  # the fitted wheels
    nominal: WheelModel                # what the robot planned with
    sigma_diameters_mm: tuple[float, ...]
    sigma_size_mm: float
    size_fitted: bool
    runs: int
    chi2_per_dof: float                # residuals against the stated uncertainties (about 1: consistent)
    residual_mm: float                 # RMS of the end-point misfit
    scale_sigma: float = 0.0           # the mapping's relative scale uncertainty, included in the sigmas

    def with_scale_sigma(self, relative: float) -> EndFit:
        """The fit with a scale uncertainty shared by every run (the lens's and the survey's: every
        run's length, hence every diameter and the size, stretched alike) added to its sigmas;
        the runs' own scatter cannot show it."""
        diameters, size = widened_by_scale(self.model, self.sigma_diameters_mm, self.sigma_size_mm, relative)
        return replace(self, sigma_diameters_mm=diameters, sigma_size_mm=size if self.size_fitted else 0.0,
                       scale_sigma=relative)


def fit_end_points(runs: Sequence[EndRun], nominal: WheelModel,
                   command_factors: Sequence[float] | None = None) -> EndFit:
    """The wheel diameters (and size, when the runs turn) of ``nominal``'s robot that explain the
    runs' end points; ``command_factors``: per-wheel multipliers the robot applied to its commands.

    Raises NotEnoughDataError with fewer measurements than unknowns, IllPosedError when the runs
    cannot tell the wheels apart."""
    runs = list(runs)
    n = nominal.wheels
    with_size = sum(r.turn_deg for r in runs) >= TURN_MIN_DEG
    k = n + (1 if with_size else 0)
    if 3 * sum(len(r.waypoints) + 1 for r in runs) <= k:
        raise NotEnoughDataError(f"{len(runs)} runs give {3 * len(runs)} numbers for {k} unknowns: drive "
                                 "more runs, in at least two directions")
    # Each run's start heading error turns all its points alike: a nuisance of its own, with the
    # rest's stated uncertainty as prior, so that a square's corners are not taken as independent.
    turned = [i for i, r in enumerate(runs) if r.sigma_start_heading_rad > 0]

    def model_of(p: Array) -> WheelModel:
        size = nominal.size_mm * math.exp(float(p[n])) if with_size else nominal.size_mm
        return nominal.scaled(np.exp(p[:n]).tolist(), size)

    def per_run(p: Array) -> list[tuple[Array, list[float]]]:
        """Each run's weighted misfits: (stops, 3) at its waypoints then its end, and its prior."""
        actual = model_of(p)
        delta = dict(zip(turned, p[k:], strict=True))
        out = []
        for i, r in enumerate(runs):
            d = float(delta.get(i, 0.0))
            c, s = math.cos(d), math.sin(d)
            stops = [(r.program[:j], w) for j, w in enumerate(r.waypoints, start=1)]
            misfit = []
            for program, (xs, ys, hs) in (*stops, (r.program, (r.x_s_mm, r.y_s_mm, r.dtheta_rad))):
                x, y, h = end_pose(program, nominal, actual, command_factors)
                # As measured in a run frame turned by d: the point turned by -d, the turn less d.
                xm, ym = c * x + s * y, -s * x + c * y
                misfit.append([(xm - xs) / r.sigma_mm, (ym - ys) / r.sigma_mm,
                               (h - d - hs) / r.sigma_heading_rad])
            out.append((np.asarray(misfit), [d / r.sigma_start_heading_rad] if i in delta else []))
        return out

    def residuals(p: Array) -> Array:
        return np.concatenate([np.concatenate([m.ravel(), prior]) for m, prior in per_run(p)])

    import scipy.optimize  # a quarter of a second to load: only when a set is fitted

    fit = scipy.optimize.least_squares(residuals, np.zeros(k + len(turned)), method="lm",
                                       x_scale=np.array([1e-3] * k + [1e-4] * len(turned)))
    model = model_of(fit.x)
    dof = max(fit.fun.size - fit.x.size, 1)
    chi2 = float(fit.fun @ fit.fun) / dof
    jac = fit.jac
    advice = ("drive translations in at least two directions (forward and sideways), and turns on the spot; "
              "a closed square comes back to its start whatever the wheels' common scale (every leg longer "
              "alike still closes), so squares alone cannot tell it, unless the robot pauses at the corners")
    if np.linalg.matrix_rank(jac) < fit.x.size:
        raise IllPosedError(f"these runs cannot tell the wheels apart: {advice}")
    cov = np.linalg.inv(jac.T @ jac) * max(chi2, 1.0)
    sd_log = np.sqrt(np.maximum(np.diag(cov)[:k], 0.0))
    weakest = float(np.max(sd_log[:n]))
    if weakest > WEAK_MAX:
        raise IllPosedError(f"these runs tell the wheels only to {100 * weakest:.1f} % (1 sigma): {advice}")
    sd_d = tuple(float(d * s) for d, s in zip(model.diameters_mm, sd_log[:n], strict=True))
    sd_size = float(model.size_mm * sd_log[n]) if with_size else 0.0
    ends_mm = [np.hypot(*m[-1, :2]) * r.sigma_mm for (m, _), r in zip(per_run(fit.x), runs, strict=True)]
    return EndFit(model, nominal, sd_d, sd_size, with_size, len(runs), chi2,
                  float(np.sqrt(np.mean(np.square(ends_mm)))))
