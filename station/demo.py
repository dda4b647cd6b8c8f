"""The main job on the bundled sample videos: what ``make demo`` runs.

Calibrates the sample camera's lens from its ChArUco clip, surveys the floor from the session
video, and, because sample videos are rendered, says how far each result is from the truth.
Writes into ``out/demo`` (never into the sample folder).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from station import __version__
from station.analyze import analyze_video
from station.cli import print_runs
from station.config import load_config, snapshot
from station.errors import InputFileError
from station.geometry.camera import plane_mapping_error
from station.io.runlog import RunLog
from station.pipeline import calibrate_camera, survey
from station.results import record, rejected_rows, run_rows
from station.sets import calibrate_set
from station.summaries import calibration_lines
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
    print(f"== 4. runs in {video} (calibrated lens)")
    analysis = analyze_video(video, cfg, k, set_name=cfg.set or folder.name, camera_survey=result)
    rows = run_rows(analysis)
    print_runs(rows, rejected_rows(analysis), analysis.frames, analysis.frames_with_marker,
               out / "station.db")
    with RunLog(out / "station.db") as log:
        cid = log.add_config(snapshot(cfg))
        record(log, analysis, session_id=log.start_session("demo", cid, __version__), config_id=cid)
    if truth_file.exists():
        truth = json.loads(truth_file.read_text(encoding="utf-8"))["runs"]
        if len(truth) == len(analysis.runs):
            d_pos, d_th = [], []
            for r, t in zip(analysis.runs, truth, strict=True):
                for end in ("start", "stop"):
                    got, want = getattr(r, end), t[end]
                    d_pos.append(np.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
                d_th.append(np.degrees(r.dtheta_rad - (t["stop"]["heading_rad"] - t["start"]["heading_rad"])))
            print(f"   against truth: {len(truth)} of {len(truth)} runs found; start/stop positions "
                  f"RMS {np.sqrt(np.mean(np.square(d_pos))):.2f} mm (max {max(d_pos):.2f}); heading change "
                  f"max error {max(abs(x) for x in d_th):.3f} deg")
        else:
            print(f"   against truth: {len(analysis.runs)} runs found, the truth has {len(truth)}")
    print(f"== 5. odometry calibration from set {analysis.set_name!r} (seed paper, l = b/2)")
    factors = calibrate_set(out / "station.db", analysis.set_name)
    for line in calibration_lines(factors):
        print("   " + line)
    print(f"wrote {out / 'camera.toml'}, {out / 'survey.toml'} and {out / 'station.db'}")
    return 0
