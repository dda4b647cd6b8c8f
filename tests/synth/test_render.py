"""The renderer itself: with the TRUE camera, detections must map back to the true poses."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import measured_poses, true_camera

from station.core.marker import marker_corners_xy
from station.core.targets import CornerRefinement
from station.io.config import load_config
from station.io.video import VideoReader, probe
from station.synth.raycast import INK, PAPER, background, ray_grid
from station.synth.render import RenderedScene
from station.synth.scene import SceneSpec
from station.vision.detect import MarkerDetector
from station.vision.refine import refine_marker_corners


@pytest.fixture(scope="module")
def poses(scene: RenderedScene) -> pd.DataFrame:
    return measured_poses(scene.out_dir, true_camera(scene.out_dir), SceneSpec().robot)


def test_resting_marker_maps_back_to_the_true_pose(poses: pd.DataFrame) -> None:
    rest = poses[(poses.phase == "rest") & (poses.hand == 0)]
    assert len(rest) > 40
    per_rest = rest.groupby("x_true")[["dx", "dy"]].median()
    assert len(per_rest) >= 4  # two starts, two stops
    assert np.abs(per_rest.to_numpy()).max() < 0.3, per_rest
    assert np.hypot(rest.dx, rest.dy).max() < 0.5
    assert rest.dth_deg.abs().max() < 0.15


def test_truth_timestamps_are_the_container_timestamps(poses: pd.DataFrame) -> None:
    assert np.abs(poses.t_s - poses.t_truth).max() < 1e-3


def test_lifted_robot_marker_looks_bigger(poses: pd.DataFrame) -> None:
    flat = poses[(poses.lift_mm == 0) & (poses.hand == 0)].side_mm
    lifted = poses[poses.lift_mm > 60].side_mm
    assert flat.std() < 0.3 and abs(flat.median() - 100.0) < 0.3
    if len(lifted):  # the hand hides the marker for most of a carry
        assert lifted.min() > 101.5


def test_floor_marker_corners_project_within_a_third_of_a_pixel(scene: RenderedScene) -> None:
    cam = true_camera(scene.out_dir)
    floor = SceneSpec().floor
    det = MarkerDetector(floor.marker_dictionary, CornerRefinement.CONTOUR)
    worst = 0.0
    with VideoReader(scene.video) as reader:
        for f in reader:
            if f.index % 15:
                continue
            found = det.detect(f.gray)
            for m in floor.markers:
                c = found.get(m.id)
                assert c is not None, f"floor marker {m.id} not found in frame {f.index}"
                refined = refine_marker_corners(f.gray, c, cam.intrinsics)
                assert refined is not None
                xy = marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg), floor.marker_size_mm)
                true_px = cam.project(np.column_stack([xy, np.zeros(4)]))
                worst = max(worst, float(np.abs(refined - true_px).max()))
    assert worst < 0.3


def test_sub_pixel_sampling_puts_edges_where_the_geometry_does(scene: RenderedScene) -> None:
    # Mid-level crossings of the ideal (noise-free) floor image along rows that cross the
    # near-vertical outer edges of an axis-aligned floor marker: no bias above 0.02 px.
    cam = true_camera(scene.out_dir)
    spec = SceneSpec()
    grid = ray_grid(cam, spec.imaging.supersample)
    img = background(grid, spec.floor).mean
    m = next(m for m in spec.floor.markers if m.yaw_deg == 0.0)
    xy = marker_corners_xy(m.x_mm, m.y_mm, 0.0, spec.floor.marker_size_mm)
    errors = []
    for a, b in ((0, 1), (2, 3)):  # floor x runs to the image's right: these edges cross rows
        pts = xy[a] + (xy[b] - xy[a]) * np.linspace(0.15, 0.85, 400)[:, None]
        px = cam.project(np.column_stack([pts, np.zeros(len(pts))]))
        order = np.argsort(px[:, 1])
        for row in range(int(px[:, 1].min()) + 1, int(px[:, 1].max())):
            u0 = float(np.interp(row, px[order, 1], px[order, 0]))
            us = np.arange(int(u0) - 3, int(u0) + 4)
            prof = img[row, us]
            level = (PAPER + INK) / 2
            k = np.flatnonzero(np.diff(np.sign(prof - level)))
            if k.size != 1:
                continue
            j = int(k[0])
            errors.append(us[j] + (level - prof[j]) / (prof[j + 1] - prof[j]) - u0)
    assert len(errors) > 40
    assert abs(np.mean(errors)) < 0.02


def test_scene_writes_what_a_lab_would_have(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    assert cfg.robot_marker.height_mm == 225.0
    assert cfg.robot.wheel_diameter_left_mm == 100.0  # nominal, not the actual 99.2
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())
    assert len(truth["runs"]) == 2
    frames = pd.read_csv(scene.out_dir / "truth" / "frames.csv")
    info = probe(scene.video)
    assert (info.width_px, info.height_px) == (1280, 720)
    assert len(frames) == scene.frames
    run = truth["runs"][0]
    # The truth's stop pose is where the frames say the robot rested afterwards.
    after = frames[(frames.t_s > run["t_stop_s"]) & (frames.phase == "rest")].iloc[0]
    assert after.x_mm == pytest.approx(run["stop"]["x_mm"], abs=1e-3)
    assert (scene.out_dir / "truth" / "encoders.csv").exists()


def test_a_moving_robot_sampled_a_ray_an_instant_is_blurred_as_with_every_ray_at_every_instant() -> None:
    # The motion blur of a robot driving 12 mm in the exposure: each ray of a pixel at an instant
    # of its own (raycast.time_slices) against every ray at every instant (three times the casting).
    from station.synth import render
    from station.synth.raycast import RobotPainter, time_slices
    from station.synth.scene import RobotSpec
    from station.synth.timeline import Phase, RobotState

    spec = SceneSpec()
    cam = render.true_camera(spec)
    grid = ray_grid(cam, spec.imaging.supersample)
    painter = RobotPainter(grid, background(grid, spec.floor), [RobotSpec()], grip_forward_mm=20.0)
    instants = [RobotState(400.0 + dx, 30.0, 0.3, 0.0, 0.0, Phase.RUN) for dx in (-6.0, 0.0, 6.0)]
    assert [rays for _, rays, _ in time_slices(instants, 9)] == [slice(0, None, 3), slice(1, None, 3),
                                                                 slice(2, None, 3)]
    roi = painter.roi([instants])
    assert roi is not None
    v0, v1, u0, u1 = roi
    frame = np.zeros(grid.shape, dtype=np.float32)
    painter.paint(frame, [instants])
    sliced = frame[v0:v1, u0:u1]
    every = np.mean([painter._shade((at,), roi, slice(None)).mean(axis=2) for at in instants], axis=0)
    # The same picture but for each pixel's sampling noise: no bias in its level, none along the
    # motion (the columns' and the rows' sums), and the marker's edges where they were.
    assert abs(float(sliced.mean() - every.mean())) < 1e-3
    for axis in (0, 1):
        profile, want = sliced.sum(axis=axis), every.sum(axis=axis)
        assert float(np.abs(profile - want).max()) < 0.02 * float(np.abs(want).max())
    assert float(np.sqrt(np.mean(np.square(sliced - every)))) < 0.02
    # A still robot is cast once, with every ray.
    assert time_slices([instants[1]] * 3, 9) == [(instants[1], slice(None), 1.0)]
    # Rays that do not divide among the instants: each instant cast with every ray, by its weight.
    assert time_slices(instants[:2] + instants[:1], 4) == [(instants[0], slice(None), 2 / 3),
                                                           (instants[1], slice(None), 1 / 3)]
