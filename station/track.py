"""Per-frame tracking of the robot marker: detection, refinement, mapping to the floor.

The marker is searched in a window around where it was last seen (sized from the fastest
motion the station accepts), with a full-frame search when it is lost and at intervals.
Each frame gives an :class:`Observation`: the axle-midpoint pose on the floor, or the reason
there is none. A frame without the marker is an expected value, counted, never raised.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.config import RobotMarkerConfig
from station.detect import MarkerDetector
from station.geometry.camera import Camera
from station.geometry.marker import marker_on_plane, robot_pose_from_marker
from station.refine import refine_marker_corners


class Miss(enum.Enum):
    NONE = ""
    NOT_FOUND = "marker not found"
    EDGES = "marker edges not located"   # partly occluded, or blurred beyond use


@dataclass(frozen=True)
class Observation:
    """One frame. Poses in the floor frame, mm and rad; NaN when the marker was not seen."""

    frame: int
    t_s: float
    x_mm: float
    y_mm: float
    heading_rad: float
    marker_x_mm: float          # the marker centre (not the axle midpoint)
    marker_y_mm: float
    size_ratio: float           # side on the plane z = h over the printed side: > 1 when lifted
    skew: float                 # diagonal ratio - 1: nonzero when the marker is not flat at z = h
    miss: Miss = Miss.NONE

    @property
    def seen(self) -> bool:
        return self.miss is Miss.NONE


def missing(frame: int, t_s: float, why: Miss) -> Observation:
    nan = float("nan")
    return Observation(frame, t_s, nan, nan, nan, nan, nan, nan, nan, why)


class MarkerTracker:
    """Tracks one robot marker through a stream of grey frames."""

    def __init__(self, camera: Camera, marker: RobotMarkerConfig, detector: MarkerDetector, *,
                 max_speed_mm_s: float = 2500.0, full_search_every_s: float = 2.0) -> None:
        self.camera = camera
        self.marker = marker
        self.detector = detector
        self.max_speed = max_speed_mm_s
        self.full_every = full_search_every_s
        self._last_px: NDArray[np.float64] | None = None   # last corners
        self._last_t = -np.inf
        self._last_full_t = -np.inf
        mm_px = camera.mm_per_px(marker.height_mm)
        self.marker_px = marker.size_mm / mm_px
        self.quiet_px = marker.quiet_zone_mm / mm_px
        self.full_searches = 0

    def _window(self, shape: tuple[int, int], t_s: float) -> tuple[int, int, int, int] | None:
        if self._last_px is None:
            return None
        dt = max(t_s - self._last_t, 1e-3)
        if dt > 1.0:
            return None
        mm_px = self.camera.mm_per_px(self.marker.height_mm)
        reach = self.max_speed * dt / mm_px + 0.75 * self.marker_px + self.quiet_px + 8
        lo = self._last_px.min(axis=0) - reach
        hi = self._last_px.max(axis=0) + reach
        h, w = shape
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]) + 1, w), min(int(hi[1]) + 1, h)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        return x0, y0, x1, y1

    def _find(self, gray: NDArray[np.uint8], t_s: float) -> NDArray[np.float64] | None:
        win = None if t_s - self._last_full_t >= self.full_every else self._window(gray.shape, t_s)
        if win is not None:
            x0, y0, x1, y1 = win
            c = self.detector.detect(gray[y0:y1, x0:x1], (x0, y0)).get(self.marker.id)
            if c is not None:
                return c
        self._last_full_t = t_s
        self.full_searches += 1
        return self.detector.detect(gray).get(self.marker.id)

    def observe(self, frame: int, t_s: float, gray: NDArray[np.uint8]) -> Observation:
        corners = self._find(gray, t_s)
        if corners is None:
            self._last_px = None if t_s - self._last_t > 1.0 else self._last_px
            return missing(frame, t_s, Miss.NOT_FOUND)
        self._last_px, self._last_t = corners, t_s
        refined = refine_marker_corners(gray, corners, self.camera.intrinsics, quiet_zone_px=self.quiet_px)
        if refined is None:
            return missing(frame, t_s, Miss.EDGES)
        m = marker_on_plane(self.camera, refined, self.marker.height_mm)
        pose = robot_pose_from_marker(m, forward_mm=self.marker.forward_mm, left_mm=self.marker.left_mm,
                                      yaw_rad=np.radians(self.marker.yaw_deg))
        return Observation(frame, t_s, pose.x_mm, pose.y_mm, pose.heading_rad, m.center_mm[0],
                           m.center_mm[1], m.side_mm / self.marker.size_mm, m.skew)
