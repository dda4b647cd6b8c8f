from __future__ import annotations

import numpy as np

from station.core.camera import Camera
from station.core.marker import marker_corners_xy
from station.synth.raycast import Background, RayGrid
from station.synth.render import true_camera
from station.synth.scene import SceneSpec
from station.vision.detect import CornerRefinement, MarkerDetector
from station.vision.refine import refine_marker_corners


def test_edge_refinement_beats_opencv_on_a_wide_lens() -> None:
    spec = SceneSpec()
    cam: Camera = true_camera(spec)
    img = np.clip(Background(RayGrid(cam, 3), spec.floor).mean * 235, 0, 255).astype(np.uint8)
    errors: dict[str, list[float]] = {"opencv": [], "refined": []}
    det = MarkerDetector(spec.floor.marker_dictionary, CornerRefinement.SUBPIX)
    found = det.detect(img)
    for m in spec.floor.markers:
        xy = marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg), spec.floor.marker_size_mm)
        truth = cam.project(np.column_stack([xy, np.zeros(4)]))
        c = found.get(m.id)
        assert c is not None
        refined = refine_marker_corners(img, c, cam.intrinsics)
        assert refined is not None
        errors["opencv"].append(float(np.abs(c - truth).max()))
        errors["refined"].append(float(np.abs(refined - truth).max()))
    assert max(errors["refined"]) < 0.1
    assert max(errors["opencv"]) > 2 * max(errors["refined"])


def test_refinement_gives_up_on_an_occluded_edge() -> None:
    spec = SceneSpec()
    cam = true_camera(spec)
    img = np.clip(Background(RayGrid(cam, 2), spec.floor).mean * 235, 0, 255).astype(np.uint8)
    c = MarkerDetector(spec.floor.marker_dictionary).detect(img).get(12)
    assert c is not None
    x0, y0 = c.min(axis=0).astype(int)
    x1, y1 = c.max(axis=0).astype(int)
    img[y0 - 5: y1 + 5, (x0 + x1) // 2: x1 + 6] = 150  # a hand over the right half
    assert refine_marker_corners(img, c, cam.intrinsics) is None


def test_a_dark_image_is_found_and_refined_where_a_bright_one_is() -> None:
    # The floor rendered at a tenth of its light, with read noise: white is about 16 grey levels.
    spec = SceneSpec()
    cam = true_camera(spec)
    light = Background(RayGrid(cam, 2), spec.floor).mean
    rng = np.random.default_rng(3)
    dark = np.clip(light * 15.0 + 2 + rng.normal(0, 0.7, light.shape), 0, 255).astype(np.uint8)
    assert np.percentile(dark, 99.5) - np.percentile(dark, 0.5) < 20
    found = MarkerDetector(spec.floor.marker_dictionary).detect(dark)
    assert sorted(found.ids.tolist()) == sorted(m.id for m in spec.floor.markers)
    worst = 0.0
    for m in spec.floor.markers:
        xy = marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg), spec.floor.marker_size_mm)
        truth = cam.project(np.column_stack([xy, np.zeros(4)]))
        c = found.get(m.id)
        assert c is not None
        refined = refine_marker_corners(dark, c, cam.intrinsics)
        assert refined is not None, m.id
        worst = max(worst, float(np.abs(refined - truth).max()))
    assert worst < 0.3


def test_a_second_pass_takes_the_start_out_of_the_corners() -> None:
    # Each edge is sampled about the line between the start's corners: on a blurred, noisy image
    # two starts 0.8 px apart (a detector's corners are a few tenths off) end up a few hundredths
    # apart after one pass, and agree after two.
    import cv2

    spec = SceneSpec()
    cam: Camera = true_camera(spec)
    mean = Background(RayGrid(cam, 3), spec.floor).mean * 235
    rng = np.random.default_rng(0)
    img = np.clip(cv2.GaussianBlur(mean.astype(np.float32), (0, 0), 0.5) + rng.normal(0, 1.5, mean.shape),
                  0, 255).astype(np.uint8)
    apart: dict[int, list[float]] = {1: [], 2: []}
    for m in spec.floor.markers:
        xy = marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg), spec.floor.marker_size_mm)
        truth = cam.project(np.column_stack([xy, np.zeros(4)]))
        out = (truth - truth.mean(axis=0)) / np.linalg.norm(truth - truth.mean(axis=0), axis=1)[:, None]
        for passes, found in apart.items():
            a = refine_marker_corners(img, truth + 0.4 * out, cam.intrinsics, passes=passes)
            b = refine_marker_corners(img, truth - 0.4 * out, cam.intrinsics, passes=passes)
            assert a is not None and b is not None
            found.append(float(np.abs(a - b).max()))
    assert max(apart[1]) > 0.01
    assert max(apart[2]) < 0.005 and max(apart[2]) < max(apart[1]) / 5
