"""A robot target of several rigid markers: one pose from every marker seen (core.marker)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from station.core.camera import Camera, Intrinsics, Pose
from station.core.marker import (
    OtherMarker,
    RobotMarker,
    marker_corners_xy,
    marker_of_corners,
    plane_corners,
    robot_pose_from_marker,
    target_pose,
)

TARGET = RobotMarker(0, 100.0, 225.0, forward_mm=150.0, left_mm=-15.0,
                     others=(OtherMarker(1, forward_mm=-150.0, left_mm=-15.0, yaw_deg=90.0, size_mm=80.0,
                                         height_mm=200.0),))


def camera() -> Camera:
    k = Intrinsics(1280, 720, 915.0, 915.0, 643.7, 356.4, (-0.25, 0.08, 0.0006, -0.0004, -0.012))
    return Camera(k, Pose.look_at(np.array([750.0, 30.0, 2600.0]), np.array([760.0, 0.0, 0.0])))


def image_of(cam: Camera, target: RobotMarker, x: float, y: float, heading: float) -> list[np.ndarray]:
    """Each marker's corners in the image with the robot's axle midpoint at (x, y), heading."""
    c, s = math.cos(heading), math.sin(heading)
    out = []
    for k in target.markers:
        local = marker_corners_xy(k.forward_mm, k.left_mm, math.radians(k.yaw_deg), k.size_mm)
        world = np.column_stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1],
                                 np.full(4, k.height_mm)])
        out.append(cam.project(world))
    return out


def seen_on_planes(cam: Camera, target: RobotMarker, pixels: list[np.ndarray],
                   which: list[int]) -> list[tuple[int, object, np.ndarray]]:
    out = []
    for i in which:
        c = plane_corners(cam, pixels[i], target.markers[i].height_mm)
        out.append((i, marker_of_corners(c), c))
    return out


def test_the_others_take_the_first_markers_size_and_height_unless_given() -> None:
    t = replace(TARGET, others=(OtherMarker(7, forward_mm=-100.0), *TARGET.others))
    assert t.ids == (0, 7, 1)
    assert [(m.size_mm, m.height_mm) for m in t.markers] == [(100.0, 225.0), (100.0, 225.0), (80.0, 200.0)]
    assert all(m.others == () for m in t.markers)


@pytest.mark.parametrize("which", [[0, 1], [0], [1]])
def test_exact_corners_give_the_exact_pose_from_any_markers_seen(which: list[int]) -> None:
    cam = camera()
    pixels = image_of(cam, TARGET, 612.0, -143.0, 0.7)
    fit = target_pose(TARGET.markers, seen_on_planes(cam, TARGET, pixels, which))
    assert fit.seen == len(which)
    assert fit.pose.x_mm == pytest.approx(612.0, abs=1e-6)
    assert fit.pose.y_mm == pytest.approx(-143.0, abs=1e-6)
    assert fit.pose.heading_rad == pytest.approx(0.7, abs=1e-9)
    assert fit.size_ratio == pytest.approx(1.0, abs=1e-9)


def test_one_marker_is_the_single_marker_pose_as_before() -> None:
    cam = camera()
    single = replace(TARGET, others=())
    pixels = image_of(cam, single, 300.0, 80.0, -2.0)
    # Corners nudged off a square: the one-marker rule (diagonals, mean edge direction) must stand.
    nudged = pixels[0] + np.array([[0.3, -0.1], [0.0, 0.2], [-0.2, 0.0], [0.1, 0.1]])
    (seen,) = seen_on_planes(cam, single, [nudged], [0])
    fit = target_pose(single.markers, [seen])
    old = robot_pose_from_marker(seen[1], forward_mm=150.0, left_mm=-15.0, yaw_rad=0.0)  # type: ignore[arg-type]
    assert (fit.pose.x_mm, fit.pose.y_mm, fit.pose.heading_rad) == (old.x_mm, old.y_mm, old.heading_rad)


def test_two_markers_apart_pin_the_heading_several_times_better_than_one() -> None:
    cam = camera()
    pair = replace(TARGET, others=(OtherMarker(1, forward_mm=-150.0, left_mm=-15.0),))
    rng = np.random.default_rng(3)
    errors: dict[str, list[float]] = {"one": [], "both": []}
    for _ in range(400):
        pixels = [p + rng.normal(0.0, 0.05, p.shape) for p in image_of(cam, pair, 500.0, 0.0, 0.3)]
        for label, which in (("one", [0]), ("both", [0, 1])):
            fit = target_pose(pair.markers, seen_on_planes(cam, pair, pixels, which))
            errors[label].append(fit.pose.heading_rad - 0.3)
    one, both = (float(np.std(errors[k])) for k in ("one", "both"))
    # Corners at 71 mm from the centre, against eight corners at 150 mm and more: about 3.3 times.
    assert 2.6 < one / both < 4.2, (one, both)
    assert abs(float(np.mean(errors["both"]))) < 3 * both / math.sqrt(400)
