"""The detection cache: what is saved comes back exactly; a damaged file is a miss, not an error."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from station.core.observation import Miss, Observation, missing
from station.io import detcache


def _observations() -> list[Observation]:
    corners = np.array([[10.25, 20.5], [30.0, 20.5], [30.0, 40.125], [10.25, 40.125]])
    seen = Observation(0, 0.0, 1.0, 2.0, 0.1, 1.5, 2.5, 1.0, 0.0, corners_px=corners)
    return [seen, missing(1, 1 / 30, Miss.NOT_FOUND), missing(2, 2 / 30, Miss.EDGES)]


def test_a_cache_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "c" / "key.npz"
    floor = [{3: np.arange(8.0).reshape(4, 2)}, {}]
    detcache.save(path, _observations(), floor, "cut at 1.2 s", (1280, 720))
    assert not list(path.parent.glob("*.part"))   # written whole, then renamed
    got = detcache.load(path)
    assert got is not None
    assert got.frame.tolist() == [0, 1, 2] and math.isclose(got.t_s[2], 2 / 30)
    assert got.miss == [Miss.NONE, Miss.NOT_FOUND, Miss.EDGES]
    assert np.array_equal(got.corners_px[0], _observations()[0].corners_px)
    assert np.isnan(got.corners_px[1]).all()
    assert got.floor[0][3].tolist() == floor[0][3].tolist() and got.floor[1] == {}
    assert got.decode_error == "cut at 1.2 s" and got.size_px == (1280, 720)


def test_a_missing_or_damaged_cache_is_none(tmp_path: Path) -> None:
    assert detcache.load(tmp_path / "none.npz") is None
    path = tmp_path / "key.npz"
    detcache.save(path, _observations(), [], None, (640, 480))
    path.write_bytes(path.read_bytes()[:100])
    assert detcache.load(path) is None
