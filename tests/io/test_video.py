from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import write_decode_order_avi

from station.errors import VideoError
from station.io.video import VideoReader, VideoWriter
from station.synth.render import RenderedScene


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


def test_decoding_goes_past_damaged_packets_and_says_where(scene: RenderedScene, tmp_path: Path) -> None:
    with VideoReader(scene.video) as r:
        whole = sum(1 for _ in r)
    data = bytearray(scene.video.read_bytes())
    rng = np.random.default_rng(0)
    for where in (0.4, 0.7):   # two stretches of 40 kB overwritten, as a failing card does
        at = int(len(data) * where)
        data[at: at + 40_000] = rng.integers(0, 256, 40_000, dtype=np.uint8).tobytes()
    damaged = tmp_path / "damaged.mp4"
    damaged.write_bytes(bytes(data))
    with VideoReader(damaged) as r:
        frames = [f.t_s for f in r]
    assert len(frames) >= 0.9 * whole   # it stopped at the first fault before
    assert frames[-1] > 0.9 * r.duration_s
    assert r.error is not None and "damaged packet(s) skipped" in r.error
    # What it says is where the frames are missing: each time it names ends a frame the decoder
    # gave, and the frames missing follow the first and the last of them.
    import itertools
    import re

    said = [float(v) for v in re.findall(r"(?:at|between|and) (\d+\.\d+) s", r.error)]
    step = 1.0 / r.fps
    gaps = [a for a, b in itertools.pairwise(frames) if b - a > 1.5 * step]
    assert said and gaps
    for t in (said[0], said[-1]):
        assert min(abs(g - t) for g in gaps) < step + 0.005, (said, gaps)


def test_not_a_video(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00not a video" * 100)
    with pytest.raises(VideoError, match="cannot be opened as a video"):
        VideoReader(bad)
    with pytest.raises(VideoError, match="not found"):
        VideoReader(tmp_path / "missing.mp4")


def test_decoding_order_timestamps_are_put_in_presentation_order(tmp_path: Path) -> None:
    import av

    frames = []
    for i in range(60):   # a bar that moves 4 px a frame: its place tells the frame
        img = np.full((96, 160), 40, np.uint8)
        img[30:70, 4 * i % 120: 4 * i % 120 + 30] = 220
        frames.append(img)
    path = tmp_path / "xvid-like.avi"
    write_decode_order_avi(path, frames, 20)
    with av.open(str(path)) as raw:   # what the container says, as FFmpeg gives it
        stored = [f.pts for f in raw.decode(video=0)]
    assert stored != sorted(stored)
    with VideoReader(path) as r:
        got = list(r)
    assert [round(f.t_s * 20) for f in got] == sorted(stored)
    assert [int(np.argmax(f.gray[50] > 130)) // 4 for f in got] == [4 * i % 120 // 4 for i in range(60)]
    assert r.error is not None and "another frame's timestamp" in r.error


def test_the_camera_preset_writes_what_a_cameras_encoder_does(tmp_path: Path) -> None:
    # H.264 baseline (no B-frames, no CABAC) with the deblocking filter on, as webcams and many IP
    # cameras write it; any other name is refused before a file is made.
    import av

    path = tmp_path / "camera.mp4"
    rng = np.random.default_rng(1)
    with VideoWriter(path, 96, 64, 10.0, preset="camera") as w:
        for i in range(12):
            w.write(rng.integers(0, 255, (64, 96), dtype=np.uint8), i / 10.0)
    with av.open(str(path)) as c:
        ctx = c.streams.video[0].codec_context
        assert "Baseline" in str(ctx.profile) and not ctx.has_b_frames
    # libx264's settings, as it writes them into the stream: the filter on, at its default strength.
    assert b"deblock=1:0:0" in path.read_bytes() and b"cabac=0" in path.read_bytes()
    with VideoReader(path) as r:
        assert len(list(r)) == 12
    with pytest.raises(ValueError, match="'fastest' is not one of libx264's"):
        VideoWriter(tmp_path / "no.mp4", 96, 64, 10.0, preset="fastest")
    assert not (tmp_path / "no.mp4").exists()
