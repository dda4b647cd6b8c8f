"""The odometry calibrator: the seed paper's corrective factors and UMBmark. Pure maths.

Conventions and equations: docs/conventions.md, "The seed paper's calibrator" and "UMBmark"; mm, radians.

Seed paper (Maddahi), for a set of N straight runs of commanded length L:

    lambda = (D_R theta_R - D_L theta_L) / (4 l)      with l = b / 2, HALF the wheel separation
    F_lat  = D_L / D_R + 4 l lambda / (D_R theta_L)
    F_lon  = L / sqrt((L - dx)^2 + dy^2)               dx, dy: means of x_e, y_e over the set

and the mean-preserving per-wheel multipliers c_L = F_lon 2 F_lat / (1 + F_lat),
c_R = F_lon 2 / (1 + F_lat). lambda is the mean over the runs of either the marker's heading
change or the chord angle 2 atan2(y_s, x_s); the one with the smaller standard error is used.

UMBmark (Borenstein & Feng 1996): return-position errors of n CW and n CCW squares of side L,
expressed in the frame of the first leg (x along it, y to its left); E_d uses the NOMINAL b.
Its c_L = 2 / (E_d + 1) and c_R = 2 / (1 / E_d + 1) correct the wheel DIAMETERS the robot's
odometry and planning use (D_L = c_L D_nominal), unlike the seed paper's speed multipliers.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.core.errors import InvalidValueError, NotEnoughDataError

Array = NDArray[np.float64]


class LambdaSource(enum.Enum):
    """Which measurement of the heading change lambda entered eq. (4)."""

    HEADING = "heading"   # the marker's heading change
    CHORD = "chord"       # 2 atan2(y_s, x_s): about ten times more precise on a long straight run


@dataclass(frozen=True)
class Estimate:
    """A value with its standard error and bootstrap 95 % interval, in the value's own unit."""

    value: float
    std_error: float
    ci95: tuple[float, float]   # bootstrap percentile interval over the runs

    def scaled(self, factor: float) -> Estimate:
        """The same estimate in another unit (e.g. ``math.degrees(1)`` for radians to degrees)."""
        return Estimate(self.value * factor, self.std_error * factor,
                        (self.ci95[0] * factor, self.ci95[1] * factor))

    def text(self, digits: int = 5) -> str:
        """The value with its bootstrap 95 % interval, as a person reads it."""
        return f"{self.value:.{digits}f} (95 % {self.ci95[0]:.{digits}f} to {self.ci95[1]:.{digits}f})"


class Method(enum.Enum):
    """How a calibration was computed, and so what its c_L, c_R mean."""

    SEED = "seed"          # the seed paper's F_lat, F_lon: per-wheel speed command multipliers
    UMBMARK = "umbmark"    # Borenstein & Feng: corrected wheel diameters and wheelbase for odometry
    TRAJECTORY = "trajectory"   # core.wheelfit: the diameters and wheelbase the whole tracks give
    WHEELS = "wheels"      # core.endfit: an omni or mecanum robot's every wheel and its size, from end points


@dataclass(frozen=True)
class AppliedCalibration:
    """The calibration a robot ran with during a set: ``[applied_calibration]`` in station.toml.

    ``c_left``, ``c_right`` are what the robot applied: speed command multipliers for the seed
    method, diameter factors (of the nominal diameter) in the odometry for UMBmark and the
    whole-trajectory fit. An omni or mecanum robot's calibration gives ``wheel_factors``, each
    wheel's diameter factor (of the nominal) in the model it plans and dead-reckons with, and
    ``size_mm``, the drive's corrected size (core.kinematics); its c_left, c_right stay 1.
    """

    from_set: str
    date: str
    c_left: float
    c_right: float
    method: Method = Method.SEED
    f_lat: float | None = None
    f_lon: float | None = None
    wheel_separation_mm: float | None = None   # UMBmark's or the fit's corrected b
    wheel_factors: tuple[float, ...] = ()      # omni, mecanum: every wheel's diameter factor
    size_mm: float | None = None               # omni, mecanum: the corrected wheel distance or L

    def __post_init__(self) -> None:
        for name, value in (("c_left", self.c_left), ("c_right", self.c_right),
                            *((f"wheel_factors[{i}]", f) for i, f in enumerate(self.wheel_factors))):
            if not 0.5 < value < 2.0:
                raise InvalidValueError(f"{name} = {value} is not a plausible wheel factor (0.5 to 2)")


@dataclass(frozen=True)
class StraightCalibration:
    """The seed paper's eq. (4)-(5) from a set of straight runs, with intervals.

    ``f_lat``: the left-to-right wheel speed ratio that drives straight; ``f_lon``: the common
    scale that drives the commanded length; ``c_left``, ``c_right``: the mean-preserving
    per-wheel command multipliers; ``lambda_used`` says whether the heading or the chord gave
    lambda.
    """

    n: int
    length_mm: float
    lambda_heading: Estimate
    lambda_chord: Estimate
    lambda_used: LambdaSource
    f_lat: Estimate
    f_lon: Estimate
    c_left: Estimate
    c_right: Estimate
    wheel_diameter_left_mm: float    # the corrected diameters the multipliers imply
    wheel_diameter_right_mm: float


@dataclass(frozen=True)
class UMBmark:
    """Borenstein & Feng's UMBmark from CW and CCW squares: centres of gravity (mm), alpha and
    beta (rad), E_d = D_R/D_L, E_b, the corrected wheelbase (mm) and the odometry's diameter
    factors c_L, c_R.
    """

    n_cw: int
    n_ccw: int
    x_cg_cw_mm: float
    y_cg_cw_mm: float
    x_cg_ccw_mm: float
    y_cg_ccw_mm: float
    e_max_syst_mm: float
    alpha_rad: float
    beta_rad: float
    radius_mm: float
    e_d: float          # D_R / D_L
    e_b: float          # b_actual / b_nominal
    wheel_separation_mm: float      # corrected: E_b times the nominal
    c_left: float                   # B&F's DIAMETER factors: D_L = c_L D_nominal, D_R = c_R D_nominal
    c_right: float                  # (for the odometry model; a speed command would use 1 / c)


def _t975(dof: float) -> float:
    """Student's t at 97.5 % for ``dof`` degrees of freedom (inf: the normal's 1.96)."""
    if not math.isfinite(dof) or dof > 1e6:
        return 1.959963984540054
    from scipy.stats import t  # loaded when a calibration is computed, not with the package

    return float(t.ppf(0.975, max(dof, 1.0)))


def _mean_se(x: Array) -> tuple[float, float]:
    n = x.size
    return float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")


def seed_factors(lam: float, dx_mm: float, dy_mm: float, *, length_mm: float, d_left_mm: float,
                 d_right_mm: float, separation_mm: float, theta_left_rad: float) -> tuple[float, float]:
    """(F_lat, F_lon) from a heading change, mean errors and the nominal geometry."""
    half = separation_mm / 2.0  # the paper's l
    f_lat = d_left_mm / d_right_mm + 4.0 * half * lam / (d_right_mm * theta_left_rad)
    f_lon = length_mm / math.hypot(length_mm - dx_mm, dy_mm)
    return f_lat, f_lon


def multipliers(f_lat: float, f_lon: float) -> tuple[float, float]:
    """Mean-preserving per-wheel command multipliers (c_L, c_R)."""
    return f_lon * 2.0 * f_lat / (1.0 + f_lat), f_lon * 2.0 / (1.0 + f_lat)


def calibrate_straight(x_e_mm: Array, y_e_mm: Array, dtheta_rad: Array, chord_rad: Array, *,
                       length_mm: float, d_left_mm: float, d_right_mm: float, separation_mm: float,
                       theta_left_rad: Array | None = None, sigma_mm: Array | None = None,
                       common_sigma_mm: Array | None = None, lateral_sigma_mm: Array | None = None,
                       lateral_common_sigma_mm: Array | None = None,
                       lambda_source: LambdaSource | None = None, bootstrap: int = 2000,
                       seed: int = 0) -> StraightCalibration:
    """The seed paper's calibration from N >= 2 straight runs (arrays of length N).

    ``theta_left_rad``: the left wheel's rotation in each run (encoder log); by default the
    commanded L / (D_L / 2). ``sigma_mm``: each run's standard uncertainty of x_e (and of y_e,
    unless ``lateral_sigma_mm`` gives that); ``common_sigma_mm``: the part of it the runs share
    (the survey's, the lens's, the floor's, the typed height's), and ``lateral_common_sigma_mm``
    of y_e's (by default the same).

    A factor's variance has two parts. What the runs' scatter says (the robot's own scatter
    with each run's measurement noise in it), from resampling the runs, corrected to the
    unbiased n / (n - 1), and never below what the runs' own uncertainty alone would give;
    and what the runs share, which no number of runs averages away, from draws moving every run
    alike. The first is estimated from n runs, so the 95 % interval is Student's t with the
    degrees of freedom of the sum (Welch-Satterthwaite): at three runs a percentile bootstrap
    would be some 2.7 times too narrow.
    """
    x_e, y_e = np.asarray(x_e_mm, float), np.asarray(y_e_mm, float)
    n = x_e.size
    if n < 2:
        raise NotEnoughDataError(f"a calibration needs at least 2 runs; this set has {n}")
    th_l = (np.full(n, length_mm / (d_left_mm / 2.0)) if theta_left_rad is None
            else np.asarray(theta_left_rad, float))
    lam_h, lam_c = np.asarray(dtheta_rad, float), np.asarray(chord_rad, float)
    source = lambda_source or (LambdaSource.CHORD if _mean_se(lam_c)[1] <= _mean_se(lam_h)[1]
                               else LambdaSource.HEADING)
    lam = lam_c if source is LambdaSource.CHORD else lam_h
    sigma = np.zeros(n) if sigma_mm is None else np.asarray(sigma_mm, float)
    common = np.zeros(n) if common_sigma_mm is None else np.minimum(np.asarray(common_sigma_mm, float), sigma)
    own = np.sqrt(sigma**2 - common**2)
    lateral = sigma if lateral_sigma_mm is None else np.asarray(lateral_sigma_mm, float)
    common_lateral = common if lateral_common_sigma_mm is None else np.asarray(lateral_common_sigma_mm, float)
    lateral = np.maximum(lateral, common_lateral)
    own_lateral = np.sqrt(lateral**2 - common_lateral**2)
    zero = np.zeros(n)

    def factors(idx: NDArray[np.int64], ex: Array = zero,
                ey: Array = zero) -> tuple[float, float, float, float]:
        # A lateral shift of the stop point by ey turns the chord by 2 ey / L.
        dlam = 2.0 * ey / length_mm if source is LambdaSource.CHORD else zero
        fl, fo = seed_factors(float((lam[idx] + dlam).mean()), float((x_e[idx] + ex).mean()),
                              float((y_e[idx] + ey).mean()), length_mm=length_mm, d_left_mm=d_left_mm,
                              d_right_mm=d_right_mm, separation_mm=separation_mm,
                              theta_left_rad=float(th_l[idx].mean()))
        cl, cr = multipliers(fl, fo)
        return fl, fo, cl, cr

    point = factors(np.arange(n))
    rng = np.random.default_rng(seed)
    every = np.arange(n)
    resampled = np.array([factors(rng.integers(0, n, n)) for _ in range(bootstrap)])
    own_noise = np.array([factors(every, rng.normal(0.0, own), rng.normal(0.0, own_lateral))
                          for _ in range(bootstrap)])
    shared_noise = []
    for _ in range(bootstrap):
        shared = rng.normal(0.0, 1.0, 2)
        shared_noise.append(factors(every, shared[0] * common, shared[1] * common_lateral))
    shared_var = np.var(np.array(shared_noise), axis=0, ddof=1)
    scatter_var = np.maximum(np.var(resampled, axis=0, ddof=1) * n / (n - 1),
                             np.var(own_noise, axis=0, ddof=1))

    def est(i: int) -> Estimate:
        total = float(scatter_var[i] + shared_var[i])
        sd = math.sqrt(total)
        dof = total**2 / (scatter_var[i] ** 2 / (n - 1)) if scatter_var[i] > 0 else math.inf
        half = _t975(dof) * sd
        return Estimate(point[i], sd, (point[i] - half, point[i] + half))

    def lam_est(x: Array) -> Estimate:
        m, se = _mean_se(x)
        half = _t975(n - 1) * se
        return Estimate(m, se, (m - half, m + half))

    c_l, c_r = est(2), est(3)
    return StraightCalibration(n, length_mm, lam_est(lam_h), lam_est(lam_c), source, est(0), est(1), c_l, c_r,
                               d_left_mm / c_l.value, d_right_mm / c_r.value)


def umbmark(eps_cw_mm: Array, eps_ccw_mm: Array, *, side_mm: float, separation_mm: float) -> UMBmark:
    """UMBmark from return-position errors, (n, 2) arrays in the first leg's frame."""
    cw, ccw = np.asarray(eps_cw_mm, float).reshape(-1, 2), np.asarray(eps_ccw_mm, float).reshape(-1, 2)
    if len(cw) < 1 or len(ccw) < 1:
        raise NotEnoughDataError(f"UMBmark needs runs in both directions; got {len(cw)} CW and "
                                 f"{len(ccw)} CCW")
    (xcw, ycw), (xccw, yccw) = cw.mean(axis=0), ccw.mean(axis=0)
    alpha = (xcw + xccw) / (-4.0 * side_mm)
    beta = (xcw - xccw) / (-4.0 * side_mm)
    radius = (side_mm / 2.0) / math.sin(beta / 2.0) if beta != 0 else math.inf
    half = separation_mm / 2.0
    e_d = (radius + half) / (radius - half) if math.isfinite(radius) else 1.0
    e_b = (math.pi / 2.0) / (math.pi / 2.0 - alpha)
    return UMBmark(len(cw), len(ccw), float(xcw), float(ycw), float(xccw), float(yccw),
                   float(max(math.hypot(xcw, ycw), math.hypot(xccw, yccw))), float(alpha), float(beta),
                   float(radius), float(e_d), float(e_b), float(e_b * separation_mm),
                   float(2.0 / (e_d + 1.0)), float(2.0 / (1.0 / e_d + 1.0)))

