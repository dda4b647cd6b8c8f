"""OpenCV's projection of many points at once, and its derivatives, for the bundle adjustment. Pure.

The bundle's Jacobian was central differences, two evaluations of every residual per column
group: on a session with a careful clip that was 70 % of the lens refinement's time, which runs
after decoding, on one core. The derivatives here are the model's own (the chain rule through
the pinhole, the five distortion terms and the rotation vector) and are checked against central
differences in tests/core/test_projection.py.

Intrinsics come as one vector ``k`` = (fx, fy, cx, cy, k1, k2, p1, p2, k3), OpenCV's order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from station.core.camera import rodrigues_many

Array = NDArray[np.float64]


def rodrigues_derivatives(rvecs: Array) -> Array:
    """(V, 3, 3, 3): dR/d(rvec_i) for each of V rotation vectors, index [v, i].

    Central differences of the 3 x 3 matrix itself (step 1e-6 rad, error ~1e-12): exact to what
    the fit needs, and free of the closed form's special case at a zero angle."""
    h = 1e-6
    out = np.empty((len(rvecs), 3, 3, 3))
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        out[:, i] = (rodrigues_many(rvecs + step) - rodrigues_many(rvecs - step)) / (2 * h)
    return out


def project_camera_points(k: Array, points: Array) -> Array:
    """(N, 3) points in the camera frame -> (N, 2) pixels."""
    x, y = points[:, 0] / points[:, 2], points[:, 1] / points[:, 2]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = k
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([fx * xd + cx, fy * yd + cy])


def projection_jacobians(k: Array, points: Array) -> tuple[Array, Array]:
    """For (N, 3) points in the camera frame: d(pixel)/d(k) (N, 2, 9) and d(pixel)/d(point)
    (N, 2, 3)."""
    z = points[:, 2]
    x, y = points[:, 0] / z, points[:, 1] / z
    fx, fy, _, _, k1, k2, p1, p2, k3 = k
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_radial = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4          # d(radial)/d(r2)
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    n = len(z)
    dk = np.zeros((n, 2, 9))
    dk[:, 0, 0], dk[:, 1, 1] = xd, yd
    dk[:, 0, 2], dk[:, 1, 3] = 1.0, 1.0
    for col, power in ((4, r2), (5, r4), (8, r4 * r2)):
        dk[:, 0, col], dk[:, 1, col] = fx * x * power, fy * y * power
    dk[:, 0, 6], dk[:, 1, 6] = fx * 2.0 * x * y, fy * (r2 + 2.0 * y * y)
    dk[:, 0, 7], dk[:, 1, 7] = fx * (r2 + 2.0 * x * x), fy * 2.0 * x * y
    # d(xd, yd)/d(x, y), then through x = X / Z, y = Y / Z.
    a = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    b = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    d = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    dxy = np.empty((n, 2, 2))
    dxy[:, 0, 0], dxy[:, 0, 1] = fx * a, fx * b
    dxy[:, 1, 0], dxy[:, 1, 1] = fy * b, fy * d
    dn = np.zeros((n, 2, 3))
    dn[:, 0, 0], dn[:, 1, 1] = 1.0 / z, 1.0 / z
    dn[:, 0, 2], dn[:, 1, 2] = -x / z, -y / z
    return dk, np.einsum("nij,njk->nik", dxy, dn)
