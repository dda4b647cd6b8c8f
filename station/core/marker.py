"""From a marker's image corners to the robot's pose on the floor.

Corners are mapped onto the plane z = h (not the floor: docs/conventions.md, "Marker height"), the marker
centre is the intersection of the mapped diagonals (immune to a symmetric shrink of the
square by corner refinement), the heading is the direction of the marker's "up" edge, and the
axle midpoint follows by subtracting the marker's offset in the robot frame.

A robot target may hold several markers, rigidly: then one pose is fitted to the corners of
every marker seen (:func:`target_pose`). Heading precision grows with the baseline: two
markers 300 mm apart pin it about three times better than one 100 mm marker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera, wrap_angle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class OtherMarker:
    """A further marker of the robot's target (``[[robot_marker.others]]``): rigid with the first.

    ``size_mm`` and ``height_mm``: the first marker's unless given.
    """

    id: int
    forward_mm: float = 0.0
    left_mm: float = 0.0
    yaw_deg: float = 0.0
    size_mm: float | None = None
    height_mm: float | None = None


@dataclass(frozen=True)
class RobotMarker:
    """The robot's marker: which one, how big, and where on the robot (``[robot_marker]``);
    ``others``: more markers of the same rigid target, in the same dictionary."""

    id: int
    size_mm: float
    height_mm: float            # the plane of the marker, required (docs/conventions.md, "Marker height")
    dictionary: str = "DICT_4X4_50"
    forward_mm: float = 0.0     # marker centre relative to the axle midpoint, robot frame
    left_mm: float = 0.0
    yaw_deg: float = 0.0        # the marker's "up" relative to the robot's forward axis
    quiet_zone_mm: float = 10.0
    # How well the printed side was measured (a ruler: 0.2 mm; calipers: 0.05 mm). The session's
    # lens refinement reads the camera's height from the marker's apparent size on its plane, and
    # a size error is amplified Z / h times: a 4 times better figure halved x_e's lens error.
    size_sigma_mm: float = 0.2
    # How well height_mm was measured (a ruler on the top plate: 1 mm; a height gauge: 0.2 mm). A
    # height off by dh scales every run by dh / (Z - h), Z the camera's height (core.floor).
    height_sigma_mm: float = 1.0
    others: tuple[OtherMarker, ...] = ()

    @cached_property   # read for every frame
    def markers(self) -> tuple[RobotMarker, ...]:
        """Every marker of the target as a one-marker target of its own, this one first."""
        first = replace(self, others=())
        return (first, *(replace(first, id=o.id, forward_mm=o.forward_mm, left_mm=o.left_mm,
                                 yaw_deg=o.yaw_deg, size_mm=self.size_mm if o.size_mm is None else o.size_mm,
                                 height_mm=self.height_mm if o.height_mm is None else o.height_mm)
                         for o in self.others))

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.id for m in self.markers)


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


def diagonal_intersections(c: Array) -> Array:
    """Intersections of the diagonals 0-2 and 1-3 of quadrilaterals (N, 4, 2): (N, 2)."""
    p, r = c[:, 0], c[:, 2] - c[:, 0]
    q, s = c[:, 1], c[:, 3] - c[:, 1]
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    flat = np.abs(denom) < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((q[:, 0] - p[:, 0]) * s[:, 1] - (q[:, 1] - p[:, 1]) * s[:, 0]) / denom
    out = p + t[:, None] * r
    if np.any(flat):
        out[flat] = c[flat].mean(axis=1)
    return np.asarray(out)


def marker_on_plane(camera: Camera, corners_px: Array, z_mm: float, *,
                    ideal: Array | None = None) -> MarkerOnPlane:
    """Map a marker's four image corners to the plane z = ``z_mm``.

    ``ideal``: the same corners already undistorted (normalised coordinates), if at hand.
    """
    return marker_of_corners(plane_corners(camera, corners_px, z_mm, ideal=ideal))


def plane_corners(camera: Camera, corners_px: Array, z_mm: float, *, ideal: Array | None = None) -> Array:
    """A marker's four image corners on the plane z = ``z_mm`` (4, 2) mm."""
    if ideal is not None:
        return camera.normalized_to_plane(np.asarray(ideal, dtype=np.float64).reshape(4, 2), z_mm)
    return camera.pixels_to_plane(np.asarray(corners_px, dtype=np.float64).reshape(4, 2), z_mm)


@dataclass(frozen=True, eq=False)
class MarkersOnPlane:
    """N markers' corners mapped onto their plane: what :class:`MarkerOnPlane` holds, as arrays."""

    center_mm: Array            # (N, 2)
    heading_rad: Array          # (N,)
    side_mm: Array
    skew: Array

    def __getitem__(self, i: int) -> MarkerOnPlane:
        return MarkerOnPlane((float(self.center_mm[i, 0]), float(self.center_mm[i, 1])),
                             float(self.heading_rad[i]), float(self.side_mm[i]), float(self.skew[i]))


def markers_of_corners(c: Array) -> MarkersOnPlane:
    """Markers' centres, headings, sides and skews from their corners on their plane (N, 4, 2) mm.

    Whole sessions at once: a per-frame loop of small array calls cost more than the session's
    lens refinement."""
    centre = diagonal_intersections(c)
    x, y = c[..., 0], c[..., 1]
    ux, uy = (x[:, 0] + x[:, 1]) - (x[:, 3] + x[:, 2]), (y[:, 0] + y[:, 1]) - (y[:, 3] + y[:, 2])
    rx, ry = (x[:, 1] + x[:, 2]) - (x[:, 0] + x[:, 3]), (y[:, 1] + y[:, 2]) - (y[:, 0] + y[:, 3])
    # Average the two edge directions (up, and right turned left by 90 deg) for a steadier angle.
    nu, nr = np.hypot(ux, uy), np.hypot(rx, ry)
    vx, vy = ux / nu - ry / nr, uy / nu + rx / nr
    nxt = c[:, [1, 2, 3, 0]]
    side = np.hypot(nxt[..., 0] - x, nxt[..., 1] - y).sum(axis=1) / 4.0
    d1 = np.hypot(x[:, 2] - x[:, 0], y[:, 2] - y[:, 0])
    d2 = np.hypot(x[:, 3] - x[:, 1], y[:, 3] - y[:, 1])
    return MarkersOnPlane(centre, np.arctan2(vy, vx), side, d1 / d2 - 1.0)


def marker_of_corners(c: Array) -> MarkerOnPlane:
    """A marker's centre, heading, side and skew from its corners on its plane (4, 2) mm."""
    return markers_of_corners(np.asarray(c, dtype=np.float64).reshape(1, 4, 2))[0]


def robot_poses_from_markers(centre_mm: Array, heading_rad: Array, *, forward_mm: float, left_mm: float,
                             yaw_rad: float) -> tuple[Array, Array, Array]:
    """The axle midpoints x, y and headings (N,) given where the marker sits on the robot."""
    heading = wrap_angle(heading_rad - yaw_rad)
    c, s = np.cos(heading), np.sin(heading)
    return (centre_mm[:, 0] - (c * forward_mm - s * left_mm),
            centre_mm[:, 1] - (s * forward_mm + c * left_mm), heading)


def robot_pose_from_marker(m: MarkerOnPlane, *, forward_mm: float, left_mm: float,
                           yaw_rad: float) -> RobotPose:
    """The axle midpoint and heading, given where the marker sits on the robot."""
    x, y, heading = robot_poses_from_markers(np.array([m.center_mm]), np.array([m.heading_rad]),
                                             forward_mm=forward_mm, left_mm=left_mm, yaw_rad=yaw_rad)
    return RobotPose(float(x[0]), float(y[0]), float(heading[0]))


def marker_corners_xy(x_mm: float, y_mm: float, yaw_rad: float, size_mm: float) -> NDArray[np.float64]:
    """Corners 0..3 of a marker lying face up, its "up" edge (0 -> 1) toward ``yaw_rad``."""
    h = size_mm / 2.0
    fwd_left = np.array([[h, h], [h, -h], [-h, -h], [-h, h]])
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.column_stack([x_mm + c * fwd_left[:, 0] - s * fwd_left[:, 1],
                            y_mm + s * fwd_left[:, 0] + c * fwd_left[:, 1]])


@dataclass(frozen=True)
class TargetOnPlanes:
    """A target fitted to the markers seen: the robot's pose, and what the lift and flatness
    checks read (the seen markers' mean side over their printed side, and mean skew)."""

    pose: RobotPose
    size_ratio: float
    skew: float
    seen: int                   # markers that took part


def target_pose(markers: tuple[RobotMarker, ...],
                seen: list[tuple[int, MarkerOnPlane, Array]]) -> TargetOnPlanes:
    """The robot's pose from several markers of one rigid target.

    ``seen``: (index into ``markers``, the marker on its own plane, its four corners there (4, 2)
    mm). One marker gives today's pose (diagonals and edge directions); two or more give the
    rigid motion that carries the target's corners (robot frame) onto the corners seen, by a
    weighted least-squares (Procrustes) fit. Each corner is weighted by its marker's side: a
    corner is the meeting of two edge lines, and a line fitted over a longer edge is surer.
    """
    if len(seen) == 1:
        i, m, _ = seen[0]
        k = markers[i]
        pose = robot_pose_from_marker(m, forward_mm=k.forward_mm, left_mm=k.left_mm,
                                      yaw_rad=math.radians(k.yaw_deg))
        return TargetOnPlanes(pose, m.side_mm / k.size_mm, m.skew, 1)
    used = [markers[i] for i, _, _ in seen]
    model = np.concatenate([marker_corners_xy(k.forward_mm, k.left_mm, math.radians(k.yaw_deg), k.size_mm)
                            for k in used])
    found = np.concatenate([c for _, _, c in seen])
    w = np.repeat([k.size_mm for k in used], 4)
    w = w / w.sum()
    pm, qm = w @ model, w @ found
    p, q = model - pm, found - qm
    heading = math.atan2(float(w @ (p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])),
                         float(w @ (p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])))
    c, s = math.cos(heading), math.sin(heading)
    pose = RobotPose(float(qm[0] - (c * pm[0] - s * pm[1])), float(qm[1] - (s * pm[0] + c * pm[1])),
                     float(wrap_angle(heading)))
    ratio = float(np.mean([m.side_mm / k.size_mm for k, (_, m, _) in zip(used, seen, strict=True)]))
    return TargetOnPlanes(pose, ratio, float(np.mean([m.skew for _, m, _ in seen])), len(seen))
