"""The renderer's floor with relief, checked against its own geometry before anything is
measured on it: a floor marker on a bump is seen where its corners are in 3D, and a robot
standing on a slope, its marker mapped and corrected with the floor's exact heights, comes back
to its true axle position to well under a millimetre (and without the correction does not)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from station.core.floor import FloorModel, FloorSurface
from station.core.marker import marker_corners_xy, marker_on_plane, robot_pose_from_marker
from station.core.segment import RestPose
from station.core.targets import CornerRefinement
from station.synth.raycast import RobotPainter, background, ray_grid
from station.synth.render import true_camera
from station.synth.scene import BumpSpec, FloorMarkerSpec, FloorSpec, SceneSpec
from station.synth.timeline import Phase, RobotState
from station.vision.detect import MarkerDetector
from station.vision.refine import refine_marker_corners

# A dip under the robot's flank and a bump under a floor marker, both 3 mm: slopes of ~5 mm/m.
BUMPS = (BumpSpec(250.0, 150.0, 350.0, -3.0), BumpSpec(760.0, 700.0, 300.0, 3.0))
ROBOT_AT = (480.0, -40.0, math.radians(20.0))


@pytest.fixture(scope="module")
def still() -> tuple[np.ndarray, SceneSpec]:
    """One noise-free frame of the robot at rest on the relief."""
    floor = FloorSpec(markers=(FloorMarkerSpec(11, 760.0, 700.0, 15.0), FloorMarkerSpec(13, -480.0, -620.0)),
                      bumps=BUMPS)
    spec = replace(SceneSpec(), floor=floor)
    grid = ray_grid(true_camera(spec), 2)
    bg = background(grid, floor)
    frame = bg.mean.astype(np.float32).copy()
    x, y, heading = ROBOT_AT
    RobotPainter(grid, bg, [spec.robot], grip_forward_mm=0.0).paint(
        frame, [[RobotState(x, y, heading, 0.0, 0.0, Phase.REST)]])
    return np.clip(np.rint(frame * 235.0), 0, 255).astype(np.uint8), spec


def test_a_floor_marker_on_a_bump_is_seen_where_its_corners_are(still: tuple[np.ndarray, SceneSpec]) -> None:
    gray, spec = still
    cam = true_camera(spec)
    m = spec.floor.markers[0]
    corners = MarkerDetector(spec.floor.marker_dictionary, CornerRefinement.CONTOUR).detect(gray).get(m.id)
    assert corners is not None
    refined = refine_marker_corners(gray, corners, cam.intrinsics)
    assert refined is not None
    xy = marker_corners_xy(m.x_mm, m.y_mm, math.radians(m.yaw_deg), spec.floor.marker_size_mm)
    on_bump = cam.project(np.column_stack([xy, spec.floor.height_mm(xy[:, 0], xy[:, 1])]))
    flat = cam.project(np.column_stack([xy, np.zeros(4)]))
    assert np.abs(refined - on_bump).max() < 0.15       # the sheet lies on the floor as it is
    assert np.abs(refined - flat).max() > 0.25          # and that is not where a flat floor has it


def test_a_robot_on_a_slope_comes_back_to_its_axle_with_the_floors_heights(
        still: tuple[np.ndarray, SceneSpec]) -> None:
    gray, spec = still
    cam, r = true_camera(spec), spec.robot
    corners = MarkerDetector(r.marker_dictionary, CornerRefinement.CONTOUR).detect(gray).get(r.marker_id)
    assert corners is not None
    refined = refine_marker_corners(gray, corners, cam.intrinsics)
    assert refined is not None
    seen = robot_pose_from_marker(marker_on_plane(cam, refined, r.height_mm), forward_mm=r.marker_forward_mm,
                                  left_mm=r.marker_left_mm, yaw_rad=math.radians(r.marker_yaw_deg))
    x, y, _ = ROBOT_AT
    gx, gy = spec.floor.slope(x, y)
    assert math.hypot(gx, gy) > 3e-3                    # the robot leans
    off = math.hypot(seen.x_mm - x, seen.y_mm - y)
    assert off > 0.5                                    # the plane z = h alone is off
    heights = tuple((float(px), float(py), float(spec.floor.height_mm(px, py)))
                    for px in np.arange(-200.0, 1201.0, 200.0) for py in np.arange(-500.0, 501.0, 200.0))
    model = FloorModel(0.0, 0.0, 0.05, FloorSurface(heights, 0.01))
    rest = RestPose(seen.x_mm, seen.y_mm, seen.heading_rad, 0.05, 1e-4, 30, 0.0, 1.0)
    fixed, share = model.rest(rest, cam.pose.center_mm, r.height_mm)
    # The marker sits 40 mm ahead of the axle: the lean moves it a little more than h g; what is
    # left is the corner refinement's and the marker-offset's second order.
    assert math.hypot(fixed.x_mm - x, fixed.y_mm - y) < 0.15, (off, fixed, share)
