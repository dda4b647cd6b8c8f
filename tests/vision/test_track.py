"""The tracker on the rendered scene: poses against truth, a lost marker as a value, recovery,
and the cache's replay of corners giving the same observation."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from station.app.steps import tracker_for
from station.io.config import load_config
from station.io.video import VideoReader
from station.synth.render import RenderedScene
from station.vision.track import Miss, Observation, observation_from_corners


@pytest.fixture(scope="module")
def frames(scene: RenderedScene) -> list[tuple[int, float, np.ndarray]]:
    with VideoReader(scene.video) as reader:
        return [(f.index, f.t_s, f.gray) for f, _ in zip(reader, range(40), strict=False)]


def test_resting_frames_map_to_the_true_pose(scene: RenderedScene,
                                             frames: list[tuple[int, float, np.ndarray]]) -> None:
    tracker = tracker_for(load_config(scene.out_dir / "station.toml"), scene.camera)
    truth = pd.read_csv(scene.out_dir / "truth" / "frames.csv")
    obs = [tracker.observe(i, t, g) for i, t, g in frames]
    rest = [(o, truth.iloc[o.frame]) for o in obs if truth.iloc[o.frame].phase == "rest"]
    assert len(rest) >= 10 and all(o.seen for o, _ in rest)
    err = [np.hypot(o.x_mm - t.x_mm, o.y_mm - t.y_mm) for o, t in rest]
    assert max(err) < 0.5, err
    assert all(abs(o.size_ratio - 1) < 0.01 for o, _ in rest)   # on its plane: not lifted


def test_a_frame_without_the_marker_is_a_counted_miss_and_tracking_resumes(
        scene: RenderedScene, frames: list[tuple[int, float, np.ndarray]]) -> None:
    tracker = tracker_for(load_config(scene.out_dir / "station.toml"), scene.camera)
    (i0, t0, g0), (i1, t1, _), *rest = frames
    assert tracker.observe(i0, t0, g0).seen
    lost = tracker.observe(i1, t1, np.full_like(g0, 128))
    assert not lost.seen and lost.miss is Miss.NOT_FOUND and np.isnan(lost.x_mm)
    # A full-frame search at most every 0.25 s finds it again.
    again = [tracker.observe(i, t, g) for i, t, g in rest if t - t1 <= 0.6]
    assert any(o.seen for o in again)


def test_replayed_corners_give_the_same_observation(scene: RenderedScene,
                                                    frames: list[tuple[int, float, np.ndarray]]) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    tracker = tracker_for(cfg, scene.camera)
    o: Observation = tracker.observe(*frames[0])
    assert o.corners_px is not None
    replay = observation_from_corners(scene.camera, cfg.robot_marker, o.frame, o.t_s, o.corners_px)
    assert replay.x_mm == pytest.approx(o.x_mm, abs=1e-6) and replay.y_mm == pytest.approx(o.y_mm, abs=1e-6)
    assert replay.heading_rad == pytest.approx(o.heading_rad, abs=1e-9)
