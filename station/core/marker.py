"""From a marker's image corners to the robot's pose on the floor.

Corners are mapped onto the plane z = h of the marker (not the floor: DESIGN §3), the marker
centre is the intersection of the mapped diagonals (immune to a symmetric shrink of the
square by corner refinement), the heading is the direction of the marker's "up" edge, and the
axle midpoint follows by subtracting the marker's offset in the robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera, wrap_angle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RobotMarker:
    """The robot's marker: which one, how big, and where on the robot (``[robot_marker]``)."""


    id: int
    size_mm: float
    height_mm: float            # the marker's plane above the floor: not optional (DESIGN §3)
    dictionary: str = "DICT_4X4_50"
    forward_mm: float = 0.0     # marker centre relative to the axle midpoint, robot frame
    left_mm: float = 0.0
    yaw_deg: float = 0.0        # the marker's "up" relative to the robot's forward axis
    quiet_zone_mm: float = 10.0
    # How well the printed side was measured (a ruler: 0.2 mm; calipers: 0.05 mm). The session's
    # lens refinement reads the camera's height from the marker's apparent size on its plane, and
    # a size error is amplified Z / h times: a 4 times better figure halved x_e's lens error.
    size_sigma_mm: float = 0.2


@dataclass(frozen=True)
class MarkerOnPlane:
    """A marker's corners mapped onto its own plane z = h: centre mm, heading rad, side mm, skew."""

    center_mm: tuple[float, float]
    heading_rad: float          # of the marker's "up" (corner 3->0 and 2->1 directions)
    side_mm: float              # mean side length on the plane
    skew: float                 # |diag1| / |diag2| - 1: 0 for a square seen on its plane


@dataclass(frozen=True)
class RobotPose:
    """The axle midpoint on the floor (mm) and the robot's heading (rad, CCW from floor +x)."""

    x_mm: float
    y_mm: float
    heading_rad: float


def diagonal_intersection(c: Array) -> Array:
    """Intersection of the diagonals 0-2 and 1-3 of a quadrilateral (4, 2)."""
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return np.asarray(c.mean(axis=0))
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
    return np.asarray(p + t * r)


def marker_on_plane(camera: Camera, corners_px: Array, z_mm: float, *,
                    ideal: Array | None = None) -> MarkerOnPlane:
    """Map a marker's four image corners to the plane z = ``z_mm``.

    ``ideal``: the same corners already undistorted (normalised coordinates), if at hand.
    """
    if ideal is not None:
        c = camera.normalized_to_plane(np.asarray(ideal, dtype=np.float64).reshape(4, 2), z_mm)
    else:
        c = camera.pixels_to_plane(np.asarray(corners_px, dtype=np.float64).reshape(4, 2), z_mm)
    centre = diagonal_intersection(c)
    # Four points: plain floats are several times faster than numpy calls on (4, 2) arrays, and
    # this runs for every frame.
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = c.tolist()
    ux, uy = (x0 + x1) - (x3 + x2), (y0 + y1) - (y3 + y2)
    rx, ry = (x1 + x2) - (x0 + x3), (y1 + y2) - (y0 + y3)
    # Average the two edge directions (up, and right turned left by 90 deg) for a steadier angle.
    nu, nr = math.hypot(ux, uy), math.hypot(rx, ry)
    vx, vy = ux / nu - ry / nr, uy / nu + rx / nr
    side = (math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x1, y2 - y1) + math.hypot(x3 - x2, y3 - y2)
            + math.hypot(x0 - x3, y0 - y3)) / 4.0
    d1, d2 = math.hypot(x2 - x0, y2 - y0), math.hypot(x3 - x1, y3 - y1)
    return MarkerOnPlane((float(centre[0]), float(centre[1])), math.atan2(vy, vx), side, d1 / d2 - 1.0)


def robot_pose_from_marker(m: MarkerOnPlane, *, forward_mm: float, left_mm: float,
                           yaw_rad: float) -> RobotPose:
    """The axle midpoint and heading, given where the marker sits on the robot."""
    heading = float(wrap_angle(m.heading_rad - yaw_rad))
    c, s = np.cos(heading), np.sin(heading)
    x = m.center_mm[0] - (c * forward_mm - s * left_mm)
    y = m.center_mm[1] - (s * forward_mm + c * left_mm)
    return RobotPose(float(x), float(y), heading)


def marker_corners_xy(x_mm: float, y_mm: float, yaw_rad: float, size_mm: float) -> NDArray[np.float64]:
    """Corners 0..3 of a marker lying face up, its "up" edge (0 -> 1) toward ``yaw_rad``."""
    h = size_mm / 2.0
    fwd_left = np.array([[h, h], [h, -h], [-h, -h], [-h, h]])
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.column_stack([x_mm + c * fwd_left[:, 0] - s * fwd_left[:, 1],
                            y_mm + s * fwd_left[:, 0] + c * fwd_left[:, 1]])
