"""The board views kept beside a camera file: written, read back, and read as v0.2 wrote them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from station.core.bundle import BoardView
from station.errors import ConfigError
from station.io.camerafile import load_views, save_views, views_file


def _views(rng: np.random.Generator) -> tuple[BoardView, ...]:
    return tuple(BoardView(rng.normal(size=(n, 3)), rng.normal(size=(n, 2)), rng.normal(size=3),
                           rng.normal(size=3)) for n in (6, 24, 11))


def _same(a: tuple[BoardView, ...], b: tuple[BoardView, ...]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.points_mm, y.points_mm) and np.array_equal(x.pixels, y.pixels)
        and np.array_equal(np.ravel(x.rvec), np.ravel(y.rvec))
        and np.array_equal(np.ravel(x.tvec_mm), np.ravel(y.tvec_mm)) for x, y in zip(a, b, strict=True))


def test_views_come_back_as_they_were_kept(tmp_path: Path) -> None:
    views = _views(np.random.default_rng(0))
    save_views(tmp_path / "camera.toml", views)
    assert _same(load_views(tmp_path / "camera.toml"), views)
    save_views(tmp_path / "none.toml", ())
    assert load_views(tmp_path / "none.toml") == ()
    assert load_views(tmp_path / "absent.toml") == ()


def test_views_written_one_member_each_are_read_too(tmp_path: Path) -> None:
    views = _views(np.random.default_rng(1))
    arrays: dict[str, np.ndarray] = {"count": np.array(len(views))}
    for i, v in enumerate(views):
        arrays |= {f"points_{i}": v.points_mm, f"pixels_{i}": v.pixels, f"rvec_{i}": v.rvec,
                   f"tvec_{i}": v.tvec_mm}
    np.savez_compressed(views_file(tmp_path / "camera.toml"), **arrays)
    assert _same(load_views(tmp_path / "camera.toml"), views)


def test_views_that_do_not_add_up_are_refused_naming_the_file(tmp_path: Path) -> None:
    path = views_file(tmp_path / "camera.toml")
    np.savez_compressed(path, counts=np.array([5, 5]), points=np.zeros((9, 3)), pixels=np.zeros((9, 2)),
                        rvecs=np.zeros((2, 3)), tvecs=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match=r"camera\.views\.npz.*2 views of 10 corners"):
        load_views(tmp_path / "camera.toml")


@pytest.mark.parametrize("kept", [0.0, 0.05, 0.5, 0.95])
def test_a_views_file_cut_short_is_refused_naming_the_file(tmp_path: Path, kept: float) -> None:
    # A copy interrupted, a sync that stopped: the start of the zip, or nothing of it.
    save_views(tmp_path / "camera.toml", _views(np.random.default_rng(2)))
    path = views_file(tmp_path / "camera.toml")
    whole = path.read_bytes()
    path.write_bytes(whole[:int(kept * len(whole))])
    with pytest.raises(ConfigError, match=r"camera\.views\.npz.*cannot read the board views.*calibrate"):
        load_views(tmp_path / "camera.toml")
