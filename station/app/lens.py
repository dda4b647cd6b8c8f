"""``station calibrate-camera``: the lens from a ChArUco clip or a folder of photos."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from station import __version__
from station.core.targets import CharucoSpec
from station.io.camerafile import save_camera, save_views
from station.io.frames import image_files, is_video, iter_source
from station.io.video import probe
from station.vision.lens import SQUARE_PASSES, LensCalibration, calibrate_from_frames

CLIP_FRAMES = 600   # a long clip holds thousands of near-identical frames: look at about this many


def calibrate_camera(source: Path, board: CharucoSpec, out: Path | None, *, max_views: int = 150,
                     min_views: int = 4, min_coverage: float = 0.3,
                     progress: Callable[[int, int], None] | None = None) -> LensCalibration:
    """Calibrate the lens from a video or a folder of images; write the camera file ``out`` if given.

    Writes the board views beside it too (``camera.views.npz``), for the sessions to refit.
    Raises :class:`CalibrationError` when the views are too few or do not pin the focal length
    down; too little coverage is a warning of the result. :class:`InputFileError` for an
    unreadable source. ``progress(done, total)``: frames read so far, over the passes the
    calibration makes over them (the board's corners, then its squares' edges, again).
    """
    video = source.is_file() and is_video(source)
    frames = (probe(source).frames or 0) if video else len(image_files(source)) if source.is_dir() else 1
    stride = max(1, frames // CLIP_FRAMES) if video else 1
    total = math.ceil(frames / stride) * (1 + SQUARE_PASSES)
    done = 0

    def read() -> Iterator[tuple[str, Any]]:
        nonlocal done
        for item in iter_source(source, stride=stride):
            done += 1
            if progress is not None:
                progress(done, max(total, done))
            yield item

    cal = calibrate_from_frames(read, board,
                                consecutive=video and stride <= 2, max_views=max_views, min_views=min_views,
                                min_coverage=min_coverage, source=str(source))
    if out is not None:
        report = {"source": str(source), "board": board.name, "station_version": __version__,
                  "date": datetime.now(UTC).isoformat(timespec="seconds"), **cal.report()}
        save_camera(out, cal.intrinsics, report)
        save_views(out, cal.fitted_views)   # a session refits them with its own evidence
    return cal


def lens_json(cal: LensCalibration) -> dict[str, Any]:
    """``station calibrate-camera --json``: the intrinsics and how well the views pinned them."""
    k = cal.intrinsics
    return {"width_px": k.width_px, "height_px": k.height_px, "fx": k.fx, "fy": k.fy,
            "cx": k.cx, "cy": k.cy, "dist": list(k.dist), **cal.report()}
