"""Several cameras of one scene on one timeline: each camera's video is rendered with its own
lens, pose, frame rate and start, and with its TRUE camera its detections map back to the true
poses at the session's times, as the first camera's do (tests/synth/test_render.py)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import TEST_PRESET, Render
from helpers import measured_poses

from station.errors import StationError
from station.io.video import VideoReader
from station.synth.render import RenderedScene, camera_of
from station.synth.scene import (
    CalibrationClipSpec,
    CameraSpec,
    ImagingSpec,
    ProtocolSpec,
    SceneSpec,
    ViewSpec,
)

# A second camera 0.6 m along and lower, tilted about 15 deg, with another lens, recording at
# 10 fps from 0.7 s into the first camera's recording (the first films at 8).
SIDE = ViewSpec(name="side", fps=10.0, start_s=0.7,
                camera=replace(CameraSpec(), fx=1000.0, fy=1000.0, cx=652.1, cy=351.8,
                               dist=(-0.18, 0.05, -0.0003, 0.0005, -0.004),
                               position_mm=(1350.0, -150.0, 2300.0), look_at_mm=(700.0, 60.0, 0.0)))


@pytest.fixture(scope="module")
def two_cameras(rendered: Render) -> RenderedScene:
    base = SceneSpec(name="two-cameras")
    return rendered(replace(base, imaging=replace(ImagingSpec(), fps=8.0, preset=TEST_PRESET),
                            protocol=replace(ProtocolSpec(), runs=2, length_mm=400.0, rest_before_s=1.2,
                                             rest_after_s=1.2, hand_reach_s=0.5),
                            calibration_clip=replace(CalibrationClipSpec(), enabled=False),
                            more_cameras=(SIDE,)))


def test_each_camera_films_the_same_session_at_its_own_rate_from_its_own_start(
        two_cameras: RenderedScene) -> None:
    out = two_cameras.out_dir
    first = pd.read_csv(out / "truth" / "frames.csv")
    side = pd.read_csv(out / "cameras" / "side" / "truth" / "frames.csv")
    assert "session_t_s" not in first.columns   # the first camera's clock is the session's
    # To the session's end, as the first camera (which ends on its last whole frame).
    assert float(first.t_s.iloc[-1]) - 1 / SIDE.fps < float(side.session_t_s.iloc[-1]) \
        < float(first.t_s.iloc[-1]) + 1 / first.t_s.diff().min()
    np.testing.assert_allclose(side.t_s, np.arange(len(side)) / SIDE.fps, atol=1e-6)
    np.testing.assert_allclose(side.session_t_s, side.t_s + SIDE.start_s, atol=1e-6)
    # The same robot at the same session time, whichever camera's frame it is (0.7 s + 3/10 s is
    # the first camera's frame 8, and so on every half second).
    both = side.merge(first, left_on=side.session_t_s.round(6), right_on=first.t_s.round(6),
                      suffixes=("", "_first"))
    assert len(both) >= 8
    np.testing.assert_allclose(both[["x_mm", "y_mm", "heading_rad"]].to_numpy(),
                               both[["x_mm_first", "y_mm_first", "heading_rad_first"]].to_numpy(), atol=1e-6)
    with VideoReader(out / "cameras" / "side" / "session.mp4") as reader:
        times = [f.t_s for f in reader]
        assert (reader.width_px, reader.height_px) == (SIDE.camera.width_px, SIDE.camera.height_px)
    np.testing.assert_allclose(times, side.t_s, atol=1e-3)
    truth = json.loads((out / "truth" / "truth.json").read_text())["cameras"]["side"]
    assert truth["folder"] == "cameras/side" and truth["start_s"] == SIDE.start_s and truth["fps"] == SIDE.fps
    assert (out / "cameras" / "side" / "truth" / "camera_true.toml").is_file()


def test_with_its_true_camera_each_view_maps_the_resting_marker_to_the_true_pose(
        two_cameras: RenderedScene) -> None:
    robot = SceneSpec().robot
    for folder, camera in ((two_cameras.out_dir, two_cameras.camera),
                           (two_cameras.out_dir / "cameras" / "side", camera_of(SIDE.camera))):
        poses = measured_poses(folder, camera, robot)
        rest = poses[(poses.phase == "rest") & (poses.hand == 0)]
        per_rest = rest.groupby("x_true")[["dx", "dy"]].median()
        assert len(rest) > 20 and len(per_rest) >= 2, folder
        assert np.abs(per_rest.to_numpy()).max() < 0.3, (folder, per_rest)
        assert np.hypot(rest.dx, rest.dy).max() < 0.5, folder


def test_a_scene_file_names_its_further_cameras(tmp_path: Path) -> None:
    from station.synth.scene import load_scene

    path = tmp_path / "scene.toml"
    path.write_text('[[more_cameras]]\nname = "east"\nfps = 25.0\nstart_s = 3.2\n'
                    '[more_cameras.camera]\nposition_mm = [3500.0, 0.0, 2600.0]\n'
                    'look_at_mm = [3500.0, 0.0, 0.0]\n'
                    '[[more_cameras]]\nname = "west"\n')
    scene = load_scene(path)
    east, west = scene.more_cameras
    assert (east.name, east.fps, east.start_s) == ("east", 25.0, 3.2)
    assert east.camera.position_mm == (3500.0, 0.0, 2600.0)
    assert west.fps == 30.0 and west.camera == CameraSpec()
    path.write_text('[[more_cameras]]\nname = "east"\n[[more_cameras]]\nname = "east"\n')
    with pytest.raises(StationError, match="a name of its own"):
        load_scene(path)


def test_the_clocks_offset_between_two_cameras_is_found_from_the_robots_motion(
        two_cameras: RenderedScene, tmp_path: Path) -> None:
    """Each camera surveyed from the floor markers it sees (true lenses), each tracking the robot
    on its own clock: the second camera's start is found from the motion both saw, within a
    third of its frame and inside its stated sigma's reach."""
    from station.app.analyze import analyze_video
    from station.app.steps import SURVEY_FRAMES, floor_detections
    from station.app.views import shared_markers, shared_rests, views_offset
    from station.io.camerafile import load_camera
    from station.io.config import load_config
    from station.io.frames import iter_source

    out = two_cameras.out_dir
    analyses, floors = [], []
    for folder, lens in ((out, out / "truth" / "camera_true.toml"),
                         (out / "cameras" / "side", out / "cameras" / "side" / "truth" / "camera_true.toml")):
        text = (out / "station.toml").read_text()
        text = text.replace('camera_file = "camera.toml"', f'camera_file = "{lens}"')
        config = tmp_path / f"{folder.name}.toml"
        config.write_text(text)
        cfg = load_config(config)
        k, _ = load_camera(lens)
        analyses.append(analyze_video(folder / "session.mp4", cfg, k, set_name="views"))
        floors.append(list(floor_detections(iter_source(folder / "session.mp4", max_frames=SURVEY_FRAMES),
                                            cfg, k)))
    first, side = analyses
    # The floor markers both cameras saw: where their surveys put them, a tenth of a millimetre apart.
    markers = shared_markers(first.survey, floors[0], side.survey, floors[1], cfg)
    print("shared markers:", ", ".join(f"{m.id} {m.apart_mm:.3f} mm" for m in markers))
    assert len(markers) >= 2 and all(m.apart_mm < 0.3 and m.apart_max_mm < 0.5 for m in markers)
    # The second camera started recording as the first run began: it saw the second run only.
    assert len(first.runs) == 2 and len(side.runs) == 1
    assert side.runs[0].t_start_s + SIDE.start_s == pytest.approx(first.runs[1].t_start_s, abs=0.15)
    a, b = first.runs[1], side.runs[0]
    print(f"the run both saw: x_e {a.x_e_mm:+.3f} / {b.x_e_mm:+.3f} mm, y_e {a.y_e_mm:+.3f} / "
          f"{b.y_e_mm:+.3f} mm (sigma {a.sigma_mm:.3f} / {b.sigma_mm:.3f})")
    # Two cameras, each surveyed on its own from the taped floor markers, measure it alike.
    assert math.hypot(a.x_e_mm - b.x_e_mm, a.y_e_mm - b.y_e_mm) < 2 * math.hypot(a.sigma_mm, b.sigma_mm)
    found = views_offset(first, side, cfg)
    print(f"offset {found.offset_s:+.4f} s (sigma {found.sigma_s * 1e3:.1f} ms, truth {SIDE.start_s:+.4f}), "
          f"over {found.overlap_s:.1f} s")
    assert abs(found.offset_s - SIDE.start_s) < 1 / (3 * SIDE.fps)
    assert abs(found.offset_s - SIDE.start_s) < 3 * found.sigma_s + 1e-3
    # The rests both saw (the first camera's first rest began before the second camera started):
    # where the two views agree, to a few tenths of a millimetre with true lenses.
    both = shared_rests(first, side, found.offset_s)
    print("shared rests:", ", ".join(f"{r.t_from_s:.1f}-{r.t_to_s:.1f} s {r.apart_mm:.3f} mm" for r in both))
    assert len(both) == 3 and all(r.apart_mm < 0.3 and abs(r.dheading_rad) < 1e-3 for r in both)
    assert shared_rests(first, side, found.offset_s + 30.0) == []   # clocks 30 s apart: none
