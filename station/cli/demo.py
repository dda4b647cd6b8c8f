"""``station demo``: the main job on the bundled sample videos, what ``make demo`` runs.

Calibrates the sample camera's lens from its ChArUco clip, surveys the floor, measures the
before set's runs and calibrates the robot's odometry from them, measures the after set (the
robot running with those factors), compares the two and writes the report. Because the sample
videos are rendered, it also says how far each result is from the truth. Writes into
``out/demo`` (never into the sample folder).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from station.app.analyze import analyze_video
from station.app.budget import input_budget
from station.app.calibrate import calibrate_set
from station.app.comparison import compare_sets
from station.app.lens import calibrate_camera
from station.app.results import VideoAnalysis
from station.app.rows import rejected_rows, run_rows
from station.app.selfcal import LensSource
from station.app.sets import factors_of
from station.app.store import SessionWriter
from station.app.survey import survey
from station.cli.text import calibration_lines, comparison_lines, input_lines, measured_lens_lines, runs_lines
from station.core.camera import Intrinsics, plane_mapping_error
from station.errors import InputFileError, StationError
from station.io.config import StationConfig, load_config, snapshot
from station.io.targetfile import load_board
from station.present.report import write_report
from station.synth.render import load_rendered
from station.vision.survey import SurveyResult


def _pct(a: float, b: float) -> str:
    return f"{(a / b - 1) * 100:+.2f} %"


# The sample sets, rendered in this order: the after set's robot runs with the before set's factors.
SAMPLE_SETS = ("before", "after")


def sample_scenes(folder: Path) -> Path:
    """Where the sample scenes are defined: ``folder``'s own ``before/scene.toml`` and
    ``after/scene.toml`` (a checkout's sample_videos/), or the copy an installed wheel carries in
    ``<prefix>/share/station/sample_scenes`` (the videos themselves are not in a wheel)."""
    installed = Path(sys.prefix) / "share" / "station" / "sample_scenes"
    for where in (folder, installed):
        if all((where / name / "scene.toml").is_file() for name in SAMPLE_SETS):
            return where
    raise InputFileError(installed, f"the sample scenes are missing (nor in {folder}): reinstall station")


def render_samples(folder: Path, work: Path) -> None:
    """Render the sample videos into ``folder`` as the checkout's are made, in a closed loop: the
    before set and its lens clip, the station's lens calibration and odometry calibration of it,
    then the after set with the robot running on those factors. ``work``: for the run log and
    the factors of that loop."""
    from station.cli import main

    specs = sample_scenes(folder)
    for name in SAMPLE_SETS:
        (folder / name).mkdir(parents=True, exist_ok=True)
        if specs != folder:
            shutil.copyfile(specs / name / "scene.toml", folder / name / "scene.toml")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    db, applied = work / "station.db", work / "applied.toml"
    before, after = folder / "before", folder / "after"
    steps = [["synth", str(before / "scene.toml"), str(before)],
             ["calibrate-camera", str(folder / "calibration" / "charuco.mp4"), "--board",
              str(folder / "calibration" / "board.toml"), "--out", str(folder / "camera.toml")],
             ["analyze", str(before), "--db", str(db)],
             ["calibrate", "before", "--db", str(db), "--toml", str(applied)],
             ["synth", str(after / "scene.toml"), str(after), "--apply", str(applied)]]
    for step in steps:
        print(f"== station {' '.join(step)}", flush=True)
        if main(step) != 0:
            raise StationError(f"rendering the sample videos into {folder} stopped at `station {step[0]}`")


def run_demo(folder: Path, out: Path | None = None, *, render: bool = False) -> int:
    """Run the main job on the sample folder, printing each step; results go to ``out``.
    ``render``: render the sample videos into ``folder`` first (:func:`render_samples`)."""
    out = out or Path("out") / "demo"
    out.mkdir(parents=True, exist_ok=True)
    if render:
        started = time.monotonic()
        render_samples(folder, out / "samples")
        print(f"rendered the sample videos into {folder} in {(time.monotonic() - started) / 60:.1f} min")
    clip = folder / "calibration" / "charuco.mp4"
    before, after = folder / "before", folder / "after"
    for p in (clip, before / "station.toml", before / "session.mp4"):
        if not p.exists():
            raise InputFileError(p, f"missing: station demo runs on the sample videos, which an installed "
                                    f"wheel does not carry: `station demo {folder} --render` renders them "
                                    "there first (some 6 minutes on two cores, once), then runs the demo")
    cfg = load_config(before / "station.toml")
    board = load_board(folder / "calibration" / "board.toml")
    db = out / "station.db"
    db.unlink(missing_ok=True)   # the demo's log holds this run only

    print(f"== 1. lens calibration from {clip}")
    cal = calibrate_camera(clip, board, out / "camera.toml")
    k = cal.intrinsics
    print(f"   {len(cal.views)} views of {cal.candidates} with the board; RMS {cal.rms_px:.3f} px; "
          f"corners cover {cal.coverage:.0%} of the image")
    print(f"   fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f}  k1 {k.dist[0]:+.4f}")

    video = before / "session.mp4"
    print(f"== 2. floor survey from {video}")
    result = survey(cfg, video, intrinsics=k, out=out / "survey.toml")
    c = result.camera.pose.center_mm
    print(f"   {sum(m.used for m in result.markers)} floor markers, residual RMS {result.rms_mm:.3f} mm "
          f"({result.rms_px:.3f} px); camera at ({c[0]:.0f}, {c[1]:.0f}, {c[2]:.0f}) mm")
    if result.outliers:
        print(f"   markers left out (position disagrees): {list(result.outliers)}")
    if (before / "truth" / "truth.json").exists():
        true = load_rendered(before).camera
        t = true.intrinsics
        h = cfg.robot_marker.height_mm
        print("== 3. against the rendered truth")
        print(f"   fx {_pct(k.fx, t.fx)}  fy {_pct(k.fy, t.fy)}  principal point off by "
              f"({k.cx - t.cx:+.2f}, {k.cy - t.cy:+.2f}) px")
        err = plane_mapping_error(result.camera, true, h)
        err_true = plane_mapping_error(survey(cfg, video, intrinsics=t).camera, true, h)
        print(f"   pixel -> robot-marker plane (z = {h:g} mm) across the image: "
              f"max {err.max():.2f} mm, RMS {np.sqrt(np.mean(err**2)):.2f} mm with the calibrated lens; "
              f"max {err_true.max():.2f} mm with the true lens")

    print(f"== 4. runs of the before set in {video} (calibrated lens)")
    source = LensSource.read(out / "camera.toml")
    _analyse(before, cfg, k, db, source, camera_survey=result)
    print("== 5. odometry calibration from set 'before' (seed paper, l = b/2)")
    factors = calibrate_set(db, "before")
    for line in calibration_lines(factors):
        print("   " + line)
    truth_robot = _truth(before, "robot")
    if truth_robot is not None and factors.straight is not None:
        ratio = truth_robot["wheel_diameter_right_mm"] / truth_robot["wheel_diameter_left_mm"]
        print(f"   against truth: F_lat {factors.straight.f_lat.value:.5f}, the rendered robot's "
              f"D_R/D_L {ratio:.5f}")
    if not (after / "station.toml").exists():
        print(f"   (no after set in {after}: `station demo {folder} --render` renders one)")
        return 0

    cfg_after = load_config(after / "station.toml")
    applied = cfg_after.applied_calibration
    print(f"== 6. runs of the after set in {after / 'session.mp4'}")
    if applied is not None:
        print(f"   the robot ran with c_L {applied.c_left:.5f}, c_R {applied.c_right:.5f} "
              f"(from set {applied.from_set!r}, {applied.date}); this demo computed "
              f"c_L {factors_of(factors)[0]:.5f}, c_R {factors_of(factors)[1]:.5f}")
    _analyse(after, cfg_after, k, db, source)
    print("== 7. before against after (eq. 6-7)")
    comparison = compare_sets(db, "before", "after")
    for line in comparison_lines(comparison):
        print("   " + line)
    page = write_report(db, "before", "after", out / "report")
    print(f"wrote {out / 'camera.toml'}, {out / 'survey.toml'}, {db} and the report {page}")
    print(f"   in a browser: `station serve --db {db}`; a session as the lab sees it live: `station live "
          f"--source {after / 'session.mp4'} --config {after / 'station.toml'} --realtime --serve "
          f"--no-record --db {out / 'live.db'}`")
    return 0


def _truth(folder: Path, key: str) -> Any:
    path = folder / "truth" / "truth.json"
    return json.loads(path.read_text(encoding="utf-8"))[key] if path.exists() else None


def _analyse(folder: Path, cfg: StationConfig, k: Intrinsics, db: Path, source: LensSource,
             camera_survey: SurveyResult | None = None) -> VideoAnalysis:
    """Analyse a set's session video into the run log; print its runs, and the truth when rendered."""
    video = folder / "session.mp4"
    analysis = analyze_video(video, cfg, k, set_name=cfg.set or folder.name, camera_survey=camera_survey,
                             lens_source=source)
    print("\n".join(runs_lines(run_rows(analysis), rejected_rows(analysis), analysis.frames,
                               analysis.frames_with_marker, db)
                    + measured_lens_lines(analysis.lens, analysis.runs, cfg.robot_marker.height_mm,
                                          camera_file_runs=analysis.camera_file_runs)
                    + input_lines(input_budget(cfg, analysis))))
    for note in analysis.notes:
        print(f"   note: {note}")
    SessionWriter(db, {cfg.path: snapshot(cfg)}, "demo").store(analysis, config=cfg.path)
    truth = _truth(folder, "runs")
    if truth is None:
        return analysis
    if len(truth) != len(analysis.runs):
        print(f"   against truth: {len(analysis.runs)} runs found, the truth has {len(truth)}")
        return analysis
    d_pos, d_th = [], []
    for r, t in zip(analysis.runs, truth, strict=True):
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            d_pos.append(np.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
        d_th.append(np.degrees(r.dtheta_rad - (t["stop"]["heading_rad"] - t["start"]["heading_rad"])))
    print(f"   against truth: {len(truth)} of {len(truth)} runs found; start/stop positions "
          f"RMS {np.sqrt(np.mean(np.square(d_pos))):.2f} mm (max {max(d_pos):.2f}); heading change "
          f"max error {max(abs(x) for x in d_th):.3f} deg")
    return analysis
