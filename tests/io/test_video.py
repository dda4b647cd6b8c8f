from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from station.errors import VideoError
from station.io.video import VideoReader, VideoWriter


def _write(path: Path, n: int, drop: set[int]) -> None:
    rng = np.random.default_rng(0)
    with VideoWriter(path, 96, 64, 30.0) as w:
        for i in range(n):
            if i not in drop:
                w.write(rng.integers(0, 255, (64, 96), dtype=np.uint8), i / 30.0)


def test_dropped_frames_show_as_timestamp_gaps(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    _write(path, 20, {5, 6})
    with VideoReader(path) as r:
        ts = [f.t_s for f in r]
    assert len(ts) == 18
    gaps = np.diff(ts)
    assert gaps.max() == pytest.approx(3 / 30.0, abs=1e-3)
    assert r.error is None


def test_damaged_file_keeps_the_frames_before_the_fault(tmp_path: Path) -> None:
    good = tmp_path / "v.mkv"
    _write(good, 60, set())
    data = good.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: len(data) // 2])
    with VideoReader(cut) as r:
        n = sum(1 for _ in r)
    assert 5 < n < 60


def test_not_a_video(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00not a video" * 100)
    with pytest.raises(VideoError, match="cannot be opened as a video"):
        VideoReader(bad)
    with pytest.raises(VideoError, match="not found"):
        VideoReader(tmp_path / "missing.mp4")
