from __future__ import annotations

import cv2
import numpy as np
import pytest

from station.core.camera import Camera, Intrinsics, Pose, rodrigues, rotation_to_rvec, wrap_angle

WIDE = Intrinsics(1280, 720, 900.0, 905.0, 645.3, 355.2, (-0.32, 0.12, 0.001, -0.0005, -0.02))


@pytest.fixture
def camera() -> Camera:
    return Camera(WIDE, Pose.look_at(np.array([100.0, -200.0, 2600.0]), np.array([0.0, 0.0, 0.0])))


def test_projection_matches_opencv(camera: Camera) -> None:
    pts = np.random.default_rng(0).uniform([-1500, -900, 0], [1500, 900, 300], (500, 3))
    pose = camera.pose
    ref, _ = cv2.projectPoints(pts, pose.rvec, pose.translation_mm, WIDE.matrix, WIDE.dist_array)
    assert np.abs(camera.project(pts) - ref.reshape(-1, 2)).max() < 1e-9


def test_undistort_inverts_distortion_to_the_image_corners() -> None:
    px = np.array([[0.0, 0.0], [1279.0, 0.0], [0.0, 719.0], [1279.0, 719.0], [640.0, 360.0]])
    assert np.abs(WIDE.normalized_to_pixels(WIDE.undistort(px)) - px).max() < 1e-9


def test_opencv_undistort_is_less_exact_than_ours() -> None:
    # Why we carry our own inverse: OpenCV's default iterations leave error at the corners.
    px = np.array([[0.0, 0.0], [1279.0, 719.0]])
    cv = cv2.undistortPoints(px.reshape(-1, 1, 2), WIDE.matrix, WIDE.dist_array).reshape(-1, 2)
    err_cv = np.abs(WIDE.normalized_to_pixels(cv) - px).max()
    err_ours = np.abs(WIDE.normalized_to_pixels(WIDE.undistort(px)) - px).max()
    assert err_ours < 1e-9 < err_cv


@pytest.mark.parametrize("z_mm", [0.0, 225.0, 800.0])
def test_pixels_to_plane_recovers_points_at_height(camera: Camera, z_mm: float) -> None:
    xy = np.random.default_rng(1).uniform([-1200, -700], [1200, 700], (200, 2))
    pts = np.column_stack([xy, np.full(len(xy), z_mm)])
    assert np.abs(camera.pixels_to_plane(camera.project(pts), z_mm) - xy).max() < 1e-6


def test_floor_homography_at_marker_height_is_wrong_by_the_height_ratio(camera: Camera) -> None:
    # docs/conventions.md, "Marker height": a floor mapping scales displacements at z = h by H / (H - h).
    a = np.array([[0.0, 0.0, 225.0], [1500.0, 0.0, 225.0]])
    on_floor = camera.pixels_to_plane(camera.project(a), 0.0)
    ratio = np.linalg.norm(on_floor[1] - on_floor[0]) / 1500.0
    assert ratio == pytest.approx(2600.0 / (2600.0 - 225.0), rel=2e-3)


def test_look_at_puts_floor_x_to_the_right_and_y_up() -> None:
    cam = Camera(Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0),
                 Pose.look_at(np.array([0.0, 0.0, 2000.0]), np.zeros(3)))
    c, right, up = cam.project(np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0]]))
    assert right[0] > c[0] and abs(right[1] - c[1]) < 1e-9
    assert up[1] < c[1] and abs(up[0] - c[0]) < 1e-9
    assert cam.pose.center_mm == pytest.approx([0.0, 0.0, 2000.0])


def test_rotation_vector_round_trip() -> None:
    rng = np.random.default_rng(2)
    for rvec in [*rng.normal(0, 1, (20, 3)), np.array([np.pi - 1e-9, 0, 0]), np.zeros(3)]:
        r = rodrigues(rvec)
        assert np.abs(r - cv2.Rodrigues(rvec)[0]).max() < 1e-9
        assert np.abs(rodrigues(rotation_to_rvec(r)) - r).max() < 1e-6


def test_wrap_angle() -> None:
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_a_distortion_that_turns_back_inside_the_image_is_seen() -> None:
    from dataclasses import replace

    from station.core.camera import folds_within_image

    good = Intrinsics(1280, 720, 915.0, 915.0, 643.7, 356.4, (-0.25, 0.08, 0.0006, -0.0004, -0.012))
    # What a dark, lazy clip gave: k3 fitted where the board never went.
    folded = replace(good, dist=(-0.263, 0.374, 0.0004, 0.0005, -2.21))
    assert not folds_within_image(good) and folds_within_image(folded)
