"""What a run measured: end-point errors in the run frame (docs/conventions.md, "A run's errors"). Pure.

Run frame: origin at the start pose, x along the start heading, y to the left. For a
straight run of commanded length L: x_e = L - x_s (positive: fell short), y_e = y_s
(positive: ended left of the path), radial error sqrt(x_e^2 + y_e^2), heading change
lambda = theta_stop - theta_start wrapped to (-pi, pi], and the chord angle 2 atan2(y_s, x_s),
about ten times more precise for a constant-curvature error. For a UMBmark square the
return-position error is the camera's stop point minus the odometry's, in the same frame (the
frame of the first leg); without an encoder log the odometry's stop point is the start point,
since the robot closed the square on its own odometry.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.camera import wrap_angle
from station.core.odometry import OdometryRun
from station.core.segment import RestPose


class RunKind(enum.Enum):
    """What a test run was programmed to drive (the config's ``[protocol] kind``)."""

    STRAIGHT = "straight"
    SQUARE_CW = "square_cw"
    SQUARE_CCW = "square_ccw"
    TRANSLATION = "translation"   # an omni or mecanum robot: straight, at an angle to its heading
    ROTATION = "rotation"         # an omni or mecanum robot: a turn on the spot
    # An omni or mecanum robot's square of four translations, its heading held.
    TRANSLATION_SQUARE_CW = "translation_square_cw"
    TRANSLATION_SQUARE_CCW = "translation_square_ccw"

    @property
    def holonomic(self) -> bool:
        """Whether only a robot that can drive sideways and calibrates from it runs this kind."""
        return self in (RunKind.TRANSLATION, RunKind.ROTATION, RunKind.TRANSLATION_SQUARE_CW,
                        RunKind.TRANSLATION_SQUARE_CCW)

    @property
    def square(self) -> bool:
        return self in (RunKind.SQUARE_CW, RunKind.SQUARE_CCW, RunKind.TRANSLATION_SQUARE_CW,
                        RunKind.TRANSLATION_SQUARE_CCW)


@dataclass(frozen=True)
class RunResult:
    """One measured run. Poses in the floor frame; ``x_s``, ``y_s`` the stop point in the run frame
    (origin at the start pose, x along the start heading, y to the left), mm; angles in rad.
    """

    kind: RunKind
    t_start_s: float
    t_stop_s: float
    start: RestPose
    stop: RestPose
    x_s_mm: float
    y_s_mm: float
    dtheta_rad: float
    chord_rad: float          # 2 atan2(y_s, x_s); meaningful for straight runs
    x_e_mm: float             # straight: L - x_s; square: return error along the first leg
    y_e_mm: float             # straight: y_s; square: return error to the left of the first leg
    sigma_mm: float           # standard uncertainty of x_e (and of the stop point relative to the start)
    odometry: OdometryRun | None = None   # the robot's own account, from its encoder log
    # The part of sigma_mm that every run of the video shares (the survey's and the lens's): it
    # does not average away over runs, and a calibration must draw it once for all of them.
    common_sigma_mm: float = 0.0
    # Standard uncertainty of y_e: the start heading's error turns the run frame, which moves a
    # stop point L away sideways by L times it (0.5 mrad, a 1 m run: 0.5 mm).
    lateral_sigma_mm: float = 0.0
    # A translation: its commanded direction in the robot's frame (deg, 0 forward, 90 left), along
    # which x_e and y_e are taken. A rotation: the commanded turn (deg, counter-clockwise positive).
    direction_deg: float = 0.0
    turn_deg: float = 0.0
    turned_rad: float = math.nan   # the heading change through the run, unwrapped
    heading_sigma_rad: float = 0.0  # standard uncertainty of dtheta (the two rests' headings)
    # Where the run stopped on its way (core.segment.pauses_within), in the run frame: (x_s, y_s,
    # heading turned, unwrapped) each; the corners of a square whose robot pauses between steps.
    waypoints: tuple[tuple[float, float, float], ...] = ()
    # The part of lateral_sigma_mm that every run of the video shares.
    lateral_common_sigma_mm: float = 0.0

    @property
    def radial_mm(self) -> float:
        return math.hypot(self.x_e_mm, self.y_e_mm)


@dataclass(frozen=True)
class Spread:
    """A floor position's error covariance (mm^2, floor frame), for an error whose direction is
    known: the floor's at a rest is along the ray from the camera's foot, so a run that drives
    along that ray has it in x_e and hardly any in y_e."""

    xx: float = 0.0
    xy: float = 0.0
    yy: float = 0.0

    @classmethod
    def along_vector(cls, dx_mm: float, dy_mm: float, sigma: float) -> Spread:
        """An error ``sigma`` times (dx, dy), of either sign."""
        return cls(sigma**2 * dx_mm**2, sigma**2 * dx_mm * dy_mm, sigma**2 * dy_mm**2)

    @classmethod
    def isotropic(cls, sigma_mm: float) -> Spread:
        """The same ``sigma_mm`` on every axis."""
        return cls(sigma_mm**2, 0.0, sigma_mm**2)

    def __add__(self, other: Spread) -> Spread:
        return Spread(self.xx + other.xx, self.xy + other.xy, self.yy + other.yy)

    def in_frame(self, heading_rad: float) -> tuple[float, float]:
        """The 1-sigma errors (mm) along ``heading_rad`` and to its left."""
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        along = c * c * self.xx + 2.0 * c * s * self.xy + s * s * self.yy
        across = s * s * self.xx - 2.0 * c * s * self.xy + c * c * self.yy
        return math.sqrt(max(along, 0.0)), math.sqrt(max(across, 0.0))

    @property
    def largest_mm(self) -> float:
        """The 1-sigma error along the worst direction."""
        half = 0.5 * (self.xx + self.yy)
        return math.sqrt(half + math.hypot(0.5 * (self.xx - self.yy), self.xy))


def in_run_frame(start: RestPose, stop: RestPose) -> tuple[float, float]:
    """The stop point in the run frame of ``start``: (x_s, y_s) in mm, x along the start heading."""
    return point_in_run_frame(start, stop.x_mm, stop.y_mm)


def point_in_run_frame(start: RestPose, x_mm: float, y_mm: float) -> tuple[float, float]:
    """A floor point in the run frame of ``start``: mm, x along the start heading, y to its left."""
    dx, dy = x_mm - start.x_mm, y_mm - start.y_mm
    c, s = math.cos(start.heading_rad), math.sin(start.heading_rad)
    return c * dx + s * dy, -s * dx + c * dy


def measure_run(kind: RunKind, start: RestPose, stop: RestPose, t_start_s: float, t_stop_s: float, *,
                length_mm: float, survey_sigma_mm: float = 0.0, scale_sigma: float = 0.0,
                floor: Spread = Spread(),
                odometry: OdometryRun | None = None, direction_deg: float = 0.0, turn_deg: float = 0.0,
                turned_rad: float = math.nan,
                pauses: tuple[tuple[float, float, float], ...] = ()) -> RunResult:
    """Errors of one run; ``survey_sigma_mm``: what the run shares with the video's other runs
    in every direction (the lens's error); ``floor``: what the floor does to its two ends (the
    sum of their spreads, core.floor), shared too, and taken along and across the run;
    ``scale_sigma``: the mapping's relative scale uncertainty, shared too (the typed marker
    height's and the taped survey's, core.floor): it stretches the stop point's offset
    (x_s, y_s) along itself.

    A translation's errors are taken along its commanded ``direction_deg`` (x_e = L - the way
    it went, y_e to the left of it); a rotation's x_e, y_e are how far its centre strayed, and
    its heading error is the turn measured (``turned_rad``) less the commanded ``turn_deg``."""
    x_s, y_s = in_run_frame(start, stop)
    dtheta = float(wrap_angle(stop.heading_rad - start.heading_rad))
    chord = 2.0 * math.atan2(y_s, x_s) if kind is RunKind.STRAIGHT else float("nan")
    if kind is RunKind.STRAIGHT:
        x_e, y_e = length_mm - x_s, y_s
    elif kind is RunKind.TRANSLATION:
        c, s = math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))
        x_e, y_e = length_mm - (c * x_s + s * y_s), -s * x_s + c * y_s
    elif kind is RunKind.ROTATION:
        x_e, y_e = x_s, y_s
    elif odometry is not None:
        x_e, y_e = x_s - odometry.x_s_mm, y_s - odometry.y_s_mm
    else:
        x_e, y_e = x_s, y_s
    sigma = math.sqrt(start.sigma_mm**2 + stop.sigma_mm**2 + survey_sigma_mm**2)
    floor_x, floor_y = floor.in_frame(start.heading_rad)
    # A start heading off by d turns the run frame: the stop point moves by d (y_s, -x_s).
    sigma_x = math.hypot(sigma, floor_x, y_s * start.sigma_heading_rad, x_s * scale_sigma)
    sigma_y = math.hypot(sigma, floor_y, x_s * start.sigma_heading_rad, y_s * scale_sigma)
    common_x = math.hypot(survey_sigma_mm, floor_x, x_s * scale_sigma)
    common_y = math.hypot(survey_sigma_mm, floor_y, y_s * scale_sigma)
    if kind is RunKind.TRANSLATION:   # its frame is the start heading's turned by the direction
        sigma_x = sigma_y = max(sigma_x, sigma_y)
        common_x = common_y = max(common_x, common_y)
    waypoints = tuple((*point_in_run_frame(start, x, y), h) for x, y, h in pauses)
    return RunResult(kind, t_start_s, t_stop_s, start, stop, x_s, y_s, dtheta, chord, x_e, y_e, sigma_x,
                     odometry, common_x, sigma_y, direction_deg, turn_deg, turned_rad,
                     math.hypot(start.sigma_heading_rad, stop.sigma_heading_rad), waypoints, common_y)


def with_shared_corner_error(rest: RestPose, *, corner_sigma_px: float, corners_mm: NDArray[np.float64],
                             mm_per_px: float) -> RestPose:
    """The rest's uncertainty with what its frames share added: each corner off by
    ``corner_sigma_px`` (refinement bias, H.264's noise correlated from frame to frame) for the
    whole rest, which its frames' scatter does not show and their average does not remove.

    ``corners_mm``: the target's corners (N, 2) in the robot frame (4 for one marker). A rigid
    fit to N corners puts its centre off by sigma sqrt(2 / N) px (2D), and its heading off by
    sigma / sqrt(sum of the corners' squared distances from their centroid) rad; for one
    marker, corners at its half-diagonal r: sigma / sqrt(2) and sigma / (2 r).
    """
    c = np.asarray(corners_mm, dtype=np.float64).reshape(-1, 2)
    spread_px = math.sqrt(float(np.sum((c - c.mean(axis=0)) ** 2))) / mm_per_px
    position_mm = corner_sigma_px * math.sqrt(2.0 / c.shape[0]) * mm_per_px
    heading_rad = corner_sigma_px / spread_px
    return replace(rest, sigma_mm=math.hypot(rest.sigma_mm, position_mm),
                   sigma_heading_rad=math.hypot(rest.sigma_heading_rad, heading_rad))
