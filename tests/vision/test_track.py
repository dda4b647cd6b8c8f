"""The tracker on the rendered scene: poses against truth, a lost marker as a value, recovery,
and the cache's replay of corners giving the same observation."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from station.app.steps import tracker_for
from station.core.observation import Miss, Observation
from station.io.config import load_config
from station.io.video import VideoReader
from station.synth.render import RenderedScene
from station.vision.track import observation_from_corners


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


def test_a_lost_marker_is_searched_for_where_it_can_have_gone(
        scene: RenderedScene, frames: list[tuple[int, float, np.ndarray]]) -> None:
    # Seen, then 400 px away (the image shifted): the lost-marker search looks as far as a hand
    # can carry it since (2.5 m/s), not over the whole frame, and finds it once that reaches.
    tracker = tracker_for(load_config(scene.out_dir / "station.toml"), scene.camera)
    one = tracker.trackers[0]
    (i0, t0, g0), *_ = frames
    assert tracker.observe(i0, t0, g0).seen
    searched: list[tuple[int, int]] = []
    detect = one.window_detector.detect

    def spy(gray: np.ndarray, offset_px: tuple[int, int] = (0, 0)) -> object:
        searched.append(gray.shape)
        return detect(gray, offset_px)

    one.window_detector.detect = spy   # type: ignore[method-assign]
    moved = np.roll(g0, 400, axis=1)
    found_at = None
    for k in range(1, 40):
        t = t0 + 0.3 + 0.05 * k
        if tracker.observe(i0 + k, t, moved).seen:
            found_at = t - t0
            break
    assert found_at is not None and found_at <= 1.0, found_at
    assert one.full_searches >= 2   # the first search, 0.35 s after it was seen, could not reach it
    assert min(h * w for h, w in searched) < 0.6 * g0.size   # the first searches were not the whole frame
