"""Session self-calibration: one bundle adjustment over all the evidence a session holds. Pure.

The lens from a board clip waved in a hurry can be biased well beyond what its own statistics
say (views of one hold are not independent; a board kept near the image centre says nothing of
the distortion where it never went: a lazy clip's k3 came out +0.37 against a true -0.012). A
session holds more evidence about its lens, in the part of the image where the robot drives:

- ChArUco views (the clip's board corners, each view its own board pose);
- the floor markers' corners, on z = 0 at the positions the lab surveyed: each marker may sit
  off its surveyed place (dx, dy, yaw) by the survey's stated uncertainty, a prior in mm;
- the robot marker's corners at every rest: a square on the plane z = h, each rest its own pose
  (x, y, yaw) on that plane.

Corner refinement shrinks every marker a little and symmetrically (0.05 % was seen), and a
printed marker's size is known only as well as a ruler measures it. Read as exact, either
would be read as the camera's height (an error in the apparent size on the second plane is
amplified Z / h times), so the floor markers share one size factor and the robot marker
another, each with a prior of ``marker_size_sigma``. The second plane then bounds the
focal-length/height trade-off without trusting the print beyond what it is.

A rest's or a survey's corners are medians over many frames, but one observation each: what
the frames share (refinement bias, H.264's correlated noise) does not average away. Each
source's pixel noise is estimated from its own residuals (the fit is repeated with the new
weights), never below the edge refinement's measured accuracy; the board's is split into a
frame's own and what the frames of one held pose share, so that a hold of many frames counts
for what it knows (:meth:`_Problem.board_noise`). The covariance of the
intrinsics and the camera pose gives the expected mapping error in mm. The maths, the unknowns
and what each source can and cannot pin down: docs/self_calibration.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from station.core.camera import Camera, Intrinsics, Pose, rodrigues, rodrigues_many
from station.core.errors import InvalidValueError, NotEnoughDataError
from station.core.marker import marker_on_plane
from station.core.projection import (
    project_camera_points,
    projection_jacobians,
    rodrigues_derivatives,
)

if TYPE_CHECKING:
    import scipy.sparse

# scipy.sparse takes 0.4 s to load, and an analysis needs it only once decoding is over: each
# function that solves imports it (a cached lookup after the first), and station.app.analyze
# loads it on a thread while the decoder works.

Array = NDArray[np.float64]
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
# No corner is trusted beyond the edge refinement's own accuracy on rendered corners with known
# positions (0.03 px RMS, station.vision.refine): a source that fits better than that is not
# thereby better known, and must not take all the weight.
CORNER_FLOOR_PX = 0.03
# What a lab could know better than the fit did, each read as exact in BundleResult.what_if:
# where a run's uncertainty comes from, and so what to improve.
WHAT_IF = {
    "survey": "the floor markers surveyed exactly",
    "print": "the markers' printed sides measured exactly",
    "lens": "the lens known exactly (board views tilted 30-50 deg, reaching where the robot drives)",
    "all": "all three",
}
# A prior read as exact: its rows weighted this many times more (its variance 1e-6 of itself).
_EXACT = 1e3


@dataclass(frozen=True, eq=False)
class BoardView:
    """One view of a planar target: points in its own frame (N, 3) mm, their pixels (N, 2).

    ``rvec``, ``tvec_mm``: the target's pose in the camera frame to start from (a PnP solve).
    """

    points_mm: Array
    pixels: Array
    rvec: Array
    tvec_mm: Array


@dataclass(frozen=True, eq=False)
class FloorMarkerSeen:
    """A floor marker: its surveyed corners (4, 3) mm in the floor frame, and its corners in the
    image (4, 2) px, the median over ``frames`` frames."""

    marker_id: int
    corners_mm: Array
    pixels: Array
    frames: int


@dataclass(frozen=True, eq=False)
class RestSeen:
    """A robot marker at one rest: its corners (4, 2) px, the median over ``frames`` frames;
    its printed side and its plane's height (None: the evidence's ``marker_size_mm`` and
    ``marker_height_mm``; a target of several markers gives one rest of each it saw)."""

    pixels: Array
    frames: int
    size_mm: float | None = None
    height_mm: float | None = None


@dataclass(frozen=True)
class Evidence:
    """Everything a session saw that bears on its lens and its camera pose."""

    views: Sequence[BoardView] = ()
    floor: Sequence[FloorMarkerSeen] = ()
    rests: Sequence[RestSeen] = ()
    marker_size_mm: float = 0.0          # the robot marker's printed side
    marker_height_mm: float = 0.0        # its plane above the floor
    floor_sigma_mm: float = 0.5          # how far a floor marker may sit from its surveyed place
    # How well the robot marker's printed size is known, relative (a ruler on 100 mm: 0.2 %). Its
    # apparent size on a second plane would pin the camera's height down, but an error in it is
    # amplified Z / h times: the fit gets a size factor with this prior rather than the size.
    marker_size_sigma: float = 0.002
    # The lens as it came, with its standard deviations (fx, fy, cx, cy, k1, k2, p1, p2, k3): a
    # prior for when the board views are not at hand. None: no prior (the views carry the lens).
    lens_sigma: tuple[float, ...] | None = None


@dataclass(frozen=True, eq=False)
class BundleResult:
    """The refined camera and how well the evidence pins it down.

    ``covariance``: of the free intrinsics and the camera pose (rvec, tvec), in the order of
    ``parameters``; ``sigma_px``: each source's pixel noise as its residuals show it;
    ``rms_px``: each source's weighted-fit residual RMS; ``n``: corners used per source.
    """

    camera: Camera
    parameters: tuple[str, ...]
    covariance: Array
    sigma_px: dict[str, float]
    rms_px: dict[str, float]
    n: dict[str, int]
    floor_offsets_mm: dict[int, tuple[float, float]] = field(default_factory=dict)
    # The covariance had one piece of knowledge been exact (a key of WHAT_IF): what a run's
    # uncertainty would become with a better survey, a measured print or a better board clip.
    what_if: dict[str, Array] = field(default_factory=dict)

    def std(self, name: str) -> float:
        """The standard deviation of one parameter (px for fx..cy, unitless for k1..k3)."""
        i = self.parameters.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    def _plane_jacobian(self, pixels: Array, z_mm: float) -> Array:
        """d(plane point)/d(free intrinsics, pose): (N, 2, P), by central differences."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        x0 = _camera_vector(self.camera, self.parameters)
        jac = np.empty((px.shape[0], 2, len(x0)))
        for i, h in enumerate(np.maximum(np.abs(x0) * 1e-6, 1e-7)):
            up, down = x0.copy(), x0.copy()
            up[i] += h
            down[i] -= h
            a = _vector_camera(up, self.camera, self.parameters).pixels_to_plane(px, z_mm)
            b = _vector_camera(down, self.camera, self.parameters).pixels_to_plane(px, z_mm)
            jac[:, :, i] = (a - b) / (2 * h)
        return jac

    def displacement_sigma_mm(self, from_px: Array, to_px: Array, z_mm: float) -> Array:
        """The expected error (1 sigma, mm) of the displacement between two mapped pixels (N, 2 each):
        what a run's x_e and y_e inherit from the lens. An error common to both ends (the floor
        frame's) cancels; one that grows across the image does not."""
        n = np.asarray(from_px).reshape(-1, 2).shape[0]
        ends = np.concatenate([np.reshape(from_px, (-1, 2)), np.reshape(to_px, (-1, 2))])
        jac = self._plane_jacobian(ends, z_mm)
        d = jac[n:] - jac[:n]
        cov = np.einsum("nij,jk,nlk->nil", d, self.covariance, d)
        return np.asarray(np.sqrt(np.maximum(cov[:, 0, 0] + cov[:, 1, 1], 0.0)))

    def had(self, knowledge: str) -> BundleResult:
        """This result with the covariance it would have had were ``knowledge`` (a key of
        :data:`WHAT_IF`) exact."""
        return replace(self, covariance=self.what_if[knowledge], what_if={})

    def mapping_sigma_mm(self, pixels: Array, z_mm: float) -> Array:
        """The expected error (1 sigma, mm) of mapping each pixel (N, 2) onto the plane z = ``z_mm``.

        Linearised: the covariance of the lens and the pose carried through the plane mapping.
        """
        jac = self._plane_jacobian(pixels, z_mm)
        cov_xy = np.einsum("nij,jk,nlk->nil", jac, self.covariance, jac)
        return np.asarray(np.sqrt(np.maximum(cov_xy[:, 0, 0] + cov_xy[:, 1, 1], 0.0)))


def _camera_vector(camera: Camera, names: tuple[str, ...]) -> Array:
    k = camera.intrinsics
    values = dict(zip(INTRINSIC_NAMES, (k.fx, k.fy, k.cx, k.cy, *k.dist), strict=True))
    lens = [values[n] for n in names if n in values]
    return np.array([*lens, *camera.pose.rvec, *camera.pose.translation_mm])


def _vector_camera(x: Array, like: Camera, names: tuple[str, ...]) -> Camera:
    k = like.intrinsics
    values = dict(zip(INTRINSIC_NAMES, (k.fx, k.fy, k.cx, k.cy, *k.dist), strict=True))
    free = [n for n in names if n in values]
    values.update(zip(free, x[: len(free)], strict=True))
    k1, k2, p1, p2, k3 = (float(values[n]) for n in INTRINSIC_NAMES[4:])
    intr = Intrinsics(k.width_px, k.height_px, float(values["fx"]), float(values["fy"]), float(values["cx"]),
                      float(values["cy"]), (k1, k2, p1, p2, k3))
    pose = x[len(free): len(free) + 6]
    return Camera(intr, Pose(rodrigues(pose[:3]), pose[3:].copy()))


class _Problem:
    """The parameter vector's layout, the residuals and their Jacobian.

    Layout: free intrinsics | camera pose (rvec, tvec) | 6 a board view | (dx, dy, yaw) a floor
    marker | (x, y, yaw) a rest | the robot marker's size factor (when there are rests) | the
    floor markers' size factor (when there are floor markers).
    Rows: 2 a board corner | 8 a floor marker's corners, 3 its prior | 8 a rest's corners |
    1 each size factor's prior | 1 a free intrinsic's prior (without board views).
    """

    def __init__(self, ev: Evidence, start: Camera, free: tuple[str, ...]) -> None:
        self.ev, self.start, self.free = ev, start, free
        k = start.intrinsics
        self.k_all = np.array([k.fx, k.fy, k.cx, k.cy, *k.dist], dtype=np.float64)
        self.k_index = [INTRINSIC_NAMES.index(n) for n in free]
        n_k = len(free)
        self.i_pose = n_k
        self.i_views = n_k + 6
        self.i_floor = self.i_views + 6 * len(ev.views)
        self.i_rests = self.i_floor + 3 * len(ev.floor)
        self.i_scale = self.i_rests + 3 * len(ev.rests)
        self.i_floor_scale = self.i_scale + (1 if ev.rests else 0)
        self.n_params = self.i_floor_scale + (1 if ev.floor else 0)
        # "board": a board corner's own noise in one frame; "board_hold": what the frames of one
        # held pose share (:meth:`board_noise`).
        self.sigma = {"board": 0.3, "board_hold": 0.0, "floor": 0.1, "rest": 0.05}
        self.prior_sigma = None if ev.lens_sigma is None else np.maximum(
            np.asarray(ev.lens_sigma, dtype=np.float64)[self.k_index], 1e-9)
        # Where each source's rows start (the layout above, the order :meth:`residuals` stacks
        # them in): the Jacobian and the priors' rows read it from here.
        self.r_floor = 2 * sum(v.points_mm.shape[0] for v in ev.views)
        self.r_rests = self.r_floor + 11 * len(ev.floor)
        self.r_sizes = self.r_rests + 8 * len(ev.rests)
        self.r_lens = self.r_sizes + (1 if ev.rests else 0) + (1 if ev.floor else 0)
        self.n_rows = self.r_lens + (0 if self.prior_sigma is None else n_k)
        # All board corners in one array, each with its view's index: one projection for all.
        self._board_pts = np.concatenate([v.points_mm for v in ev.views]) if ev.views else np.zeros((0, 3))
        self._board_px = np.concatenate([v.pixels for v in ev.views]) if ev.views else np.zeros((0, 2))
        self._board_view = np.concatenate([np.full(v.points_mm.shape[0], j) for j, v in enumerate(ev.views)]
                                          or [np.zeros(0, int)])
        # The frames of one held pose share most of a corner's error (the same corner at the same
        # place, H.264's noise correlated from frame to frame): each corner's hold, how many
        # frames that hold has, and the (hold, corner) group it belongs to.
        hold_of_view = np.zeros(len(ev.views), dtype=np.int64)
        frames_in_hold = np.zeros(len(ev.views))
        for h, members in enumerate(holds(ev.views)):
            hold_of_view[members], frames_in_hold[members] = h, len(members)
        self._board_hold_frames = frames_in_hold[self._board_view]
        key = np.column_stack([hold_of_view[self._board_view], np.round(self._board_pts, 3)])
        self._board_group = np.unique(key, axis=0, return_inverse=True)[1].ravel() if len(key) else \
            np.zeros(0, dtype=np.int64)
        # Corner refinement shrinks every marker a little, symmetrically (0.05 % was seen), which
        # the fit would read as the camera's height: the floor markers share a size factor.
        corners = np.array([f.corners_mm for f in ev.floor], dtype=np.float64).reshape(-1, 4, 3)
        self._floor_centres = corners[:, :, :2].mean(axis=1)
        self._floor_rel = corners[:, :, :2] - self._floor_centres[:, None, :]
        self._floor_z = corners[:, :, 2:]
        self._floor_px = np.array([f.pixels for f in ev.floor], dtype=np.float64).reshape(-1, 4, 2)
        self._rest_px = np.array([r.pixels for r in ev.rests], dtype=np.float64).reshape(-1, 4, 2)
        self._rest_half = np.array([(ev.marker_size_mm if r.size_mm is None else r.size_mm) / 2.0
                                    for r in ev.rests]).reshape(-1, 1)
        self._rest_z = np.array([ev.marker_height_mm if r.height_mm is None else r.height_mm
                                 for r in ev.rests])
        # Half a side: turns a yaw offset into mm at the corners.
        self._floor_half = np.array([_half_side(f.corners_mm) for f in ev.floor])

    def x0(self) -> Array:
        x = np.zeros(self.n_params)
        x[: self.i_pose] = self.k_all[self.k_index]
        x[self.i_pose: self.i_pose + 3] = self.start.pose.rvec
        x[self.i_pose + 3: self.i_views] = self.start.pose.translation_mm
        for j, v in enumerate(self.ev.views):
            x[self.i_views + 6 * j: self.i_views + 6 * j + 6] = [*np.ravel(v.rvec), *np.ravel(v.tvec_mm)]
        for r, rest in enumerate(self.ev.rests):
            m = marker_on_plane(self.start, rest.pixels, float(self._rest_z[r]))
            x[self.i_rests + 3 * r: self.i_rests + 3 * r + 3] = [*m.center_mm, m.heading_rad]
        if self.ev.rests:
            x[self.i_scale] = 1.0
        if self.ev.floor:
            x[self.i_floor_scale] = 1.0
        return x

    def intrinsics(self, x: Array) -> Array:
        k = self.k_all.copy()
        k[self.k_index] = x[: self.i_pose]
        return k

    def camera(self, x: Array) -> Camera:
        return _vector_camera(x[: self.i_views], self.start, self.free)

    def floor_corners(self, x: Array) -> Array:
        """(M, 4, 3) mm: every floor marker's corners, moved by its offset and the shared size."""
        off = x[self.i_floor: self.i_rests].reshape(-1, 3)
        c, s = np.cos(off[:, 2]), np.sin(off[:, 2])
        rel = self._floor_rel * x[self.i_floor_scale]                 # (M, 4, 2) about the centre
        xy = np.stack([c[:, None] * rel[..., 0] - s[:, None] * rel[..., 1],
                       s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], axis=-1)
        xy += (self._floor_centres + off[:, :2])[:, None, :]
        return np.concatenate([xy, self._floor_z], axis=-1)

    def rest_corners(self, x: Array) -> Array:
        """(R, 4, 3) mm: the robot marker's corners at every rest, on its plane."""
        pose = x[self.i_rests: self.i_scale].reshape(-1, 3)
        scale = x[self.i_scale] if self.ev.rests else 0.0
        unit = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
        fwd, left = self._rest_half * scale * unit[:, 0], self._rest_half * scale * unit[:, 1]   # (R, 4)
        c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
        xy = np.stack([pose[:, :1] + c * fwd - s * left, pose[:, 1:2] + s * fwd + c * left], axis=-1)
        return np.concatenate([xy, np.broadcast_to(self._rest_z[:, None, None], (*xy.shape[:2], 1))], axis=-1)

    def board_residuals(self, x: Array, k: Array) -> Array:
        """(N, 2) px: every board corner's projection minus its detection."""
        if not self.ev.views:
            return np.zeros((0, 2))
        poses = x[self.i_views: self.i_floor].reshape(-1, 6)
        rot = rodrigues_many(poses[:, :3])[self._board_view]
        cam = np.einsum("nij,nj->ni", rot, self._board_pts) + poses[self._board_view, 3:]
        return project_camera_points(k, cam) - self._board_px

    def _parts(self, x: Array) -> tuple[Array, Array, Array]:
        """Unweighted pixel residuals: board (N, 2), floor markers' corners (M, 4, 2), rests'
        corners (R, 4, 2)."""
        k = self.intrinsics(x)
        rc = rodrigues(x[self.i_pose: self.i_pose + 3])
        tc = x[self.i_pose + 3: self.i_views]
        m, r = len(self.ev.floor), len(self.ev.rests)
        points = np.concatenate([self.floor_corners(x).reshape(-1, 3), self.rest_corners(x).reshape(-1, 3)])
        px = project_camera_points(k, points @ rc.T + tc) if len(points) else np.zeros((0, 2))
        floor = px[: 4 * m].reshape(m, 4, 2) - self._floor_px
        rests = px[4 * m:].reshape(r, 4, 2) - self._rest_px
        return self.board_residuals(x, k), floor, rests

    def residuals(self, x: Array) -> Array:
        board, floor, rests = self._parts(x)
        sf, sr = self.sigma["floor"], self.sigma["rest"]
        out = [(board / self.board_sigma()[:, None]).ravel()]
        # A median over a rest's frames is one observation, not n: its error is mostly what the
        # frames share (corner-refinement bias, H.264's correlated noise), which averaging keeps.
        # Its noise is the scatter of the medians about the fit, estimated round by round.
        if self.ev.floor:
            off = x[self.i_floor: self.i_rests].reshape(-1, 3)
            prior = np.column_stack([off[:, :2], off[:, 2] * self._floor_half]) / self.ev.floor_sigma_mm
            out.append(np.concatenate([floor.reshape(-1, 8) / sf, prior], axis=1).ravel())
        out.append((rests / sr).ravel())
        if self.ev.rests:
            out.append(np.array([(x[self.i_scale] - 1.0) / self.ev.marker_size_sigma]))
        if self.ev.floor:
            out.append(np.array([(x[self.i_floor_scale] - 1.0) / self.ev.marker_size_sigma]))
        if self.prior_sigma is not None:
            out.append((x[: self.i_pose] - self.k_all[self.k_index]) / self.prior_sigma)
        return np.concatenate(out)

    def jacobian(self, x: Array) -> scipy.sparse.csr_matrix:
        """d(residuals)/dx, analytic (:mod:`station.core.projection`), in the layout of
        :meth:`residuals`."""
        import scipy.sparse
        k = self.intrinsics(x)
        nk, ip = len(self.free), self.i_pose
        sf, sr = self.sigma["floor"], self.sigma["rest"]
        rows: list[Array] = []
        cols: list[Array] = []
        vals: list[Array] = []

        def put(r: ArrayLike, c: ArrayLike, v: ArrayLike) -> None:
            """Entries at rows ``r``, columns ``c`` (broadcast together)."""
            rb, cb, vb = np.broadcast_arrays(np.asarray(r), np.asarray(c), np.asarray(v, dtype=np.float64))
            rows.append(rb.ravel())
            cols.append(cb.ravel())
            vals.append(vb.ravel())

        def pixel_rows(first: int, n: int) -> Array:
            """(n, 2) row numbers of n points' (u, v) residuals from row ``first``."""
            return np.asarray(first + np.arange(2 * n).reshape(n, 2))

        lens_cols = np.arange(nk)
        # Board corners: in the camera frame by each view's pose.
        n_board = self._board_pts.shape[0]
        if n_board:
            poses = x[self.i_views: self.i_floor].reshape(-1, 6)
            rot = rodrigues_many(poses[:, :3])
            d_rot = rodrigues_derivatives(poses[:, :3])[self._board_view]          # (N, 3, 3, 3)
            at = self._board_view
            cam = np.einsum("nij,nj->ni", rot[at], self._board_pts) + poses[at, 3:]
            dk, dp = projection_jacobians(k, cam)
            r = pixel_rows(0, n_board)
            sb = self.board_sigma()[:, None, None]
            put(r[:, :, None], lens_cols[None, None, :], dk[:, :, self.k_index] / sb)
            d_rvec = np.einsum("nij,nkjl,nl->nik", dp, d_rot, self._board_pts)       # (N, 2, 3)
            view_cols = self.i_views + 6 * self._board_view[:, None] + np.arange(6)  # (N, 6)
            put(r[:, :, None], view_cols[:, None, :], np.concatenate([d_rvec, dp], axis=2) / sb)
        # Floor markers' and rests' corners: in the floor frame, through the camera's pose.
        rvec_c = x[ip: ip + 3]
        rc = rodrigues_many(rvec_c[None])[0]
        d_rc = rodrigues_derivatives(rvec_c[None])[0]                                # (3, 3, 3)
        tc = x[ip + 3: self.i_views]
        pose_cols = ip + np.arange(6)

        def through_camera(world: Array, first: int, sigma: float) -> Array:
            """Rows of points ``world`` (n, 3): their lens and camera-pose columns; returns
            d(pixel)/d(world point) / sigma (n, 2, 3) for the points' own parameters."""
            dk, dp = projection_jacobians(k, world @ rc.T + tc)
            r = pixel_rows(first, len(world))
            put(r[:, :, None], lens_cols[None, None, :], dk[:, :, self.k_index] / sigma)
            d_rvec = np.einsum("nij,kjl,nl->nik", dp, d_rc, world)
            put(r[:, :, None], pose_cols[None, None, :], np.concatenate([d_rvec, dp], axis=2) / sigma)
            return np.asarray(np.einsum("nij,jk->nik", dp, rc) / sigma)

        m_count = len(self.ev.floor)
        if m_count:
            corners = self.floor_corners(x)                                          # (M, 4, 3)
            off = x[self.i_floor: self.i_rests].reshape(-1, 3)
            c, s = np.cos(off[:, 2])[:, None], np.sin(off[:, 2])[:, None]
            rel = self._floor_rel * x[self.i_floor_scale]
            d_yaw = np.stack([-s * rel[..., 0] - c * rel[..., 1], c * rel[..., 0] - s * rel[..., 1]], axis=-1)
            d_scale = np.stack([c * self._floor_rel[..., 0] - s * self._floor_rel[..., 1],
                                s * self._floor_rel[..., 0] + c * self._floor_rel[..., 1]], axis=-1)
            for m in range(m_count):
                first = self.r_floor + 11 * m
                g = through_camera(corners[m], first, sf)[:, :, :2]                  # (4, 2, 2): d/d(x, y)
                r = pixel_rows(first, 4)
                marker = self.i_floor + 3 * m
                put(r[:, :, None], marker + np.arange(2)[None, None, :], g)
                put(r, marker + 2, np.einsum("nij,nj->ni", g, d_yaw[m]))
                put(r, self.i_floor_scale, np.einsum("nij,nj->ni", g, d_scale[m]))
                put(first + 8 + np.arange(3), marker + np.arange(3),
                    np.array([1.0, 1.0, self._floor_half[m]]) / self.ev.floor_sigma_mm)
        n_rest = len(self.ev.rests)
        if n_rest:
            pose = x[self.i_rests: self.i_scale].reshape(-1, 3)
            scale = x[self.i_scale]
            unit = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
            fwd, left = self._rest_half * unit[:, 0], self._rest_half * unit[:, 1]   # (R, 4) a unit scale
            c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
            d_yaw = np.stack([-s * fwd - c * left, c * fwd - s * left], axis=-1) * scale
            d_scale = np.stack([c * fwd - s * left, s * fwd + c * left], axis=-1)
            g = through_camera(self.rest_corners(x).reshape(-1, 3), self.r_rests, sr)[:, :, :2]
            g = g.reshape(n_rest, 4, 2, 2)
            r = pixel_rows(self.r_rests, 4 * n_rest).reshape(n_rest, 4, 2)
            rest_cols = self.i_rests + 3 * np.arange(n_rest)
            put(r[..., None], rest_cols[:, None, None, None] + np.arange(2), g)
            put(r, rest_cols[:, None, None] + 2, np.einsum("rnij,rnj->rni", g, d_yaw))
            put(r, self.i_scale, np.einsum("rnij,rnj->rni", g, d_scale))
        # The size factors' priors: the robot marker's, then the floor markers'.
        sizes = [c for c, there in ((self.i_scale, n_rest), (self.i_floor_scale, m_count)) if there]
        put(self.r_sizes + np.arange(len(sizes)), np.array(sizes, dtype=np.int64),
            1.0 / self.ev.marker_size_sigma)
        if self.prior_sigma is not None:
            put(self.r_lens + np.arange(nk), np.arange(nk), 1.0 / self.prior_sigma)
        return scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(self.n_rows, self.n_params))

    def prior_rows(self) -> dict[str, NDArray[np.int64]]:
        """The rows of the priors a lab's measurement sets: the floor markers' survey (3 a
        marker), the printed sides (the robot marker's and the floor markers' size factors)."""
        survey = [self.r_floor + 11 * m + k for m in range(len(self.ev.floor)) for k in (8, 9, 10)]
        return {"survey": np.array(survey, dtype=np.int64),
                "print": np.arange(self.r_sizes, self.r_lens, dtype=np.int64)}

    def board_sigma(self) -> Array:
        """(N,) px: each board corner's weight as a standard deviation. A hold of n frames tells
        what n independent frames with a corner noise of sqrt(board^2 + n board_hold^2) would:
        its frames' own noise averages away, what they share does not."""
        own, shared = self.sigma["board"], self.sigma["board_hold"]
        return np.asarray(np.sqrt(own**2 + self._board_hold_frames * shared**2))

    def board_noise(self, x: Array) -> tuple[float, float]:
        """The board corners' residual noise (px) split into a frame's own (the scatter of one
        corner over the frames of its hold) and what the hold's frames share (the scatter of
        those means, less the part of it the frames' own noise leaves); (RMS, 0) when no hold
        has two frames to tell them apart."""
        board = self.board_residuals(x, self.intrinsics(x))
        g = self._board_group
        counts = np.bincount(g).astype(np.float64)
        means = np.column_stack([np.bincount(g, board[:, 0]), np.bincount(g, board[:, 1])]) / counts[:, None]
        within_dof = float(np.sum(counts - 1.0))
        if within_dof < 1:
            return float(np.sqrt(np.mean(board * board))), 0.0
        own = float(np.sum((board - means[g]) ** 2)) / (2.0 * within_dof)
        several = counts > 1
        shared = float(np.mean(means[several] ** 2)) - own * float(np.mean(1.0 / counts[several]))
        return math.sqrt(own), math.sqrt(max(shared, 0.0))

    def raw_rms(self, x: Array) -> tuple[dict[str, float], dict[str, int]]:
        """Each source's residual RMS (px) and its count of points (board and rest corners,
        floor-marker centres)."""
        board, floor, rests = self._parts(x)
        rms, n = {}, {}
        for name, d in (("board", board), ("floor", floor), ("rest", rests)):
            if d.size:
                rms[name] = float(np.sqrt(np.mean(d * d)))
                n[name] = d.size // 2
        return rms, n


def _half_side(corners_mm: Array) -> float:
    """Half a square marker's side, from its diagonal (corners 0 and 2)."""
    return float(np.linalg.norm(corners_mm[0, :2] - corners_mm[2, :2])) / (2.0 * math.sqrt(2.0))


def _normal_solve(jtj: scipy.sparse.csc_matrix, rhs: Array) -> Array:
    """Solve the (sparse, symmetric positive definite) normal equations; LinAlgError when singular."""
    import scipy.sparse.linalg
    try:
        return np.asarray(scipy.sparse.linalg.splu(jtj).solve(rhs))
    except RuntimeError as err:   # SuperLU: "Factor is exactly singular"
        raise np.linalg.LinAlgError(str(err)) from err


def _covariance_block(jtj: scipy.sparse.csc_matrix, n: int) -> Array:
    """The top-left n x n block of the normal matrix's inverse: the covariance of the camera's
    parameters with every other unknown marginalised out. The pseudo-inverse of the whole matrix
    when it is singular (a direction the evidence does not fix gets no variance from it)."""
    try:
        block = _normal_solve(jtj, np.eye(jtj.shape[0], n))[:n]
        return np.asarray((block + block.T) / 2.0)
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.pinv(jtj.toarray())[:n, :n])


@dataclass(frozen=True, eq=False)
class _Solution:
    x: Array
    fun: Array
    jac: scipy.sparse.csr_matrix


def _levenberg_marquardt(fun: Callable[[Array], Array], x0: Array,
                         jac: Callable[[Array], scipy.sparse.csr_matrix], *,
                         max_iter: int = 50, tol: float = 1e-10) -> _Solution:
    """Levenberg-Marquardt on the sparse normal equations, damped by their diagonal.

    scipy's solvers spend their time factorising the whole Jacobian at every step (an SVD of a
    clip's 5000 x 400 took a second, MINPACK's QR longer); the sparse normal equations take
    milliseconds (each board view's pose touches only its own corners), and for a problem this
    well scaled they lose nothing that matters.
    """
    import scipy.sparse
    x = x0.copy()
    r = fun(x)
    cost = float(r @ r)
    # Started nearly undamped: a step too long costs one residual evaluation (half a millisecond)
    # and a tenfold damping, a step too short a Jacobian (30 ms). From 1e-3 the sample's three
    # rounds took 18 Jacobians, from 1e-7 twelve, to the same minimum.
    lam = 1e-7
    j = jac(x)
    for _ in range(max_iter):
        jtj, g = (j.T @ j).tocsc(), j.T @ r
        d = scipy.sparse.diags(np.maximum(jtj.diagonal(), 1e-12), format="csc")
        while True:
            try:
                step = -_normal_solve((jtj + lam * d).tocsc(), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                if lam > 1e12:
                    return _Solution(x, r, j)
                continue
            r_new = fun(x + step)
            new = float(r_new @ r_new)
            if new < cost:
                break
            lam *= 10.0
            if lam > 1e12:
                return _Solution(x, r, j)
        x, r = x + step, r_new
        converged = cost - new <= tol * cost or float(np.max(np.abs(step) / (np.abs(x) + 1e-9))) < tol
        cost, lam = new, max(lam / 10.0, 1e-12)
        j = jac(x)
        if converged:
            break
    return _Solution(x, r, j)


def refine(evidence: Evidence, start: Camera, *, free: tuple[str, ...] = INTRINSIC_NAMES,
           rounds: int = 3, sigma_px: Mapping[str, float] | None = None) -> BundleResult:
    """Refine the lens and the camera pose from ``evidence``, starting from ``start``.

    ``free``: the intrinsics to refine (default all nine). The fit is repeated ``rounds`` times,
    each time with every source weighted by the pixel noise its residuals showed in the round
    before; ``sigma_px``: fixed weights instead (one round). Raises NotEnoughDataError when the
    evidence cannot determine the free parameters (fewer equations than unknowns).
    """
    if evidence.rests and evidence.marker_size_mm <= 0:
        raise InvalidValueError("rests need the robot marker's size")
    problem = _Problem(evidence, start, tuple(n for n in INTRINSIC_NAMES if n in free))
    if sigma_px is not None:
        problem.sigma |= dict(sigma_px)
    if problem.n_rows < problem.n_params:
        raise NotEnoughDataError(f"{problem.n_rows} equations for {problem.n_params} unknowns")
    x = problem.x0()
    sol = None
    for _ in range(max(1, rounds)):
        sol = _levenberg_marquardt(problem.residuals, x, problem.jacobian)
        x = sol.x
        if sigma_px is not None:
            break
        raw, _ = problem.raw_rms(x)
        # Degrees of freedom are shared; the residual RMS is close enough to each source's noise.
        problem.sigma = {k: max(v, CORNER_FLOOR_PX) for k, v in raw.items()} | {
            k: problem.sigma[k] for k in problem.sigma if k not in raw}
        if evidence.views:
            own, shared = problem.board_noise(x)
            problem.sigma |= {"board": max(own, CORNER_FLOOR_PX), "board_hold": shared}
    assert sol is not None
    jac = sol.jac
    dof = max(jac.shape[0] - jac.shape[1], 1)
    scale = float(np.sum(sol.fun**2)) / dof
    n_cam = problem.i_views
    cov_cam = _covariance_block((jac.T @ jac).tocsc(), n_cam) * max(scale, 1.0)
    what_if = _what_if(jac, cov_cam, problem.prior_rows(), len(problem.free), max(scale, 1.0))
    names = (*problem.free, "rx", "ry", "rz", "tx_mm", "ty_mm", "tz_mm")
    raw, counts = problem.raw_rms(x)
    offsets = {f.marker_id: (float(x[problem.i_floor + 3 * m]), float(x[problem.i_floor + 3 * m + 1]))
               for m, f in enumerate(evidence.floor)}
    return BundleResult(problem.camera(x), names, cov_cam, dict(problem.sigma), raw, counts,
                        offsets, what_if)


def _what_if(jac: scipy.sparse.csr_matrix, cov_cam: Array, prior_rows: Mapping[str, NDArray[np.int64]],
             n_lens: int, scale: float) -> dict[str, Array]:
    """The camera block's covariance had each piece of :data:`WHAT_IF` been exact: a prior's rows
    weighted as exact, or the lens's columns conditioned on (the pose's covariance given the
    intrinsics, which then carry none)."""
    import scipy.sparse
    def with_exact(rows: NDArray[np.int64]) -> Array:
        w = np.ones(jac.shape[0])
        w[rows] = _EXACT
        j = scipy.sparse.diags(w) @ jac
        return _covariance_block((j.T @ j).tocsc(), cov_cam.shape[0]) * scale

    def lens_known(cov: Array) -> Array:
        if n_lens == 0:
            return cov.copy()
        k, p = slice(0, n_lens), slice(n_lens, None)
        out = np.zeros_like(cov)
        gain = np.linalg.lstsq(cov[k, k], cov[k, p], rcond=None)[0]
        out[p, p] = cov[p, p] - cov[p, k] @ gain
        return out

    survey, printed = prior_rows["survey"], prior_rows["print"]
    both = with_exact(np.concatenate([survey, printed]))
    return {"survey": with_exact(survey), "print": with_exact(printed), "lens": lens_known(cov_cam),
            "all": lens_known(both)}



def holds(views: Sequence[BoardView], *, distance_fraction: float = 0.02,
          angle_rad: float = math.radians(2.0)) -> list[list[int]]:
    """The board views grouped by pose: the frames of one held pose (a hand holds a board still
    to about 2 % of its distance and 2 degrees) are one group. Their errors are shared (the same
    corners at the same place, H.264 noise correlated from frame to frame), so a bootstrap must
    draw them together."""
    groups: list[list[int]] = []
    anchors: list[tuple[Array, Array]] = []
    for i, v in enumerate(views):
        rot, t = rodrigues(np.ravel(v.rvec)), np.ravel(v.tvec_mm)
        for members, (rot0, t0) in zip(groups, anchors, strict=True):
            turn = math.acos(max(-1.0, min(1.0, (float(np.trace(rot0.T @ rot)) - 1.0) / 2.0)))
            if np.linalg.norm(t - t0) <= distance_fraction * np.linalg.norm(t0) and turn <= angle_rad:
                members.append(i)
                break
        else:
            groups.append([i])
            anchors.append((rot, t))
    return groups


def bootstrap(evidence: Evidence, fit: BundleResult, *, replicates: int = 30, seed: int = 0) -> list[Camera]:
    """The refined camera again from ``replicates`` resamplings of the evidence: the board's held
    poses and the rests drawn with replacement; the floor markers (the floor frame: a handful, not
    a sample) stay, each surveyed place redrawn within the survey's stated uncertainty.

    A check of the analytic covariance that needs no noise model for the views and rests: the
    spread of the replicates' mapping is what the data's own scatter says, correlated noise and
    all. Each replicate starts from the fit and keeps its weights (one round). A replicate that
    fails to solve is skipped.
    """
    rng = np.random.default_rng(seed)
    groups = holds(evidence.views)
    free = tuple(n for n in fit.parameters if n in INTRINSIC_NAMES)
    cameras: list[Camera] = []
    for _ in range(replicates):
        picked = [g for i in rng.integers(0, len(groups), len(groups)) for g in groups[i]] if groups else []
        rests = [evidence.rests[i] for i in rng.integers(0, len(evidence.rests), len(evidence.rests))]
        ev = replace(evidence, views=tuple(evidence.views[i] for i in picked), rests=tuple(rests),
                     floor=tuple(_redrawn(f, evidence.floor_sigma_mm, rng) for f in evidence.floor))
        try:
            cameras.append(refine(ev, fit.camera, free=free, sigma_px=fit.sigma_px).camera)
        # A resample can leave too few equations, or a singular system; scipy's solver says
        # ValueError when a draw sends the residuals out of range.
        except (NotEnoughDataError, ValueError, np.linalg.LinAlgError):
            continue
    return cameras


def _redrawn(marker: FloorMarkerSeen, sigma_mm: float, rng: np.random.Generator) -> FloorMarkerSeen:
    """The marker's surveyed corners moved as the fit's prior allows: (dx, dy) and a yaw of the
    same size at its corners."""
    xy = marker.corners_mm[:, :2]
    centre = xy.mean(axis=0)
    yaw = rng.normal(0.0, sigma_mm / max(_half_side(marker.corners_mm), 1e-9))
    c, s = math.cos(yaw), math.sin(yaw)
    moved = centre + rng.normal(0.0, sigma_mm, 2) + (xy - centre) @ np.array([[c, s], [-s, c]])
    return replace(marker, corners_mm=np.column_stack([moved, marker.corners_mm[:, 2]]))


def _spread(cameras: Sequence[Camera], reference: Camera, of: Callable[[Camera], Array]) -> Array:
    """RMS over ``cameras`` of how far each moves the points ``of`` computes (N, 2) from the
    reference's; nan without cameras."""
    ref = of(reference)
    if not cameras:
        return np.full(ref.shape[0], np.nan)
    return np.asarray(np.sqrt(np.mean([np.sum((of(c) - ref) ** 2, axis=1) for c in cameras], axis=0)))


def spread_of_displacement_mm(cameras: Sequence[Camera], reference: Camera, from_px: Array, to_px: Array,
                              z_mm: float) -> Array:
    """How far the bootstrap's cameras move the displacement between two mapped pixels (N, 2
    each), RMS: the counterpart of :meth:`BundleResult.displacement_sigma_mm`."""
    return _spread(cameras, reference,
                   lambda c: np.asarray(c.pixels_to_plane(to_px, z_mm) - c.pixels_to_plane(from_px, z_mm)))


def spread_of_mapping_mm(cameras: Sequence[Camera], reference: Camera, pixels: Array, z_mm: float) -> Array:
    """How far the bootstrap's cameras map each pixel (N, 2) from where ``reference`` does, RMS:
    the counterpart of :meth:`BundleResult.mapping_sigma_mm`."""
    return _spread(cameras, reference, lambda c: np.asarray(c.pixels_to_plane(pixels, z_mm)))
