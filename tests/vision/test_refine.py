from __future__ import annotations

import numpy as np

from station.core.camera import Camera
from station.core.marker import marker_corners_xy
from station.core.targets import CornerRefinement
from station.synth.raycast import background, ray_grid
from station.synth.render import true_camera
from station.synth.scene import SceneSpec
from station.vision.detect import MarkerDetector
from station.vision.refine import refine_marker_corners


def test_edge_refinement_beats_opencv_on_a_wide_lens() -> None:
    spec = SceneSpec()
    cam: Camera = true_camera(spec)
    img = np.clip(background(ray_grid(cam, 3), spec.floor).mean * 235, 0, 255).astype(np.uint8)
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
    img = np.clip(background(ray_grid(cam, 2), spec.floor).mean * 235, 0, 255).astype(np.uint8)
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
    light = background(ray_grid(cam, 2), spec.floor).mean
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
    mean = background(ray_grid(cam, 3), spec.floor).mean * 235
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


def _oblique_marker(quiet_mm: float, squash: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 100 mm marker (its inner cells white) on a white quiet zone ``quiet_mm`` wide, a dark
    plate beyond, seen through a homography that foreshortens it by ``squash`` across one axis
    (a camera looking obliquely): drawn by 32 x 32 rays a pixel, blurred by 0.6 px, 8-bit with
    read noise. Returns the image and the true corners (4, 2) px."""
    import cv2

    turn = np.radians(7.0)   # no edge along a pixel row: the rays' steps average out along it
    rot = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    h = np.array([[0.40, 0.02, 50.0], [0.0, 0.40 * squash, 50.0], [0.0, 0.0004, 1.0]]) @ rot
    ss, size = 32, 100
    ys, xs = np.mgrid[0: size * ss, 0: size * ss]
    px = np.stack([(xs + 0.5) / ss - 0.5, (ys + 0.5) / ss - 0.5, np.ones(xs.shape)], axis=-1)
    uvw = px @ np.linalg.inv(h).T
    a = np.maximum(np.abs(uvw[..., 0] / uvw[..., 2]), np.abs(uvw[..., 1] / uvw[..., 2]))
    level = np.where(a <= 33.0, 0.95, np.where(a <= 50.0, 0.05, np.where(a <= 50.0 + quiet_mm, 0.95, 0.22)))
    img = cv2.GaussianBlur(level.reshape(size, ss, size, ss).mean(axis=(1, 3)), (0, 0), 0.6)
    rng = np.random.default_rng(seed)
    gray = np.clip(img * 220 + 10 + rng.normal(0.0, 1.0, img.shape), 0, 255).astype(np.uint8)
    corners = np.array([[50.0, 50.0, 1.0], [50.0, -50.0, 1.0], [-50.0, -50.0, 1.0], [-50.0, 50.0, 1.0]]) @ h.T
    return gray, corners[:, :2] / corners[:, 2:]


def test_a_thin_or_foreshortened_quiet_zone_does_not_shrink_the_marker() -> None:
    # The profiles reach as far inwards as the quiet zone lets them reach outwards, where the
    # marker is most foreshortened: cut shorter outwards only, 0.8 px short of the dark plate,
    # the edges were read inside the square, 0.04 px a corner here (12 mm zone, foreshortened
    # to 0.7) and 0.11 px (a 9 mm zone seen square on); now 0.015 and 0.007.
    from station.core.camera import Intrinsics

    k = Intrinsics(100, 100, 1000.0, 1000.0, 50.0, 50.0, (0.0, 0.0, 0.0, 0.0, 0.0))
    for quiet_mm, squash in ((12.0, 0.7), (9.0, 1.0)):
        shrink = []
        for seed in range(3):
            gray, truth = _oblique_marker(quiet_mm, squash, seed)
            start = truth + np.random.default_rng(seed).normal(0.0, 0.3, truth.shape)
            found = refine_marker_corners(gray, start, k, quiet_zone_sides=quiet_mm / 100.0, passes=2)
            assert found is not None
            centre = truth.mean(axis=0)
            out = np.linalg.norm(found - centre, axis=1) - np.linalg.norm(truth - centre, axis=1)
            shrink.append(float(np.mean(out)))
        assert abs(float(np.mean(shrink))) < 0.02, (quiet_mm, squash, shrink)
