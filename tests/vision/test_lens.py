from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import true_camera

from station.cli.text import lens_lines
from station.core.targets import CharucoSpec
from station.errors import CalibrationError
from station.io.frames import iter_source
from station.synth.render import RenderedScene
from station.vision.lens import CharucoFinder, LensCalibration, calibrate_from_frames

TUTORIAL_BOARD = CharucoSpec(5, 7, 40.0, 20.0, "DICT_6X6_250")


def _tutorial_images(real: Path, names: list[str]) -> list[tuple[str, np.ndarray]]:
    folder = real / "opencv_contrib_aruco" / "images"
    return [(n, cv2.imread(str(folder / n), cv2.IMREAD_GRAYSCALE)) for n in names]


def test_rendered_clip_recovers_the_true_lens(scene: RenderedScene,
                                              scene_lens: tuple[LensCalibration, Path]) -> None:
    cal, camera_file = scene_lens
    k, t = cal.intrinsics, true_camera(scene.out_dir).intrinsics
    assert k.fx == pytest.approx(t.fx, rel=5e-3)
    assert k.fy == pytest.approx(t.fy, rel=5e-3)
    assert abs(k.cx - t.cx) < 3.0 and abs(k.cy - t.cy) < 3.0
    assert k.dist[0] == pytest.approx(t.dist[0], abs=0.02)
    assert cal.rms_px < 0.5
    # It chose views rather than taking every frame.
    assert len(cal.views) < cal.candidates
    # Their corners were located again from the squares' edges, which the lens fits more closely.
    assert cal.square_corners >= 0.8 * sum(v.corners for v in cal.views)
    # (0.68 and 0.73 of the detector's on two draws of the render's noise)
    assert cal.rms_px < 0.8 * cal.detector_rms_px
    assert any("black squares' edges" in line for line in lens_lines(cal))
    assert camera_file.read_text().count("per_view_rms_px") == 1


def test_real_tutorial_photos_land_near_the_reference(real_data: Path) -> None:
    # The reference is OpenCV's own calibration of these four photos from its saddle-point
    # corners, so it is compared with the station's on those corners. Four photos do not pin this
    # lens (fx goes from 326 to 660 px as k2 and k3 are freed or held, on either corners; with
    # all five free, k3 is +3 to +8): the squares' corners are checked for accuracy on 17 photos
    # in tests/vision/test_boardcorners.py, and here for agreeing with themselves on a webcam's
    # blurred JPEGs (a corner is kept only where its two black squares agree).
    images = _tutorial_images(real_data, [f"img_0{i}.jpg" for i in range(4)])
    cal = calibrate_from_frames(lambda: images, TUTORIAL_BOARD, consecutive=False, min_coverage=0.25,
                                from_squares=False)
    k = cal.intrinsics
    # Reference: samples/tutorial_camera_charuco.yml (fx 452.5, fy 456.8, cx 317.7, cy 277.8).
    assert k.fx == pytest.approx(452.51, rel=0.02)
    assert k.fy == pytest.approx(456.77, rel=0.02)
    assert abs(k.cx - 317.70) < 6 and abs(k.cy - 277.75) < 6
    assert cal.rms_px < 0.5
    squares = calibrate_from_frames(lambda: images, TUTORIAL_BOARD, consecutive=False, min_coverage=0.25)
    assert squares.square_corners >= 0.85 * 96 and squares.detector_rms_px == pytest.approx(cal.rms_px)
    assert squares.rms_px < 0.5


def test_real_photo_with_occlusion_still_gives_corners(real_data: Path) -> None:
    finder = CharucoFinder(TUTORIAL_BOARD)
    (_, full), (_, occluded) = _tutorial_images(real_data, ["choriginal.jpg", "chocclusion_original.jpg"])
    full_view, occ_view = finder.find(full, "full"), finder.find(occluded, "occluded")
    assert full_view is not None and full_view.ids.size == 24
    assert occ_view is not None and 12 <= occ_view.ids.size < 24


def test_too_few_views_is_refused(real_data: Path) -> None:
    images = _tutorial_images(real_data, ["img_00.jpg", "img_01.jpg"])
    with pytest.raises(CalibrationError, match=r"found in 2 usable view\(s\); at least 4"):
        calibrate_from_frames(lambda: images, TUTORIAL_BOARD, consecutive=False, source="two.jpg")


@pytest.mark.parametrize(("spec", "said"), [
    (CharucoSpec(5, 7, 40.0, 20.0, "DICT_4X4_250"),
     "a board of DICT_6X6_1000 markers is in view, where the board file names DICT_4X4_250"),
    (CharucoSpec(6, 8, 40.0, 20.0, "DICT_6X6_250"),
     "its dictionary's markers are there, but never as a 6x8 board: check squares_x, squares_y"),
])
def test_a_board_file_that_is_not_the_printed_board_says_what_was_seen(real_data: Path, spec: CharucoSpec,
                                                                       said: str) -> None:
    """OpenCV's own photos of its 5x7 DICT_6X6 board, described wrongly: what is seen instead."""
    images = _tutorial_images(real_data, ["img_00.jpg", "img_01.jpg"])
    with pytest.raises(CalibrationError) as err:
        calibrate_from_frames(lambda: images, spec, consecutive=False, source="tutorial")
    assert "was not found in any image; seen instead in 2 frames" in str(err.value)
    assert "DICT_6X6_1000 ids 0-16" in str(err.value) and said in str(err.value)


def test_poor_coverage_is_a_warning_the_session_can_answer(real_data: Path) -> None:
    # Coverage alone does not refuse: a session's floor markers and rests may make up for it.
    images = _tutorial_images(real_data, [f"img_0{i}.jpg" for i in range(4)])
    cal = calibrate_from_frames(lambda: images, TUTORIAL_BOARD, consecutive=False, min_coverage=0.9)
    assert len(cal.warnings) == 1 and "cover" in cal.warnings[0] and "less than 90%" in cal.warnings[0]
    assert len(cal.fitted_views) == len(cal.views) == 4
    v = cal.fitted_views[0]
    assert v.points_mm.shape[1] == 3 and v.pixels.shape == (v.points_mm.shape[0], 2)


def test_wrong_board_is_not_found(scene: RenderedScene) -> None:
    assert scene.calibration_clip is not None
    wrong = CharucoSpec(5, 7, 40.0, 20.0, "DICT_6X6_250")
    clip = scene.calibration_clip
    with pytest.raises(CalibrationError, match="was not found in any image"):
        calibrate_from_frames(lambda: iter_source(clip, max_frames=20), wrong, consecutive=True,
                              source="clip")


def test_views_that_do_not_pin_the_lens_down_are_refused(real_data: Path) -> None:
    images = _tutorial_images(real_data, [f"img_0{i}.jpg" for i in range(3)])
    with pytest.raises(CalibrationError, match="do not pin the lens down: standard deviation"):
        calibrate_from_frames(lambda: images, TUTORIAL_BOARD, consecutive=False, min_views=3,
                              min_coverage=0.2)


def test_frames_of_one_held_pose_count_as_one_pose_and_unreached_regions_are_named() -> None:
    from station.vision.lens import BoardView, holds, uncovered_regions

    rng = np.random.default_rng(0)
    grid = np.array([[x, y] for y in range(5) for x in range(7)], dtype=float) * 30.0
    ids = np.arange(grid.shape[0])
    views = []
    for place in ((500.0, 300.0), (520.0, 330.0), (540.0, 310.0)):   # three holds near the centre
        for _ in range(8):   # a hand's tremor: a pixel or so
            views.append(BoardView("f", ids, grid + place + rng.normal(0, 0.8, 2), motion_px=0.5))
        views.append(BoardView("moving", ids, grid + place + 40.0, motion_px=12.0))   # blurred: skipped
    assert [len(h) for h in holds(views, 1.0)] == [8, 8, 8]
    missed = uncovered_regions(views, 1280, 720)
    assert "centre" not in missed and {"top left", "bottom right", "right"} <= set(missed)


def test_a_fitted_distortion_that_folds_the_image_is_refitted_without_k3_and_said() -> None:
    from station.core.camera import Intrinsics, folds_within_image
    from station.vision.lens import BoardView, calibrate

    # A real lens, eight noisy views near the centre: OpenCV's k3 then turns the distortion back
    # inside the image (checked below, so the test cannot pass on a fit that happens not to).
    spec = CharucoSpec(7, 5, 30.0, 22.0, "DICT_4X4_50")
    k = np.array([[915.0, 0, 640.0], [0, 915.0, 360.0], [0, 0, 1]])
    dist = np.array([-0.25, 0.08, 0.0006, -0.0004, -0.012])
    obj = spec.corner_points_mm()
    rng = np.random.default_rng(0)
    views = []
    for i in range(8):
        rvec = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2)])
        tvec = np.array([rng.uniform(-150, 30), rng.uniform(-100, 20), rng.uniform(700, 900)])
        img, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
        views.append(BoardView(f"v{i}", np.arange(obj.shape[0]),
                               img.reshape(-1, 2) + rng.normal(0, 0.3, (obj.shape[0], 2))))
    _, k0, d0, *_ = cv2.calibrateCamera([obj.astype(np.float32)] * 8,
                                        [v.corners_px.astype(np.float32) for v in views], (1280, 720),
                                        np.eye(3), np.zeros(5))
    d0 = d0.ravel()
    assert folds_within_image(Intrinsics(1280, 720, k0[0, 0], k0[1, 1], k0[0, 2], k0[1, 2],
                                         tuple(float(x) for x in d0[:5])))
    cal = calibrate(views, 1280, 720, spec, candidates=len(views), min_coverage=0.0)
    assert not folds_within_image(cal.intrinsics)
    assert cal.intrinsics.dist[4] == 0.0
    assert any("turned back inside the image" in w and "k3 held at 0" in w for w in cal.warnings)
    assert abs(cal.intrinsics.fx / 915.0 - 1) < 0.02
