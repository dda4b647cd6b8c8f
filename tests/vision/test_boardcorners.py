"""Board corners from the black squares' edges, against rendered truth and real photos."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from station.core.camera import Camera, Intrinsics, rotation_to_rvec
from station.core.targets import CharucoSpec
from station.io.targetfile import load_board
from station.synth.imaging import Sensor
from station.synth.raycast import BoardPainter, background, ray_grid
from station.synth.render import board_keyframes, resolve_board, true_camera
from station.synth.scene import SceneSpec
from station.vision.boardcorners import SquareLayout, refine_board_corners, square_layout
from station.vision.lens import CharucoFinder
from station.vision.refine import refine_marker_corners
from station.vision.targets import charuco_board

Views = list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _rendered_views(count: int) -> tuple[Camera, CharucoSpec, Views]:
    """``count`` held board poses of the default scene's clip, rendered with its noise and blur:
    (image, OpenCV's ids, OpenCV's corners, true corners of those ids, (rvec, tvec) per view)."""
    spec = SceneSpec()
    cam = true_camera(spec)
    board = load_board(resolve_board(spec.calibration_clip.board, None))
    grid = ray_grid(cam, 2, seed=1)
    floor = background(grid, spec.floor)
    painter = BoardPainter(grid, floor, board)
    sensor = Sensor(spec.imaging, grid.shape, seed=3)
    finder = CharucoFinder(board)
    pts = board.corner_points_mm()
    rc, tc = cam.pose.rotation, cam.pose.translation_mm
    views = []
    for r, t in board_keyframes(spec, cam, board)[8:8 + count]:   # past those half off the image
        lum = floor.mean.copy()
        painter.paint(lum, [(r, t)])
        img = sensor.expose(lum, 0.0)
        v = finder.find(img, "view")
        if v is None:
            continue
        truth = cam.project(pts[v.ids] @ r.T + t)
        pose = np.concatenate([rotation_to_rvec(rc @ r), rc @ t + tc])
        views.append((img, v.ids, v.corners_px, truth, pose))
    return cam, board, views


def test_squares_put_the_corners_nearer_the_truth_than_opencv() -> None:
    cam, board, views = _rendered_views(8)
    assert len(views) >= 6
    layout = square_layout(board)
    opencv, squares, kept, total = [], [], 0, 0
    for img, ids, corners, truth, pose in views:
        got_ids, got = refine_board_corners(img, ids, cam.intrinsics, pose[:3], pose[3:], layout)
        assert list(got_ids) == [i for i in ids if i in set(got_ids)]   # a subsequence of ids
        kept += got_ids.size
        total += ids.size
        opencv.append(corners - truth)
        squares.append(got - truth[np.isin(ids, got_ids)])
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in
           (("opencv", opencv), ("squares", squares))}
    assert kept >= 0.8 * total
    assert rms["squares"] < 0.05, rms
    assert rms["squares"] < 0.6 * rms["opencv"], rms


def test_black_squares_that_look_smaller_cancel_in_the_two_squares_mean() -> None:
    # A gamma on the blurred image moves every edge's mid-level crossing toward the dark side:
    # the black squares look smaller. Each square's own corners are then off; the pair's mean not.
    cam, board, views = _rendered_views(3)
    layout = square_layout(board)
    middle = len(layout.corners_mm) // 2
    errors = []
    for img, ids, _, truth, pose in views:
        bloomed = (255.0 * (img / 255.0) ** 0.5).astype(np.uint8)
        got_ids, got = refine_board_corners(bloomed, ids, cam.intrinsics, pose[:3], pose[3:], layout)
        assert got_ids.size >= 0.8 * ids.size
        errors.append(got - truth[np.isin(ids, got_ids)])
        k = cam.intrinsics
        true_square = cv2.projectPoints(layout.corners_mm[middle], pose[:3], pose[3:], k.matrix,
                                        k.dist_array)[0].reshape(4, 2)
        one = refine_marker_corners(bloomed, true_square, cam.intrinsics, quiet_zone_sides=0.1, passes=2)
        assert one is not None
        centre = true_square.mean(axis=0)
        inward = np.linalg.norm(one - centre, axis=1) - np.linalg.norm(true_square - centre, axis=1)
        assert np.all(inward < -0.1), inward   # one square alone: visibly smaller than it is
    rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    assert rms < 0.06, rms


def test_the_layout_follows_opencvs_pattern() -> None:
    for legacy in (False, True):
        spec = CharucoSpec(5, 6, 30.0, 22.0, "DICT_4X4_50", legacy_pattern=legacy)
        layout = square_layout(spec)
        img = charuco_board(spec).generateImage((500, 600), marginSize=0)
        assert len(layout.corners_mm) == 15
        for square in layout.corners_mm:
            x, y = square.mean(axis=0)[:2] / 30.0 * 100.0
            # A black square is black everywhere; a white one holds a marker with a white margin.
            assert img[int(y), int(x)] < 128 and img[int(y - 45), int(x - 45)] < 128
        # Every inner corner is the corner of exactly two black squares.
        counts = np.bincount(layout.corner_ids[layout.corner_ids >= 0], minlength=spec.n_corners)
        assert np.all(counts == 2)


def _chessboard_layout(cols: int, rows: int, square_mm: float, first_black: bool) -> SquareLayout:
    """A plain chessboard's black squares (every square beside them white paper)."""
    index = {(c, r): r * cols + c for r in range(rows) for c in range(cols)}
    corners, ids = [], []
    for j in range(-1, rows):
        for i in range(-1, cols):
            if ((i + j) % 2 == 0) != first_black:
                continue
            grid = ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1))
            corners.append([(a * square_mm, b * square_mm, 0.0) for a, b in grid])
            ids.append([index.get(g, -1) for g in grid])
    return SquareLayout(np.array(corners), np.array(ids), square_mm, square_mm, cols * rows)


def test_real_phone_photos_of_a_chessboard_are_fitted_twice_as_closely(real_data: Path) -> None:
    # 17 phone photos (swatbotics/apriltag): the same lens model fits the squares' corners with
    # half the reprojection error of cornerSubPix's, and the focal length stays where it was.
    files = sorted((real_data / "swatbotics_calibration").glob("IMG_*.JPG"))
    if not files:
        pytest.skip("swatbotics photos absent")
    cols, rows, sq = 7, 5, 30.0
    obj = np.array([[c * sq, r * sq, 0.0] for r in range(rows) for c in range(cols)], np.float32)
    grays, found = [], []
    for f in files:
        g = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (cols, rows))
        if ok:
            stop = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
            c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), stop)
            grays.append(g)
            found.append(c.reshape(-1, 2))
    assert len(found) >= 15
    size = grays[0].shape[::-1]
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(found), found, size, None, None)
    lens = Intrinsics(size[0], size[1], k[0, 0], k[1, 1], k[0, 2], k[1, 2], tuple(np.ravel(dist)[:5]))
    objs, pixels = [], []
    for g, r, t in zip(grays, rvecs, tvecs, strict=True):
        centre, _ = cv2.projectPoints(np.array([[sq / 2, sq / 2, 0.0]]), r, t, k, dist)
        x, y = centre.ravel().astype(int)
        layout = _chessboard_layout(cols, rows, sq, first_black=bool(g[y, x] < 128))
        ids, corners = refine_board_corners(g, np.arange(cols * rows), lens, r.ravel(), t.ravel(), layout)
        objs.append(obj[ids])
        pixels.append(corners.astype(np.float32))
    assert sum(len(p) for p in pixels) >= 0.9 * cols * rows * len(found)
    rms_squares, k2, *_ = cv2.calibrateCamera(objs, pixels, size, None, None)
    assert rms_squares < 0.6 * rms, (rms, rms_squares)
    assert k2[0, 0] == pytest.approx(k[0, 0], rel=0.01)
