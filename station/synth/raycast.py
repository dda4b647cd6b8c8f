"""Draw frames by casting every sub-pixel ray of an exact OpenCV lens model into the scene.

The scene is the textured floor with its marker sheets, the robot as a box whose top plate
carries the marker (side walls drawn), an operator's hand and arm during carry-back, and, for
the calibration clip, a ChArUco board held in the air. Each pixel averages ``s x s`` rays
(box-filter anti-aliasing), so edges land where the geometry puts them, to a small fraction of
a pixel: that is what makes the rendered ground truth exact. While something moves during the
exposure, each of a pixel's rays samples an instant of its own (:func:`time_slices`), so motion
blur costs no more casting than a still frame.

Luminance is linear, 0 (ink) to 1 (white paper); :mod:`station.synth.imaging` turns it into
8-bit frames.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera
from station.core.targets import CharucoSpec
from station.synth.scene import FloorSpec, RobotSpec
from station.synth.timeline import RobotState
from station.vision.targets import charuco_board, get_dictionary, marker_cells

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

INK = 0.05
PAPER = 0.88
WALL_LEVELS = (0.30, 0.36)   # robot side walls facing x / y
HAND_TOP, HAND_SIDE = 0.63, 0.50


class RayGrid:
    """Sub-pixel ray directions of a camera, computed once (the camera never moves).

    Each pixel casts ``n = s * s`` rays placed as a random Latin hypercube ("n-rooks"): every
    ray has its own column and row among n, so an edge's coverage is resolved to 1/n of a
    pixel rather than 1/s, and the residual quantisation differs from pixel to pixel and
    averages out along an edge. A regular s x s grid biases axis-aligned edges by up to
    1/(2s) pixel, which is more than the accuracy this renderer must certify.
    """

    def __init__(self, camera: Camera, supersample: int, *, seed: int = 0) -> None:
        self.camera = camera
        self.s = supersample
        self.seed = seed
        n = supersample * supersample
        w, h = camera.intrinsics.width_px, camera.intrinsics.height_px
        rng = np.random.default_rng(seed)
        self.origin = camera.pose.center_mm
        dirs = np.empty((h, w, n, 3), dtype=np.float32)
        us = np.arange(w, dtype=np.float64)
        ranks = np.arange(n, dtype=np.float64)
        for row in range(h):  # row by row keeps the float64 temporaries small
            perm = np.argsort(rng.random((w, n)), axis=1).astype(np.float64)
            du = (ranks[None, :] + rng.random((w, n))) / n - 0.5
            dv = (perm + rng.random((w, n))) / n - 0.5
            px = np.stack([us[:, None] + du, row + dv], axis=-1).reshape(-1, 2)
            _, d = camera.rays(px)
            dirs[row] = d.reshape(w, n, 3)
        self.dirs = dirs

    @property
    def shape(self) -> tuple[int, int]:
        return self.dirs.shape[0], self.dirs.shape[1]


# A grid is seconds of work at 720p and the camera is the same from scene to scene: a test run
# or a bench renders many scenes in one process. Kept read-only, since they are shared.
_KEEP = 4
T = TypeVar("T")
_grids: OrderedDict[tuple[object, ...], RayGrid] = OrderedDict()
_backgrounds: OrderedDict[tuple[object, ...], Background] = OrderedDict()


def _grid_key(camera: Camera, supersample: int, seed: int) -> tuple[object, ...]:
    pose = camera.pose
    return (camera.intrinsics, pose.rotation.tobytes(), pose.translation_mm.tobytes(), supersample, seed)


def _kept(cache: OrderedDict[Any, T], key: Any, make: Callable[[], T]) -> T:
    """``cache[key]``, made by ``make`` the first time; the last ``_KEEP`` used are kept."""
    value = cache.get(key)
    if value is None:
        value = cache[key] = make()
    cache.move_to_end(key)
    while len(cache) > _KEEP:
        cache.popitem(last=False)
    return value


def ray_grid(camera: Camera, supersample: int, *, seed: int = 0) -> RayGrid:
    """``RayGrid(camera, supersample, seed=seed)``, made once per process (the last few kept)."""
    def make() -> RayGrid:
        grid = RayGrid(camera, supersample, seed=seed)
        grid.dirs.flags.writeable = False
        return grid

    return _kept(_grids, _grid_key(camera, supersample, seed), make)


def background(grid: RayGrid, floor: FloorSpec) -> Background:
    """``Background(grid, floor)``, made once per process for a grid from :func:`ray_grid`."""
    def make() -> Background:
        bg = Background(grid, floor)
        bg.sub.flags.writeable = False
        bg.mean.flags.writeable = False
        return bg

    return _kept(_backgrounds, (*_grid_key(grid.camera, grid.s, grid.seed), floor), make)


H = TypeVar("H", bound=object)


def time_slices(instants: Sequence[H], rays: int) -> list[tuple[H, slice, float]]:
    """Which of a pixel's ``rays`` sample which sub-exposure instant, and its weight in the
    pixel: (instant, its rays, weight).

    A still scene (every instant the same) is cast once with every ray. A moving one gives each
    ray an instant of its own, in turn (rays 0, k, 2k, ... the first of k instants), as a
    distribution ray tracer samples time with its rays: the pixel still averages over space and
    over the exposure, from the same n rays rather than n per instant, k times less casting. The
    rays of a pixel are its columns in order (RayGrid), so each instant's share spans the pixel.
    Where the rays do not divide among the instants evenly, each distinct instant is cast with
    every ray, weighted by how often it occurs."""
    distinct = list(dict.fromkeys(instants))
    k = len(instants)
    if len(distinct) == 1:
        return [(distinct[0], slice(None), 1.0)]
    if rays % k:
        return [(at, slice(None), instants.count(at) / k) for at in distinct]
    return [(at, slice(i, None, k), 1.0) for i, at in enumerate(instants)]


def _rotated(dirs: F32, m: F32) -> F32:
    """``dirs @ m`` for a window of the grid's rays: one matrix product per image row rather than
    numpy's one per pixel, a third of the time, and the same BLAS kernel, so bit for bit the same."""
    rows = dirs.reshape(dirs.shape[0], -1, 3)   # a view: each row's rays are contiguous
    out: F32 = (rows @ m).reshape(dirs.shape)
    return out


def _marker_lookup(cells: NDArray[np.bool_], u: F64, v: F64) -> F64:
    """Cell luminance at marker coordinates u (columns), v (rows) in cell units; NaN outside."""
    n = cells.shape[0]
    inside = (u >= 0) & (u < n) & (v >= 0) & (v < n)
    iu = np.clip(u.astype(np.int64), 0, n - 1)
    iv = np.clip(v.astype(np.int64), 0, n - 1)
    lum = np.where(cells[iv, iu], PAPER, INK)
    return np.where(inside, lum, np.nan)


def floor_luminance(x_mm: F64, y_mm: F64, floor: FloorSpec) -> F64:
    """The floor: a low-contrast concrete-like texture, and white sheets carrying markers."""
    lum = 0.45 + 0.035 * np.sin(x_mm / 97.0 + 0.3 * np.sin(y_mm / 211.0))
    lum += 0.03 * np.sin(y_mm / 61.0 + x_mm / 173.0) + 0.02 * np.sin((x_mm - 2.1 * y_mm) / 33.0)
    half = floor.marker_size_mm / 2.0
    sheet = half + floor.sheet_margin_mm
    for m in floor.markers:
        c, s = np.cos(np.radians(m.yaw_deg)), np.sin(np.radians(m.yaw_deg))
        dx, dy = x_mm - (m.x_mm + m.bump_mm[0]), y_mm - (m.y_mm + m.bump_mm[1])
        fwd, left = c * dx + s * dy, -s * dx + c * dy  # marker frame: up = +x rotated by yaw
        on_sheet = (np.abs(fwd) <= sheet) & (np.abs(left) <= sheet)
        if not np.any(on_sheet):
            continue
        cells = marker_cells(floor.marker_dictionary, m.id)
        n = cells.shape[0]
        mk = _marker_lookup(cells, (half - left) / (2 * half) * n, (half - fwd) / (2 * half) * n)
        lum = np.where(on_sheet, np.where(np.isnan(mk), PAPER, mk), lum)
    return lum


class Background:
    """The static floor at every sub-pixel ray, and its pixel average."""

    def __init__(self, grid: RayGrid, floor: FloorSpec) -> None:
        h, w = grid.shape
        self.floor = floor
        self.sub = np.empty((h, w, grid.s * grid.s), dtype=np.float32)
        o = grid.origin
        for row in range(h):
            d = grid.dirs[row].astype(np.float64)
            t = -o[2] / d[..., 2]
            # On a floor with relief, the ray meets it where its height is the floor's there: a
            # few fixed-point steps (a slope of a few mm per metre converges at once).
            for _ in range(4 if floor.bumps else 0):
                t = (floor.height_mm(o[0] + t * d[..., 0], o[1] + t * d[..., 1]) - o[2]) / d[..., 2]
            self.sub[row] = floor_luminance(o[0] + t * d[..., 0], o[1] + t * d[..., 1], floor)
        self.mean = self.sub.mean(axis=2)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the robot frame, and its luminance."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    kind: str  # "robot" or "hand"


def robot_boxes(robot: RobotSpec, state: RobotState, *, grip_forward_mm: float) -> list[Box]:
    """The robot body and, while the operator handles it, the hand and the arm."""
    half_l, half_w = robot.body_length_mm / 2.0, robot.body_width_mm / 2.0
    cf, top = robot.body_center_forward_mm, state.lift_mm + robot.height_mm
    boxes = [Box((cf - half_l, -half_w, state.lift_mm), (cf + half_l, half_w, top), "robot")]
    if state.cover >= 0:
        # A card held just above one marker and its quiet zone (a hand, a cable, a shadow's edge).
        m = robot.markers()[state.cover]
        half = m.size_mm / 2.0 + robot.quiet_zone_mm + 5.0
        boxes.append(Box((m.forward_mm - half, m.left_mm - half, top + 15.0),
                         (m.forward_mm + half, m.left_mm + half, top + 18.0), "hand"))
    if state.hand > 0.0:
        # The hand comes in from behind the robot: fully out of view at hand == 0.
        back = (1.0 - state.hand) * 900.0
        g = grip_forward_mm - back
        boxes.append(Box((g - 60.0, -55.0, top + 12.0), (g + 60.0, 55.0, top + 55.0), "hand"))
        boxes.append(Box((g - 700.0, -45.0, top + 40.0), (g - 50.0, 45.0, top + 110.0), "hand"))
    return boxes


def _box_corners(box: Box) -> F64:
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.where(idx == 0, lo, hi)


def _roi(camera: Camera, world_pts: F64, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    px = camera.project(world_pts)
    if np.any(~np.isfinite(px)):
        return 0, shape[0], 0, shape[1]
    u0, v0 = np.floor(px.min(axis=0)).astype(int) - 2
    u1, v1 = np.ceil(px.max(axis=0)).astype(int) + 3
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, shape[1]), min(v1, shape[0])
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


class RobotPainter:
    """Paints the robots (and the operators' hands) over the background, with motion blur. Several
    robots share one depth test, so one passing close to another hides it where it should."""

    def __init__(self, grid: RayGrid, background: Background, robots: Sequence[RobotSpec],
                 *, grip_forward_mm: float) -> None:
        self.grid, self.bg, self.robots = grid, background, list(robots)
        self.grip = grip_forward_mm
        for r in self.robots:
            get_dictionary(r.marker_dictionary)
        self.markers = [[(m, marker_cells(r.marker_dictionary, m.id)) for m in r.markers()]
                        for r in self.robots]

    def _frame(self, state: RobotState) -> tuple[F64, F64]:
        """The robot's frame: (its rotation to the world's, its origin: the axle midpoint on the
        floor). On a floor with relief the robot stands on it and leans with its slope."""
        c, s = np.cos(state.heading_rad), np.sin(state.heading_rad)
        floor = self.bg.floor
        if not floor.bumps:
            flat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            return flat, np.array([state.x_mm, state.y_mm, 0.0])
        gx, gy = floor.slope(state.x_mm, state.y_mm)
        up = np.array([-gx, -gy, 1.0]) / math.sqrt(1.0 + gx * gx + gy * gy)
        fwd = np.array([c, s, gx * c + gy * s])
        fwd -= (fwd @ up) * up
        fwd /= np.linalg.norm(fwd)
        rotation = np.column_stack([fwd, np.cross(up, fwd), up])
        return rotation, np.array([state.x_mm, state.y_mm, float(floor.height_mm(state.x_mm, state.y_mm))])

    def _to_world(self, state: RobotState, pts: F64) -> F64:
        rotation, origin = self._frame(state)
        out: F64 = pts @ rotation.T + origin
        return out

    def roi(self, states: Sequence[Sequence[RobotState]]) -> tuple[int, int, int, int] | None:
        """The image window holding every robot at every instant: ``states[robot][instant]``."""
        pts = [self._to_world(st, _box_corners(b)) for robot, at in zip(self.robots, states, strict=True)
               for st in at for b in robot_boxes(robot, st, grip_forward_mm=self.grip)]
        return _roi(self.grid.camera, np.concatenate(pts), self.grid.shape)

    def paint(self, frame: F32, states: Sequence[Sequence[RobotState]]) -> None:
        """Average the scene over the sub-exposure instants inside their ROI: ``states[robot]``
        holds each robot's states at the same instants."""
        roi = self.roi(states)
        if roi is None:
            return
        v0, v1, u0, u1 = roi
        instants = list(zip(*states, strict=True))   # one tuple of robot states per instant
        lum = np.zeros(self.bg.sub[v0:v1, u0:u1].shape, dtype=np.float32)
        for at, rays, weight in time_slices(instants, self.grid.s * self.grid.s):
            lum[..., rays] += self._shade(at, roi, rays) * np.float32(weight)
        frame[v0:v1, u0:u1] = lum.mean(axis=2)

    def _shade(self, at: Sequence[RobotState], roi: tuple[int, int, int, int], rays: slice) -> F32:
        v0, v1, u0, u1 = roi
        lum = self.bg.sub[v0:v1, u0:u1, rays].copy()
        best_t = np.full(lum.shape, np.inf, dtype=np.float32)
        for index, (robot, st) in enumerate(zip(self.robots, at, strict=True)):
            for box in robot_boxes(robot, st, grip_forward_mm=self.grip):
                self._cast(box, index, st, roi, rays, lum, best_t)
        return lum

    def _cast(self, box: Box, index: int, st: RobotState, roi: tuple[int, int, int, int], rays: slice,
              lum: F32, best_t: F32) -> None:
        """Shade where one box of robot ``index`` is the nearest surface yet (``best_t``)."""
        v0, v1, u0, u1 = roi
        rotation, origin = self._frame(st)
        rot_t = rotation.T   # world -> robot
        o = (rot_t @ (self.grid.origin - origin)).astype(np.float32)
        # Each box is cast only inside its own projected outline: the arm is long.
        box_roi = _roi(self.grid.camera, self._to_world(st, _box_corners(box)), self.grid.shape)
        if box_roi is None:
            return
        bv0, bv1 = max(box_roi[0], v0), min(box_roi[1], v1)
        bu0, bu1 = max(box_roi[2], u0), min(box_roi[3], u1)
        if bv0 >= bv1 or bu0 >= bu1:
            return
        win = (slice(bv0 - v0, bv1 - v0), slice(bu0 - u0, bu1 - u0))
        d = _rotated(self.grid.dirs[bv0:bv1, bu0:bu1, rays], rot_t.T.astype(np.float32))
        # Slab test, one axis at a time (reductions over a length-3 axis are slow in numpy).
        t_near = np.full(d.shape[:-1], -np.inf, dtype=np.float32)
        t_far = np.full(d.shape[:-1], np.inf, dtype=np.float32)
        axis = np.zeros(d.shape[:-1], dtype=np.int8)
        for k in range(3):
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.float32(1.0) / d[..., k]
                t1 = (np.float32(box.lo[k]) - o[k]) * inv
                t2 = (np.float32(box.hi[k]) - o[k]) * inv
            lo_t, hi_t = np.minimum(t1, t2), np.maximum(t1, t2)
            axis[lo_t > t_near] = k
            np.maximum(t_near, lo_t, out=t_near)
            np.minimum(t_far, hi_t, out=t_far)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < best_t[win])
        if not np.any(hit):
            return
        best_t[win] = np.where(hit, t_near, best_t[win])
        if box.kind == "hand":
            shade = np.where(axis == 2, HAND_TOP, HAND_SIDE)
        else:
            shade = np.where(axis == 0, WALL_LEVELS[0], WALL_LEVELS[1])
            # Plate coordinates in float64: they carry the sub-pixel geometry. Only the rays that
            # meet the top are traced onto it (the box's window holds many more).
            top = hit & (axis == 2)
            t_top = t_near[top].astype(np.float64)[:, None]
            p = o.astype(np.float64) + t_top * d[top]
            shade[top] = self._plate(index, p[:, 0], p[:, 1])
        lum[win] = np.where(hit, shade, lum[win])

    def _plate(self, index: int, fwd: F64, left: F64) -> F64:
        r = self.robots[index]
        out = np.full(fwd.shape, r.plate_level)
        for m, cells in self.markers[index]:
            yaw = np.radians(m.yaw_deg)
            dx, dy = fwd - m.forward_mm, left - m.left_mm
            mf = np.cos(yaw) * dx + np.sin(yaw) * dy
            ml = -np.sin(yaw) * dx + np.cos(yaw) * dy
            half = m.size_mm / 2.0
            n = cells.shape[0]
            mk = _marker_lookup(cells, (half - ml) / (2 * half) * n, (half - mf) / (2 * half) * n)
            quiet = half + r.quiet_zone_mm
            in_quiet = (np.abs(mf) <= quiet) & (np.abs(ml) <= quiet)
            out = np.where(np.isnan(mk), np.where(in_quiet, PAPER, out), mk)
        return out


class BoardPainter:
    """A ChArUco board held in the air: a textured plane with a white paper margin."""

    def __init__(self, grid: RayGrid, background: Background, spec: CharucoSpec) -> None:
        self.grid, self.bg, self.spec = grid, background, spec
        board = charuco_board(spec)
        sq = spec.square_mm
        self.square_marker = -np.ones((spec.squares_y, spec.squares_x), dtype=np.int64)
        ids = np.asarray(board.getIds()).ravel()
        self.cells = np.stack([marker_cells(spec.dictionary, int(i)) for i in ids])  # (K, n, n)
        origins, ax_u, ax_v = [], [], []
        for k, corners in enumerate(board.getObjPoints()):
            c = np.asarray(corners, dtype=np.float64).reshape(4, 3)[:, :2]
            centre = c.mean(axis=0)
            self.square_marker[int(centre[1] // sq), int(centre[0] // sq)] = k
            ex, ey = c[1] - c[0], c[3] - c[0]
            origins.append(c[0])
            ax_u.append(ex / (ex @ ex))
            ax_v.append(ey / (ey @ ey))
        self.origins, self.ax_u, self.ax_v = np.array(origins), np.array(ax_u), np.array(ax_v)

    def texture(self, bx: F64, by: F64) -> F64:
        """Luminance at board coordinates (mm, OpenCV's board frame); NaN off the paper."""
        spec, m = self.spec, self.spec.margin_mm
        w, h = spec.size_mm
        on_paper = (bx >= -m) & (bx <= w + m) & (by >= -m) & (by <= h + m)
        out = np.full(bx.shape, np.nan)
        # Only the rays on the paper are looked up: the board's window holds many more.
        out[on_paper] = self._paper(bx[on_paper], by[on_paper])
        return out

    def _paper(self, bx: F64, by: F64) -> F64:
        """Luminance at board coordinates on the paper (1-D arrays)."""
        spec, sq = self.spec, self.spec.square_mm
        w, h = spec.size_mm
        i = np.clip((bx // sq).astype(np.int64), 0, spec.squares_x - 1)
        j = np.clip((by // sq).astype(np.int64), 0, spec.squares_y - 1)
        in_squares = (bx >= 0) & (bx < w) & (by >= 0) & (by < h)
        k = np.where(in_squares, self.square_marker[j, i], -2)
        lum = np.where(k == -1, INK, PAPER)
        # Every ray in a white square reads its own marker's cells, all markers at once.
        sel = k >= 0
        ks = k[sel]
        n = self.cells.shape[1]
        px, py = bx[sel] - self.origins[ks, 0], by[sel] - self.origins[ks, 1]
        u = (px * self.ax_u[ks, 0] + py * self.ax_u[ks, 1]) * n
        v = (px * self.ax_v[ks, 0] + py * self.ax_v[ks, 1]) * n
        inside = (u >= 0) & (u < n) & (v >= 0) & (v < n)
        iu = np.clip(u.astype(np.int64), 0, n - 1)
        iv = np.clip(v.astype(np.int64), 0, n - 1)
        lum[sel] = np.where(inside & ~self.cells[ks, iv, iu], INK, PAPER)
        return lum

    def paint(self, frame: F32, poses: list[tuple[F64, F64]]) -> None:
        """``poses``: (R, t) board -> floor for each sub-exposure instant."""
        spec, m = self.spec, self.spec.margin_mm
        w, h = spec.size_mm
        outline = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], float)
        pts = np.concatenate([outline @ r.T + t for r, t in poses])
        roi = _roi(self.grid.camera, pts, self.grid.shape)
        if roi is None:
            return
        v0, v1, u0, u1 = roi
        out = np.zeros(self.bg.sub[v0:v1, u0:u1].shape, dtype=np.float32)
        keys = [r.tobytes() + t.tobytes() for r, t in poses]   # arrays are not hashable: their bytes are
        by_key = dict(zip(keys, poses, strict=True))
        for key, rays, weight in time_slices(keys, self.grid.s * self.grid.s):
            r, t = by_key[key]
            d = self.grid.dirs[v0:v1, u0:u1, rays]
            sub = self.bg.sub[v0:v1, u0:u1, rays]
            o_b = r.T @ (self.grid.origin - t)          # camera centre in the board frame
            d_b = _rotated(d, r.astype(np.float32))      # directions in the board frame
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.float32(-o_b[2]) / d_b[..., 2]
            front = s > 0
            bx = np.where(front, o_b[0] + s * d_b[..., 0], -1e9).astype(np.float64)
            by = np.where(front, o_b[1] + s * d_b[..., 1], -1e9).astype(np.float64)
            lum = self.texture(bx, by)
            out[..., rays] += np.where(np.isnan(lum), sub, lum) * np.float32(weight)
        frame[v0:v1, u0:u1] = out.mean(axis=2)
