"""The analysis's steps on the shared rendered scene: the floor markers over the survey frames."""

from __future__ import annotations

import numpy as np
from helpers import true_camera

from station.app.steps import FULL_SEARCH_EVERY, floor_detections
from station.io.config import load_config
from station.io.frames import iter_source
from station.synth.render import RenderedScene


def test_floor_markers_are_followed_and_one_hidden_at_first_is_found_later(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    camera = true_camera(scene.out_dir)
    frames = list(iter_source(scene.video, max_frames=2 * FULL_SEARCH_EVERY + 5))
    hidden = cfg.floor.markers[0]
    px = camera.project(cfg.floor_corners_mm()[hidden.id])
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - 10
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 10
    covered = []
    for i, (label, gray) in enumerate(frames):
        g = gray.copy()
        if i < FULL_SEARCH_EVERY + 3:   # a passer-by over it until after the second full search
            g[max(y0, 0):y1, max(x0, 0):x1] = 40
        covered.append((label, g))
    found = list(floor_detections(covered, cfg, camera.intrinsics))
    others = {m.id for m in cfg.floor.markers} - {hidden.id}
    assert all(others <= set(f) for f in found)                        # followed in every frame
    assert not any(hidden.id in f for f in found[: FULL_SEARCH_EVERY + 3])
    # Found by the next full search, then followed.
    assert all(hidden.id in f for f in found[2 * FULL_SEARCH_EVERY:])
    assert float(np.abs(found[-1][hidden.id] - px).max()) < 0.5   # px: where it is
