"""The main job on the bundled sample videos: what ``make demo`` runs.

Calibrates the sample camera's lens from its ChArUco clip, surveys the floor from the session
video, and, because sample videos are rendered, says how far each result is from the truth.
Writes into ``out/demo`` (never into the sample folder).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from station.config import load_config
from station.errors import InputFileError
from station.geometry.camera import plane_mapping_error
from station.pipeline import calibrate_camera, survey
from station.synth.render import load_rendered
from station.targets import load_board


def _pct(a: float, b: float) -> str:
    return f"{(a / b - 1) * 100:+.2f} %"


def run_demo(folder: Path, out: Path | None = None) -> int:
    out = out or Path("out") / "demo"
    out.mkdir(parents=True, exist_ok=True)
    config = folder / "station.toml"
    clip = folder / "calibration" / "charuco.mp4"
    video = folder / "session.mp4"
    for p in (config, clip, video):
        if not p.exists():
            raise InputFileError(p, "missing from the sample folder (run `make samples` to render it)")
    cfg = load_config(config)
    board = load_board(folder / "calibration" / "board.toml")

    print(f"== 1. lens calibration from {clip}")
    cal = calibrate_camera(clip, board, out / "camera.toml")
    k = cal.intrinsics
    print(f"   {len(cal.views)} views of {cal.candidates} with the board; RMS {cal.rms_px:.3f} px; "
          f"corners cover {cal.coverage:.0%} of the image")
    print(f"   fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f}  k1 {k.dist[0]:+.4f}")

    print(f"== 2. floor survey from {video}")
    result = survey(cfg, video, intrinsics=k, out=out / "survey.toml")
    c = result.camera.pose.center_mm
    print(f"   {sum(m.used for m in result.markers)} floor markers, residual RMS {result.rms_mm:.3f} mm "
          f"({result.rms_px:.3f} px); camera at ({c[0]:.0f}, {c[1]:.0f}, {c[2]:.0f}) mm")
    if result.outliers:
        print(f"   markers left out (position disagrees): {list(result.outliers)}")

    truth_file = folder / "truth" / "truth.json"
    if truth_file.exists():
        true = load_rendered(folder).camera
        t = true.intrinsics
        h = cfg.robot_marker.height_mm
        print("== 3. against the rendered truth")
        print(f"   fx {_pct(k.fx, t.fx)}  fy {_pct(k.fy, t.fy)}  principal point off by "
              f"({k.cx - t.cx:+.2f}, {k.cy - t.cy:+.2f}) px")
        err = plane_mapping_error(result.camera, true, h)
        ideal = survey(cfg, video, intrinsics=t)
        err_true = plane_mapping_error(ideal.camera, true, h)
        print(f"   pixel -> robot-marker plane (z = {h:g} mm) across the image: "
              f"max {err.max():.2f} mm, RMS {np.sqrt(np.mean(err**2)):.2f} mm with the calibrated lens; "
              f"max {err_true.max():.2f} mm with the true lens")
    print(f"wrote {out / 'camera.toml'} and {out / 'survey.toml'}")
    return 0
