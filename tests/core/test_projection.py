"""The projection's derivatives against central differences of the projection itself."""

from __future__ import annotations

import cv2
import numpy as np

from station.core.camera import rodrigues_many
from station.core.projection import (
    project_camera_points,
    projection_jacobians,
    rodrigues_derivatives,
)

# A strong lens, all five terms non-zero: every branch of the chain rule carries weight.
K = np.array([915.0, 905.0, 643.7, 356.4, -0.33, 0.12, 0.0015, -0.0011, -0.03])


def _points(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    xy = rng.uniform(-0.6, 0.6, (n, 2))      # up to 40 deg off axis
    z = rng.uniform(500.0, 3000.0, n)
    return np.column_stack([xy * z[:, None], z])


def test_projection_is_opencvs() -> None:
    p = _points(np.random.default_rng(0))
    matrix = np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1]])
    want, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), matrix, K[4:])
    np.testing.assert_allclose(project_camera_points(K, p), want.reshape(-1, 2), atol=1e-9)


def test_the_projections_derivatives_are_its_differences() -> None:
    p = _points(np.random.default_rng(1))
    dk, dp = projection_jacobians(K, p)
    for i in range(9):
        h = 1e-6 * max(abs(K[i]), 1e-3)
        up, down = K.copy(), K.copy()
        up[i] += h
        down[i] -= h
        num = (project_camera_points(up, p) - project_camera_points(down, p)) / (2 * h)
        np.testing.assert_allclose(dk[:, :, i], num, rtol=1e-6, atol=1e-6 * np.abs(num).max(), err_msg=str(i))
    for j in range(3):
        step = np.zeros(3)
        step[j] = 1e-4
        num = (project_camera_points(K, p + step) - project_camera_points(K, p - step)) / 2e-4
        np.testing.assert_allclose(dp[:, :, j], num, rtol=1e-6, atol=1e-9)


def test_rotation_derivatives_hold_at_zero_and_at_large_angles() -> None:
    rvecs = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.3, -0.2, 0.1], [2.9, 0.4, -0.3]])
    for v, want in zip(rodrigues_many(rvecs), rvecs, strict=True):
        np.testing.assert_allclose(v, cv2.Rodrigues(want)[0], atol=1e-12)
    d = rodrigues_derivatives(rvecs)
    for i in range(3):
        step = np.zeros(3)
        step[i] = 1e-5
        num = (rodrigues_many(rvecs + step) - rodrigues_many(rvecs - step)) / 2e-5
        np.testing.assert_allclose(d[:, i], num, atol=1e-8)
