"""The robot's own view of a run, from its encoder log: wheel rotations and dead reckoning. Pure.

The seed paper's eq. (4) wants theta_L, theta_R, the wheel rotations during the run; UMBmark
wants the end pose the robot's odometry computed, so that the return error is truth minus
odometry. Both come from the same log of wheel angles. Rotations are read over the rests
before and after the run (the median angle over each rest), so that a few tens of
milliseconds of disagreement between the camera's and the robot's clocks cost nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.core.segment import RestPose

Array = NDArray[np.float64]


def time_fault(t_s: Array, max_gap_s: float = math.inf) -> tuple[str, int] | None:
    """The first fault of a log's times, or None: ("back", i) where sample i + 1 is not later
    than sample i (which is checked first), else ("gap", i) where more than ``max_gap_s`` passes
    between them. A wheel log must be in time order, and its motion in a gap is unknown."""
    dt = np.diff(t_s)
    if (dt <= 0).any():
        return "back", int(np.argmax(dt <= 0))
    if (dt > max_gap_s).any():
        return "gap", int(np.argmax(dt > max_gap_s))
    return None


@dataclass(frozen=True)
class EncoderLog:
    """Wheel angles (rad, increasing forward) against time on the video's clock (s): one column
    per wheel (a differential drive's left, right; an omni or mecanum robot's in
    ``Drive.wheel_names`` order)."""

    t_s: Array
    wheels_rad: Array     # (samples, wheels)

    @property
    def left_rad(self) -> Array:
        return self.wheels_rad[:, 0]

    @property
    def right_rad(self) -> Array:
        return self.wheels_rad[:, 1]

    def covers(self, t0_s: float, t1_s: float) -> bool:
        return bool(self.t_s[0] <= t0_s and t1_s <= self.t_s[-1])

    def at(self, t_s: Array) -> Array:
        """Each wheel's angle at times ``t_s`` (samples, wheels), interpolated between samples."""
        return np.column_stack([np.interp(t_s, self.t_s, w) for w in self.wheels_rad.T])

    def angles_over(self, t0_s: float, t1_s: float) -> tuple[float, ...]:
        """Each wheel's median angle over [t0, t1]; interpolated when no sample falls inside."""
        inside = (self.t_s >= t0_s) & (self.t_s <= t1_s)
        if inside.any():
            return tuple(float(v) for v in np.median(self.wheels_rad[inside], axis=0))
        t = 0.5 * (t0_s + t1_s)
        return tuple(float(np.interp(t, self.t_s, w)) for w in self.wheels_rad.T)


@dataclass(frozen=True)
class OdometryRun:
    """The robot's own account of a run: wheel rotations (rad) and its dead-reckoned stop point in
    the run frame (mm, rad); NaN where the instrument did not report it.
    """

    theta_left_rad: float | None      # None: an instrument that reported the pose but not the wheels
    theta_right_rad: float | None
    x_s_mm: float            # the odometry's stop point in the run frame (x along the start heading)
    y_s_mm: float
    dtheta_rad: float


def dead_reckon(left_rad: Array, right_rad: Array, *, d_left_mm: float, d_right_mm: float,
                separation_mm: float) -> tuple[float, float, float]:
    """Integrate wheel angle samples with the robot's (nominal) geometry: (x, y, heading) at the end."""
    dl = np.diff(left_rad) * d_left_mm / 2.0
    dr = np.diff(right_rad) * d_right_mm / 2.0
    dth = (dr - dl) / separation_mm
    heading = np.concatenate([[0.0], np.cumsum(dth)])
    mid = heading[:-1] + dth / 2.0   # midpoint rule: exact for constant curvature per step
    ds = (dl + dr) / 2.0
    return float(np.sum(ds * np.cos(mid))), float(np.sum(ds * np.sin(mid))), float(heading[-1])


def odometry_run(log: EncoderLog, start: RestPose, stop: RestPose, *, d_left_mm: float, d_right_mm: float,
                 separation_mm: float) -> OdometryRun | None:
    """The robot's own account of the run between two rests; None when the log does not cover it."""
    if not log.covers(start.t_from_s, stop.t_to_s):
        return None
    l0, r0 = log.angles_over(start.t_from_s, start.t_to_s)[:2]
    l1, r1 = log.angles_over(stop.t_from_s, stop.t_to_s)[:2]
    inside = (log.t_s > start.t_to_s) & (log.t_s < stop.t_from_s)
    left = np.concatenate([[l0], log.left_rad[inside], [l1]])
    right = np.concatenate([[r0], log.right_rad[inside], [r1]])
    x, y, th = dead_reckon(left, right, d_left_mm=d_left_mm, d_right_mm=d_right_mm,
                           separation_mm=separation_mm)
    return OdometryRun(l1 - l0, r1 - r0, x, y, math.remainder(th, 2 * math.pi))
