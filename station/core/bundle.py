"""Session self-calibration: one sparse bundle adjustment over all the evidence a session holds. Pure.

The lens from a board clip waved in a hurry can be biased well beyond what its own statistics
say (views of one hold are not independent; a board kept near the image centre says little
about the focal length and the distortion at the edges). A session holds more evidence about
its lens, in the part of the image where the robot drives:

- ChArUco views (the clip's board corners, each view its own board pose);
- the floor markers' corners, on z = 0 at positions the lab surveyed (each marker may sit off
  its surveyed place by the survey's stated uncertainty, a prior in mm);
- the robot marker's corners at every rest: a square of known size on the plane z = h, each
  rest its own pose (x, y, yaw) on that plane.

Two planes of known separation break the ambiguity between the focal length and the camera's
height that one plane leaves: the apparent scale is f / Z on the floor and f / (Z - h) on the
marker's plane. The maths, the unknowns and what each source can and cannot pin down are in
docs/self_calibration.md.

Unknowns: the intrinsics (fx, fy, cx, cy, k1, k2, p1, p2 and, when asked, k3), the camera's
pose in the floor frame, a pose per board view, an offset (dx, dy, dyaw) per floor marker, and a
pose per rest. Each source's pixel noise is estimated from its own residuals (the fit is
repeated with the new weights), so that no source is trusted beyond what it shows. The
covariance of the intrinsics and the camera pose gives the expected mapping error in mm.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.sparse
from numpy.typing import NDArray

from station.core.camera import Camera, Intrinsics, Pose, rodrigues
from station.core.marker import marker_corners_xy, marker_on_plane

Array = NDArray[np.float64]
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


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
    """The robot marker at one rest: its corners (4, 2) px, the median over ``frames`` frames."""

    pixels: Array
    frames: int


@dataclass(frozen=True)
class Evidence:
    """Everything a session saw that bears on its lens and its camera pose."""

    views: Sequence[BoardView] = ()
    floor: Sequence[FloorMarkerSeen] = ()
    rests: Sequence[RestSeen] = ()
    marker_size_mm: float = 0.0          # the robot marker's printed side
    marker_height_mm: float = 0.0        # its plane above the floor
    floor_sigma_mm: float = 0.5          # how far a floor marker may sit from its surveyed place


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

    def std(self, name: str) -> float:
        """The standard deviation of one parameter (px for fx..cy, unitless for k1..k3)."""
        i = self.parameters.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    def mapping_sigma_mm(self, pixels: Array, z_mm: float) -> Array:
        """The expected error (1 sigma, mm) of mapping each pixel (N, 2) onto the plane z = ``z_mm``.

        Linearised: the covariance of the lens and the pose carried through the plane mapping.
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        x0 = _camera_vector(self.camera, self.parameters)
        jac = np.empty((px.shape[0], 2, len(x0)))
        steps = np.maximum(np.abs(x0) * 1e-6, 1e-7)
        for i, h in enumerate(steps):
            up, down = x0.copy(), x0.copy()
            up[i] += h
            down[i] -= h
            a = _vector_camera(up, self.camera, self.parameters).pixels_to_plane(px, z_mm)
            b = _vector_camera(down, self.camera, self.parameters).pixels_to_plane(px, z_mm)
            jac[:, :, i] = (a - b) / (2 * h)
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


def _project(k: Array, rotation: Array, t: Array, points: Array) -> Array:
    """(N, 3) points -> (N, 2) pixels with intrinsics vector ``k`` (all nine)."""
    p = points @ rotation.T + t
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = k
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([fx * xd + cx, fy * yd + cy])


class _Problem:
    """The parameter vector's layout, the residuals and their sparsity."""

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
        self.n_params = self.i_rests + 3 * len(ev.rests)
        self.sigma = {"board": 0.3, "floor": 0.3, "rest": 0.15}
        half = ev.marker_size_mm / 2.0
        self._square = np.array([[half, half], [half, -half], [-half, -half], [-half, half]])
        self._floor_centres = [m.corners_mm[:, :2].mean(axis=0) for m in ev.floor]
        # Half a side (from the diagonal): turns a yaw offset into mm at the corners.
        self._floor_half = [float(np.linalg.norm(m.corners_mm[0, :2] - m.corners_mm[2, :2])) / 2.8284271
                            for m in ev.floor]

    def x0(self) -> Array:
        x = np.zeros(self.n_params)
        x[: self.i_pose] = self.k_all[self.k_index]
        x[self.i_pose: self.i_pose + 3] = self.start.pose.rvec
        x[self.i_pose + 3: self.i_views] = self.start.pose.translation_mm
        for j, v in enumerate(self.ev.views):
            x[self.i_views + 6 * j: self.i_views + 6 * j + 6] = [*np.ravel(v.rvec), *np.ravel(v.tvec_mm)]
        h = self.ev.marker_height_mm
        for r, rest in enumerate(self.ev.rests):
            m = marker_on_plane(self.start, rest.pixels, h)
            x[self.i_rests + 3 * r: self.i_rests + 3 * r + 3] = [*m.center_mm, m.heading_rad]
        return x

    def intrinsics(self, x: Array) -> Array:
        k = self.k_all.copy()
        k[self.k_index] = x[: self.i_pose]
        return k

    def camera(self, x: Array) -> Camera:
        return _vector_camera(x[: self.i_views], self.start, self.free)

    def floor_corners(self, x: Array, m: int) -> Array:
        dx, dy, dyaw = x[self.i_floor + 3 * m: self.i_floor + 3 * m + 3]
        c, s = math.cos(dyaw), math.sin(dyaw)
        centre = self._floor_centres[m]
        rel = self.ev.floor[m].corners_mm[:, :2] - centre
        xy = centre + np.array([dx, dy]) + rel @ np.array([[c, s], [-s, c]])
        return np.column_stack([xy, self.ev.floor[m].corners_mm[:, 2]])

    def rest_corners(self, x: Array, r: int) -> Array:
        cx, cy, yaw = x[self.i_rests + 3 * r: self.i_rests + 3 * r + 3]
        xy = marker_corners_xy(cx, cy, yaw, self.ev.marker_size_mm)
        return np.column_stack([xy, np.full(4, self.ev.marker_height_mm)])

    def residuals(self, x: Array) -> Array:
        k = self.intrinsics(x)
        rc = rodrigues(x[self.i_pose: self.i_pose + 3])
        tc = x[self.i_pose + 3: self.i_views]
        out = []
        sb, sf, sr = self.sigma["board"], self.sigma["floor"], self.sigma["rest"]
        for j, v in enumerate(self.ev.views):
            p = x[self.i_views + 6 * j: self.i_views + 6 * j + 6]
            out.append(((_project(k, rodrigues(p[:3]), p[3:], v.points_mm) - v.pixels) / sb).ravel())
        prior = self.ev.floor_sigma_mm
        for m, f in enumerate(self.ev.floor):
            w = math.sqrt(f.frames)
            out.append(((_project(k, rc, tc, self.floor_corners(x, m)) - f.pixels) * (w / sf)).ravel())
            dx, dy, dyaw = x[self.i_floor + 3 * m: self.i_floor + 3 * m + 3]
            out.append(np.array([dx, dy, dyaw * self._floor_half[m]]) / prior)
        for r, rest in enumerate(self.ev.rests):
            w = math.sqrt(rest.frames)
            out.append(((_project(k, rc, tc, self.rest_corners(x, r)) - rest.pixels) * (w / sr)).ravel())
        return np.concatenate(out) if out else np.zeros(0)

    def sparsity(self) -> scipy.sparse.lil_matrix:
        # Rows: 2 a board corner; 8 a floor marker's corners and 3 its prior; 8 a rest's corners.
        rows = (sum(v.points_mm.shape[0] * 2 for v in self.ev.views) + 11 * len(self.ev.floor)
                + 8 * len(self.ev.rests))
        s = scipy.sparse.lil_matrix((rows, self.n_params), dtype=np.int8)
        row, nk = 0, self.i_pose
        for j, v in enumerate(self.ev.views):
            n = v.points_mm.shape[0] * 2
            s[row: row + n, :nk] = 1
            s[row: row + n, self.i_views + 6 * j: self.i_views + 6 * j + 6] = 1
            row += n
        for m in range(len(self.ev.floor)):
            s[row: row + 8, : self.i_views] = 1
            s[row: row + 8, self.i_floor + 3 * m: self.i_floor + 3 * m + 3] = 1
            s[row + 8: row + 11, self.i_floor + 3 * m: self.i_floor + 3 * m + 3] = 1
            row += 11
        for r in range(len(self.ev.rests)):
            s[row: row + 8, : self.i_views] = 1
            s[row: row + 8, self.i_rests + 3 * r: self.i_rests + 3 * r + 3] = 1
            row += 8
        return s

    def raw_rms(self, x: Array) -> tuple[dict[str, float], dict[str, int]]:
        """Each source's unweighted residual RMS (px, per frame-median corner) and corner count."""
        k = self.intrinsics(x)
        rc = rodrigues(x[self.i_pose: self.i_pose + 3])
        tc = x[self.i_pose + 3: self.i_views]
        res: dict[str, list[Array]] = {"board": [], "floor": [], "rest": []}
        for j, v in enumerate(self.ev.views):
            p = x[self.i_views + 6 * j: self.i_views + 6 * j + 6]
            res["board"].append(_project(k, rodrigues(p[:3]), p[3:], v.points_mm) - v.pixels)
        for m, f in enumerate(self.ev.floor):
            res["floor"].append((_project(k, rc, tc, self.floor_corners(x, m)) - f.pixels)
                                * math.sqrt(f.frames))
        for r, rest in enumerate(self.ev.rests):
            res["rest"].append((_project(k, rc, tc, self.rest_corners(x, r)) - rest.pixels)
                               * math.sqrt(rest.frames))
        rms, n = {}, {}
        for name, parts in res.items():
            if parts:
                d = np.concatenate(parts).ravel()
                rms[name] = float(np.sqrt(np.mean(d * d)))
                n[name] = d.size // 2
        return rms, n


def _column_groups(sparsity: scipy.sparse.csc_matrix) -> list[list[int]]:
    """Columns that share no residual row, perturbed together (board views, rests, markers)."""
    groups: list[tuple[list[int], set[int]]] = []
    for col in range(sparsity.shape[1]):
        rows = set(sparsity.indices[sparsity.indptr[col]: sparsity.indptr[col + 1]].tolist())
        for members, used in groups:
            if not used & rows:
                members.append(col)
                used |= rows
                break
        else:
            groups.append(([col], rows))
    return [members for members, _ in groups]


def _jacobian(fun: Callable[[Array], Array], x: Array, groups: list[list[int]],
              sparsity: scipy.sparse.lil_matrix) -> Array:
    """Central differences, one pair of evaluations per column group; dense, since the problem is
    small enough (a few hundred unknowns) for the exact trust-region solve that converges fast."""
    mask = sparsity.toarray().astype(bool)
    jac = np.zeros(mask.shape)
    for cols in groups:
        h = 1e-6 * np.maximum(np.abs(x[cols]), 1.0)
        up, down = x.copy(), x.copy()
        up[cols] += h
        down[cols] -= h
        diff = fun(up) - fun(down)
        for c, hc in zip(cols, h, strict=True):
            rows = mask[:, c]
            jac[rows, c] = diff[rows] / (2 * hc)
    return jac


def refine(evidence: Evidence, start: Camera, *, free: tuple[str, ...] = INTRINSIC_NAMES[:8],
           rounds: int = 3) -> BundleResult:
    """Refine the lens and the camera pose from ``evidence``, starting from ``start``.

    ``free``: the intrinsics to refine (default all but k3, which the evidence of one session
    rarely pins down). The fit is repeated ``rounds`` times, each time with every source weighted
    by the pixel noise its residuals showed in the round before. Raises ValueError when the
    evidence cannot determine the free parameters (fewer equations than unknowns).
    """
    if evidence.rests and evidence.marker_size_mm <= 0:
        raise ValueError("rests need the robot marker's size")
    problem = _Problem(evidence, start, tuple(n for n in INTRINSIC_NAMES if n in free))
    sparsity = problem.sparsity()
    if sparsity.shape[0] < problem.n_params:
        raise ValueError(f"{sparsity.shape[0]} equations for {problem.n_params} unknowns")
    x = problem.x0()
    sol = None
    groups = _column_groups(sparsity.tocsc())
    for _ in range(max(1, rounds)):
        sol = scipy.optimize.least_squares(
            problem.residuals, x, jac=lambda v: _jacobian(problem.residuals, v, groups, sparsity),
            method="trf", tr_solver="exact", x_scale="jac", xtol=1e-10, ftol=1e-10, max_nfev=100)
        x = sol.x
        raw, _ = problem.raw_rms(x)
        # Degrees of freedom are shared; the residual RMS is close enough to each source's noise,
        # with a floor so that a source that fits (nearly) exactly does not take all the weight.
        problem.sigma = {k: max(v, 0.02) for k, v in raw.items()} | {
            k: problem.sigma[k] for k in problem.sigma if k not in raw}
    assert sol is not None
    jac = np.asarray(sol.jac)
    jtj = jac.T @ jac
    dof = max(jac.shape[0] - jac.shape[1], 1)
    scale = float(np.sum(sol.fun**2)) / dof
    cov_all = np.linalg.pinv(jtj) * max(scale, 1.0)
    n_cam = problem.i_views
    names = (*problem.free, "rx", "ry", "rz", "tx_mm", "ty_mm", "tz_mm")
    raw, counts = problem.raw_rms(x)
    offsets = {f.marker_id: (float(x[problem.i_floor + 3 * m]), float(x[problem.i_floor + 3 * m + 1]))
               for m, f in enumerate(evidence.floor)}
    return BundleResult(problem.camera(x), names, cov_all[:n_cam, :n_cam], dict(problem.sigma), raw, counts,
                        offsets)

