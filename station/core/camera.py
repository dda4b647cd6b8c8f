"""The pinhole camera with OpenCV's five-coefficient distortion, and its pose on the floor.

Conventions (docs/conventions.md, "Frames"): floor frame x, y on the floor, z up, mm. A camera pose
maps floor points into the camera frame, ``p_cam = R @ p_floor + t`` (OpenCV's rvec/tvec).
Pixel centres sit at integer coordinates, as in OpenCV.

The inverse of the distortion has no closed form; :meth:`Intrinsics.undistort` solves it by
Newton's method to 1e-12 of a normalised unit, where OpenCV's ``undistortPoints`` stops after
a fixed few iterations and leaves hundredths of a pixel at the corners of a wide lens.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station.core.errors import IllPosedError

Array = NDArray[np.float64]


def _pairs(x: NDArray[Any], y: NDArray[Any]) -> Array:
    """(..., 2) from two equal-shaped arrays: np.stack's Python overhead is per frame here."""
    out = np.empty((*np.shape(x), 2))
    out[..., 0], out[..., 1] = x, y
    return out


@dataclass(frozen=True)
class Intrinsics:
    """Lens intrinsics. ``dist`` is OpenCV's (k1, k2, p1, p2, k3)."""

    width_px: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> Array:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> Array:
        return np.asarray(self.dist, dtype=np.float64)

    def distort_normalized(self, xy: Array) -> Array:
        """(N, 2) ideal normalised coordinates -> (N, 2) distorted normalised coordinates."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return _pairs(xd, yd)

    def normalized_to_pixels(self, xy: Array) -> Array:
        """Undistorted normalised image coordinates (N, 2) to distorted pixels (N, 2)."""
        return self.distort_normalized(xy) * (self.fx, self.fy) + (self.cx, self.cy)

    def undistort(self, pixels: Array, *, iterations: int = 30) -> Array:
        """(N, 2) pixels -> (N, 2) ideal normalised coordinates (exact inverse of the model)."""
        px = np.asarray(pixels, dtype=np.float64)
        target = (px - (self.cx, self.cy)) / (self.fx, self.fy)
        k1, k2, p1, p2, k3 = self.dist
        tx, ty = target[..., 0], target[..., 1]
        # The start: a dozen of OpenCV's fixed-point steps (microseconds, in C++), within about
        # 1e-4 px even in a wide lens's corners. Newton then converges in one or two steps.
        # OpenCV is imported here, where the core's one call to it is, so that reading a config or
        # a camera file (which need this module's values, not its undistortion) does not load it.
        import cv2

        flat = px.reshape(-1, 1, 2)
        start = cv2.undistortPoints(flat, self.matrix, self.dist_array,
                                    criteria=(cv2.TERM_CRITERIA_COUNT, 12, 0.0)).reshape(px.shape)
        x, y = start[..., 0], start[..., 1]
        if not np.all(np.isfinite(start)):   # the fixed point can run away far outside the image
            r2 = tx * tx + ty * ty
            first = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x, y = tx / first, ty / first
        for _ in range(iterations):
            xx, yy, xy2 = x * x, y * y, 2.0 * x * y
            r2 = xx + yy
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ex = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * xx) - tx
            ey = y * radial + p1 * (r2 + 2.0 * yy) + p2 * xy2 - ty
            if max(float(np.max(np.abs(ex), initial=0.0)), float(np.max(np.abs(ey), initial=0.0))) < 1e-14:
                break
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d(radial)/d(r2)
            # Jacobian of the distortion, d(xd, yd)/d(x, y); it is symmetric.
            j11 = radial + 2.0 * xx * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = xy2 * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + 2.0 * yy * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j12
            x = x - (j22 * ex - j12 * ey) / det
            y = y - (j11 * ey - j12 * ex) / det
        return _pairs(x, y)

    def scaled(self, width_px: int, height_px: int) -> Intrinsics:
        """The same lens at another resolution of the same sensor area."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return Intrinsics(
            width_px, height_px, self.fx * sx, self.fy * sy,
            (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, self.dist,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from the floor frame into the camera frame."""

    rotation: Array = field(repr=False)
    translation_mm: Array

    @property
    def center_mm(self) -> Array:
        """The camera's optical centre in floor coordinates."""
        return np.asarray(-self.rotation.T @ self.translation_mm)

    @classmethod
    def look_at(cls, eye_mm: Array, target_mm: Array, up_hint: Array | None = None) -> Pose:
        """A camera at ``eye_mm`` whose optical axis passes through ``target_mm``.

        The image's "up" (-y of the camera) points as near to ``up_hint`` (floor frame) as the
        axis allows; by default floor +y, so that floor +x runs to the right of the image.
        """
        eye = np.asarray(eye_mm, dtype=np.float64)
        z = np.asarray(target_mm, dtype=np.float64) - eye
        z /= np.linalg.norm(z)
        up = np.array([0.0, 1.0, 0.0]) if up_hint is None else np.asarray(up_hint, float)
        y = -(up - z * float(up @ z))
        if np.linalg.norm(y) < 1e-9:
            raise IllPosedError("up_hint is parallel to the optical axis")
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        rotation = np.stack([x, y, z])
        return cls(rotation, -rotation @ eye)

    @classmethod
    def from_rvec_tvec(cls, rvec: Array, tvec: Array) -> Pose:
        """A pose from OpenCV's world-to-camera rotation vector and translation (mm)."""
        return cls(rodrigues(np.asarray(rvec, float).ravel()), np.asarray(tvec, float).ravel())

    @property
    def rvec(self) -> Array:
        return rotation_to_rvec(self.rotation)


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera placed in the floor frame."""

    intrinsics: Intrinsics
    pose: Pose

    def project(self, points_mm: Array) -> Array:
        """(N, 3) floor points -> (N, 2) pixels. Points behind the camera give NaN."""
        p = np.asarray(points_mm, dtype=np.float64) @ self.pose.rotation.T + self.pose.translation_mm
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[..., :2] / z[..., None]
        xy[z <= 0] = np.nan
        return self.intrinsics.normalized_to_pixels(xy)

    def rays(self, pixels: Array) -> tuple[Array, Array]:
        """Pixels -> (origin (3,), unit directions (N, 3)) in the floor frame."""
        xy = self.intrinsics.undistort(pixels)
        d_cam = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1)
        d = d_cam @ self.pose.rotation  # R^T applied to row vectors
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return self.pose.center_mm, d

    def pixels_to_plane(self, pixels: Array, z_mm: float) -> Array:
        """(N, 2) pixels -> (N, 2) floor x, y where their rays meet the plane z = ``z_mm``.

        Rays that meet the plane behind the camera, or run parallel to it, give NaN.
        """
        return self.normalized_to_plane(self.intrinsics.undistort(pixels), z_mm)

    def normalized_to_plane(self, xy: Array, z_mm: float) -> Array:
        """Like :meth:`pixels_to_plane`, from ideal normalised coordinates (already undistorted)."""
        d_cam = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1)
        d = d_cam @ self.pose.rotation
        origin = self.pose.center_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z_mm - origin[2]) / d[..., 2]
        s = np.where(s > 0, s, np.nan)
        on_plane: Array = origin[:2] + s[..., None] * d[..., :2]
        return on_plane

    def mm_per_px(self, z_mm: float = 0.0) -> float:
        """Ground sampling distance at the image centre on the plane z = ``z_mm``."""
        c = np.array([[self.intrinsics.cx, self.intrinsics.cy], [self.intrinsics.cx + 1, self.intrinsics.cy]])
        p = self.pixels_to_plane(c, z_mm)
        return float(np.linalg.norm(p[1] - p[0]))


def folds_within_image(k: Intrinsics) -> bool:
    """Whether the radial distortion turns back before the image's corners.

    A lens fitted where a board never went can carry a k3 that makes r_d(r) = r (1 + k1 r² +
    k2 r⁴ + k3 r⁶) fall again inside the image: pixels beyond the fold have no ray, and those
    near it two. Checked on the radial terms (the tangential ones are small).
    """
    corners = np.array([[0.0, 0.0], [k.width_px, 0.0], [0.0, k.height_px], [k.width_px, k.height_px]])
    r_image = float(np.max(np.hypot((corners[:, 0] - k.cx) / k.fx, (corners[:, 1] - k.cy) / k.fy)))
    k1, k2, _, _, k3 = k.dist
    r = np.linspace(0.0, 3.0 * r_image, 3000)
    r2 = r * r
    slope = 1.0 + 3 * k1 * r2 + 5 * k2 * r2**2 + 7 * k3 * r2**3
    turned = np.flatnonzero(slope <= 0.0)
    if turned.size == 0:
        return False
    r_fold = r[turned[0]]
    rd_fold = r_fold * (1 + k1 * r_fold**2 + k2 * r_fold**4 + k3 * r_fold**6)
    return bool(rd_fold < r_image)


def rodrigues(rvec: Array) -> Array:
    """Rotation vector -> 3x3 rotation matrix (same as cv2.Rodrigues, without cv2)."""
    return np.asarray(rodrigues_many(np.asarray(rvec, dtype=np.float64).reshape(1, 3))[0])


def rodrigues_many(rvecs: Array) -> Array:
    """(V, 3) rotation vectors -> (V, 3, 3) matrices: :func:`rodrigues` of each."""
    theta = np.linalg.norm(rvecs, axis=1)
    safe = np.where(theta < 1e-15, 1.0, theta)
    k = rvecs / safe[:, None]
    kx = np.zeros((len(rvecs), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], (1.0 - np.cos(theta))[:, None, None]
    return np.asarray(np.eye(3) + s * kx + c * (kx @ kx))


def rotation_to_rvec(rotation: Array) -> Array:
    """3x3 rotation matrix -> rotation vector."""
    cos_t = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-12:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # Near 180 degrees the antisymmetric part vanishes: read the axis off R + I.
        m = (rotation + np.eye(3)) / 2.0
        axis = m[int(np.argmax(np.diag(m)))]
        return np.asarray(theta * axis / np.linalg.norm(axis))
    r = rotation
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.asarray(theta * w / (2.0 * np.sin(theta)))


def wrap_angle(angle_rad: Array | float) -> Array:
    """Wrap to (-pi, pi]."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


def plane_mapping_error(estimate: Camera, truth: Camera, z_mm: float, *, step_px: int = 16,
                        margin: float = 0.0) -> Array:
    """How far ``estimate`` maps pixels on the plane z = ``z_mm`` from where ``truth`` does.

    Returns the distances (mm) over a grid of pixels covering the image, less ``margin`` (a
    fraction of the width and height) at each side.
    """
    k = truth.intrinsics
    mu, mv = max(margin * k.width_px, 4.0), max(margin * k.height_px, 4.0)
    us = np.arange(mu, k.width_px - mu + 1, step_px, dtype=np.float64)
    vs = np.arange(mv, k.height_px - mv + 1, step_px, dtype=np.float64)
    px = np.stack(np.meshgrid(us, vs), axis=-1).reshape(-1, 2)
    return np.asarray(np.linalg.norm(estimate.pixels_to_plane(px, z_mm) - truth.pixels_to_plane(px, z_mm),
                                     axis=1))
