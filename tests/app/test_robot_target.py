"""A robot carrying two markers 300 mm apart, tracked as one rigid target, one of them covered
by a card for half of a run (rendered; the true lens)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import TEST_PRESET, Render

from station.app.analyze import analyze_video
from station.app.results import VideoAnalysis
from station.app.selfcal import remap
from station.core.camera import Camera, Intrinsics, Pose
from station.core.marker import OtherMarker
from station.io.config import StationConfig, load_config
from station.synth.render import RenderedScene
from station.synth.scene import (
    CalibrationClipSpec,
    ImagingSpec,
    MarkerSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)
from station.vision.track import observation_from_corners


@pytest.fixture(scope="module")
def two(rendered: Render) -> RenderedScene:
    robot = replace(RobotSpec(), body_length_mm=440.0, marker_forward_mm=150.0,
                    more_markers=(MarkerSpec(1, forward_mm=-150.0, left_mm=-15.0),))
    return rendered(replace(
        SceneSpec(name="two-markers"), robot=robot,
        # One instant per frame: motion blur is the small scene's to test.
        imaging=replace(ImagingSpec(), fps=15.0, blur_subframes=1, preset=TEST_PRESET),
        protocol=replace(ProtocolSpec(), runs=2, length_mm=500.0, rest_before_s=1.0, rest_after_s=1.2,
                         hand_reach_s=0.5, cover_marker=0, cover_runs=(1,), cover_span=(0.2, 0.7)),
        calibration_clip=replace(CalibrationClipSpec(), enabled=False)))


def analysed(scene: RenderedScene, cfg: StationConfig, cache: Path | None = None) -> VideoAnalysis:
    return analyze_video(scene.video, cfg, scene.camera.intrinsics, set_name="two", cache=cache)


def errors(scene: RenderedScene, a: VideoAnalysis) -> tuple[list[float], list[float]]:
    """Position (mm) and heading (deg) errors of every start and stop, against truth."""
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    assert len(a.runs) == len(truth)
    pos, head = [], []
    for r, t in zip(a.runs, truth, strict=True):
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            pos.append(math.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
            head.append(math.degrees(math.remainder(got.heading_rad - want["heading_rad"], math.tau)))
    return pos, head


@pytest.mark.slow(25)
def test_a_run_with_one_marker_covered_is_kept_and_measured(two: RenderedScene, tmp_path: Path) -> None:
    cfg = load_config(two.out_dir / "station.toml")
    assert cfg.robot_marker.ids == (0, 1)
    frames = np.genfromtxt(two.out_dir / "truth" / "frames.csv", delimiter=",", names=True, dtype=None,
                           encoding="utf-8")
    assert (frames["cover"] == 0).sum() > 10           # the card is there, over the first marker
    a = analysed(two, cfg, cache=tmp_path / "cache.npz")
    pos, head = errors(two, a)
    assert max(pos) < 0.3, pos
    assert max(abs(h) for h in head) < 0.02, head
    # Frames under the card had the pose from the second marker alone.
    covered = [o for o in a.observations
               if o.seen and o.corners_px is not None and np.isnan(o.corners_px[0, 0])]
    assert len(covered) > 10
    assert not [n for n in a.notes if "robot marker" in n or "robot's markers" in n], a.notes
    # The first marker alone loses the robot under the card: the covered run is not measured.
    alone = analysed(two, replace(cfg, robot_marker=replace(cfg.robot_marker, others=())))
    assert len(alone.runs) < len(a.runs)
    # Re-analysis from the detection cache gives the same runs.
    again = analysed(two, cfg, cache=tmp_path / "cache.npz")
    assert np.allclose([(r.x_e_mm, r.y_e_mm) for r in again.runs], [(r.x_e_mm, r.y_e_mm) for r in a.runs],
                       rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(("other", "said"), [
    (OtherMarker(1, forward_mm=-146.0, left_mm=-15.0), r"are 300\.\d mm apart .* says 296\.0 mm"),
    (OtherMarker(7, forward_mm=-150.0, left_mm=-15.0), r"robot marker 7 of the target was in none of the"),
    (OtherMarker(1, forward_mm=-150.0, left_mm=-15.0, size_mm=103.0),
     r"sides, measured against marker 0's, are 0: 100\.0 mm \(says 100\), 1: 100\.\d mm \(says 103\)"),
])
def test_a_target_layout_the_video_contradicts_is_named(two: RenderedScene, other: OtherMarker,
                                                        said: str) -> None:
    cfg = load_config(two.out_dir / "station.toml")
    a = analysed(two, replace(cfg, robot_marker=replace(cfg.robot_marker, others=(other,))))
    notes = [n for n in a.notes if re.search(said, n)]
    assert len(notes) == 1 and str(cfg.path) in notes[0], a.notes


def test_a_targets_corners_are_mapped_again_with_the_sessions_lens(two: RenderedScene) -> None:
    cfg = load_config(two.out_dir / "station.toml")
    k = Intrinsics(1280, 720, 915.0, 915.0, 643.7, 356.4, (-0.25, 0.08, 0.0006, -0.0004, -0.012))
    before = Camera(k, Pose.look_at(np.array([750.0, 30.0, 2600.0]), np.array([760.0, 0.0, 0.0])))
    after = Camera(replace(k, fx=918.0, fy=917.0, cx=645.0), before.pose)
    rng = np.random.default_rng(1)
    corners = [rng.uniform(300, 900, (8, 2)) for _ in range(3)]
    corners[1][:4] = np.nan                       # the first marker hidden in one frame
    obs = [observation_from_corners(before, cfg.robot_marker, i, i / 15, c) for i, c in enumerate(corners)]
    again = remap(obs, after, cfg)
    for o, c in zip(again, corners, strict=True):
        want = observation_from_corners(after, cfg.robot_marker, o.frame, o.t_s, c)
        assert (o.x_mm, o.y_mm, o.heading_rad) == pytest.approx((want.x_mm, want.y_mm, want.heading_rad),
                                                                abs=1e-6)
